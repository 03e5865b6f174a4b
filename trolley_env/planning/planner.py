"""``plan(scenario) -> Path``: the global path for the system pose (DESIGN.md 3.1).

Steps: build the clearance grid and the footprint; refuse a start or goal outside the bounds or
in collision; run the Hybrid A* search (:mod:`trolley_env.planning.search`); smooth the result by
shortcutting with analytic connections (Dubins paths forward-only, Reeds-Shepp paths when
reversing is allowed), each collision-checked and made of arcs of the minimum turning radius or
straight lines, so smoothing keeps both guarantees; check the final
path against the exact obstacle geometry; and sample it every ``waypoint_spacing`` metres.

On open floor (no bounds) the search stays inside the padded grid around start, goal and
obstacles (``footprint length + 4 R + 2 m`` of padding), where the heuristic is defined.

The system is planned as a car-like vehicle whose minimum turning radius is
``R = turning_radius(L_ref, steer_deg)``: in a steady turn with both robots at the planning
steering angle ``phi``, ``tan(phi) = (L_ref / 2) / R``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from trolley_env.config import EnvConfig
from trolley_env.model import reference_distance, turning_radius
from trolley_env.planning.curves import Piece, sample_pieces, total_length
from trolley_env.planning.errors import PlanningError, format_pose
from trolley_env.planning.occupancy import Footprint, OccupancyMap
from trolley_env.planning.path import Path
from trolley_env.planning.search import HybridAStar, Pose
from trolley_env.scenarios import Scenario


@dataclass(frozen=True)
class PlanStats:
    """What one planning call did: node expansions, analytic shots, shortcut attempts,
    path length before and after smoothing (m) and wall time (s)."""

    expansions: int
    shots: int
    shortcut_attempts: int
    raw_length: float
    length: float
    seconds: float


def minimum_turning_radius(n_trolleys: int, config: EnvConfig | None = None) -> float:
    """The planning turning radius (m) of the system with ``n_trolleys``."""
    config = config or EnvConfig()
    return turning_radius(reference_distance(n_trolleys), math.radians(config.planner.steer_deg))


def build_map(scenario: Scenario, config: EnvConfig | None = None) -> tuple[OccupancyMap, Footprint]:
    """The clearance grid and the footprint the planner uses for ``scenario``."""
    config = config or EnvConfig()
    footprint = Footprint.for_system(scenario.trolleys, config)
    padding = footprint.length + 4.0 * minimum_turning_radius(scenario.trolleys, config) + 2.0
    occupancy = OccupancyMap.from_scenario(scenario, config.planner.grid_resolution, padding=padding)
    return occupancy, footprint


def footprint_collides(scenario: Scenario, pose: Sequence[float], config: EnvConfig | None = None) -> bool:
    """Whether the system's footprint (margin included) at ``pose`` ``(x m, y m, yaw rad)``
    touches an obstacle of ``scenario`` or leaves its bounds, as the planner sees it.

    Builds the map on every call; to check many poses, keep ``build_map``'s result instead.
    """
    occupancy, footprint = build_map(scenario, config)
    return occupancy.pose_in_collision(pose, footprint)


def plan(scenario: Scenario, config: EnvConfig | None = None) -> Path:
    """A collision-free path for the system pose from ``scenario.start`` to ``scenario.goal``.

    Returns a :class:`Path` with poses ``(K, 3)`` (m, m, rad) at most
    ``config.planner.waypoint_spacing`` apart, starting exactly at the start pose and ending at the
    goal pose (or, rarely, within ``goal_radius`` of it and one heading cell off). Its curvature
    never exceeds ``1 / R``; ``direction`` is all +1 with ``forward_only``. Deterministic.

    Raises:
        PlanningError: the start or goal is outside the bounds or in collision, the goal is
            unreachable, or no path was found within ``planner.max_expansions``.
    """
    return plan_with_stats(scenario, config)[0]


def plan_with_stats(scenario: Scenario, config: EnvConfig | None = None) -> tuple[Path, PlanStats]:
    """:func:`plan`, also returning :class:`PlanStats`."""
    t0 = time.perf_counter()
    config = config or EnvConfig()
    occupancy, footprint = build_map(scenario, config)
    start, goal = _as_pose(scenario.start), _as_pose(scenario.goal)
    _check_endpoint("start", start, occupancy, footprint)
    _check_endpoint("goal", goal, occupancy, footprint)
    searcher = HybridAStar(occupancy, footprint, minimum_turning_radius(scenario.trolleys, config), config.planner)
    if start == goal:
        pieces: list[Piece] = []
        raw_length, attempts, expansions, shots = 0.0, 0, 0, 0
    else:
        found = searcher.search(start, goal, scenario.goal_radius)
        raw_length = sum(total_length(leg) for leg in found.legs)
        pieces, attempts = shortcut(found.anchors, found.legs, searcher.connect, config.planner.smoothing_iterations)
        expansions, shots = found.expansions, found.shots
    _verify(start, pieces, occupancy, footprint)
    poses, direction = sample_pieces(start, pieces, config.planner.waypoint_spacing)
    path = Path.from_poses(poses, direction)
    stats = PlanStats(expansions, shots, attempts, raw_length, path.length, time.perf_counter() - t0)
    return path, stats


def shortcut(
    anchors: Sequence[Pose],
    legs: Sequence[list[Piece]],
    connect: Callable[[Pose, Pose, float], list[Piece] | None],
    budget: int,
) -> tuple[list[Piece], int]:
    """Smooth a chain of ``legs`` between ``anchors`` by replacing runs of legs with shorter
    direct connections.

    From each anchor, the farthest later anchor that ``connect(a, b, longest)`` reaches by a
    collision-free connection shorter than ``longest`` (the run's length) is searched for: the
    last anchor first, then by bisection. At most ``budget`` connections are tried in all.
    Returns the pieces and the number of attempts.
    """
    lengths = [total_length(leg) for leg in legs]
    out: list[Piece] = []
    attempts, i, last = 0, 0, len(anchors) - 1

    def attempt(j: int) -> list[Piece] | None:
        nonlocal attempts
        attempts += 1
        return connect(anchors[i], anchors[j], sum(lengths[i:j]) - 1e-6)

    while i < last:
        reach, leg = i + 1, legs[i]
        lo, hi = i + 2, last
        if lo <= hi and attempts < budget:
            found = attempt(hi)
            if found is not None:
                reach, leg, lo = hi, found, hi + 1
            hi -= 1
        while lo <= hi and attempts < budget:
            mid = (lo + hi + 1) // 2
            found = attempt(mid)
            if found is not None:
                reach, leg, lo = mid, found, mid + 1
            else:
                hi = mid - 1
        out.extend(leg)
        i = reach
    return out, attempts


def _as_pose(p: Sequence[float]) -> Pose:
    return (float(p[0]), float(p[1]), float(p[2]))


def _check_endpoint(name: str, pose: Pose, occupancy: OccupancyMap, footprint: Footprint) -> None:
    """Raise :class:`PlanningError` if ``pose`` is outside the bounds or its footprint collides."""
    if not occupancy.contains(pose[:2]):
        raise PlanningError(f"{name} {format_pose(pose)} is outside the map bounds {list(occupancy.bounds or ())}")
    what = occupancy.describe_collision(pose, footprint)
    if what:
        raise PlanningError(
            f"{name} pose {format_pose(pose)} is in collision: the footprint ({footprint.length:.2f} x "
            f"{footprint.width:.2f} m plus a {footprint.margin:.2f} m margin) overlaps {what}"
        )


def _verify(start: Pose, pieces: Sequence[Piece], occupancy: OccupancyMap, footprint: Footprint) -> None:
    """Check the finished path against the exact obstacle geometry (a guard against bugs)."""
    poses, _ = sample_pieces(start, pieces, occupancy.resolution)
    clearance = occupancy.exact_clearance(footprint.circle_centers(poses))
    worst = int(np.argmin(np.min(clearance, axis=1)))
    if np.min(clearance[worst]) < footprint.radius - 1e-9:
        raise RuntimeError(f"planner bug: the path collides at {format_pose(poses[worst])}")
