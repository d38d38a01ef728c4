"""Which source code produced a file.

The record holds the git commit, whether it had uncommitted changes, and the package version.

`provenance` is recorded in every run's config.json (``mapf-train``), in every world-model
checkpoint (``wm_encoder.training``) and in the experiment's results (``mapf-experiment``), so
that a result can be traced to the code that made it, and a table made by older code can be
told from one made by the current code.

It asks git about the folder that holds the five packages (``mapf_common``, ``mapf_env``,
``wm_encoder``, ``sb3_ext``, ``mapf_experiment``), and only when that folder is itself the top
of a git working tree (a clone or a worktree). An installed wheel lives in ``site-packages``,
which may sit inside some other repository (a virtual environment in a project): git is not
asked there, and neither when git is missing, fails or takes longer than a few seconds. Then
``commit`` and ``dirty`` are ``"unknown"``; ``version`` (the installed distribution's, else
`SOURCE_VERSION`) is always there.

``dirty`` is True when a tracked file under one of the package folders differs from the
commit (staged or not); untracked files, and changes outside the packages (tests, docs,
README), do not count: they do not change what the code computes.
"""

from __future__ import annotations

import importlib.metadata
import os
import subprocess
from pathlib import Path
from typing import Any

PACKAGES = ("mapf_common", "mapf_env", "wm_encoder", "sb3_ext", "mapf_experiment")
"""The package folders whose tracked files decide ``dirty``."""
SOURCE_VERSION = "0.1.0"
"""The version of this source tree, as pyproject.toml gives it (tested): what
`package_version` reports where the distribution is not installed, and ``mapf_env.__version__``."""
UNKNOWN = "unknown"
_GIT_TIMEOUT_S = 10.0


def source_root() -> Path:
    """The folder holding the packages (the repository root in a checkout)."""
    return Path(__file__).resolve().parent.parent


def package_version() -> str:
    """The installed ``mapf-env`` distribution's version, else `SOURCE_VERSION`."""
    try:
        return importlib.metadata.version("mapf-env")
    except importlib.metadata.PackageNotFoundError:
        return SOURCE_VERSION


def _git(root: Path, *args: str) -> str | None:
    """The stdout of ``git -C root args`` (stripped), or None if git is missing or fails."""
    # GIT_DIR and friends would point git at another repository than the one at `root`
    environment = {k: v for k, v in os.environ.items() if not k.startswith("GIT_")}
    try:
        result = subprocess.run(["git", "-C", str(root), *args], capture_output=True,
                                text=True, timeout=_GIT_TIMEOUT_S, env=environment,
                                check=False)
    except (OSError, subprocess.SubprocessError):
        return None
    return result.stdout.strip() if result.returncode == 0 else None


def source_revision(root: str | os.PathLike | None = None) -> tuple[str, bool | str]:
    """(commit, dirty) of the checkout at `root` (default `source_root`).

    commit is the full hex sha of HEAD; dirty is True when tracked files under `PACKAGES`
    have uncommitted changes. Both are ``"unknown"`` when `root` is not the top of a git
    working tree or git cannot answer (see the module docstring).
    """
    root = Path(root) if root is not None else source_root()
    if not (root / ".git").exists():  # a folder in a clone, or a file in a worktree
        return UNKNOWN, UNKNOWN
    top = _git(root, "rev-parse", "--show-toplevel")
    if top is None or Path(top).resolve() != root.resolve():
        return UNKNOWN, UNKNOWN
    commit = _git(root, "rev-parse", "--verify", "HEAD")
    status = _git(root, "status", "--porcelain", "--untracked-files=no", "--", *PACKAGES)
    if not commit or status is None:
        return UNKNOWN, UNKNOWN
    return commit, bool(status)


def provenance(root: str | os.PathLike | None = None) -> dict[str, Any]:
    """The package version and `source_revision`, as JSON data.

    ``{"version": ..., "commit": ..., "dirty": ...}``, with ``"unknown"`` where git cannot tell.
    """
    commit, dirty = source_revision(root)
    return {"version": package_version(), "commit": commit, "dirty": dirty}


def describe(record: Any) -> str:
    """One line for people: ``"commit 1a2b3c4d5e6f (clean), mapf-env 0.1.0"``.

    Records lacking fields (older files) say what is missing.
    """
    if not isinstance(record, dict):
        return "source revision not recorded"
    commit, dirty = record.get("commit", UNKNOWN), record.get("dirty", UNKNOWN)
    state = {True: "uncommitted changes", False: "clean"}.get(dirty, "unknown state")
    text = f"commit {commit[:12]} ({state})" if commit != UNKNOWN else "commit unknown"
    return f"{text}, mapf-env {record.get('version', UNKNOWN)}"
