"""PPO training (sb3_ext.training, config, callbacks, cli): every variant, resume, bad input,
TensorBoard metrics, and one learning test (IPPO beats random actions by a wide margin)."""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import pytest
from stable_baselines3 import PPO
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

import mapf_env
from mapf_env.rollout import random_policy, run_episode
from sb3_ext import cli
from sb3_ext.callbacks import METRICS
from sb3_ext.config import PPOConfig
from sb3_ext.training import CONFIG_FILE, MODEL_FILE, latest_model, model_timesteps, read_run, train
from sb3_ext.vec_env import make_vec_env
from wm_encoder.config import ModelConfig

N, SCENES = 4, 2
ROLLOUT = 128 * SCENES * N  # agent-steps per PPO update with the default n_steps
SMALL_MAP = 16  # the map size of conftest's encoder_file
TINY = ModelConfig(map_size=SMALL_MAP, channels=(4, 8, 8, 8), hidden_dim=16, latent_dim=8)


def _config(algo: str = "ippo", **changes) -> PPOConfig:
    options = {"n_agents": N, "n_envs": SCENES, "total_steps": 2 * ROLLOUT,
               "checkpoint_every": ROLLOUT, **changes}
    if algo == "wm-mappo":
        options.setdefault("env_options", {"map_resolution": SMALL_MAP})
    return PPOConfig(algo=algo, **options)


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory, encoder_file: Path) -> dict[str, Path]:
    """One short run of each algorithm: 2 rollouts (2048 agent-steps), a checkpoint each."""
    root = tmp_path_factory.mktemp("runs")
    configs = {"ippo": _config("ippo"), "mappo": _config("mappo"),
               "wm-mappo": _config("wm-mappo", encoder_path=str(encoder_file))}
    return {algo: train(c, root / algo, progress_bar=False) for algo, c in configs.items()}


def _obs_batch(algo: str, encoder_file: Path) -> np.ndarray:
    from wm_encoder.export import load_encoder
    encoder = load_encoder(encoder_file) if algo == "wm-mappo" else None
    options = {"map_resolution": SMALL_MAP} if algo == "wm-mappo" else {}
    venv = make_vec_env(algo, N, 1, env_options=options, encoder=encoder, seed=123)
    observations = venv.reset()
    venv.close()
    return observations


@pytest.mark.parametrize("algo", ["ippo", "mappo", "wm-mappo"])
def test_each_variant_trains_saves_loads_and_predicts(algo: str, runs: dict[str, Path],
                                                      encoder_file: Path) -> None:
    path = runs[algo]
    assert path == path.parent / MODEL_FILE and model_timesteps(path) == 2 * ROLLOUT
    assert sorted(p.name for p in (path.parent / "checkpoints").iterdir()) == [
        f"ppo_{ROLLOUT}_steps.zip", f"ppo_{2 * ROLLOUT}_steps.zip"]
    run = read_run(path.parent)
    assert run["config"].algo == algo and run["versions"]["stable_baselines3"]
    assert (run["encoder"] is None) == (algo != "wm-mappo")
    if algo == "wm-mappo":  # the precision "auto" resolved to on this machine is recorded
        from wm_encoder.export import resolve_precision
        assert run["encoder"]["precision"] == resolve_precision("auto")
        normalization = run["encoder"]["h_normalization"]  # normalize_h: on by default
        assert len(normalization["shift"]) == TINY.latent_dim and normalization["scale"] > 0
    assert run["layout"]["context_dim"] == (TINY.latent_dim if algo == "wm-mappo" else 0)
    model = PPO.load(path, device="cpu")
    observations = _obs_batch(algo, encoder_file)
    actions, _ = model.predict(observations, deterministic=True)
    assert actions.shape == (N, 2) and np.all(np.abs(actions) <= 1.0)
    again, _ = PPO.load(path, device="cpu").predict(observations, deterministic=True)
    np.testing.assert_array_equal(actions, again)
    if algo == "mappo":  # the actor reads only the local slice
        changed = observations.copy()
        changed[:, 14:] += 1.0
        np.testing.assert_array_equal(model.predict(changed, deterministic=True)[0], actions)


def test_metrics_reach_tensorboard_once_per_scene_episode(runs: dict[str, Path]) -> None:
    (events,) = (runs["ippo"].parent / "tensorboard").glob("PPO_1/events.out.tfevents.*")
    scalars = EventAccumulator(str(events)).Reload()
    tags = set(scalars.Tags()["scalars"])
    assert {f"mapf/{name}" for name in METRICS} <= tags
    # one 128-step rollout = one episode per scene, seen by all 4 agents, counted once
    assert [e.value for e in scalars.Scalars("mapf/episodes")] == [SCENES, SCENES]
    for e in scalars.Scalars("mapf/agent_success"):
        assert 0.0 <= e.value <= 1.0


def test_resume_continues_to_total_steps(tmp_path: Path) -> None:
    out = tmp_path / "run"
    train(_config(total_steps=ROLLOUT), out, progress_bar=False)
    assert model_timesteps(out / MODEL_FILE) == ROLLOUT
    train(_config(total_steps=2 * ROLLOUT), out, progress_bar=False)
    assert model_timesteps(out / MODEL_FILE) == 2 * ROLLOUT
    assert read_run(out)["resumes"] == [{"from": MODEL_FILE, "num_timesteps": ROLLOUT}]
    assert [p.name for p in (out / "tensorboard").iterdir()] == ["PPO_1"]  # same TB run
    # a newer checkpoint than model.zip wins (as after an interrupted run)
    (out / MODEL_FILE).unlink()
    assert latest_model(out) == out / "checkpoints" / f"ppo_{2 * ROLLOUT}_steps.zip"


def test_resumed_wm_mappo_keeps_its_h_normalization(tmp_path: Path,
                                                   encoder_file: Path) -> None:
    out = tmp_path / "wm"
    train(_config("wm-mappo", encoder_path=str(encoder_file), total_steps=ROLLOUT), out,
          progress_bar=False)
    data = json.loads((out / CONFIG_FILE).read_text())
    data["encoder"]["h_normalization"]["scale"] = 0.125  # a marker: refitting would change it
    (out / CONFIG_FILE).write_text(json.dumps(data))
    train(_config("wm-mappo", encoder_path=str(encoder_file), total_steps=2 * ROLLOUT), out,
          progress_bar=False)
    assert read_run(out)["encoder"]["h_normalization"]["scale"] == 0.125


def test_resume_with_value_normalization(tmp_path: Path) -> None:
    out = tmp_path / "run"
    train(_config(total_steps=ROLLOUT, normalize_values=True), out, progress_bar=False)
    assert (out / "vecnormalize.pkl").is_file()
    assert (out / "checkpoints" / f"ppo_vecnormalize_{ROLLOUT}_steps.pkl").is_file()
    train(_config(total_steps=2 * ROLLOUT, normalize_values=True), out, progress_bar=False)
    assert model_timesteps(out / MODEL_FILE) == 2 * ROLLOUT


@pytest.mark.parametrize(("changes", "message"), [
    ({"algo": "sac"}, r"algo must be one of \['ippo', 'mappo', 'wm-mappo'\]"),
    ({"algo": "wm-mappo"}, "needs encoder_path"),
    ({"n_minibatches": 3}, "n_minibatches=3"),
    ({"gamma": 1.5}, "gamma"),
    ({"learning_rate": 0.0}, "learning_rate"),
    ({"n_agents": 0}, "n_agents"),
    ({"env_options": {"lidar_rnage": 0.1}}, "lidar_rnage"),
    ({"env_options": {"n_agents": 3}}, "n_agents"),
    ({"clip_range_vf": float("nan")}, "clip_range_vf"),
    ({"encoder_path": 3}, "encoder_path"),
    ({"encoder_precision": "float16"}, r"encoder_precision must be one of \['auto'"),
])
def test_bad_config_is_refused(changes: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        PPOConfig(**changes)


def test_config_round_trips_and_cites_its_sources() -> None:
    config = _config("mappo", clip_range_vf=None)
    assert PPOConfig.from_dict(json.loads(json.dumps(config.to_dict()))) == config
    defaults = PPOConfig()
    assert (defaults.clip_range, defaults.gamma, defaults.gae_lambda, defaults.ent_coef,
            defaults.n_epochs, defaults.n_minibatches) == (0.2, 0.9, 0.9, 1e-4, 5, 2)
    assert defaults.batch_size == 128 * 8 * 20 // 2
    assert all(source for *_, source in PPOConfig.describe())
    with pytest.raises(ValueError, match="unknown PPOConfig keys"):
        PPOConfig.from_dict({"algo": "ippo", "lr": 1.0})


def test_bad_runs_fail_before_training(tmp_path: Path, encoder_file: Path,
                                       runs: dict[str, Path]) -> None:
    wrong_size = _config("wm-mappo", encoder_path=str(encoder_file), env_options={})
    with pytest.raises(ValueError, match=r"map_size=16 .* map_resolution=64"):
        train(wrong_size, tmp_path / "a", progress_bar=False)
    missing = _config("wm-mappo", encoder_path=str(tmp_path / "none.pt"))
    with pytest.raises(ValueError, match=r"none\.pt"):
        train(missing, tmp_path / "b", progress_bar=False)
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()

    ippo_dir = runs["ippo"].parent
    before = (ippo_dir / MODEL_FILE).stat().st_mtime_ns, (ippo_dir / CONFIG_FILE).read_bytes()
    with pytest.raises(ValueError, match="algo='ippo'"):
        train(_config("mappo", total_steps=4 * ROLLOUT), ippo_dir, progress_bar=False)
    with pytest.raises(ValueError, match=r"changed \['gamma'\]"):
        train(_config(gamma=0.99, total_steps=4 * ROLLOUT), ippo_dir, progress_bar=False)
    with pytest.raises(ValueError, match="resume=True"):
        train(_config(total_steps=4 * ROLLOUT), ippo_dir, progress_bar=False, resume=False)
    after = (ippo_dir / MODEL_FILE).stat().st_mtime_ns, (ippo_dir / CONFIG_FILE).read_bytes()
    assert after == before


def test_cli(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    for argv in (["--algo", "sac"], ["--algo", "wm-mappo"], ["--agents", "0"]):
        with pytest.raises(SystemExit) as exit_info:
            cli.main([*argv, "--out", str(tmp_path / "x")])
        assert exit_info.value.code == 2
    assert not (tmp_path / "x").exists()
    argv = ["--algo", "ippo", "--agents", str(N), "--steps", str(ROLLOUT // 2), "--n-envs", "1",
            "--out", str(tmp_path / "run"), "--no-progress", "--checkpoint-every", "0"]
    assert cli.main(argv) == 0
    assert "model saved to" in capsys.readouterr().out
    assert model_timesteps(tmp_path / "run" / MODEL_FILE) == ROLLOUT // 2
    assert cli.main([*argv[:-3], "--no-resume", "--no-progress"]) == 2  # the run exists


def _agent_success(env, policy, seeds: range) -> float:
    return float(np.mean([run_episode(env, policy, seed)["agent_success"] for seed in seeds]))


def test_ippo_learns_to_reach_goals(tmp_path: Path) -> None:
    """IPPO on 4 agents, 51k agent-steps (~10 s here): far above random actions on 8 held-out
    seeds, deterministic actions. Measured: 1.000 vs 0.031 for training seeds 0-3."""
    config = PPOConfig(algo="ippo", n_agents=4, n_envs=4, total_steps=50_000,
                       learning_rate=1e-3, seed=0, checkpoint_every=0)
    start = time.perf_counter()
    model = PPO.load(train(config, tmp_path / "ippo", progress_bar=False), device="cpu")
    seconds = time.perf_counter() - start
    env = mapf_env.parallel_env(n_agents=4)
    seeds = range(10_000, 10_008)  # training scenes use seeds 0..3 and their own streams
    trained = _agent_success(env, lambda obs: model.predict(obs, deterministic=True)[0], seeds)
    rng = np.random.default_rng(0)
    random = _agent_success(env, random_policy(rng), seeds)
    print(f"IPPO 4 agents, {model.num_timesteps} agent-steps in {seconds:.1f} s: agent "
          f"success trained {trained:.3f} vs random {random:.3f}")
    assert trained >= random + 0.5 and trained >= 0.75
