"""``mapf-train``'s error contract.

Unusable or busy ``--out`` refused before training with one line, the writer lock, ``--help``
and a missing extra without torch.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from mapf_common.folder_lock import FolderInUseError
from sb3_ext import cli
from sb3_ext.config import PPOConfig
from sb3_ext.runs import RESUMABLE_FIELDS, read_run
from sb3_ext.training import train
from tests.commands import NO_TORCH, hold_lock, release, run_command

ARGS = ["--algo", "ippo", "--agents", "2", "--steps", "8", "--n-envs", "1", "--no-progress",
        "--checkpoint-every", "0"]


def _one_error_line(err: str) -> str:
    assert err.count("\n") == 1 and err.startswith("mapf-train: error: "), err
    return err.removeprefix("mapf-train: error: ").rstrip("\n")


def test_out_under_a_file_is_one_line(tmp_path: Path,
                                      capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "afile").write_text("x")
    out = tmp_path / "afile" / "run"
    assert cli.main([*ARGS, "--out", str(out)]) == 2
    assert _one_error_line(capsys.readouterr().err) == (
        f"cannot create folder {out}: {tmp_path / 'afile'} is a regular file, not a folder")
    assert (tmp_path / "afile").read_text() == "x"


def test_out_on_a_read_only_location_is_one_line(capsys: pytest.CaptureFixture[str]) -> None:
    folder = next((Path(p) for p in ("/proc/sys", "/sys")
                   if os.path.isdir(p) and not os.access(p, os.W_OK)), None)
    if folder is None:
        pytest.skip("no read-only folder here")  # chmod 0555 does not stop root
    assert cli.main([*ARGS, "--out", str(folder / "run")]) == 2
    assert _one_error_line(capsys.readouterr().err).startswith(
        f"cannot write folder {folder / 'run'}: {folder} is not writable")


def test_out_that_is_a_device_is_one_line(capsys: pytest.CaptureFixture[str]) -> None:
    if not os.path.exists("/dev/null"):
        pytest.skip("no /dev/null here")
    assert cli.main([*ARGS, "--out", "/dev/null"]) == 2
    assert _one_error_line(capsys.readouterr().err) == (
        "cannot use /dev/null as a folder: it is a character device")


def test_a_second_trainer_on_one_folder_is_refused(tmp_path: Path,
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    run = tmp_path / "run"
    holder = hold_lock(run)
    try:
        assert cli.main([*ARGS, "--out", str(run)]) == 2
        assert _one_error_line(capsys.readouterr().err) == (
            f"{run} is in use by another writer (pid {holder.pid}); wait for it to finish or "
            "choose another output folder")
        with pytest.raises(FolderInUseError, match=f"pid {holder.pid}"):
            train(PPOConfig(algo="ippo", n_agents=2, total_steps=8, n_envs=1), run,
                  progress_bar=False)
        assert sorted(p.name for p in run.iterdir()) == [".lock"]  # nothing of a second run
    finally:
        release(holder)
    assert cli.main([*ARGS, "--out", str(run)]) == 0  # the killed holder's lock is gone
    assert (run / "model.zip").is_file() and not (run / ".lock").exists()


def test_help_and_a_missing_extra_without_torch(tmp_path: Path) -> None:
    shown = run_command("sb3_ext.cli:main", ["--help"], missing=NO_TORCH)
    assert shown.returncode == 0 and "--algo" in shown.stdout, shown.stderr
    result = run_command("sb3_ext.cli:main", [*ARGS, "--out", tmp_path / "run"],
                         missing=NO_TORCH)
    assert result.returncode == 2
    assert result.stderr == (
        "mapf-train: error: No module named 'stable_baselines3': this command needs the "
        '"world-model" and "rl" extras: pip install "mapf-env[world-model,rl]" (install the '
        "CPU build of torch first: pip install torch --index-url "
        "https://download.pytorch.org/whl/cpu)\n")
    only_torch = run_command("sb3_ext.cli:main", [*ARGS, "--out", tmp_path / "run"],
                             missing=("torch",))
    assert only_torch.returncode == 2 and "No module named 'torch'" in only_torch.stderr
    assert not (tmp_path / "run").exists()


def test_value_norm_and_advantage_normalization_options(tmp_path: Path,
                                                        capsys: pytest.CaptureFixture[str]
                                                        ) -> None:
    out = tmp_path / "run"
    assert cli.main([*ARGS, "--value-norm", "--advantage-normalization", "agent",
                     "--out", str(out)]) == 0
    config = read_run(out)["config"]
    assert (config.value_norm, config.advantage_normalization) == (True, "agent")
    for argv, message in (
            (["--value-norm", "--normalize-values"],
             "value_norm and normalize_values exclude each other"),
            (["--advantage-normalization", "rollout"],
             "argument --advantage-normalization: invalid choice: 'rollout'")):
        with pytest.raises(SystemExit) as exit_info:
            cli.main([*ARGS, *argv, "--out", str(tmp_path / "bad")])
        assert exit_info.value.code == 2
        assert message in capsys.readouterr().err
    assert not (tmp_path / "bad").exists()


def test_projection_options(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    wm_local = ["--algo", "wm-local", "--encoder", "e.pt", "--out", str(tmp_path / "run")]
    args = cli.build_parser().parse_args([*wm_local, "--f-projection", "8",
                                          "--h-projection", "4"])
    config = cli.build_config(args)
    assert (config.algo, config.f_projection, config.h_projection) == ("wm-local", 8, 4)
    plain = cli.build_config(cli.build_parser().parse_args(wm_local))
    assert (plain.f_projection, plain.h_projection) == (None, None)  # the preset's: none
    for argv, message in (
            ([*wm_local, "--f-projection", "0"], "f_projection=0 is out of range; allowed [1, "),
            ([*wm_local, "--h-projection", "128"],
             "h_projection=128 is out of range; allowed [1, 127] (below width=128)"),
            ([*ARGS, "--f-projection", "8", "--out", str(tmp_path / "run")],
             "f_projection applies to algo 'wm-local' only (the one with f), got algo 'ippo'"),
            ([*ARGS, "--h-projection", "8", "--out", str(tmp_path / "run")],
             "h_projection applies to algos 'wm-mappo' and 'wm-local' only"),
            ([*wm_local, "--f-projection", "two"],
             "argument --f-projection: invalid int value: 'two'")):
        with pytest.raises(SystemExit) as exit_info:
            cli.main(argv)
        assert exit_info.value.code == 2
        assert f"mapf-train: error: {message}" in capsys.readouterr().err
    assert not (tmp_path / "run").exists()


def test_a_rerun_removes_the_temporary_files_of_a_killed_run(tmp_path: Path) -> None:
    run = tmp_path / "run"
    run.mkdir()
    stale = run / ".model.zip.4242.0123abcd.tmp"
    stale.write_bytes(b"half a model")
    assert cli.main([*ARGS, "--out", str(run)]) == 0
    assert not stale.exists() and (run / "model.zip").is_file()


@pytest.mark.parametrize("option", [["--encoder", "encoder.pt"],
                                    ["--encoder-precision", "float32"]])
def test_encoder_options_of_an_algo_without_encoder_are_refused(
        option: list[str], tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exit_info:
        cli.main([*ARGS, *option, "--out", str(tmp_path / "run")])
    assert exit_info.value.code == 2
    assert (f"mapf-train: error: {option[0]} applies to wm-mappo and wm-local only, not to "
            "--algo ippo") in capsys.readouterr().err
    assert not (tmp_path / "run").exists()


def test_a_finished_run_asked_for_fewer_steps_keeps_its_total_steps(tmp_path: Path) -> None:
    run = tmp_path / "run"
    long = [*ARGS[:ARGS.index("--steps")], "--steps", "16",
            *ARGS[ARGS.index("--steps") + 2:]]
    assert cli.main([*long, "--out", str(run)]) == 0
    assert read_run(run)["config"].total_steps == 16
    assert cli.main([*ARGS, "--out", str(run)]) == 0  # --steps 8: nothing to train
    assert read_run(run)["config"].total_steps == 16  # was rewritten to 8


def test_env_options_train_on_a_family_over_the_presets_options(
        tmp_path: Path) -> None:
    run = tmp_path / "rooms"
    assert cli.main([*ARGS, "--env-option", "scenario=rooms", "--env-option", "max_cycles=8",
                     "--out", str(run)]) == 0
    assert read_run(run)["config"].env_options == {"scenario": "rooms", "max_cycles": 8}

    def config_of(*argv: str) -> PPOConfig:
        return cli.build_config(cli.build_parser().parse_args([*argv, "--out", "run"]))

    assert config_of("--preset", "recommended").env_options == {"collision_reward": -0.1}
    assert config_of("--preset", "recommended", "--env-option", "collision_reward=-0.5",
                     "--env-option", "walls=false").env_options == {
        "collision_reward": -0.5, "walls": False}  # JSON values; an explicit one wins
    assert config_of("--env-option", "max_cycles=8", "--env-option",
                     "max_cycles=9").env_options == {"max_cycles": 9}


@pytest.mark.parametrize(("option", "message"), [
    ("lidar_rnage=0.1", "unknown option(s) ['lidar_rnage']; valid: ['agent_mass'"),
    ("scenario=roomz", "scenario='roomz' is not a scenario family; valid: ['bottleneck'"),
    ("max_cycles=-3", "max_cycles=-3 is out of range; allowed [1, inf)"),
    ("max_cycles", "--env-option must be key=value, got 'max_cycles'"),
    ("n_agents=4", "--env-option n_agents=... is not an option of mapf-train: use --agents"),
])
def test_a_bad_env_option_is_refused_before_training(
        option: str, message: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    def forbidden(*args, **kwargs):
        raise AssertionError("training started with a bad --env-option")

    monkeypatch.setattr("sb3_ext.training.train", forbidden)
    with pytest.raises(SystemExit) as exit_info:
        cli.main([*ARGS, "--env-option", option, "--out", str(tmp_path / "run")])
    assert exit_info.value.code == 2
    last = capsys.readouterr().err.splitlines()[-1]  # argparse's usage line, then the error
    assert last.startswith(f"mapf-train: error: {message}"), last
    assert not (tmp_path / "run").exists()


def test_resuming_with_other_env_options_is_refused_naming_both(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    run = tmp_path / "run"
    assert cli.main([*ARGS, "--env-option", "max_cycles=8", "--out", str(run)]) == 0
    assert cli.main([*ARGS, "--env-option", "max_cycles=9", "--out", str(run)]) == 2
    assert _one_error_line(capsys.readouterr().err) == (
        f"{run}: cannot resume with changed ['env_options'] (stored {{'env_options': "
        "{'max_cycles': 8}}, given {'env_options': {'max_cycles': 9}}); only "
        f"{list(RESUMABLE_FIELDS)} may change")
    assert read_run(run)["config"].env_options == {"max_cycles": 8}


def test_the_progress_bars_total_is_the_steps_that_run(tmp_path: Path,
                                                       monkeypatch: pytest.MonkeyPatch) -> None:
    from sb3_ext import training

    assert [training.steps_to_run(r, 256) for r in (1, 255, 256, 257, 0)] == [
        256, 256, 256, 512, 0]
    bars = []
    start = training.RolloutProgressBar._on_training_start

    def recorded(self) -> None:
        start(self)
        bars.append(self.pbar)

    monkeypatch.setattr(training.RolloutProgressBar, "_on_training_start", recorded)
    argv = [a for a in ARGS if a != "--no-progress"]
    run = tmp_path / "run"
    assert cli.main([*argv, "--out", str(run)]) == 0  # --steps 8: one whole rollout
    rollout = read_run(run)["config"].rollout_size
    assert rollout > 8 and [(bar.total, bar.n) for bar in bars] == [(rollout, rollout)]
    longer = [*argv[:argv.index("--steps")], "--steps", str(rollout + 1),
              *argv[argv.index("--steps") + 2:]]
    assert cli.main([*longer, "--out", str(run)]) == 0  # resumed: one more rollout
    assert [(bar.total, bar.n) for bar in bars[1:]] == [(rollout, rollout)]
