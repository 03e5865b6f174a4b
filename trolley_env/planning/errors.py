"""The planner's error type, and how errors print poses."""

import math
from collections.abc import Sequence


class PlanningError(ValueError):
    """No path can be planned; the message says why (start or goal in collision or outside the
    bounds, goal unreachable, or no path found within the search budget)."""


def format_pose(pose: Sequence[float]) -> str:
    """``(x m, y m, yaw deg)`` for messages; ``pose`` is ``(x, y, yaw rad)``."""
    return f"({pose[0]:.2f} m, {pose[1]:.2f} m, {math.degrees(pose[2]):.0f} deg)"
