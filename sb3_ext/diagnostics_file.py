"""The run folder's ``diagnostics.csv``: written and read without SB3 or torch.

`sb3_ext.diagnostics.TrainingDiagnostics` writes one row per PPO rollout (``timesteps``
first, then the other keys sorted, a value a row lacks left empty); anything that plots or
compares runs (`mapf_experiment.training_curves`, `benchmarks/bench_large_n.py`) reads it here,
so that plotting needs neither SB3 nor torch.
"""

from __future__ import annotations

import csv
import io
import math
from pathlib import Path
from typing import Any

from mapf_common.files import write_atomic

DIAGNOSTICS_FILE = "diagnostics.csv"
"""The CSV in a run folder, one row per rollout."""


def write_diagnostics(path: str | Path, rows: list[dict[str, float]]) -> Path:
    """Write `rows` as a CSV atomically: ``timesteps`` first, then the other keys sorted."""
    keys = sorted({key for row in rows for key in row} - {"timesteps"})
    text = io.StringIO()
    writer = csv.DictWriter(text, fieldnames=["timesteps", *keys], restval="",
                            lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    return write_atomic(Path(path), text.getvalue().encode("utf-8"))


def read_diagnostics(path: str | Path) -> list[dict[str, float]]:
    """The rows of a diagnostics CSV as floats (empty cells left out).

    ValueError names the file and the cell if one is not a number (not a file this wrote).
    """
    rows: list[dict[str, float]] = []
    with open(path, newline="", encoding="utf-8") as handle:
        for line, row in enumerate(csv.DictReader(handle), start=2):
            parsed: dict[str, Any] = {}
            for key, cell in row.items():
                if cell in ("", None):
                    continue
                try:
                    parsed[key] = float(cell)
                except (TypeError, ValueError) as error:
                    raise ValueError(f"{path}: line {line}, column {key!r}: {cell!r} is not "
                                     "a number") from error
            if not math.isfinite(parsed.get("timesteps", math.nan)):
                raise ValueError(f"{path}: line {line} has no timesteps")
            rows.append(parsed)
    return rows
