"""Where the system stands relative to its reference path: progress, errors, lookahead."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from trolley_env.model import wrap_angle
from trolley_env.planning.path import Path


@dataclass(frozen=True)
class PathErrors:
    """Errors of a system pose against the path at the midpoint's projection onto the path.

    Attributes:
        index: index of the path segment (pose ``index`` to ``index + 1``) the projection lies on.
        s: arc length of the projection (m), continuous in the pose.
        lateral: signed lateral offset, positive left of the path (m).
        heading: ``wrap(psi - path_yaw)`` (rad).
    """

    index: int
    s: float
    lateral: float
    heading: float


class PathProgress:
    """Tracks the midpoint's projection onto the path as the system moves.

    Each update projects the midpoint onto the path's segments (:meth:`Path.project`) in a window
    around the last segment: the arc length ``s``, the errors and the lookahead move continuously
    with the pose, the search stays O(window), and the projection cannot jump to another branch of
    a path that passes near itself (a U-turn).
    """

    def __init__(self, path: Path, back: int = 10, ahead: int = 60) -> None:
        self.path = path
        self.back = back
        self.ahead = ahead
        self.index = 0
        self.s = 0.0

    def update(self, pose: NDArray[np.float64]) -> PathErrors:
        """Move the projection to ``pose`` ``(3,)`` and return the errors there."""
        start = max(0, self.index - self.back)
        self.index, self.s = self.path.project(pose[:2], start, self.back + self.ahead)
        return self.errors(pose)

    def errors(self, pose: NDArray[np.float64]) -> PathErrors:
        """Errors of ``pose`` ``(3,)`` against the path pose at the current projection."""
        ref = self.path.pose_at(self.s)
        dx, dy = pose[0] - ref[0], pose[1] - ref[1]
        lateral = -np.sin(ref[2]) * dx + np.cos(ref[2]) * dy
        return PathErrors(
            index=self.index,
            s=self.s,
            lateral=float(lateral),
            heading=float(wrap_angle(pose[2] - ref[2])),
        )

    def lookahead(self, pose: NDArray[np.float64], count: int, spacing: float) -> NDArray[np.float64]:
        """``(count, 4)`` path points ahead of the projection, in the system frame of ``pose``.

        Each row is ``[x (m), y (m), sin(dyaw), cos(dyaw)]`` with ``dyaw`` the path yaw relative to
        the system yaw; points beyond the end repeat the end pose.
        """
        s = self.s + spacing * np.arange(1, count + 1)
        pts = self.path.pose_at(s)
        return to_frame(pose, pts)


def to_frame(pose: NDArray[np.float64], points: NDArray[np.float64]) -> NDArray[np.float64]:
    """Express poses ``(K, 3)`` in the frame of ``pose`` ``(3,)``: rows ``[x, y, sin, cos]``."""
    c, s = np.cos(pose[2]), np.sin(pose[2])
    dx = points[:, 0] - pose[0]
    dy = points[:, 1] - pose[1]
    dyaw = points[:, 2] - pose[2]
    out = np.empty((len(points), 4))  # column by column: cheaper than np.stack for a few points
    out[:, 0] = c * dx + s * dy
    out[:, 1] = -s * dx + c * dy
    out[:, 2] = np.sin(dyaw)
    out[:, 3] = np.cos(dyaw)
    return out
