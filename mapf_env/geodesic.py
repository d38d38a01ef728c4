"""Free-space shortest paths to the goals: distances and the next waypoint, on the grid.

The obstacle families (`mapf_env.scenarios`) put walls and obstacles between robots and their
goals, so the straight line is neither the distance a robot must drive nor the direction a
reactive controller should steer in. `GoalDistances` answers both for one layout and one goal
per robot, on the grid of `mapf_env.free_space` (cells of the agent radius; a cell is free when
a robot's centre fits there with half a cell to spare):

- the free cells form a graph with 8-connected moves (a diagonal move only where both cells
  beside it are free, so a path never cuts an obstacle's corner), edge lengths 1 and √2 cells;
- one Dijkstra search per goal (SciPy's ``csgraph.dijkstra``, C code; about 1 ms per goal on
  the 100 x 100 grid of the default world) gives every free cell's path length to that goal;
- `distance` reads a robot's path length from its cell (plus the straight distance from the
  point to its cell's centre), `waypoint` follows the steepest descent of the distance field
  a few hops from the robot's cell (two cells a hop), which is where ORCA's preferred
  velocity points in the obstacle families.

A robot's centre may sit closer to an obstacle than the free cells allow (free cells keep
half a cell more than a robot needs); such a point is mapped to the nearest free cell of its
5 x 5 neighbourhood. Where the goal's own cell is blocked it is mapped the same way.
"""

from __future__ import annotations

import numpy as np

from mapf_env.free_space import FreeSpace

_HOP = 2
"""Cells a waypoint hop may move along each axis (a 5 x 5 window)."""


class GoalDistances:
    """Path lengths on `free_space` from every free cell to each of the `goals` (rows).

    Args:
        free_space: the layout's `mapf_env.free_space.FreeSpace`.
        goals: (N, 2) goal positions, world units; row i is robot i's goal.
    """

    def __init__(self, free_space: FreeSpace, goals: np.ndarray) -> None:
        from scipy.sparse import csgraph  # lazy: only the obstacle families need it

        self.free_space = free_space
        self.goals = np.asarray(goals, np.float64).reshape(-1, 2)
        cells = free_space.cells
        goal_cells = self._free_cells(self.goals)
        fields = csgraph.dijkstra(_grid_graph(free_space.free), directed=False,
                                  indices=goal_cells[:, 0] * cells + goal_cells[:, 1])
        goal_offsets = np.linalg.norm(self.goals - self._centres(goal_cells), axis=1)
        self.fields = (fields.reshape(-1, cells, cells) * free_space.cell
                       + goal_offsets[:, None, None])
        """(N, G, G) path length (world units) from each cell's centre to goal i; inf where
        blocked or cut off."""

    def replace_goals(self, rows: np.ndarray, goals: np.ndarray) -> None:
        """Give robots `rows` (k,) the new `goals` (k, 2): one Dijkstra search each (respawn)."""
        fresh = GoalDistances(self.free_space, goals)
        self.goals[rows] = fresh.goals
        self.fields[rows] = fresh.fields

    def distance(self, points: np.ndarray) -> np.ndarray:
        """(N,) path length from ``points[i]`` to goal i (world units; inf if unreachable)."""
        points = np.asarray(points, np.float64).reshape(-1, 2)
        cells = self._free_cells(points)
        rows = np.arange(len(points))
        along = self.fields[rows, cells[:, 0], cells[:, 1]]
        return along + np.linalg.norm(points - self._centres(cells), axis=1)

    def path_distance(self, points: np.ndarray) -> np.ndarray:
        """(N,) path length from ``points[i]`` to goal i that varies continuously with the point.

        The progress distance of ``progress_metric="geodesic"``: `distance` reads the field of
        the point's cell plus the straight offset to its centre, which grows again as a
        robot passes its cell's centre toward the goal (a per-step progress of the wrong
        sign at sub-cell scale). This takes the least ``field(c) + |point - centre(c)|`` over
        the point's cell and its 8 neighbours c, a neighbour across a diagonal only where
        both cells beside that move are free (no corner cutting, as the graph): 1-Lipschitz
        in the point within a cell, equal to the field at a free cell's centre, with jumps
        of a small fraction of a cell at cell borders. Where all nine are blocked, `distance`
        (nearest free cell within 2); inf where that finds none.
        """
        points = np.asarray(points, np.float64).reshape(-1, 2)
        fs = self.free_space
        g = fs.cells
        col = np.clip(np.floor((points[:, 0] + fs.half_size) / fs.cell), 0, g - 1)
        row = np.clip(np.floor((fs.half_size - points[:, 1]) / fs.cell), 0, g - 1)
        cells = np.stack([row, col], axis=1).astype(np.intp)
        around = cells[:, None, :] + _WINDOW[None]  # (N, 9, 2), may leave the grid
        inside = ((around >= 0) & (around < g)).all(axis=2)
        around = np.clip(around, 0, g - 1)
        free = fs.free[around[..., 0], around[..., 1]] & inside
        # a diagonal move needs both cells beside it free: window index 3 dr + dc + 4
        for k, (dr, dc) in enumerate(_WINDOW):
            if dr and dc:
                free[:, k] &= free[:, 3 * dr + 4] & free[:, dc + 4]
        rows = np.arange(len(points))
        values = self.fields[rows[:, None], around[..., 0], around[..., 1]]
        centres = self._centres(around.reshape(-1, 2)).reshape(around.shape)
        gaps = np.linalg.norm(centres - points[:, None, :], axis=2)
        best = np.where(free, values + gaps, np.inf).min(axis=1)
        missing = ~np.isfinite(best)
        if missing.any():  # pushed deep into an obstacle's margin: the nearest free cell
            best = np.where(missing, self.distance(points), best)
        return best

    def waypoint(self, points: np.ndarray, hops: int = 3) -> np.ndarray:
        """(N, 2): where robot i should head for goal i, `hops` descent hops ahead.

        The goal itself once the remaining path is within one hop of it.
        """
        points = np.asarray(points, np.float64).reshape(-1, 2)
        cells = self._free_cells(points)
        rows = np.arange(len(points))
        g = self.free_space.cells
        shifts = np.array([(dr, dc) for dr in range(-_HOP, _HOP + 1)
                           for dc in range(-_HOP, _HOP + 1)])
        for _ in range(hops):
            around = np.clip(cells[:, None, :] + shifts[None], 0, g - 1)  # (N, 25, 2)
            values = self.fields[rows[:, None], around[..., 0], around[..., 1]]
            cells = around[rows, np.argmin(values, axis=1)]
        targets = self._centres(cells)
        near = self.fields[rows, cells[:, 0], cells[:, 1]] <= _HOP * self.free_space.cell * 2
        return np.where(near[:, None], self.goals, targets)

    def _centres(self, cells: np.ndarray) -> np.ndarray:
        """World coordinates of (row, col) cell centres."""
        fs = self.free_space
        x = -fs.half_size + (cells[:, 1] + 0.5) * fs.cell
        y = fs.half_size - (cells[:, 0] + 0.5) * fs.cell
        return np.stack([x, y], axis=1)

    def _free_cells(self, points: np.ndarray) -> np.ndarray:
        """(N, 2) (row, col) of each point's cell, or of the nearest free cell within 2."""
        fs = self.free_space
        g = fs.cells
        col = np.clip(np.floor((points[:, 0] + fs.half_size) / fs.cell), 0, g - 1)
        row = np.clip(np.floor((fs.half_size - points[:, 1]) / fs.cell), 0, g - 1)
        cells = np.stack([row, col], axis=1).astype(np.intp)
        blocked = ~fs.free[cells[:, 0], cells[:, 1]]
        if blocked.any():
            shifts = np.array([(dr, dc) for dr in range(-_HOP, _HOP + 1)
                               for dc in range(-_HOP, _HOP + 1)])
            around = np.clip(cells[blocked][:, None, :] + shifts[None], 0, g - 1)
            free = fs.free[around[..., 0], around[..., 1]]
            centres = self._centres(around.reshape(-1, 2)).reshape(*around.shape)
            gaps = np.linalg.norm(centres - points[blocked][:, None, :], axis=2)
            best = np.argmin(np.where(free, gaps, np.inf), axis=1)
            cells[blocked] = around[np.arange(len(best)), best]
        return cells


_WINDOW = np.array([(dr, dc) for dr in (-1, 0, 1) for dc in (-1, 0, 1)])
"""(row, col) offsets of a cell's 3 x 3 window, index 3 (dr + 1) + (dc + 1)."""


def _grid_graph(free: np.ndarray):
    """The sparse graph of 8-connected moves between free cells (module docstring)."""
    from scipy.sparse import coo_matrix

    g = free.shape[0]
    index = np.arange(g * g).reshape(g, g)
    sources, targets, lengths = [], [], []
    for dr, dc, length in ((0, 1, 1.0), (1, 0, 1.0), (1, 1, np.sqrt(2.0)),
                           (1, -1, np.sqrt(2.0))):
        rows = slice(0, g - dr)
        cols = slice(max(0, -dc), g - max(0, dc))
        moved_rows = slice(dr, g)
        moved_cols = slice(max(0, dc), g - max(0, -dc))
        ok = free[rows, cols] & free[moved_rows, moved_cols]
        if dr and dc:  # both cells beside a diagonal move must be free
            ok &= free[moved_rows, cols] & free[rows, moved_cols]
        sources.append(index[rows, cols][ok])
        targets.append(index[moved_rows, moved_cols][ok])
        lengths.append(np.full(int(ok.sum()), length))
    return coo_matrix((np.concatenate(lengths),
                       (np.concatenate(sources), np.concatenate(targets))),
                      shape=(g * g, g * g)).tocsr()


def path_lengths(starts: np.ndarray, goals: np.ndarray, *, half_size: float,
                 agent_radius: float, walls: bool, discs: np.ndarray, boxes: np.ndarray
                 ) -> np.ndarray:
    """(N,) distance each robot must drive from ``starts[i]`` to ``goals[i]``, world units.

    The straight distance in a layout without obstacles; otherwise the free-space shortest
    path (`GoalDistances`), the straight distance where the grid finds none.
    """
    starts = np.asarray(starts, np.float64).reshape(-1, 2)
    goals = np.asarray(goals, np.float64).reshape(-1, 2)
    straight = np.linalg.norm(goals - starts, axis=1)
    discs = np.asarray(discs, np.float64).reshape(-1, 3)
    boxes = np.asarray(boxes, np.float64).reshape(-1, 4)
    if not (len(discs) or len(boxes)):
        return straight
    free = FreeSpace(half_size=half_size, agent_radius=agent_radius, walls=walls,
                     disc_obstacles=discs, box_obstacles=boxes)
    along = GoalDistances(free, goals).distance(starts)
    return np.where(np.isfinite(along), np.maximum(along, straight), straight)
