"""Which code wrote an experiment's results and trained its policies.

A resumed experiment may hold policies trained by older code: results.md's "Source" section
and ``results/provenance.json`` say which commit wrote the results and which commits trained
the policies (`mapf_common.provenance`, read from each run's config.json), with the dirty flag
of each.
"""

from __future__ import annotations

import json
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from mapf_common.provenance import describe, provenance

PROVENANCE_FILE = "provenance.json"
"""The record's file, in out/results/."""


def experiment_provenance(out: Path, runs: Iterable[Path] = ()) -> dict[str, Any]:
    """The code behind an experiment's results: the provenance of this process and of each run.

    ``{"results": provenance of this process, "runs": [{"run": folder relative to out,
    "provenance": ..., "resumes": [...]}, ...]}``, the runs' entries read from their config.json
    (None where not recorded: a run trained by a version that did not record it, or no readable
    config.json).
    """
    entries = []
    for run_dir in sorted({Path(run) for run in runs}):
        try:
            data = json.loads((run_dir / "config.json").read_text(encoding="utf-8"))
        except (OSError, ValueError):
            data = {}
        resumes = data.get("resumes") if isinstance(data, dict) else None
        name = run_dir.relative_to(out) if run_dir.is_relative_to(out) else run_dir
        entries.append({"run": str(name), "provenance": data.get("provenance"),
                        "resumes": [r.get("provenance") for r in resumes or []
                                    if isinstance(r, dict)]})
    return {"results": provenance(), "runs": entries}


def training_segments(record: dict[str, Any]) -> list[dict[str, Any] | None]:
    """The provenance of every training segment of the record's runs (None: not recorded).

    A run trained in one go is one segment; each resume adds one.
    """
    return [segment if isinstance(segment, dict) else None
            for run in record.get("runs") or []
            for segment in [run.get("provenance"), *(run.get("resumes") or [])]]


def source_lines(record: dict[str, Any] | None) -> list[str]:
    """Markdown list items saying which code wrote the results and trained the policies.

    `record` is `experiment_provenance`'s record (None: not recorded).
    """
    if not isinstance(record, dict):
        return ["- Source revision: not recorded (these results were written before the "
                "commit and dirty flag were recorded; see Versions)."]
    lines = [f"- Results written by {describe(record.get('results'))}."]
    counts: dict[str, int] = {}
    for segment in training_segments(record):
        text = (f"trained by {describe(segment)}" if segment is not None
                else "trained by a version that did not record its source revision")
        counts[text] = counts.get(text, 0) + 1
    lines += [f"- Policies {text}: {n} training segment{'s' * (n != 1)}."
              for text, n in sorted(counts.items())]
    return lines
