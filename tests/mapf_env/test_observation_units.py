"""``observation_units``: "unit" divides each observation part by its scale, nothing else.

The trajectory is the one of world units (same seed, same actions), every observation lies in
the space, and the controllers that read observations act the same in both modes because they
read them through `mapf_env.observation_units.in_world_units`.
"""

from __future__ import annotations

import numpy as np
import pytest

import mapf_env
from mapf_env.heuristic import HeuristicController
from mapf_env.observation_units import in_world_units, observation_divisors
from mapf_env.orca.dynamics import VelocityModel
from mapf_env.orca.sensed import SensorOrcaController

SENSING = {"observe_velocity": True, "lidar_history": 2, "observe_position": True}


def _play(units: str, steps: int = 30, **options) -> list[np.ndarray]:
    """Observation arrays of a seeded episode under fixed random actions."""
    env = mapf_env.parallel_env(n_agents=12, observation_units=units, **options)
    env.reset(seed=3)
    rng = np.random.default_rng(0)
    seen = [env._observation_array()]
    for _ in range(steps):
        observations, *_ = env.step_arrays(rng.uniform(-1, 1, (12, 2)))
        assert all(env.observation_space(a).contains(row)
                   for a, row in zip(env.possible_agents, observations, strict=True))
        seen.append(observations)
    return seen


def test_unit_observations_are_world_ones_divided_by_their_scales() -> None:
    world, unit = _play("world", **SENSING), _play("unit", **SENSING)
    config = mapf_env.parallel_env(n_agents=12, observation_units="unit", **SENSING).config
    terminal = VelocityModel.of(config).terminal_speed
    expected = np.concatenate([[2.0, 2.0], np.full(24, 0.1), [terminal, terminal], [1, 1]])
    np.testing.assert_allclose(observation_divisors(config), expected)
    for w, u in zip(world, unit, strict=True):
        np.testing.assert_allclose(u, w / expected, rtol=1e-6, atol=1e-7)
    lidar = np.concatenate([u[:, 2:26] for u in unit])
    assert lidar.max() == 1.0 and lidar.min() < 1.0  # 1 is "nothing hit"; some rays hit


def test_world_units_are_the_default_and_divide_by_nothing() -> None:
    config = mapf_env.parallel_env(n_agents=2, observe_velocity=True).config
    assert config.observation_units == "world"
    assert (observation_divisors(config) == 1.0).all()


def test_in_world_units_undoes_the_scaling() -> None:
    env = mapf_env.parallel_env(n_agents=12, observation_units="unit", **SENSING)
    world = mapf_env.parallel_env(n_agents=12, **SENSING)
    env.reset(seed=5)
    world.reset(seed=5)
    np.testing.assert_allclose(in_world_units(env.config, env._observation_array()),
                               world._observation_array(), rtol=1e-6, atol=1e-7)


@pytest.mark.parametrize("make", [
    lambda config: HeuristicController(config).act_batch,
    lambda config: SensorOrcaController(config).act_batch,
], ids=["heuristic", "sensor-orca"])
def test_classical_controllers_act_the_same_in_both_units(make) -> None:
    """Both envs play the world-unit controller's actions, so they stay in the same state."""
    envs = {units: mapf_env.parallel_env(n_agents=12, observation_units=units)
            for units in ("world", "unit")}
    controllers = {units: make(env.config) for units, env in envs.items()}
    observations = {}
    for units, env in envs.items():
        env.reset(seed=7)
        observations[units] = env._observation_array()
    for _ in range(25):
        actions = {units: np.asarray(controllers[units](observations[units]))
                   for units in envs}
        np.testing.assert_allclose(actions["unit"], actions["world"], atol=1e-4)
        for units, env in envs.items():
            observations[units], *_ = env.step_arrays(actions["world"])


def test_unknown_units_are_refused_naming_the_option() -> None:
    with pytest.raises(ValueError, match=r"observation_units='metres' is not allowed; choose "
                                         r"one of \['world', 'unit'\]"):
        mapf_env.parallel_env(n_agents=2, observation_units="metres")
