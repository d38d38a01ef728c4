"""RGB frames of the world for people: videos, notebooks, ``render()``.

Unlike the global map (``mapf_env.global_map``), which is the world model's input and drawn
every step, these frames are only for looking at, so they favour legibility over speed and are
drawn with OpenCV (anti-aliased, sub-pixel precise through ``shift``). Lines of one kind go in
one ``cv2.polylines`` call; discs of differing colours need one call each.

What is drawn, back to front, on a white background:

- walls: a dark border (when ``walls``);
- obstacles: grey discs and boxes;
- a faint line from each robot to its goal;
- LIDAR rays: a light line from each robot's centre to the measured distance, with a dot at
  the hit when the distance is below ``lidar_range``;
- goals: rings in their agent's colour, drawn a little wider than a robot even when the goal
  is smaller, so that a robot sitting on its goal does not hide it;
- robots: filled discs (at least 2 px in radius), one colour per agent from a golden-ratio
  walk round the HSV hue wheel (neighbouring indices get very different hues), outlined in
  green when on their goal.

Coordinates follow ``mapf_env.global_map``: world x right, y up; continuous pixel
col = (x + half_size) / (2 half_size) * S, row = (half_size - y) / (2 half_size) * S, pixel
centres at +0.5. OpenCV puts pixel centres at integers, hence the -0.5 in ``_to_cv``.
"""

from __future__ import annotations

import numpy as np

from mapf_env.opencv import import_cv2

cv2 = import_cv2()  # a one-line error, not a traceback, when OpenCV is broken

__all__ = ["agent_colors", "draw_frame"]

_SHIFT = 4  # OpenCV fixed-point fraction bits: 1/16 px precision
_ONE = 1 << _SHIFT
_GOLDEN = 0.6180339887498949

_BACKGROUND = (255, 255, 255)
_WALL = (60, 60, 60)
_OBSTACLE = (150, 150, 150)
_GOAL_LINE = (215, 215, 215)
_RAY = (255, 190, 190)
_HIT = (230, 110, 110)
_ON_GOAL = (0, 170, 0)


def agent_colors(n: int) -> np.ndarray:
    """(n, 3) uint8 RGB colours, agent i's hue being i × golden ratio round the hue wheel."""
    hue = (np.arange(n) * _GOLDEN % 1.0) * 180.0  # OpenCV's 8-bit hue is 0..179
    hsv = np.empty((1, n, 3), np.uint8)
    hsv[0, :, 0] = np.minimum(np.rint(hue), 179)
    hsv[0, :, 1] = 200
    hsv[0, :, 2] = 215
    return cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)[0]


def draw_frame(*, resolution: int, half_size: float, positions: np.ndarray, goals: np.ndarray,
               agent_radius: float, goal_radius: float, lidar: np.ndarray | None,
               lidar_directions: np.ndarray, on_goal: np.ndarray, walls: bool,
               disc_obstacles: np.ndarray, box_obstacles: np.ndarray,
               lidar_range: float | None = None) -> np.ndarray:
    """(resolution, resolution, 3) uint8 RGB frame of the world; see the module docstring.

    Args:
        resolution: side of the frame in pixels.
        half_size: the world is [-half_size, half_size]^2.
        positions: (N, 2) robot centres, world units.
        goals: (N, 2) goal points, world units.
        agent_radius: robot radius, world units.
        goal_radius: goal radius, world units.
        lidar: (N, R) LIDAR distances from each robot's centre, world units, or None to draw
            no rays.
        lidar_directions: (R, 2) unit vector of each ray, world frame.
        on_goal: (N,) bool, robots to outline in green.
        walls: draw the boundary walls.
        disc_obstacles: (M, 3) rows (cx, cy, r), world units.
        box_obstacles: (K, 4) rows (x_min, y_min, x_max, y_max), world units.
        lidar_range: rays shorter than this end in a hit dot; None draws no hit dots.
    """
    s = int(resolution)
    scale = s / (2.0 * half_size)
    positions = np.asarray(positions, np.float64).reshape(-1, 2)
    goals = np.asarray(goals, np.float64).reshape(-1, 2)
    n = len(positions)
    if len(goals) != n:
        raise ValueError(f"{n} positions but {len(goals)} goals")
    on_goal = np.broadcast_to(np.asarray(on_goal, bool), (n,))
    thick = max(1, round(s / 256))

    img = np.full((s, s, 3), _BACKGROUND, np.uint8)
    if walls:
        border = max(2, round(s / 128))
        img[:border], img[-border:], img[:, :border], img[:, -border:] = (_WALL,) * 4
    _draw_obstacles(img, half_size, scale, disc_obstacles, box_obstacles)

    robot_px, goal_px = _to_cv(positions, half_size, scale), _to_cv(goals, half_size, scale)
    _polylines(img, np.stack([robot_px, goal_px], axis=1), _GOAL_LINE, 1)
    if lidar is not None:
        _draw_lidar(img, positions, np.asarray(lidar, np.float64), lidar_directions,
                    lidar_range, half_size, scale, thick)

    robot_r = max(round(agent_radius * scale * _ONE), 2 * _ONE)
    goal_r = max(round(goal_radius * scale * _ONE), robot_r + 2 * thick * _ONE)
    colors = [tuple(int(v) for v in c) for c in agent_colors(n)]
    for i in range(n):
        cv2.circle(img, tuple(goal_px[i]), goal_r, colors[i], thick, cv2.LINE_AA, _SHIFT)
    for i in range(n):
        cv2.circle(img, tuple(robot_px[i]), robot_r, colors[i], -1, cv2.LINE_AA, _SHIFT)
        if on_goal[i]:
            cv2.circle(img, tuple(robot_px[i]), robot_r + thick * _ONE, _ON_GOAL, thick,
                       cv2.LINE_AA, _SHIFT)
    return img


def _to_cv(points: np.ndarray, half_size: float, scale: float) -> np.ndarray:
    """OpenCV fixed-point pixel coordinates (..., 2) int32 (x, y) of world points (..., 2).

    Points far outside the frame are clamped to a few frame widths off it, keeping the
    fixed-point values well inside int32.
    """
    col = (points[..., 0] + half_size) * scale - 0.5
    row = (half_size - points[..., 1]) * scale - 0.5
    limit = 8.0 * half_size * scale
    xy = np.clip(np.stack([col, row], axis=-1), -limit, limit)
    return np.rint(xy * _ONE).astype(np.int32)


def _polylines(img: np.ndarray, lines: np.ndarray, color: tuple[int, int, int],
               thickness: int) -> None:
    """Draw (L, P, 2) fixed-point polylines in one OpenCV call."""
    if len(lines):
        cv2.polylines(img, list(lines), False, color, thickness, cv2.LINE_AA, _SHIFT)


def _draw_obstacles(img: np.ndarray, half_size: float, scale: float,
                    disc_obstacles: np.ndarray, box_obstacles: np.ndarray) -> None:
    """Grey filled disc and box obstacles."""
    discs = np.asarray(disc_obstacles, np.float64).reshape(-1, 3)
    for centre, r in zip(_to_cv(discs[:, :2], half_size, scale), discs[:, 2], strict=True):
        cv2.circle(img, tuple(centre), round(r * scale * _ONE), _OBSTACLE, -1, cv2.LINE_AA,
                   _SHIFT)
    boxes = np.asarray(box_obstacles, np.float64).reshape(-1, 4)
    if len(boxes):
        corners = boxes[:, [[0, 1], [2, 1], [2, 3], [0, 3]]]  # (K, 4, 2) x, y per corner
        # One fillPoly per box: given several, fillPoly leaves holes where they overlap
        # (scenario walls cross); contiguous, as fancy indexing leaves the corners strided.
        for polygon in np.ascontiguousarray(_to_cv(corners, half_size, scale)):
            cv2.fillPoly(img, [polygon], _OBSTACLE, cv2.LINE_AA, _SHIFT)


def _draw_lidar(img: np.ndarray, positions: np.ndarray, lidar: np.ndarray,
                directions: np.ndarray, lidar_range: float | None, half_size: float,
                scale: float, thick: int) -> None:
    """LIDAR rays from each robot's centre, with a dot at each hit shorter than the range."""
    directions = np.asarray(directions, np.float64).reshape(-1, 2)
    n, r = len(positions), len(directions)
    if lidar.shape != (n, r):
        raise ValueError(f"lidar has shape {lidar.shape}, expected (N, R) = ({n}, {r})")
    ends = positions[:, None, :] + lidar[:, :, None] * directions[None, :, :]  # (N, R, 2)
    starts = np.broadcast_to(positions[:, None, :], ends.shape)
    segments = _to_cv(np.stack([starts, ends], axis=2), half_size, scale).reshape(-1, 2, 2)
    _polylines(img, segments, _RAY, 1)
    if lidar_range is not None:
        dot = thick * _ONE + _ONE // 2
        for end in _to_cv(ends[lidar < lidar_range], half_size, scale):
            cv2.circle(img, tuple(end), dot, _HIT, -1, cv2.LINE_AA, _SHIFT)
