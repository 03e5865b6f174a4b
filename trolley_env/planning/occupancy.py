"""The planning map: a clearance grid built from a scenario, and the system's footprint.

The map stores, for every grid cell, the *exact* signed distance (m) from the cell centre to the
nearest obstacle or wall (positive in free space, negative inside an obstacle or outside the
bounds), computed analytically from the scenario's boxes, cylinders and bounds. Distances are
capped at ``max_clearance``: only small clearances matter for collision checks.

A distance field is 1-Lipschitz, so for any point ``q`` in a cell with centre ``c``,
``clearance(q) >= clearance(c) - resolution / sqrt(2)``. Every lookup here returns that lower
bound, so a check that passes on the grid also passes in the continuous world.

The footprint (queue plus both robots, a rectangle centred on the system pose and aligned with
its yaw) is covered by a row of equal circles along its axis, then inflated by the margin: a pose
is free when every circle centre has clearance above the circle radius plus the margin.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np
from numpy.typing import ArrayLike, NDArray

from trolley_env.config import ConfigError, EnvConfig
from trolley_env.model import reference_distance
from trolley_env.scenarios import BoxObstacle, Obstacle, Scenario, obstacle_extent

FloatArray = NDArray[np.float64]

#: How far (m) the covering circles may stick out past the long sides of the footprint rectangle.
CIRCLE_BULGE = 0.03
#: The most cells a clearance grid may have: 20M float64 (160 MB, a hall of ~224 m square at 5 cm), far
#: beyond any airport hall; a goal a kilometre away would otherwise ask for tens of GB.
MAX_CELLS = 20_000_000


@dataclass(frozen=True)
class Footprint:
    """A rectangle ``length x width`` (m) centred on the system pose, inflated by ``margin`` (m).

    Collision checks use ``n_circles`` circles of radius ``radius`` (margin included) centred at
    ``offsets`` (m) along the pose's heading; they cover the inflated rectangle and stick out past
    its long sides by at most :data:`CIRCLE_BULGE`.
    """

    length: float
    width: float
    margin: float = 0.0

    def __post_init__(self) -> None:
        if not (self.length > 0 and self.width > 0 and self.margin >= 0):
            raise ValueError(f"footprint needs length, width > 0 and margin >= 0, got {self}")

    @classmethod
    def for_system(cls, n_trolleys: int, config: EnvConfig | None = None) -> Footprint:
        """The whole system for ``n_trolleys``: robot centres ``L_ref`` apart, so the length is
        ``L_ref + robot.length``; the width is the wider of trolley and robot."""
        config = config or EnvConfig()
        length = reference_distance(n_trolleys) + config.robot.length
        width = max(config.trolley.width, config.robot.width)
        return cls(length, width, config.planner.margin)

    @cached_property
    def n_circles(self) -> int:
        """Number of covering circles."""
        half_gap = math.sqrt(CIRCLE_BULGE * (self.width + CIRCLE_BULGE))
        return max(1, math.ceil(self.length / (2.0 * half_gap)))

    @cached_property
    def offsets(self) -> FloatArray:
        """``(n_circles,)`` circle centres along the heading (m), symmetric about the pose."""
        n = self.n_circles
        return (np.arange(n) + 0.5) * (self.length / n) - 0.5 * self.length

    @cached_property
    def radius(self) -> float:
        """Circle radius (m), margin included."""
        return math.hypot(0.5 * self.length / self.n_circles, 0.5 * self.width) + self.margin

    @property
    def inscribed_radius(self) -> float:
        """Radius (m) of the largest disc around the pose inside the inflated rectangle."""
        return 0.5 * self.width + self.margin

    def circle_centers(self, poses: ArrayLike) -> FloatArray:
        """Circle centres (m) for poses ``(..., 3)``: shape ``(..., n_circles, 2)``."""
        p = np.asarray(poses, dtype=float)
        c, s = np.cos(p[..., 2:3]), np.sin(p[..., 2:3])
        return np.stack([p[..., 0:1] + c * self.offsets, p[..., 1:2] + s * self.offsets], axis=-1)


def _box_distance(x: FloatArray, y: FloatArray, box: BoxObstacle) -> FloatArray:
    """Signed distance (m) from points to a box (broadcasting ``x`` and ``y``)."""
    c, s = math.cos(box.yaw), math.sin(box.yaw)
    dx, dy = x - box.center[0], y - box.center[1]
    qx = np.abs(c * dx + s * dy) - 0.5 * box.size[0]
    qy = np.abs(-s * dx + c * dy) - 0.5 * box.size[1]
    outside = np.hypot(np.maximum(qx, 0.0), np.maximum(qy, 0.0))
    return outside + np.minimum(np.maximum(qx, qy), 0.0)


def _obstacle_distance(x: FloatArray, y: FloatArray, obstacle: Obstacle) -> FloatArray:
    """Signed distance (m) from points to one obstacle."""
    if isinstance(obstacle, BoxObstacle):
        return _box_distance(x, y, obstacle)
    return np.hypot(x - obstacle.center[0], y - obstacle.center[1]) - obstacle.radius


def _wall_distance(x: FloatArray, y: FloatArray, bounds: tuple[float, float, float, float]) -> FloatArray:
    """Distance (m) from points to the nearest wall of ``bounds``, negative outside."""
    return np.minimum(np.minimum(x - bounds[0], bounds[2] - x), np.minimum(y - bounds[1], bounds[3] - y))


def _describe(obstacle: Obstacle, index: int) -> str:
    kind = "box" if isinstance(obstacle, BoxObstacle) else "cylinder"
    return f"obstacle {index} ({kind} at ({obstacle.center[0]:.2f}, {obstacle.center[1]:.2f}))"


@dataclass(frozen=True, eq=False)
class OccupancyMap:
    """A clearance grid over a scenario's floor.

    Attributes:
        origin: ``(2,)`` world xy (m) of the grid's lower-left corner.
        resolution: cell size (m).
        clearance: ``(H, W)`` signed distance (m) from each cell centre to the nearest obstacle or
            wall, capped at ``max_clearance``; row ``i`` is y, column ``j`` is x.
        bounds: ``(xmin, ymin, xmax, ymax)`` (m) walls, or None for open floor.
        obstacles: the scenario's obstacles.
        max_clearance: the cap (m).

    With bounds, the grid covers exactly the bounds and everything outside is wall. On open floor
    the grid covers start, goal and obstacles plus a padding of at least ``max_clearance``, and the
    floor outside the grid is free; either way a lookup outside the grid uses the nearest edge
    cell: conservative for collision checks in both cases (an edge cell of a bounded map is
    within half a cell of the wall), and :meth:`clearance_lower_bound` says ``-inf`` outside the
    bounds.
    """

    origin: FloatArray
    resolution: float
    clearance: FloatArray
    bounds: tuple[float, float, float, float] | None
    obstacles: tuple[Obstacle, ...]
    max_clearance: float

    @classmethod
    def from_scenario(
        cls, scenario: Scenario, resolution: float = 0.05, padding: float = 8.0, max_clearance: float = 3.0
    ) -> OccupancyMap:
        """The map of ``scenario`` with cells of ``resolution`` (m).

        ``padding`` (m) is added around start, goal and obstacles on open floor (ignored with
        bounds); it is raised to ``max_clearance`` if smaller.
        """
        if not resolution > 0:
            raise ValueError(f"resolution must be > 0, got {resolution!r}")
        bounds = scenario.map.bounds
        if bounds is None:
            extents = [obstacle_extent(o) for o in scenario.map.obstacles]
            extents += [(p[0], p[1], p[0], p[1]) for p in (scenario.start, scenario.goal)]
            pad = max(padding, max_clearance)
            lo = np.min([e[:2] for e in extents], axis=0) - pad
            hi = np.max([e[2:] for e in extents], axis=0) + pad
        else:
            lo, hi = np.array(bounds[:2], dtype=float), np.array(bounds[2:], dtype=float)
        shape_xy = np.maximum(1, np.ceil((hi - lo) / resolution - 1e-9).astype(int))
        cells = float(shape_xy[0]) * float(shape_xy[1])  # as floats: a far goal overflows no integer
        if cells > MAX_CELLS:
            width, height = hi - lo
            raise ConfigError(
                f"scenario {scenario.name}: its map spans {width:.0f} m x {height:.0f} m, "
                f"{cells / 1e6:.0f}M cells of {resolution} m; at most "
                f"{MAX_CELLS / 1e6:.0f}M fit the clearance grid (a hall of ~{math.sqrt(MAX_CELLS) * resolution:.0f} m "
                "square): bring the goal and the obstacles closer (or map.bounds, if it is given)"
            )
        xs = lo[0] + (np.arange(shape_xy[0]) + 0.5) * resolution
        ys = lo[1] + (np.arange(shape_xy[1]) + 0.5) * resolution
        grid = np.full((shape_xy[1], shape_xy[0]), max_clearance)
        if bounds is not None:
            wall_x = np.minimum(xs - bounds[0], bounds[2] - xs)
            wall_y = np.minimum(ys - bounds[1], bounds[3] - ys)
            np.minimum(grid, np.minimum.outer(wall_y, wall_x), out=grid)
        for obstacle in scenario.map.obstacles:
            x0, y0, x1, y1 = obstacle_extent(obstacle)
            j = slice(*np.searchsorted(xs, [x0 - max_clearance, x1 + max_clearance]))
            i = slice(*np.searchsorted(ys, [y0 - max_clearance, y1 + max_clearance]))
            window = _obstacle_distance(xs[None, j], ys[i, None], obstacle)
            np.minimum(grid[i, j], window, out=grid[i, j])
        return cls(lo, float(resolution), grid, bounds, tuple(scenario.map.obstacles), float(max_clearance))

    @property
    def shape(self) -> tuple[int, int]:
        """Grid shape ``(H, W)``."""
        return self.clearance.shape  # type: ignore[return-value]

    @property
    def tolerance(self) -> float:
        """Worst-case gap (m) between a cell centre's clearance and any point's in the cell."""
        return self.resolution / math.sqrt(2.0)

    def exact_clearance(self, points: ArrayLike) -> FloatArray:
        """Exact signed distance (m) from points ``(..., 2)`` to obstacles and walls, capped."""
        p = np.asarray(points, dtype=float)
        x, y = p[..., 0], p[..., 1]
        out = np.full(x.shape, self.max_clearance)
        if self.bounds is not None:
            np.minimum(out, _wall_distance(x, y, self.bounds), out=out)
        for obstacle in self.obstacles:
            np.minimum(out, _obstacle_distance(x, y, obstacle), out=out)
        return out

    def flat_index(self, points: ArrayLike) -> NDArray[np.intp]:
        """Flat index into ``clearance.ravel()`` of the cell holding each point ``(..., 2)``
        (points off the grid map to the nearest edge cell)."""
        p = np.asarray(points, dtype=float)
        h, w = self.shape
        inv = 1.0 / self.resolution
        # np.minimum/np.maximum: np.clip's overhead is several times theirs on small arrays
        j = np.minimum(np.maximum(((p[..., 0] - self.origin[0]) * inv).astype(np.intp), 0), w - 1)
        i = np.minimum(np.maximum(((p[..., 1] - self.origin[1]) * inv).astype(np.intp), 0), h - 1)
        return i * w + j

    def clearance_lower_bound(self, points: ArrayLike) -> FloatArray:
        """A guaranteed lower bound (m) on the clearance of points ``(..., 2)``, from the grid
        (``-inf`` outside the bounds)."""
        p = np.asarray(points, dtype=float)
        lower = self.clearance.ravel()[self.flat_index(p)] - self.tolerance
        if self.bounds is not None:
            b = self.bounds
            outside = (p[..., 0] < b[0]) | (p[..., 0] > b[2]) | (p[..., 1] < b[1]) | (p[..., 1] > b[3])
            lower = np.where(outside, -np.inf, lower)
        return lower

    def free_mask(self, radius: float) -> NDArray[np.bool_]:
        """``(H, W)`` True where a circle of ``radius`` (m) centred anywhere in the cell is free."""
        return self.clearance - self.tolerance >= radius

    def poses_in_collision(self, poses: ArrayLike, footprint: Footprint, swept: bool = False) -> NDArray[np.bool_]:
        """Per-pose collision flags ``(K,)`` for poses ``(K, 3)`` (m, m, rad).

        With ``swept``, the poses are consecutive samples of one motion (each step a circular arc
        or a straight line, as in every path this planner makes) and the check also covers the
        motion between them: each circle is inflated by half the distance its centre travels to
        the neighbouring samples.
        """
        p = np.atleast_2d(np.asarray(poses, dtype=float))
        need = np.full(len(p), footprint.radius)
        if swept and len(p) > 1:
            need += 0.5 * step_travel(p, float(np.max(np.abs(footprint.offsets))))
        lower = self.clearance_lower_bound(footprint.circle_centers(p))
        return np.any(lower < need[:, None], axis=1)

    def pose_in_collision(self, pose: ArrayLike, footprint: Footprint) -> bool:
        """Whether the footprint at ``pose`` ``(3,)`` touches an obstacle or leaves the bounds."""
        return bool(self.poses_in_collision(np.reshape(pose, (1, 3)), footprint)[0])

    def path_in_collision(self, poses: ArrayLike, footprint: Footprint) -> bool:
        """Whether the footprint touches anything while moving through poses ``(K, 3)`` (swept)."""
        return bool(np.any(self.poses_in_collision(poses, footprint, swept=True)))

    def contains(self, xy: ArrayLike) -> bool:
        """Whether a point ``(2,)`` (m) lies inside the bounds (always True on open floor)."""
        if self.bounds is None:
            return True
        b = self.bounds
        return bool(b[0] <= xy[0] <= b[2] and b[1] <= xy[1] <= b[3])

    def describe_collision(self, pose: ArrayLike, footprint: Footprint) -> str:
        """What the footprint at ``pose`` touches, in words (empty string when it is free)."""
        if not self.pose_in_collision(pose, footprint):
            return ""
        centers = footprint.circle_centers(np.asarray(pose, dtype=float))
        near = footprint.radius + self.tolerance
        x, y = centers[:, 0], centers[:, 1]
        hits = [_describe(o, k) for k, o in enumerate(self.obstacles) if np.min(_obstacle_distance(x, y, o)) < near]
        if self.bounds is not None and np.min(_wall_distance(x, y, self.bounds)) < near:
            hits.append(f"the map boundary {list(self.bounds)}")
        return ", ".join(hits) or "an obstacle"


def step_travel(poses: FloatArray, reach: float) -> FloatArray:
    """Upper bound (m) on how far any point within ``reach`` (m) of the pose moves to a neighbour.

    Returns ``(K,)``: for each pose the larger of its two steps. A step along a circular arc moves
    a point at most ``arc + reach * |dyaw|``; the arc exceeds the chord by less than ``dyaw^2 / 20``
    relative for ``|dyaw| < 1 rad``.
    """
    chord = np.hypot(*np.diff(poses[:, :2], axis=0).T)
    dyaw = np.abs((np.diff(poses[:, 2]) + np.pi) % (2.0 * np.pi) - np.pi)
    step = chord * (1.0 + dyaw**2 / 20.0) + reach * dyaw
    return np.maximum(np.concatenate([step, [0.0]]), np.concatenate([[0.0], step]))
