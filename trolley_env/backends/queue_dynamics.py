"""The force model of the reduced PyBullet system, in the chain's generalized coordinates (no PyBullet here).

The system is one planar kinematic chain (see :mod:`trolley_env.backends.pybullet_sim`), whose joint
coordinates are::

    q = [X, Y, yaw0, hinge0, d_2, ..., d_N, hinge1]          shape (N + 4,)

* ``X, Y`` (m): robot 0's rotation centre; ``yaw0`` (rad): robot 0's *chassis* yaw (travel heading - pi);
* ``hinge0`` (rad): queue yaw minus (``yaw0 + pi``); the queue axis ``e`` points from follower to leader;
* ``d_k`` (m): slide of trolley ``k`` toward the leader relative to trolley ``k - 1`` (compression > 0);
* ``hinge1`` (rad): robot 1's chassis yaw minus the queue yaw.

Every external force here (wheel traction, lateral grip, rolling resistance) is a planar force at a
point on the queue axis (or a yaw torque), so it maps to generalized forces by the chain's Jacobian
transpose ``tau = J(q)^T F``, written out in :func:`jacobian_transpose`. The coupling springs act
on the ``d_k`` directly. PyBullet then applies ``tau`` with one
``TORQUE_CONTROL`` call per physics step; ``tests/test_backend_physics.py`` checks the Jacobian
against ``pybullet.calculateJacobian``.

This scalar Python model is the reference. The backend runs its compiled twin,
:class:`~trolley_env.backends.compiled_forces.CompiledQueueDynamics` (the same operations in the same
order, ~1 us a physics step instead of ~20 us), and ``tests/test_compiled_forces.py`` holds the two to
the same forces, bit for bit, in every regime.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from trolley_env import model
from trolley_env.config import CouplingConfig, EnvConfig, RobotConfig

FloatArray = NDArray[np.float64]

#: Joint indices of the chain (the coupling joints follow HINGE0; robot 1's hinge is last).
JOINT_X, JOINT_Y, JOINT_YAW0, JOINT_HINGE0 = 0, 1, 2, 3


@dataclass(frozen=True)
class ChainGeometry:
    """Where each body of the queue sits along the queue axis, measured from robot 0's rotation centre.

    Attributes:
        n_trolleys: number of trolleys ``N``.
        trolley_offsets: ``(N,)`` axial position (m, negative: behind the leader) of each trolley's
            centre at zero coupling displacement; trolley 1 is the leader's.
        robot1_offset: axial position (m) of robot 1's rotation centre at zero displacement,
            ``-reference_distance(N)``.
        gap: distance (m) from each clamp hinge to the near end of the queue.
        pitch: nested pitch (m) between neighbouring trolley centres.
    """

    n_trolleys: int
    trolley_offsets: FloatArray
    robot1_offset: float
    gap: float
    pitch: float

    @classmethod
    def build(cls, n_trolleys: int, trolley_length: float) -> ChainGeometry:
        """The layout of :func:`trolley_env.model.queue_layout` for ``n_trolleys`` of ``trolley_length`` (m)."""
        _, gap = model.queue_layout(n_trolleys, trolley_length)
        offsets = -model.trolley_centres(n_trolleys, trolley_length)  # behind the leader: negative
        return cls(int(n_trolleys), offsets, -model.reference_distance(n_trolleys), gap, model.L_REF_PER_TROLLEY)

    @property
    def n_couplings(self) -> int:
        """Number of nested couplings, ``N - 1``."""
        return self.n_trolleys - 1

    @property
    def n_joints(self) -> int:
        """Number of chain joints, ``N + 4``."""
        return self.n_trolleys + 4

    @property
    def hinge1(self) -> int:
        """Joint index of robot 1's clamp hinge (also robot 1's link index)."""
        return self.n_trolleys + 3

    def joint_positions(self, state: FloatArray) -> FloatArray:
        """Joint coordinates ``q`` (N + 4,) that put the robots at travel-frame ``state`` (6,).

        The queue is straight between the robots; any difference between their distance and
        ``L_ref`` is shared evenly by the couplings (with one trolley there is no coupling, and
        robot 1 lands ``L_ref`` behind robot 0 along the line between the two given positions).
        """
        x0, y0, th0, _, _, th1 = (float(v) for v in state)
        psi = model.queue_yaw(state)
        q = np.zeros(self.n_joints)
        q[JOINT_X], q[JOINT_Y] = x0, y0
        q[JOINT_YAW0] = model.wrap_angle(th0 - math.pi)
        q[JOINT_HINGE0] = model.wrap_angle(psi - th0)
        if self.n_couplings:
            extension = model.distance(state) + self.robot1_offset
            q[4 : 4 + self.n_couplings] = -extension / self.n_couplings
        q[self.hinge1] = model.wrap_angle(th1 - psi)
        return q


class DriveModel:
    """Force-limited wheel-speed tracking and a lateral grip limit for one differential-drive robot.

    Each wheel is an ideal force source at the ground: a PI loop on the wheel's ground speed,
    ``F_w = (m / 2) (k_p e + k_i int e)``, clipped to ``drive_force_max / 2``. Sideways the tyres
    act as a stiff, critically damped spring on the sideways slip displacement ``z`` (a bristle
    friction model: ``F_lat = -m (k_lat v_lat + k_lat^2 / 4 z)``), so a robot pushed sideways holds
    still instead of creeping. Each tyre's force stays inside its friction circle
    ``|F_w, F_lat / 2| <= lateral_grip (m / 2) g``; past it the tyre slides (``z`` follows the
    capped force) and the robot skids. Saturated loops do not integrate (anti-windup). Loads
    carried through the hinge therefore slow the robot, and sharp manoeuvres skid.
    """

    def __init__(self, robot: RobotConfig, gravity: float) -> None:
        self.half_track = 0.5 * robot.track_width
        self.gain = 0.5 * robot.mass * robot.speed_gain  # N s / m per wheel
        self.integral_ratio = robot.speed_integral_gain / robot.speed_gain  # 1/s
        self.force_max = 0.5 * robot.drive_force_max  # N per wheel
        self.lateral_damping = robot.mass * robot.lateral_gain  # N s / m
        self.lateral_stiffness = 0.25 * robot.mass * robot.lateral_gain**2  # N / m
        self.grip = 0.5 * robot.lateral_grip * robot.mass * gravity  # N per wheel
        self.integral = [0.0, 0.0]  # wheel-speed error integrals (m)
        self.bristle = 0.0  # sideways tyre deflection (m)
        self.lateral_speed = 0.0  #: last sideways slip speed (m/s)
        self.lateral_force = 0.0  #: last sideways tyre force (N)
        self.wheel_forces = (0.0, 0.0)  #: last (left, right) traction forces (N)

    def reset(self) -> None:
        """Zero the controller and tyre state."""
        self.integral = [0.0, 0.0]
        self.bristle = self.lateral_speed = self.lateral_force = 0.0
        self.wheel_forces = (0.0, 0.0)

    def force(
        self, v_cmd: float, w_cmd: float, yaw: float, vx: float, vy: float, yaw_rate: float, dt: float
    ) -> tuple[float, float, float]:
        """World force ``(fx, fy)`` (N) at the rotation centre and yaw torque (N m).

        Args:
            v_cmd, w_cmd: commanded chassis forward speed (m/s) and yaw rate (rad/s).
            yaw: chassis yaw (rad); vx, vy: world velocity (m/s) of the rotation centre;
            yaw_rate: chassis yaw rate (rad/s); dt: physics step (s).
        """
        c, s = math.cos(yaw), math.sin(yaw)
        forward = vx * c + vy * s
        lateral = -vx * s + vy * c
        hb = self.half_track
        errors = ((v_cmd - w_cmd * hb) - (forward - yaw_rate * hb), (v_cmd + w_cmd * hb) - (forward + yaw_rate * hb))
        bristle = self.bristle + lateral * dt
        side = -0.5 * (self.lateral_damping * lateral + self.lateral_stiffness * bristle)  # per wheel
        f_lat, sliding, wheels = 0.0, False, []
        for i, error in enumerate(errors):
            integral = self.integral[i] + error * dt
            f_long = self.gain * (error + self.integral_ratio * integral)
            if abs(f_long) > self.force_max:
                f_long = math.copysign(self.force_max, f_long)
            else:
                self.integral[i] = integral
            total = math.hypot(f_long, side)
            if total > self.grip:  # the tyre slides: its force stays on the friction circle
                scale = self.grip / total
                f_long *= scale
                f_lat += side * scale
                sliding = True
            else:
                f_lat += side
            wheels.append(f_long)
        self.bristle = -f_lat / self.lateral_stiffness if sliding else bristle
        left, right = wheels
        self.lateral_speed, self.lateral_force, self.wheel_forces = lateral, f_lat, (left, right)
        f_long = left + right
        return f_long * c - f_lat * s, f_long * s + f_lat * c, (right - left) * hb


class CouplingModel:
    """The nested couplings: free play, then a stiff spring and damper, slipping at the holding force.

    The fastener is an elasto-plastic (Coulomb) element: its rest extension ``slip >= 0`` (m) grows
    when the tension would pass ``holding_force`` (the trolleys slide apart and stay apart), and
    shrinks back toward 0 (re-nesting) only when pushed together harder than ``holding_force``;
    at ``slip = 0`` the trolleys are fully nested and the spring is uncapped in compression.
    Plain Python floats: with at most a dozen couplings this beats numpy's per-call overhead.
    """

    def __init__(self, coupling: CouplingConfig, n_couplings: int) -> None:
        self.half_play = 0.5 * coupling.free_play
        self.stiffness = coupling.stiffness
        self.damping = coupling.damping
        self.holding = coupling.holding_force
        self.slip = [0.0] * n_couplings  #: rest extension of each fastener (m)
        self.tension = [0.0] * n_couplings  #: last coupling forces (N, tension > 0)

    def reset(self, extension: list[float]) -> None:
        """Start relaxed at ``extension`` (m, one per coupling): any stretch past the play has slipped."""
        self.slip = [max(float(e) - self.half_play, 0.0) for e in extension]
        self.tension = [0.0] * len(self.slip)

    def force(self, j: int, extension: float, rate: float) -> float:
        """Tension (N) of coupling ``j`` at ``extension`` (m) and extension ``rate`` (m/s)."""
        slip = self.slip[j]
        elastic = extension - slip
        if elastic > self.half_play:
            tension = self.stiffness * (elastic - self.half_play) + self.damping * rate
        elif elastic < -self.half_play:
            tension = self.stiffness * (elastic + self.half_play) + self.damping * rate
        else:
            tension = 0.0
        if tension > self.holding:  # the fastener slides: the trolleys come apart
            self.slip[j] = slip + (tension - self.holding) / self.stiffness
            tension = self.holding
        elif tension < -self.holding and slip > 0.0:  # pushed back together past the holding force
            back = min(slip, (-self.holding - tension) / self.stiffness)
            self.slip[j] = slip - back
            tension += self.stiffness * back
        self.tension[j] = tension
        return tension


class QueueDynamics:
    """All non-inertial forces of the chain, as generalized forces for one physics step."""

    def __init__(self, config: EnvConfig, geometry: ChainGeometry) -> None:
        self.geometry = geometry
        self.dt = 1.0 / config.physics.rate_hz
        g = config.physics.gravity
        self.drives = (DriveModel(config.robot, g), DriveModel(config.robot, g))
        self.couplings = CouplingModel(config.coupling, geometry.n_couplings)
        self.rolling = config.trolley.rolling_resistance * config.trolley.mass * g  # N per trolley
        self.rolling_eps2 = config.trolley.rolling_speed_eps**2  # (m/s)^2
        self.command = (0.0, 0.0, 0.0, 0.0)  #: chassis-frame (v0, w0, v1, w1)
        self._offsets = [float(v) for v in geometry.trolley_offsets]

    def reset(self, q: FloatArray) -> None:
        """Reset controller and coupling state for a system at rest at joint coordinates ``q``."""
        for drive in self.drives:
            drive.reset()
        m = self.geometry.n_couplings
        self.couplings.reset([-float(v) for v in q[4 : 4 + m]])
        self.command = (0.0, 0.0, 0.0, 0.0)

    def set_command(self, u: FloatArray) -> None:
        """Set the travel-frame command ``u = [v0, w0, v1, w1]`` (m/s, rad/s), held until changed."""
        _, v0, w0 = model.travel_to_chassis(0.0, float(u[0]), float(u[1]), faces_backward=True)
        _, v1, w1 = model.travel_to_chassis(0.0, float(u[2]), float(u[3]), faces_backward=False)
        self.command = (v0, w0, v1, w1)

    def diagnostics(self) -> dict[str, FloatArray]:
        """Internal forces of the last physics step (for tests and debugging).

        Keys: ``coupling_tension`` (N - 1,) N, tension > 0; ``coupling_slip`` (N - 1,) m;
        ``lateral_speed`` (2,) m/s sideways slip of each robot; ``lateral_force`` (2,) N;
        ``wheel_forces`` (2, 2) N, (left, right) traction per robot, chassis frame.
        """
        drives, couplings = self.drives, self.couplings
        return {
            "coupling_tension": np.array(couplings.tension, dtype=float),
            "coupling_slip": np.array(couplings.slip, dtype=float),
            "lateral_speed": np.array([d.lateral_speed for d in drives]),
            "lateral_force": np.array([d.lateral_force for d in drives]),
            "wheel_forces": np.array([d.wheel_forces for d in drives]),
        }

    def generalized_forces(self, q: Sequence[float], qd: Sequence[float]) -> list[float]:
        """Generalized forces ``tau = J^T F + coupling`` (N or N m), length N + 4, at state ``q, qd``.

        Scalar Python, the reference: :class:`~trolley_env.backends.compiled_forces.CompiledQueueDynamics`
        computes the same operations in the same order, compiled, and the tests compare the two.
        """
        geo = self.geometry
        n = geo.n_trolleys
        yaw0, r0, vx0, vy0 = q[JOINT_YAW0], qd[JOINT_YAW0], qd[JOINT_X], qd[JOINT_Y]
        queue_yaw = yaw0 + math.pi + q[JOINT_HINGE0]
        queue_rate = r0 + qd[JOINT_HINGE0]
        ce, se = math.cos(queue_yaw), math.sin(queue_yaw)
        rolling, eps2 = self.rolling, self.rolling_eps2
        # Rolling resistance at each trolley's centre, opposing its velocity (smoothed near rest).
        axial: list[float] = []  # axial positions (m) of the trolley centres
        fx: list[float] = []
        fy: list[float] = []
        slide = slide_rate = 0.0
        for k in range(n):
            if k:
                slide += q[3 + k]
                slide_rate += qd[3 + k]
            s = self._offsets[k] + slide
            vx = vx0 + slide_rate * ce - s * queue_rate * se
            vy = vy0 + slide_rate * se + s * queue_rate * ce
            c = -rolling / math.sqrt(vx * vx + vy * vy + eps2)
            axial.append(s)
            fx.append(c * vx)
            fy.append(c * vy)
        s1 = geo.robot1_offset + slide
        v0c, w0c, v1c, w1c = self.command
        robot0 = self.drives[0].force(v0c, w0c, yaw0, vx0, vy0, r0, self.dt)
        robot1 = self.drives[1].force(
            v1c,
            w1c,
            queue_yaw + q[geo.hinge1],
            vx0 + slide_rate * ce - s1 * queue_rate * se,
            vy0 + slide_rate * se + s1 * queue_rate * ce,
            queue_rate + qd[geo.hinge1],
            self.dt,
        )
        tau = jacobian_transpose(queue_yaw, axial, s1, robot0, fx, fy, robot1)
        coupling = self.couplings.force
        for j in range(geo.n_couplings):
            tau[4 + j] += coupling(j, -q[4 + j], -qd[4 + j])
        return tau


def jacobian_transpose(
    queue_yaw: float,
    trolley_axial: Sequence[float],
    robot1_axial: float,
    robot0: tuple[float, float, float],
    trolley_fx: Sequence[float],
    trolley_fy: Sequence[float],
    robot1: tuple[float, float, float],
) -> list[float]:
    """Map planar body loads to the chain's generalized forces, ``tau = J(q)^T F``, length N + 4.

    Args:
        queue_yaw: yaw (rad) of the queue axis ``e`` (follower to leader).
        trolley_axial: ``N`` axial positions (m) of the trolley centres relative to robot 0 along ``e``.
        robot1_axial: axial position (m) of robot 1's rotation centre relative to robot 0.
        robot0, robot1: world force ``(fx, fy)`` (N) at the robot's rotation centre and yaw torque (N m).
        trolley_fx, trolley_fy: ``N`` world forces (N) at the trolley centres.
    """
    ce, se = math.cos(queue_yaw), math.sin(queue_yaw)
    f0x, f0y, t0 = robot0
    f1x, f1y, t1 = robot1
    # Moment about robot 0 of everything past hinge 0 (yaw0 and hinge 0 both swing it).
    moment = t1 + robot1_axial * (f1y * ce - f1x * se)
    for s, fx, fy in zip(trolley_axial, trolley_fx, trolley_fy):
        moment += s * (fy * ce - fx * se)
    tau = [f0x + f1x + sum(trolley_fx), f0y + f1y + sum(trolley_fy), t0 + moment, moment]
    # Coupling j slides trolleys j + 2 .. N and robot 1: the axial sum of their forces.
    downstream = f1x * ce + f1y * se
    slides = []
    for fx, fy in zip(trolley_fx[:0:-1], trolley_fy[:0:-1]):
        downstream += fx * ce + fy * se
        slides.append(downstream)
    tau.extend(reversed(slides))
    tau.append(t1)
    return tau
