"""One ORCA step for N robots: preferred velocities and neighbours in, actions out.

Shared by the privileged controller (true neighbours, `mapf_env.orca.privileged`) and the
sensor-only one and the safety filter (neighbours from the LIDAR, `mapf_env.orca.sensed`):
both hand `orca_actions` what they know, and it builds the half-planes
(`mapf_env.orca.half_planes`), the reachable-velocity box (`mapf_env.orca.dynamics`), solves
the program (`mapf_env.orca.program`) and returns the forces that track its velocities.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mapf_env.orca.config import OrcaConfig
from mapf_env.orca.dynamics import VelocityModel
from mapf_env.orca.half_planes import reciprocal_rows, static_rows
from mapf_env.orca.program import closest_feasible


@dataclass(frozen=True)
class Neighbours:
    """What one robot knows of the others: K slots each, unused ones masked.

    Attributes:
        offsets: (N, K, 2) neighbour centre minus own centre.
        velocities: (N, K, 2) the neighbours' velocities.
        valid: (N, K) bool, the slots that hold a neighbour.
    """

    offsets: np.ndarray
    velocities: np.ndarray
    valid: np.ndarray


@dataclass(frozen=True)
class OrcaStep:
    """The result of one ORCA step: actions, chosen velocities, robots without a safe one."""

    actions: np.ndarray
    velocities: np.ndarray
    infeasible: np.ndarray


def orca_actions(model: VelocityModel, params: OrcaConfig, agent_radius: float,
                 velocities: np.ndarray, preferred: np.ndarray, neighbours: Neighbours,
                 obstacle_offsets: np.ndarray) -> OrcaStep:
    """Actions for N robots that follow ORCA's velocities (module docstring).

    Args:
        model: the robots' one-step dynamics.
        params: ORCA's parameters.
        agent_radius: every robot's radius.
        velocities: (N, 2) own velocities now.
        preferred: (N, 2) preferred velocities.
        neighbours: the K neighbour slots of each robot.
        obstacle_offsets: (N, M, 2) own centre minus the nearest surface point of each of
            M obstacle slots (NaN: unused), `mapf_env.orca.half_planes.nearest_surface_offsets`.
    """
    velocities = np.asarray(velocities, np.float64)
    relative_velocities = velocities[:, None, :] - neighbours.velocities
    robots = reciprocal_rows(neighbours.offsets, relative_velocities, velocities,
                             2.0 * agent_radius + params.margin, params.time_horizon,
                             model.dt, params.responsibility)
    robots[~neighbours.valid] = 0.0
    walls = static_rows(obstacle_offsets, agent_radius + params.margin,
                        params.obstacle_time_horizon, model.dt)
    soft = np.concatenate([robots, walls], axis=1)
    chosen, infeasible = closest_feasible(preferred, soft, model.reachable_box(velocities))
    return OrcaStep(model.actions_for(chosen, velocities), chosen, infeasible)


def preferred_velocities(targets: np.ndarray, positions: np.ndarray,
                         remaining: np.ndarray, params: OrcaConfig, max_speed: float
                         ) -> np.ndarray:
    """(N, 2): toward `targets` at `max_speed`, slower (remaining / goal_time) near the goal.

    `remaining` is the distance still to drive (straight or along the free space); the
    direction is turned clockwise by ``params.keep_right`` (symmetry breaking, `OrcaConfig`).
    """
    heading = np.asarray(targets, np.float64) - np.asarray(positions, np.float64)
    length = np.linalg.norm(heading, axis=1, keepdims=True)
    speed = np.minimum(max_speed, np.asarray(remaining)[:, None] / params.goal_time)
    unit = np.where(length > 1e-12, heading / np.maximum(length, 1e-300), 0.0)
    cos, sin = np.cos(params.keep_right), np.sin(params.keep_right)
    turned = np.stack([cos * unit[:, 0] + sin * unit[:, 1],
                       -sin * unit[:, 0] + cos * unit[:, 1]], axis=1)
    return turned * speed


def nearest_slots(pair_i: np.ndarray, pair_j: np.ndarray, distance_sq: np.ndarray,
                  n_robots: int, slots: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The `slots` nearest j of every i among ordered pairs: (rows, slot, j) index arrays.

    Pairs are ranked by distance within each i (one lexsort, no Python loop).
    """
    order = np.lexsort((distance_sq, pair_i))
    i, j = pair_i[order], pair_j[order]
    starts = np.searchsorted(i, np.arange(n_robots))
    rank = np.arange(len(i)) - starts[i]
    keep = rank < slots
    return i[keep], rank[keep], j[keep]
