"""mapf_experiment.readme_tables: the results page's block from an experiment's files."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from mapf_experiment.readme_tables import (
    main,
    pivot_table,
    readme_section,
    replace_section,
    section_in,
)

ROOT = Path(__file__).resolve().parents[2]
DOCS = ROOT / "docs" / "experiment" / "cpu"


def test_the_block_drifts_with_the_files(tmp_path: Path) -> None:
    """What tests/test_docs.py relies on: a changed number in the files changes the block."""
    copy = tmp_path / "cpu"
    shutil.copytree(DOCS, copy)
    readme = section_in((ROOT / "docs" / "results.md").read_text(), "cpu")
    assert readme_section(copy) == readme
    summaries = json.loads((copy / "sweep_summary.json").read_text())
    summaries[0]["agent_success_low"] -= 0.1
    (copy / "sweep_summary.json").write_text(json.dumps(summaries))
    assert readme_section(copy) != readme
    edited = readme.replace("| ippo | 1.00 [1.00, 1.00]", "| ippo | 0.99 [1.00, 1.00]", 1)
    assert edited != readme and edited != readme_section(DOCS)


def test_pivot_orders_controllers_and_marks_missing_cells() -> None:
    summaries = [
        {"controller": "random", "n_agents": 4, "episode_success": 0.0,
         "episode_success_low": 0.0, "episode_success_high": 0.25},
        {"controller": "ippo", "n_agents": 8, "episode_success": 0.5,
         "episode_success_low": None, "episode_success_high": None},
        {"controller": "mine", "n_agents": 4, "episode_success": 1.0,
         "episode_success_low": 1.0, "episode_success_high": 1.0},
    ]
    assert pivot_table(summaries, "episode_success").splitlines() == [
        "| controller | N=4 | N=8 |", "|---|---|---|",
        "| ippo | – | 0.50 |", "| random | 0.00 [0.00, 0.25] | – |",
        "| mine | 1.00 [1.00, 1.00] | – |"]


def test_write_replaces_only_the_block(tmp_path: Path, capsys: pytest.CaptureFixture[str]
                                       ) -> None:
    block = readme_section(DOCS)
    readme = tmp_path / "README.md"
    readme.write_text(f"# title\n\ntext\n\n{block.replace('0.91', '9.99')}\nafter\n")
    assert main([str(DOCS), "--write", str(readme)]) == 0
    assert readme.read_text() == f"# title\n\ntext\n\n{block}\nafter\n"
    assert main([str(DOCS)]) == 0 and capsys.readouterr().out == block
    assert replace_section("x\n" + block, block, "cpu") == "x\n" + block
    readme.write_text("no markers\n")
    assert main([str(DOCS), "--write", str(readme)]) == 2
    assert "no generated block for budget 'cpu'" in capsys.readouterr().err
    assert main([str(tmp_path / "nowhere")]) == 2
    assert "no budget.json" in capsys.readouterr().err


def test_the_collision_free_table_appears_when_the_sweep_has_the_metric(tmp_path: Path) -> None:
    copy = tmp_path / "cpu"
    shutil.copytree(DOCS, copy)
    old = readme_section(copy)
    assert "Collision-free agent success" not in old  # files from before the metric
    summaries = json.loads((copy / "sweep_summary.json").read_text())
    for summary in summaries:
        summary |= {"agent_success_collision_free": 0.25,
                    "agent_success_collision_free_low": 0.125,
                    "agent_success_collision_free_high": 0.5}
    (copy / "sweep_summary.json").write_text(json.dumps(summaries))
    new = readme_section(copy)
    table = pivot_table(summaries, "agent_success_collision_free")
    assert "**Collision-free agent success**" in new and table in new
    assert "| 0.25 [0.12, 0.50] |" in table


def test_bad_input_is_one_line_and_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]
                                          ) -> None:
    """The error contract of every command (`mapf_common.command_line.command`), before writing."""
    prog = "python -m mapf_experiment.readme_tables: error: "
    assert main([str(tmp_path)]) == 2  # no budget.json
    err = capsys.readouterr().err
    assert err == f"{prog}{tmp_path}: no budget.json (looked in the folder and its results/)\n"
    readme = tmp_path / "README.md"
    readme.write_text("no markers here\n")
    assert main([str(DOCS), "--write", str(readme)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"{prog}no generated block for budget 'cpu'") and err.count("\n") == 1
    assert readme.read_text() == "no markers here\n"
    assert main([str(DOCS), "--write", str(tmp_path / "missing.md")]) == 2
    assert capsys.readouterr().err == (f"{prog}{tmp_path / 'missing.md'}: "
                                       "No such file or directory\n")
    assert main([str(tmp_path / "copy"), "--from", str(tmp_path)]) == 2  # not an experiment
    assert capsys.readouterr().err.startswith(f"{prog}{tmp_path}: not an experiment folder")
    assert not (tmp_path / "copy").exists()
