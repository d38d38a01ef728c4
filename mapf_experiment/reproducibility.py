"""What must be identical between two runs of one budget, however they were run.

The promise (docs/files.md, "Reproducibility"): an experiment's results are a function of
its budget and seeds, and of the code and the machine, not of the executor, the number of
workers or where it was killed and resumed. `differences` checks it for two experiment
folders, file by file:

- byte for byte: every file under ``eval/``, ``results/`` (except ``provenance.json``, which
  holds the time of day's process), ``videos/`` and ``world_model/data/``, budget.json, each
  frozen encoder, each run's ``config.json`` and ``vecnormalize.json``;
- results.md up to its "## Source" section (the source names this process);
- of each run's model.zip the entries that hold what was learnt and how (``policy.pth``,
  ``pytorch_variables.pth``, ``mapf_run.json``), not SB3's "data" entry, which records the
  wall-clock start time and the TensorBoard folder.

Left out by design: ``timings.json``, ``logs/``, TensorBoard event files (wall times),
training checkpoints and diagnostics (an interrupted run's checkpoints are of its
interrupted attempt), the autoencoders' own folders (their log holds throughput).

Both folders must have been written at the same path (run one, move it away, run the other
where it was) to compare byte for byte: paths are recorded in config.json, in the encoders
and in results.md; `differences` replaces ``str(a)`` and ``str(b)`` by one placeholder in
both, which makes folders at different paths comparable but for the sha256 of the encoders
(whose bytes record the data's path) that the WM-MAPPO runs' config.json and model record
hold. A folder moved after it was written (the reference of
``benchmarks/bench_interruptions.py``) keeps the path it was written at.
"""

from __future__ import annotations

import zipfile
from pathlib import Path

BYTE_FOLDERS = ("eval", "results", "videos", "world_model/data")
"""Folders (also inside a family folder) compared file by file, byte for byte."""
NOT_COMPARED = ("results/provenance.json",)
"""Files inside `BYTE_FOLDERS` that differ by design."""
MODEL_ENTRIES = ("policy.pth", "pytorch_variables.pth", "mapf_run.json")
"""The model zip entries compared (SB3's "data" holds the start time)."""
RUN_FILES = ("config.json", "vecnormalize.json")
"""Run folder files compared besides the model."""


def _roots(folder: Path) -> list[Path]:
    """The experiment folder and its family folders (those holding a runs/ or eval/)."""
    return [folder, *sorted(p for p in folder.iterdir() if p.is_dir()
                            and ((p / "eval").is_dir() or (p / "runs").is_dir()))]


def compared_files(folder: str | Path) -> list[str]:
    """The files of `folder` (relative paths) that `differences` compares."""
    folder = Path(folder)
    names: set[Path] = set()
    for root in _roots(folder):
        for sub in BYTE_FOLDERS:
            names |= {p for p in (root / sub).rglob("*") if p.is_file()}
        for runs in ("runs", "return_runs"):
            for run in (root / runs).glob("*"):
                names |= {run / name for name in (*RUN_FILES, "model.zip")
                          if (run / name).is_file()}
        names |= {p for p in (root / "world_model").glob("encoder_*.pt")}
        names |= {p for p in (root / "budget.json", root / "results.md") if p.is_file()}
    relative = {str(p.relative_to(folder)) for p in names}
    return sorted(name for name in relative
                  if not any(name.endswith(skip) for skip in NOT_COMPARED))


def _model_entries(path: Path) -> dict[str, bytes]:
    with zipfile.ZipFile(path) as archive:
        return {name: archive.read(name) for name in MODEL_ENTRIES
                if name in archive.namelist()}


def _normalized(data: bytes, folders: tuple[Path, ...]) -> bytes:
    for folder in sorted(folders, key=lambda f: -len(str(f))):  # a/b before a
        data = data.replace(str(folder).encode(), b"<experiment>")
    return data


def differences(a: str | Path, b: str | Path) -> list[str]:
    """The compared files that differ between experiment folders `a` and `b` (module docs).

    Also lists files present in only one of them. Empty when the promise holds.
    """
    a, b = Path(a), Path(b)
    names_a, names_b = compared_files(a), compared_files(b)
    out = [f"only in {a}: {name}" for name in sorted(set(names_a) - set(names_b))]
    out += [f"only in {b}: {name}" for name in sorted(set(names_b) - set(names_a))]
    for name in sorted(set(names_a) & set(names_b)):
        path_a, path_b = a / name, b / name
        if name.endswith("model.zip"):
            entries_a, entries_b = _model_entries(path_a), _model_entries(path_b)
            differing = sorted(entry for entry in {*entries_a, *entries_b}
                               if entries_a.get(entry) != entries_b.get(entry))
            if differing:
                out.append(f"differs: {name} ({', '.join(differing)})")
            continue
        data_a, data_b = (_normalized(path.read_bytes(), (a, b)) for path in (path_a, path_b))
        if name.endswith("results.md"):
            data_a, data_b = data_a.split(b"## Source")[0], data_b.split(b"## Source")[0]
        if data_a != data_b:
            out.append(f"differs: {name}")
    return out
