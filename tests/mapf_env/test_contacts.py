"""The hard-contact option ``on_collision``: "stop" halts robots in collision, "none" is today's."""

from __future__ import annotations

import numpy as np
import pytest

import mapf_env
from mapf_env.world import PhysicsWorld

HEAD_ON = {"agent_positions": [[-0.2, 0.0], [0.2, 0.0], [0.0, 0.6]],
           "goal_positions": [[0.5, 0.0], [-0.5, 0.0], [0.6, 0.6]]}
"""Robots 0 and 1 meet head-on at the origin; robot 2 drives along y = 0.6, far from them."""
PUSH = {"agent_0": np.array([1.0, 0.0]), "agent_1": np.array([-1.0, 0.0]),
        "agent_2": np.array([1.0, 0.0])}


def _head_on(rule: str, steps: int = 20, **options) -> list[tuple]:
    """Per step: positions, velocities, in-collision flags and observations."""
    env = mapf_env.parallel_env(n_agents=3, max_cycles=200, on_collision=rule, **options)
    env.reset(seed=0, options=HEAD_ON)
    record = []
    for _ in range(steps):
        observations, _, _, _, infos = env.step(PUSH)
        record.append((env.positions, env.velocities,
                       np.array([info["in_collision"] for info in infos.values()]),
                       np.stack(list(observations.values()))))
    return record


def test_stop_halts_the_robots_of_a_head_on_collision_and_only_them() -> None:
    none, stop = _head_on("none"), _head_on("stop")
    first = next(t for t, step in enumerate(none) if step[2].any())
    assert 0 < first < 15 and none[first][2].tolist() == [True, True, False]
    for t in range(first):  # identical until the contact
        for a, b in zip(none[t], stop[t], strict=True):
            assert np.array_equal(a, b), t
    positions_none, velocities_none, _, _ = none[first]
    positions_stop, velocities_stop, flags, _ = stop[first]
    assert np.array_equal(positions_none, positions_stop)  # the rule moves no robot
    assert flags.tolist() == [True, True, False]
    assert np.all(velocities_stop[:2] == 0.0)  # at rest, exactly
    assert np.abs(velocities_none[:2, 0]).min() > 0.05  # elastic: they bounced apart
    assert np.array_equal(velocities_stop[2], velocities_none[2])  # robot 2 untouched
    # pressing on, the stopped pair stays in contact at rest; the elastic one bounces off
    assert all(step[2][:2].all() and np.all(step[1][:2] == 0.0) for step in stop[first:])
    assert not all(step[2][:2].all() for step in none[first:])


def test_stop_shows_zero_velocity_in_the_observation() -> None:
    stop = _head_on("stop", observe_velocity=True)
    first = next(t for t, step in enumerate(stop) if step[2].any())
    observations = stop[first][3]
    assert np.all(observations[:2, -2:] == 0.0)
    assert observations[2, -2] > 0.1  # robot 2 drives on at full speed


def test_stop_makes_pushing_past_a_robot_cost_time_and_collisions() -> None:
    from tests.mapf_env.test_metrics import _graze_episode

    contacts_none, team_none, _ = _graze_episode(0.03, on_collision="none")
    contacts_stop, team_stop, _ = _graze_episode(0.03, on_collision="stop")
    assert team_none["episode_success"] == team_stop["episode_success"] == 1.0
    assert len(contacts_stop) > 3 * len(contacts_none)
    assert team_stop["makespan"] >= team_none["makespan"] + 5


def test_none_is_the_default_and_never_halts(monkeypatch: pytest.MonkeyPatch) -> None:
    """on_collision="none" gives the trajectories of not passing it: the rule never runs."""
    from tests.mapf_env.test_determinism import _identical, _trajectory

    def refuse(self, robots) -> None:
        raise AssertionError("halt called with on_collision='none'")

    monkeypatch.setattr(PhysicsWorld, "halt", refuse)
    options = {"n_agents": 40, "half_size": 0.5}  # crowded: many contacts
    default = _trajectory(0, steps=60, **options)
    assert _identical(default, _trajectory(0, steps=60, on_collision="none", **options))
    assert any(step[3].any() for step in default[1:])


def test_stop_is_deterministic_and_keeps_robots_inside() -> None:
    from tests.mapf_env.test_determinism import _identical, _trajectory

    options = {"n_agents": 40, "half_size": 0.5, "on_collision": "stop"}
    first = _trajectory(0, steps=60, **options)
    assert _identical(first, _trajectory(0, steps=60, **options))
    assert not _identical(first, _trajectory(0, steps=60, n_agents=40, half_size=0.5))
    env = mapf_env.parallel_env(n_agents=100, on_collision="stop", max_cycles=300)
    env.reset(seed=1)
    limit = 1.0 - 0.5 * env.config.agent_radius
    while env.agents:  # everyone pushes into the top-right corner
        env.step(dict.fromkeys(env.agents, np.array([1.0, 1.0])))
        assert np.abs(env.positions).max() <= limit + 1e-12


@pytest.mark.parametrize("value", ["foo", "STOP", 1, None, True])
def test_bad_on_collision_names_the_option_and_the_allowed_values(value) -> None:
    with pytest.raises(ValueError, match=r"on_collision.*\['none', 'stop'\]"):
        mapf_env.parallel_env(on_collision=value)
