"""The documentation pages and docstrings stay true to the code."""

from __future__ import annotations

import dataclasses
import doctest
import pathlib
import re

import pytest

import mapf_env
from mapf_env.config import NavigationConfig, options_table

ROOT = pathlib.Path(__file__).resolve().parents[1]
ENVIRONMENT_PAGE = ROOT / "docs" / "environment.md"
RESULTS_PAGE = ROOT / "docs" / "results.md"
FILES_PAGE = ROOT / "docs" / "files.md"


def test_options_table_matches_the_config() -> None:
    """docs/environment.md's options table: one row per field, its default, source, meaning."""
    text = ENVIRONMENT_PAGE.read_text()
    defaults = NavigationConfig()
    for f in dataclasses.fields(NavigationConfig):
        row = re.search(rf"^\| `{f.name}` \| (.+?) \| (.+?) \|", text, flags=re.MULTILINE)
        assert row, f"docs/environment.md has no row for option {f.name}"
        assert row.group(1) == repr(getattr(defaults, f.name)), f.name
        assert row.group(2) == f.metadata["source"], f.name
    assert options_table() in text, "paste mapf_env.config.options_table() over the table"


def test_package_docstring_example_runs() -> None:
    failures, attempted = doctest.testmod(mapf_env, verbose=False)
    assert attempted > 0 and failures == 0


def _layout_block() -> str:
    """The code block of docs/files.md's Layout section."""
    return FILES_PAGE.read_text().split("\n# Layout\n", 1)[1].split("```", 2)[1]


def _readme_layout() -> dict[str, set[str]]:
    """The Layout block as {package folder: the modules it lists, one per line}."""
    block = _layout_block()
    listed: dict[str, set[str]] = {}
    folder = None
    for line in block.splitlines():
        if re.match(r"^[a-z_0-9]+/\s*$", line):
            folder = line.strip().rstrip("/")
            listed[folder] = set()
        elif folder and (match := re.match(r"^  ([a-z_0-9]+\.py)\s", line + " ")):
            listed[folder].add(match.group(1))
        elif not line.startswith("  "):
            folder = None
    return listed


def test_layout_lists_every_module() -> None:
    """Every module of the five packages has its line in docs/files.md's Layout."""
    root = ROOT
    listed = _readme_layout()
    for package in ("mapf_common", "mapf_env", "wm_encoder", "sb3_ext", "mapf_experiment"):
        present = {p.name for p in (root / package).glob("*.py") if p.name != "__init__.py"}
        assert listed.get(package) == present, (
            package, "missing:", sorted(present - listed.get(package, set())),
            "stale:", sorted(listed.get(package, set()) - present))


def test_layout_lists_only_existing_modules() -> None:
    """Every ``name.py`` in the Layout block exists in the folder it is listed under.

    A module moved or deleted must leave the list too.
    """
    block = _layout_block()
    root, folder, missing = ROOT, None, []
    for line in block.splitlines():
        heading = re.match(r"^(\S+)/", line)
        if heading:
            folder = root / heading.group(1)
        for name in re.findall(r"\b([a-z_0-9]+\.py)\b", line):
            if folder is None or not (folder / name).is_file():
                missing.append(f"{folder}/{name}")
    assert not missing, missing


EXPERIMENTS = sorted((ROOT / "docs" / "experiment").iterdir())
"""The committed experiments, docs/experiment/<budget>: each has its block in docs/results.md."""


def test_every_budget_in_docs_is_committed() -> None:
    assert {path.name for path in EXPERIMENTS} >= {"cpu", "large-n"}


@pytest.mark.parametrize("experiment", EXPERIMENTS, ids=lambda path: path.name)
def test_result_tables_are_the_committed_experiment_files(
        experiment: pathlib.Path) -> None:
    """The tables under "Results of the `<budget>` budget" come from docs/experiment/<budget>.

    After a rerun: ``python -m mapf_experiment.readme_tables docs/experiment/<budget> --from
    <experiment folder> --write docs/results.md``.
    """
    from mapf_experiment.readme_tables import readme_section, section_in

    text = RESULTS_PAGE.read_text()
    results = text.index(f"## Results of the `{experiment.name}` budget")
    block = section_in(text, experiment.name)
    assert text.index(block) > results, "the generated block is not in its results section"
    assert block == readme_section(experiment)


def _family_names(experiment: pathlib.Path) -> list[str]:
    """The scenario families of a committed experiment (none for a single experiment)."""
    import json

    return json.loads((experiment / "budget.json").read_text()).get("families") or []


RESULT_FOLDERS = [folder for experiment in EXPERIMENTS
                  for folder in ([experiment / family for family in _family_names(experiment)]
                                 or [experiment])]
"""Each folder of sweep (and Fig 5.3) results: an experiment's, or each of its families'."""


def _folder_id(path: pathlib.Path) -> str:
    return path.relative_to(ROOT / "docs" / "experiment").as_posix()


@pytest.mark.parametrize("experiment", RESULT_FOLDERS, ids=_folder_id)
def test_committed_results_md_holds_the_tables_of_its_summaries(
        experiment: pathlib.Path) -> None:
    """docs/experiment/<budget>/results.md shows exactly the tables of the summaries beside it."""
    import json

    from mapf_experiment.report import markdown_table

    results = (experiment / "results.md").read_text()
    for name in ("sweep_summary.json", "return_summary.json"):
        if name == "return_summary.json" and not (experiment / name).is_file():
            continue  # a budget without Fig 5.3 runs (families)
        summaries = json.loads((experiment / name).read_text())
        assert markdown_table(summaries) in results, name


@pytest.mark.parametrize("experiment", [e for e in EXPERIMENTS if _family_names(e)],
                         ids=lambda path: path.name)
def test_committed_context_effects_are_what_the_current_code_computes(
        experiment: pathlib.Path) -> None:
    """context_effects.json is `family_report.context_effects` of each family's rows."""
    import json

    from mapf_experiment.family_report import context_effects

    computed = [effect for family in _family_names(experiment)
                for effect in context_effects(_csv_rows(experiment / family / "sweep_rows.csv"),
                                              family)]
    committed = json.loads((experiment / "context_effects.json").read_text())
    assert len(computed) == len(committed)
    for got, want in zip(computed, committed, strict=True):
        assert got.keys() == want.keys()
        for key, value in want.items():
            if isinstance(value, str | int) or value is None:
                assert got[key] == value or (value is None and got[key] != got[key]), key
            else:
                assert got[key] == pytest.approx(value, rel=1e-9, abs=1e-12), key


def _csv_rows(path: pathlib.Path) -> list[dict]:
    """Rows of a results CSV with numbers as numbers and empty cells as missing keys."""
    import csv

    def value(text: str) -> object:
        for kind in (int, float):
            try:
                return kind(text)
            except ValueError:
                pass
        return text

    with open(path, newline="") as handle:
        return [{k: value(v) for k, v in row.items() if v != ""}
                for row in csv.DictReader(handle)]


@pytest.mark.parametrize("experiment", RESULT_FOLDERS, ids=_folder_id)
def test_committed_summaries_are_what_the_current_code_computes_from_the_rows(
        experiment: pathlib.Path) -> None:
    """The committed summaries are what the current `summarize` makes of the committed rows.

    So no summary from older code (e.g. intervals leaving a metric's range) stays committed.
    """
    import json
    import math

    from mapf_experiment.stats import summarize

    for kind in ("sweep", "return"):
        if kind == "return" and not (experiment / "return_rows.csv").is_file():
            continue  # a budget without Fig 5.3 runs
        rows = _csv_rows(experiment / f"{kind}_rows.csv")
        expected = json.loads((experiment / f"{kind}_summary.json").read_text())
        computed = summarize(rows, unit="train_seed")
        assert len(computed) == len(expected), kind
        for got, want in zip(computed, expected, strict=True):
            assert set(got) == set(want), kind
            for key, number in want.items():
                if number is None:  # JSON's null for an undefined interval (one seed)
                    assert got[key] is None or math.isnan(got[key]), (kind, key)
                elif isinstance(number, float):
                    assert math.isclose(got[key], number, rel_tol=1e-9, abs_tol=1e-12), (
                        kind, want["controller"], want["n_agents"], key)
                else:
                    assert got[key] == number, (kind, key)


def test_api_reference_documents_every_module() -> None:
    """docs/api.md has an automodule entry for every module of the five packages."""
    text = (ROOT / "docs" / "api.md").read_text()
    documented = set(re.findall(r"^\.\. automodule:: (\S+)$", text, flags=re.MULTILINE))
    present = set()
    for package in ("mapf_common", "mapf_env", "wm_encoder", "sb3_ext", "mapf_experiment"):
        for path in (ROOT / package).rglob("*.py"):
            parts = path.relative_to(ROOT).with_suffix("").parts
            present.add(".".join(parts[:-1] if parts[-1] == "__init__" else parts))
    assert documented == present, ("missing:", sorted(present - documented),
                                   "stale:", sorted(documented - present))
