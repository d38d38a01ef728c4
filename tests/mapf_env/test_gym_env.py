"""The Gymnasium joint view passes Gymnasium's env checker and matches the ParallelEnv."""

from __future__ import annotations

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import mapf_env
from mapf_env.gym_env import NavigationGymEnv


@pytest.mark.parametrize("n_agents", [1, 5])
def test_check_env(n_agents: int) -> None:
    env = gymnasium.make(mapf_env.GYMNASIUM_ID, n_agents=n_agents, max_cycles=50,
                         render_mode="rgb_array", render_resolution=96)
    check_env(env.unwrapped, skip_render_check=False)


def test_joint_view_matches_parallel_env() -> None:
    joint = gymnasium.make(mapf_env.GYMNASIUM_ID, n_agents=3, max_cycles=4).unwrapped
    parallel = mapf_env.parallel_env(n_agents=3, max_cycles=4)
    obs, _ = joint.reset(seed=2)
    pobs, _ = parallel.reset(seed=2)
    assert np.array_equal(obs, np.concatenate(list(pobs.values())))
    action = np.linspace(-1, 1, 6).astype(np.float32)
    for _ in range(4):
        obs, reward, terminated, truncated, info = joint.step(action)
        split = dict(zip(parallel.possible_agents, action.reshape(3, 2), strict=True))
        pobs, prew, *_ = parallel.step(split)
        assert np.array_equal(obs, np.concatenate(list(pobs.values())))
        assert reward == pytest.approx(sum(prew.values()))
    assert truncated and not terminated and info["TimeLimit.truncated"]
    assert info["episode_over"] and info["metric_episode_length"] == 4.0
    assert set(info) == set(joint.reset(seed=2)[1])  # the same keys from reset on
    with pytest.raises(ValueError, match="shape"):
        joint.reset(seed=0)
        joint.step(np.zeros(5))


def test_joint_view_with_empty_reset_infos() -> None:
    joint = gymnasium.make(mapf_env.GYMNASIUM_ID, n_agents=2, max_cycles=2,
                           reset_infos=False).unwrapped
    assert joint.reset(seed=0)[1] == {}
    info = joint.step(np.zeros(4, np.float32))[4]
    assert "metric_episode_success" in info and info["episode_over"] is False


@pytest.mark.parametrize("gym_id", [mapf_env.GYMNASIUM_ID, "mapf_env/Navigation-rooms-v0"])
def test_spec_max_episode_steps_is_max_cycles(gym_id: str) -> None:
    default = gymnasium.make(gym_id, n_agents=2)
    assert default.spec.max_episode_steps == default.unwrapped.spec.max_episode_steps == 128
    short = gymnasium.make(gym_id, n_agents=2, max_cycles=5)
    assert short.spec.max_episode_steps == 5 and short.spec.id == gym_id
    assert "TimeLimit" not in str(short)  # the env truncates itself
    short.reset(seed=0)
    steps = 0
    while True:
        steps += 1
        if any(short.step(np.zeros(4, np.float32))[2:4]):
            break
    assert steps <= short.spec.max_episode_steps
    assert NavigationGymEnv(n_agents=2).spec is None  # built without the registry: no spec
