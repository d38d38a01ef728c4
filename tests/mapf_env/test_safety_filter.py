"""The safety filter: minimal changes, contacts avoided, any PettingZoo policy, bad input."""

from __future__ import annotations

import numpy as np
import pytest

import mapf_env
from mapf_env.safety_filter import SafetyFilter

HEAD_ON = {"agent_positions": [[-0.3, 0.0], [0.3, 0.0]],
           "goal_positions": [[0.3, 0.0], [-0.3, 0.0]]}


def _charge(observations: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """A reckless policy: full force straight along the goal vector's x."""
    return {agent: np.array([np.sign(obs[0]), 0.0]) for agent, obs in observations.items()}


def _episode(policy, env, options) -> dict[str, float]:
    observations, _ = env.reset(seed=0, options=options)
    while env.agents:
        observations, *_ = env.step(policy(observations))
    return env.episode_summary()


def test_the_filter_turns_a_head_on_crash_into_a_pass() -> None:
    env = mapf_env.parallel_env(n_agents=2, max_cycles=120)
    raw = _episode(_charge, env, HEAD_ON)
    assert raw["collisions_per_agent"] > 0  # the reckless policy crashes
    safety = SafetyFilter(env.config)
    safety.reset()
    filtered = _episode(safety.wrap(_charge), env, HEAD_ON)
    assert filtered["collisions_per_agent"] == 0.0
    assert filtered["safe_rate"] == 1.0


def test_far_from_everything_the_actions_pass_unchanged() -> None:
    env = mapf_env.parallel_env(n_agents=2, max_cycles=10)
    observations, _ = env.reset(seed=0, options={
        "agent_positions": [[-0.5, -0.5], [0.5, 0.5]],
        "goal_positions": [[-0.5, 0.5], [0.5, -0.5]]})
    safety = SafetyFilter(env.config)
    rng = np.random.default_rng(1)
    for _ in range(5):
        actions = rng.uniform(-1, 1, (2, 2)).astype(np.float32)
        obs = np.stack([observations[a] for a in env.possible_agents])
        safe = safety.filter(obs, actions)
        assert np.array_equal(safe, actions) and not safety.changed.any()
        observations, *_ = env.step(dict(zip(env.possible_agents, safe, strict=True)))


def test_the_filter_changes_the_force_as_little_as_possible() -> None:
    """The filtered action is the projection of the raw one onto the safe actions.

    So the filtered action itself passes unchanged, and so does every action between it and
    the raw one project back onto it (the property of a nearest point in a convex set).
    """
    import copy

    env = mapf_env.parallel_env(n_agents=2, max_cycles=40)
    observations, _ = env.reset(seed=0, options=HEAD_ON)
    safety = SafetyFilter(env.config)
    raw = np.array([[1.0, 0.0], [-1.0, 0.0]])
    for _ in range(40):  # charge until the filter steps in
        obs = np.stack([observations[a] for a in env.possible_agents])
        before = copy.deepcopy(safety)  # the same estimates for every probe below
        safe = safety.filter(obs, raw).astype(np.float64)
        if safety.changed.all():
            break
        observations, *_ = env.step(dict(zip(env.possible_agents, safe, strict=True)))
    assert safety.changed.all()
    again = copy.deepcopy(before)
    assert np.array_equal(again.filter(obs, safe), safe.astype(np.float32))
    assert not again.changed.any()
    between = copy.deepcopy(before)
    np.testing.assert_allclose(between.filter(obs, 0.5 * (safe + raw)), safe, atol=1e-6)


def test_bad_actions_and_observations_are_refused() -> None:
    safety = SafetyFilter(mapf_env.NavigationConfig())
    with pytest.raises(ValueError, match=r"actions must be a finite \(3, 2\) array"):
        safety.filter(np.zeros((3, 14)), np.zeros((2, 2)))
    with pytest.raises(ValueError, match=r"actions must be a finite \(1, 2\) array"):
        safety.filter(np.zeros((1, 14)), np.array([[np.nan, 0.0]]))
    with pytest.raises(ValueError, match=r"observations must be \(N, 14\) rows of the env"):
        safety.filter(np.zeros((1, 2)), np.zeros((1, 2)))
    with pytest.raises(ValueError, match="params must be an OrcaConfig"):
        SafetyFilter(mapf_env.NavigationConfig(), params={"margin": 0.1})
