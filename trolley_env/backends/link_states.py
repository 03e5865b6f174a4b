"""The robots' measurement after a control period, read through PyBullet's C API in one compiled call.

:meth:`PyBulletBackend._measure <trolley_env.backends.pybullet_sim.PyBulletBackend>` asks
``pybullet.getLinkStates(body, [leader, follower], 1, 1)`` and turns the two link frames into the travel-frame
state ``[x0, y0, th0, x1, y1, th1]`` and velocity ``[v0, w0, v1, w1]`` (the leader faces backward). :func:`measure`
makes the same request through the C API (:mod:`~trolley_env.backends.bullet_capi`: a state request with link
velocities and forward kinematics, a submit, one ``b3GetLinkState`` per link) and the same floating-point
operations in the same order, with the same libm ``atan2``, ``sin`` and ``cos`` and Python's float remainder
(numba's ``%`` on floats is CPython's), so both give the same measurement bit for bit
(``tests/test_compiled_forces.py`` compares whole episodes both ways). The :class:`~physics_loop.CLoop` calls it
right after the period's last physics step, where the Python path calls ``getLinkStates``.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from trolley_env.backends.bullet_capi import (
    F_FORWARD_KINEMATICS,
    F_LINK_STATE,
    F_LINK_VELOCITY,
    F_STATE_INIT,
    F_STATUS_TYPE,
    F_SUBMIT,
    L_BODY,
    L_FOLLOWER,
    L_LEADER,
    L_STATE_OK,
    LINK_STATE_SIZE,
    LS_ANGULAR_VELOCITY,
    LS_FRAME_ORIENTATION,
    LS_FRAME_POSITION,
    LS_LINEAR_VELOCITY,
    call_i_p,
    call_i_pi,
    call_i_ppip,
    call_p_pi,
    call_p_pp,
)
from trolley_env.compiled import jit

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
#: Entries of :func:`measure`'s output: the state (6), then the velocity (4).
MEASURED_SIZE = 10


@jit
def _wrap(angle: float) -> float:
    """``pybullet_sim._wrap``: :func:`trolley_env.model.wrap_angle` of one angle (rad)."""
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


@jit
def _yaw(ls: FloatArray) -> float:
    """``pybullet_sim._yaw`` of the link frame's ``(x, y, z, w)`` orientation in the link state ``ls``."""
    x, y = ls[LS_FRAME_ORIENTATION], ls[LS_FRAME_ORIENTATION + 1]
    z, w = ls[LS_FRAME_ORIENTATION + 2], ls[LS_FRAME_ORIENTATION + 3]
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


@jit
def _robot(ls: FloatArray, backward: bool, out: FloatArray, i: int) -> None:
    """Robot ``i``'s pose into ``out[3 i : 3 i + 3]`` and its ``(v, w)`` into ``out[6 + 2 i : 8 + 2 i]``."""
    yaw = _yaw(ls)
    vx, vy = ls[LS_LINEAR_VELOCITY], ls[LS_LINEAR_VELOCITY + 1]
    out[3 * i], out[3 * i + 1] = ls[LS_FRAME_POSITION], ls[LS_FRAME_POSITION + 1]
    if backward:
        out[3 * i + 2], out[6 + 2 * i] = _wrap(yaw + math.pi), -(vx * math.cos(yaw) + vy * math.sin(yaw))
    else:
        out[3 * i + 2], out[6 + 2 * i] = _wrap(yaw), vx * math.cos(yaw) + vy * math.sin(yaw)
    out[7 + 2 * i] = ls[LS_ANGULAR_VELOCITY + 2]


@jit
def measure(functions: IntArray, handle: int, link: IntArray, scratch: FloatArray, out: FloatArray) -> int:
    """The robots' state and velocity into ``out`` (:data:`MEASURED_SIZE`,): 0, or -2 when the state request
    failed, -3 when a link state could not be read (``out`` unchanged then).

    ``functions``, ``link``: :class:`~bullet_capi.CApi` and :class:`~bullet_capi.Connection` (the measured
    links at ``L_LEADER``, ``L_FOLLOWER``); ``handle`` the client handle; ``scratch`` ``(2, LINK_STATE_SIZE)``
    for the two ``b3LinkState`` structs.
    """
    command = call_p_pi(functions[F_STATE_INIT], handle, np.int32(link[L_BODY]))
    call_i_pi(functions[F_LINK_VELOCITY], command, np.int32(1))
    call_i_pi(functions[F_FORWARD_KINEMATICS], command, np.int32(1))
    status = call_p_pp(functions[F_SUBMIT], handle, command)
    if call_i_p(functions[F_STATUS_TYPE], status) != link[L_STATE_OK]:
        return -2
    for i in range(2):
        index = np.int32(link[L_FOLLOWER if i else L_LEADER])
        if call_i_ppip(functions[F_LINK_STATE], handle, status, index, scratch[i].ctypes.data) == 0:
            return -3
    _robot(scratch[0], True, out, 0)
    _robot(scratch[1], False, out, 1)
    return 0


def scratch() -> FloatArray:
    """A ``scratch`` array for :func:`measure`."""
    return np.zeros((2, LINK_STATE_SIZE))
