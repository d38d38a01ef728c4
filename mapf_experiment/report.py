"""Result tables and files: markdown tables of the summaries, atomic CSV, JSON and text writers.

Every file goes through `mapf_common.files.write_atomic`, and the content is fully built in
memory first, so a write that fails (an unserializable value, a full disk, an interruption)
leaves any previous file at the path as it was.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import math
import numbers
import os
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from mapf_common.files import write_atomic
from mapf_experiment.labels import controller_order
from mapf_experiment.stats import OPTIONAL_METRICS, table_metrics

# readable column headers of the metrics and of the usual key columns
METRIC_LABELS: dict[str, str] = {
    "episode_success": "episode success",
    "episode_success_collision_free": "collision-free episode success",
    "agent_success": "agent success",
    "agent_success_collision_free": "collision-free agent success",
    "safe_rate": "safe rate",
    "finish_rate": "finish rate",
    "extra_time": "extra time (s)",
    "collisions_per_agent": "collisions/agent",
    "collision_rate": "collision rate",
    "makespan": "makespan",
    "sum_of_costs": "sum of costs",
    "return_per_agent": "return/agent",
}
COLUMN_LABELS: dict[str, str] = {
    "n_agents": "agents",
    "n_episodes": "episodes",
    "n_units": "units",
    "train_seed": "train seed",
}

# decimals per metric in tables: rates to 2 (the collision rate, a few hundredths, to 3),
# step counts and returns to 1
METRIC_DIGITS: dict[str, int] = {
    "episode_success": 2,
    "episode_success_collision_free": 2,
    "agent_success": 2,
    "agent_success_collision_free": 2,
    "safe_rate": 2,
    "finish_rate": 2,
    "extra_time": 2,
    "collisions_per_agent": 2,
    "collision_rate": 3,
    "makespan": 1,
    "sum_of_costs": 1,
    "return_per_agent": 1,
}
DEFAULT_DIGITS = 2  # for metrics not listed above


def _check_digits(digits: int, name: str = "digits") -> int:
    if isinstance(digits, bool) or not isinstance(digits, numbers.Integral) or digits < 0:
        raise ValueError(f"{name} must be an integer >= 0, got {digits!r}")
    return int(digits)


def format_interval(mean: float, low: float, high: float, digits: int = 2) -> str:
    """``"0.85 [0.79, 0.91]"``: the mean and its interval to `digits` decimals.

    Just the mean (``"0.85"``) when a bound is nan, i.e. there is no interval.
    """
    digits = _check_digits(digits)
    text = f"{mean:.{digits}f}"
    if math.isnan(low) or math.isnan(high):
        return text
    return f"{text} [{low:.{digits}f}, {high:.{digits}f}]"


def _metric_digits(metrics: Sequence[str], digits: int | Mapping[str, int] | None
                   ) -> dict[str, int]:
    """Decimals per metric: the defaults, one int for all, or a mapping over the defaults."""
    if digits is None or isinstance(digits, Mapping):
        chosen = {m: METRIC_DIGITS.get(m, DEFAULT_DIGITS) for m in metrics}
        for metric, value in (digits or {}).items():
            chosen[metric] = _check_digits(value, f"digits[{metric!r}]")
        return chosen
    value = _check_digits(digits)
    return dict.fromkeys(metrics, value)


def _cell(value: Any) -> str:
    """A table cell: empty for None, pipes escaped so they do not split the row."""
    return "" if value is None else str(value).replace("|", "\\|")


def _bound(summary: Mapping[str, Any], key: str) -> float:
    value = summary.get(key)
    return math.nan if value is None else float(value)


def markdown_table(summaries: Iterable[Mapping[str, Any]],
                   metrics: Sequence[str] | None = None,
                   columns: Sequence[str] = ("controller", "n_agents"),
                   digits: int | Mapping[str, int] | None = None) -> str:
    """A GitHub markdown table of `summaries` (from `stats.summarize`), one row per summary.

    The `columns` come first (left-aligned), then one right-aligned column per metric holding
    ``mean [low, high]``. `digits` is None for the per-metric defaults (`METRIC_DIGITS`), one
    int for every metric, or a mapping overriding some metrics. `metrics` None means
    `mapf_experiment.stats.table_metrics` of the summaries (all of `mapf_env.metrics.METRICS`
    but the optional ones that no summary has). The text ends with a newline. A summary missing an
    optional metric (`stats.OPTIONAL_METRICS`: rows from before it existed) shows "–"; one
    missing another metric's mean raises ValueError naming it; missing or None bounds print
    as the mean alone.
    """
    summaries = list(summaries)
    if metrics is None:
        metrics = table_metrics(summaries)
    metrics = (metrics,) if isinstance(metrics, str) else tuple(metrics)
    columns = (columns,) if isinstance(columns, str) else tuple(columns)
    chosen = _metric_digits(metrics, digits)
    header = [COLUMN_LABELS.get(c, c.replace("_", " ")) for c in columns]
    header += [METRIC_LABELS.get(m, m.replace("_", " ")) for m in metrics]
    lines = ["| " + " | ".join(header) + " |",
             "|" + "|".join([":---"] * len(columns) + ["---:"] * len(metrics)) + "|"]
    for summary in summaries:
        cells = [_cell(summary.get(column)) for column in columns]
        for metric in metrics:
            if summary.get(metric) is None and metric in OPTIONAL_METRICS:
                cells.append("–")
                continue
            if summary.get(metric) is None:
                raise ValueError(f"metric {metric!r} is missing from a summary "
                                 f"(keys: {sorted(summary)})")
            cells.append(format_interval(float(summary[metric]),
                                         _bound(summary, f"{metric}_low"),
                                         _bound(summary, f"{metric}_high"), chosen[metric]))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def pivot_table(summaries: Sequence[Mapping[str, Any]], metric: str) -> str:
    """One row per controller, one column per N: ``mean [low, high]`` of `metric`.

    Rows in `mapf_experiment.labels.controller_order`; cells have the digits of
    `METRIC_DIGITS`; "–" where a cell is missing.
    """
    cells = {(s["controller"], s["n_agents"]): s for s in summaries}
    agents = sorted({s["n_agents"] for s in summaries})
    digits = METRIC_DIGITS.get(metric, 2)
    lines = ["| controller | " + " | ".join(f"N={n}" for n in agents) + " |",
             "|" + "---|" * (len(agents) + 1)]
    for controller in controller_order(s["controller"] for s in summaries):
        row = []
        for n in agents:
            summary = cells.get((controller, n))
            if summary is None:
                row.append("–")
                continue
            low, high = (summary.get(f"{metric}_{side}") for side in ("low", "high"))
            row.append(format_interval(float(summary[metric]),
                                       float("nan") if low is None else float(low),
                                       float("nan") if high is None else float(high), digits))
        lines.append(f"| {controller} | " + " | ".join(row) + " |")
    return "\n".join(lines)


def write_text(path: str | os.PathLike, text: str) -> Path:
    """Write `text` as UTF-8 to `path`, atomically; returns the path."""
    if not isinstance(text, str):
        raise ValueError(f"text must be a str, got {type(text).__name__}")
    return write_atomic(path, text.encode("utf-8"))


def write_csv(path: str | os.PathLike, rows: Iterable[Mapping[str, Any]]) -> Path:
    r"""Write `rows` (dicts) as CSV to `path`, atomically; returns the path.

    The header is the union of the rows' keys in order of first appearance; a row lacking a
    key gets an empty cell, as does a None. Lines end with ``\n``. No rows give an empty file.
    """
    rows = list(rows)
    for index, row in enumerate(rows):
        if not isinstance(row, Mapping):
            raise ValueError(f"rows must be mappings, row {index} is a {type(row).__name__}")
    fieldnames = list(dict.fromkeys(key for row in rows for key in row))
    buffer = io.StringIO()
    if rows:
        writer = csv.DictWriter(buffer, fieldnames=fieldnames, lineterminator="\n")
        writer.writeheader()
        writer.writerows(rows)
    return write_atomic(path, buffer.getvalue().encode("utf-8"))


def to_jsonable(obj: Any) -> Any:
    """Return `obj` in plain JSON types, with non-finite floats as None (JSON's null).

    Numpy scalars and arrays, tuples, paths and dataclasses are turned into plain JSON types, and
    non-finite floats (nan, ±inf) into None, which JSON writes as null.

    Values of any other type are left as they are (so that `json.dumps` rejects them).
    """
    if isinstance(obj, Mapping):
        return {_json_key(key): to_jsonable(value) for key, value in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(value) for value in obj]
    if isinstance(obj, np.ndarray):
        return to_jsonable(obj.tolist())
    if isinstance(obj, np.generic):
        return to_jsonable(obj.item())
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, Path):
        return str(obj)
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return to_jsonable(dataclasses.asdict(obj))
    return obj


def _json_key(key: Any) -> Any:
    """A dict key JSON accepts: numpy scalars become Python ones; the rest as they are."""
    return key.item() if isinstance(key, np.generic) else key


def _reject(value: Any) -> Any:
    raise TypeError(f"obj holds a {type(value).__name__}, which JSON cannot represent "
                    f"(allowed: dict, list, tuple, str, int, float, bool, None, numpy values)")


def write_json(path: str | os.PathLike, obj: Any) -> Path:
    """Write `obj` as JSON (indent 2, trailing newline) to `path`, atomically.

    Returns the path.

    numpy scalars and arrays are converted, and nan or inf are written as null, so that the
    file is valid JSON that any reader accepts. A value JSON cannot represent raises
    TypeError before anything is written.
    """
    text = json.dumps(to_jsonable(obj), indent=2, allow_nan=False, default=_reject)
    return write_atomic(path, (text + "\n").encode("utf-8"))
