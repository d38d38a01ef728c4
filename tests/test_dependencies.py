"""The dependency direction between our packages, checked on the import statements.

mapf_env → nothing of ours; wm_encoder → mapf_env only in collect.py (data collection) and
for the shared helpers in `SHARED`; sb3_ext may import both.
"""

from __future__ import annotations

import ast
import pathlib

ROOT = pathlib.Path(__file__).resolve().parents[1]
OURS = ("mapf_env", "wm_encoder", "sb3_ext")
SHARED = frozenset({"mapf_env.provenance"})  # helpers of every package (no env code)


def _imported_packages(path: pathlib.Path) -> set[str]:
    names: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            names.update(alias.name.split(".")[0] for alias in node.names
                         if alias.name not in SHARED)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0 \
                and node.module not in SHARED:
            names.add(node.module.split(".")[0])
    return names & set(OURS)


def _imports_by_file(package: str) -> dict[str, set[str]]:
    return {str(p.relative_to(ROOT)): _imported_packages(p) - {package}
            for p in sorted((ROOT / package).rglob("*.py"))}


def test_mapf_env_imports_nothing_of_ours() -> None:
    assert all(not deps for deps in _imports_by_file("mapf_env").values())


def test_wm_encoder_imports_mapf_env_only_to_collect() -> None:
    offenders = {f: deps for f, deps in _imports_by_file("wm_encoder").items()
                 if deps and (f != "wm_encoder/collect.py" or deps != {"mapf_env"})}
    assert not offenders, offenders
