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
Copies are atomic; files already identical in the copy are not rewritten.
"""

from __future__ import annotations

import argparse
import filecmp
import json
import shutil
import sys
from collections.abc import Sequence
from pathlib import Path

RUN_FOLDERS = ("runs", "return_runs")


def _runs(experiment: Path) -> list[Path]:
    """Every run folder of the experiment (and of its families) that holds a model.zip."""
    return sorted(model.parent for folder in RUN_FOLDERS
                  for model in [*experiment.glob(f"{folder}/*/model.zip"),
                                *experiment.glob(f"*/{folder}/*/model.zip")])


def _copy(source: Path, target: Path, compact: bool = False) -> Path | None:
    """`source` copied atomically to `target`; None when `target` is already identical.

    With `compact` the JSON of `source` is written without indentation (the same values, a
    third of the size: the evaluation rows).
    """
    from mapf_env.files import write_atomic

    data = source.read_bytes()
    if compact:
        data = json.dumps(json.loads(data), separators=(",", ":")).encode("utf-8")
    if target.is_file() and target.read_bytes() == data:
        return None
    target.parent.mkdir(parents=True, exist_ok=True)
    return write_atomic(target, data)


def snapshot(experiment: str | Path, target: str | Path) -> list[Path]:
    """Copy the resumable small outputs of `experiment` into `target` (module docstring).

    Returns the files written. ValueError when `experiment` has no budget.json (not an
    experiment folder) or `target` is inside it.
    """
    from sb3_ext.model_files import write_policy_zip
    from sb3_ext.runs import CONFIG_FILE, MODEL_FILE

    experiment, target = Path(experiment), Path(target)
    if not (experiment / "budget.json").is_file():
        raise ValueError(f"{experiment}: not an experiment folder (no budget.json; "
                         "mapf-experiment --out)")
    if target.resolve().is_relative_to(experiment.resolve()):
        raise ValueError(f"target {target} must lie outside the experiment folder {experiment}")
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
            stale.unlink()  # assembled into its controller's file since the last snapshot
    for run in _runs(experiment):
        relative = run.relative_to(experiment)
        written.append(_copy(run / CONFIG_FILE, target / relative / CONFIG_FILE))
        model = target / relative / MODEL_FILE
        slim = write_policy_zip(run / MODEL_FILE, model.with_suffix(".zip.new"))
        if model.is_file() and filecmp.cmp(slim, model, shallow=False):
            slim.unlink()
            continue
        written.append(Path(shutil.move(slim, model)))
    return [path for path in written if path is not None]


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; returns the exit status."""
    parser = argparse.ArgumentParser(prog="python -m mapf_experiment.snapshot",
                                     description=__doc__.splitlines()[0])
    parser.add_argument("experiment", help="the experiment folder (mapf-experiment --out)")
    parser.add_argument("target", help="the folder to copy into (created if needed)")
    args = parser.parse_args(argv)
    try:
        written = snapshot(args.experiment, args.target)
    except (OSError, ValueError) as error:
        print(f"snapshot: error: {error}", file=sys.stderr)
        return 2
    print(f"snapshot: {len(written)} files written to {args.target}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
