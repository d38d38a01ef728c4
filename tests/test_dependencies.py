"""The dependency direction between our packages, checked on the import statements.

mapf_common (the generic helpers: atomic files, the folder lock, the command-line contract,
provenance, the config-field validator, the file-header check, the lazy package face) →
nothing of ours, and every package may import it; mapf_env → only mapf_common; wm_encoder →
the environment only in collect.py (data collection); sb3_ext may import both; mapf_experiment
sits on top. The helpers load neither torch nor pymunk.
"""

from __future__ import annotations

import ast
import pathlib
import subprocess
import sys

ROOT = pathlib.Path(__file__).resolve().parents[1]
COMMON = "mapf_common"
OURS = (COMMON, "mapf_env", "wm_encoder", "sb3_ext")
PACKAGES = (*OURS, "mapf_experiment")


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


def test_the_common_helpers_import_nothing_of_ours() -> None:
    offenders = {f: deps for f, deps in _imports_by_file(COMMON).items() if deps}
    assert not offenders, offenders


def test_mapf_env_imports_only_the_common_helpers() -> None:
    offenders = {f: deps for f, deps in _imports_by_file("mapf_env").items()
                 if deps - {COMMON}}
    assert not offenders, offenders


def test_wm_encoder_imports_mapf_env_only_to_collect() -> None:
    offenders = {f: deps - {COMMON} for f, deps in _imports_by_file("wm_encoder").items()
                 if deps - {COMMON} and (f != "wm_encoder/collect.py"
                                         or deps - {COMMON} != {"mapf_env"})}
    assert not offenders, offenders


def test_nothing_of_ours_is_above_its_floor() -> None:
    """sb3_ext imports no experiment code, and nothing imports sb3_ext but the experiment."""
    floors = {COMMON: 0, "mapf_env": 1, "wm_encoder": 2, "sb3_ext": 3}
    offenders = {f: sorted(deps) for package, floor in floors.items()
                 for f, deps in _imports_by_file(package).items()
                 if any(floors[dep] > floor for dep in deps if dep in floors)
                 or "mapf_experiment" in {m.split(".")[0] for m in _imported_modules(
                     ROOT / f)}}
    assert not offenders, offenders


def _module_name(path: pathlib.Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _statements_outside_functions(tree: ast.Module) -> list[ast.stmt]:
    """Every statement of a module that is not inside a function.

    These include imports at module level, under ``if TYPE_CHECKING:``, in ``try`` and in class
    bodies.
    """
    out, todo = [], list(tree.body)
    while todo:
        node = todo.pop()
        out.append(node)
        if not isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef | ast.Lambda):
            todo.extend(child for child in ast.iter_child_nodes(node)
                        if isinstance(child, ast.stmt))
    return out


def _top_level_imports(path: pathlib.Path) -> set[str]:
    """Our modules `path` refers to outside its functions.

    That is, at module level and under ``if TYPE_CHECKING:`` (a type-only import still ties the
    two modules into one unit).
    """
    names: set[str] = set()
    for node in _statements_outside_functions(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
            names.update(f"{node.module}.{alias.name}" for alias in node.names)
    return {name for name in names if name.split(".")[0] in PACKAGES}


def _every_import(path: pathlib.Path, modules: set[str]) -> set[str]:
    """Our modules `path` imports anywhere: module level, ``if TYPE_CHECKING:``, functions.

    An import inside a function still ties the two modules into one unit (it only hides the
    circle from the interpreter until the call). Relative imports are resolved against the
    module's package; ``from pkg import name`` is an edge to ``pkg.name`` when that is one of
    our modules, else to ``pkg``.
    """
    name = _module_name(path)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    names: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[:len(package.split(".")) - node.level + 1]
                source = ".".join([*base, *([node.module] if node.module else [])])
            else:
                source = node.module or ""
            for alias in node.names:
                child = f"{source}.{alias.name}"
                names.add(child if child in modules else source)
    return {m for m in names if m in modules}


def _find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One circle of `graph` (a path that ends where it began), or None."""
    state: dict[str, int] = {}  # 1: on the current path, 2: done

    def visit(name: str, path: list[str]) -> list[str] | None:
        state[name] = 1
        for dep in sorted(graph[name]):
            if state.get(dep) == 1:
                return [*path[path.index(dep):], name, dep] if dep in path else [name, dep]
            if dep not in state and (cycle := visit(dep, [*path, name])):
                return cycle
        state[name] = 2
        return None

    for name in sorted(graph):
        if name not in state and (cycle := visit(name, [])):
            return cycle
    return None


def _our_modules() -> dict[str, pathlib.Path]:
    paths = [p for package in PACKAGES for p in (ROOT / package).rglob("*.py")]
    return {_module_name(p): p for p in paths}


def test_no_import_cycles() -> None:
    """No module of ours refers (outside functions) to a module that refers back to it."""
    modules = _our_modules()
    graph = {name: {m for m in _top_level_imports(path) if m in modules and m != name}
             for name, path in modules.items()}
    # a package's __init__ is imported before its submodules; ignore edges into packages
    packages = {name for name, path in modules.items() if path.name == "__init__.py"}
    cycle = _find_cycle({name: deps - packages for name, deps in graph.items()})
    assert cycle is None, " -> ".join(cycle)


def test_no_import_cycles_through_imports_inside_functions() -> None:
    """No circle of modules either when every import counts, inside functions too.

    Edges into a package's ``__init__`` count as well: a module that imports its own package
    for a name closes a circle through the package face, which imports the module.
    """
    modules = _our_modules()
    graph = {name: _every_import(path, set(modules)) - {name} for name, path in modules.items()}
    cycle = _find_cycle(graph)
    assert cycle is None, " -> ".join(cycle)


def test_loading_an_encoder_imports_no_training_code() -> None:
    """``import wm_encoder.export`` loads no training code.

    It loads neither tqdm, matplotlib, TensorBoard nor the training loop beyond what ``import
    torch`` loads itself (torch.hub imports tqdm when installed): file formats live outside the
    trainers (issue #11).
    """
    import subprocess
    import sys

    code = ("import sys, torch; base = set(sys.modules); import wm_encoder.export; "
            "print(sorted(m for m in set(sys.modules) - base if m.split('.')[0] in "
            "('tqdm', 'matplotlib', 'tensorboard') or m == 'wm_encoder.training'))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, cwd=ROOT)
    assert out.stdout.strip() == "[]"


def test_the_common_helpers_load_neither_torch_nor_pymunk() -> None:
    modules = sorted(_module_name(p) for p in (ROOT / COMMON).rglob("*.py"))
    code = (f"import sys; import {', '.join(modules)}; "
            "print(sorted(m for m in ('torch', 'tqdm', 'stable_baselines3', 'pymunk', 'mapf_env') "
            "if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, cwd=ROOT)
    assert out.stdout.strip() == "[]"


TRAINERS = {"wm_encoder.training", "sb3_ext.training"}
"""The training loops: only command lines and the experiment pipeline may import them."""


def test_only_commands_and_the_pipeline_import_a_trainer() -> None:
    allowed = {"wm_encoder.cli", "sb3_ext.cli", "mapf_experiment.pipeline",
               "sb3_ext", "wm_encoder"}  # the package faces resolve names lazily, on use
    paths = [p for package in PACKAGES for p in (ROOT / package).rglob("*.py")]
    offenders = {}
    for path in paths:
        name = _module_name(path)
        imported = {m for m in _top_level_imports(path) if m in TRAINERS or
                    m.rsplit(".", 1)[0] in TRAINERS}
        if imported and name not in allowed | TRAINERS:
            offenders[name] = sorted(imported)
    assert not offenders, offenders
