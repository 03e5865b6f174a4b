"""Global planning for the system pose: Hybrid A* with analytic (Reeds-Shepp or Dubins) expansion.

``plan(scenario, config) -> Path`` is the entry point; :class:`OccupancyMap` and
:class:`Footprint` check poses against a scenario's map the same way the planner does::

    occupancy, footprint = build_map(scenario, config)
    occupancy.pose_in_collision(pose, footprint)      # one (3,) pose
    occupancy.path_in_collision(path.poses, footprint)  # a motion, swept between samples
"""

from trolley_env.planning.errors import PlanningError
from trolley_env.planning.occupancy import Footprint, OccupancyMap
from trolley_env.planning.path import Path
from trolley_env.planning.planner import (
    PlanStats,
    build_map,
    footprint_collides,
    minimum_turning_radius,
    plan,
    plan_with_stats,
)

__all__ = [
    "Footprint",
    "OccupancyMap",
    "Path",
    "PlanStats",
    "PlanningError",
    "build_map",
    "footprint_collides",
    "minimum_turning_radius",
    "plan",
    "plan_with_stats",
]
