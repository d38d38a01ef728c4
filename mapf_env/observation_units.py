"""The scale of each observation value, and the way back to world units.

``NavigationConfig.observation_units`` chooses whether a robot's observation is in world
units (the thesis) or each part divided by its natural scale (``"unit"``). A learned policy
wants the second: in world units the LIDAR distances move within [0, 0.1] while the goal
displacement spans [-2, 2], so the first layer of a freshly initialised network hardly
sees a neighbour. The classical controllers (`mapf_env.heuristic`, the sensor-only ORCA
and the safety filter) reason in world units, so they read observations through
`in_world_units`, whatever the env gives.
"""

from __future__ import annotations

import functools

import numpy as np

from mapf_env.config import NavigationConfig
from mapf_env.orca.dynamics import VelocityModel


@functools.lru_cache(maxsize=64)
def observation_divisors(config: NavigationConfig) -> np.ndarray:
    """(obs_dim,) float64: what each observation value was divided by (all 1 in "world").

    The layout is the env's (`mapf_env.navigation` class docstring): goal displacement,
    ``lidar_history`` scans, the optional velocity, the optional position (which is
    divided by half_size in both modes and keeps divisor 1 here). Cached per config (the
    controllers convert every step's observations) and read-only.
    """
    unit = config.observation_units == "unit"
    scans = config.lidar_history * config.n_lidar_rays
    parts = [np.full(2, 2.0 * config.half_size if unit else 1.0),
             np.full(scans, config.lidar_range if unit else 1.0)]
    if config.observe_velocity:
        parts.append(np.full(2, VelocityModel.of(config).terminal_speed if unit else 1.0))
    if config.observe_position:
        parts.append(np.ones(2))
    divisors = np.concatenate(parts)
    divisors.flags.writeable = False
    return divisors


def in_world_units(config: NavigationConfig, observations: np.ndarray) -> np.ndarray:
    """(N, obs_dim) float64 observations of `config`'s env, every value in world units."""
    observations = np.asarray(observations, np.float64)
    if config.observation_units == "world":
        return observations
    return observations * observation_divisors(config)
