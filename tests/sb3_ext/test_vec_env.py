"""The SB3 VecEnv (sb3_ext.vec_env): sizes, truncation vs termination, seeding, metrics."""

from __future__ import annotations

import numpy as np
import pytest
from stable_baselines3 import PPO

from mapf_env.metrics import episode_metrics, own_metrics
from sb3_ext.algos import ALGOS
from sb3_ext.representations import DownsampledMap
from sb3_ext.vec_env import make_mapf_vec_env
from tests.sb3_ext.rollouts import StepRecorder, random_actions, rollout

D = 14



@pytest.mark.parametrize(("layout", "dim"), [("ippo", D), ("mappo", D + 3 * D),
                                             ("wm-mappo", D + 48)])
def test_sizes(layout: str, dim: int) -> None:
    venv = make_mapf_vec_env(layout, 3, 2, encoder=DownsampledMap())
    assert venv.num_envs == 6 and (venv.n_agents, venv.n_scenes) == (3, 2)
    assert venv.observation_space.shape == (dim,) and venv.action_space.shape == (2,)
    observations = venv.reset()
    assert observations.shape == (6, dim) and observations.dtype == np.float32
    assert venv.slices["local"] == slice(0, D) and venv.render_mode is None
    venv.close()


def test_truncation_reaches_sb3_with_terminal_observation_and_metrics() -> None:
    venv = make_mapf_vec_env("mappo", 3, 2, env_options={"max_cycles": 5})
    venv.reset()
    actions = random_actions(5, 6)
    for t in range(4):
        _, _, dones, infos = venv.step(actions[t])
        assert not dones.any()
        assert not any(i["TimeLimit.truncated"] or i["episode_over"] for i in infos)
    observations, _, dones, infos = venv.step(actions[4])
    assert dones.all()
    for i, info in enumerate(infos):
        assert info["TimeLimit.truncated"] is True
        terminal = info["terminal_observation"]
        assert terminal.shape == (D + 3 * D,) and venv.observation_space.contains(terminal)
        assert not np.array_equal(terminal, observations[i])  # observations are the reset's
        # one team summary per scene
        assert episode_metrics(info) == episode_metrics(infos[3 * (i // 3)]) is not None
        assert own_metrics(info) is not None
    venv.close()


def test_full_reset_infos_are_refused_in_a_supersuit_vec_env() -> None:
    # SuperSuit merges an auto-reset's infos over the last step's: full ones would erase
    # TimeLimit.truncated and the metrics
    with pytest.raises(ValueError, match="reset_infos must be False"):
        make_mapf_vec_env("ippo", 2, 1, env_options={"reset_infos": True})


def test_ppo_bootstraps_at_truncation_not_at_termination() -> None:
    venv = make_mapf_vec_env("ippo", 2, 1, env_options={"max_cycles": 5})
    # First episode scripted with every robot on its goal: it terminates at step 1; the
    # auto-reset then samples a layout that runs into the 5-step limit at rollout step 5.
    on_goal = [[-0.5, 0.0], [0.5, 0.0]]
    venv.set_options({"agent_positions": on_goal, "goal_positions": on_goal})
    model = PPO("MlpPolicy", venv, n_steps=8, batch_size=16, n_epochs=1, seed=0, device="cpu")
    recorder = StepRecorder()
    model.learn(total_timesteps=16, callback=recorder)
    dones = np.array([step[0] for step in recorder.steps])
    assert dones.tolist() == [[True, True]] + [[False, False]] * 4 + [[True, True]] * 1 + \
        [[False, False]] * 2
    terminated, truncated = recorder.steps[0][1], recorder.steps[5][1]
    assert all(not info["TimeLimit.truncated"] and "terminal_observation" in info
               and episode_metrics(info)["episode_success"] == 1.0 for info in terminated)
    assert all(info["TimeLimit.truncated"] and "terminal_observation" in info
               and info["episode_over"] for info in truncated)
    buffer = model.rollout_buffer.rewards
    np.testing.assert_array_equal(buffer[0], recorder.steps[0][2])  # no bootstrap
    assert np.all(buffer[5] != recorder.steps[5][2])  # += gamma * V(terminal_observation)
    venv.close()


def test_termination_by_reaching_goals_is_not_truncation() -> None:
    venv = make_mapf_vec_env("wm-mappo", 2, 2, env_options={"goal_radius": 10.0},
                             encoder=DownsampledMap())
    venv.reset()
    _, _, dones, infos = venv.step(np.zeros((4, 2), np.float32))
    assert dones.all()
    assert all(not info["TimeLimit.truncated"] and "terminal_observation" in info
               and episode_metrics(info)["episode_success"] == 1.0 for info in infos)
    venv.close()


@pytest.mark.parametrize("layout", ALGOS)
def test_same_seed_same_trajectories(layout: str) -> None:
    def build(seed: int):
        position = {"observe_position": True} if layout == "wm-local" else {}
        return make_mapf_vec_env(layout, 3, 2, env_options={"max_cycles": 20, **position},
                                 seed=seed, encoder=DownsampledMap())

    actions = random_actions(60, 6)
    first, second = rollout(build(7), actions), rollout(build(7), actions)
    assert sum(bool(step[2].any()) for step in first[1:]) == 3  # episode boundaries crossed
    for a, b in zip(first, second, strict=True):
        for x, y in zip(a[:3], b[:3], strict=True):
            np.testing.assert_array_equal(x, y)
    other = build(8).reset()
    assert not np.array_equal(first[0][0], other)
    scenes = first[0][0].reshape(2, 3, -1)
    assert not np.array_equal(scenes[0], scenes[1])  # scenes get seed and seed + 1


def test_seed_applies_at_next_reset_and_ppo_seed_works() -> None:
    venv = make_mapf_vec_env("ippo", 2, 2, seed=None)
    assert venv.seed(11) == [11, 11, 12, 12]
    seeded = venv.reset()
    venv.seed(11)
    np.testing.assert_array_equal(venv.reset(), seeded)
    assert not np.array_equal(venv.reset(), seeded)  # an unseeded reset continues the stream
    venv.close()


def test_multiprocess_matches_in_process() -> None:
    actions = random_actions(25, 8)
    in_process = rollout(make_mapf_vec_env("mappo", 2, 4, env_options={"max_cycles": 10}), actions)
    venv = make_mapf_vec_env("mappo", 2, 4, env_options={"max_cycles": 10}, num_cpus=2)
    multi = rollout(venv, actions)
    assert len(venv.reset_infos) == 8 and all(info == {} for info in venv.reset_infos)
    for a, b in zip(in_process, multi, strict=True):
        for x, y in zip(a[:3], b[:3], strict=True):
            np.testing.assert_array_equal(x, y)
    last_infos = multi[10][3]
    assert all(info["TimeLimit.truncated"] and info["episode_over"] for info in last_infos)


def test_bad_arguments() -> None:
    with pytest.raises(ValueError, match=r"algo must be one of.*'ippo', 'mappo', 'wm-mappo'"):
        make_mapf_vec_env("maddpg", 2)
    with pytest.raises(ValueError, match="needs an encoder"):
        make_mapf_vec_env("wm-mappo", 2)
    with pytest.raises(ValueError, match="n_agents"):
        make_mapf_vec_env("ippo", 2, env_options={"n_agents": 3})
    with pytest.raises(ValueError, match="unknown option"):
        make_mapf_vec_env("ippo", 2, env_options={"max_steps": 3})


@pytest.mark.parametrize("encoder_kind", ["downsampled", "frozen"])
def test_batched_maps_match_per_scene_encoding(encoder_kind: str) -> None:
    """wm-mappo in-process encodes all scenes' maps in one call per step.

    Observations and terminal observations equal the per-scene (batch 1) path up to float
    rounding.
    """
    if encoder_kind == "frozen":
        import torch as th

        from wm_encoder.config import ModelConfig
        from wm_encoder.export import FrozenEncoder
        from wm_encoder.model import MapEncoder

        th.manual_seed(0)
        encoder = FrozenEncoder(MapEncoder(ModelConfig()))
    else:
        encoder = DownsampledMap()

    def run(batch_maps: bool) -> tuple[list[np.ndarray], int]:
        venv = make_mapf_vec_env("wm-mappo", 3, 3, env_options={"max_cycles": 5}, seed=4,
                                 encoder=encoder, batch_maps=batch_maps)
        out = [venv.reset()]
        for actions in random_actions(12, 9):
            observations, _, dones, infos = venv.step(actions)
            out.append(observations)
            out += [info["terminal_observation"] for info in infos if "terminal_observation"
                    in info]
            assert ("terminal_observation" in infos[0]) == dones[0]
        calls = sum(markov.par_env.map_to_h.n_calls for markov in venv.venv.venv.vec_envs)
        venv.close()
        return out, calls

    (batched, batched_calls), (single, single_calls) = run(True), run(False)
    assert batched_calls == 1 + 12  # one call per reset/step for all 3 scenes
    assert single_calls == 3 * (1 + 12) + 3 * 2  # per scene: reset, steps, 2 auto-resets
    assert len(batched) == len(single) == 1 + 12 + 2 * 9
    for a, b in zip(batched, single, strict=True):
        assert not np.isnan(a).any()
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-6)


RESPAWN = {"contact_response": "respawn", "half_size": 0.4}
"""Six robots in a small square: contacts, so respawns, within a few steps."""


def test_a_respawn_is_done_for_that_sub_env_only_with_its_fresh_observation() -> None:
    venv = make_mapf_vec_env("ippo", 6, 2, env_options=RESPAWN, seed=1)
    venv.reset()
    scenes = venv.venv.venv.vec_envs  # SuperSuit's MarkovVectorEnvs, one per scene
    rng, seen = np.random.default_rng(0), 0
    for _ in range(100):
        observations, _, dones, infos = venv.step(
            rng.choice([-1.0, 1.0], (12, 2)).astype(np.float32))
        over = np.array([info.get("episode_over", False) for info in infos])
        respawned = dones.astype(bool) & ~over
        if not respawned.any():
            continue
        seen += 1
        for index in np.flatnonzero(respawned).tolist():
            scene = scenes[index // 6].par_env.unwrapped
            assert infos[index]["in_collision"] and not infos[index]["TimeLimit.truncated"]
            assert "terminal_observation" not in infos[index]  # a termination: no bootstrap
            np.testing.assert_allclose(observations[index, :2],
                                       scene.goals[index % 6] - scene.positions[index % 6],
                                       rtol=1e-6, atol=1e-6)  # the new attempt's first
        # the scene goes on: the others are not done, and nothing carries episode metrics
        assert not any(info.get("episode_over") for info in infos)
        assert not dones.astype(bool)[~respawned].any()
    assert seen > 0
    venv.close()


def test_ppo_trains_with_respawn_and_sees_the_respawns_in_its_dones(tmp_path) -> None:
    from sb3_ext.config import PPOConfig
    from sb3_ext.training import train

    # 2 scenes of 6 robots in [-0.25, 0.25]^2, two updates of 128 steps
    config = PPOConfig(algo="ippo", n_agents=6, n_envs=2, n_steps=128, total_steps=3072,
                       checkpoint_every=3072, env_options={**RESPAWN, "half_size": 0.25})
    recorder = StepRecorder()
    path = train(config, tmp_path / "run", progress_bar=False, callbacks=[recorder])
    assert path.exists()
    dones = np.array([step[0] for step in recorder.steps], dtype=bool)
    over = np.array([[info.get("episode_over", False) for info in step[1]]
                     for step in recorder.steps], dtype=bool)
    single = dones & ~over  # done without the scene's end: a respawn
    assert single.any() and (single.sum(axis=1) < 6).any()
