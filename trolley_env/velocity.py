"""Robot velocities from poses: a filtered finite difference, for motion capture (which gives none).

The real backend always uses it; the simulation uses it when
``config.observation.velocity_source == "pose_estimate"``, so a policy sees the same signal in both.

Both robots are estimated in the *travel frame* (DESIGN.md 1): the speed is the displacement
projected on the travel heading ``theta_i``. The leader's chassis faces backward
(``theta_0 = chassis_yaw_0 + pi``, see :func:`state_from_chassis_poses`), so a leader driving its
chassis backward, a negative chassis ``linear.x``, has a positive travel speed ``v0``; yaw rates are
the same in both frames.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from trolley_env import model

FloatArray = NDArray[np.float64]

#: poses closer in time than this (s) count as the same sample: the estimate is held
MIN_INTERVAL_S = 1e-4


def state_from_chassis_poses(poses: ArrayLike, faces_backward: Sequence[bool] = (True, False)) -> FloatArray:
    """Travel-frame state ``[x0, y0, th0, x1, y1, th1]`` (6,) from chassis poses (2, 3) ``(x m, y m, yaw rad)``.

    ``faces_backward[i]`` flips robot ``i``'s heading by pi (the leader by default).
    """
    p = np.asarray(poses, dtype=float).reshape(2, 3)
    state = np.empty(6)
    for i in range(2):
        theta, _, _ = model.chassis_to_travel(float(p[i, 2]), 0.0, 0.0, faces_backward=bool(faces_backward[i]))
        state[3 * i : 3 * i + 3] = (p[i, 0], p[i, 1], theta)
    return state


class PoseVelocityEstimator:
    """``[v0, w0, v1, w1]`` (m/s, rad/s) from successive travel-frame states and their sample times.

    Each robot's raw estimate over the interval ``dt`` since its previous sample is
    ``v = (dx cos(th_mid) + dy sin(th_mid)) / dt`` and ``w = wrap(th - th_prev) / dt`` with
    ``th_mid`` the mid-interval heading; it is smoothed by a first-order low-pass filter with time
    constant ``tau_s`` (gain ``dt / (tau_s + dt)``; ``tau_s = 0``: no smoothing). A robot whose sample
    time did not advance (a dropped or repeated pose) keeps its estimate.

    Args:
        tau_s: filter time constant (s), >= 0.
    """

    def __init__(self, tau_s: float) -> None:
        if not (math.isfinite(tau_s) and tau_s >= 0):
            raise ValueError(f"tau_s must be a finite number >= 0, got {tau_s!r}")
        self.tau_s = float(tau_s)
        self._state: FloatArray | None = None
        self._times = np.zeros(2)
        self._velocity = np.zeros(4)

    @property
    def velocity(self) -> FloatArray:
        """The current estimate ``[v0, w0, v1, w1]`` (4,), a copy."""
        return self._velocity.copy()

    def reset(self, state: ArrayLike, times: float | ArrayLike) -> FloatArray:
        """Start from ``state`` (6,) sampled at ``times`` (s; one for both robots or (2,)); velocity zero."""
        self._state = model.finite_vector(state, 6, "state")
        self._times = np.broadcast_to(np.asarray(times, dtype=float), (2,)).copy()
        self._velocity = np.zeros(4)
        return self.velocity

    def update(self, state: ArrayLike, times: float | ArrayLike) -> FloatArray:
        """Add ``state`` (6,) sampled at ``times`` (s; scalar or per robot (2,)); return the estimate (4,)."""
        x = model.finite_vector(state, 6, "state")
        t = np.broadcast_to(np.asarray(times, dtype=float), (2,))
        if self._state is None:
            return self.reset(x, t)
        for i in range(2):
            dt = float(t[i] - self._times[i])
            if dt < MIN_INTERVAL_S:
                continue
            px, py, pth = self._state[3 * i : 3 * i + 3]
            cx, cy, cth = x[3 * i : 3 * i + 3]
            dth = float(model.wrap_angle(cth - pth))
            mid = pth + 0.5 * dth
            raw = np.array([((cx - px) * math.cos(mid) + (cy - py) * math.sin(mid)) / dt, dth / dt])
            gain = dt / (self.tau_s + dt)
            self._velocity[2 * i : 2 * i + 2] += gain * (raw - self._velocity[2 * i : 2 * i + 2])
            self._state[3 * i : 3 * i + 3] = (cx, cy, cth)
            self._times[i] = t[i]
        return self.velocity
