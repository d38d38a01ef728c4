"""The grid neighbour search of `mapf_env.neighbors` against brute force on all pairs."""

from __future__ import annotations

import numpy as np
import pytest

from mapf_env.neighbors import radius_pairs, self_pairs


def _brute(queries: np.ndarray, points: np.ndarray, cutoff: float) -> set[tuple[int, int]]:
    """Every (q, p) with squared distance below cutoff^2, from the dense (Q, P) matrix."""
    if len(queries) == 0 or len(points) == 0:
        return set()
    diff = queries[:, None, :] - points[None, :, :]
    dist_sq = diff[..., 0] * diff[..., 0] + diff[..., 1] * diff[..., 1]
    q, p = np.nonzero(dist_sq < cutoff * cutoff)
    return set(zip(q.tolist(), p.tolist(), strict=True))


def _brute_self(points: np.ndarray, cutoff: float) -> set[tuple[int, int]]:
    return {(i, j) for i, j in _brute(points, points, cutoff) if i != j}


def _check(result: tuple[np.ndarray, np.ndarray], expected: set[tuple[int, int]]) -> None:
    """Same pairs, no duplicates, int64, sorted by the first index."""
    first, second = result
    assert first.dtype == np.int64 and second.dtype == np.int64
    assert first.shape == second.shape and first.ndim == 1
    got = list(zip(first.tolist(), second.tolist(), strict=True))
    assert len(got) == len(set(got))
    assert set(got) == expected
    assert np.all(np.diff(first) >= 0)


def _scenes() -> list[object]:
    """pytest params (points, cutoff), one per kind of point set."""
    rng = np.random.default_rng(1234)
    scenes = []
    for n in (0, 1, 2, 3, 7, 20, 100, 400):
        scenes.append(_scene(f"uniform-{n}", rng.uniform(-1.0, 1.0, (n, 2)), 0.15))
    scenes.append(_scene("dense", rng.uniform(-1.0, 1.0, (200, 2)), 0.7))
    scenes.append(_scene("one-cell", rng.uniform(0.3, 0.31, (30, 2)), 1.0))
    scenes.append(_scene("coincident", np.zeros((5, 2)), 0.1))
    scenes.append(_scene("negative", rng.uniform(-50.0, -40.0, (150, 2)), 0.9))
    centres = rng.uniform(-10.0, 10.0, (6, 2))
    clusters = (centres[:, None, :] + rng.normal(0.0, 0.05, (6, 25, 2))).reshape(-1, 2)
    scenes.append(_scene("clusters", clusters, 0.08))
    # Far apart with a tiny cutoff: ~1e16 cells, only occupied ones may cost anything.
    far = np.concatenate([rng.uniform(-1e5, 1e5, (40, 2)),
                          np.array([[1e5, 1e5], [1e5 - 5e-4, 1e5], [-1e5, -1e5]])])
    scenes.append(_scene("far-apart", far, 1e-3))
    # A lattice whose spacing equals the cutoff: neighbours at exactly the cutoff are excluded.
    grid = np.stack(np.meshgrid(np.arange(-4, 5) * 0.25, np.arange(-4, 5) * 0.25), -1)
    scenes.append(_scene("lattice-at-cutoff", grid.reshape(-1, 2), 0.25))
    scenes.append(_scene("lattice-above-cutoff", grid.reshape(-1, 2), 0.25 * (1 + 1e-12)))
    # Pairs a hair inside and a hair outside the cutoff, in random directions.
    base = rng.uniform(-1.0, 1.0, (60, 2))
    angle = rng.uniform(0.0, 2 * np.pi, 60)
    scale = np.where(np.arange(60) % 2 == 0, 1 - 1e-9, 1 + 1e-9) * 0.2
    partner = base + scale[:, None] * np.stack([np.cos(angle), np.sin(angle)], 1)
    scenes.append(_scene("near-cutoff", np.concatenate([base, partner]), 0.2))
    return scenes


def _scene(name: str, points: np.ndarray, cutoff: float) -> object:
    """One pytest param (points, cutoff) named after the kind of scene."""
    return pytest.param(points, cutoff, id=name)


@pytest.mark.parametrize(("points", "cutoff"), _scenes())
def test_self_pairs_matches_brute_force(points: np.ndarray, cutoff: float) -> None:
    _check(self_pairs(points, cutoff), _brute_self(points, cutoff))


@pytest.mark.parametrize(("points", "cutoff"), _scenes())
def test_radius_pairs_matches_brute_force(points: np.ndarray, cutoff: float) -> None:
    rng = np.random.default_rng(len(points))
    # Queries partly on the points themselves, partly elsewhere (also outside their extent).
    lo, hi = (points.min(0) - 2 * cutoff, points.max(0) + 2 * cutoff) if len(points) else (0, 1)
    queries = np.concatenate([points[: len(points) // 2],
                              rng.uniform(lo, hi, (len(points) // 2 + 3, 2))])
    _check(radius_pairs(queries, points, cutoff), _brute(queries, points, cutoff))
    _check(radius_pairs(points, queries, cutoff), _brute(points, queries, cutoff))


def test_empty_inputs() -> None:
    empty = np.zeros((0, 2))
    some = np.array([[0.0, 0.0], [0.1, 0.0]])
    for result in (self_pairs(empty, 1.0), radius_pairs(empty, some, 1.0),
                   radius_pairs(some, empty, 1.0), radius_pairs(empty, empty, 1.0),
                   self_pairs(some, 0.0)):
        _check(result, set())


def test_known_pairs() -> None:
    points = np.array([[0.0, 0.0], [0.05, 0.0], [0.5, 0.5], [-0.03, 0.04]])
    _check(self_pairs(points, 0.06), {(0, 1), (1, 0), (0, 3), (3, 0)})
    _check(radius_pairs(np.array([[0.5, 0.45]]), points, 0.06), {(0, 2)})
    _check(self_pairs(points[:1], 10.0), set())


@pytest.mark.parametrize("bad", [[1e12, 1e12], [np.nan, 0.0], [0.0, np.inf]])
def test_unrepresentable_grid_raises(bad: list[float]) -> None:
    with pytest.raises(ValueError, match="too many cells"):
        self_pairs(np.array([[0.0, 0.0], bad]), 1e-3)
