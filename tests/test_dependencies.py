"""The dependency direction between our packages, checked on the import statements.

mapf_env → nothing of ours; wm_encoder → the environment only in collect.py (data
collection), and everywhere to mapf_env's generic helpers (`SHARED_HELPERS`: atomic files, the
folder lock, the command-line contract, provenance); sb3_ext may import both. The helpers
never load torch.
"""

from __future__ import annotations

import ast
import pathlib
import subprocess
import sys

ROOT = pathlib.Path(__file__).resolve().parents[1]
OURS = ("mapf_env", "wm_encoder", "sb3_ext")
SHARED_HELPERS = ("mapf_env.files", "mapf_env.folder_lock", "mapf_env.command_line",
                  "mapf_env.provenance")


def _imported_modules(path: pathlib.Path) -> set[str]:
    """Every absolute module an ``import`` or ``from ... import`` of the file names."""
    names: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
    return names


def _imported_packages(path: pathlib.Path, ignore: tuple[str, ...] = ()) -> set[str]:
    return {name.split(".")[0] for name in _imported_modules(path)
            if name not in ignore} & set(OURS)


def _imports_by_file(package: str, ignore: tuple[str, ...] = ()) -> dict[str, set[str]]:
    return {str(p.relative_to(ROOT)): _imported_packages(p, ignore) - {package}
            for p in sorted((ROOT / package).rglob("*.py"))}


def test_mapf_env_imports_nothing_of_ours() -> None:
    assert all(not deps for deps in _imports_by_file("mapf_env").values())


def test_wm_encoder_imports_mapf_env_only_to_collect() -> None:
    offenders = {f: deps for f, deps in _imports_by_file("wm_encoder", SHARED_HELPERS).items()
                 if deps and (f != "wm_encoder/collect.py" or deps != {"mapf_env"})}
    assert not offenders, offenders


def test_shared_helpers_do_not_import_torch() -> None:
    code = (f"import sys; import {', '.join(SHARED_HELPERS)}; "
            "print(sorted(m for m in ('torch', 'tqdm', 'stable_baselines3') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, cwd=ROOT)
    assert out.stdout.strip() == "[]"
