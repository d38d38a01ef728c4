"""mapf_common.provenance: the commit and dirty flag recorded with runs and results."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest

from mapf_common import provenance as prov

needs_git = pytest.mark.skipif(shutil.which("git") is None, reason="git is not installed")


def _git(root: Path, *args: str) -> str:
    return subprocess.run(["git", "-C", str(root), "-c", "user.name=t", "-c",
                           "user.email=t@example.org", *args], check=True, capture_output=True,
                          text=True).stdout.strip()


@pytest.fixture
def repo(tmp_path: Path) -> Path:
    """A repository with the package folders and a README, all committed."""
    root = tmp_path / "repo"
    for package in prov.PACKAGES:
        (root / package).mkdir(parents=True)
        (root / package / "__init__.py").write_text("x = 1\n")
    (root / "README.md").write_text("readme\n")
    _git(root.parent, "init", "-q", str(root))
    _git(root, "add", "-A")
    _git(root, "commit", "-q", "-m", "init")
    return root


@needs_git
def test_a_clean_checkout_records_its_commit(repo: Path) -> None:
    assert prov.source_revision(repo) == (_git(repo, "rev-parse", "HEAD"), False)
    record = prov.provenance(repo)
    assert record == {"version": prov.package_version(), "commit": _git(repo, "rev-parse",
                                                                       "HEAD"),
                      "dirty": False}
    assert prov.describe(record).endswith("(clean), mapf-env " + record["version"])


@needs_git
def test_dirty_means_changed_tracked_files_in_the_packages(repo: Path) -> None:
    (repo / "README.md").write_text("edited\n")  # outside the packages: not dirty
    (repo / "sb3_ext" / "new.py").write_text("y = 2\n")  # untracked: not dirty
    assert prov.source_revision(repo)[1] is False
    (repo / "sb3_ext" / "__init__.py").write_text("x = 2\n")
    assert prov.source_revision(repo)[1] is True
    _git(repo, "add", "sb3_ext/__init__.py")  # staged but not committed: still dirty
    assert prov.source_revision(repo)[1] is True
    assert "uncommitted changes" in prov.describe(prov.provenance(repo))


@needs_git
def test_no_checkout_gives_unknown(repo: Path, tmp_path: Path,
                                   monkeypatch: pytest.MonkeyPatch) -> None:
    plain = tmp_path / "wheel"  # an installed copy: no .git
    shutil.copytree(repo / "mapf_env", plain / "mapf_env")
    assert prov.source_revision(plain) == ("unknown", "unknown")
    inside = repo / "venv" / "site-packages"  # inside another repository, not its top
    (inside / ".git").mkdir(parents=True)
    assert prov.source_revision(inside) == ("unknown", "unknown")
    monkeypatch.setenv("PATH", str(tmp_path / "no-bin"))  # git missing
    assert prov.source_revision(repo) == ("unknown", "unknown")
    record = prov.provenance(repo)
    assert record["commit"] == record["dirty"] == "unknown" and record["version"]
    assert prov.describe(record).startswith("commit unknown, mapf-env")
    assert prov.describe(None) == "source revision not recorded"


@needs_git
def test_this_checkout(monkeypatch: pytest.MonkeyPatch) -> None:
    root = prov.source_root()
    if not (root / ".git").exists():
        pytest.skip("the packages are not in a git checkout here")
    commit, dirty = prov.source_revision()
    assert commit == _git(root, "rev-parse", "HEAD") and isinstance(dirty, bool)
    monkeypatch.setenv("GIT_DIR", "/nonexistent")  # ignored: git is asked about the root
    assert prov.source_revision()[0] == commit


def test_source_version_is_the_distributions() -> None:
    """`SOURCE_VERSION` (``mapf_env.__version__``) is pyproject.toml's version."""
    import re

    import mapf_env

    text = (prov.source_root() / "pyproject.toml").read_text()
    assert re.search(r'^version = "([^"]+)"', text, re.M)[1] == prov.SOURCE_VERSION
    assert mapf_env.__version__ == prov.SOURCE_VERSION
