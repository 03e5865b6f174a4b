"""Where the system stands relative to its reference path: progress, errors, lookahead."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from trolley_env.model import wrap_angle
from trolley_env.planning import path_kernels as kernels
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
        """Move the projection to ``pose`` ``(3,)`` and return the errors there (:meth:`errors`, computed with
        the projection in one compiled call, :func:`path_kernels.track`: the same values)."""
        start, stop = self.path.segment_window(max(0, self.index - self.back), self.back + self.ahead)
        path = self.path
        self.index, self.s, lateral, heading = kernels.track(path.table, path.segments, _floats(pose), start, stop)
        return PathErrors(index=self.index, s=self.s, lateral=lateral, heading=heading)

    def follow(self, state: NDArray[np.float64]) -> tuple[NDArray[np.float64], PathErrors]:
        """:meth:`update` at the system pose of ``state`` (6,), with the state's geometry, in one compiled call
        (:func:`path_kernels.track_state`): ``(geometry (9,), errors)``, the geometry's rows ``[x, y, psi,
        phi_0, phi_1, L, s, lateral, heading]`` (m, rad), the values of :func:`trolley_env.model.pose_angles_distance`
        and :meth:`update` bit for bit."""
        state = _floats(state)
        if state.shape != (6,):
            raise ValueError(f"follow takes one state of shape (6,), got {state.shape}")
        out, path = np.empty(9), self.path
        self.index = kernels.track_state(path.table, path.segments, state, self.index, self.back, self.ahead, out)
        self.s, lateral, heading = out[6:].tolist()
        return out, PathErrors(index=self.index, s=self.s, lateral=lateral, heading=heading)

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
        out = np.empty((count, 4))
        kernels.lookahead(out, self.path.table, _floats(pose), self.s, spacing)  # to_frame(pose, path.pose_at(s + ...))
        return out


def _floats(pose: NDArray[np.float64]) -> NDArray[np.float64]:
    """``pose`` as a float64 array for the kernels (itself when it already is one)."""
    return pose if type(pose) is np.ndarray and pose.dtype == np.float64 else np.asarray(pose, dtype=float)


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


@dataclass(frozen=True)
class PursuitTracker:
    """A pure-pursuit path tracker for both robots: the simple reference command a learned residual refines.

    The path is the system pose's (the robots' midpoint). With the midpoint's projection at arc length ``s``,
    the queue is where it should be when its midpoint is on the path and its axis along the path's tangent,
    so the robots' targets are the path point ``lookahead`` (m) ahead, ``P(s + lookahead)``, moved by ``L/2``
    forward (the leader's) and backward (the follower's) along the tangent there (past the path's end:
    straight on along its final heading). Targets on the path itself, ``P(s +- L/2 + lookahead)``, put the
    midpoint on the chord inside every bend: the queue cut the corners and hit obstacles in 5 of 100 random
    halls (issue 17); with the tangent targets, none in the same 100. Each robot turns with the pure-pursuit
    yaw rate ``w = 2 v sin(alpha) / d`` (``alpha`` the target's bearing in the robot's frame, ``d`` its
    distance), at ``speed``, or at ``min_speed_fraction * speed`` while the target is behind it. It never
    stops: a learned residual on a tracker that stopped there found a deadlock at the safety filter's 50 deg
    boundary (both robots held at 50 deg, their targets behind them, nothing moving; issue 17).
    Commands are travel-frame ``[v0, w0, v1, w1]`` (m/s, rad/s), within ``v_max`` and ``w_max``.
    """

    v_max: float  #: m/s
    w_max: float  #: rad/s
    speed: float  #: cruise speed (m/s)
    lookahead: float = 0.6  #: m
    min_speed_fraction: float = 0.5  #: the speed while the target is behind, over ``speed`` (-)

    def command(self, state: NDArray[np.float64], path: Path, s: float, length: float) -> NDArray[np.float64]:
        """The command ``(4,)`` for the measured ``state`` (6,), the midpoint's arc length ``s`` and ``L`` (m)."""
        out = np.empty(4)
        at = s + self.lookahead
        px, py, yaw = path.pose_at(at)
        beyond = at - path.length
        if beyond > 0.0:
            px, py = px + beyond * math.cos(yaw), py + beyond * math.sin(yaw)
        for i, offset in enumerate((0.5 * length, -0.5 * length)):
            x, y, th = state[3 * i], state[3 * i + 1], state[3 * i + 2]
            tx, ty = px + offset * math.cos(yaw), py + offset * math.sin(yaw)
            d = max(math.hypot(tx - x, ty - y), 1e-6)
            alpha = float(wrap_angle(math.atan2(ty - y, tx - x) - th))
            v = min(self.speed, self.v_max) * (1.0 if abs(alpha) < 0.5 * math.pi else self.min_speed_fraction)
            w = 2.0 * v * math.sin(alpha) / d
            out[2 * i] = v
            out[2 * i + 1] = min(max(w, -self.w_max), self.w_max)
        return out
