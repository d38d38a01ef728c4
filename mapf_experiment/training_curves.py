"""Learning curves from runs' ``diagnostics.csv``: metrics against agent-steps, one line per run.

`plot_training_curves` draws one PNG with one panel per metric and one line per run (e.g. the
Fig 5.3 figure of one variant: agent success and return per agent while training at N = 20 …
100, or the diagnosis figure: the return's reward terms, contacts, log-std and value loss at
N = 20 vs 40). The rows come from `sb3_ext.diagnostics` (one per PPO rollout); a rollout in
which no episode ended has no ``mapf/`` values and leaves a gap. Like `mapf_experiment.figures`
it draws on a bare matplotlib ``Figure`` (Agg) and writes the PNG atomically.

It reads the CSV through `sb3_ext.diagnostics_file` (no SB3 or torch needed to plot).
"""

from __future__ import annotations

import io
import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

from mapf_common.files import write_atomic
from sb3_ext.diagnostics_file import read_diagnostics

DPI = 120
PANEL_SIZE = (4.6, 3.4)  # inches per panel

CURVE_LABELS: dict[str, str] = {
    "mapf/agent_success": "agent success (training episodes)",
    "mapf/episode_success": "episode success (training episodes)",
    "mapf/return_per_agent": "return per agent",
    "mapf/return_progress": "progress term per agent",
    "mapf/return_collision": "collision term per agent",
    "mapf/return_goal": "goal term per agent",
    "mapf/collisions_per_agent": "steps in contact per agent",
    "mapf/contacts_per_agent": "contacts per agent",
    "diag/action_norm": "mean |force| (0 … 1.41)",
    "diag/log_std": "policy log-std",
    "diag/advantage_std": "advantage std (before normalization)",
    "diag/return_std": "value-target std",
    "train/value_loss": "value loss",
    "train/explained_variance": "explained variance",
}
"""Axis labels of the metrics the experiment plots (other keys are labelled by their name)."""


@dataclass(frozen=True)
class Curve:
    """One line: a label, a run's diagnostics CSV, and how to draw it."""

    label: str
    path: Path
    dashed: bool = False


def read_curve(path: str | os.PathLike, metric: str) -> tuple[list[float], list[float]]:
    """(agent-steps, values) of `metric` in a diagnostics CSV; rows without it are skipped.

    ValueError (`sb3_ext.diagnostics_file.read_diagnostics`) names the file and the cell if
    one is not a number or a row has no ``timesteps``.
    """
    rows = [row for row in read_diagnostics(path) if metric in row]
    return [row["timesteps"] for row in rows], [row[metric] for row in rows]


def smooth(values: Sequence[float], window: int) -> list[float]:
    """Trailing moving average over `window` points (the first points average fewer)."""
    if window < 1:
        raise ValueError(f"window must be >= 1, got {window}")
    out: list[float] = []
    total = 0.0
    for i, value in enumerate(values):
        total += value
        if i >= window:
            total -= values[i - window]
        out.append(total / min(i + 1, window))
    return out


def plot_training_curves(curves: Sequence[Curve], metrics: Sequence[str],
                         path: str | os.PathLike, *, title: str, window: int = 5,
                         columns: int = 2, labels: Mapping[str, str] | None = None) -> Path:
    """One panel per metric, one line per curve (values smoothed over `window` rollouts).

    Writes the PNG to `path` atomically and returns it. ValueError when `curves` or `metrics`
    is empty, or a curve's CSV has none of a metric's values (a typo, or a run that never
    finished an episode).
    """
    from matplotlib.figure import Figure  # lazy: importing the package needs no matplotlib

    if not curves or not metrics:
        raise ValueError("plot_training_curves needs at least one curve and one metric")
    names = {**CURVE_LABELS, **(labels or {})}
    rows = math.ceil(len(metrics) / columns)
    width = min(columns, len(metrics))
    fig = Figure(figsize=(PANEL_SIZE[0] * width, PANEL_SIZE[1] * rows + 0.6), dpi=DPI)
    axes = fig.subplots(rows, width, squeeze=False).ravel()
    for ax, metric in zip(axes, metrics, strict=False):
        for index, curve in enumerate(curves):
            steps, values = read_curve(curve.path, metric)
            if not values:
                raise ValueError(f"{curve.path} has no values of {metric!r}")
            ax.plot([s / 1e6 for s in steps], smooth(values, window), label=curve.label,
                    color=f"C{index % 10}", linestyle="--" if curve.dashed else "-")
        ax.set_xlabel("agent-steps (millions)")
        ax.set_ylabel(names.get(metric, metric))
        ax.grid(True, alpha=0.3)
    for ax in axes[len(metrics):]:
        ax.set_visible(False)
    axes[0].legend(fontsize="small")
    fig.suptitle(title)
    fig.tight_layout()
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=DPI)
    return write_atomic(path, buffer.getvalue())
