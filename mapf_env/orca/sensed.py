"""Sensor-only ORCA: reciprocal collision avoidance from exactly what a policy observes.

A robot here knows its goal vector and its LIDAR distances, this step and the last, and the
actions it sent — nothing else (no identities, no positions, no velocities of others):

- **its own velocity** from its own past: the goal is fixed, so the change of the goal vector
  is the step's displacement, and with the action it applied the dynamics
  (`mapf_env.orca.dynamics.VelocityModel.velocity_from_displacement`) give the end-of-step
  velocity, exact between contacts (0 at the first step of an episode: robots start at rest);
- **its neighbours** from the LIDAR hits: a ray that reads d < range hit a surface at d, and
  the hit is taken as a robot-sized disc just behind it, centred at ``(d + r) u_k``; the
  `max_neighbors` nearest hits are kept. Walls and obstacles are hits too (a LIDAR cannot tell
  them from robots);
- **their velocities** from the previous scan: each hit is matched to the nearest previous
  hit (both in the robot's current frame, the previous one moved by the displacement) within
  `MATCH_DISTANCE`; the match's change over the step is its velocity, an unmatched hit is
  taken as static.

`LidarTracker` does this estimation; `SensorOrcaController` steers toward the goal vector and
hands the estimates to `mapf_env.orca.solver.orca_actions`. The safety filter
(`mapf_env.safety_filter`) uses the same tracker with a policy's velocity as the preferred one.
Call ``reset()`` at the start of every episode (the tracker also restarts by itself when the
number of robots changes).
"""

from __future__ import annotations

import numpy as np

from mapf_env.config import NavigationConfig
from mapf_env.lidar import ray_directions
from mapf_env.observation_units import in_world_units
from mapf_env.orca.config import SENSOR_ORCA, OrcaConfig, params_or
from mapf_env.orca.dynamics import VelocityModel
from mapf_env.orca.solver import Neighbours, OrcaStep, orca_actions, preferred_velocities

MATCH_DISTANCE = 0.05
"""World units: a hit is the same object as a previous hit at most this far (robots move at
most 0.02 per step each, and a ray's hit slides along a surface as the geometry turns)."""


class LidarTracker:
    """Own velocity and neighbour estimates from consecutive observations (module docs)."""

    def __init__(self, config: NavigationConfig, max_neighbors: int) -> None:
        self.config = config
        self.model = VelocityModel.of(config)
        self.directions = ray_directions(config.n_lidar_rays)
        self.max_neighbors = min(max_neighbors, config.n_lidar_rays)
        self.reset()

    def reset(self) -> None:
        """Forget the previous step (a new episode starts at rest)."""
        self._goal_vectors: np.ndarray | None = None
        self._actions: np.ndarray | None = None
        self._centres: np.ndarray | None = None
        self._hit: np.ndarray | None = None

    def observe(self, observations: np.ndarray) -> tuple[np.ndarray, Neighbours]:
        """Own velocities (N, 2) and neighbour estimates from this step's observations."""
        cfg = self.config
        observations = np.asarray(observations, np.float64)
        if observations.ndim != 2 or observations.shape[1] != cfg.obs_dim:
            raise ValueError(f"observations must be (N, {cfg.obs_dim}) rows of the env (goal "
                             f"vector, {cfg.n_lidar_rays} LIDAR distances, then the optional "
                             f"velocity and position), got shape {observations.shape}")
        observations = in_world_units(cfg, observations)
        if self._goal_vectors is not None and len(self._goal_vectors) != len(observations):
            self.reset()
        goal_vectors = observations[:, :2]
        lidar = observations[:, 2:2 + cfg.n_lidar_rays]
        hit = lidar < cfg.lidar_range - 1e-9
        centres = (lidar + cfg.agent_radius)[:, :, None] * self.directions[None]
        if self._goal_vectors is None or self._actions is None:
            displacement = np.zeros_like(goal_vectors)
            own = np.zeros_like(goal_vectors)
        else:
            displacement = self._goal_vectors - goal_vectors
            own = self.model.velocity_from_displacement(displacement, self._actions)
        velocities = self._hit_velocities(centres, hit, displacement)
        self._goal_vectors, self._centres, self._hit = goal_vectors, centres, hit
        self._actions = None
        return own, self._nearest(lidar, hit, centres, velocities)

    def applied(self, actions: np.ndarray) -> None:
        """The actions sent this step (the next `observe` derives the velocity from them)."""
        self._actions = np.asarray(actions, np.float64)

    def _hit_velocities(self, centres: np.ndarray, hit: np.ndarray,
                        displacement: np.ndarray) -> np.ndarray:
        """(N, R, 2) world velocity of each hit, matched to the previous scan (0 unmatched)."""
        if self._centres is None or self._hit is None or len(self._centres) != len(centres):
            return np.zeros_like(centres)
        before = self._centres - displacement[:, None, :]  # the old hits, in today's frame
        gaps = np.linalg.norm(centres[:, :, None, :] - before[:, None, :, :], axis=3)
        gaps = np.where(self._hit[:, None, :], gaps, np.inf)
        match = np.argmin(gaps, axis=2)
        rows = np.arange(len(centres))[:, None]
        matched = hit & (gaps[rows, np.arange(centres.shape[1])[None], match]
                         <= MATCH_DISTANCE)
        moved = centres - before[rows, match] + displacement[:, None, :]  # world frame
        return np.where(matched[..., None], moved / self.config.dt, 0.0)

    def _nearest(self, lidar: np.ndarray, hit: np.ndarray, centres: np.ndarray,
                 velocities: np.ndarray) -> Neighbours:
        order = np.argsort(np.where(hit, lidar, np.inf), axis=1, kind="stable")
        order = order[:, :self.max_neighbors]
        pick = np.take_along_axis
        return Neighbours(pick(centres, order[..., None], axis=1),
                          pick(velocities, order[..., None], axis=1),
                          pick(hit, order, axis=1))


class SensorOrcaController:
    """ORCA on a policy's observations only (module docstring); ``act_batch(obs) -> actions``.

    Args:
        config: the env's `NavigationConfig` (LIDAR, physics, observation layout).
        params: ORCA's parameters; default `mapf_env.orca.config.SENSOR_ORCA`. Neighbours
            are the LIDAR's hits, so ``neighbor_distance`` and the obstacle fields do not
            apply.
    """

    def __init__(self, config: NavigationConfig, params: OrcaConfig | None = None) -> None:
        self.config = config
        self.params = params_or(params, SENSOR_ORCA)
        self.tracker = LidarTracker(config, self.params.max_neighbors)
        self.max_speed = (self.params.max_speed if self.params.max_speed is not None
                          else self.tracker.model.terminal_speed)
        self.last: OrcaStep | None = None

    def reset(self) -> None:
        """Start a new episode (the robots are at rest)."""
        self.tracker.reset()

    def act_batch(self, observations: np.ndarray) -> np.ndarray:
        """(N, 2) float32 actions in [-1, 1] for one scene's (N, obs_dim) observations."""
        own, neighbours = self.tracker.observe(observations)
        goal_vectors = in_world_units(self.config, observations)[:, :2]
        preferred = preferred_velocities(goal_vectors, np.zeros_like(goal_vectors),
                                         np.linalg.norm(goal_vectors, axis=1), self.params,
                                         self.max_speed)
        self.last = orca_actions(self.tracker.model, self.params, self.config.agent_radius,
                                 own, preferred, neighbours, np.full((len(own), 0, 2), np.nan))
        self.tracker.applied(self.last.actions)
        return self.last.actions

    def __call__(self, observations: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """Actions for a PettingZoo observation dict (one scene)."""
        agents = list(observations)
        actions = self.act_batch(np.stack([observations[a] for a in agents]))
        return dict(zip(agents, actions, strict=True))
