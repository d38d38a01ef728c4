"""Evaluation rows rebuilt from published results: the same rows, nothing left to evaluate."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from mapf_experiment.budgets import BUDGETS
from mapf_experiment.plan import plan_experiment
from mapf_experiment.published_rows import main, restore_rows


def test_rows_come_back_as_the_experiment_wrote_them(smoke_experiment: Path,
                                                     tmp_path: Path) -> None:
    copy = tmp_path / "smoke"
    shutil.copytree(smoke_experiment, copy)
    originals = {path.name: json.loads(path.read_text())
                 for path in (copy / "eval" / "sweep").glob("*.json")}
    for name in originals:
        (copy / "eval" / "sweep" / name).unlink()
    assert "evaluate" in dict(plan_experiment(BUDGETS["smoke"], copy, False).waves)
    written = restore_rows(copy / "results", copy)
    assert {path.name for path in written} == set(originals)
    for name, rows in originals.items():
        assert json.loads((copy / "eval" / "sweep" / name).read_text()) == rows
    waves = dict(plan_experiment(BUDGETS["smoke"], copy, False).waves)
    assert not any(task.name.startswith("evaluate") and "Fig 5.3" not in task.name
                   for task in waves.get("evaluate", []))
    assert restore_rows(copy / "results", copy) == []  # existing files are kept


def test_bad_folders_are_one_line_errors(tmp_path: Path,
                                         capsys: pytest.CaptureFixture[str]) -> None:
    assert main([str(tmp_path), str(tmp_path / "nothing")]) == 2
    assert "not an experiment folder (no budget.json" in capsys.readouterr().err
    (tmp_path / "budget.json").write_text("{}")
    assert main([str(tmp_path / "empty"), str(tmp_path)]) == 2
    assert "no sweep_rows.csv" in capsys.readouterr().err
