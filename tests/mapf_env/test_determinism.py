"""Same seed and actions give bit-identical trajectories over many steps; seeds differ."""

from __future__ import annotations

import numpy as np
import pytest

import mapf_env
from mapf_env.metrics import episode_metrics


def _trajectory(seed: int, steps: int = 120, **options) -> list[tuple]:
    """Per step: observations, rewards, the global map and the collision flags."""
    options = {"n_agents": 12, "max_cycles": 500, "lidar_noise_std": 0.01, **options}
    env = mapf_env.parallel_env(**options)
    observations, _ = env.reset(seed=seed)
    action_rng = np.random.default_rng(1234)  # the same actions for every trajectory
    record = [(np.stack(list(observations.values())), env.state())]
    for _ in range(steps):
        forces = action_rng.uniform(-1, 1, (len(env.agents), 2))
        actions = dict(zip(env.agents, forces, strict=True))
        observations, rewards, _, _, infos = env.step(actions)
        record.append((np.stack(list(observations.values())), np.array(list(rewards.values())),
                       env.state(), np.array([info["in_collision"] for info in infos.values()])))
    return record


def _identical(a: list[tuple], b: list[tuple]) -> bool:
    return all(np.array_equal(x, y) for step_a, step_b in zip(a, b, strict=True)
               for x, y in zip(step_a, step_b, strict=True))


def test_same_seed_bit_identical_over_120_steps() -> None:
    first = _trajectory(seed=7)
    assert len(first) == 121 and _identical(first, _trajectory(seed=7))
    # contacts and LIDAR noise really happened, so the test exercises both
    assert sum(int(step[3].sum()) for step in first[1:]) > 0, "no collision in 120 steps"
    noiseless = _trajectory(seed=7, lidar_noise_std=0.0)
    assert not np.array_equal(first[-1][0], noiseless[-1][0]), "the noise changed nothing"


def test_different_seeds_differ() -> None:
    assert not _identical(_trajectory(seed=7, steps=5), _trajectory(seed=8, steps=5))


def test_reset_without_seed_continues_the_stream() -> None:
    env = mapf_env.parallel_env(n_agents=3)
    first, _ = env.reset(seed=0)
    second, _ = env.reset()
    assert not np.array_equal(first["agent_0"], second["agent_0"])


def test_episode_does_not_depend_on_the_previous_one() -> None:
    env = mapf_env.parallel_env(n_agents=8, max_cycles=500)
    env.reset(seed=5)
    for _ in range(50):  # leave contacts and velocities behind
        env.step({a: np.ones(2) for a in env.agents})
    obs_after, _ = env.reset(seed=11)
    steps_after = [env.step({a: np.ones(2) for a in env.agents})[0] for _ in range(30)]
    fresh = mapf_env.parallel_env(n_agents=8, max_cycles=500)
    obs_fresh, _ = fresh.reset(seed=11)
    steps_fresh = [fresh.step({a: np.ones(2) for a in fresh.agents})[0] for _ in range(30)]
    assert all(np.array_equal(obs_after[a], obs_fresh[a]) for a in obs_fresh)
    pairs = zip(steps_after, steps_fresh, strict=True)
    assert all(np.array_equal(x[a], y[a]) for x, y in pairs for a in x)


def test_step_arrays_is_the_same_transition_as_step() -> None:
    """The array form of step (used by the evaluation sweep) moves the env exactly as step."""
    options = {"n_agents": 12, "max_cycles": 40, "lidar_noise_std": 0.01}
    by_dict, by_array = mapf_env.parallel_env(**options), mapf_env.parallel_env(**options)
    by_dict.reset(seed=3)
    by_array.reset(seed=3)
    rng = np.random.default_rng(5)
    steps = 0
    while by_dict.agents:
        actions = rng.uniform(-1.5, 1.5, (12, 2)).astype(np.float32)  # some get clipped
        observations, rewards, terminations, truncations, infos = by_dict.step(
            dict(zip(by_dict.possible_agents, actions, strict=True)))
        array_obs, array_rewards, terminated, truncated = by_array.step_arrays(actions)
        steps += 1
        assert array_obs.dtype == np.float32 and array_obs.shape == (12, 14)
        np.testing.assert_array_equal(array_obs, np.stack(list(observations.values())))
        np.testing.assert_array_equal(array_rewards, list(rewards.values()))
        assert (terminated, truncated) == (terminations["agent_0"], truncations["agent_0"])
        np.testing.assert_array_equal(by_array.state(), by_dict.state())
    assert steps == 40 and truncated and by_array.agents == []
    assert by_array.episode_summary() == episode_metrics(infos["agent_0"])
    with pytest.raises(RuntimeError, match="episode is over"):
        by_array.step_arrays(actions)


def test_step_arrays_checks_the_actions_as_step_does() -> None:
    env = mapf_env.parallel_env(n_agents=3)
    with pytest.raises(RuntimeError, match="reset"):
        env.step_arrays(np.zeros((3, 2)))
    env.reset(seed=0)
    before = env.positions
    bad = np.zeros((3, 2))
    bad[1, 0] = np.nan
    for actions, match in ((bad, r"action of agent_1 .*NaN"),
                           (np.zeros((3, 3)), r"agent_0 .*shape \(3,\)"),
                           (np.zeros((2, 2)), r"\(3, 2\) array.*got shape \(2, 2\)"),
                           (np.array(["a"] * 6).reshape(3, 2), "dtype"),
                           (None, r"\(3, 2\) array.*got shape \(\)")):
        with pytest.raises(ValueError, match=match):
            env.step_arrays(actions)
    np.testing.assert_array_equal(env.positions, before)  # the env did not move
    assert env.step_arrays(np.zeros((3, 2), np.int64))[0].shape == (3, 14)
