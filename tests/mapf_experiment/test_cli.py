"""The ``mapf-eval`` command: files written, bad input refused before any episode."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from mapf_experiment.cli import eval_main
from sb3_ext.config import PPOConfig
from sb3_ext.train import CONFIG_FILE, train


def test_eval_writes_rows_summaries_and_the_table(tmp_path: Path,
                                                  capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "heuristic"
    status = eval_main(["heuristic", "--agents", "2", "3", "--episodes", "3", "--out", str(out),
                        "--env-option", "max_cycles=40"])
    assert status == 0
    rows = json.loads((out / "rows.json").read_text())
    assert [(r["n_agents"], r["episode"]) for r in rows] == [(n, i) for n in (2, 3)
                                                             for i in range(3)]
    assert all(r["episode_length"] <= 40 for r in rows)
    summary = json.loads((out / "summary.json").read_text())
    assert [s["n_agents"] for s in summary] == [2, 3]
    assert all(s["agent_success_low"] <= s["agent_success"] <= s["agent_success_high"]
               for s in summary)
    table = (out / "summary.md").read_text()
    assert table.startswith("| controller | N |") or "| heuristic | 2 |" in table
    assert "| heuristic | 3 |" in capsys.readouterr().out
    assert len((out / "rows.csv").read_text().splitlines()) == 7


@pytest.mark.parametrize(("argv", "message"), [
    (["no/such/run"], "neither 'random', 'heuristic' nor an existing run"),
    (["random", "--agents", "100000"], "n_agents"),
    (["random", "--env-option", "lidar_rnage=0.1"], "lidar_rnage"),
])
def test_eval_refuses_bad_input_before_running(argv: list[str], message: str, tmp_path: Path,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "out"
    assert eval_main([*argv, "--episodes", "1", "--out", str(out)]) == 2
    assert message in capsys.readouterr().err
    assert not out.exists()


@pytest.fixture(scope="module")
def trained_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A tiny IPPO run: 3 robots, one 48-agent-step PPO update."""
    config = PPOConfig(algo="ippo", n_agents=3, n_envs=1, n_steps=16, total_steps=48,
                       checkpoint_every=0, env_options={"max_cycles": 16})
    return train(config, tmp_path_factory.mktemp("runs") / "ippo", progress_bar=False).parent


@pytest.mark.parametrize(("edit", "changed"), [
    ({"algo": "mappo"}, "config.algo: trained with 'ippo', config.json has 'mappo'"),
    ({"env_options": {"max_cycles": 200}}, "config.env_options: trained with {'max_cycles': 16}"),
    ({}, None),
])
def test_eval_refuses_a_run_whose_config_json_was_edited(
        trained_run: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], edit: dict,
        changed: str | None) -> None:
    run = tmp_path / "run"
    shutil.copytree(trained_run, run)
    data = json.loads((run / CONFIG_FILE).read_text())
    data["config"].update(edit)
    (run / CONFIG_FILE).write_text(json.dumps(data))
    out = tmp_path / "out"
    status = eval_main([str(run), "--agents", "3", "--episodes", "1", "--out", str(out),
                        "--env-option", "max_cycles=16"])
    if changed is None:  # untouched: evaluated
        assert status == 0 and (out / "summary.json").is_file()
        return
    assert status == 2 and not out.exists()
    error = capsys.readouterr().err
    assert f"{run / CONFIG_FILE} was changed after training" in error and changed in error
