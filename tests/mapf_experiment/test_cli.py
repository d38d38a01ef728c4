"""The ``mapf-eval`` and ``mapf-experiment`` commands.

Files written, bad input (an unusable or busy ``--out`` included) refused before any episode
with one line, missing extras named.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import pytest

from mapf_experiment.cli import eval_main, experiment_main
from sb3_ext.config import PPOConfig
from sb3_ext.runs import CONFIG_FILE
from sb3_ext.training import train
from tests.commands import NO_TORCH, hold_lock, release, run_command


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
    (["no/such/run"], "'orca-sensor'] nor an existing run"),
    (["random", "--agents", "100000"], "n_agents"),
    (["random", "--env-option", "lidar_rnage=0.1"], "lidar_rnage"),
])
def test_eval_refuses_bad_input_before_running(argv: list[str], message: str, tmp_path: Path,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "out"
    assert eval_main([*argv, "--episodes", "1", "--out", str(out)]) == 2
    assert message in capsys.readouterr().err
    assert not out.exists()


def _one_error_line(prog: str, err: str) -> str:
    assert err.count("\n") == 1 and err.startswith(f"{prog}: error: "), err
    return err.removeprefix(f"{prog}: error: ").rstrip("\n")


def _no_episodes(monkeypatch: pytest.MonkeyPatch) -> None:
    """Make any evaluation fail the test: the output must be checked before it."""
    def forbidden(*args, **kwargs):
        raise AssertionError("an episode ran before --out was checked")

    monkeypatch.setattr("mapf_experiment.sweep.evaluate_sweep", forbidden)
    monkeypatch.setattr("mapf_experiment.controllers.controller_from_spec", forbidden)


def _read_only_folder() -> Path | None:
    return next((Path(p) for p in ("/proc/sys", "/sys")
                 if os.path.isdir(p) and not os.access(p, os.W_OK)), None)


@pytest.mark.parametrize("kind", ["file", "under a file", "device", "read-only"])
def test_eval_refuses_an_unusable_out_before_any_episode(
        kind: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "afile").write_text("x")
    out, expected = {
        "file": (tmp_path / "afile", "as a folder: it is a regular file"),
        "under a file": (tmp_path / "afile" / "eval", "afile is a regular file, not a folder"),
        "device": (Path("/dev/null"), "cannot use /dev/null as a folder: it is a character "
                                      "device"),
        "read-only": ((_read_only_folder() or Path("/nonexistent")) / "eval", "is not writable"),
    }[kind]
    if kind == "device" and not os.path.exists("/dev/null"):
        pytest.skip("no /dev/null here")
    if kind == "read-only" and _read_only_folder() is None:
        pytest.skip("no read-only folder here")  # chmod 0555 does not stop root
    _no_episodes(monkeypatch)
    assert eval_main(["heuristic", "--agents", "2", "--episodes", "1", "--out", str(out)]) == 2
    assert expected in _one_error_line("mapf-eval", capsys.readouterr().err)
    assert (tmp_path / "afile").read_text() == "x"


def test_eval_and_experiment_refuse_a_folder_another_writer_holds(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "busy"
    holder = hold_lock(out)
    try:
        _no_episodes(monkeypatch)
        assert eval_main(["heuristic", "--agents", "2", "--episodes", "1", "--out",
                          str(out)]) == 2
        assert _one_error_line("mapf-eval", capsys.readouterr().err) == (
            f"{out} is in use by another writer (pid {holder.pid}); wait for it to finish or "
            "choose another output folder")
        assert experiment_main(["--budget", "smoke", "--out", str(out), "--no-progress"]) == 2
        captured = capsys.readouterr()
        assert f"(pid {holder.pid})" in _one_error_line("mapf-experiment", captured.err)
        assert captured.out == ""  # no stage started
        assert sorted(p.name for p in out.iterdir()) == [".lock"]
    finally:
        release(holder)


def test_without_the_extras(tmp_path: Path) -> None:
    fine = run_command("mapf_experiment.cli:eval_main",
                       ["heuristic", "--agents", "2", "--episodes", "1", "--out",
                        tmp_path / "heuristic", "--env-option", "max_cycles=8"],
                       missing=NO_TORCH)
    assert fine.returncode == 0, fine.stderr  # heuristic and random need no extra
    extras = ('this command needs the "world-model" and "rl" extras: pip install '
              '"mapf-env[world-model,rl]" (install the CPU build of torch first: ')
    trained = run_command("mapf_experiment.cli:eval_main",
                          [tmp_path / "heuristic", "--out", tmp_path / "eval"],
                          missing=NO_TORCH)
    assert trained.returncode == 2 and extras in _one_error_line("mapf-eval", trained.stderr)
    for args in (["--help"], ["--budget", "smoke", "--out", tmp_path / "experiment"]):
        result = run_command("mapf_experiment.cli:experiment_main", args, missing=NO_TORCH)
        if args == ["--help"]:
            assert result.returncode == 0 and "--budget" in result.stdout
            continue
        assert result.returncode == 2
        assert _one_error_line("mapf-experiment", result.stderr).startswith(
            f"No module named 'torch': {extras}")
    assert not (tmp_path / "eval").exists() and not (tmp_path / "experiment").exists()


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


def test_eval_plays_the_trained_family_and_records_scenario_and_commit(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Issue 22, item 9: no silent evaluation on the open map; rows say map and code."""
    from mapf_common.provenance import provenance

    config = PPOConfig(algo="ippo", n_agents=2, n_envs=1, n_steps=16, total_steps=16,
                       checkpoint_every=0, env_options={"max_cycles": 8, "scenario": "rooms"})
    run = train(config, tmp_path / "rooms", progress_bar=False).parent
    commit = provenance()["commit"]
    out = tmp_path / "own"
    assert eval_main([str(run), "--agents", "2", "--episodes", "1", "--out", str(out),
                      "--env-option", "max_cycles=8"]) == 0
    assert "warning" not in capsys.readouterr().err
    for name in ("rows.json", "summary.json"):
        rows = json.loads((out / name).read_text())
        assert [(row["scenario"], row["commit"]) for row in rows] == [("rooms", commit)], name
    record = json.loads((out / "provenance.json").read_text())
    assert record["trained_scenario"] == record["scenario"] == "rooms"
    assert record["commit"] == commit and record["controller"] == str(run)

    other = tmp_path / "open"
    assert eval_main([str(run), "--agents", "2", "--episodes", "1", "--out", str(other),
                      "--env-option", "max_cycles=8", "--env-option", "scenario=open"]) == 0
    err = capsys.readouterr().err
    assert err.count("warning") == 1 and (
        f"mapf-eval: warning: {run} was trained on scenario 'rooms' and is evaluated on "
        "'open'") in err
    assert json.loads((other / "rows.json").read_text())[0]["scenario"] == "open"
    heuristic = tmp_path / "heuristic"
    assert eval_main(["heuristic", "--agents", "2", "--episodes", "1", "--out", str(heuristic),
                      "--env-option", "max_cycles=8"]) == 0
    assert json.loads((heuristic / "rows.json").read_text())[0]["scenario"] == "open"


def test_eval_without_out_prints_the_table_and_writes_nothing(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.chdir(tmp_path)
    assert eval_main(["heuristic", "--agents", "2", "--episodes", "2",
                      "--env-option", "max_cycles=8"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("| controller | agents |") and "| heuristic | 2 |" in out
    assert list(tmp_path.iterdir()) == []


def test_eval_videos_without_out_is_one_line(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.chdir(tmp_path)
    _no_episodes(monkeypatch)
    assert eval_main(["heuristic", "--agents", "2", "--episodes", "2", "--videos", "0"]) == 2
    assert _one_error_line("mapf-eval", capsys.readouterr().err) == (
        "--videos needs --out (the videos are written to --out/videos)")
    assert list(tmp_path.iterdir()) == []


def test_eval_shows_progress_on_stderr_unless_quiet(tmp_path: Path,
                                                    capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["heuristic", "--agents", "2", "3", "--episodes", "3", "--batch-scenes", "2",
            "--env-option", "max_cycles=8"]
    assert eval_main(argv) == 0
    captured = capsys.readouterr()
    lines = captured.err.splitlines()
    assert [line.split(", ")[0].split(" (")[0] for line in lines] == [
        "mapf-eval: heuristic N=2: 2/3 episodes", "mapf-eval: heuristic N=2 done",
        "mapf-eval: heuristic N=3: 2/3 episodes", "mapf-eval: heuristic N=3 done"]
    assert all(line.endswith(" s") or line.endswith(" s)") for line in lines), lines
    assert "(3 episodes, " in lines[1]
    assert captured.out.startswith("| controller | agents |")  # stdout: the table only
    assert all(line.startswith("|") for line in captured.out.splitlines() if line)

    assert eval_main([*argv, "--quiet"]) == 0
    quiet = capsys.readouterr()
    assert quiet.err == "" and quiet.out.startswith("| controller | agents |")
