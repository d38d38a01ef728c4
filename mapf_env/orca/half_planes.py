"""ORCA's half-planes: one per neighbour (reciprocal) and one per nearby obstacle (static).

Rows have the form ``(nx, ny, b)``: the next velocity v must satisfy ``n · v <= b``
(`mapf_env.orca.program`). All functions work on whole (N, K) batches of robot-neighbour pairs.

**Neighbours** (van den Berg et al. 2011, the construction of RVO2's ``computeNewVelocity``):
with the neighbour at relative position p, relative velocity w = v_self - v_other, combined
radius R and time horizon τ, the velocity obstacle is the cone of relative velocities that
meet within τ, truncated by the disc of radius R / τ around p / τ. u is the smallest change
of the relative velocity that leaves it; the robot takes ``responsibility`` (RVO2: half) of
it, so its half-plane passes through ``v_self + responsibility * u`` with normal u / |u|.
Robots that already overlap (|p| < R) use the one-step cut-off (τ replaced by the step dt),
which pushes them apart within the next step.

**Obstacles** (walls, discs, boxes): static and not reciprocal. The constraint keeps the
robot on its side of the obstacle's tangent line at the nearest surface point q: with
distance D = |x - q| and unit normal m = (x - q) / D pointing away from the obstacle, the
robot may close in on it at most at ``(D - R) / τ_obstacle``, so it reaches the inflated
radius R no sooner than τ_obstacle; within R it must move out at ``(R - D) / dt``. For a wall
this is exact; for a convex obstacle the tangent line is the conservative half of its velocity
obstacle (RVO2 builds polygon obstacles' cones instead; every obstacle here is a wall, a disc
or a box, so the tangent line is the tighter one near the surface, where it matters).
"""

from __future__ import annotations

import numpy as np


def reciprocal_rows(relative_positions: np.ndarray, relative_velocities: np.ndarray,
                    velocities: np.ndarray, combined_radius: float, time_horizon: float,
                    dt: float, responsibility: float) -> np.ndarray:
    """(N, K, 3) ORCA rows of N robots against K neighbours each (module docstring).

    Args:
        relative_positions: (N, K, 2) neighbour centre minus own centre.
        relative_velocities: (N, K, 2) own velocity minus the neighbour's.
        velocities: (N, 2) own velocities.
        combined_radius: R, the sum of both radii plus the safety margin.
        time_horizon: τ in seconds (> 0).
        dt: the env step, the horizon of the overlap cut-off.
        responsibility: the share of the avoidance this robot takes (0.5 reciprocal).
    """
    p = np.asarray(relative_positions, np.float64)
    w_rel = np.asarray(relative_velocities, np.float64)
    r = combined_radius
    dist_sq = (p * p).sum(-1)
    overlapping = dist_sq <= r * r
    inv_tau = np.where(overlapping, 1.0 / dt, 1.0 / time_horizon)[..., None]
    w = w_rel - inv_tau * p  # from the cut-off circle's centre to the relative velocity
    w_len_sq = (w * w).sum(-1)
    dot = (w * p).sum(-1)
    # the cut-off circle is the nearest boundary (always so when overlapping)
    on_circle = overlapping | ((dot < 0.0) & (dot * dot > r * r * w_len_sq))
    w_len = np.sqrt(np.maximum(w_len_sq, 1e-300))
    unit_w = w / w_len[..., None]
    u_circle = (r * inv_tau[..., 0] - w_len)[..., None] * unit_w
    circle_dir = np.stack([unit_w[..., 1], -unit_w[..., 0]], -1)
    # otherwise a leg of the cone: the relative velocity projected onto it
    leg = np.sqrt(np.maximum(dist_sq - r * r, 0.0))
    left = (p[..., 0] * w[..., 1] - p[..., 1] * w[..., 0]) > 0.0
    safe_sq = np.maximum(dist_sq, 1e-300)[..., None]
    left_dir = np.stack([p[..., 0] * leg - p[..., 1] * r,
                         p[..., 0] * r + p[..., 1] * leg], -1) / safe_sq
    right_dir = -np.stack([p[..., 0] * leg + p[..., 1] * r,
                           -p[..., 0] * r + p[..., 1] * leg], -1) / safe_sq
    leg_dir = np.where(left[..., None], left_dir, right_dir)
    u_leg = (w_rel * leg_dir).sum(-1)[..., None] * leg_dir - w_rel
    u = np.where(on_circle[..., None], u_circle, u_leg)
    direction = np.where(on_circle[..., None], circle_dir, leg_dir)
    # RVO2's line (point, direction) admits the velocities on its left: n = (d_y, -d_x)
    normal = np.stack([direction[..., 1], -direction[..., 0]], -1)
    point = np.asarray(velocities, np.float64)[:, None, :] + responsibility * u
    return np.concatenate([normal, (normal * point).sum(-1, keepdims=True)], axis=-1)


def static_rows(offsets: np.ndarray, radius: float, time_horizon: float, dt: float
                ) -> np.ndarray:
    """(N, M, 3) rows keeping N robots clear of M nearest surface points each.

    Args:
        offsets: (N, M, 2) own centre minus the nearest surface point q of each obstacle
            (NaN rows: no obstacle in that slot; they become unused zero rows).
        radius: R, the robot's radius plus the margin.
        time_horizon: τ_obstacle in seconds (> 0).
        dt: the env step (the push-out horizon within R).
    """
    offsets = np.asarray(offsets, np.float64)
    unused = np.isnan(offsets).any(-1)
    offsets = np.where(unused[..., None], 1.0, offsets)
    distance = np.sqrt((offsets * offsets).sum(-1))
    away = offsets / np.maximum(distance, 1e-12)[..., None]
    gap = distance - radius
    limit = np.where(gap > 0.0, gap / time_horizon, gap / dt)
    rows = np.concatenate([-away, limit[..., None]], axis=-1)  # -m · v <= limit
    rows[unused] = 0.0
    return rows


def nearest_surface_offsets(positions: np.ndarray, *, half_size: float, walls: bool,
                            discs: np.ndarray, boxes: np.ndarray, reach: float,
                            slots: int) -> np.ndarray:
    """(N, slots, 2) own centre minus the nearest point of the `slots` nearest obstacles.

    Obstacles are the four walls (with `walls`), the discs (cx, cy, r) and the boxes
    (x0, y0, x1, y1); only those whose surface is closer than `reach` count, nearest first;
    free slots are NaN. A dense (N, 4 + M + K) computation: layouts hold a few tens of
    obstacles.
    """
    x = np.asarray(positions, np.float64)
    parts = []
    if walls:
        h = half_size
        wall_points = np.stack([
            np.stack([np.full(len(x), h), x[:, 1]], -1),
            np.stack([np.full(len(x), -h), x[:, 1]], -1),
            np.stack([x[:, 0], np.full(len(x), h)], -1),
            np.stack([x[:, 0], np.full(len(x), -h)], -1)], axis=1)
        parts.append(x[:, None, :] - wall_points)
    discs = np.asarray(discs, np.float64).reshape(-1, 3)
    if len(discs):
        towards = x[:, None, :] - discs[None, :, :2]
        length = np.sqrt((towards ** 2).sum(-1, keepdims=True))
        scale = np.maximum(length - discs[None, :, 2:], 0.0) / np.maximum(length, 1e-12)
        parts.append(towards * scale)
    boxes = np.asarray(boxes, np.float64).reshape(-1, 4)
    if len(boxes):
        nearest = np.clip(x[:, None, :], boxes[None, :, :2], boxes[None, :, 2:])
        parts.append(x[:, None, :] - nearest)
    out = np.full((len(x), slots, 2), np.nan)
    if not parts:
        return out
    offsets = np.concatenate(parts, axis=1)
    distance = np.sqrt((offsets ** 2).sum(-1))
    order = np.argsort(distance, axis=1, kind="stable")[:, :slots]
    chosen = np.take_along_axis(offsets, order[..., None], axis=1)
    close = np.take_along_axis(distance, order, axis=1) < reach
    out[:, :chosen.shape[1]] = np.where(close[..., None], chosen, np.nan)
    return out
