"""Vectorized LIDAR: ray distances for every robot and every ray in one pass of numpy calls.

Each robot casts ``R`` rays from its centre in fixed world-frame directions (robots do not
rotate). A ray reads the distance to the first surface it meets, capped at ``max_range``:

- walls: the inner faces x = +-half_size, y = +-half_size, solved per axis analytically;
- other robots: discs of radius ``agent_radius``; candidates come from the grid neighbour
  search of `mapf_env.neighbors`, so this part costs O(pairs * R), not O(N^2 * R);
- disc obstacles (cx, cy, radius) and axis-aligned box obstacles (x_min, y_min, x_max, y_max):
  every robot is tested against every obstacle with one cheap dense range test, O(N * (M + K)),
  and only the (obstacle, robot) pairs within LIDAR range are cast, O(pairs * R). Worlds hold
  a few tens of obstacles at most, for which this dense test beats any spatial index.

A ray that starts inside an object (a robot overlapping another, a robot inside an obstacle)
reads 0 for that object. Tangent rays count as hits. Rays parallel to an axis are handled
without divisions by zero, so no warning is raised and no NaN is produced.

There are no Python loops over robots, rays, pairs or obstacles: the cost for the small worlds
the environment trains with is a fixed number of numpy calls.
"""

from __future__ import annotations

import functools

import numpy as np

from mapf_env.neighbors import self_pairs

# Direction components this close to zero are snapped to exactly zero (e.g. cos(pi/2)).
_SNAP = 1e-12
# Stand-in for 1/0 along a ray parallel to an axis (walls, box slabs): large enough to act as
# infinity in any world below 1e100 units, small enough that 1e100 * _HUGE stays finite, and,
# unlike inf, 0 * _HUGE is 0, not NaN.
_HUGE = 1e200


def ray_directions(n_rays: int) -> np.ndarray:
    """Unit vectors of the ``n_rays`` rays, shape (n_rays, 2), float64.

    Ray k points at angle 2*pi*k/n_rays in the world frame: ray 0 along +x, then
    counter-clockwise. Components within 1e-12 of zero are set to exactly 0, so axis-aligned
    rays are exactly parallel to walls and box faces.
    """
    if n_rays < 0:
        raise ValueError(f"n_rays must be >= 0, got {n_rays}")
    angles = np.arange(n_rays) * (2.0 * np.pi / max(n_rays, 1))
    dirs = np.stack([np.cos(angles), np.sin(angles)], axis=1)
    dirs[np.abs(dirs) < _SNAP] = 0.0
    return dirs


def _disc_hits(b: np.ndarray, cc: np.ndarray, max_range: float) -> np.ndarray:
    """Ray-disc distances from the two coefficients of the ray-disc quadratic, shape b.shape.

    With the ray p + t*u (|u| = 1) and a disc (c, r), w = c - p, the surface points satisfy
    t^2 - 2*b*t + cc = 0 with ``b`` = u.w (..., R) and ``cc`` = |w|^2 - r^2 (broadcast against
    b). An origin inside or on the disc (cc <= 0) reads 0; otherwise the near root
    b - sqrt(b^2 - cc) is the hit when the discriminant is >= 0 (tangent rays hit) and b > 0
    (the disc is ahead); misses read ``max_range``.
    """
    disc = b * b - cc
    t = b - np.sqrt(np.maximum(disc, 0.0))
    # Outside the disc, b = 0 implies disc < 0, so this is "disc >= 0 and b > 0".
    t = np.where(np.minimum(disc, b) >= 0.0, t, max_range)
    return np.where(cc <= 0.0, 0.0, t)


def _wall_hits(positions: np.ndarray, directions: np.ndarray, half_size: float) -> np.ndarray:
    """(N, R) distances to the square's inner faces; 0 for a robot outside the square.

    Along axis k a ray with component u_k != 0 reaches the face on its side after
    (half_size - sign(u_k) * p_k) / |u_k|; a ray with u_k = 0 never does (the stand-in
    reciprocal _HUGE makes that distance huge, and half_size > 0 keeps it positive). Outside
    the square is solid, so a robot whose centre has left it reads 0 on every ray.
    """
    rates, reaches = _wall_coefficients(directions.tobytes(), float(half_size).hex())
    n_rays = len(directions)
    # Both axes' products p_k * rate_k in one (N, 2R) matmul (x in the first R columns): one
    # numpy call instead of two broadcasts. In an x column the y term is p_y * 0, a zero, so
    # the sum is exactly p_x * rate_x, with or without fused multiply-adds; only the sign of a
    # zero product may change, which reach - 0 = reach erases (reach > 0). So every column is
    # bit for bit reach_k - p_k * rate_k.
    t = reaches - positions @ rates
    t = np.minimum(t[:, :n_rays], t[:, n_rays:])
    magnitude = np.abs(positions)
    if magnitude.max() > half_size:  # rare: checked globally first, per robot only if needed
        t[magnitude.max(axis=1) > half_size] = 0.0
    return t


@functools.lru_cache(maxsize=64)
def _wall_coefficients(direction_bytes: bytes, half_size_hex: str
                       ) -> tuple[np.ndarray, np.ndarray]:
    """The per-ray terms of `_wall_hits`, read-only: rates (2, 2R) and reaches (2R,).

    With inv_k = 1 / |u_k|: rates holds sign(u_x) * inv_x in row 0 of the first R columns and
    sign(u_y) * inv_y in row 1 of the last R (zeros elsewhere); reaches holds half_size * inv_x,
    then half_size * inv_y. They depend only on the rays and the square, which the environment
    keeps for a whole episode, so they are computed once and cached; the key is the rays'
    float64 bytes and ``half_size.hex()`` (exact, unlike a rounded decimal).
    """
    directions = np.frombuffer(direction_bytes, dtype=np.float64).reshape(-1, 2)
    n_rays = len(directions)
    inv = 1.0 / np.maximum(np.abs(directions), 1.0 / _HUGE)  # (R, 2)
    rate = np.sign(directions) * inv
    rates = np.zeros((2, 2 * n_rays))
    rates[0, :n_rays] = rate[:, 0]
    rates[1, n_rays:] = rate[:, 1]
    reaches = (float.fromhex(half_size_hex) * inv).T.ravel()  # x for every ray, then y
    rates.flags.writeable = False
    reaches.flags.writeable = False
    return rates, reaches


def _cast_disc_obstacles(out: np.ndarray, positions: np.ndarray, dirs_t: np.ndarray,
                         discs: np.ndarray, max_range: float) -> None:
    """Lower ``out`` (N, R) to the distances to the (M, 3) disc obstacles.

    Only (obstacle, robot) pairs whose centres are closer than radius + max_range can be seen;
    they are found with one dense (M, N) test, cheap for the tens of obstacles a world holds,
    and only those pairs are cast, so the (pairs, R) work does not grow with M * N.
    """
    dx = discs[:, :1] - positions[:, 0]  # (M, N)
    dy = discs[:, 1:2] - positions[:, 1]
    dist_sq = dx * dx + dy * dy
    radius = discs[:, 2:]
    m, n = np.nonzero(dist_sq < (radius + max_range) ** 2)
    if len(m):
        offsets = np.stack([dx[m, n], dy[m, n]], axis=1)  # (P, 2) centre minus robot
        cc = dist_sq[m, n] - radius[m, 0] ** 2
        np.minimum.at(out, n, _disc_hits(offsets @ dirs_t, cc[:, None], max_range))


def _cast_box_obstacles(out: np.ndarray, positions: np.ndarray, directions: np.ndarray,
                        boxes: np.ndarray, max_range: float) -> None:
    """Lower ``out`` (N, R) to the distances to the (K, 4) axis-aligned boxes (slab method).

    Candidates are the (box, robot) pairs whose robot lies in the box grown by max_range on
    every side (one dense (K, N) test); only they are cast. Along axis k the ray is inside the
    slab lo_k <= p_k + t*u_k <= hi_k for t between (lo_k - p_k)/u_k and (hi_k - p_k)/u_k; the
    box is hit where the two axes' intervals overlap at some t >= 0, first at max(t_near, 0),
    which is 0 for an origin inside the (closed) box. A zero u_k uses the reciprocal _HUGE:
    inside the slab that gives a (-huge, +huge) interval, outside it one at +-huge that misses,
    on its boundary one that starts at 0.
    """
    px, py = positions[:, 0], positions[:, 1]
    near_box = ((px > boxes[:, :1] - max_range) & (px < boxes[:, 2:3] + max_range)
                & (py > boxes[:, 1:2] - max_range) & (py < boxes[:, 3:] + max_range))
    k, n = np.nonzero(near_box)  # (K, N) mask -> P candidate pairs
    if not len(k):
        return
    inv = 1.0 / np.where(directions == 0.0, 1.0 / _HUGE, directions)  # (R, 2)
    to_lo = boxes[k, :2] - positions[n]  # (P, 2)
    to_hi = boxes[k, 2:] - positions[n]
    x_lo, x_hi = to_lo[:, :1] * inv[:, 0], to_hi[:, :1] * inv[:, 0]  # (P, R)
    y_lo, y_hi = to_lo[:, 1:] * inv[:, 1], to_hi[:, 1:] * inv[:, 1]
    near = np.maximum(np.minimum(x_lo, x_hi), np.minimum(y_lo, y_hi))
    far = np.minimum(np.maximum(x_lo, x_hi), np.maximum(y_lo, y_hi))
    t = np.where((near <= far) & (far >= 0.0), np.maximum(near, 0.0), max_range)
    np.minimum.at(out, n, t)


def cast_lidar(positions: np.ndarray, agent_radius: float, directions: np.ndarray,
               max_range: float, *, half_size: float | None, disc_obstacles: np.ndarray,
               box_obstacles: np.ndarray,
               pairs: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
    """LIDAR distances from every robot centre along every ray, shape (N, R), float64.

    Args:
        positions: (N, 2) robot centres.
        agent_radius: radius of every robot; other robots are discs of this radius.
        directions: (R, 2) unit ray directions, e.g. from `ray_directions`.
        max_range: cap on every reading; a ray that hits nothing reads exactly this.
        half_size: walls are the lines x = +-half_size and y = +-half_size, robots inside;
            None means no walls.
        disc_obstacles: (M, 3) rows (cx, cy, radius); M may be 0.
        box_obstacles: (K, 4) rows (x_min, y_min, x_max, y_max); K may be 0.
        pairs: optional candidate robot pairs (i, j), robot i seeing robot j, that include
            every pair whose centres are closer than max_range + agent_radius; farther pairs
            and pairs with i == j are allowed and ignored. Any order. Default: computed with
            `mapf_env.neighbors.self_pairs`.

    Returns:
        (N, R) distances to the first surface hit, in [0, max_range]. A robot never sees
        itself; a ray starting inside another robot or an obstacle reads 0.
    """
    positions = np.asarray(positions, dtype=np.float64).reshape(-1, 2)
    directions = np.asarray(directions, dtype=np.float64).reshape(-1, 2)
    n_agents, n_rays = len(positions), len(directions)
    max_range = float(max_range)
    if n_agents == 0 or n_rays == 0 or half_size is None:
        out = np.full((n_agents, n_rays), max_range)
        if out.size == 0:
            return out
    else:
        out = _wall_hits(positions, directions, float(half_size))
        np.minimum(out, max_range, out=out)
    dirs_t = directions.T

    discs = np.asarray(disc_obstacles, dtype=np.float64).reshape(-1, 3)
    if len(discs):
        _cast_disc_obstacles(out, positions, dirs_t, discs, max_range)
    boxes = np.asarray(box_obstacles, dtype=np.float64).reshape(-1, 4)
    if len(boxes):
        _cast_box_obstacles(out, positions, directions, boxes, max_range)

    if pairs is None:
        i, j = self_pairs(positions, max_range + agent_radius)
    else:
        i = np.asarray(pairs[0], dtype=np.int64)
        j = np.asarray(pairs[1], dtype=np.int64)
    if len(i):  # often no robot is near another: then nothing below runs
        r_sq = float(agent_radius) ** 2
        if pairs is not None:
            # A robot never sees itself: an infinite cc makes every ray of a self pair miss.
            r_sq = np.where(i == j, -np.inf, r_sq)
        offsets = positions[j] - positions[i]  # (P, 2)
        squares = offsets * offsets  # |offset|^2 as x^2 + y^2: cheaper than np.einsum here
        cc = squares[:, 0] + squares[:, 1] - r_sq
        np.minimum.at(out, i, _disc_hits(offsets @ dirs_t, cc[:, None], max_range))
    return out
