"""The env's per-step path geometry, compiled: projection onto the path, the errors there, the lookahead points.

Each function repeats, operation for operation, the numpy code it replaces (``tests/test_path_kernels.py``
keeps that code as the reference and compares bit for bit on random paths and poses):

* :func:`project` is :meth:`Path.project`'s vectorized foot points and ``argmin`` (the first minimum; a NaN
  wins, as in ``np.argmin``) as one loop; ``np.maximum``/``np.minimum`` keep a NaN, as here;
* :func:`pose_at` is ``np.interp``'s arithmetic (``xp[j] <= x < xp[j + 1]``; at a knot, and at the last, the
  knot's value; else ``slope * (x - xp[j]) + fp[j]``) for x, y and the unwrapped yaw, the yaw then wrapped
  as :func:`trolley_env.model.wrap_angle` does (numpy's float remainder is Python's);
* ``sin``, ``cos`` are libm's, whose bits numpy's float64 loops give on AVX2 and baseline x86-64 (the test
  checks it); an AVX-512 CPU has numpy loops of its own, which may round differently in the last bit. libm
  itself is not one function either: glibc picks its variant by CPU (with FMA or without: 156 of 200,000
  ``sin`` values differ in the last bit here), and the path these kernels read is sampled by numpy
  (``planning/curves.py``), so the path geometry may differ in its last bits between CPUs, as the rest of
  the env may (docs/reproducibility.md).

Array layouts: ``table`` (4, K) rows arc length, x, y, unwrapped yaw of the K path poses; ``segments``
(3, K - 1) rows the segment vectors' x and y and their squared lengths (floored at 1e-18).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from trolley_env.compiled import jit

FloatArray = NDArray[np.float64]
TWO_PI = 2.0 * math.pi


@jit
def wrap(angle: float) -> float:
    """:func:`trolley_env.model.wrap_angle` of one angle (rad)."""
    return (angle + math.pi) % TWO_PI - math.pi


@jit
def _interp(knots: FloatArray, values: FloatArray, j: int, x: float) -> float:
    """``np.interp(x, knots, values)`` with ``knots[j] <= x`` and ``j`` the last such knot (x within the knots)."""
    if j >= knots.shape[0] - 1 or knots[j] == x:
        return values[j]
    return (values[j + 1] - values[j]) / (knots[j + 1] - knots[j]) * (x - knots[j]) + values[j]


@jit
def pose_at(table: FloatArray, s: float) -> tuple[float, float, float]:
    """The path pose ``(x, y, yaw)`` (m, m, rad) at arc length ``s`` (m), clamped to the ends."""
    knots = table[0]
    x = min(max(s, 0.0), knots[knots.shape[0] - 1])
    j = np.searchsorted(knots, x, side="right") - 1
    return _interp(knots, table[1], j, x), _interp(knots, table[2], j, x), wrap(_interp(knots, table[3], j, x))


@jit
def project(table: FloatArray, segments: FloatArray, x: float, y: float, start: int, stop: int) -> tuple[int, float]:
    """The nearest of segments ``[start, stop)`` to ``(x, y)`` (m) and the arc length of the foot point on it."""
    best, best_t, best_d = start, 0.0, math.inf
    for i in range(start, stop):
        sx, sy = segments[0, i], segments[1, i]
        rx, ry = x - table[1, i], y - table[2, i]
        t = (rx * sx + ry * sy) / segments[2, i]
        t = t if t >= 0.0 or math.isnan(t) else 0.0
        t = t if t <= 1.0 or math.isnan(t) else 1.0
        gx, gy = rx - t * sx, ry - t * sy
        d = gx * gx + gy * gy
        if math.isnan(d):  # np.argmin returns the first NaN
            return i, table[0, i] + t * (table[0, i + 1] - table[0, i])
        if d < best_d:
            best, best_t, best_d = i, t, d
    return best, table[0, best] + best_t * (table[0, best + 1] - table[0, best])


@jit
def track(
    table: FloatArray, segments: FloatArray, pose: FloatArray, start: int, stop: int
) -> tuple[int, float, float, float]:
    """:func:`project` of ``pose`` (3,) and the errors there: ``(segment, s (m), lateral (m), heading (rad))``."""
    index, s = project(table, segments, pose[0], pose[1], start, stop)
    rx, ry, ryaw = pose_at(table, s)
    dx, dy = pose[0] - rx, pose[1] - ry
    lateral = -math.sin(ryaw) * dx + math.cos(ryaw) * dy
    return index, s, lateral, wrap(pose[2] - ryaw)


@jit
def window(index: int, back: int, ahead: int, poses: int) -> tuple[int, int]:
    """:meth:`Path.segment_window` ``(start, stop)`` of ``max(0, index - back)`` and ``back + ahead`` on a path of
    ``poses`` poses (:class:`~trolley_env.tracking.PathProgress`'s search window around segment ``index``)."""
    last = poses - 1
    start = max(0, index - back)
    stop = min(last, start + back + ahead)
    start = min(max(start, 0), last - 1)
    return start, max(stop, start + 1)


@jit
def track_state(
    table: FloatArray, segments: FloatArray, state: FloatArray, index: int, back: int, ahead: int, out: FloatArray
) -> int:
    """:func:`track` of the system pose of ``state`` (6,) in the :func:`window` around segment ``index``, and the
    state's geometry, into ``out`` (9,): ``[x (m), y (m), psi (rad), phi_0, phi_1 (rad), L (m), s (m),
    lateral (m), heading (rad)]``; returns the projection's segment.

    The geometry is :func:`trolley_env.model.pose_angles_distance`'s, operation for operation (the midpoint,
    ``psi = atan2``, the wrapped steering angles, ``np.hypot``: libm's calls, as numpy's and ``math``'s; the
    tests compare it with the model bit for bit).
    """
    x0, y0, th0, x1, y1, th1 = state[0], state[1], state[2], state[3], state[4], state[5]
    psi = math.atan2(y0 - y1, x0 - x1)
    out[0], out[1], out[2] = 0.5 * (x0 + x1), 0.5 * (y0 + y1), psi
    out[3], out[4], out[5] = wrap(th0 - psi), wrap(th1 - psi), np.hypot(x0 - x1, y0 - y1)
    start, stop = window(index, back, ahead, table.shape[1])
    segment, out[6], out[7], out[8] = track(table, segments, out[0:3], start, stop)
    return segment


@jit
def lookahead(out: FloatArray, table: FloatArray, pose: FloatArray, s: float, spacing: float) -> None:
    """Into ``out`` (K, 4): the path poses at ``s + spacing * (1 .. K)`` in the frame of ``pose`` (3,), rows
    ``[x (m), y (m), sin(dyaw), cos(dyaw)]`` (:func:`trolley_env.tracking.to_frame`)."""
    c, sn = math.cos(pose[2]), math.sin(pose[2])
    for k in range(out.shape[0]):
        px, py, yaw = pose_at(table, s + spacing * float(k + 1))
        dx, dy, dyaw = px - pose[0], py - pose[1], yaw - pose[2]
        out[k, 0] = c * dx + sn * dy
        out[k, 1] = -sn * dx + c * dy
        out[k, 2] = math.sin(dyaw)
        out[k, 3] = math.cos(dyaw)
