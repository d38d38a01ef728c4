"""Mixed crowds: scenes with different numbers of robots in one SB3 VecEnv and one PPO batch.

Config (PPOConfig.n_agents as a list), the vec env (per-scene sizes, seeding, processes,
truncation, MAPPO padding, one encoder call per step), the metrics callback, training, resume,
loading the actor at another N, and mapf-train's --agents.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
from stable_baselines3 import PPO
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from mapf_env.metrics import METRICS, episode_metrics
from sb3_ext import cli
from sb3_ext.callbacks import MapfMetricsCallback
from sb3_ext.config import PPOConfig
from sb3_ext.evaluate import evaluate
from sb3_ext.latent_normalization import fit_latent_normalization
from sb3_ext.loading import load_actor
from sb3_ext.map_to_latent import MapToLatent
from sb3_ext.observations import rotation_indices
from sb3_ext.representations import DownsampledMap
from sb3_ext.runs import CONFIG_FILE, model_timesteps, read_run
from sb3_ext.training import train
from sb3_ext.vec_env import make_mapf_vec_env
from tests.sb3_ext.conftest import TINY_MAP
from tests.sb3_ext.rollouts import StepRecorder, random_actions, rollout

D = 14
MIX = (2, 3, 5)
SCENES = 4  # sizes 2, 3, 5, 2: 12 sub-envs
SIZES = (2, 3, 5, 2)
STARTS = (0, 2, 5, 10)


def _actions(steps: int, n: int = sum(SIZES), seed: int = 0) -> np.ndarray:
    return random_actions(steps, n, seed)


# --- config ---------------------------------------------------------------------------


def test_config_of_a_mix() -> None:
    config = PPOConfig(n_agents=[10, 20, 40], n_envs=7, n_steps=4)
    assert config.n_agents == (10, 20, 40) and config.agent_counts == (10, 20, 40)
    assert config.scene_agents == (10, 20, 40, 10, 20, 40, 10)
    assert config.rollout_size == 4 * 150 and config.batch_size == 4 * 150 // 2
    assert config.navigation.n_agents == 40 and config.navigation_for(10).n_agents == 10
    data = json.loads(json.dumps(config.to_dict()))
    assert data["n_agents"] == [10, 20, 40] and config.to_dict()["n_agents"] == [10, 20, 40]
    assert PPOConfig.from_dict(data) == config
    single = PPOConfig(n_agents=[7])
    assert single.n_agents == 7 and single == PPOConfig(n_agents=7)
    assert single.agent_counts == (7,) and single.scene_agents == (7,) * 23  # round(160 / 7)
    assert PPOConfig.from_dict(json.loads(json.dumps(single.to_dict()))).n_agents == 7
    assert PPOConfig().rollout_size == 128 * 8 * 20  # the single-N formula


@pytest.mark.parametrize(("n_agents", "message"), [
    ([], "n_agents must be an int >= 1 or a list of distinct ints >= 1, got an empty list"),
    ([10, 0], r"got \[10, 0\]: 0 is not an int >= 1"),
    ([-2], "-2 is not an int >= 1"),
    ([10, 10, 20], r"\[10\] repeated"),
    ([10, True], "True is not an int"),
    ([20.0], "20.0 is not an int"),
    (20.0, "got 20.0"),
    ("20", "got '20'"),
    ([10, 100_000], "n_agents=100000 cannot be spawned"),
    (100_000, "n_agents=100000 cannot be spawned"),
])
def test_bad_agent_mix_is_refused(n_agents, message: str) -> None:
    with pytest.raises(ValueError, match=message) as error:
        PPOConfig(n_agents=n_agents)
    assert "n_agents" in str(error.value)


def test_an_explicit_n_envs_below_the_number_of_counts_is_refused() -> None:
    counts = [2, 3, 4, 5, 6, 7, 8, 9, 10]
    with pytest.raises(ValueError, match="n_envs must be at least the number of counts") as error:
        PPOConfig(n_agents=counts, n_envs=8)
    assert "n_agents" in str(error.value)
    assert PPOConfig(n_agents=counts).n_envs == 27  # the rule: whole rounds, round(160/54) = 3


def test_a_count_above_a_scenario_familys_capacity_is_refused_before_training() -> None:
    with pytest.raises(ValueError, match="n_agents=130 does not fit scenario 'rooms'"):
        PPOConfig(n_agents=[20, 130], env_options={"scenario": "rooms"})
    assert PPOConfig(n_agents=[20, 120], env_options={"scenario": "rooms"}).agent_counts == \
        (20, 120)


# --- the vec env ----------------------------------------------------------------------


@pytest.mark.parametrize(("algo", "dim"), [("ippo", D), ("mappo", D + 5 * D),
                                           ("wm-mappo", D + 48)])
def test_scene_sizes_and_shapes(algo: str, dim: int) -> None:
    venv = make_mapf_vec_env(algo, list(MIX), SCENES, encoder=DownsampledMap())
    assert venv.num_envs == 12 and venv.n_scenes == SCENES
    assert venv.scene_sizes == SIZES and venv.scene_starts == STARTS
    assert venv.scene_of_env.tolist() == [0, 0, 1, 1, 1, 2, 2, 2, 2, 2, 3, 3]
    assert venv.agent_counts == MIX and venv.n_agents == MIX
    assert venv.observation_space.shape == (dim,)
    observations = venv.reset()
    assert observations.shape == (12, dim) and not np.isnan(observations).any()
    assert venv.seed(5) == [5, 5, 6, 6, 6, 7, 7, 7, 7, 7, 8, 8]
    venv.close()
    single = make_mapf_vec_env(algo, 3, 2, encoder=DownsampledMap())
    assert single.n_agents == 3 and single.scene_sizes == (3, 3)
    assert single.scene_starts == (0, 3) and single.agent_counts == (3,)
    single.close()


@pytest.mark.parametrize("algo", ["ippo", "mappo", "wm-mappo"])
def test_each_scene_starts_as_a_single_n_env_seeded_seed_plus_k(algo: str) -> None:
    """Scene k of a mix is the scene a one-scene env of its N gives with seed + k.

    The local observations (and h, which is the same map's) match exactly, so every
    sub-env sees its own scene's robots.
    """
    encoder = DownsampledMap()
    observations = make_mapf_vec_env(algo, list(MIX), SCENES, seed=11, encoder=encoder).reset()
    for k, (start, size) in enumerate(zip(STARTS, SIZES, strict=True)):
        alone = make_mapf_vec_env(algo, size, 1, seed=11 + k, encoder=encoder).reset()
        rows = observations[start:start + size]
        np.testing.assert_array_equal(rows[:, :D], alone[:, :D])
        if algo == "wm-mappo":
            np.testing.assert_array_equal(rows[:, D:], alone[:, D:])
        if algo == "mappo":  # the own scene's block, then zeros up to the largest count
            np.testing.assert_array_equal(rows[:, D:D + size * D], alone[:, D:])


def test_mappo_critic_block_is_padded_to_the_largest_count() -> None:
    venv = make_mapf_vec_env("mappo", list(MIX), SCENES, env_options={"max_cycles": 5}, seed=2)
    observations = [venv.reset()]
    terminal = None
    for actions in _actions(5):
        step_obs, _, dones, infos = venv.step(actions)
        observations.append(step_obs)
    assert dones.all()
    terminal = np.stack([info["terminal_observation"] for info in infos])
    venv.close()
    assert venv.slices["critic"] == slice(D, D + 5 * D)
    for obs in [*observations, terminal]:
        for start, size in zip(STARTS, SIZES, strict=True):
            rows = obs[start:start + size]
            local = rows[:, :D]
            block = rows[:, D:].reshape(size, 5, D)
            # agent i's block: i, i+1, ..., i-1 of its own scene, then 5 - N zero slots
            np.testing.assert_array_equal(block[:, :size], local[rotation_indices(size)])
            assert not block[:, size:].any()
            assert venv.observation_space.contains(rows[0])


@pytest.mark.parametrize("algo", ["ippo", "mappo", "wm-mappo"])
def test_same_seed_same_trajectories_across_auto_resets(algo: str) -> None:
    def build(seed: int, num_cpus: int = 0):
        return make_mapf_vec_env(algo, list(MIX), SCENES, env_options={"max_cycles": 5}, seed=seed,
                                 encoder=DownsampledMap(), num_cpus=num_cpus)

    actions = _actions(12)
    first, second = rollout(build(3), actions), rollout(build(3), actions)
    assert sum(bool(step[2].all()) for step in first[1:]) == 2  # two episode ends
    for a, b in zip(first, second, strict=True):
        for x, y in zip(a[:3], b[:3], strict=True):
            np.testing.assert_array_equal(x, y)
    assert not np.array_equal(first[0][0], build(4).reset())
    if algo == "mappo":  # processes: 2 scenes each, so process 1 starts at scene 2 (seed 5)
        multi = rollout(build(3, num_cpus=2), actions)
        for a, b in zip(first, multi, strict=True):
            for x, y in zip(a[:3], b[:3], strict=True):
                np.testing.assert_array_equal(x, y)
        truncated = multi[5][3]
        assert len(truncated) == 12 and all(
            info["TimeLimit.truncated"] and info["terminal_observation"].shape == (D + 5 * D,)
            for info in truncated)


def test_multiprocess_mix_with_uneven_groups_matches_in_process() -> None:
    """3 scenes over 2 processes: (2, 3) and (5): the sub-env total is not scenes · first N."""
    actions = _actions(8, n=10)
    in_process = rollout(make_mapf_vec_env("ippo", list(MIX), 3, env_options={"max_cycles": 6},
                                            seed=9), actions)
    venv = make_mapf_vec_env("ippo", list(MIX), 3, env_options={"max_cycles": 6}, seed=9,
                             num_cpus=2)
    assert venv.num_envs == 10 and venv.venv.venv.idx_starts == [0, 5, 10]
    multi = rollout(venv, actions)
    assert len(venv.reset_infos) == 10
    for a, b in zip(in_process, multi, strict=True):
        for x, y in zip(a[:3], b[:3], strict=True):
            np.testing.assert_array_equal(x, y)


# A mix of a 1-robot and a 4-robot scene where, with seed 1 and goal_radius 0.8, the robot
# alone starts 0.72 from its goal and so terminates at step 1, while the 4-robot scene runs
# into the 5-step limit: the two scenes' episode ends fall on different steps.
DESYNC = {"n_agents": [1, 4], "n_envs": 2, "env_options": {"max_cycles": 5, "goal_radius": 0.8},
          "seed": 1}


def test_termination_and_truncation_reach_the_right_sub_envs() -> None:
    venv = make_mapf_vec_env("mappo", **DESYNC)
    venv.reset()
    steps = [venv.step(np.zeros((5, 2), np.float32)) for _ in range(5)]
    venv.close()
    dones = np.array([step[2] for step in steps])
    assert dones.tolist() == [[True] + [False] * 4] + [[False] * 5] * 3 + [[False] + [True] * 4]
    terminated, truncated = steps[0][3], steps[4][3]
    assert terminated[0]["TimeLimit.truncated"] is False
    assert episode_metrics(terminated[0])["episode_success"] == 1.0
    assert terminated[0]["terminal_observation"].shape == (D + 4 * D,)
    assert not any("terminal_observation" in info for info in terminated[1:])
    assert not any(info["TimeLimit.truncated"] or "terminal_observation" in info
                   for info in truncated[:1])
    for i in range(1, 5):
        assert truncated[i]["TimeLimit.truncated"] is True
        assert episode_metrics(truncated[i]) == episode_metrics(truncated[1])  # one summary
        # the terminal observation is that agent's own row of the truncated scene
        own = truncated[i]["terminal_observation"]
        block = own[D:].reshape(4, D)
        np.testing.assert_array_equal(block[0], own[:D])
        assert not np.array_equal(own, steps[4][0][i])  # observations are the reset's


def test_ppo_bootstraps_only_the_truncated_scene() -> None:
    """SB3 adds gamma · V(terminal_observation) at the truncated scene's step, not elsewhere."""
    options = {k: v for k, v in DESYNC.items() if k != "seed"}
    venv = make_mapf_vec_env("ippo", **options)
    model = PPO("MlpPolicy", venv, n_steps=6, batch_size=15, n_epochs=1, seed=1,
                      device="cpu")
    recorder = StepRecorder()
    model.learn(total_timesteps=30, callback=recorder)
    venv.close()
    dones = np.array([step[0] for step in recorder.steps])
    assert dones[:5].tolist() == [[True] + [False] * 4] + [[False] * 5] * 3 + [
        [False] + [True] * 4]
    buffer = model.rollout_buffer.rewards
    raw = np.array([step[2] for step in recorder.steps])
    np.testing.assert_array_equal(buffer[:4], raw[:4])  # the terminated step 0: no bootstrap
    np.testing.assert_array_equal(buffer[4, 0], raw[4, 0])
    assert np.all(buffer[4, 1:] != raw[4, 1:])  # += gamma * V(terminal_observation)
    assert all(recorder.steps[4][1][i]["TimeLimit.truncated"] for i in range(1, 5))


@pytest.mark.parametrize("encoder_kind", ["downsampled", "frozen"])
def test_wm_mappo_mix_encodes_all_scenes_in_one_call_per_step(encoder_kind: str,
                                                              encoder_file: Path) -> None:
    if encoder_kind == "frozen":
        from wm_encoder.export import load_encoder
        encoder, options = load_encoder(encoder_file), {"map_resolution": TINY_MAP}
    else:
        encoder, options = DownsampledMap(), {}
    options["max_cycles"] = 5

    def run(batch_maps: bool) -> tuple[list[np.ndarray], int]:
        venv = make_mapf_vec_env("wm-mappo", list(MIX), SCENES, env_options=options, seed=4,
                                 encoder=encoder, batch_maps=batch_maps)
        out = [venv.reset()]
        for actions in _actions(12):
            observations, _, _, infos = venv.step(actions)
            out.append(observations)
            out += [info["terminal_observation"] for info in infos
                    if "terminal_observation" in info]
        calls = sum(markov.par_env.map_to_h.n_calls for markov in venv.venv.venv.vec_envs)
        venv.close()
        return out, calls

    (batched, batched_calls), (single, single_calls) = run(True), run(False)
    assert batched_calls == 1 + 12  # one call per reset/step for all scenes
    assert single_calls == SCENES * (1 + 12) + SCENES * 2  # + 2 auto-resets per scene
    assert len(batched) == len(single) == 1 + 12 + 2 * 12
    for a, b in zip(batched, single, strict=True):
        assert not np.isnan(a).any()
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-6)


def test_h_normalization_of_a_mix_weights_each_map_by_its_agents() -> None:
    raw = MapToLatent(DownsampledMap())
    kwargs = {"seed": 3, "episodes": 2, "steps": 10}
    three, five = (fit_latent_normalization(raw, n, **kwargs) for n in (3, 5))
    mix = fit_latent_normalization(raw, (3, 5), **kwargs)
    assert fit_latent_normalization(raw, [5], **kwargs) == five
    assert mix == fit_latent_normalization(raw, (3, 5), **kwargs)
    # equally many maps per count (no episode ends in 10 steps): shift = (3·mean3 + 5·mean5)/8
    np.testing.assert_allclose(mix.shift, (3 * np.array(three.shift) + 5 * np.array(five.shift))
                               / 8, rtol=0, atol=1e-6)


def test_metrics_callback_arguments() -> None:
    assert MapfMetricsCallback(scene_sizes=[2, 3]).scene_sizes == (2, 3)
    with pytest.raises(ValueError, match="not both"):
        MapfMetricsCallback(2, scene_sizes=[2, 3])
    with pytest.raises(ValueError, match="scene_sizes must be a non-empty list"):
        MapfMetricsCallback(scene_sizes=[])
    with pytest.raises(ValueError, match="scene_sizes must be a non-empty list"):
        MapfMetricsCallback(scene_sizes=[2, 0])


# --- training -------------------------------------------------------------------------


def _config(algo: str, encoder_file: Path | None = None, **changes) -> PPOConfig:
    options = {"n_agents": [2, 3], "n_envs": 3, "n_steps": 8, "total_steps": 2 * 8 * 7,
               "checkpoint_every": 0, "env_options": {"max_cycles": 8}, **changes}
    if algo == "wm-mappo":
        options["env_options"] = {**options["env_options"], "map_resolution": TINY_MAP}
        options["encoder_path"] = str(encoder_file)
    return PPOConfig(algo=algo, **options)


@pytest.mark.parametrize("algo", ["ippo", "mappo", "wm-mappo"])
def test_a_mix_trains_saves_and_its_actor_evaluates_at_another_n(
        algo: str, tmp_path: Path, encoder_file: Path) -> None:
    config = _config(algo, encoder_file)  # scenes of 2, 3, 2 robots: 7 sub-envs
    path = train(config, tmp_path / "run", progress_bar=False)
    assert model_timesteps(path) == 2 * 8 * 7
    run = read_run(tmp_path / "run")
    assert run["config"] == config
    assert json.loads((tmp_path / "run" / CONFIG_FILE).read_text())["config"]["n_agents"] == [2, 3]
    critic = (D, D + 3 * D) if algo == "mappo" else run["layout"]["slices"]["critic"]
    assert run["layout"]["slices"]["critic"] == list(critic)
    loaded = load_actor(tmp_path / "run")
    assert loaded.config == config
    results = evaluate(loaded.actor, algo, 4, [0], env_options=run["config"].env_options)
    assert results[0]["n_agents"] == 4 and 0.0 <= results[0]["agent_success"] <= 1.0
    if algo == "ippo":  # per-count metrics, besides the overall ones, once per rollout
        (events,) = (tmp_path / "run" / "tensorboard").glob("PPO_1/events.out.tfevents.*")
        scalars = EventAccumulator(str(events)).Reload()
        tags = set(scalars.Tags()["scalars"])
        for prefix in ("mapf", "mapf/n2", "mapf/n3"):
            assert {f"{prefix}/{name}" for name in METRICS} <= tags, prefix
        # one 8-step episode per scene and rollout: 3 scenes, two of 2 robots, one of 3
        assert [e.value for e in scalars.Scalars("mapf/episodes")] == [3, 3]
        assert [e.value for e in scalars.Scalars("mapf/n2/episodes")] == [2, 2]
        assert [e.value for e in scalars.Scalars("mapf/n3/episodes")] == [1, 1]


def test_resume_with_another_mix_names_both(tmp_path: Path) -> None:
    out = tmp_path / "run"
    train(_config("ippo", total_steps=8 * 7), out, progress_bar=False)
    before = (out / CONFIG_FILE).read_bytes()
    for other, named in (([3, 2], r"\[3, 2\]"), (2, "2:"), ([2, 3, 4], r"\[2, 3, 4\]")):
        with pytest.raises(ValueError, match=rf"n_agents=\[2, 3\]; .*n_agents={named}"):
            train(_config("ippo", n_agents=other, total_steps=2 * 8 * 7), out,
                  progress_bar=False)
    assert (out / CONFIG_FILE).read_bytes() == before
    train(_config("ippo", total_steps=2 * 8 * 7), out, progress_bar=False)  # same mix: resumes
    assert model_timesteps(out / "model.zip") == 2 * 8 * 7


# --- mapf-train --agents --------------------------------------------------------------


@pytest.mark.parametrize(("agents", "message"), [
    (["0"], "n_agents must be an int >= 1"),
    (["-3"], "-3 is not an int >= 1"),
    (["10", "10"], r"\[10\] repeated"),
    (["2.5"], "argument --agents: invalid int value: '2.5'"),
    (["x"], "argument --agents: invalid int value: 'x'"),
    (["100000"], "n_agents=100000 cannot be spawned"),
    (["2", "3", "4"], "n_envs must be at least the number of counts"),
])
def test_cli_refuses_bad_agents_before_training(agents: list[str], message: str,
                                                tmp_path: Path,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exit_info:
        cli.main(["--agents", *agents, "--n-envs", "2", "--out", str(tmp_path / "x")])
    assert exit_info.value.code == 2
    errors = [line for line in capsys.readouterr().err.splitlines()
              if line.startswith("mapf-train: error: ")]
    assert len(errors) == 1 and errors[0].count("mapf-train") == 1
    assert re.search(message, errors[0]), errors[0]
    assert not (tmp_path / "x").exists()


def test_cli_trains_a_mix(tmp_path: Path) -> None:
    argv = ["--algo", "ippo", "--agents", "2", "3", "--n-envs", "2", "--steps", "8",
            "--out", str(tmp_path / "run"), "--no-progress", "--checkpoint-every", "0"]
    assert cli.main(argv) == 0
    assert read_run(tmp_path / "run")["config"].n_agents == (2, 3)
    assert cli.build_parser().parse_args(["--agents", "7", "--out", "o"]).agents == [7]
    assert PPOConfig(n_agents=[7]).n_agents == 7  # one value: the int
