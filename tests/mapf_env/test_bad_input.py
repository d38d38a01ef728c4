"""Every invalid option and action gets a clear error and leaves the env unchanged."""

from __future__ import annotations

import numpy as np
import pytest

import mapf_env


@pytest.mark.parametrize(("options", "match"), [
    ({"n_agents": 0}, r"n_agents=0 is out of range; allowed \[1"),
    ({"n_agents": -3}, "n_agents"),
    ({"n_agents": 2.0}, "n_agents must be an int"),
    ({"n_agents": True}, "n_agents must be an int"),
    ({"agent_radius": 0.0}, r"agent_radius=0.0 is out of range; allowed \(0.0"),
    ({"lidar_range": -0.1}, "lidar_range"),
    ({"n_lidar_rays": 0}, "n_lidar_rays"),
    ({"max_cycles": 0}, "max_cycles"),
    ({"half_size": 0.02}, "half_size=0.02 is too small"),
    ({"drag": 1.5}, "drag"),
    ({"elasticity": 2.0}, "elasticity"),
    ({"map_resolution": 4}, "map_resolution"),
    ({"dt": float("nan")}, "dt"),
    ({"lidar_range": "far"}, "lidar_range must be a number"),
    ({"walls": "yes"}, "walls must be a bool"),
    ({"n_robots": 3}, r"unknown option\(s\) \['n_robots'\]"),
    ({"disc_obstacles": [(0, 0)]}, "disc_obstacles"),
    ({"disc_obstacles": [(0, 0, -0.1)]}, "radius must be > 0"),
    ({"box_obstacles": [(0, 0, 0.1)]}, "box_obstacles"),
    ({"box_obstacles": [(0.2, 0, 0.1, 0.1)]}, "x_max > x_min"),
    ({"render_mode": "human"}, "render_mode='human' is not supported"),
])
def test_invalid_options_raise_value_error_naming_the_option(options, match) -> None:
    with pytest.raises(ValueError, match=match):
        mapf_env.parallel_env(**options)


def test_too_many_agents_say_how_many_fit() -> None:
    with pytest.raises(ValueError, match=r"n_agents=2000 cannot be spawned.*at most \d+ fit"):
        mapf_env.parallel_env(n_agents=2000)


def test_crowded_but_possible_fails_at_reset_with_what_fits() -> None:
    env = mapf_env.parallel_env(n_agents=280)  # below the packing bound, above random packing
    with pytest.raises(ValueError, match=r"could place only \d+ of 560 .* about \d+ robots fit"):
        env.reset(seed=0)


def test_step_before_reset() -> None:
    env = mapf_env.parallel_env(n_agents=2)
    with pytest.raises(RuntimeError, match="reset"):
        env.step({"agent_0": np.zeros(2), "agent_1": np.zeros(2)})
    with pytest.raises(RuntimeError, match="reset"):
        env.state()


def test_step_after_episode_end() -> None:
    env = mapf_env.parallel_env(n_agents=2, max_cycles=1)
    env.reset(seed=0)
    env.step({"agent_0": np.zeros(2), "agent_1": np.zeros(2)})
    with pytest.raises(RuntimeError, match="episode is over"):
        env.step({"agent_0": np.zeros(2), "agent_1": np.zeros(2)})


def _good() -> dict:
    return {"agent_0": np.zeros(2), "agent_1": np.zeros(2)}


@pytest.mark.parametrize(("change", "match"), [
    (lambda a: a.pop("agent_1"), r"missing agents \['agent_1'\]"),
    (lambda a: a.update(agent_9=np.zeros(2)), r"unknown agents \['agent_9'\]"),
    (lambda a: a.update(agent_0=np.zeros(3)), "shape"),
    (lambda a: a.update(agent_0=np.zeros((2, 2))), "shape"),
    (lambda a: a.update(agent_0=np.array([np.nan, 0.0])), r"finite; NaN or inf for \['agent_0'"),
    (lambda a: a.update(agent_1=np.array([0.0, np.inf])), "finite"),
    (lambda a: a.update(agent_0="left"), "2 numbers"),
])
def test_invalid_actions_raise_and_change_nothing(change, match) -> None:
    env = mapf_env.parallel_env(n_agents=2)
    env.reset(seed=0)
    env.step({"agent_0": np.ones(2), "agent_1": -np.ones(2)})
    before = (env.positions, env.velocities, env.state(), env._tracker.steps)
    actions = _good()
    change(actions)
    with pytest.raises(ValueError, match=match):
        env.step(actions)
    after = (env.positions, env.velocities, env.state(), env._tracker.steps)
    assert all(np.array_equal(x, y) for x, y in zip(before, after, strict=True))
    env.step(_good())  # still usable


def test_actions_must_be_a_dict() -> None:
    env = mapf_env.parallel_env(n_agents=2)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="must be a dict"):
        env.step(np.zeros((2, 2)))


def test_out_of_range_actions_are_clipped() -> None:
    clipped = mapf_env.parallel_env(n_agents=2)
    clipped.reset(seed=4)
    unit = mapf_env.parallel_env(n_agents=2)
    unit.reset(seed=4)
    clipped.step({"agent_0": np.array([5.0, -7.0]), "agent_1": np.array([0.5, 1e9])})
    unit.step({"agent_0": np.array([1.0, -1.0]), "agent_1": np.array([0.5, 1.0])})
    assert np.array_equal(clipped.positions, unit.positions)


@pytest.mark.parametrize("options", [
    {"agent_positions": np.zeros((3, 2))},
    {"agent_positions": np.zeros((2, 2)), "goal_positions": np.zeros((3, 2))},
    {"agent_positions": np.zeros((2, 2)), "goal_positions": np.full((2, 2), 5.0)},
])
def test_bad_reset_options(options) -> None:
    env = mapf_env.parallel_env(n_agents=2)
    with pytest.raises(ValueError, match="reset option"):
        env.reset(seed=0, options=options)
