r"""An experiment's evaluation rows rebuilt from its published ``sweep_rows.csv``.

    python -m mapf_experiment.published_rows docs/experiment/families experiments/families

The published results of an experiment (``mapf_experiment.readme_tables.publish``: its
results/ files, per family for a budget with families) hold every evaluation row in
``sweep_rows.csv``. This writes them back as the experiment's per-controller row files
``eval/sweep/<controller>[_seed<s>].json`` (named by `mapf_experiment.labels.rows_name`), so
that ``mapf-experiment --out EXPERIMENT`` over a snapshot (`mapf_experiment.snapshot`, which
holds the policies) evaluates only what the published results lack (e.g. controllers added to
the sweep since) instead of every controller again. A row file that exists is never
overwritten; values are read back with their types (counts and seeds as ints, metrics as
floats: Python's CSV writes floats exactly, so the rows are those the experiment wrote).
"""

from __future__ import annotations

import argparse
import csv
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from mapf_common.command_line import command
from mapf_common.files import write_atomic
from mapf_experiment.labels import rows_name

INTEGER_COLUMNS = frozenset({"n_agents", "episode", "seed", "train_seed"})
TEXT_COLUMNS = frozenset({"controller", "h_mode"})
ROWS_FILE = "sweep_rows.csv"


def _value(column: str, text: str) -> Any:
    if text == "":
        return None
    if column in INTEGER_COLUMNS:
        return int(text)
    if column in TEXT_COLUMNS:
        return text
    return float(text)


def read_published_rows(path: str | Path) -> list[dict[str, Any]]:
    """The rows of a published ``sweep_rows.csv``, with their types."""
    with open(path, newline="", encoding="utf-8") as file:
        return [{column: _value(column, text) for column, text in row.items()}
                for row in csv.DictReader(file)]


def restore_rows(published: str | Path, experiment: str | Path) -> list[Path]:
    """Write the row files of `experiment` from the published results in `published`.

    `published` is a folder with ``sweep_rows.csv``, or, for a budget with families, with one
    sub-folder per family holding it (then written to ``experiment/<family>/eval/sweep/``).
    Returns the files written. ValueError when `experiment` is no experiment folder (no
    budget.json) or `published` holds no ``sweep_rows.csv``.
    """
    published, experiment = Path(published), Path(experiment)
    if not (experiment / "budget.json").is_file():
        raise ValueError(f"{experiment}: not an experiment folder (no budget.json; "
                         "mapf-experiment --out)")
    sources = ([published / ROWS_FILE] if (published / ROWS_FILE).is_file() else
               sorted(published.glob(f"*/{ROWS_FILE}")))
    if not sources:
        raise ValueError(f"{published}: no {ROWS_FILE} (in the folder or its family folders)")
    written = []
    for source in sources:
        family = source.parent.relative_to(published)
        groups: dict[tuple[str, int | None], list[dict[str, Any]]] = {}
        for row in read_published_rows(source):
            groups.setdefault((row["controller"], row.get("train_seed")), []).append(row)
        folder = experiment / family / "eval" / "sweep"
        for (label, seed), rows in groups.items():
            target = folder / f"{rows_name(label, seed)}.json"
            if target.exists():
                continue
            folder.mkdir(parents=True, exist_ok=True)
            written.append(write_atomic(target, json.dumps(
                rows, separators=(",", ":")).encode("utf-8")))
    return written


@command("python -m mapf_experiment.published_rows")
def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; returns the exit status."""
    parser = argparse.ArgumentParser(prog="python -m mapf_experiment.published_rows",
                                     description=__doc__.splitlines()[0])
    parser.add_argument("published", help="the published results (docs/experiment/<budget>)")
    parser.add_argument("experiment", help="the experiment folder to resume (a snapshot)")
    args = parser.parse_args(argv)
    written = restore_rows(args.published, args.experiment)
    print(f"published_rows: {len(written)} row files written to {args.experiment}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
