"""The holonomic-with-obstacles heuristic: shortest 2D distances to the goal on a coarse grid.

A cell is passable when a disc of the footprint's inscribed radius could sit somewhere in it
without touching anything (the clearance at the cell centre is at least that radius minus the
cell's half-diagonal). Every pose the system can take has its centre in such a cell, so when the
goal's cell cannot be reached from the start's, no path exists at all. Distances come from
Dijkstra's algorithm on the 8-connected grid (``scipy.sparse.csgraph``).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

from trolley_env.planning.occupancy import OccupancyMap

FloatArray = NDArray[np.float64]


class HolonomicHeuristic:
    """Obstacle-aware distance (m) from any point to the goal, ignoring the turning radius.

    Args:
        occupancy: the map (its exact clearance is sampled at this grid's cell centres).
        goal_xy: ``(2,)`` goal position (m).
        radius: clearance (m) the system's centre needs (the footprint's inscribed radius).
        resolution: cell size (m) of this grid, usually coarser than the map's.
    """

    def __init__(self, occupancy: OccupancyMap, goal_xy: ArrayLike, radius: float, resolution: float) -> None:
        h0, w0 = occupancy.shape
        extent = np.array([w0, h0]) * occupancy.resolution
        w, h = (int(v) for v in np.maximum(1, np.ceil(extent / resolution - 1e-9)))
        self.origin = occupancy.origin
        self.resolution = float(resolution)
        self.shape = (h, w)
        xs = self.origin[0] + (np.arange(w) + 0.5) * resolution
        ys = self.origin[1] + (np.arange(h) + 0.5) * resolution
        centers = np.stack(np.meshgrid(xs, ys), axis=-1)
        passable = occupancy.exact_clearance(centers) >= radius - resolution / math.sqrt(2.0)
        self.passable = passable
        goal_cell = self._cells(np.asarray(goal_xy, dtype=float)[None])[0]
        self.distance = self._dijkstra(passable, int(goal_cell)).reshape(h, w)

    def _cells(self, xy: FloatArray) -> NDArray[np.intp]:
        """Flat cell index of points ``(B, 2)``, -1 off the grid."""
        h, w = self.shape
        j = np.floor((xy[:, 0] - self.origin[0]) / self.resolution).astype(np.intp)
        i = np.floor((xy[:, 1] - self.origin[1]) / self.resolution).astype(np.intp)
        inside = (j >= 0) & (j < w) & (i >= 0) & (i < h)
        return np.where(inside, i * w + j, -1)

    def _dijkstra(self, passable: NDArray[np.bool_], goal: int) -> FloatArray:
        """Grid distances (m) from the goal cell to every cell, ``inf`` where unreachable."""
        h, w = passable.shape
        n = h * w
        if goal < 0 or not passable.ravel()[goal]:
            return np.full(n, np.inf)
        index = np.arange(n).reshape(h, w)
        rows, cols, weights = [], [], []
        for di, dj, cost in ((0, 1, 1.0), (1, 0, 1.0), (1, 1, math.sqrt(2.0)), (1, -1, math.sqrt(2.0))):
            a = (slice(0, h - di), slice(max(0, -dj), w - max(0, dj)))
            b = (slice(di, h), slice(max(0, dj), w - max(0, -dj)))
            both = passable[a] & passable[b]
            rows.append(index[a][both])
            cols.append(index[b][both])
            weights.append(np.full(int(both.sum()), cost * self.resolution))
        graph = coo_matrix(
            (np.concatenate(weights), (np.concatenate(rows), np.concatenate(cols))), shape=(n, n)
        ).tocsr()
        return dijkstra(graph, directed=False, indices=goal)

    def __call__(self, xy: ArrayLike) -> FloatArray:
        """Distance (m) to the goal for points ``(B, 2)``: ``(B,)``, ``inf`` when unreachable or
        off the grid."""
        cells = self._cells(np.atleast_2d(np.asarray(xy, dtype=float)))
        return np.where(cells >= 0, self.distance.ravel()[np.maximum(cells, 0)], np.inf)
