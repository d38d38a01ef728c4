"""Confidence intervals on evaluation results, without scipy.

An evaluation yields one row (a plain dict) per evaluated episode, holding the keys that say
what was evaluated (``controller``, ``train_seed``, ``n_agents``, ``episode``, ``seed``) and
one value per metric:

=======================  ==================================================================
metric                   meaning
=======================  ==================================================================
episode_success          1 if all robots were on their goals at the same step, else 0
                         (POGEMA's CSR, cooperative success rate)
``episode_success_``     1 if that happened with no robot in collision at any step up to
collision_free           then (a collision-free plan, as grid MAPF requires), else 0
agent_success            fraction of the robots that reached their goal (POGEMA's ISR,
                         individual success rate)
``agent_success_``       fraction of the robots that reached their goal without being in
collision_free           collision at any step up to their first arrival
safe_rate                fraction of the robots never in collision in the episode (GCBF+)
finish_rate              fraction of the robots on their goal when the episode ends
extra_time               seconds to a robot's first arrival beyond the fastest possible
collisions_per_agent     mean number of steps a robot spent in a collision
collision_rate           fraction of the robot-steps spent in collision:
                         collisions_per_agent / episode length
makespan                 steps until the last robot last arrived on its goal (a robot not on
                         its goal at the end counts the episode length): max over robots
sum_of_costs             the same arrival steps, summed over the robots
return_per_agent         mean undiscounted episode return per robot
=======================  ==================================================================

The collision-aware metrics are defined exactly in `mapf_env.metrics`. Rows written before
they existed (issue 13: e.g. the committed ``docs/experiment`` files) lack them, and
`default_metrics` leaves them out of the default set for such rows, so that old results can
still be summarized and tabulated as they were.

`summarize` turns the rows into one summary per group (by default per controller and agent
count) with a mean and a confidence interval per metric. The Student-t quantile it needs is
computed exactly from the closed-form t distribution for integer degrees of freedom
(`t_quantile`), so that the package does not depend on scipy.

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

import dataclasses
import functools
import math
import numbers
import operator
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from mapf_env.metrics import METRICS

COLLISION_METRICS: tuple[str, ...] = ("episode_success_collision_free",
                                      "agent_success_collision_free", "collision_rate")
"""The metrics of `METRICS` that rows written before issue 13 lack (see `default_metrics`)."""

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

# above this many degrees of freedom the t quantile comes from its expansion in the normal
# quantile (error below 1e-12 there) instead of the closed form, whose cost grows with df
_SERIES_MAX_DF = 2000


@dataclass(frozen=True)
class Interval:
    """A mean with a two-sided confidence interval [low, high].

    `method` is ``"t"`` (Student-t interval of a mean), ``"welch"`` (Welch's interval of a
    difference of two means), ``"wilson"`` (Wilson score interval of
    a proportion) or ``"none"`` (no interval could be formed, e.g. from one sample; low and
    high are nan).
    """

    mean: float
    low: float
    high: float
    n: int
    confidence: float
    method: str

    @property
    def half_width(self) -> float:
        """Half the interval's width, (high - low) / 2; nan when there is no interval.

        The Wilson interval is not symmetric about its mean, so this is not always
        mean - low.
        """
        return (self.high - self.low) / 2

    def as_dict(self) -> dict[str, Any]:
        """The fields as a plain dict (for JSON or CSV output)."""
        return dataclasses.asdict(self)


# --------------------------------------------------------------------------------------------
# quantiles


def _check_probability(value: float, name: str) -> float:
    """`value` as a float, or ValueError unless it lies strictly between 0 and 1."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ValueError(f"{name} must be a number in (0, 1), got {value!r}")
    value = float(value)
    if not 0.0 < value < 1.0:  # also false for nan
        raise ValueError(f"{name} must be in (0, 1), got {value!r}")
    return value


def _check_count(value: int, name: str, minimum: int) -> int:
    """`value` as an int, or ValueError unless it is an integer >= `minimum`."""
    if isinstance(value, bool):
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")
    try:
        value = operator.index(value)
    except TypeError:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}") from None
    if value < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value}")
    return value


def normal_quantile(p: float) -> float:
    """The standard normal quantile Φ⁻¹(p), for p in (0, 1).

    Found by bisection on the upper tail ½·erfc(x/√2), which keeps full relative precision far
    into the tails, down to the last representable float.
    """
    p = _check_probability(p, "p")
    tail = min(p, 1.0 - p)
    if tail == 0.5:
        return 0.0
    low, high = 0.0, 40.0  # the upper tail at 40 (1e-350) is below every positive float
    while True:
        middle = 0.5 * (low + high)
        if middle in (low, high):
            break
        if 0.5 * math.erfc(middle / math.sqrt(2.0)) > tail:
            low = middle
        else:
            high = middle
    return middle if p > 0.5 else -middle


def _t_upper_tail(u: float, df: int) -> float:
    """P(T > t) for T ~ Student-t with integer `df` >= 2, at t = √df·cot(u), u in (0, π/2].

    With θ = atan(t/√df) = π/2 - u, the closed form (Abramowitz & Stegun 26.7.3-4) of
    A = P(|T| < t) is a finite series in sin θ and cos θ: for even df
    A = sin θ · Σ_{k<df/2} a_k cos^{2k} θ with a_k = (2k-1)!!/(2k)!!, for odd df
    A = (2/π)(θ + sin θ · Σ_{k<(df-1)/2} d_k cos^{2k+1} θ) with d_k = (2k)!!/(2k+1)!!.
    The tail is (1 - A)/2. Far in the tail 1 - A cancels, so there it is summed instead as
    the rest of the infinite series, whose full sum is exactly 1 (the series of 1/√(1-x) and
    of arcsin(x)/√(1-x²)): all terms positive, full relative precision.
    """
    sin_theta, cos_theta = math.cos(u), math.sin(u)
    x = cos_theta * cos_theta
    even = df % 2 == 0
    n_terms = df // 2 if even else (df - 1) // 2
    term = 1.0 if even else cos_theta  # a_0 · cos^0 θ, or d_0 · cos^1 θ
    total = 0.0
    for k in range(n_terms):
        total += term
        term *= x * ((2 * k + 1) / (2 * k + 2) if even else (2 * k + 2) / (2 * k + 3))
    one_minus_a = 1.0 - sin_theta * total if even else (2 / math.pi) * (u - sin_theta * total)
    if one_minus_a >= 0.02:  # cancellation costs at most two digits
        return 0.5 * one_minus_a
    rest, k = 0.0, n_terms
    while term > 0.0 and term > 1e-17 * rest * (1.0 - x):  # what is left is < term / (1 - x)
        rest += term
        term *= x * ((2 * k + 1) / (2 * k + 2) if even else (2 * k + 2) / (2 * k + 3))
        k += 1
    return 0.5 * sin_theta * rest * (1.0 if even else 2 / math.pi)


def _t_quantile_series(tail: float, df: int) -> float:
    """The t > 0 with P(T > t) = `tail` (< 0.5), by bisection on the angle u = acot(t/√df).

    Bisecting u rather than t keeps full relative precision for huge t (tiny u); the bisection
    is geometric while the bracket spans more than a factor 2, then arithmetic, and runs until
    the bracket holds two adjacent floats.
    """
    if df == 1:  # Cauchy: P(T > t) = u/π exactly
        return 1.0 / math.tan(math.pi * tail)
    low, high = 1e-300, math.pi / 2  # P(T > t) is increasing in u
    while True:
        middle = math.sqrt(low * high) if high > 2.0 * low else 0.5 * (low + high)
        if middle <= low or middle >= high:
            break
        if _t_upper_tail(middle, df) < tail:
            low = middle
        else:
            high = middle
    u = 0.5 * (low + high)
    return math.sqrt(df) * math.cos(u) / math.sin(u)


def _t_quantile_expansion(z: float, df: int) -> float:
    """The t quantile from the normal quantile z, Cornish-Fisher expansion to df⁻⁴.

    The expansion is Abramowitz & Stegun 26.7.5; it is used only for large df, where the error is
    below 1e-12.
    """
    z2 = z * z
    g1 = (z2 + 1) * z / 4
    g2 = ((5 * z2 + 16) * z2 + 3) * z / 96
    g3 = (((3 * z2 + 19) * z2 + 17) * z2 - 15) * z / 384
    g4 = ((((79 * z2 + 776) * z2 + 1482) * z2 - 1920) * z2 - 945) * z / 92160
    return z + (g1 + (g2 + (g3 + g4 / df) / df) / df) / df


@functools.lru_cache(maxsize=1024)
def _t_quantile(p: float, df: int) -> float:
    tail = min(p, 1.0 - p)
    if tail == 0.5:
        return 0.0
    if df > _SERIES_MAX_DF:
        t = _t_quantile_expansion(normal_quantile(1.0 - tail), df)
    else:
        t = _t_quantile_series(tail, df)
    return t if p > 0.5 else -t


def t_quantile(p: float, df: int) -> float:
    """The Student-t quantile: the t with P(T <= t) = p, T having `df` degrees of freedom.

    Exact to about 1e-12 relative for integer df >= 1 and p in (0, 1): the closed-form t CDF
    for integer df (a finite trigonometric series in θ = atan(t/√df), one form for odd df,
    one for even) is inverted by bisection. For df above 2000 the Cornish-Fisher expansion in
    the normal quantile is used instead (the same accuracy at a fraction of the cost), so that
    the quantile approaches the normal one, 1.95996... at p = 0.975, as df grows.
    """
    p = _check_probability(p, "p")
    df = _check_count(df, "df", 1)
    return _t_quantile(p, df)


# --------------------------------------------------------------------------------------------
# intervals


def _check_confidence(confidence: float) -> float:
    return _check_probability(confidence, "confidence")


def mean_interval(values: Iterable[float], confidence: float = 0.95) -> Interval:
    """The Student-t confidence interval of the mean of `values`.

    mean ± t_{(1+confidence)/2, n-1} · s/√n, with s the sample standard deviation. Constant
    values give a zero-width interval at that value. One value has no interval: its low and
    high are nan and its method is ``"none"``, so that a single sample is never shown with a
    spurious zero width. Empty or non-finite values raise ValueError.
    """
    confidence = _check_confidence(confidence)
    array = np.asarray(list(values), dtype=float)
    if array.ndim != 1 or array.size == 0:
        raise ValueError(f"values must be a non-empty sequence of numbers, got shape "
                         f"{array.shape}")
    if not np.all(np.isfinite(array)):
        raise ValueError("values must all be finite (no nan or inf)")
    n = int(array.size)
    if np.all(array == array[0]):  # exact: no rounding in the mean or a tiny spurious s
        mean = float(array[0])
        if n == 1:
            return Interval(mean, math.nan, math.nan, n, confidence, "none")
        return Interval(mean, mean, mean, n, confidence, "t")
    mean = float(array.mean())
    half = t_quantile((1 + confidence) / 2, n - 1) * float(array.std(ddof=1)) / math.sqrt(n)
    return Interval(mean, mean - half, mean + half, n, confidence, "t")


def difference_interval(first: Iterable[float], second: Iterable[float],
                        confidence: float = 0.95) -> Interval:
    """Welch's t interval of mean(first) - mean(second), two independent samples.

    The half width is t_{(1+confidence)/2, df} · √(s₁²/n₁ + s₂²/n₂) with the
    Welch-Satterthwaite df rounded down (never narrower than the fractional df's). Used for
    the effect of one trained variant over another across training seeds; `n` is the
    smaller sample. Two constant samples give a zero-width interval; a sample of one value
    gives no interval (method ``"none"``, low and high nan). ValueError as `mean_interval`.
    """
    confidence = _check_confidence(confidence)
    samples = [np.asarray(list(values), dtype=float) for values in (first, second)]
    a, b = (mean_interval(x, confidence) for x in samples)
    mean = a.mean - b.mean
    n = min(a.n, b.n)
    if n < 2:
        return Interval(mean, math.nan, math.nan, n, confidence, "none")
    variances = [float(x.var(ddof=1)) / x.size for x in samples]
    total = sum(variances)
    if total == 0:
        return Interval(mean, mean, mean, n, confidence, "welch")
    df = total ** 2 / sum(v ** 2 / (x.size - 1) for v, x in zip(variances, samples,
                                                                 strict=True))
    half = t_quantile((1 + confidence) / 2, max(1, math.floor(df))) * math.sqrt(total)
    return Interval(mean, mean - half, mean + half, n, confidence, "welch")


def wilson_interval(successes: float, n: int, confidence: float = 0.95) -> Interval:
    """The Wilson score interval of a proportion: `successes` out of `n` trials.

    Unlike the normal (Wald) interval it stays inside [0, 1] and keeps its coverage near 0
    and 1, which matters for success rates that are often 0 or 1. The mean is successes / n.
    """
    confidence = _check_confidence(confidence)
    n = _check_count(n, "n", 1)
    if isinstance(successes, bool) or not isinstance(successes, numbers.Real):
        raise ValueError(f"successes must be a number in [0, n], got {successes!r}")
    successes = float(successes)
    if not 0.0 <= successes <= n:
        raise ValueError(f"successes must be in [0, n={n}], got {successes!r}")
    z = normal_quantile((1 + confidence) / 2)
    rate = successes / n
    scale = 1 + z * z / n
    centre = (rate + z * z / (2 * n)) / scale
    half = z / scale * math.sqrt(rate * (1 - rate) / n + z * z / (4 * n * n))
    low = 0.0 if successes == 0 else max(0.0, centre - half)
    high = 1.0 if successes == n else min(1.0, centre + half)
    return Interval(rate, low, high, n, confidence, "wilson")


# --------------------------------------------------------------------------------------------
# summaries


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


def clip_interval(low: float, high: float, bounds: tuple[float, float]) -> tuple[float, float]:
    """[low, high] clipped to the metric's range `bounds` (a nan bound stays nan)."""
    lowest, highest = bounds
    if not math.isnan(low):
        low = min(max(low, lowest), highest)
    if not math.isnan(high):
        high = max(min(high, highest), lowest)
    return low, high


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
    confidence = _check_confidence(confidence)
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
