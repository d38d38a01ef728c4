"""Summaries of evaluation results: a mean and a confidence interval per metric and group.

An evaluation yields one row (a plain dict) per evaluated episode, holding the keys that say
what was evaluated (``controller``, ``train_seed``, ``n_agents``, ``episode``, ``seed``) and
one value per metric. The metrics, their order and their definitions are those of
`mapf_env.metrics` (`METRICS` is that module's list, the one list: the team metrics of an
episode; `mapf_env.metrics.SUMMARY_METRICS` adds the episode length and the diagnostic
returns and counts). Rows written before the collision-aware metrics existed (e.g.
the committed ``docs/experiment`` files) or before the classical references' safety metrics
lack those (`OPTIONAL_METRICS`), and `default_metrics` leaves them out of the default set for
such rows, so that old results can still be summarized and tabulated as they were.

`summarize` turns the rows into one summary per group (by default per controller and agent
count) with a mean and a confidence interval per metric (`mapf_experiment.intervals`:
Student-t across training seeds or episodes, Wilson for episode success over episodes).

**Ranges.** Every metric has a declared range, `METRIC_RANGES`, the one place that says it:
the success rates lie in [0, 1], collisions, makespan and sum of costs in [0, ∞), the return
is unbounded. A Student-t interval knows no range, and with few samples (two training seeds,
or four episodes) it easily reaches below zero for a count: ``mapf-eval heuristic --agents 20
--episodes 4`` once reported collisions per agent 0.42 [-0.40, 1.25]. `summarize` therefore
clips every interval to its metric's range (the Wilson interval of episode success is inside
[0, 1] already). Clipping only removes values the metric cannot take, so the interval's
coverage is unchanged; the interval just stops claiming impossible values. It stays a t
interval (not symmetric any more after clipping), chosen over a bootstrap or a log scale
for being simple, exact for normal data and the same rule as the rates' [0, 1].
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

from mapf_env.metrics import METRICS
from mapf_experiment.intervals import (
    Interval,
    check_confidence,
    clip_interval,
    mean_interval,
    wilson_interval,
)

COLLISION_METRICS: tuple[str, ...] = ("episode_success_collision_free",
                                      "agent_success_collision_free", "collision_rate")
"""The metrics of `METRICS` that rows written before the collision-aware metrics lack.

See `default_metrics`.
"""

SAFETY_METRICS: tuple[str, ...] = ("safe_rate", "finish_rate", "extra_time")
"""The metrics of `METRICS` that rows written before the classical references lack."""

METRIC_RANGES: dict[str, tuple[float, float]] = {
    "episode_success": (0.0, 1.0),
    "episode_success_collision_free": (0.0, 1.0),
    "agent_success": (0.0, 1.0),
    "agent_success_collision_free": (0.0, 1.0),
    "safe_rate": (0.0, 1.0),
    "finish_rate": (0.0, 1.0),
    "extra_time": (0.0, math.inf),
    "collisions_per_agent": (0.0, math.inf),
    "collision_rate": (0.0, 1.0),
    "makespan": (0.0, math.inf),
    "sum_of_costs": (0.0, math.inf),
    "return_per_agent": (-math.inf, math.inf),
    "episode_length": (0.0, math.inf),
    "return_progress": (-math.inf, math.inf),
    "return_collision": (-math.inf, math.inf),  # a term's sign is its weight's: any
    "return_goal": (-math.inf, math.inf),
    "return_team": (-math.inf, math.inf),
    "return_near_miss": (-math.inf, 0.0),  # -near_miss_penalty per step, penalty >= 0
    "contacts_per_agent": (0.0, math.inf),
    "respawns_per_agent": (0.0, math.inf),  # contact_response="respawn" (training); else 0
}
"""(low, high) every value of each metric lies in: summary intervals are clipped to it. A
metric `summarize` is asked for must be declared here or passed in its ``ranges``."""

# metrics that are 0 or 1 per episode: a proportion, whose episode-level interval is Wilson's
BINARY_METRICS: frozenset[str] = frozenset({"episode_success", "episode_success_collision_free"})
RATE_METRICS: frozenset[str] = frozenset(
    metric for metric, bounds in METRIC_RANGES.items() if bounds == (0.0, 1.0))
"""Metrics bounded by [0, 1] (from `METRIC_RANGES`)."""


def _sort_key(value: Any) -> tuple:
    """Order group values: numbers, then strings, then None, then anything else by repr."""
    if isinstance(value, numbers.Real):
        return (0, value)
    if isinstance(value, str):
        return (1, value)
    if value is None:
        return (2, "")
    return (3, repr(value))


def _metric_values(rows: Sequence[Mapping], metric: str) -> list[float]:
    """The `metric` of each row as floats.

    ValueError naming the metric if a row lacks it or holds something that is not a finite number.
    """
    values = []
    for row in rows:
        if metric not in row:
            raise ValueError(f"metric {metric!r} is missing from a row (keys: {sorted(row)})")
        value = row[metric]
        if not isinstance(value, numbers.Real) or not math.isfinite(value):
            raise ValueError(f"metric {metric!r} must be a finite number, got {value!r}")
        values.append(float(value))
    return values


def _episode_interval(values: list[float], metric: str, confidence: float) -> Interval:
    """Interval with the episodes as the samples: Wilson for a binary metric, else t."""
    if metric in BINARY_METRICS:
        if any(value not in (0.0, 1.0) for value in values):
            raise ValueError(f"metric {metric!r} must be 0 or 1 per episode")
        return wilson_interval(sum(values), len(values), confidence)
    return mean_interval(values, confidence)


def _unit_means(rows: Sequence[Mapping], metric: str, unit: str) -> list[float]:
    """The mean of `metric` within each value of `unit`, in order of first appearance."""
    by_unit: dict[Any, list[float]] = {}
    for row, value in zip(rows, _metric_values(rows, metric), strict=True):
        by_unit.setdefault(row[unit], []).append(value)
    return [sum(values) / len(values) for values in by_unit.values()]


def _metric_ranges(metrics: Sequence[str], ranges: Mapping[str, tuple[float, float]] | None
                   ) -> dict[str, tuple[float, float]]:
    """The range of each of `metrics`: `ranges` over `METRIC_RANGES`.

    ValueError naming a metric that has none, or a range that is not (low, high) with low <= high.
    """
    known = {**METRIC_RANGES, **(ranges or {})}
    out = {}
    for metric in metrics:
        if metric not in known:
            raise ValueError(f"metric {metric!r} has no declared range: add it to "
                             "mapf_experiment.stats.METRIC_RANGES or pass ranges="
                             f"{{{metric!r}: (low, high)}}")
        try:
            low, high = (float(bound) for bound in known[metric])
        except (TypeError, ValueError):
            raise ValueError(f"the range of metric {metric!r} must be (low, high), got "
                             f"{known[metric]!r}") from None
        if not low <= high:  # also false for nan
            raise ValueError(f"the range of metric {metric!r} must have low <= high, got "
                             f"{known[metric]!r}")
        out[metric] = (low, high)
    return out


OPTIONAL_METRICS: tuple[str, ...] = (*COLLISION_METRICS, *SAFETY_METRICS)
"""The metrics older rows may lack: left out where they are missing, required elsewhere."""


def table_metrics(summaries: Iterable[Mapping[str, Any]]) -> tuple[str, ...]:
    """The columns of a table of `summaries`: `METRICS`, less optional ones none of them has.

    A summary lacking an optional metric another one has shows it as missing (a controller
    evaluated before the metric existed).
    """
    summaries = list(summaries)
    return tuple(metric for metric in METRICS if metric not in OPTIONAL_METRICS
                 or any(metric in summary for summary in summaries))


def default_metrics(records: Iterable[Mapping[str, Any]]) -> tuple[str, ...]:
    """`METRICS`, less each of `COLLISION_METRICS` and `SAFETY_METRICS` some of `records` lack.

    `records` are rows or summaries. Rows written before those metrics existed
    (or an experiment resumed over such evaluation files, where only some rows hold them)
    are summarized and tabulated with the metrics they all have; the other metrics of
    `METRICS` stay required. Pass ``metrics=`` explicitly to get an error for a missing one.
    """
    records = list(records)
    return tuple(metric for metric in METRICS if metric not in OPTIONAL_METRICS
                 or all(metric in record for record in records))


def _summarize_group(rows: Sequence[Mapping], metrics: Sequence[str], unit: str | None,
                     confidence: float, ranges: Mapping[str, tuple[float, float]]
                     ) -> dict[str, Any]:
    """The n_episodes, unit fields and per-metric mean/low/high of one group's rows."""
    summary: dict[str, Any] = {"n_episodes": len(rows)}
    unit_values = [row.get(unit) for row in rows] if unit is not None else []
    if unit is not None and all(value is None for value in unit_values):
        unit = None  # an untrained controller: episodes are its only source of variation
        summary.update(unit="episode", n_units=len(rows))
    elif unit is not None:
        if any(value is None for value in unit_values):
            raise ValueError(f"unit {unit!r} is missing or None in some rows of a group but "
                             f"not in others")
        summary.update(unit=unit, n_units=len(set(unit_values)))
    for metric in metrics:
        values = _metric_values(rows, metric)
        lowest, highest = ranges[metric]
        outside = [value for value in values if not lowest <= value <= highest]
        if outside:
            raise ValueError(f"metric {metric!r} must lie in its declared range "
                             f"[{lowest}, {highest}] (METRIC_RANGES), got {outside[0]!r}")
        if unit is None:
            interval = _episode_interval(values, metric, confidence)
        else:
            interval = mean_interval(_unit_means(rows, metric, unit), confidence)
        # a t interval knows no range: clip it to the metric's (see the module docstring)
        low, high = clip_interval(interval.low, interval.high, ranges[metric])
        summary.update({metric: interval.mean, f"{metric}_low": low,
                        f"{metric}_high": high})
    return summary


def summarize(rows: Iterable[Mapping[str, Any]],
              group_by: Sequence[str] = ("controller", "n_agents"),
              metrics: Sequence[str] | None = None, unit: str | None = None,
              confidence: float = 0.95,
              ranges: Mapping[str, tuple[float, float]] | None = None
              ) -> list[dict[str, Any]]:
    """One summary dict per group of `rows`, with a confidence interval per metric.

    Groups are the distinct values of the `group_by` keys (a missing key counts as None),
    sorted by those values (numbers, then strings, then None), so the output order does not
    depend on the order the evaluation ran in. Each summary holds the group keys,
    ``n_episodes`` and, per metric m, ``m`` (the mean), ``m_low`` and ``m_high``. `metrics`
    None means, for each group, `default_metrics` of its rows: `METRICS`, less the optional
    ones (collision-aware, safety) that not every row of the group holds (rows from older
    code, e.g. a controller evaluated before those metrics existed beside one after).

    With ``unit=None`` the episodes are the independent samples: ``episode_success`` (0 or 1)
    gets the Wilson interval on the pooled episodes, the other metrics the t interval. This
    is the CI of one evaluated policy set, not counting how training could have gone.

    With a `unit` key (typically ``"train_seed"``) the rows are first averaged within each
    unit value (every unit weighs the same, whatever its episode count) and the t interval
    is taken across the unit means, so n is the number of training seeds: the CI of the
    method, training variability included. Summaries then also hold ``unit`` and ``n_units``.
    A group whose rows all lack the unit (or hold None, like the untrained "heuristic" and
    "random" controllers) falls back to episode-level intervals, with ``unit="episode"`` and
    ``n_units`` = its episode count; one unit gives nan bounds (see `mean_interval`).

    Every interval is clipped to its metric's range (`METRIC_RANGES`, or `ranges` for
    metrics of your own or to override one), so that e.g. collisions never get a negative
    bound; the mean is never changed.

    Raises ValueError for no rows, a row missing a metric, a non-finite metric value, a
    metric without a declared range or a value outside it, a non-binary
    ``episode_success`` at episode level, or a unit present in only some rows of a group.
    """
    rows = list(rows)
    if not rows:
        raise ValueError("rows must hold at least one row")
    group_by = (group_by,) if isinstance(group_by, str) else tuple(group_by)
    per_group = metrics is None  # each group with the optional metrics all its rows hold
    metrics = METRICS if metrics is None else metrics
    metrics = (metrics,) if isinstance(metrics, str) else tuple(metrics)
    if not metrics:
        raise ValueError("metrics must name at least one metric")
    if unit is not None and unit in group_by:
        raise ValueError(f"unit {unit!r} must not be one of group_by {group_by}")
    confidence = check_confidence(confidence)
    bounds = _metric_ranges(metrics, ranges)
    groups: dict[tuple, list[Mapping]] = {}
    for row in rows:
        groups.setdefault(tuple(row.get(key) for key in group_by), []).append(row)
    summaries = []
    for key in sorted(groups, key=lambda values: tuple(_sort_key(v) for v in values)):
        summary: dict[str, Any] = dict(zip(group_by, key, strict=True))
        chosen = default_metrics(groups[key]) if per_group else metrics
        summary.update(_summarize_group(groups[key], chosen, unit, confidence, bounds))
        summaries.append(summary)
    return summaries
