"""Training presets (sb3_ext.presets): applied, recorded in config.json, checked on resume."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from sb3_ext import cli
from sb3_ext.config import PPOConfig, preset_config, preset_deviations
from sb3_ext.presets import PRESETS
from sb3_ext.runs import CONFIG_FILE, read_run
from sb3_ext.training import train

SMALL = {"n_agents": 2, "n_envs": 1, "n_steps": 8, "total_steps": 16, "checkpoint_every": 0}


def test_thesis_is_every_default() -> None:
    assert preset_config("thesis") == PPOConfig()
    assert PRESETS["thesis"].deviations == ()


@pytest.mark.parametrize("name", ["recommended", "avoidance"])
def test_a_preset_applies_its_deviations_from_the_thesis(name: str) -> None:
    preset = PRESETS[name]
    config = preset_config(name)
    assert config.preset == name and preset.deviations
    for deviation in preset.deviations:
        assert deviation.value != deviation.thesis and deviation.reason
        if deviation.option.startswith("env_options."):
            option = deviation.option.removeprefix("env_options.")
            assert config.env_options[option] == deviation.value
            assert getattr(PPOConfig().navigation, option) == deviation.thesis
        else:
            assert getattr(config, deviation.option) == deviation.value
            assert getattr(PPOConfig(), deviation.option) == deviation.thesis
    assert preset_deviations(config) == {}


def test_avoidance_trains_with_respawn_and_unit_observations() -> None:
    navigation = preset_config("avoidance").navigation
    assert navigation.contact_response == "respawn"
    assert navigation.observation_units == "unit"
    assert navigation.progress_weight == 15.0 and navigation.contact_end_reward == -15.0


def test_recommended_overrides_win() -> None:
    mine = preset_config("recommended", ent_coef=0.01,
                         env_options={"collision_reward": -0.5, "max_cycles": 64})
    assert mine.env_options == {"collision_reward": -0.5, "max_cycles": 64}
    assert preset_deviations(mine) == {
        "ent_coef": (1e-4, 0.01), "env_options.collision_reward": (-0.1, -0.5),
        "env_options.max_cycles": (128, 64)}


def test_unknown_preset_is_refused_naming_the_presets() -> None:
    with pytest.raises(ValueError, match=r"unknown preset 'fast'; choose one of \['thesis', "
                                         r"'recommended', 'avoidance', 'avoidance-imitation'\]"):
        preset_config("fast")
    with pytest.raises(ValueError, match="unknown preset"):
        PPOConfig(preset="fast")


def test_preset_round_trips_through_config_json_and_resume_checks_it(tmp_path: Path) -> None:
    config = preset_config("recommended", **SMALL)
    train(config, tmp_path, progress_bar=False)
    stored = json.loads((tmp_path / CONFIG_FILE).read_text())["config"]
    assert stored["preset"] == "recommended"
    assert stored["env_options"] == {"collision_reward": -0.1}
    assert read_run(tmp_path)["config"] == config
    thesis = preset_config("thesis", **{**SMALL, "total_steps": 32})
    with pytest.raises(ValueError, match=r"changed \['env_options', 'preset'\].*'preset': "
                                         r"'recommended'.*'preset': 'thesis'"):
        train(thesis, tmp_path, progress_bar=False)


def test_cli_preset_and_explicit_options(tmp_path: Path) -> None:
    args = ["--agents", "2", "--steps", "16", "--n-envs", "1", "--no-progress",
            "--checkpoint-every", "0"]
    assert cli.main([*args, "--preset", "recommended", "--lr", "0.001",
                     "--out", str(tmp_path / "a")]) == 0
    config = read_run(tmp_path / "a")["config"]
    assert config.preset == "recommended" and config.learning_rate == 0.001
    assert config.env_options == {"collision_reward": -0.1}
    assert cli.main([*args, "--out", str(tmp_path / "b")]) == 0
    assert read_run(tmp_path / "b")["config"].preset == "thesis"


def test_cli_unknown_preset_exits_2(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    with pytest.raises(SystemExit) as stop:
        cli.main(["--preset", "fast", "--out", str(tmp_path / "run")])
    assert stop.value.code == 2
    assert "invalid choice: 'fast'" in capsys.readouterr().err
    assert not (tmp_path / "run").exists()
