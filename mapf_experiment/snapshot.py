r"""A resumable copy of an experiment's small outputs, for git or another machine.

    python -m mapf_experiment.snapshot /work/exp-families experiments/families

copies, from the experiment folder of `mapf_experiment.pipeline.run_experiment`, what lets
``mapf-experiment --budget <name> --out <copy>`` carry on elsewhere without redoing finished
work, and nothing that is large or can be remade cheaply:

- ``budget.json`` and ``timings.json``;
- the frozen encoders ``world_model/encoder_*.pt`` (the world-model policies need them);
- every finished run (``runs/*/``, ``return_runs/*/``, also inside the family folders of a
  budget with families): its ``config.json`` and its ``model.zip`` without the optimizer
  state (`sb3_ext.model_files.write_policy_zip`), which evaluation and the pipeline's
  "already trained" check read as the original;
- the evaluation rows ``eval/**/*.json`` (finished controllers and cached parts; a part
  the experiment has since assembled into its controller's file is removed from the copy),
  written as compact JSON (the same values, a third of the size).

Left out: the world-model data (collected again in seconds from its seed), the autoencoder
checkpoints, training checkpoints, TensorBoard logs, videos, task logs and results (written
again from the rows). An unfinished run is left out too, so it trains again from scratch.
Copies are atomic; files already identical in the copy are not rewritten. The copy is
written like any output folder (`mapf_common.files`, `mapf_common.folder_lock`): it is locked while
written, a device, FIFO or folder where a file goes is refused, and so is a symlink inside
it that leads out of it (a copy checked out from git may hold one).
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path

from mapf_common.command_line import command, require_modules
from mapf_common.files import check_confined, check_writable_target, write_atomic
from mapf_common.folder_lock import folder_lock
from sb3_ext.cli import RL
from wm_encoder.cli import WORLD_MODEL

RUN_FOLDERS = ("runs", "return_runs")


def _runs(experiment: Path) -> list[Path]:
    """Every run folder of the experiment (and of its families) that holds a model.zip."""
    return sorted(model.parent for folder in RUN_FOLDERS
                  for model in [*experiment.glob(f"{folder}/*/model.zip"),
                                *experiment.glob(f"*/{folder}/*/model.zip")])


def _write(target: Path, data: bytes) -> Path | None:
    """`data` written atomically to `target` (`write_atomic`); None when already identical.

    Only a regular file (not a symlink) is compared, so that a planted link is refused by
    the writer rather than read.
    """
    if target.is_file() and not target.is_symlink() and target.read_bytes() == data:
        return None
    return write_atomic(target, data)


def _copy(source: Path, target: Path, compact: bool = False) -> Path | None:
    """`source` copied atomically to `target`; None when `target` is already identical.

    With `compact` the JSON of `source` is written without indentation (the same values, a
    third of the size: the evaluation rows).
    """
    data = source.read_bytes()
    if compact:
        data = json.dumps(json.loads(data), separators=(",", ":")).encode("utf-8")
    return _write(target, data)


def snapshot(experiment: str | Path, target: str | Path) -> list[Path]:
    """Copy the resumable small outputs of `experiment` into `target` (module docstring).

    Returns the files written. ValueError when `experiment` has no budget.json (not an
    experiment folder) or `target` is inside it; `mapf_common.files.UnsafeTargetError` when
    `target` is not a folder or something in it must not be written (module docstring).
    """
    check_writable_target(target, kind="folder")  # '' included: Path('') is the current folder
    experiment, target = Path(experiment), Path(target)
    if not (experiment / "budget.json").is_file():
        raise ValueError(f"{experiment}: not an experiment folder (no budget.json; "
                         "mapf-experiment --out)")
    if target.resolve().is_relative_to(experiment.resolve()):
        raise ValueError(f"target {target} must lie outside the experiment folder {experiment}")
    with folder_lock(target):
        return _snapshot(experiment, target)


def _snapshot(experiment: Path, target: Path) -> list[Path]:
    """`snapshot`'s copying, with `target` locked."""
    from sb3_ext.model_files import policy_zip_bytes
    from sb3_ext.runs import CONFIG_FILE, MODEL_FILE

    written = []
    files = [experiment / "budget.json", experiment / "timings.json",
             *sorted((experiment / "world_model").glob("encoder_*.pt"))]
    rows = [*sorted(experiment.glob("eval/**/*.json")),
            *sorted(experiment.glob("*/eval/**/*.json"))]
    for source in [*files, *rows]:
        if source.is_file():
            written.append(_copy(source, target / source.relative_to(experiment),
                                 compact=source in rows))
    for stale in [*target.glob("eval/sweep/parts/*.json"),
                  *target.glob("*/eval/sweep/parts/*.json")]:
        if not (experiment / stale.relative_to(target)).is_file():
            check_confined(stale)  # never delete through a symlink leading out of the copy
            stale.unlink()  # assembled into its controller's file since the last snapshot
    for run in _runs(experiment):
        relative = run.relative_to(experiment)
        written.append(_copy(run / CONFIG_FILE, target / relative / CONFIG_FILE))
        written.append(_write(target / relative / MODEL_FILE,
                              policy_zip_bytes(run / MODEL_FILE)))
    return [path for path in written if path is not None]


@command("snapshot", extras=(WORLD_MODEL, RL))
def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; returns the exit status (2 with one line on stderr for an error)."""
    parser = argparse.ArgumentParser(prog="python -m mapf_experiment.snapshot",
                                     description=__doc__.splitlines()[0])
    parser.add_argument("experiment", help="the experiment folder (mapf-experiment --out)")
    parser.add_argument("target", help="the folder to copy into (created if needed)")
    args = parser.parse_args(argv)
    require_modules("torch", "stable_baselines3")  # the slim model zips: one line if missing
    written = snapshot(args.experiment, args.target)
    print(f"snapshot: {len(written)} files written to {args.target}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
