"""The sdist holds the packages and no tests (not a stray half of them)."""

from __future__ import annotations

import pathlib
import subprocess
import sys
import tarfile

ROOT = pathlib.Path(__file__).resolve().parents[1]


def test_the_sdist_holds_the_packages_and_no_tests(tmp_path: pathlib.Path) -> None:
    code = ("import sys; from setuptools import build_meta; "
            "print(build_meta.build_sdist(sys.argv[1]))")
    name = subprocess.run([sys.executable, "-c", code, str(tmp_path)], cwd=ROOT, check=True,
                          capture_output=True, text=True).stdout.strip().splitlines()[-1]
    with tarfile.open(tmp_path / name) as sdist:
        members = [m.name.split("/", 1)[1] for m in sdist.getmembers() if "/" in m.name]
    assert not [m for m in members if m.split("/")[0] == "tests"], members
    for package in ("mapf_env", "wm_encoder", "sb3_ext", "mapf_experiment"):
        assert f"{package}/__init__.py" in members
    assert {"README.md", "LICENSE", "pyproject.toml"} <= set(members)
