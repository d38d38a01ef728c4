"""Both paths of `mapf_env.neighbors` (dense, grid) against brute force and each other."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mapf_env import neighbors
from mapf_env.neighbors import radius_pairs, self_pairs


@pytest.fixture(params=["dense", "grid"])
def search_path(request: pytest.FixtureRequest, monkeypatch: pytest.MonkeyPatch) -> str:
    """Force every search through one path: dense (no size limit) or grid (limit 0)."""
    limit = 10**12 if request.param == "dense" else 0
    monkeypatch.setattr(neighbors, "DENSE_MAX_PAIRS", limit)
    return request.param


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
    """The pytest params (points, cutoff), one per kind of point set."""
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
def test_self_pairs_matches_brute_force(points: np.ndarray, cutoff: float,
                                        search_path: str) -> None:
    _check(self_pairs(points, cutoff), _brute_self(points, cutoff))


@pytest.mark.parametrize(("points", "cutoff"), _scenes())
def test_radius_pairs_matches_brute_force(points: np.ndarray, cutoff: float,
                                          search_path: str) -> None:
    rng = np.random.default_rng(len(points))
    # Queries partly on the points themselves, partly elsewhere (also outside their extent).
    lo, hi = (points.min(0) - 2 * cutoff, points.max(0) + 2 * cutoff) if len(points) else (0, 1)
    queries = np.concatenate([points[: len(points) // 2],
                              rng.uniform(lo, hi, (len(points) // 2 + 3, 2))])
    _check(radius_pairs(queries, points, cutoff), _brute(queries, points, cutoff))
    _check(radius_pairs(points, queries, cutoff), _brute(points, queries, cutoff))


def test_empty_inputs(search_path: str) -> None:
    empty = np.zeros((0, 2))
    some = np.array([[0.0, 0.0], [0.1, 0.0]])
    for result in (self_pairs(empty, 1.0), radius_pairs(empty, some, 1.0),
                   radius_pairs(some, empty, 1.0), radius_pairs(empty, empty, 1.0),
                   self_pairs(some, 0.0)):
        _check(result, set())


def test_known_pairs(search_path: str) -> None:
    points = np.array([[0.0, 0.0], [0.05, 0.0], [0.5, 0.5], [-0.03, 0.04]])
    _check(self_pairs(points, 0.06), {(0, 1), (1, 0), (0, 3), (3, 0)})
    _check(radius_pairs(np.array([[0.5, 0.45]]), points, 0.06), {(0, 2)})
    _check(self_pairs(points[:1], 10.0), set())


@pytest.mark.parametrize("bad", [[1e12, 1e12], [np.nan, 0.0], [0.0, np.inf]])
def test_unrepresentable_grid_raises(bad: list[float]) -> None:
    # Enough points for the grid path, which cannot key ~1e30 cells.
    points = np.concatenate([np.zeros((math.isqrt(neighbors.DENSE_MAX_PAIRS) + 1, 2)), [bad]])
    with pytest.raises(ValueError, match="too many cells"):
        self_pairs(points, 1e-3)
    with pytest.raises(ValueError, match="too many cells"):
        radius_pairs(points, points, 1e-3)


@pytest.mark.parametrize("bad", [[np.nan, 0.0], [0.0, np.inf], [-np.inf, 1.0]])
def test_non_finite_points_raise_on_the_dense_path_too(bad: list[float]) -> None:
    points = np.array([[0.0, 0.0], bad])
    with pytest.raises(ValueError, match="not finite"):
        self_pairs(points, 1e-3)
    with pytest.raises(ValueError, match="not finite"):
        radius_pairs(points[:1], points, 1e-3)
    with pytest.raises(ValueError, match="not finite"):
        radius_pairs(points, points[:1], 1e-3)


def _edge_scenes() -> list[object]:
    """Scenes built to hit rounding: coincident points, points on cell edges, at the cutoff."""
    rng = np.random.default_rng(99)
    cutoff = 0.12
    on_edges = rng.integers(-8, 9, (60, 2)) * cutoff  # every point on a cell corner
    jitter = on_edges + rng.choice([-1, 0, 1], (60, 2)) * np.spacing(cutoff * 8)
    angle = rng.uniform(0.0, 2 * np.pi, 30)
    base = rng.uniform(-1.0, 1.0, (30, 2))
    ring = base + cutoff * np.stack([np.cos(angle), np.sin(angle)], 1)  # at the cutoff
    dup = rng.uniform(-1.0, 1.0, (10, 2))
    return [
        _scene("uniform-20", rng.uniform(-1.0, 1.0, (20, 2)), cutoff),
        _scene("uniform-64", rng.uniform(-1.0, 1.0, (64, 2)), cutoff),
        _scene("uniform-300", rng.uniform(-3.0, 3.0, (300, 2)), cutoff),
        _scene("cell-corners", on_edges, cutoff),
        _scene("cell-corners-jitter", jitter, cutoff),
        _scene("at-cutoff", np.concatenate([base, ring]), cutoff),
        _scene("coincident", np.concatenate([dup, dup, dup[:3]]), cutoff),
        _scene("all-coincident", np.full((25, 2), 0.3), cutoff),
    ]


def _sorted(result: tuple[np.ndarray, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    first, second = result
    order = np.lexsort((second, first))
    return first[order], second[order]


def _both_paths(search, *args) -> tuple[tuple[np.ndarray, np.ndarray], ...]:
    """``search(*args)`` through the dense path and through the grid path."""
    results = []
    for limit in (10**12, 0):
        with pytest.MonkeyPatch.context() as patch:
            patch.setattr(neighbors, "DENSE_MAX_PAIRS", limit)
            results.append(_sorted(search(*args)))
    return tuple(results)


@pytest.mark.parametrize(("points", "cutoff"), _edge_scenes())
def test_dense_and_grid_paths_give_identical_pairs(points: np.ndarray, cutoff: float) -> None:
    dense, grid = _both_paths(self_pairs, points, cutoff)
    for a, b in zip(dense, grid, strict=True):
        assert a.dtype == b.dtype == np.int64
        np.testing.assert_array_equal(a, b)
    queries = np.concatenate([points[::3], points[::5] + 0.5 * cutoff])
    dense, grid = _both_paths(radius_pairs, queries, points, cutoff)
    for a, b in zip(dense, grid, strict=True):
        np.testing.assert_array_equal(a, b)


def test_default_limit_uses_dense_for_the_training_size() -> None:
    assert 20 * 20 <= neighbors.DENSE_MAX_PAIRS < 200 * 200
