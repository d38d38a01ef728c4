"""Experiment figures: a metric against the number of agents, one line per controller.

`plot_vs_agents` draws the thesis-style figures from `stats.summarize` output, e.g. success
rate vs N (the Fig 5.4 analogue) and mean episode return per agent vs N (Fig 5.3). Figures
are drawn on a bare `matplotlib.figure.Figure` (the Agg renderer), never through pyplot, so
that neither a display is needed nor the caller's matplotlib backend changed; the PNG is
rendered into memory and written with `mapf_common.files.write_atomic`.
"""

from __future__ import annotations

import io
import math
import numbers
import os
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

from mapf_common.files import write_atomic

FIGSIZE = (7.0, 4.5)  # inches
DPI = 120  # so the PNG is 840 x 540 pixels


def _series(summaries: Sequence[Mapping[str, Any]], metric: str, series_key: str,
            x_key: str) -> dict[Any, list[tuple[float, float, float, float]]]:
    """Points (x, mean, low, high) per series value.

    Series are in first-appearance order and points sorted by x; ValueError for missing keys,
    non-numeric x or a repeated (series, x).
    """
    series: dict[Any, dict[float, tuple[float, float, float, float]]] = {}
    for summary in summaries:
        for name, key in (("series_key", series_key), ("x_key", x_key), ("metric", metric)):
            if key not in summary:
                raise ValueError(f"{name} {key!r} is missing from a summary "
                                 f"(keys: {sorted(summary)})")
        x = summary[x_key]
        if isinstance(x, bool) or not isinstance(x, numbers.Real):
            raise ValueError(f"x_key {x_key!r} must hold numbers, got {x!r}")
        points = series.setdefault(summary[series_key], {})
        if x in points:
            raise ValueError(f"summaries hold several rows for {series_key}="
                             f"{summary[series_key]!r}, {x_key}={x!r}: group the summaries "
                             f"by {series_key!r} and {x_key!r} only")
        points[x] = (float(x), _number(summary[metric]), _number(summary.get(f"{metric}_low")),
                     _number(summary.get(f"{metric}_high")))
    return {name: [points[x] for x in sorted(points)] for name, points in series.items()}


def _number(value: Any) -> float:
    return math.nan if value is None else float(value)


def _finite_runs(points: list[tuple[float, float, float, float]]
                 ) -> list[list[tuple[float, float, float, float]]]:
    """The maximal runs of consecutive points whose mean and both bounds are finite."""
    runs: list[list[tuple[float, float, float, float]]] = [[]]
    for point in points:
        if all(math.isfinite(v) for v in point[1:]):
            runs[-1].append(point)
        elif runs[-1]:
            runs.append([])
    return [run for run in runs if run]


def _draw_series(ax: Any, name: Any, points: list[tuple[float, float, float, float]]) -> None:
    """Draw the mean line with markers, and its interval.

    The interval is a shaded band over each run of two or more points with finite bounds, an error
    bar on an isolated one, nothing where nan.
    """
    xs = [p[0] for p in points]
    (line,) = ax.plot(xs, [p[1] for p in points], marker="o", label=str(name))
    colour = line.get_color()
    for run in _finite_runs(points):
        if len(run) >= 2:
            ax.fill_between([p[0] for p in run], [p[2] for p in run], [p[3] for p in run],
                            color=colour, alpha=0.2, linewidth=0)
        else:
            x, mean, low, high = run[0]
            ax.errorbar([x], [mean], yerr=[[mean - low], [high - mean]], color=colour,
                        capsize=4, linestyle="none")


def plot_vs_agents(summaries: Iterable[Mapping[str, Any]], metric: str,
                   path: str | os.PathLike, *, title: str, ylabel: str,
                   series_key: str = "controller", x_key: str = "n_agents",
                   ylim: tuple[float, float] | None = None) -> Path:
    """Plot `metric` against `x_key` (the agent count), one line per `series_key` value.

    The plot is written as a PNG to `path` atomically; returns the path.

    Each line has markers at the means and a shaded band (or an error bar, for a point
    without finite neighbours) from ``{metric}_low`` to ``{metric}_high``; points whose
    bounds are nan or absent get none. Series appear in the legend in the order the summaries
    first show them; the x ticks are at the agent counts. `ylim` fixes the y range (e.g.
    (0, 1) for a success rate). ValueError when `summaries` is empty, a summary lacks
    `metric`, `series_key` or `x_key`, or a (series, x) pair appears twice.
    """
    from matplotlib.figure import Figure  # lazy: importing the package needs no matplotlib

    summaries = list(summaries)
    if not summaries:
        raise ValueError("summaries must hold at least one summary")
    series = _series(summaries, metric, series_key, x_key)
    fig = Figure(figsize=FIGSIZE, dpi=DPI)
    ax = fig.subplots()
    for name, points in series.items():
        _draw_series(ax, name, points)
    ticks = sorted({p[0] for points in series.values() for p in points})
    ax.set_xticks(ticks, [f"{t:g}" for t in ticks])
    ax.set_xlabel("number of agents" if x_key == "n_agents" else x_key.replace("_", " "))
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    if ylim is not None:
        ax.set_ylim(*ylim)
    ax.grid(True, alpha=0.3)
    ax.legend(title=series_key.replace("_", " "))
    fig.subplots_adjust(left=0.12, right=0.97, bottom=0.12, top=0.92)
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=DPI)
    return write_atomic(path, buffer.getvalue())
