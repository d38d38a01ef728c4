"""The ``mapf-plot`` command: figures of evaluation folders and of training runs.

    mapf-plot eval eval/heuristic eval/orca eval/ippo --out success.png
    mapf-plot eval eval/ippo --metric collisions_per_agent --out collisions.png
    mapf-plot curves runs/ippo runs/mappo --out learning.png
    mapf-plot curves runs/ippo --metric mapf/return_per_agent diag/log_std --out diag.png

``eval`` draws one metric of the ``summary.json`` of one or more ``mapf-eval --out`` folders
against the number of agents, one line per controller with its 95% interval
(`mapf_experiment.figures.plot_vs_agents`); a controller name found in several folders is
labelled with its folder's name as well. ``curves`` draws training curves from the
``diagnostics.csv`` of one or more ``mapf-train --out`` runs, one panel per metric and one line
per run (`mapf_experiment.training_curves.plot_training_curves`); a metric is a column of the
CSV, and a bare name (``agent_success``) means its ``mapf/`` column.

Every input is checked before anything is drawn or written: a folder that does not exist, one
without its ``summary.json`` / ``diagnostics.csv``, an unknown metric (the line lists the
allowed ones) or an ``--out`` whose folder does not exist is one ``mapf-plot: error: ...`` line
on stderr and exit status 2 (`mapf_common.command_line`). The PNG is written atomically
(`mapf_common.files.write_atomic`).
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from mapf_common.command_line import command
from mapf_common.files import check_writable_target
from wm_encoder.cli import WORLD_MODEL

SUMMARY_FILE = "summary.json"
"""The file of a ``mapf-eval --out`` folder that ``mapf-plot eval`` reads."""

EVAL_METRIC = "agent_success_collision_free"
"""``mapf-plot eval``'s default metric."""

CURVE_METRICS = ("mapf/agent_success", "mapf/agent_success_collision_free")
"""``mapf-plot curves``' default metrics."""


def plot_parser() -> argparse.ArgumentParser:
    """The argument parser of ``mapf-plot``."""
    parser = argparse.ArgumentParser(
        prog="mapf-plot", description="Plot mapf-eval results against the number of agents, "
                                      "or the training curves of mapf-train runs.")
    commands = parser.add_subparsers(dest="what", required=True, metavar="{eval,curves}")
    evals = commands.add_parser(
        "eval", formatter_class=argparse.ArgumentDefaultsHelpFormatter,
        help="a metric vs the number of agents, one line per controller",
        description="A metric of mapf-eval --out folders (their summary.json) against the "
                    "number of agents, one line per controller.")
    evals.add_argument("folders", nargs="+", metavar="DIR", help="mapf-eval --out folders")
    evals.add_argument("--metric", default=EVAL_METRIC, help="a metric of the summaries")
    evals.add_argument("--out", required=True, metavar="FIG.png", help="the PNG to write")
    curves = commands.add_parser(
        "curves", formatter_class=argparse.ArgumentDefaultsHelpFormatter,
        help="training curves of runs, one line per run",
        description="Training curves of mapf-train --out runs (their diagnostics.csv): one "
                    "panel per metric, one line per run.")
    curves.add_argument("runs", nargs="+", metavar="RUN", help="mapf-train --out folders")
    curves.add_argument("--metric", nargs="+", default=None, dest="metrics", metavar="NAME",
                        help="diagnostics.csv columns (a bare name means its mapf/ column; "
                             "default: " + " and ".join(CURVE_METRICS) + ", those the runs "
                             "have)")
    curves.add_argument("--window", type=int, default=5, help="rollouts averaged per point")
    curves.add_argument("--out", required=True, metavar="FIG.png", help="the PNG to write")
    return parser


@command("mapf-plot", extras=(WORLD_MODEL,))
def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``mapf-plot``; returns the exit status."""
    args = plot_parser().parse_args(argv)
    out = _check_out(args.out)
    if args.what == "eval":
        path = plot_eval(args.folders, out, metric=args.metric)
    else:
        path = plot_curves(args.runs, out, metrics=args.metrics, window=args.window)
    print(path)
    return 0


def _check_out(out: str) -> Path:
    """`out` as a path, ValueError when its folder does not exist or it cannot be written."""
    path = Path(out)
    if not path.parent.is_dir():
        raise ValueError(f"--out {out}: the folder {path.parent} does not exist")
    return check_writable_target(path, "file")


def _input_file(folder: str | Path, name: str, maker: str) -> Path:
    """`folder`/`name`; ValueError when the folder or the file is missing."""
    folder = Path(folder)
    if not folder.is_dir():
        raise ValueError(f"{folder}: no such folder")
    path = folder / name
    if not path.is_file():
        raise ValueError(f"{folder} has no {name} (made by {maker})")
    return path


def _allowed(names: set[str]) -> str:
    return ", ".join(sorted(names))


def eval_summaries(folders: Sequence[str | Path]) -> list[dict[str, Any]]:
    """The summary rows of `folders`, a controller found in several folders relabelled.

    Such a controller's rows read ``"<controller> (<folder name>)"``, so that each folder keeps
    its own line. ValueError for a missing folder or summary.json, or one that holds no rows.
    """
    per_folder = []
    for folder in folders:
        path = _input_file(folder, SUMMARY_FILE, "mapf-eval --out")
        try:
            rows = json.loads(path.read_text(encoding="utf-8"))
        except json.JSONDecodeError as error:
            raise ValueError(f"{path}: not JSON ({error})") from error
        if not isinstance(rows, list) or not rows or not all(isinstance(r, dict) for r in rows):
            raise ValueError(f"{path} holds no summary rows (a list of objects)")
        per_folder.append((Path(folder), rows))
    seen: dict[Any, set[Path]] = {}
    for folder, rows in per_folder:
        for row in rows:
            seen.setdefault(row.get("controller"), set()).add(folder)
    return [{**row, "controller": f"{row.get('controller')} ({folder.name or folder})"}
            if len(seen[row.get("controller")]) > 1 else row
            for folder, rows in per_folder for row in rows]


def summary_metrics(rows: Sequence[dict[str, Any]]) -> set[str]:
    """The metrics every row has: the keys with a ``_low`` and ``_high`` interval beside."""
    return set.intersection(*({key for key in row if f"{key}_low" in row
                               and f"{key}_high" in row} for row in rows))


def plot_eval(folders: Sequence[str | Path], out: str | Path, *,
              metric: str = EVAL_METRIC) -> Path:
    """Plot `metric` of the eval `folders` against the number of agents into `out` (a PNG)."""
    from mapf_experiment.figures import plot_vs_agents
    from mapf_experiment.stats import METRIC_RANGES

    rows = eval_summaries(folders)
    allowed = summary_metrics(rows)
    if metric not in allowed:
        raise ValueError(f"unknown metric {metric!r}; the summaries have: {_allowed(allowed)}")
    label = metric.replace("_", " ")
    ylim = (0.0, 1.0) if METRIC_RANGES.get(metric) == (0.0, 1.0) else None
    return plot_vs_agents(rows, metric, out, title=f"{label} vs number of agents",
                          ylabel=label, ylim=ylim)


def plot_curves(runs: Sequence[str | Path], out: str | Path, *,
                metrics: Sequence[str] | None = None, window: int = 5) -> Path:
    """Plot `metrics` of the training `runs` (their diagnostics.csv) into `out` (a PNG).

    `metrics` None: those of `CURVE_METRICS` that every run has (runs trained before the
    collision-free success was logged have only ``mapf/agent_success``).
    """
    from mapf_experiment.training_curves import Curve, plot_training_curves
    from sb3_ext.diagnostics_file import DIAGNOSTICS_FILE, read_diagnostics

    if window < 1:
        raise ValueError(f"--window must be >= 1, got {window}")
    paths = [_input_file(run, DIAGNOSTICS_FILE, "mapf-train --out") for run in runs]
    columns = set.intersection(*({key for row in read_diagnostics(path) for key in row}
                                 for path in paths)) - {"timesteps"}
    if metrics is None:
        metrics = [metric for metric in CURVE_METRICS if metric in columns] or CURVE_METRICS[:1]
    chosen = []
    for metric in metrics:
        name = metric if metric in columns else f"mapf/{metric}"
        if name not in columns:
            raise ValueError(f"unknown metric {metric!r}; the runs' diagnostics.csv have: "
                             f"{_allowed(columns)}")
        chosen.append(name)
    names = [Path(run).name or str(run) for run in runs]
    labels = names if len(set(names)) == len(names) else [str(run) for run in runs]
    curves = [Curve(label, path) for label, path in zip(labels, paths, strict=True)]
    return plot_training_curves(curves, chosen, out, title="training curves", window=window)


if __name__ == "__main__":
    raise SystemExit(main())
