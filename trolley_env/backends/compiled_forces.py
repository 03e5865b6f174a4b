"""The force model of :mod:`trolley_env.backends.queue_dynamics`, compiled with numba, and the contact gate.

:func:`substep` is all a physics step computes between PyBullet's calls: the chain's generalized forces
(drives, tyres, rolling resistance, couplings, ``tau = J^T F``) written into ``tau``, and whether the system is
near enough an obstacle for PyBullet's contact query to be worth asking (:func:`clearance`).
:func:`control_period` runs whole physics steps, PyBullet's calls included, through its C API
(:mod:`~trolley_env.backends.bullet_capi`). :class:`~trolley_env.backends.physics_loop.CompiledQueueDynamics`
holds the arrays; the scalar :class:`~queue_dynamics.QueueDynamics` stays the reference that
``tests/test_compiled_forces.py`` compares it with.

Same results, on any x86-64 CPU:

* every function repeats the reference's floating-point operations in the reference's order (Python
  evaluates left to right; numba without ``fastmath`` neither reassociates nor fuses multiply-adds; the
  tests check the LLVM IR and the host assembly for it, and a ``NUMBA_CPU_NAME=generic`` compile against
  the host's, bit for bit);
* ``math.hypot`` is CPython's own algorithm (:func:`py_hypot`: Dekker products, no FMA), not libm's
  ``hypot``, which differs from it in the last bit for ~0.2 % of inputs;
* the builtin ``sum()`` of the trolleys' forces is a plain running sum up to CPython 3.11 and Neumaier's
  compensated sum from 3.12 on; :func:`_sum_add` does what the running interpreter does;
* ``sin``, ``cos`` and ``sqrt`` are the same libm calls and IEEE square root as CPython's ``math``.

So the forces are the reference's bit for bit (the ``hypot`` and ``sum`` replicas were checked against
CPython 3.10 to 3.13). ``error_model="numpy"``: no division-by-zero checks (none can occur with the
positive parameters the config enforces).

Compile: ``cache=True``; the first process on a machine compiles (~10 s on the 2-core development machine,
silently) and writes the cache beside this file or in ``NUMBA_CACHE_DIR``; later processes load it (~0.5 s).
Without a writable cache directory each process compiles for itself. The backend does either when it builds a
world, so no physics step waits for it. numba checks a cached function against its own file only: the kernels
and the loop that inlines them share this file, so an edit to any of them recompiles all.

Array layouts: ``joint`` (2 N + 8,) the joint coordinates and rates interleaved, as PyBullet reports them,
``[q_0, qd_0, q_1, qd_1, ...]``; ``params`` the ``P_*`` entries then the N trolley
offsets; ``state`` the ``S_*`` entries (command, two drives of ``D_*`` entries each), then the N - 1
fastener slips and the N - 1 coupling tensions; ``obstacles`` (M, 7) rows ``[kind, x, y, cos yaw, sin yaw,
half_x, half_y]``, kind 0 a box, 1 a cylinder of radius ``half_x``
(:func:`~trolley_env.backends.pybullet_scene.footprints`).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from trolley_env.backends.bullet_capi import (
    F_ACTUAL_STATE,
    F_CAN_SUBMIT,
    F_CONTROL_INIT,
    F_SET_TORQUE,
    F_STATE_INIT,
    F_STATUS_TYPE,
    F_STEP_INIT,
    F_SUBMIT,
    L_BODY,
    L_DOFS,
    L_STATE_OK,
    L_TORQUE_MODE,
    call_i_p,
    call_i_pid,
    call_i_pppppppp,
    call_p_p,
    call_p_pi,
    call_p_pii,
    call_p_pp,
    load_f64,
)
from trolley_env.backends.pybullet_scene import CYLINDER_SHAPE
from trolley_env.compiled import jit as _jit

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

#: ``params`` entries (the drives share one robot config).
(P_DT, P_HALF_TRACK, P_GAIN, P_INTEGRAL_RATIO, P_FORCE_MAX, P_LAT_DAMPING, P_LAT_STIFFNESS, P_GRIP, P_ROLLING,
 P_EPS2, P_HALF_PLAY, P_STIFFNESS, P_DAMPING, P_HOLDING, P_ROBOT1_OFFSET, P_ROBOT_HX, P_ROBOT_HY, P_TROLLEY_HX,
 P_TROLLEY_HY, P_COMPENSATED_SUM, P_OFFSETS) = range(21)
#: One drive's entries in ``state``: wheel-speed error integrals, bristle, last lateral speed and force, wheels.
D_INTEGRAL, D_BRISTLE, D_LATERAL_SPEED, D_LATERAL_FORCE, D_WHEELS, D_SIZE = 0, 2, 3, 4, 5, 7
#: ``state`` entries: chassis-frame command ``(v0, w0, v1, w1)``, the two drives, then slips and tensions.
S_COMMAND, S_DRIVE0, S_DRIVE1, S_COUPLINGS = 0, 4, 4 + D_SIZE, 4 + 2 * D_SIZE
_VELTKAMP = 134217729.0  # 2 ** 27 + 1
_DBL_MIN = 2.2250738585072014e-308


@_jit
def _product(x: float, y: float) -> tuple[float, float]:
    """``x * y`` and its exact rounding error (Dekker's mul12, no FMA)."""
    t = x * _VELTKAMP
    xh = t - (t - x)
    xl = x - xh
    t = y * _VELTKAMP
    yh = t - (t - y)
    yl = y - yh
    p = xh * yh
    q = xh * yl + xl * yh
    z = p + q
    return z, p - z + q + xl * yl


@_jit
def _add_square(csum: float, frac1: float, frac2: float, hi: float, lo: float) -> tuple[float, float, float]:
    """One term ``hi + lo`` into CPython's compensated sum of squares (``dl_fast_sum``, ``|csum| >= |hi|``)."""
    total = csum + hi
    return total, frac1 + lo, frac2 + ((csum - total) + hi)


@_jit
def py_hypot(a: float, b: float) -> float:
    """CPython's ``math.hypot(a, b)`` (``vector_norm``), bit for bit for normal (non-subnormal) floats."""
    x, y = abs(a), abs(b)
    top = 0.0
    if x > top:
        top = x
    if y > top:
        top = y
    if math.isinf(top) or top == 0.0:
        return top
    if math.isnan(x) or math.isnan(y):
        return math.nan
    factor = 1.0
    if math.frexp(top)[1] < -1023:  # CPython rescales subnormals first
        x, y, top, factor = x / _DBL_MIN, y / _DBL_MIN, top / _DBL_MIN, _DBL_MIN
    scale = math.ldexp(1.0, -math.frexp(top)[1])
    x, y = x * scale, y * scale
    hi, lo = _product(x, x)
    csum, frac1, frac2 = _add_square(1.0, 0.0, 0.0, hi, lo)
    hi, lo = _product(y, y)
    csum, frac1, frac2 = _add_square(csum, frac1, frac2, hi, lo)
    h = math.sqrt(csum - 1.0 + (frac1 + frac2))
    hi, lo = _product(-h, h)
    csum, frac1, frac2 = _add_square(csum, frac1, frac2, hi, lo)
    h += (csum - 1.0 + (frac1 + frac2)) / (2.0 * h)  # differential correction
    return factor * (h / scale)


@_jit
def _sum_add(total: float, compensation: float, x: float, compensated: bool) -> tuple[float, float]:
    """One float into CPython's builtin ``sum()``: a plain running sum, or from 3.12 on Neumaier's."""
    if not compensated:
        return total + x, compensation
    t = total + x
    compensation += (total - t) + x if abs(total) >= abs(x) else (x - t) + total
    return t, compensation


@_jit
def _sum_total(total: float, compensation: float) -> float:
    """The end of :func:`_sum_add`'s sum (CPython 3.12+ adds a finite, nonzero compensation)."""
    return total + compensation if compensation != 0.0 and math.isfinite(compensation) else total


@_jit
def _wheel(p: FloatArray, st: FloatArray, index: int, error: float, side: float) -> tuple[float, float, bool]:
    """One wheel of :meth:`DriveModel.force`: traction, its share of the lateral force, sliding."""
    integral = st[index] + error * p[P_DT]
    f_long = p[P_GAIN] * (error + p[P_INTEGRAL_RATIO] * integral)
    if abs(f_long) > p[P_FORCE_MAX]:
        f_long = math.copysign(p[P_FORCE_MAX], f_long)
    else:
        st[index] = integral
    total = py_hypot(f_long, side)
    if total > p[P_GRIP]:
        scale = p[P_GRIP] / total
        return f_long * scale, side * scale, True
    return f_long, side, False


@_jit
def _drive(
    p: FloatArray, st: FloatArray, base: int, command: int, yaw: float, vx: float, vy: float, yaw_rate: float
) -> tuple[float, float, float]:
    """:meth:`DriveModel.force` with its state at ``st[base:]`` and its command at ``st[command:]``."""
    v_cmd, w_cmd = st[command], st[command + 1]
    c, s = math.cos(yaw), math.sin(yaw)
    forward = vx * c + vy * s
    lateral = -vx * s + vy * c
    hb = p[P_HALF_TRACK]
    error_left = (v_cmd - w_cmd * hb) - (forward - yaw_rate * hb)
    error_right = (v_cmd + w_cmd * hb) - (forward + yaw_rate * hb)
    bristle = st[base + D_BRISTLE] + lateral * p[P_DT]
    side = -0.5 * (p[P_LAT_DAMPING] * lateral + p[P_LAT_STIFFNESS] * bristle)
    f_lat = 0.0
    left, share, slid_left = _wheel(p, st, base + D_INTEGRAL, error_left, side)
    f_lat += share
    right, share, slid_right = _wheel(p, st, base + D_INTEGRAL + 1, error_right, side)
    f_lat += share
    st[base + D_BRISTLE] = -f_lat / p[P_LAT_STIFFNESS] if slid_left or slid_right else bristle
    st[base + D_LATERAL_SPEED], st[base + D_LATERAL_FORCE] = lateral, f_lat
    st[base + D_WHEELS], st[base + D_WHEELS + 1] = left, right
    f_long = left + right
    return f_long * c - f_lat * s, f_long * s + f_lat * c, (right - left) * hb


@_jit
def _coupling(p: FloatArray, st: FloatArray, j: int, m: int, extension: float, rate: float) -> float:
    """:meth:`CouplingModel.force` of coupling ``j`` of ``m``."""
    slip = st[S_COUPLINGS + j]
    elastic = extension - slip
    if elastic > p[P_HALF_PLAY]:
        tension = p[P_STIFFNESS] * (elastic - p[P_HALF_PLAY]) + p[P_DAMPING] * rate
    elif elastic < -p[P_HALF_PLAY]:
        tension = p[P_STIFFNESS] * (elastic + p[P_HALF_PLAY]) + p[P_DAMPING] * rate
    else:
        tension = 0.0
    if tension > p[P_HOLDING]:
        st[S_COUPLINGS + j] = slip + (tension - p[P_HOLDING]) / p[P_STIFFNESS]
        tension = p[P_HOLDING]
    elif tension < -p[P_HOLDING] and slip > 0.0:
        back = (-p[P_HOLDING] - tension) / p[P_STIFFNESS]
        if not back < slip:  # Python's min(slip, back)
            back = slip
        st[S_COUPLINGS + j] = slip - back
        tension += p[P_STIFFNESS] * back
    st[S_COUPLINGS + m + j] = tension
    return tension


@_jit
def generalized_forces(q: FloatArray, qd: FloatArray, p: FloatArray, st: FloatArray, tau: FloatArray) -> None:
    """:meth:`QueueDynamics.generalized_forces` (with :func:`jacobian_transpose`) into ``tau`` (N + 4,)."""
    n = tau.size - 4
    yaw0, r0, vx0, vy0 = q[2], qd[2], qd[0], qd[1]
    queue_yaw = yaw0 + math.pi + q[3]
    queue_rate = r0 + qd[3]
    ce, se = math.cos(queue_yaw), math.sin(queue_yaw)
    slide = slide_rate = 0.0
    for k in range(1, n):  # robot 1 first: the reference's sums, in its order
        slide += q[3 + k]
        slide_rate += qd[3 + k]
    s1 = p[P_ROBOT1_OFFSET] + slide
    f0x, f0y, t0 = _drive(p, st, S_DRIVE0, S_COMMAND, yaw0, vx0, vy0, r0)
    f1x, f1y, t1 = _drive(
        p, st, S_DRIVE1, S_COMMAND + 2, queue_yaw + q[n + 3], vx0 + slide_rate * ce - s1 * queue_rate * se,
        vy0 + slide_rate * se + s1 * queue_rate * ce, queue_rate + qd[n + 3],
    )
    moment = t1 + s1 * (f1y * ce - f1x * se)
    sum_fx = sum_fy = slide = slide_rate = comp_x = comp_y = 0.0  # sum(trolley_fx), sum(trolley_fy)
    compensated = p[P_COMPENSATED_SUM] != 0.0
    for k in range(n):  # rolling resistance at each trolley centre, opposing its velocity
        if k:
            slide += q[3 + k]
            slide_rate += qd[3 + k]
        s = p[P_OFFSETS + k] + slide
        vx = vx0 + slide_rate * ce - s * queue_rate * se
        vy = vy0 + slide_rate * se + s * queue_rate * ce
        c = -p[P_ROLLING] / math.sqrt(vx * vx + vy * vy + p[P_EPS2])
        fx, fy = c * vx, c * vy
        if k:
            sum_fx, comp_x = _sum_add(sum_fx, comp_x, fx, compensated)
            sum_fy, comp_y = _sum_add(sum_fy, comp_y, fy, compensated)
        else:  # sum() starts from the int 0
            sum_fx, sum_fy = 0.0 + fx, 0.0 + fy
        moment += s * (fy * ce - fx * se)
        if k:
            tau[3 + k] = fx * ce + fy * se  # its axial force, summed downstream below
    sum_fx, sum_fy = _sum_total(sum_fx, comp_x), _sum_total(sum_fy, comp_y)
    tau[0], tau[1], tau[2], tau[3] = f0x + f1x + sum_fx, f0y + f1y + sum_fy, t0 + moment, moment
    downstream = f1x * ce + f1y * se
    for k in range(n - 1, 0, -1):
        downstream += tau[3 + k]
        tau[3 + k] = downstream
    tau[n + 3] = t1
    for j in range(n - 1):
        tau[4 + j] += _coupling(p, st, j, n - 1, -q[4 + j], -qd[4 + j])


@_jit
def _gap(x: float, y: float, c: float, s: float, hx: float, hy: float, row: FloatArray, enough: float) -> float:
    """A lower bound (m) on the distance between a box (centre, yaw cos/sin, half sizes) and an obstacle row,
    <= 0 if they may overlap (how deep is not bounded).

    Box-box: a separating-axis gap over the four edge normals (each is <= the distance), the first that
    exceeds ``enough`` or else the largest; box-cylinder: the exact distance from the circle's centre to
    the box, less the radius.
    """
    dx, dy = row[1] - x, row[2] - y
    if row[0] == CYLINDER_SHAPE:
        ex = max(abs(dx * c + dy * s) - hx, 0.0)
        ey = max(abs(-dx * s + dy * c) - hy, 0.0)
        return math.sqrt(ex * ex + ey * ey) - row[5]
    oc, os_, ohx, ohy = row[3], row[4], row[5], row[6]
    gap = -math.inf
    for ux, uy in ((oc, os_), (-os_, oc), (c, s), (-s, c)):  # the obstacle's own normals first (walls)
        reach = hx * abs(c * ux + s * uy) + hy * abs(-s * ux + c * uy)
        reach += ohx * abs(oc * ux + os_ * uy) + ohy * abs(-os_ * ux + oc * uy)
        gap = max(gap, abs(dx * ux + dy * uy) - reach)
        if gap > enough:
            break
    return gap


@_jit
def clearance(q: FloatArray, p: FloatArray, obstacles: FloatArray, enough: float) -> float:
    """A lower bound (m) on the distance from the system's boxes at joint coordinates ``q`` to the obstacles
    (<= 0 if they may overlap).

    Returns early, with a bound <= ``enough``, once some box may be within ``enough``; above ``enough`` the
    bound need not be the tightest. ``inf`` with no obstacles.
    All shapes are vertical prisms overlapping in height, so the planar distance is the 3-D one.
    """
    n = q.size - 4
    queue_yaw = q[2] + math.pi + q[3]
    ce, se = math.cos(queue_yaw), math.sin(queue_yaw)
    yaw1 = queue_yaw + q[n + 3]
    best = math.inf
    slide = 0.0
    for body in range(n + 2):  # robot 0, trolleys 1..N, robot 1
        if body == 0:
            x, y, c, s, hx, hy = q[0], q[1], math.cos(q[2]), math.sin(q[2]), p[P_ROBOT_HX], p[P_ROBOT_HY]
        else:
            if 1 < body <= n:
                slide += q[2 + body]
            axial = p[P_OFFSETS + body - 1] + slide if body <= n else p[P_ROBOT1_OFFSET] + slide
            x, y, c, s = q[0] + axial * ce, q[1] + axial * se, ce, se
            hx, hy = p[P_TROLLEY_HX], p[P_TROLLEY_HY]
            if body > n:
                c, s, hx, hy = math.cos(yaw1), math.sin(yaw1), p[P_ROBOT_HX], p[P_ROBOT_HY]
        for i in range(obstacles.shape[0]):
            best = min(best, _gap(x, y, c, s, hx, hy, obstacles[i], enough))
            if best <= enough:
                return best
    return best


@_jit
def forces(joint: FloatArray, p: FloatArray, st: FloatArray, tau: FloatArray) -> None:
    """:func:`generalized_forces` at ``joint = [q_0, qd_0, q_1, qd_1, ...]`` (2 N + 8,)."""
    generalized_forces(joint[0::2], joint[1::2], p, st, tau)


@_jit
def substep(
    joint: FloatArray, p: FloatArray, st: FloatArray, tau: FloatArray, obstacles: FloatArray, slack: float
) -> bool:
    """One physics step's generalized forces into ``tau`` at ``joint`` (as in :func:`forces`); True if an
    obstacle may be within ``slack`` (m) of the system."""
    generalized_forces(joint[0::2], joint[1::2], p, st, tau)
    return clearance(joint[0::2], p, obstacles, slack) <= slack


@_jit
def control_period(
    functions: IntArray,
    handle: int,
    link: IntArray,
    steps: int,
    stop_near: bool,
    joint: FloatArray,
    pointers: IntArray,
    p: FloatArray,
    st: FloatArray,
    tau: FloatArray,
    obstacles: FloatArray,
    slack: float,
) -> tuple[int, bool]:
    """Up to ``steps`` physics steps through PyBullet's C API (:mod:`~trolley_env.backends.bullet_capi`): per
    step, read the joint states into ``joint``, :func:`substep` into ``tau``, write
    ``tau`` as joint torques, step. Returns ``(steps made, whether the last one was near an obstacle)``; with
    ``stop_near`` it returns right after a near step, for the caller's contact query. ``(-1, False)``: the
    connection cannot take commands, ``(-2, False)``: a joint-state request failed (no step made then).

    ``functions``, ``link``: :class:`~bullet_capi.CApi` and :class:`~bullet_capi.Connection`; ``handle`` the
    client handle; ``pointers`` (:data:`~bullet_capi.POINTERS_SIZE`,) scratch for the state arrays' addresses.
    The requests and their order are pybullet's own ``getJointStates``, ``setJointMotorControlArray(TORQUE_CONTROL)``
    and ``stepSimulation``; the joint states are read from the request's state arrays at the joints' indices, as
    ``b3GetJointState`` does.
    """
    body, torque_mode, n = np.int32(link[L_BODY]), np.int32(link[L_TORQUE_MODE]), tau.shape[0]
    if call_i_p(functions[F_CAN_SUBMIT], handle) == 0:
        return -1, False
    q_out, qd_out = pointers[0:1].ctypes.data, pointers[1:2].ctypes.data  # where b3GetStatusActualState writes
    for k in range(steps):
        status = call_p_pp(functions[F_SUBMIT], handle, call_p_pi(functions[F_STATE_INIT], handle, body))
        if call_i_p(functions[F_STATUS_TYPE], status) != link[L_STATE_OK] or (
            call_i_pppppppp(functions[F_ACTUAL_STATE], status, 0, 0, 0, 0, q_out, qd_out, 0) == 0
        ):
            return -2, False
        q, qd = pointers[0], pointers[1]
        for j in range(n):  # b3GetJointState's reads: actualStateQ[qIndex], actualStateQdot[uIndex]
            joint[2 * j] = load_f64(q, link[L_DOFS + n + j])
            joint[2 * j + 1] = load_f64(qd, link[L_DOFS + j])
        near = substep(joint, p, st, tau, obstacles, slack)
        command = call_p_pii(functions[F_CONTROL_INIT], handle, body, torque_mode)
        for j in range(n):
            call_i_pid(functions[F_SET_TORQUE], command, np.int32(link[L_DOFS + j]), tau[j])
        call_p_pp(functions[F_SUBMIT], handle, command)
        call_p_pp(functions[F_SUBMIT], handle, call_p_p(functions[F_STEP_INIT], handle))
        if near and stop_near:
            return k + 1, True
    return steps, False
