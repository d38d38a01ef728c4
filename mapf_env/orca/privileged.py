"""Privileged ORCA: reciprocal collision avoidance from the true state of every robot.

It reads ground truth no policy has (every robot's position and velocity, the layout's free
space), so it is the ceiling of a reactive controller, labelled *privileged* wherever it
appears; `mapf_env.orca.sensed` is the fair peer of a learned policy.

Per step, vectorized over robots: the `max_neighbors` nearest robots within
`neighbor_distance` (the grid search of `mapf_env.neighbors`), one reciprocal half-plane each;
the nearest walls and obstacles, one static half-plane each; the preferred velocity toward the
goal at `max_speed`, slowing near it, or, where the layout has obstacles, toward the next
waypoint of the free-space shortest path (`mapf_env.geodesic`), so a robot is not stuck
behind the first wall; then `mapf_env.orca.solver.orca_actions`. For example::

    controller = OrcaController(env.config)
    observations, _ = env.reset(seed=0)
    controller.reset(env)
    while env.agents:
        env.step(dict(zip(env.possible_agents, controller.act_env(env))))
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from mapf_env.config import NavigationConfig
from mapf_env.free_space import FreeSpace
from mapf_env.geodesic import GoalDistances
from mapf_env.neighbors import self_pairs
from mapf_env.orca.config import PRIVILEGED_ORCA, OrcaConfig, params_or
from mapf_env.orca.dynamics import VelocityModel
from mapf_env.orca.half_planes import nearest_surface_offsets
from mapf_env.orca.solver import (
    Neighbours,
    OrcaStep,
    nearest_slots,
    orca_actions,
    preferred_velocities,
)

if TYPE_CHECKING:
    from mapf_env.navigation import NavigationEnv


class OrcaController:
    """ORCA on the true state of all robots (module docstring).

    Args:
        config: the env's `NavigationConfig` (physics, radius, walls).
        params: ORCA's parameters (`OrcaConfig`; defaults tuned on training seeds).
    """

    def __init__(self, config: NavigationConfig, params: OrcaConfig | None = None) -> None:
        self.config = config
        self.params = params_or(params, PRIVILEGED_ORCA)
        self.params.check_against(config)
        self.model = VelocityModel.of(config)
        self.max_speed = (self.params.max_speed if self.params.max_speed is not None
                          else self.model.terminal_speed)
        self._discs = np.zeros((0, 3))
        self._boxes = np.zeros((0, 4))
        self._guide: GoalDistances | None = None
        self.last: OrcaStep | None = None
        """The last step's actions, velocities and infeasible flags (for tests and stats)."""

    def reset(self, env: NavigationEnv) -> None:
        """Read a freshly reset env's layout; build the free-space guide where it has obstacles."""
        discs, boxes = env.obstacles
        self.set_layout(discs, boxes, env.goals)

    def set_layout(self, discs: np.ndarray, boxes: np.ndarray, goals: np.ndarray) -> None:
        """The episode's obstacles and goals (what `reset` reads from an env)."""
        cfg = self.config
        self._discs = np.asarray(discs, np.float64).reshape(-1, 3)
        self._boxes = np.asarray(boxes, np.float64).reshape(-1, 4)
        self._guide = None
        if len(self._discs) or len(self._boxes):
            free = FreeSpace(half_size=cfg.half_size, agent_radius=cfg.agent_radius,
                             walls=cfg.walls, disc_obstacles=self._discs,
                             box_obstacles=self._boxes)
            self._guide = GoalDistances(free, goals)

    def act_env(self, env: NavigationEnv) -> np.ndarray:
        """(N, 2) float32 actions for the env's current state (after `reset(env)`)."""
        return self.act(env.positions, env.velocities, env.goals)

    def act(self, positions: np.ndarray, velocities: np.ndarray, goals: np.ndarray
            ) -> np.ndarray:
        """(N, 2) float32 actions in [-1, 1] from the true positions and velocities."""
        positions = np.asarray(positions, np.float64)
        velocities = np.asarray(velocities, np.float64)
        goals = np.asarray(goals, np.float64)
        p, cfg = self.params, self.config
        if self._guide is not None:
            targets = self._guide.waypoint(positions)
            remaining = self._guide.distance(positions)
            remaining = np.where(np.isfinite(remaining), remaining,
                                 np.linalg.norm(goals - positions, axis=1))
        else:
            targets = goals
            remaining = np.linalg.norm(goals - positions, axis=1)
        preferred = preferred_velocities(targets, positions, remaining, p, self.max_speed)
        self.last = orca_actions(self.model, p, cfg.agent_radius, velocities, preferred,
                                 self._neighbours(positions, velocities),
                                 self._obstacle_offsets(positions))
        return self.last.actions

    def _neighbours(self, positions: np.ndarray, velocities: np.ndarray) -> Neighbours:
        n, k = len(positions), self.params.max_neighbors
        pair_i, pair_j = self_pairs(positions, self.params.neighbor_distance)
        gap = positions[pair_j] - positions[pair_i]
        rows, slot, others = nearest_slots(pair_i, pair_j, (gap * gap).sum(1), n, k)
        offsets = np.zeros((n, k, 2))
        neighbour_velocities = np.zeros((n, k, 2))
        valid = np.zeros((n, k), bool)
        offsets[rows, slot] = positions[others] - positions[rows]
        neighbour_velocities[rows, slot] = velocities[others]
        valid[rows, slot] = True
        return Neighbours(offsets, neighbour_velocities, valid)

    def _obstacle_offsets(self, positions: np.ndarray) -> np.ndarray:
        cfg, p = self.config, self.params
        return nearest_surface_offsets(positions, half_size=cfg.half_size, walls=cfg.walls,
                                       discs=self._discs, boxes=self._boxes,
                                       reach=p.obstacle_distance, slots=p.obstacle_slots)
