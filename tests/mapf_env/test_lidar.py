"""`mapf_env.lidar` against a scalar brute-force ray caster and scripted scenes."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mapf_env.lidar import cast_lidar, ray_directions
from mapf_env.neighbors import self_pairs

NO_DISCS = np.zeros((0, 3))
NO_BOXES = np.zeros((0, 4))


# --- scalar reference --------------------------------------------------------------------------

def _ray_circle(px: float, py: float, ux: float, uy: float,
                cx: float, cy: float, r: float) -> float:
    """Smallest t >= 0 with |p + t u - c| = r; 0 from inside; inf when missed."""
    fx, fy = px - cx, py - cy
    a = ux * ux + uy * uy
    b = 2.0 * (fx * ux + fy * uy)
    c = fx * fx + fy * fy - r * r
    if c <= 0.0:
        return 0.0
    disc = b * b - 4.0 * a * c
    if disc < 0.0:
        return math.inf
    root = math.sqrt(disc)
    ahead = [t for t in ((-b - root) / (2.0 * a), (-b + root) / (2.0 * a)) if t >= 0.0]
    return min(ahead, default=math.inf)


def _ray_box(px: float, py: float, ux: float, uy: float,
             box: tuple[float, float, float, float]) -> float:
    """Slab test: first t >= 0 inside the closed box; 0 from inside; inf when missed."""
    t_near, t_far = -math.inf, math.inf
    for p, u, lo, hi in ((px, ux, box[0], box[2]), (py, uy, box[1], box[3])):
        if u == 0.0:
            if p < lo or p > hi:
                return math.inf
            continue
        t1, t2 = (lo - p) / u, (hi - p) / u
        t_near, t_far = max(t_near, min(t1, t2)), min(t_far, max(t1, t2))
    if t_near > t_far or t_far < 0.0:
        return math.inf
    return max(t_near, 0.0)


def _ray_walls(px: float, py: float, ux: float, uy: float, half: float) -> float:
    """Distance to the lines x = +-half, y = +-half; 0 from outside the square (solid)."""
    if abs(px) > half or abs(py) > half:
        return 0.0
    best = math.inf
    for p, u in ((px, ux), (py, uy)):
        if u > 0.0:
            best = min(best, (half - p) / u)
        elif u < 0.0:
            best = min(best, (-half - p) / u)
    return best


def _reference(positions: np.ndarray, radius: float, directions: np.ndarray, max_range: float,
               half_size: float | None, discs: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """Loop over robots, rays and every object, in Python floats."""
    out = np.empty((len(positions), len(directions)))
    for a, (px, py) in enumerate(positions.tolist()):
        circles = [(cx, cy, radius) for b, (cx, cy) in enumerate(positions.tolist()) if b != a]
        circles += [tuple(d) for d in discs.tolist()]
        for k, (ux, uy) in enumerate(directions.tolist()):
            best = max_range
            if half_size is not None:
                best = min(best, _ray_walls(px, py, ux, uy, half_size))
            for cx, cy, r in circles:
                best = min(best, _ray_circle(px, py, ux, uy, cx, cy, r))
            for box in boxes.tolist():
                best = min(best, _ray_box(px, py, ux, uy, box))
            out[a, k] = best
    return out


def _cast(positions: np.ndarray, radius: float, directions: np.ndarray, max_range: float, *,
          half_size: float | None = None, discs: np.ndarray = NO_DISCS,
          boxes: np.ndarray = NO_BOXES,
          pairs: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
    """cast_lidar with every floating-point warning raised as an error."""
    with np.errstate(divide="raise", invalid="raise", over="raise"):
        result = cast_lidar(np.asarray(positions, dtype=np.float64), radius, directions,
                            max_range, half_size=half_size, disc_obstacles=discs,
                            box_obstacles=boxes, pairs=pairs)
    assert result.shape == (len(positions), len(directions))
    assert result.dtype == np.float64
    assert np.all(np.isfinite(result))
    assert np.all((result >= 0.0) & (result <= max_range))
    return result


# --- directions --------------------------------------------------------------------------------

def test_ray_directions() -> None:
    dirs = ray_directions(12)
    assert dirs.shape == (12, 2)
    np.testing.assert_allclose(np.hypot(dirs[:, 0], dirs[:, 1]), 1.0, atol=1e-15)
    angles = 2 * np.pi * np.arange(12) / 12
    np.testing.assert_allclose(dirs, np.stack([np.cos(angles), np.sin(angles)], 1), atol=1e-12)
    assert dirs[0].tolist() == [1.0, 0.0]
    assert dirs[3].tolist() == [0.0, 1.0]
    assert dirs[6].tolist() == [-1.0, 0.0]
    assert dirs[9].tolist() == [0.0, -1.0]
    assert ray_directions(0).shape == (0, 2)
    assert ray_directions(1).tolist() == [[1.0, 0.0]]


# --- scripted scenes ---------------------------------------------------------------------------

def test_other_robot_ahead() -> None:
    out = _cast(np.array([[0.0, 0.0], [0.05, 0.0]]), 0.02, ray_directions(4), 0.1)
    np.testing.assert_allclose(out, [[0.03, 0.1, 0.1, 0.1], [0.1, 0.1, 0.03, 0.1]], atol=1e-12)


def test_wall() -> None:
    out = _cast(np.array([[0.95, 0.0]]), 0.02, ray_directions(4), 0.1, half_size=1.0)
    np.testing.assert_allclose(out, [[0.05, 0.1, 0.1, 0.1]], atol=1e-12)
    out = _cast(np.array([[0.0, 0.0]]), 0.02, ray_directions(8), 5.0, half_size=1.0)
    np.testing.assert_allclose(out[0], [1.0, math.sqrt(2)] * 4, atol=1e-12)
    out = _cast(np.array([[0.25, -0.5]]), 0.02, ray_directions(4), 5.0, half_size=1.0)
    np.testing.assert_allclose(out[0], [0.75, 1.5, 1.25, 0.5], atol=1e-12)
    # Outside the square is solid; on a wall, rays towards it read 0.
    out = _cast(np.array([[1.2, 0.0], [0.0, -1.0]]), 0.02, ray_directions(4), 5.0, half_size=1.0)
    np.testing.assert_allclose(out, [[0.0] * 4, [1.0, 2.0, 1.0, 0.0]], atol=1e-12)


def test_wall_terms_are_cached_per_rays_and_half_size() -> None:
    centre = np.zeros((1, 2))
    for half in (1.0, 2.0, 1.0, 0.5):  # the same rays with another square must not reuse terms
        out = _cast(centre, 0.02, ray_directions(4), 5.0, half_size=half)
        np.testing.assert_array_equal(out[0], [half] * 4)
    axis_rays = ray_directions(8)[::2]  # a non-contiguous view: keyed by value, not memory
    np.testing.assert_array_equal(_cast(centre, 0.02, axis_rays, 5.0, half_size=1.0)[0],
                                  [1.0] * 4)
    diagonals = ray_directions(8)[1::2]
    np.testing.assert_allclose(_cast(centre, 0.02, diagonals, 5.0, half_size=1.0)[0],
                               [math.sqrt(2)] * 4, atol=1e-12)


def test_nothing_in_range() -> None:
    out = _cast(np.array([[0.0, 0.0], [0.5, 0.0]]), 0.02, ray_directions(12), 0.1,
                half_size=1.0, discs=np.array([[0.0, 0.5, 0.1]]),
                boxes=np.array([[-0.6, -0.1, -0.3, 0.1]]))
    assert np.all(out == 0.1)
    assert np.all(_cast(np.array([[0.0, 0.0]]), 0.02, ray_directions(12), 0.1) == 0.1)


def test_touching_and_overlapping_robots() -> None:
    dirs = ray_directions(4)
    touching = _cast(np.array([[0.0, 0.0], [0.04, 0.0]]), 0.02, dirs, 0.1)
    np.testing.assert_allclose(touching, [[0.02, 0.1, 0.1, 0.1], [0.1, 0.1, 0.02, 0.1]],
                               atol=1e-12)
    overlapping = _cast(np.array([[0.0, 0.0], [0.01, 0.0], [0.5, 0.5]]), 0.02, dirs, 0.1)
    assert np.all(overlapping[:2] == 0.0)
    assert np.all(overlapping[2] == 0.1)
    coincident = _cast(np.array([[0.3, 0.3], [0.3, 0.3]]), 0.02, dirs, 0.1)
    assert np.all(coincident == 0.0)


def test_grazing_ray_is_a_hit() -> None:
    # Dyadic numbers keep the arithmetic exact: ray 0 from (0, 0) is tangent to the disc of
    # the robot at (0.5, 0.25) with radius 0.25, touching it at (0.5, 0).
    out = _cast(np.array([[0.0, 0.0], [0.5, 0.25]]), 0.25, ray_directions(4), 1.0)
    assert out[0, 0] == 0.5
    out = _cast(np.array([[0.0, 0.0]]), 0.25, ray_directions(4), 1.0,
                discs=np.array([[0.5, -0.25, 0.25]]))
    assert out[0, 0] == 0.5
    # Moved a little further away the same ray misses.
    out = _cast(np.array([[0.0, 0.0], [0.5, 0.2500001]]), 0.25, ray_directions(4), 1.0)
    assert out[0, 0] == 1.0


def test_obstacles() -> None:
    dirs = ray_directions(4)
    discs = np.array([[0.5, 0.0, 0.1]])
    boxes = np.array([[-0.2, 0.3, 0.2, 0.6]])
    out = _cast(np.array([[0.0, 0.0]]), 0.02, dirs, 1.0, discs=discs, boxes=boxes)
    np.testing.assert_allclose(out[0], [0.4, 0.3, 1.0, 1.0], atol=1e-12)
    # Inside an obstacle every ray reads 0, inside the walls too.
    inside = _cast(np.array([[0.52, 0.03], [0.0, 0.45], [0.2, 0.6]]), 0.02, dirs, 1.0,
                   half_size=1.0, discs=discs, boxes=boxes)
    assert np.all(inside == 0.0)
    # Surfaces exactly at max_range read max_range; a hair nearer, their distance.
    edge = {"discs": np.array([[0.15, 0.0, 0.05]]), "boxes": np.array([[-0.3, -0.1, -0.1, 0.1]])}
    out = _cast(np.array([[0.0, 0.0]]), 0.02, dirs, 0.1, **edge)
    np.testing.assert_allclose(out[0], [0.1] * 4, atol=1e-12)
    out = _cast(np.array([[0.0, 0.0]]), 0.02, dirs, 0.1 + 1e-9, **edge)
    np.testing.assert_allclose(out[0], [0.1, 0.1 + 1e-9, 0.1, 0.1 + 1e-9], atol=1e-12)
    # A ray along a box's face line from outside the slab misses; the box's corner is hit.
    out = _cast(np.array([[-0.5, 0.3 - 1e-9]]), 0.02, ray_directions(8), 2.0, boxes=boxes)
    assert out[0, 0] == 2.0
    np.testing.assert_allclose(out[0, 1], math.sqrt(2) * 0.3, atol=1e-6)


def test_caller_pairs_with_extra_far_and_self_pairs() -> None:
    rng = np.random.default_rng(7)
    positions = rng.uniform(-1.0, 1.0, (30, 2))
    positions[1] = positions[0] + [0.03, 0.01]
    dirs = ray_directions(12)
    kwargs = {"half_size": 1.0, "discs": np.array([[0.1, 0.2, 0.05]])}
    default = _cast(positions, 0.02, dirs, 0.15, **kwargs)
    i, j = np.divmod(np.arange(30 * 30), 30)  # every ordered pair, i == j included
    order = rng.permutation(len(i))
    everything = _cast(positions, 0.02, dirs, 0.15, pairs=(i[order], j[order]), **kwargs)
    np.testing.assert_array_equal(everything, default)
    exact = _cast(positions, 0.02, dirs, 0.15, pairs=self_pairs(positions, 0.17), **kwargs)
    np.testing.assert_array_equal(exact, default)
    wider = _cast(positions, 0.02, dirs, 0.15, pairs=self_pairs(positions, 0.5), **kwargs)
    np.testing.assert_array_equal(wider, default)
    none = _cast(positions, 0.02, dirs, 0.15, pairs=(np.zeros(0, int), np.zeros(0, int)))
    assert np.all(none[2:] >= default[2:])


def test_empty() -> None:
    assert _cast(np.zeros((0, 2)), 0.02, ray_directions(12), 0.1, half_size=1.0).shape == (0, 12)
    assert _cast(np.zeros((3, 2)), 0.02, ray_directions(0), 0.1, half_size=1.0).shape == (3, 0)


# --- random scenes against the reference -------------------------------------------------------

def _random_scene(seed: int) -> dict:
    """Robots (some touching, some overlapping), walls or not, disc and box obstacles."""
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 16))
    half = float(rng.uniform(0.3, 1.0))
    radius = float(rng.uniform(0.01, 0.06))
    positions = rng.uniform(-half + radius, half - radius, (n, 2))
    if n >= 3:
        angle = rng.uniform(0, 2 * np.pi)
        positions[1] = positions[0] + 2 * radius * np.array([np.cos(angle), np.sin(angle)])
        positions[2] = positions[0] + rng.uniform(0, radius) * np.array([1.0, 0.0])
    centres = rng.uniform(-half, half, (int(rng.integers(0, 6)), 2))
    discs = np.column_stack([centres, rng.uniform(0.02, 0.2, len(centres))])
    corners = rng.uniform(-half, half, (int(rng.integers(0, 6)), 2))
    sizes = rng.uniform(0.02, 0.4, corners.shape)
    boxes = np.column_stack([corners, corners + sizes])
    return {"positions": positions, "radius": radius,
            "directions": ray_directions(int(rng.choice([1, 4, 7, 12, 16]))),
            "max_range": float(rng.uniform(0.05, 1.0)),
            "half_size": half if rng.random() < 0.7 else None, "discs": discs, "boxes": boxes}


@pytest.mark.parametrize("seed", range(60))
def test_matches_reference(seed: int) -> None:
    scene = _random_scene(seed)
    expected = _reference(scene["positions"], scene["radius"], scene["directions"],
                          scene["max_range"], scene["half_size"], scene["discs"],
                          scene["boxes"])
    got = _cast(scene["positions"], scene["radius"], scene["directions"], scene["max_range"],
                half_size=scene["half_size"], discs=scene["discs"], boxes=scene["boxes"])
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-6)


def test_matches_reference_dense_crowd() -> None:
    """Many robots per LIDAR range, so that rays hit several robots and take the nearest."""
    rng = np.random.default_rng(99)
    positions = rng.uniform(-0.3, 0.3, (40, 2))
    dirs = ray_directions(24)
    discs = np.array([[0.0, 0.0, 0.05], [0.2, -0.1, 0.03]])
    boxes = np.array([[-0.25, 0.1, -0.1, 0.2]])
    expected = _reference(positions, 0.015, dirs, 0.25, 0.3, discs, boxes)
    got = _cast(positions, 0.015, dirs, 0.25, half_size=0.3, discs=discs, boxes=boxes)
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-6)
