"""Hybrid A* search over continuous system poses (Dolgov et al. 2008), with analytic shots.

Nodes are continuous poses; the closed set is a grid of ``cell_size`` (m) by ``2 pi / yaw_bins``
cells, one node per cell. Each expansion drives a fan of precomputed constant-curvature
primitives (``steer_samples`` curvatures in ``[-1/R, 1/R]``, forward, and reverse unless
``forward_only``), checks them all at once against the clearance grid, and scores successors with
``heuristic_weight * max(holonomic-with-obstacles, non-holonomic-without-obstacles)``.
Periodically, and at every expansion near the goal, it tries an analytic shot to the exact goal
pose: Reeds-Shepp paths (``rsplan``) when reversing is allowed, Dubins paths when forward-only
(see :func:`trolley_env.planning.curves.analytic_candidates`).
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from trolley_env.config import PlannerConfig
from trolley_env.model import wrap_angle
from trolley_env.planning.curves import Piece, analytic_candidates, dubins_length, sample_pieces
from trolley_env.planning.errors import PlanningError, format_pose
from trolley_env.planning.heuristic import HolonomicHeuristic
from trolley_env.planning.occupancy import Footprint, OccupancyMap, step_travel

FloatArray = NDArray[np.float64]
Pose = tuple[float, float, float]

#: Analytic candidates checked per shot (the longer ones are detours the search does better).
SHOT_CANDIDATES = 3
#: Expansions allowed, beyond doubling, to improve on the first path found.
EXTRA_EXPANSIONS = 50


@dataclass
class SearchResult:
    """A collision-free chain from start to goal.

    ``anchors`` are the poses where ``legs`` meet (``len(legs) + 1`` poses, the start first);
    each leg is one primitive or the final analytic shot.
    """

    anchors: list[Pose]
    legs: list[list[Piece]]
    expansions: int = 0
    shots: int = 0


@dataclass
class _Fan:
    """Motion primitives in the frame of the expanded pose.

    ``pieces[k]`` drives to ``ends[k]`` ``(P, 3)``; the circle centres of its ``S`` collision
    samples are ``cx, cy`` ``(P * S * C,)``; ``costs[k]`` is its cost (m-equivalent); ``sweep``
    (m) is how much the circles must be inflated to cover the motion between samples.
    """

    pieces: list[Piece]
    ends: FloatArray
    cx: FloatArray
    cy: FloatArray
    costs: FloatArray
    sweep: float


def pieces_cost(pieces: Sequence[Piece], config: PlannerConfig, radius: float, direction: int = 1) -> float:
    """Search cost (m-equivalent) of driving ``pieces`` after driving in ``direction``: length,
    plus ``turn_cost`` per metre at full curvature, ``reverse_cost`` per metre reversing, and
    ``switch_cost`` per change of direction."""
    cost = 0.0
    for piece in pieces:
        cost += piece.length * (1.0 + config.turn_cost * abs(piece.curvature) * radius)
        if piece.direction < 0:
            cost += config.reverse_cost * piece.length
        if piece.direction != direction:
            cost += config.switch_cost
        direction = piece.direction
    return cost


def make_fan(config: PlannerConfig, radius: float, footprint: Footprint, spacing: float) -> _Fan:
    """The primitive fan for turning ``radius`` (m), sampled every ``spacing`` (m) or less."""
    curvatures = np.linspace(-1.0 / radius, 1.0 / radius, config.steer_samples)
    directions = (1,) if config.forward_only else (1, -1)
    pieces = [Piece(float(k), config.step_length, d) for d in directions for k in curvatures]
    reach = float(np.max(np.abs(footprint.offsets)))
    ends, centers, sweep = [], [], 0.0
    for piece in pieces:
        poses, _ = sample_pieces((0.0, 0.0, 0.0), [piece], spacing)
        sweep = max(sweep, 0.5 * float(np.max(step_travel(poses, reach))))
        ends.append(poses[-1])
        centers.append(footprint.circle_centers(poses[1:]).reshape(-1, 2))
    costs = np.array([pieces_cost([p], config, radius, p.direction) for p in pieces])
    c = np.array(centers)
    return _Fan(pieces, np.array(ends), c[..., 0].ravel(), c[..., 1].ravel(), costs, sweep)


@dataclass
class _Tree:
    """The search tree: node ``k`` has ``poses[k]``, was reached from ``parents[k]`` by
    ``pieces[k]``, with cost ``g[k]``, driving ``directions[k]``, and a non-holonomic lower bound
    ``h_nh[k]`` (m) on its remaining length."""

    poses: list[Pose]
    parents: list[int] = field(default_factory=lambda: [-1])
    pieces: list[Piece | None] = field(default_factory=lambda: [None])
    g: list[float] = field(default_factory=lambda: [0.0])
    directions: list[int] = field(default_factory=lambda: [1])
    h_nh: list[float] = field(default_factory=lambda: [0.0])

    def add(self, pose: Pose, parent: int, piece: Piece, g: float, h_nh: float) -> int:
        self.poses.append(pose)
        self.parents.append(parent)
        self.pieces.append(piece)
        self.g.append(g)
        self.directions.append(piece.direction)
        self.h_nh.append(h_nh)
        return len(self.poses) - 1

    def chain(self, node: int) -> tuple[list[Pose], list[list[Piece]]]:
        """Anchors and one-piece legs from the root to ``node``."""
        nodes = []
        while node > 0:
            nodes.append(node)
            node = self.parents[node]
        nodes.reverse()
        anchors = [self.poses[0]] + [self.poses[k] for k in nodes]
        return anchors, [[self.pieces[k]] for k in nodes]  # type: ignore[list-item]


class HybridAStar:
    """One search on one map.

    Args:
        occupancy: the clearance grid.
        footprint: the system's footprint (margin included).
        radius: minimum turning radius (m).
        config: planner settings.
    """

    def __init__(self, occupancy: OccupancyMap, footprint: Footprint, radius: float, config: PlannerConfig) -> None:
        self.map = occupancy
        self.footprint = footprint
        self.radius = float(radius)
        self.config = config
        self.fan = make_fan(config, radius, footprint, occupancy.resolution)
        self._free = occupancy.free_mask(footprint.radius + self.fan.sweep).ravel()
        self.near_goal = 2.0 * radius  # shots at every expansion this close (m)

    def motion_free(self, start: Sequence[float], pieces: Sequence[Piece]) -> bool:
        """Whether driving ``pieces`` (curvature at most ``1 / radius``) from ``start`` keeps the
        footprint free, between the samples too: the samples are as dense as the primitives',
        so the primitives' swept-inflated free mask applies."""
        poses, _ = sample_pieces(start, pieces, self.map.resolution)
        return bool(self._free[self.map.flat_index(self.footprint.circle_centers(poses[1:]))].all())

    def connect(self, start: Sequence[float], goal: Sequence[float], longest: float = math.inf) -> list[Piece] | None:
        """The shortest collision-free analytic connection (Dubins forward-only, else
        Reeds-Shepp) shorter than ``longest`` (m), among the few shortest; or None."""
        candidates = analytic_candidates(start, goal, self.radius, self.config.forward_only)
        for pieces in candidates[:SHOT_CANDIDATES]:
            if sum(p.length for p in pieces) >= longest:
                break
            if self.motion_free(start, pieces):
                return pieces
        return None

    def _lower_bound(self, poses: FloatArray, goal: Pose) -> FloatArray:
        """Obstacle-free lower bound (m) on the remaining length from poses ``(B, 3)``."""
        if self.config.forward_only:
            return dubins_length(poses, goal, self.radius)
        dist = np.hypot(goal[0] - poses[:, 0], goal[1] - poses[:, 1])
        return np.maximum(dist, self.radius * np.abs(wrap_angle(goal[2] - poses[:, 2])))

    def successors(self, pose: Pose, goal: Pose) -> tuple[FloatArray, NDArray[np.intp], FloatArray]:
        """The collision-free primitives from ``pose``: successor poses ``(M, 3)``, their indices
        into the fan ``(M,)``, and their obstacle-free lower bounds to the goal ``(M,)`` (m)."""
        x, y, yaw = pose
        fan = self.fan
        c, s = math.cos(yaw), math.sin(yaw)
        cells = self.map.flat_index(np.stack([x + c * fan.cx - s * fan.cy, y + s * fan.cx + c * fan.cy], -1))
        moves = np.flatnonzero(self._free[cells].reshape(len(fan.pieces), -1).all(axis=1))
        ends = fan.ends[moves]
        succ = np.stack(
            [x + c * ends[:, 0] - s * ends[:, 1], y + s * ends[:, 0] + c * ends[:, 1], wrap_angle(yaw + ends[:, 2])],
            axis=-1,
        )
        return succ, moves, self._lower_bound(succ, goal)

    def search(self, start: Pose, goal: Pose, goal_radius: float) -> SearchResult:
        """Search from ``start`` to ``goal``; raises :class:`PlanningError` when it cannot.

        A successful shot does not end the search at once: it enters the open list as a goal
        entry with its exact cost, and the search ends when a goal entry is the cheapest entry
        (so a long detour found early gives way to a better path found soon after), or when,
        with a goal entry in hand, the search has spent as many expansions again (plus
        :data:`EXTRA_EXPANSIONS`) as it took to find the first, or ``max_expansions`` runs out.
        """
        heuristic = HolonomicHeuristic(
            self.map, goal[:2], self.footprint.inscribed_radius, self.config.heuristic_resolution
        )
        if not np.isfinite(heuristic(np.array([start[:2]]))[0]):
            raise PlanningError(
                f"goal unreachable: no corridor at least {2 * self.footprint.inscribed_radius:.2f} m wide "
                f"(system width plus margins) connects start {format_pose(start)} to goal {format_pose(goal)}"
            )
        return _Search(self, heuristic, start, goal, goal_radius).run()


class _Search:
    """The state of one :meth:`HybridAStar.search`: tree, open list, closed set, goal entries.

    Open-list entries are ``(f, counter, k)``: ``k >= 0`` a tree node, ``k < 0`` goal entry
    ``-1 - k``; the counter breaks ties in insertion order, so the search is deterministic.
    """

    def __init__(
        self, planner: HybridAStar, heuristic: HolonomicHeuristic, start: Pose, goal: Pose, goal_radius: float
    ) -> None:
        self.planner, self.heuristic, self.cfg = planner, heuristic, planner.config
        self.goal, self.goal_radius = goal, goal_radius
        self.yaw_cell = 2.0 * math.pi / self.cfg.yaw_bins
        self.tree = _Tree([start])
        self.goals: list[tuple[int, list[Piece]]] = []  # (node, final shot) of each goal entry
        self.best_goal = math.inf
        self.best: dict[tuple[int, int, int], float] = {}
        self.closed: set[tuple[int, int, int]] = set()
        self.heap: list[tuple[float, int, int]] = [(0.0, 0, 0)]
        self.counter, self.expansions, self.shots = 1, 0, 0
        self.deadline = self.cfg.max_expansions

    def key(self, p: Sequence[float]) -> tuple[int, int, int]:
        """Closed-set cell of pose ``p`` (the heading cell is periodic)."""
        cell = self.cfg.cell_size
        heading = math.floor(p[2] / self.yaw_cell + 0.5) % self.cfg.yaw_bins
        return (math.floor(p[0] / cell + 0.5), math.floor(p[1] / cell + 0.5), heading)

    def push(self, f: float, entry: int) -> None:
        heapq.heappush(self.heap, (f, self.counter, entry))
        self.counter += 1

    def run(self) -> SearchResult:
        cfg = self.cfg
        while self.heap:
            _, _, node = heapq.heappop(self.heap)
            if node < 0:
                return self.finish(-1 - node)
            node_key = self.key(self.tree.poses[node])
            if node_key in self.closed:
                continue
            self.closed.add(node_key)
            self.expansions += 1
            if self.expansions > self.deadline:
                if self.goals:
                    return self.finish(len(self.goals) - 1)  # goal entries only ever get cheaper
                raise PlanningError(
                    f"no path found within max_expansions={cfg.max_expansions} (turning radius "
                    f"{self.planner.radius:.2f} m, forward_only={cfg.forward_only}); the passages may be too "
                    "tight for the system, or raise planner.max_expansions"
                )
            self.try_goal(node)
            self.expand(node)
        if self.goals:
            return self.finish(len(self.goals) - 1)
        raise PlanningError(
            f"no path found: the search ran out of poses after {self.expansions} expansions (turning radius "
            f"{self.planner.radius:.2f} m, forward_only={cfg.forward_only}); the passages are too tight for the "
            "system (Hybrid A* is only resolution-complete: a smaller cell_size may still find one)"
        )

    def try_goal(self, node: int) -> None:
        """Add a goal entry through ``node``: the node itself when it is within the goal radius
        and heading cell, else (at the configured frequency) a collision-free analytic shot."""
        cfg, tree, goal = self.cfg, self.tree, self.goal
        x, y, yaw = tree.poses[node]
        dist = math.hypot(goal[0] - x, goal[1] - y)
        heading_error = abs(wrap_angle(float(goal[2] - yaw)))
        if node > 0 and dist <= self.goal_radius and heading_error <= self.yaw_cell:
            entry = (node, [])
        elif tree.g[node] + tree.h_nh[node] < self.best_goal and (
            node == 0 or dist < self.planner.near_goal or self.expansions % cfg.rs_expansion_every == 0
        ):
            self.shots += 1
            shot = self.planner.connect(tree.poses[node], goal)
            if shot is None:
                return
            entry = (node, shot)
        else:
            return
        cost = tree.g[node] + pieces_cost(entry[1], cfg, self.planner.radius, tree.directions[node])
        if cost < self.best_goal:
            if not self.goals:
                self.deadline = min(self.deadline, 2 * self.expansions + EXTRA_EXPANSIONS)
            self.best_goal = cost
            self.goals.append(entry)
            self.push(cost, -len(self.goals))

    def expand(self, node: int) -> None:
        """Push the collision-free successors of ``node`` that improve on their cells."""
        cfg, tree, fan = self.cfg, self.tree, self.planner.fan
        succ, moves, h_nh = self.planner.successors(tree.poses[node], self.goal)
        f_h = cfg.heuristic_weight * np.maximum(self.heuristic(succ[:, :2]), h_nh)
        for k, index in enumerate(moves):
            if not np.isfinite(f_h[k]):
                continue
            pose = (float(succ[k, 0]), float(succ[k, 1]), float(succ[k, 2]))
            succ_key = self.key(pose)
            if succ_key in self.closed:
                continue
            piece = fan.pieces[index]
            switch = cfg.switch_cost if piece.direction != tree.directions[node] else 0.0
            g = tree.g[node] + fan.costs[index] + switch
            if g >= self.best.get(succ_key, math.inf) or g + h_nh[k] >= self.best_goal:
                continue
            self.best[succ_key] = g
            self.push(g + float(f_h[k]), tree.add(pose, node, piece, g, float(h_nh[k])))

    def finish(self, entry: int) -> SearchResult:
        node, final = self.goals[entry]
        anchors, legs = self.tree.chain(node)
        if final:
            anchors.append(self.goal)
            legs.append(final)
        return SearchResult(anchors, legs, self.expansions, self.shots)
