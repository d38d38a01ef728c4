"""The 2-D program at the heart of ORCA, solved for every robot at once.

Each robot i has half-planes ``n · v <= b`` on its next velocity v (rows ``(nx, ny, b)`` with
``|n| = 1``; an all-zero row ``(0, 0, 0)`` is an unused slot, always satisfied) in two kinds:

- *soft* rows: the ORCA half-planes of its neighbours and of the static obstacles;
- *hard* rows: the velocities its force can reach within one step (`mapf_env.orca.dynamics`),
  which no answer may leave.

**Feasible case** (RVO2's ``linearProgram2``): the velocity closest to the preferred one
within every row. In two dimensions that optimum is the preferred velocity itself, its
projection onto one row's line, or the intersection of two rows' lines (the KKT points with 0,
1 or 2 active rows), so `closest_feasible` enumerates those ``1 + L + L (L - 1) / 2``
candidates as whole (N, C, L) arrays, keeps the feasible ones and picks the closest. This is
exact (no iteration, no random order) and vectorized over robots, where RVO2's incremental
algorithm is a loop per robot (timings: benchmarks/bench_orca.py).

**Infeasible case** (RVO2's ``linearProgram3``): when no velocity satisfies all rows, the
velocity that violates the soft rows least, i.e. minimizes ``t = max_k (n_k · v - b_k)`` over
the hard rows. That is a linear program in (v, t); its optimum is a vertex where three rows are
active, so the robots that need it enumerate the triples of rows (L^3 / 6 small solves by
Cramer's rule, vectorized). RVO2 keeps its obstacle rows hard there; ours are soft, because
a robot with inertia cannot always stop in time and a program with no answer must still
give one. Hard rows are never violated (the reachable box is never empty), so no answer is
NaN and every force derived from it lies in [-1, 1].
"""

from __future__ import annotations

import itertools

import numpy as np

FEASIBILITY_TOLERANCE = 1e-9
"""A row counts as satisfied when ``n · v <= b + FEASIBILITY_TOLERANCE`` (velocities are
about 0.1 world units per second, so this is far below any physical effect)."""


def closest_feasible(preferred: np.ndarray, soft: np.ndarray, hard: np.ndarray
                     ) -> tuple[np.ndarray, np.ndarray]:
    """Per robot, the velocity closest to `preferred` within its soft and hard half-planes.

    Args:
        preferred: (N, 2) preferred velocities.
        soft: (N, K, 3) soft rows ``(nx, ny, b)``, unit normals; zero rows are unused.
        hard: (N, H, 3) hard rows, the same form; they must leave a non-empty region.

    Returns:
        ``(velocities, infeasible)``: (N, 2) float64, and (N,) bool marking the robots whose
        rows had no common point, which got the least-violating velocity instead (module
        docstring).

    The candidates are tried in three rounds, each only for the robots the last one left
    open: the preferred velocity (most robots, most steps); the projections onto the rows it
    violates, where any feasible one is the optimum (every point of a violated row's
    half-plane is at least as far from the preferred velocity as that row's line); the
    intersections of two rows.
    """
    preferred = np.asarray(preferred, np.float64)
    soft = np.asarray(soft, np.float64)
    hard = np.asarray(hard, np.float64)
    rows = np.concatenate([soft, hard], axis=1)
    velocities = preferred.copy()
    excess = _violation(preferred[:, None, :], rows)[:, 0, :]  # (N, L)
    open_ = np.flatnonzero(excess.max(axis=1) > FEASIBILITY_TOLERANCE)
    if len(open_):
        r, e = rows[open_], excess[open_]
        projections = preferred[open_, None, :] - np.maximum(e, 0.0)[:, :, None] * r[:, :, :2]
        ok = (_violation(projections, r).max(axis=2) <= FEASIBILITY_TOLERANCE) & (e > 0.0)
        found = ok.any(axis=1)
        pick = np.argmax(ok, axis=1)
        velocities[open_[found]] = projections[found, pick[found]]
        open_ = open_[~found]
    infeasible = np.zeros(len(preferred), bool)
    if len(open_):
        r = rows[open_]
        crossings = _crossings(r, preferred[open_])
        distance = ((crossings - preferred[open_, None, :]) ** 2).sum(axis=2)
        feasible = _violation(crossings, r).max(axis=2) <= FEASIBILITY_TOLERANCE
        distance = np.where(feasible, distance, np.inf)
        best = np.argmin(distance, axis=1)
        found = feasible.any(axis=1)
        velocities[open_[found]] = crossings[found, best[found]]
        stuck = open_[~found]
        infeasible[stuck] = True
        if len(stuck):
            velocities[stuck] = least_violating(soft[stuck], hard[stuck])
    return velocities, infeasible


def _violation(points: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """(N, C, L): ``n_l · points_c - b_l`` for (N, C, 2) points and (N, L, 3) rows."""
    return (points[:, :, 0:1] * rows[:, None, :, 0] + points[:, :, 1:2] * rows[:, None, :, 1]
            - rows[:, None, :, 2])


def _crossings(rows: np.ndarray, preferred: np.ndarray) -> np.ndarray:
    """(N, L (L - 1) / 2, 2): where each pair of rows' lines cross (parallel: `preferred`)."""
    normals, offsets = rows[:, :, :2], rows[:, :, 2]
    i, j = np.triu_indices(rows.shape[1], k=1)
    a, b = normals[:, i], normals[:, j]  # (N, P, 2)
    det = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    parallel = np.abs(det) < 1e-12
    det = np.where(parallel, 1.0, det)
    oa, ob = offsets[:, i], offsets[:, j]
    crossings = np.stack([(oa * b[..., 1] - ob * a[..., 1]) / det,
                          (a[..., 0] * ob - b[..., 0] * oa) / det], axis=-1)
    # parallel (or unused) pairs have no single crossing: stand in the preferred velocity
    return np.where(parallel[..., None], preferred[:, None, :], crossings)


def least_violating(soft: np.ndarray, hard: np.ndarray) -> np.ndarray:
    """(M, 2): per robot, the v within its hard rows minimizing ``max_k (n_k · v - b_k)``.

    The linear program in (v, t): ``n_k · v - t <= b_k`` (soft), ``n_h · v <= b_h`` (hard),
    minimize t; solved at its vertices (triples of active rows, module docstring). Unused
    (zero) soft rows take part as ``-t <= 0``, so with them t never drops below 0, which is
    the feasible answer anyway.
    """
    m, k = soft.shape[:2]
    # rows of the (v, t) program: (nx, ny, nt, b)
    rows = np.concatenate([
        np.concatenate([soft[:, :, :2], -np.ones((m, k, 1)), soft[:, :, 2:]], axis=2),
        np.concatenate([hard[:, :, :2], np.zeros((m, hard.shape[1], 1)), hard[:, :, 2:]],
                       axis=2)], axis=1)
    triples = np.array(list(itertools.combinations(range(rows.shape[1]), 3)))
    r0, r1, r2 = (rows[:, triples[:, k], :3] for k in range(3))  # (M, T, 3) each
    o0, o1, o2 = (rows[:, triples[:, k], 3:] for k in range(3))
    # Cramer's rule: the inverse's columns are the rows' cross products over the determinant
    c12, c20, c01 = _cross(r1, r2), _cross(r2, r0), _cross(r0, r1)
    det = (r0 * c12).sum(-1)
    singular = np.abs(det) < 1e-12
    points = (o0 * c12 + o1 * c20 + o2 * c01) / np.where(singular, 1.0, det)[..., None]
    slack = (points[:, :, None, 0] * rows[:, None, :, 0] + points[:, :, None, 1]
             * rows[:, None, :, 1] + points[:, :, None, 2] * rows[:, None, :, 2]
             - rows[:, None, :, 3])
    scale = 1.0 + np.abs(rows[:, None, :, 3])
    valid = ~singular & (slack <= FEASIBILITY_TOLERANCE * scale).all(axis=2)
    objective = np.where(valid, points[..., 2], np.inf)
    best = np.argmin(objective, axis=1)
    found = np.isfinite(objective[np.arange(m), best])
    velocities = points[np.arange(m), best, :2]
    if not found.all():  # not expected (the hard box has vertices): its centre, never NaN
        velocities[~found] = _hard_centre(hard[~found])
    return velocities


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise cross products of (..., 3) arrays (np.cross's checks cost more than this)."""
    return np.stack([a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1],
                     a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2],
                     a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]], axis=-1)


def _hard_centre(hard: np.ndarray) -> np.ndarray:
    """The centre of a box given as 4 hard rows +x, -x, +y, -y (`mapf_env.orca.dynamics`)."""
    return np.stack([(hard[:, 0, 2] - hard[:, 1, 2]) / 2.0,
                     (hard[:, 2, 2] - hard[:, 3, 2]) / 2.0], axis=1)
