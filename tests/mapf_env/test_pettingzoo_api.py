"""PettingZoo's own conformance checks, run on the navigation env and its AEC view."""

from __future__ import annotations

import pickle

import numpy as np
import pettingzoo
import pytest
from pettingzoo.test import (
    api_test,
    max_cycles_test,
    parallel_api_test,
    parallel_seed_test,
    render_test,
    seed_test,
    state_test,
)

import mapf_env
from mapf_env import navigation_v0


def test_parallel_api() -> None:
    parallel_api_test(mapf_env.parallel_env(n_agents=5, max_cycles=40), num_cycles=60)


def test_aec_api() -> None:
    api_test(mapf_env.env(n_agents=4, max_cycles=30), num_cycles=40)


def test_seed() -> None:
    seed_test(lambda: mapf_env.env(n_agents=4, max_cycles=30), num_cycles=30)
    parallel_seed_test(lambda: mapf_env.parallel_env(n_agents=4, max_cycles=30), num_cycles=30)


def test_max_cycles() -> None:
    max_cycles_test(navigation_v0)


def test_render() -> None:
    # render_test first builds a "human" env only to read metadata; we have no display, so
    # that one call gets our only mode while every mode in metadata is checked for real.
    def make(render_mode: str) -> pettingzoo.AECEnv:
        mode = "rgb_array" if render_mode == "human" else render_mode
        return mapf_env.env(n_agents=4, render_mode=mode, render_resolution=128)

    render_test(make)


def test_state() -> None:
    state_test(mapf_env.env(n_agents=4, max_cycles=20), mapf_env.parallel_env(n_agents=4),
               num_cycles=10)


def test_state_matches_space_and_changes() -> None:
    env = mapf_env.parallel_env(n_agents=6)
    env.reset(seed=3)
    first = env.state()
    assert env.state_space.contains(first)
    assert first.shape == (64, 64, 3) and first.dtype == np.uint8
    for _ in range(10):
        env.step({a: np.ones(2, np.float32) for a in env.agents})
    assert not np.array_equal(first, env.state())


def test_spaces_are_cached_objects() -> None:
    env = mapf_env.parallel_env(n_agents=3)
    assert env.observation_space("agent_0") is env.observation_space("agent_2")
    assert env.action_space("agent_1") is env.action_space("agent_1")
    with pytest.raises(KeyError, match="agent_7"):
        env.observation_space("agent_7")


@pytest.mark.parametrize("env_type", ["parallel", "aec"])
def test_registry_make(env_type: str) -> None:
    env = pettingzoo.make(env_type, mapf_env.PETTINGZOO_ID, n_agents=3, max_cycles=5)
    env.reset(seed=0)
    assert len(env.possible_agents) == 3
    assert env.unwrapped.config.max_cycles == 5


def test_agents_stay_until_the_end_and_truncate_with_flag() -> None:
    env = mapf_env.parallel_env(n_agents=4, max_cycles=7)
    env.reset(seed=1)
    for _ in range(7):
        assert env.agents == env.possible_agents
        _, _, terms, truncs, infos = env.step({a: np.zeros(2) for a in env.agents})
    assert env.agents == []
    assert all(truncs.values()) and not any(terms.values())
    assert all(info["TimeLimit.truncated"] for info in infos.values())
    assert all("metrics" in info and "agent_metrics" in info for info in infos.values())


def test_env_pickles_before_and_after_reset() -> None:
    # SuperSuit's concat_vec_envs copies envs with cloudpickle
    env = mapf_env.parallel_env(n_agents=5)
    pickle.loads(pickle.dumps(env)).reset(seed=0)
    env.reset(seed=0)
    copy = pickle.loads(pickle.dumps(env))
    action = {agent: np.array([0.5, -0.3]) for agent in env.agents}
    for _ in range(20):
        original, duplicate = env.step(action)[0], copy.step(action)[0]
        assert all(np.array_equal(original[a], duplicate[a]) for a in original)


def test_raw_env_is_the_unwrapped_aec_env() -> None:
    """``raw_env`` follows PettingZoo's convention: the AEC env before its wrappers."""
    from pettingzoo import AECEnv
    from pettingzoo.utils.wrappers import OrderEnforcingWrapper

    from mapf_env.navigation_v0 import NavigationAECEnv, env, raw_env

    raw = raw_env(n_agents=3)
    assert isinstance(raw, NavigationAECEnv) and isinstance(raw, AECEnv)
    assert not isinstance(raw, OrderEnforcingWrapper)
    assert isinstance(env(n_agents=3), OrderEnforcingWrapper)
