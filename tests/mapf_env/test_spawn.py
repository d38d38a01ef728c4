"""Spawning: separation, clearance, capacity errors, determinism."""

from __future__ import annotations

import numpy as np
import pytest

import mapf_env
from mapf_env.spawn import packing_capacity, spawn_points

NO = np.empty((0, 3)), np.empty((0, 4))


def _min_distance(points: np.ndarray) -> float:
    d = np.linalg.norm(points[:, None] - points[None], axis=2)
    return float(d[~np.eye(len(points), dtype=bool)].min())


@pytest.mark.parametrize("n", [1, 2, 40, 200])
def test_points_are_separated_and_inside(n: int) -> None:
    points = spawn_points(np.random.default_rng(n), n, 0.975, 0.09, 0.025, *NO)
    assert points.shape == (n, 2)
    assert np.abs(points).max() <= 0.975
    if n > 1:
        assert _min_distance(points) >= 0.09


def test_points_keep_clear_of_obstacles() -> None:
    discs = np.array([[0.0, 0.0, 0.4]])
    boxes = np.array([[0.5, 0.5, 0.9, 0.9]])
    points = spawn_points(np.random.default_rng(0), 100, 0.975, 0.09, 0.025, discs, boxes)
    assert (np.linalg.norm(points, axis=1) >= 0.425).all()
    assert not np.all((points > 0.475) & (points < 0.925), axis=1).any()


def test_impossible_counts_fail_fast_with_the_capacity() -> None:
    capacity = packing_capacity(0.975, 0.09)
    with pytest.raises(ValueError, match=f"at most {capacity} fit"):
        spawn_points(np.random.default_rng(0), capacity + 1, 0.975, 0.09, 0.025, *NO)


def test_infeasible_but_below_bound_reports_what_was_placed() -> None:
    capacity = packing_capacity(0.975, 0.09)  # random packing never reaches the hex bound
    with pytest.raises(ValueError, match=r"could place only \d+ of"):
        spawn_points(np.random.default_rng(0), capacity - 1, 0.975, 0.09, 0.025, *NO,
                     max_rounds=30)


def test_env_spawn_with_100_agents_keeps_agents_off_goals() -> None:
    env = mapf_env.parallel_env(n_agents=100)
    env.reset(seed=0)
    both = np.concatenate([env.positions, env.goals])
    assert _min_distance(both) >= env.config.min_spawn_separation


def test_dense_scenes_near_the_jamming_limit_spawn() -> None:
    """140 robots (about 150 fit): every scene of a 64-episode sweep spawns (200 rounds: 2 fail)."""
    env = mapf_env.parallel_env(n_agents=140)
    for i in range(64):
        env.reset(seed=1_000_000_000 + 140 * 1_000_000 + i)  # mapf_experiment's episode seeds
        assert env.positions.shape == (140, 2)
