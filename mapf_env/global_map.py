"""The global map: an S×S×3 uint8 image of the whole world, the world model's input.

It is drawn at every step, so it is built for speed: everything static (goals, walls,
obstacles; a scenario's obstacles change per episode, `GlobalMapRenderer.set_obstacles`) is
drawn once per episode into a cached layer, and each step only rasterizes the
robots with one vectorized numpy pass and copies the cached layer underneath.

Channel encoding
----------------

=========  =====  ==========================
channel    name   content
=========  =====  ==========================
0          R      robots
1          G      goals
2          B      walls and obstacles
=========  =====  ==========================

Each value is the shape's anti-aliased coverage of the pixel × 255, rounded. Where shapes on
the same channel overlap the maximum is kept (never the sum, so uint8 cannot wrap around).

Coordinates
-----------
World x points right and y points up; the world is the square [-half_size, half_size]^2.
With S = resolution, a world point maps to continuous pixel coordinates

    col = (x + half_size) / (2 half_size) * S,    row = (half_size - y) / (2 half_size) * S,

and pixel (row, col) covers [col, col + 1) × [row, row + 1), so its centre is at
(row + 0.5, col + 0.5). Physics stays in world units; pixels exist only in rendering.

Discs and anti-aliasing
-----------------------
A disc of radius r px covers a pixel by clip(r + 0.5 - d, 0, 1), d being the distance from the
pixel centre to the disc centre: a one-pixel linear ramp centred on the rim, whose total
coverage is close to the true area π r². Robots and goals are drawn with radius
max(radius in px, min_radius_px) so that none vanishes between pixels; min_radius_px ≥ 0.75 (the
config's lower bound, with a margin over the exact threshold √2/2 + 0.002 ≈ 0.71) guarantees
that the pixel nearest to each centre, at most √2/2 px away, reaches at least 128.

Why numpy and not OpenCV: cv2.circle costs about 2 µs per anti-aliased disc, too slow for
100-1000 robots every step, so robots and goals use a vectorized stencil rasterizer (a K×K
pixel stencil per disc, merged with ``np.maximum.at``, no Python loop over discs). Obstacles
and walls are static and drawn once per layout; they use the same coverage rule in numpy
rather than cv2.circle / cv2.rectangle with LINE_AA, because those were measured to draw
shapes about 0.5-0.75 px too large on every side (a radius-3 px disc covered the area of a
radius-3.57 px one), an error as large as a robot at S=64.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["GlobalMapRenderer"]

_ROBOTS, _GOALS, _OBSTACLES = 0, 1, 2


class _DiscStencil:
    """Rasterizes many discs of one radius into a single channel in one vectorized pass.

    The canvas has a one-pixel border on every side: stencil pixels outside the image are
    clipped onto that border, which is then cut away, so discs partly (or wholly) outside the
    image need no masking.
    """

    def __init__(self, resolution: int, radius_px: float) -> None:
        self.resolution = resolution
        self.reach = radius_px + 0.5  # coverage is zero at this distance and beyond
        k = math.ceil(2.0 * self.reach) + 1  # enough pixels to hold every covered one
        self._offsets = np.arange(k, dtype=np.float64)
        self._width = resolution + 2
        # value = 255 * clip(reach - d, 0, 1) + 0.5, truncated: rounding folded into one clip.
        self._top = 255.0 * self.reach + 0.5

    def rasterize(self, pixels: np.ndarray) -> np.ndarray:
        """An (S, S) uint8 view of discs centred at pixel coordinates (N, 2) as (col, row)."""
        s, w = self.resolution, self._width
        canvas = np.zeros(w * w, np.uint8)
        if pixels.size:
            start = np.floor(pixels - self.reach)  # (N, 2) first stencil column and row
            # Per-axis squared offsets of the stencil's pixel centres from the disc centre, × 255².
            d2 = np.square((start + 0.5 - pixels)[:, :, None] + self._offsets) * 65025.0
            dist = np.sqrt(d2[:, 1, :, None] + d2[:, 0, None, :])  # (N, K, K), 255 × distance
            # In-place ufunc pairs rather than np.clip, whose Python wrapper costs more here.
            value = np.subtract(self._top, dist, out=dist)
            np.minimum(np.maximum(value, 0.5, out=value), 255.5, out=value)
            # Stencil pixels outside the image land on the canvas border, cut away below.
            at = start[:, :, None] + self._offsets
            at = np.minimum(np.maximum(at, -1.0, out=at), s, out=at).astype(np.intp)
            index = (at[:, 1, :, None] * w + (w + 1)) + at[:, 0, None, :]
            np.maximum.at(canvas, index.ravel(), value.astype(np.uint8).ravel())
        return canvas.reshape(w, w)[1:-1, 1:-1]


class GlobalMapRenderer:
    """Draws the S×S×3 global map; see the module docstring for channels and coordinates.

    Args:
        resolution: S, the side of the map in pixels.
        half_size: the world is [-half_size, half_size]^2.
        agent_radius: robot radius in world units.
        goal_radius: goal radius in world units.
        min_radius_px: robots and goals are drawn at least this large, in pixels.
        walls: draw the world's boundary as a 1-px border on channel 2.
        disc_obstacles: (M, 3) rows (cx, cy, r) in world units; M may be 0.
        box_obstacles: (K, 4) rows (x_min, y_min, x_max, y_max) in world units; K may be 0.
    """

    def __init__(self, *, resolution: int, half_size: float, agent_radius: float,
                 goal_radius: float, min_radius_px: float, walls: bool,
                 disc_obstacles: np.ndarray, box_obstacles: np.ndarray) -> None:
        if resolution < 1:
            raise ValueError(f"resolution must be >= 1, got {resolution}")
        if half_size <= 0:
            raise ValueError(f"half_size must be > 0, got {half_size}")
        self.resolution = int(resolution)
        self.half_size = float(half_size)
        self._scale = self.resolution / (2.0 * self.half_size)  # pixels per world unit
        self._to_px_scale = np.array([self._scale, -self._scale])
        self._to_px_shift = np.full(2, 0.5 * self.resolution)
        self._robots = _DiscStencil(self.resolution,
                                    max(agent_radius * self._scale, min_radius_px))
        self._goals = _DiscStencil(self.resolution,
                                   max(goal_radius * self._scale, min_radius_px))
        self._walls = walls
        self.set_obstacles(disc_obstacles, box_obstacles)

    @property
    def static_layer(self) -> np.ndarray:
        """The cached (S, S, 3) layer of goals, walls and obstacles (read-only)."""
        return self._static

    def to_pixels(self, points: np.ndarray) -> np.ndarray:
        """Continuous pixel coordinates (..., 2) as (col, row) of world points (..., 2)."""
        return np.asarray(points, np.float64) * self._to_px_scale + self._to_px_shift

    def set_obstacles(self, disc_obstacles: np.ndarray, box_obstacles: np.ndarray) -> None:
        """Redraw channel 2 for new obstacles (a scenario's per-episode layout); clears goals.

        Arguments as in the constructor; call `set_goals` afterwards.
        """
        self._obstacles = self._draw_obstacles(
            self._walls,
            np.asarray(disc_obstacles, np.float64).reshape(-1, 3),
            np.asarray(box_obstacles, np.float64).reshape(-1, 4),
        )
        self._static = np.zeros((self.resolution, self.resolution, 3), np.uint8)
        self._static[..., _OBSTACLES] = self._obstacles
        self._static.flags.writeable = False

    def set_goals(self, goals: np.ndarray) -> None:
        """Draw the static layer once per episode: goals (N,2) + walls + obstacles, cached."""
        static = np.zeros((self.resolution, self.resolution, 3), np.uint8)
        static[..., _GOALS] = self._goals.rasterize(self.to_pixels(_as_points(goals)))
        static[..., _OBSTACLES] = self._obstacles
        static.flags.writeable = False
        self._static = static

    def draw(self, positions: np.ndarray) -> np.ndarray:
        """A new (S,S,3) uint8 array: the cached static layer plus the robots at positions (N,2).

        Positions must be finite; robots partly or wholly outside the world are clipped.
        """
        out = self._static.copy()
        out[..., _ROBOTS] = self._robots.rasterize(self.to_pixels(_as_points(positions)))
        return out

    def _draw_obstacles(self, walls: bool, discs: np.ndarray, boxes: np.ndarray) -> np.ndarray:
        """The (S, S) uint8 channel of walls and obstacles, drawn once."""
        s = self.resolution
        layer = np.zeros((s, s), np.float64)
        centres = np.arange(s) + 0.5
        for cx, cy, r in discs:
            col, row = self.to_pixels(np.array([cx, cy]))
            dist = np.hypot(centres[None, :] - col, centres[:, None] - row)
            np.maximum(layer, np.clip(r * self._scale + 0.5 - dist, 0.0, 1.0), out=layer)
        edges = np.arange(s, dtype=np.float64)
        for x_min, y_min, x_max, y_max in boxes:
            corners = np.array([[x_min, y_max], [x_max, y_min]])
            (c_lo, r_lo), (c_hi, r_hi) = self.to_pixels(corners)
            # Exact area coverage: the overlap of each pixel's extent with the box, per axis.
            cover_c = np.clip(np.minimum(edges + 1, c_hi) - np.maximum(edges, c_lo), 0.0, 1.0)
            cover_r = np.clip(np.minimum(edges + 1, r_hi) - np.maximum(edges, r_lo), 0.0, 1.0)
            np.maximum(layer, cover_r[:, None] * cover_c[None, :], out=layer)
        channel = np.rint(layer * 255.0).astype(np.uint8)
        if walls:
            channel[[0, -1], :] = 255
            channel[:, [0, -1]] = 255
        return channel


def _as_points(points: np.ndarray) -> np.ndarray:
    """Points as a float64 (N, 2) array, without a copy when they already are one."""
    points = np.asarray(points, np.float64)
    if points.ndim != 2 or points.shape[1] != 2:
        raise ValueError(f"expected points of shape (N, 2), got {points.shape}")
    return points
