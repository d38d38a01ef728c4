"""The env option observe_position: the robot's own normalized position in its observation."""

from __future__ import annotations

import math

import numpy as np

import mapf_env


def test_observe_position_is_off_by_default_and_appends_the_position() -> None:
    plain = mapf_env.parallel_env(n_agents=3)
    placed = mapf_env.parallel_env(n_agents=3, observe_position=True, observe_velocity=True,
                                   half_size=2.0)
    assert plain.observation_space("agent_0").shape == (14,)
    space = placed.observation_space("agent_0")
    assert space.shape == (18,) and placed.config.obs_dim == 18
    np.testing.assert_array_equal(space.low[-2:], [-1, -1])
    observations, _ = placed.reset(seed=0)
    for _ in range(3):
        positions = placed.unwrapped._world.positions / 2.0
        for i, agent in enumerate(placed.possible_agents):
            assert space.contains(observations[agent])
            np.testing.assert_allclose(observations[agent][-2:], positions[i], rtol=1e-6)
        observations, *_ = placed.step({a: np.ones(2, np.float32) for a in placed.agents})
    assert math.isinf(mapf_env.parallel_env(n_agents=2, walls=False, observe_position=True)
                      .observation_space("agent_0").high[-1])
