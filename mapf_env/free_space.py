"""Where a robot's centre can go in a layout, on a grid, and which parts of it are connected.

Generated scenario layouts (`mapf_env.scenarios`) must keep every goal reachable. This module
answers that for one robot among static walls and obstacles (other robots move, so they never
block a goal for good): it rasterizes the free space of a robot's centre on a square grid and
labels its 4-connected components with OpenCV (imported on first use, as ``import mapf_env``
stays light).

Grid: cells of side ``h`` (`cell_size`: the agent radius, coarsened so that the grid has at
most `MAX_CELLS` cells per side) tile the square [-half_size, half_size]^2; cell (row, col) has
its centre at ``(-half_size + (col + 0.5) h, half_size - (row + 0.5) h)`` (row 0 at the top,
like the global map). A cell is *free* when its centre is at least ``agent_radius + h / 2``
from every obstacle's surface and from the walls.

Why that inflation: two 4-adjacent free cell centres are ``h`` apart, and every point of the
segment between them is within ``h / 2`` of one of them, so at least ``agent_radius`` from
every obstacle: a robot can drive from one centre to the other. Cells connected on the grid
are therefore connected for a robot (sound); the converse may fail only in passages less
than ``2 agent_radius + 2 h`` wide, which the scenarios never build (their doors are wider),
so the check may reject a passable layout but never accepts an impassable one.
"""

from __future__ import annotations

import numpy as np

MAX_CELLS = 256
"""At most this many cells per side (coarser cells in large worlds keep a reset fast)."""


def cell_size(half_size: float, agent_radius: float) -> float:
    """The grid's cell side: `agent_radius`, or coarser when that needs > MAX_CELLS cells."""
    return max(agent_radius, 2.0 * half_size / MAX_CELLS)


class FreeSpace:
    """The free cells of one layout and their connected components.

    Args:
        half_size: the world is [-half_size, half_size]^2.
        agent_radius: robot radius, world units.
        walls: the square's edges are walls (cells near them are not free).
        disc_obstacles: (M, 3) rows (cx, cy, r).
        box_obstacles: (K, 4) rows (x_min, y_min, x_max, y_max).
    """

    def __init__(self, *, half_size: float, agent_radius: float, walls: bool,
                 disc_obstacles: np.ndarray, box_obstacles: np.ndarray) -> None:
        from mapf_env.opencv import import_cv2  # lazy: only generated layouts need OpenCV

        cv2 = import_cv2()

        self.half_size = float(half_size)
        self.cell = cell_size(half_size, agent_radius)
        self.cells = int(np.ceil(2.0 * half_size / self.cell - 1e-9))
        centres = -half_size + (np.arange(self.cells) + 0.5) * self.cell
        xs, ys = centres[None, :], centres[::-1, None]  # (1, G) columns, (G, 1) rows
        inflation = agent_radius + 0.5 * self.cell
        free = ~near_obstacles(xs, ys, disc_obstacles, box_obstacles, inflation)
        if walls:
            edge = half_size - np.maximum(np.abs(xs), np.abs(ys))
            free &= edge >= inflation
        self.free = free
        """(G, G) bool: cell centres a robot's centre may occupy (module docstring)."""
        count, labels = cv2.connectedComponents(free.astype(np.uint8), connectivity=4)
        self.labels = labels
        """(G, G) int32: 0 on blocked cells, 1..count-1 numbering the free components."""
        sizes = np.bincount(labels.ravel(), minlength=max(count, 2))
        sizes[0] = 0
        self.main = int(np.argmax(sizes)) if count > 1 else 0
        """Label of the largest free component (0 when nothing is free)."""

    def label_of(self, points: np.ndarray) -> np.ndarray:
        """The component label (0: blocked or outside the grid) of the cell holding each point."""
        points = np.asarray(points, np.float64).reshape(-1, 2)
        col = np.floor((points[:, 0] + self.half_size) / self.cell).astype(np.intp)
        row = np.floor((self.half_size - points[:, 1]) / self.cell).astype(np.intp)
        inside = (col >= 0) & (col < self.cells) & (row >= 0) & (row < self.cells)
        labels = np.zeros(len(points), np.int32)
        labels[inside] = self.labels[row[inside], col[inside]]
        return labels

    def in_main(self, points: np.ndarray) -> np.ndarray:
        """True where a point lies in a cell of the largest free component."""
        return (self.label_of(points) == self.main) & (self.main > 0)

    def connected(self, starts: np.ndarray, goals: np.ndarray) -> np.ndarray:
        """True where a robot can drive from ``starts[i]`` to ``goals[i]`` (both in free cells)."""
        a, b = self.label_of(starts), self.label_of(goals)
        return (a == b) & (a > 0)

    def area(self, region: np.ndarray, main_only: bool = True) -> float:
        """Area (world units²) of the free cells whose centres lie in the box `region`.

        `region` is (x_min, y_min, x_max, y_max). With `main_only` only cells of the largest
        component count: how much reachable room a spawn there has.
        """
        x0, y0, x1, y1 = np.asarray(region, np.float64)
        centres = -self.half_size + (np.arange(self.cells) + 0.5) * self.cell
        cols = (centres >= x0) & (centres <= x1)
        rows = (centres[::-1] >= y0) & (centres[::-1] <= y1)
        cells = (self.labels == self.main) & (self.main > 0) if main_only else self.free
        return float(np.count_nonzero(cells[np.ix_(rows, cols)])) * self.cell * self.cell


def near_obstacles(xs: np.ndarray, ys: np.ndarray, disc_obstacles: np.ndarray,
                   box_obstacles: np.ndarray, reach: float) -> np.ndarray:
    """True where a point (xs, ys broadcast) is closer than `reach` to an obstacle (or inside).

    Squared distances (no square roots: a reset's check).
    """
    shape = np.broadcast_shapes(np.shape(xs), np.shape(ys))
    near = np.zeros(shape, bool)
    discs = np.asarray(disc_obstacles, np.float64).reshape(-1, 3)
    if len(discs):  # (M, 1, ..., 1) columns against the points' shape
        cx, cy, r = (discs[:, k].reshape(-1, *([1] * len(shape))) for k in range(3))
        near |= ((xs - cx) ** 2 + (ys - cy) ** 2 < (r + reach) ** 2).any(axis=0)
    boxes = np.asarray(box_obstacles, np.float64).reshape(-1, 4)
    if len(boxes):
        x0, y0, x1, y1 = (boxes[:, k].reshape(-1, *([1] * len(shape))) for k in range(4))
        dx = np.maximum(np.maximum(x0 - xs, xs - x1), 0.0)
        dy = np.maximum(np.maximum(y0 - ys, ys - y1), 0.0)
        near |= (dx * dx + dy * dy < reach * reach).any(axis=0)
    return near
