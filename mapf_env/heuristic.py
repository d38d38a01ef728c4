"""A numpy baseline controller: steer toward the goal, push away from LIDAR hits.

It reads only what a learned policy reads (the observation), works for any number of robots,
and is vectorized over robots. It is the "how hard is this scene" reference for evaluations.

    force = clip(gain * goal_vector, norm <= 1) - repulsion * sum_k proximity_k * ray_k

with proximity_k = (range - lidar_k) / range in [0, 1]. Proportional steering slows a robot
as it nears its goal, which with the env's drag avoids overshooting.
"""

from __future__ import annotations

import numpy as np

from mapf_env.config import NavigationConfig
from mapf_env.lidar import ray_directions
from mapf_env.observation_units import in_world_units


class HeuristicController:
    """Goal attraction plus LIDAR repulsion; ``controller(observations) -> actions``."""

    def __init__(self, config: NavigationConfig, gain: float = 8.0,
                 repulsion: float = 1.0) -> None:
        self.config = config
        self.n_rays = config.n_lidar_rays
        self.lidar_range = config.lidar_range
        self.directions = ray_directions(config.n_lidar_rays)
        self.gain = gain
        self.repulsion = repulsion

    def act_batch(self, observations: np.ndarray) -> np.ndarray:
        """(N, 2) float32 actions in [-1, 1] for (N, obs_dim) observations."""
        observations = in_world_units(self.config, observations)
        goal = self.gain * observations[:, :2]
        norm = np.linalg.norm(goal, axis=1, keepdims=True)
        goal = goal / np.maximum(norm, 1.0)
        lidar = observations[:, 2:2 + self.n_rays]
        proximity = (self.lidar_range - lidar) / self.lidar_range
        push = proximity @ self.directions
        return np.clip(goal - self.repulsion * push, -1.0, 1.0).astype(np.float32)

    def __call__(self, observations: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """Actions for a PettingZoo observation dict."""
        agents = list(observations)
        actions = self.act_batch(np.stack([observations[a] for a in agents]))
        return dict(zip(agents, actions, strict=True))
