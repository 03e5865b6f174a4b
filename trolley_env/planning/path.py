"""The reference path: a sequence of system poses with arc length and direction."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from trolley_env.model import wrap_angle
from trolley_env.planning import path_kernels as kernels


@dataclass(frozen=True, eq=False)
class Path:
    """A planned path for the system pose ``p = [alpha, beta, psi]``.

    Attributes:
        poses: ``(K, 3)`` poses ``(x m, y m, yaw rad)``, roughly evenly spaced.
        s: ``(K,)`` cumulative arc length (m), ``s[0] = 0``.
        direction: ``(K,)`` +1 driving forward (leader first), -1 reversing.
    """

    poses: NDArray[np.float64]
    s: NDArray[np.float64]
    direction: NDArray[np.int8]

    def __post_init__(self) -> None:
        poses = np.asarray(self.poses, dtype=float)
        if poses.ndim != 2 or poses.shape[1] != 3 or len(poses) < 2:
            raise ValueError(f"Path.poses must have shape (K >= 2, 3), got {poses.shape}")
        if np.asarray(self.s).shape != (len(poses),) or np.asarray(self.direction).shape != (len(poses),):
            raise ValueError("Path.s and Path.direction must have one entry per pose")
        for name in ("poses", "s", "direction"):
            arr = np.array(getattr(self, name))
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        object.__setattr__(self, "_unwrapped_yaw", np.unwrap(self.poses[:, 2]))
        # each segment's vector and squared length, for project() (the same values it computed per call)
        sx, sy = np.diff(self.poses[:, 0]), np.diff(self.poses[:, 1])
        segments = np.array([sx, sy, np.maximum(sx * sx + sy * sy, 1e-18)])
        table = np.array([self.s, self.poses[:, 0], self.poses[:, 1], self._unwrapped_yaw])
        for arr in (segments, table):
            arr.setflags(write=False)
        object.__setattr__(self, "segments", segments)  #: (3, K - 1) for :mod:`path_kernels`
        object.__setattr__(self, "table", table)  #: (4, K) for :mod:`path_kernels`

    @classmethod
    def from_poses(cls, poses: NDArray[np.float64], direction: NDArray[np.int8] | None = None) -> Path:
        """A path through ``poses`` ``(K, 3)``, arc length from the xy polyline."""
        poses = np.asarray(poses, dtype=float)
        steps = np.hypot(*np.diff(poses[:, :2], axis=0).T)
        s = np.concatenate([[0.0], np.cumsum(steps)])
        if direction is None:
            direction = np.ones(len(poses), dtype=np.int8)
        return cls(poses, s, np.asarray(direction, dtype=np.int8))

    @property
    def length(self) -> float:
        """Total arc length (m)."""
        return float(self.s[-1])

    def nearest_index(self, xy: NDArray[np.float64], start: int = 0, window: int | None = None) -> int:
        """Index of the pose nearest to ``xy`` (m), searching ``[start, start + window)``."""
        stop = len(self.poses) if window is None else min(len(self.poses), start + window)
        d = np.sum((self.poses[start:stop, :2] - np.asarray(xy)[:2]) ** 2, axis=1)
        return start + int(np.argmin(d))

    def project(self, xy: NDArray[np.float64], start: int = 0, window: int | None = None) -> tuple[int, float]:
        """Project ``xy`` (m) onto the path's segments ``[start, start + window)``: ``(segment, s)``.

        Returns the index ``i`` of the nearest segment (from pose ``i`` to ``i + 1``) and the arc length
        ``s`` (m) of the foot point on it, clamped to the segment, so ``s`` moves continuously with ``xy``
        (the nearest *pose*'s arc length jumps by the waypoint spacing).
        """
        start, stop = self.segment_window(start, window)
        return kernels.project(self.table, self.segments, float(xy[0]), float(xy[1]), start, stop)

    def segment_window(self, start: int, window: int | None) -> tuple[int, int]:
        """The segments ``[start, stop)`` that :meth:`project` searches for ``start`` and ``window``: clamped to
        the path, at least one."""
        last = len(self.poses) - 1
        stop = last if window is None else min(last, start + window)
        start = min(max(start, 0), last - 1)
        return start, max(stop, start + 1)

    def pose_at(self, s: float | NDArray[np.float64]) -> NDArray[np.float64]:
        """Poses at arc length(s) ``s`` (m), linear in xy and in wrapped yaw, clamped to the ends."""
        if isinstance(s, float) and math.isfinite(s):  # one arc length (the hot path): np.interp's arithmetic
            return np.array(kernels.pose_at(self.table, s))
        s_arr = np.minimum(np.maximum(np.asarray(s, dtype=float), 0.0), self.length)  # np.clip, cheaper
        out = np.empty((*s_arr.shape, 3))  # filled column by column: np.stack costs more than the interps
        out[..., 0] = np.interp(s_arr, self.s, self.poses[:, 0])
        out[..., 1] = np.interp(s_arr, self.s, self.poses[:, 1])
        out[..., 2] = wrap_angle(np.interp(s_arr, self.s, self._unwrapped_yaw))
        return out


def load_kernels() -> None:
    """Load the compiled geometry :class:`Path`'s methods call (:meth:`Path.project`, :meth:`Path.pose_at`)
    now, from numba's cache or by compiling it (~0.4 s in a fresh process), so that no control step pays for
    it: the env does at construction, the MPC tracker at its own (a controller used without an env)."""
    path = Path.from_poses(np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]]))
    path.project(np.zeros(2))
    path.pose_at(0.5)
