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
from mapf_env.metrics import episode_metrics, own_metrics


def test_parallel_api() -> None:
    parallel_api_test(mapf_env.parallel_env(n_agents=5, max_cycles=40), num_cycles=60)


def test_aec_api() -> None:
    api_test(mapf_env.env(n_agents=4, max_cycles=30), num_cycles=40)


def test_seed() -> None:
    seed_test(lambda: mapf_env.env(n_agents=4, max_cycles=30), num_cycles=30)
    parallel_seed_test(lambda: mapf_env.parallel_env(n_agents=4, max_cycles=30), num_cycles=30)


def test_max_cycles() -> None:
    max_cycles_test(navigation_v0)


def test_render(monkeypatch: pytest.MonkeyPatch) -> None:
    """PettingZoo's render test over every mode, "human" included (SDL's dummy display)."""
    pytest.importorskip("pygame", reason="render_mode='human' needs the human extra (pygame)")
    monkeypatch.setenv("SDL_VIDEODRIVER", "dummy")

    def make(render_mode: str) -> pettingzoo.AECEnv:
        return mapf_env.env(n_agents=4, render_mode=render_mode, render_resolution=128)

    assert mapf_env.env().metadata["render_modes"] == ["human", "rgb_array"]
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
    assert all(episode_metrics(info) is not None and own_metrics(info) is not None
               for info in infos.values())


@pytest.mark.parametrize("max_cycles", [1, 6])
def test_info_keys_are_the_same_from_reset_to_the_last_step(max_cycles: int) -> None:
    """TorchRL builds its info spec from the reset infos: no key may appear or vanish later."""
    env = mapf_env.parallel_env(n_agents=3, max_cycles=max_cycles)
    _, infos = env.reset(seed=0)
    keys = set(infos["agent_0"])
    assert {"reward_progress", "in_collision", "TimeLimit.truncated", "episode_over",
            "metric_episode_success", "metric_return_collision", "agent_return"} <= keys
    assert not infos["agent_0"]["episode_over"] and episode_metrics(infos["agent_0"]) is None
    steps = 0
    while env.agents:
        _, _, _, _, infos = env.step({a: np.ones(2) for a in env.agents})
        steps += 1
        assert all(set(info) == keys for info in infos.values())
        assert all(info["episode_over"] == (not env.agents) for info in infos.values())
        assert all(np.isscalar(value) for value in infos["agent_1"].values())
    assert steps == max_cycles
    assert episode_metrics(infos["agent_2"])["episode_length"] == max_cycles


def test_reset_infos_false_gives_empty_reset_infos_and_the_same_steps() -> None:
    full, empty = (mapf_env.parallel_env(n_agents=2, max_cycles=3, reset_infos=flag)
                   for flag in (True, False))
    assert empty.reset(seed=5)[1] == {"agent_0": {}, "agent_1": {}}
    full.reset(seed=5)
    actions = {"agent_0": np.ones(2), "agent_1": -np.ones(2)}
    assert full.step(actions)[4] == empty.step(actions)[4]


def test_end_of_episode_metrics_are_the_trackers() -> None:
    env = mapf_env.parallel_env(n_agents=5, max_cycles=9)
    env.reset(seed=4)
    rng = np.random.default_rng(1)
    while env.agents:
        infos = env.step({a: rng.uniform(-1, 1, 2) for a in env.agents})[4]
    tracker = env.unwrapped._tracker
    assert episode_metrics(infos["agent_3"]) == tracker.summary()
    assert [own_metrics(infos[a]) for a in env.possible_agents] == tracker.agent_summaries()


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


def test_render_accepts_rllibs_mode_argument_and_refuses_another_mode() -> None:
    """RLlib's ParallelPettingZooEnv.render() passes a mode; None or the env's own is accepted."""
    env = mapf_env.parallel_env(n_agents=2, render_mode="rgb_array", render_resolution=64)
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (64, 64, 3)
    np.testing.assert_array_equal(env.render(None), frame)
    np.testing.assert_array_equal(env.render("rgb_array"), frame)
    with pytest.raises(ValueError, match="fixed at construction"):
        env.render("human")
    with pytest.raises(ValueError, match="render_mode=None"):
        mapf_env.parallel_env(n_agents=2).render("rgb_array")
