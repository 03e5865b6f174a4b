"""The kinematic model of the two-robot trolley-queue system: the one copy, pure numpy.

Conventions (see ``DESIGN.md`` section 1):

* state ``x = [x0, y0, th0, x1, y1, th1]`` (m, m, rad), robot 0 leads, robot 1 follows;
* control ``u = [v0, w0, v1, w1]`` (m/s, rad/s);
* both robots are expressed in the *travel frame*: the leader physically faces backward, so its
  travel heading is ``th0 = chassis_yaw0 + pi`` and its travel speed ``v0 = -chassis_forward_speed0``;
* system pose ``p = [alpha, beta, psi]``: the robots' midpoint and ``psi = atan2(y0 - y1, x0 - x1)``;
* inter-robot distance ``L`` and steering angles ``phi_i = wrap(th_i - psi)``;
* steering barrier ``h_i = (phi_max^2 - phi_i^2) / 2`` (paper eq. 16).

The functions of a state accept a single state of shape ``(6,)`` or a batch of shape ``(B, 6)`` (and
controls ``(4,)`` / ``(B, 4)``) and return arrays of the matching leading shape, except
:func:`pose_angles_distance` and :func:`nominal_trolley_poses`, which take one state ``(6,)``, and
:func:`state_from_pose`, which builds one state from a system pose ``(3,)``.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]

#: Inter-robot distance for five nested trolleys (m) [IROS 2023].
L_REF_5_TROLLEYS = 1.98
#: Extra inter-robot distance per nested trolley (m): 8 trolleys -> 2.56 m [IROS 2023].
L_REF_PER_TROLLEY = 0.193


def wrap_angle(angle: ArrayLike) -> FloatArray | float:
    """Wrap angles (rad) to ``[-pi, pi)``."""
    if type(angle) is float:  # the hot path of one angle; the same operations on a Python float
        return (angle + math.pi) % (2.0 * math.pi) - math.pi
    wrapped = (np.asarray(angle, dtype=float) + np.pi) % (2.0 * np.pi) - np.pi
    return float(wrapped) if wrapped.ndim == 0 else wrapped


def reference_distance(n_trolleys: int) -> float:
    """Reference inter-robot distance ``L_ref(N) = 1.98 + 0.193 (N - 5)`` (m) for ``N`` trolleys."""
    if int(n_trolleys) != n_trolleys or n_trolleys < 1:
        raise ValueError(f"n_trolleys must be a positive integer, got {n_trolleys!r}")
    return L_REF_5_TROLLEYS + L_REF_PER_TROLLEY * (int(n_trolleys) - 5)


def finite_vector(value: ArrayLike, size: int, name: str) -> FloatArray:
    """``value`` as a float array of shape ``(size,)``; ``ValueError`` naming ``name`` otherwise.

    The one check that guards every entry point that moves robots (env actions, backend
    commands, safety-filter inputs) against NaN, infinities, wrong shapes and what is not a real number
    (strings, complex numbers, arrays of booleans: numpy would convert the strings, drop the imaginary part
    and read True as 1; a bool inside a list of numbers is numpy's int, and passes).
    """
    try:
        raw = np.asarray(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be {size} numbers, got {value!r}") from None
    if raw.dtype.kind not in "iuf":
        raise ValueError(f"{name} must be {size} real numbers, got {value!r} (dtype {raw.dtype})")
    arr = raw.astype(float, copy=False)
    if arr.shape != (size,):
        raise ValueError(f"{name} must have shape ({size},), got {arr.shape}")
    if not all(map(math.isfinite, arr.tolist())):  # np.isfinite(arr).all(), cheaper on a few entries
        raise ValueError(f"{name} must be finite, got {arr.tolist()}")
    return arr


def finite_floats(value: ArrayLike, size: int, name: str) -> list[float]:
    """:func:`finite_vector` as a list of Python floats; a fast path for a finite float32 or float64 ``(size,)``
    array (the hot path of every step). Anything else goes through ``finite_vector``, which raises its
    ``ValueError``: the same inputs pass, with the same values."""
    if type(value) is np.ndarray and value.shape == (size,) and value.dtype.char in "fd":
        floats: list[float] = value.tolist()  # a float32's value, exactly, as astype(float) gives it
        if all(map(math.isfinite, floats)):
            return floats
    return finite_vector(value, size, name).tolist()


def _state(x: ArrayLike) -> FloatArray:
    arr = np.asarray(x, dtype=float)
    if arr.shape[-1:] != (6,):
        raise ValueError(f"state must have shape (6,) or (B, 6), got {arr.shape}")
    return arr


def _control(u: ArrayLike) -> FloatArray:
    arr = np.asarray(u, dtype=float)
    if arr.shape[-1:] != (4,):
        raise ValueError(f"control must have shape (4,) or (B, 4), got {arr.shape}")
    return arr


def state_derivative(x: ArrayLike, u: ArrayLike) -> FloatArray:
    """Unicycle kinematics ``x_dot = B(x) u`` (paper eq. 6c), shape like ``x``."""
    x, u = _state(x), _control(u)
    th0, th1 = x[..., 2], x[..., 5]
    v0, w0, v1, w1 = u[..., 0], u[..., 1], u[..., 2], u[..., 3]
    return np.stack(
        [v0 * np.cos(th0), v0 * np.sin(th0), w0, v1 * np.cos(th1), v1 * np.sin(th1), w1], axis=-1
    )


def step(x: ArrayLike, u: ArrayLike, dt: float) -> FloatArray:
    """One explicit-Euler step ``x_{k+1} = x_k + B(x_k) u_k dt`` (paper eq. 4); headings wrapped."""
    nxt = _state(x) + state_derivative(x, u) * dt
    nxt[..., 2] = wrap_angle(nxt[..., 2])
    nxt[..., 5] = wrap_angle(nxt[..., 5])
    return nxt


def distance(x: ArrayLike) -> FloatArray | float:
    """Inter-robot distance ``L`` (m)."""
    x = _state(x)
    if x.ndim == 1:  # one state: Python floats, the same operations
        x0, y0, _, x1, y1, _ = x.tolist()
        return _distance(x0, y0, x1, y1)
    d = np.hypot(x[..., 0] - x[..., 3], x[..., 1] - x[..., 4])
    return float(d) if d.ndim == 0 else d


def _yaw(x0: float, y0: float, x1: float, y1: float) -> float:
    """:func:`queue_yaw` of one state in Python floats: ``math.atan2`` is the libm call numpy's baseline
    ``arctan2`` loop makes (bit for bit on AVX2 and older CPUs; numpy's AVX-512 loop may differ in the last ulps)."""
    return math.atan2(y0 - y1, x0 - x1)


# One state in Python floats (the env's and the shield's hot paths): the array code's operations, in its order.
def _distance(x0: float, y0: float, x1: float, y1: float) -> float:
    """:func:`distance` (m): ``np.hypot``, not ``math.hypot`` (they differ in the last bit)."""
    return float(np.hypot(x0 - x1, y0 - y1))


def _pose(x0: float, y0: float, x1: float, y1: float, psi: float) -> FloatArray:
    """:func:`system_pose` ``(3,)`` with the queue yaw ``psi`` (rad) already computed."""
    return np.array([0.5 * (x0 + x1), 0.5 * (y0 + y1), psi])


def _angles(th0: float, th1: float, psi: float) -> FloatArray:
    """:func:`steering_angles` ``(2,)`` (rad) with the queue yaw ``psi`` (rad) already computed."""
    return np.array([wrap_angle(th0 - psi), wrap_angle(th1 - psi)])


def queue_yaw(x: ArrayLike) -> FloatArray | float:
    """Queue direction ``psi = atan2(y0 - y1, x0 - x1)`` (rad), pointing from follower to leader."""
    x = _state(x)
    if x.ndim == 1:  # one state, without the arrays
        x0, y0, _, x1, y1, _ = x.tolist()
        return _yaw(x0, y0, x1, y1)
    psi = np.arctan2(x[..., 1] - x[..., 4], x[..., 0] - x[..., 3])
    return float(psi) if psi.ndim == 0 else psi


def system_pose(x: ArrayLike) -> FloatArray:
    """System pose ``p = [alpha, beta, psi]`` (m, m, rad), shape ``(3,)`` or ``(B, 3)``."""
    x = _state(x)
    if x.ndim == 1:  # one state, in Python floats (the env's hot path): the same operations
        x0, y0, _, x1, y1, _ = x.tolist()
        return _pose(x0, y0, x1, y1, _yaw(x0, y0, x1, y1))
    out = np.empty(x.shape[:-1] + (3,))  # column by column: cheaper than np.stack on the env's hot path
    out[..., 0] = 0.5 * (x[..., 0] + x[..., 3])
    out[..., 1] = 0.5 * (x[..., 1] + x[..., 4])
    out[..., 2] = queue_yaw(x)
    return out


def state_from_pose(pose: ArrayLike, length: float, phi: ArrayLike = (0.0, 0.0)) -> FloatArray:
    """Robot state for system pose ``[alpha, beta, psi]``, distance ``length`` and steering angles.

    The inverse of (:func:`system_pose`, :func:`distance`, :func:`steering_angles`).
    """
    alpha, beta, psi = (float(v) for v in np.asarray(pose, dtype=float).reshape(3))
    phi0, phi1 = (float(v) for v in np.asarray(phi, dtype=float).reshape(2))
    half = 0.5 * length
    c, s = np.cos(psi), np.sin(psi)
    return np.array(
        [
            alpha + half * c,
            beta + half * s,
            wrap_angle(psi + phi0),
            alpha - half * c,
            beta - half * s,
            wrap_angle(psi + phi1),
        ]
    )


def steering_angles(x: ArrayLike) -> FloatArray:
    """Steering angles ``phi_i = wrap(th_i - psi)`` (rad) of both robots, shape ``(2,)`` or ``(B, 2)``."""
    x = _state(x)
    if x.ndim == 1:  # one state, in Python floats (the env's and the shield's hot path): the same operations
        x0, y0, th0, x1, y1, th1 = x.tolist()
        return _angles(th0, th1, _yaw(x0, y0, x1, y1))
    psi = np.asarray(queue_yaw(x))
    return np.asarray(wrap_angle(x[..., [2, 5]] - psi[..., None]))  # both robots in one wrap


def pose_angles_distance(x: ArrayLike) -> tuple[FloatArray, FloatArray, float]:
    """:func:`system_pose` ``(3,)``, :func:`steering_angles` ``(2,)`` rad and :func:`distance` (m) of one state
    ``(6,)`` in one pass: the same operations on the same Python floats, so the same values bit for bit. The env's
    step computes them compiled (:meth:`~trolley_env.tracking.PathProgress.follow`), tested against this."""
    x = _state(x)
    if x.ndim != 1:
        raise ValueError(f"pose_angles_distance takes one state of shape (6,), got {x.shape}")
    x0, y0, th0, x1, y1, th1 = x.tolist()
    psi = _yaw(x0, y0, x1, y1)
    return _pose(x0, y0, x1, y1, psi), _angles(th0, th1, psi), _distance(x0, y0, x1, y1)


def queue_yaw_rate(x: ArrayLike, u: ArrayLike) -> FloatArray | float:
    """``psi_dot = (v0 sin(th0 - psi) - v1 sin(th1 - psi)) / L`` (rad/s)."""
    x, u = _state(x), _control(u)
    psi = np.asarray(queue_yaw(x))
    rate = (u[..., 0] * np.sin(x[..., 2] - psi) - u[..., 2] * np.sin(x[..., 5] - psi)) / np.asarray(
        distance(x)
    )
    return float(rate) if rate.ndim == 0 else rate


def distance_rate(x: ArrayLike, u: ArrayLike) -> FloatArray | float:
    """``L_dot = v0 cos(th0 - psi) - v1 cos(th1 - psi)`` (m/s)."""
    x, u = _state(x), _control(u)
    psi = np.asarray(queue_yaw(x))
    rate = u[..., 0] * np.cos(x[..., 2] - psi) - u[..., 2] * np.cos(x[..., 5] - psi)
    return float(rate) if rate.ndim == 0 else rate


def barrier(x: ArrayLike, phi_max: float) -> FloatArray:
    """Steering barriers ``h_i = (phi_max^2 - phi_i^2) / 2`` (rad^2), shape ``(2,)`` or ``(B, 2)``."""
    phi = steering_angles(x)
    return 0.5 * (phi_max**2 - phi**2)


def barrier_rate(x: ArrayLike, u: ArrayLike) -> FloatArray:
    """``h_i_dot = -phi_i (w_i - psi_dot)`` (rad^2/s) for both robots, shape ``(2,)`` or ``(B, 2)``.

    This is the corrected form of the paper's eqs. 21-23 (DESIGN.md 3.4): the printed signs hold for
    the follower only.
    """
    u = _control(u)
    phi = steering_angles(x)
    psi_dot = np.asarray(queue_yaw_rate(x, u))[..., None]
    w = np.stack([u[..., 1], u[..., 3]], axis=-1)
    return -phi * (w - psi_dot)


def cbf_rows(x: ArrayLike) -> FloatArray:
    """Rows ``A_i`` of the CBF conditions ``A_i u <= gamma h_i`` (``h_i_dot = -A_i u``).

    Returns shape ``(2, 4)`` (or ``(B, 2, 4)``): row ``i`` is robot ``i``'s condition, its columns
    ``[v0, w0, v1, w1]``. Columns 0-1 are robot 0's share, columns 2-3 robot 1's (eqs. 28-31).
    """
    x = _state(x)
    phi = steering_angles(x)
    psi = np.asarray(queue_yaw(x))
    length = np.asarray(distance(x))
    s0 = np.sin(x[..., 2] - psi) / length
    s1 = np.sin(x[..., 5] - psi) / length
    rows = np.zeros(x.shape[:-1] + (2, 4))
    for i in range(2):
        p = phi[..., i]
        rows[..., i, 0] = -p * s0
        rows[..., i, 2] = p * s1
        rows[..., i, 1 + 2 * i] = p
    return rows


def distance_error_sq(x: ArrayLike, l_ref: float) -> FloatArray | float:
    """CLF error ``e = L^2 - L_ref^2`` (m^2) of paper eq. 10."""
    x = _state(x)
    e = (x[..., 0] - x[..., 3]) ** 2 + (x[..., 1] - x[..., 4]) ** 2 - l_ref**2
    return float(e) if e.ndim == 0 else e


def turning_radius(length: float, phi: float) -> float:
    """Radius (m) of the midpoint's steady turn with both robots at steering angle ``phi`` (rad).

    In a steady turn each robot's velocity is tangent to its circle, so ``tan(phi) = (L/2) / R``.
    """
    if not 0.0 < abs(phi) < 0.5 * np.pi:
        raise ValueError(f"steering angle must be in (0, pi/2) in magnitude, got {phi!r}")
    return 0.5 * length / np.tan(abs(phi))


def steady_turn_control(length: float, radius: float, speed: float) -> FloatArray:
    """Control ``[v0, w0, v1, w1]`` that turns the formation left around a circle of ``radius`` (m).

    ``speed`` (m/s) is the midpoint's speed; negative ``radius`` turns right.
    """
    omega = speed / radius
    v_robot = speed * np.hypot(radius, 0.5 * length) / abs(radius)
    return np.array([v_robot, omega, v_robot, omega])


def chassis_to_travel(
    yaw: float, forward_speed: float, yaw_rate: float, faces_backward: bool
) -> tuple[float, float, float]:
    """Convert a robot's chassis yaw (rad), forward speed (m/s) and yaw rate to the travel frame."""
    if faces_backward:
        return float(wrap_angle(yaw + np.pi)), -forward_speed, yaw_rate
    return float(wrap_angle(yaw)), forward_speed, yaw_rate


def travel_to_chassis(
    theta: float, speed: float, yaw_rate: float, faces_backward: bool
) -> tuple[float, float, float]:
    """Inverse of :func:`chassis_to_travel` (the map is its own inverse)."""
    return chassis_to_travel(theta, speed, yaw_rate, faces_backward)


def queue_layout(n_trolleys: int, trolley_length: float) -> tuple[float, float]:
    """Length (m) of ``n`` nested trolleys and the gap (m) from each queue end to the clamp hinge.

    Nested trolleys stand ``L_REF_PER_TROLLEY`` apart, so the queue is
    ``trolley_length + (n - 1) * pitch`` long; the hinges sit at the robots' rotation centres,
    ``L_ref`` apart, which leaves ``(L_ref - queue_length) / 2`` at each end.
    """
    queue_length = trolley_length + (int(n_trolleys) - 1) * L_REF_PER_TROLLEY
    gap = 0.5 * (reference_distance(n_trolleys) - queue_length)
    if gap <= 0:
        raise ValueError(
            f"trolleys of length {trolley_length} m do not fit between robots {reference_distance(n_trolleys)} m apart"
        )
    return queue_length, gap


def trolley_centres(n_trolleys: int, trolley_length: float) -> FloatArray:
    """How far (m) behind the leader's clamp hinge each trolley's centre sits on the queue axis, ``(N,)``, in
    the nest at rest (:func:`queue_layout`): trolley 1's ``gap + trolley_length / 2``, each next one
    ``L_REF_PER_TROLLEY`` further."""
    _, gap = queue_layout(n_trolleys, trolley_length)
    return (gap + 0.5 * trolley_length) + L_REF_PER_TROLLEY * np.arange(int(n_trolleys), dtype=float)


def nominal_trolley_poses(x: ArrayLike, n_trolleys: int, trolley_length: float) -> FloatArray:
    """Each trolley's centre and heading ``(N, 3)`` (m, m, rad), trolley 1 the leader's, as the robots' state
    ``x`` ``(6,)`` places them: every trolley on the line between the robots' rotation centres, heading along
    it (``psi``, follower to leader), at its place in the nest (:func:`trolley_centres`) with the queue
    stretched or compressed evenly to the robots' distance ``L`` (the couplings in series share
    ``L - L_ref``). An estimate where only the robots are measured: within ~1-2 cm of the simulation's
    trolleys even under random driving (``tests/test_backend_physics.py``).
    """
    x = _state(x)
    if x.ndim != 1:
        raise ValueError(f"nominal_trolley_poses takes one state of shape (6,), got {x.shape}")
    x0, y0, _, x1, y1, _ = x.tolist()
    psi, stretch = _yaw(x0, y0, x1, y1), _distance(x0, y0, x1, y1) / reference_distance(n_trolleys)
    behind = stretch * trolley_centres(n_trolleys, trolley_length)
    return np.column_stack([x0 - behind * math.cos(psi), y0 - behind * math.sin(psi), np.full(behind.shape, psi)])
