"""The thesis' reward terms (Table 3.1) as pure functions on per-robot arrays.

The reward of robot i at step t::

    reward_i = progress_weight * (d_i(t-1) - d_i(t))           progress toward the goal
             + collision_reward * [robot i in collision]       per step in collision
             + goal_reward * [robot i arrives for the first time]
             + team_reward * [all robots on their goals]       the team event, which terminates
             - near_miss_penalty * [a LIDAR ray of robot i reads < near_miss_distance]

d_i is the distance from robot i's centre to its goal: the straight line, or with
``progress_metric="geodesic"`` the free-space path (`mapf_env.geodesic`). With
`shared_progress` (VMAS navigation's default ``shared_rew``) every robot's progress term is the
sum of all robots' progress terms. The near-miss term (not in the thesis; 0 unless
near_miss_penalty is set) is the shaping of JaxNav and GA3C-CADRL: it charges what the robot's
own LIDAR shows, before a contact happens.
Two robots are in collision while their surfaces are closer than `collision_margin`; each
robot of a colliding pair is penalised.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mapf_env.config import NavigationConfig

REWARD_TERMS: tuple[str, ...] = ("progress", "collision", "goal", "team", "near_miss")
"""The names of the terms, in the order of the module formula (`RewardTerms` fields)."""


@dataclass(frozen=True)
class RewardTerms:
    """Each weighted term of one step, (N,) float64 arrays, and their sum."""

    progress: np.ndarray
    collision: np.ndarray
    goal: np.ndarray
    team: np.ndarray
    near_miss: np.ndarray

    def by_name(self) -> dict[str, np.ndarray]:
        """``{term: array}`` for every name of `REWARD_TERMS`."""
        return {name: getattr(self, name) for name in REWARD_TERMS}

    @property
    def total(self) -> np.ndarray:
        """The reward each robot receives."""
        return self.progress + self.collision + self.goal + self.team + self.near_miss


def collision_flags(positions: np.ndarray, pair_i: np.ndarray, pair_j: np.ndarray,
                    contact_distance: float) -> np.ndarray:
    """(N,) True for robots whose centre is closer than `contact_distance` to another's.

    `pair_i, pair_j` are candidate pairs from a neighbour search with a cutoff of at least
    `contact_distance`; farther candidates are filtered here.
    """
    flags = np.zeros(len(positions), dtype=bool)
    if not len(pair_i):  # no candidates at all, common in sparse scenes: skip the gathers
        return flags
    offset = positions[pair_j] - positions[pair_i]
    squares = offset * offset  # squared distance as x^2 + y^2: cheaper than np.einsum here
    touching = squares[:, 0] + squares[:, 1] < contact_distance * contact_distance
    flags[pair_i[touching]] = True
    return flags


def near_miss_flags(lidar: np.ndarray, reading: float) -> np.ndarray:
    """(N,) True for robots with a ray of their (N, R) `lidar` reading less than `reading`."""
    return lidar.min(axis=1) < reading


def reward_terms(config: NavigationConfig, previous_distance: np.ndarray,
                 distance: np.ndarray, in_collision: np.ndarray, first_arrival: np.ndarray,
                 all_on_goal: bool, near_miss: np.ndarray | None = None) -> RewardTerms:
    """The weighted reward terms of one step for every robot.

    `previous_distance` and `distance` are the progress distances (the module formula's d);
    `near_miss` the (N,) flags of `near_miss_flags` (None: no robot).
    """
    progress = config.progress_weight * (previous_distance - distance)
    if config.shared_progress:
        progress = np.full(len(progress), progress.sum())
    n = len(distance)
    return RewardTerms(
        progress=progress,
        collision=np.where(in_collision, config.collision_reward, 0.0),
        goal=np.where(first_arrival, config.goal_reward, 0.0),
        team=np.full(n, config.team_reward if all_on_goal else 0.0),
        near_miss=np.zeros(n) if near_miss is None else
        np.where(near_miss, -config.near_miss_penalty, 0.0),
    )
