"""Fixed-radius neighbour search: a dense all-pairs test for few points, a uniform grid for many.

The environment needs, every step, all pairs of robots closer than some cutoff (LIDAR
candidates, collision checks). Both paths are vectorized with numpy, without any Python loop
over points or cells, and return exactly the same pairs.

**Few points** (at most `DENSE_MAX_PAIRS` query-point combinations, e.g. up to 64 robots for
`self_pairs`): the full (Q, P) matrix of squared distances is computed and thresholded. That is
about ten numpy calls, a few microseconds for the 20 robots the environment trains with, where
the grid's fixed cost of about 25 numpy calls dominates. Its O(Q * P) time and memory make it
lose to the grid beyond a few dozen robots. Measured at the environment's density (20 robots
per [-1, 1]^2, cutoff 0.12; one core of a shared 2-core Xeon): 20 robots 7 us dense vs 22 us
grid, 64 robots 23 vs 30 us, 80 robots about 34 us both, 128 robots 79 vs 42 us; the spawn
sampler's denser queries cross over between Q * P = 6400 and 14400. The threshold stays below
the crossover because the dense cost grows quadratically while the grid's barely moves.

**Many points**: comparing all N^2 pairs is quadratic in time and memory, so instead the points
are bucketed into square cells whose side is the cutoff: two points closer than the cutoff then
lie in the same or in adjacent cells. For a roughly uniform density the cost is
O(N log N + pairs): one sort and binary searches, close to linear in practice.

How the grid works:

1. integer cell coordinates ``(cx, cy)`` relative to the minimum of all coordinates, and one
   integer key ``cx * n_rows + cy`` per cell; ``n_rows`` exceeds the largest ``cy`` by two, so
   the three cells ``cy - 1 .. cy + 1`` of one column are three *consecutive* keys that never
   spill into the next column;
2. the points are sorted by key (no array per cell is ever allocated, so a sparse world with
   a huge number of cells costs nothing extra);
3. each query looks up its three neighbouring columns as three key intervals with one
   ``np.searchsorted`` call, which yields ragged ranges of the sorted points;
4. the ranges are expanded into flat candidate pairs with ``np.repeat``/``np.cumsum`` and
   filtered by the exact squared distance.

Both paths test the same squared distance, ``dx * dx + dy * dy < cutoff * cutoff`` with
``(dx, dy) = query - point``, so they agree bit for bit on which pairs are inside; only the
order of the pairs of one query may differ (both sort by the query index).

Grid cells are made a relative 1e-9 larger than the cutoff, so that floating-point rounding in
the cell coordinates cannot put two points closer than the cutoff two cells apart while the
world spans fewer than about 1e6 cutoffs (far beyond the environment's worlds). Cell keys are
int64: on the grid path more than about 2e18 cells raise a ValueError. Non-finite coordinates
raise a ValueError on both paths.
"""

from __future__ import annotations

import math

import numpy as np

DENSE_MAX_PAIRS = 64 * 64
"""Largest Q * P searched with the dense all-pairs test; larger searches use the grid."""

_EMPTY = np.zeros(0, dtype=np.int64)
# Cells are this much (relative) larger than the cutoff; see the module docstring.
_CELL_MARGIN = 1.0 + 1e-9
# Bound on the number of grid cells, so that keys and the search bounds fit in int64.
_MAX_KEYS = 2.0**61


def _empty() -> tuple[np.ndarray, np.ndarray]:
    """A fresh pair of empty int64 index arrays."""
    return _EMPTY.copy(), _EMPTY.copy()


def _pairs(queries: np.ndarray, points: np.ndarray, cutoff: float,
           same: bool) -> tuple[np.ndarray, np.ndarray]:
    """Shared core of `radius_pairs` and `self_pairs`; ``same`` drops the pairs (i, i)."""
    if len(queries) == 0 or len(points) == 0 or not cutoff > 0.0:
        return _empty()
    if len(queries) * len(points) <= DENSE_MAX_PAIRS:
        return _dense_pairs(queries, points, cutoff, same)
    return _grid_pairs(queries, points, cutoff, same)


def _dense_pairs(queries: np.ndarray, points: np.ndarray, cutoff: float,
                 same: bool) -> tuple[np.ndarray, np.ndarray]:
    """The pairs from the full (Q, P) matrix of squared distances, sorted by (q, p)."""
    total = points.sum() if same else queries.sum() + points.sum()
    if not math.isfinite(total):  # also catches coordinates so large that differences overflow
        raise ValueError(f"the points span too many cells of size {cutoff} for int64 keys "
                         "(or are not finite)")
    # Per axis rather than one (Q, P, 2) array: two 2-D broadcasts are several times cheaper
    # than a reduction over a trailing axis of length 2, and dx * dx + dy * dy is exactly
    # what the grid path computes.
    dist_sq = queries[:, :1] - points[:, 0]
    dy = queries[:, 1:] - points[:, 1]
    dist_sq *= dist_sq
    dy *= dy
    dist_sq += dy
    close = dist_sq < cutoff * cutoff
    if same:
        close.ravel()[::len(points) + 1] = False  # the diagonal (i, i)
    return close.nonzero()


def _grid_pairs(queries: np.ndarray, points: np.ndarray, cutoff: float,
                same: bool) -> tuple[np.ndarray, np.ndarray]:
    """The pairs from the uniform grid of the module docstring, sorted by q."""
    origin = points.min(axis=0) if same else np.minimum(queries.min(axis=0), points.min(axis=0))
    scale = 1.0 / (cutoff * _CELL_MARGIN)
    # Coordinates relative to the origin are >= 0, so truncation is floor. (Array methods
    # rather than np.* functions throughout: they skip a dispatch layer, which matters at
    # the few-microsecond scale of a 20-point search.)
    p_scaled = (points - origin) * scale
    q_scaled = p_scaled if same else (queries - origin) * scale
    extent = p_scaled.max(axis=0) if same else np.maximum(p_scaled.max(axis=0),
                                                          q_scaled.max(axis=0))
    if not (extent[0] + 2.0) * (extent[1] + 2.0) < _MAX_KEYS:  # "not <" also catches NaN
        raise ValueError(f"the points span too many cells of size {cutoff} for int64 keys "
                         "(or are not finite)")
    n_rows = int(extent[1]) + 2
    p_cells = p_scaled.astype(np.int64)
    q_cells = p_cells if same else q_scaled.astype(np.int64)
    weights = np.array([n_rows, 1], dtype=np.int64)
    p_keys = p_cells @ weights
    q_keys = p_keys if same else q_cells @ weights

    order = p_keys.argsort()
    sorted_keys = p_keys[order]
    # Per query, the key intervals [key + dx*n_rows - 1, key + dx*n_rows + 1] for dx = -1, 0, 1,
    # as left bounds (first three columns) and exclusive right bounds (last three).
    bounds = np.array([-n_rows - 1, -1, n_rows - 1, -n_rows + 2, 2, n_rows + 2], dtype=np.int64)
    ranges = sorted_keys.searchsorted(q_keys[:, None] + bounds)
    starts = ranges[:, :3]
    counts = (ranges[:, 3:] - starts).ravel()
    ends = counts.cumsum()
    total = int(ends[-1])
    if total == 0:
        return _empty()
    # Flat position k of range g maps to starts[g] + (k - first flat position of g).
    sorted_idx = (starts.ravel() - ends + counts).repeat(counts) + np.arange(total)
    q_idx = np.arange(len(queries)).repeat(3).repeat(counts)
    p_idx = order[sorted_idx]

    diff = queries[q_idx] - points[p_idx]
    dist_sq = diff[:, 0] * diff[:, 0]
    dist_sq += diff[:, 1] * diff[:, 1]
    keep = dist_sq < cutoff * cutoff
    if same:
        keep &= q_idx != p_idx
    return q_idx[keep], p_idx[keep]


def radius_pairs(queries: np.ndarray, points: np.ndarray,
                 cutoff: float) -> tuple[np.ndarray, np.ndarray]:
    """All (q, p) index pairs with |queries[q] - points[p]| < cutoff.

    ``queries`` is (Q, 2) and ``points`` is (P, 2). Returns two int64 arrays of equal length,
    sorted by q ascending (the order among equal q is unspecified). Empty inputs or a
    non-positive cutoff give empty arrays.
    """
    queries = np.asarray(queries, dtype=np.float64).reshape(-1, 2)
    points = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    return _pairs(queries, points, cutoff, same=False)


def self_pairs(points: np.ndarray, cutoff: float) -> tuple[np.ndarray, np.ndarray]:
    """All ordered pairs (i, j), i != j, with |points[i] - points[j]| < cutoff.

    Both (i, j) and (j, i) are returned. ``points`` is (N, 2); the result is two int64 arrays
    sorted by i ascending (the order among equal i is unspecified). Coincident points are
    neighbours of each other; a point is never its own neighbour.
    """
    points = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    return _pairs(points, points, cutoff, same=True)
