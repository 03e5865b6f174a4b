"""One control period of PyBullet physics steps, three ways, the same physics: through PyBullet's C API, through
its Python API, and the reference loop; and :class:`CompiledQueueDynamics`, the compiled force model's state.

:class:`CLoop` is the hot path of :class:`~trolley_env.backends.pybullet_sim.PyBulletBackend`: whole physics
steps in compiled code (:func:`~trolley_env.backends.compiled_forces.control_period`: read the joint states,
the forces and the contact gate, write the torques, step), returning to Python only for a contact query.
:func:`run_compiled` makes the same PyBullet calls from Python (with the raw client id: ``BulletClient``'s
``functools.partial`` and keyword arguments cost ~1.5 us a call) around one compiled call per physics step; the
backend uses it where the C API cannot be reached (:mod:`~trolley_env.backends.bullet_capi`). Both give the
same results bit for bit (``tests/test_compiled_forces.py``).

The contact gate: PyBullet's contact query after a step reports the contacts its collision detection found at
the start of that step, i.e. at the joint positions read just before it. :func:`compiled_forces.clearance`
bounds the distance between the system's boxes and every static body from below at those positions, and
the query is made only when the bound is within :data:`CONTACT_SLACK`, as it is in open space never and
beside a wall or obstacle at every step. A skipped query would have found no contact, so the collisions
are found at the same physics step as with a query at every step (:func:`run_reference`, as before);
``tests/test_compiled_forces.py`` checks both the premise and the outcome.
"""

from __future__ import annotations

import itertools
import operator
import sys
from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from trolley_env.backends import link_states
from trolley_env.backends.base import BackendError
from trolley_env.backends.bullet_capi import L_BODY, POINTERS_SIZE, Connection
from trolley_env.backends.compiled_forces import (
    D_LATERAL_FORCE,
    D_LATERAL_SPEED,
    D_SIZE,
    D_WHEELS,
    P_OFFSETS,
    S_COMMAND,
    S_COUPLINGS,
    S_DRIVE0,
    S_DRIVE1,
    control_period,
    forces,
    substep,
)
from trolley_env.backends.queue_dynamics import ChainGeometry, QueueDynamics
from trolley_env.backends.quiet import pybullet
from trolley_env.config import EnvConfig

FloatArray = NDArray[np.float64]

#: A physics step's contact query is skipped when the system's boxes are provably farther than this (m) from
#: every static body. Five times Bullet's contact breaking threshold (0.02 m), the only range in which a kept
#: contact point can report a distance <= 0; a physics step moves the system by ~5 mm; measured on 64,800
#: physics steps of random driving into walls and obstacles, the bound never exceeded 0.1 mm at a contact.
CONTACT_SLACK = 0.1

_POSITION_RATE = operator.itemgetter(0, 1)  # of a PyBullet joint state


def touching(contacts: tuple[tuple[Any, ...], ...]) -> bool:
    """True if any of PyBullet's ``contacts`` (of the system, as body A) touches another body.

    A contact counts when its distance is <= 0; self-contacts cannot occur (self-collision is off).
    """
    return any(c[8] <= 0.0 and c[2] != c[1] for c in contacts)


def run_compiled(
    client_id: int, body: int, substeps: int, dynamics: CompiledQueueDynamics, footprints: Any, slack: float
) -> tuple[bool, int]:
    """``substeps`` physics steps under ``dynamics``' command: (whether the system touched an obstacle, the
    contact queries made). ``footprints``: :func:`pybullet_scene.footprints` of the world's static bodies."""
    joints = list(range(dynamics.geometry.n_joints))
    size = 2 * len(joints)
    params, state, tau = dynamics.params, dynamics.state, dynamics.tau
    get_states, set_torques = pybullet.getJointStates, pybullet.setJointMotorControlArray
    simulate = pybullet.stepSimulation
    fromiter, flatten, torque_mode = np.fromiter, itertools.chain.from_iterable, pybullet.TORQUE_CONTROL
    collision, queries = False, 0
    for _ in range(substeps):
        joint = fromiter(flatten(map(_POSITION_RATE, get_states(body, joints, client_id))), np.float64, size)
        near = substep(joint, params, state, tau, footprints, slack)
        set_torques(body, joints, torque_mode, forces=tau.tolist(), physicsClientId=client_id)
        simulate(client_id)
        if near and not collision:
            queries += 1
            collision = touching(pybullet.getContactPoints(body, physicsClientId=client_id))
    return collision, queries


def run_reference(client: Any, body: int, substeps: int, dynamics: QueueDynamics) -> tuple[bool, int]:
    """:func:`run_compiled` as it was: the scalar Python forces, a contact query at every physics step."""
    joints = list(range(dynamics.geometry.n_joints))
    get_states, set_torques, simulate = client.getJointStates, client.setJointMotorControlArray, client.stepSimulation
    contacts, forces = client.getContactPoints, dynamics.generalized_forces
    torque_mode = pybullet.TORQUE_CONTROL
    collision, queries = False, 0
    for _ in range(substeps):
        states = get_states(body, joints)
        tau = forces([s[0] for s in states], [s[1] for s in states])
        set_torques(body, joints, torque_mode, forces=tau)
        simulate()
        if not collision:
            queries += 1
            collision = touching(contacts(bodyA=body))
    return collision, queries


class CLoop:
    """:func:`run_compiled` through PyBullet's C API, for one world's ``connection``: the same calls from
    compiled code (:func:`~trolley_env.backends.compiled_forces.control_period`), the same results, and the
    robots' measurement after them (:func:`~trolley_env.backends.link_states.measure`)."""

    def __init__(self, connection: Connection, dynamics: CompiledQueueDynamics) -> None:
        self.connection = connection
        self._body = int(connection.link[L_BODY])
        self._joint = np.zeros(2 * dynamics.geometry.n_joints)
        self._pointers = np.zeros(POINTERS_SIZE, dtype=np.int64)
        self._scratch = link_states.scratch()
        #: The state ``(6,)`` then the velocity ``(4,)`` measured after the last :meth:`run` (the travel frame's:
        #: m, rad, m/s, rad/s), as ``PyBulletBackend._measure`` reads them through ``getLinkStates``.
        self.measured = np.zeros(link_states.MEASURED_SIZE)
        self._run(dynamics, 0, True, np.zeros((0, 7)), 0.0)  # load (or compile) the loop now; no step is made
        self._measure()  # and the measurement (a state request changes nothing)

    def run(self, substeps: int, dynamics: CompiledQueueDynamics, footprints: Any, slack: float) -> tuple[bool, int]:
        """:func:`run_compiled`'s ``substeps`` physics steps, then the measurement into :attr:`measured`:
        (whether the system touched an obstacle, the contact queries made)."""
        done, collision, queries = 0, False, 0
        while done < substeps:
            made, near = self._run(dynamics, substeps - done, not collision, footprints, slack)
            done += made
            if near:
                queries += 1
                collision = touching(pybullet.getContactPoints(self._body, physicsClientId=self.connection.client_id))
        self._measure()
        return collision, queries

    def _measure(self) -> None:
        connection = self.connection
        handle = connection.handle()
        made = -1 if handle == 0 else link_states.measure(
            connection.api.functions, handle, connection.link, self._scratch, self.measured
        )
        if made < 0:
            raise BackendError(
                "Not connected to physics server." if made == -1 else "getLinkState failed (PyBullet's C API)"
            )

    def _run(
        self, dynamics: CompiledQueueDynamics, steps: int, stop_near: bool, footprints: Any, slack: float
    ) -> tuple[int, bool]:
        connection = self.connection
        handle = connection.handle()
        made, near = (-1, False) if handle == 0 else control_period(
            connection.api.functions, handle, connection.link, steps, stop_near, self._joint, self._pointers,
            dynamics.params, dynamics.state, dynamics.tau, footprints, slack,
        )
        if made < 0:
            raise BackendError(
                "Not connected to physics server." if made == -1 else "getJointState failed (PyBullet's C API)"
            )
        return made, near


def pack_params(dynamics: QueueDynamics, config: EnvConfig) -> FloatArray:
    """The ``params`` array of a reference model: its own parameter values (so both compute alike)."""
    drive, coupling, geometry = dynamics.drives[0], dynamics.couplings, dynamics.geometry
    head = [
        dynamics.dt, drive.half_track, drive.gain, drive.integral_ratio, drive.force_max, drive.lateral_damping,
        drive.lateral_stiffness, drive.grip, dynamics.rolling, dynamics.rolling_eps2, coupling.half_play,
        coupling.stiffness, coupling.damping, coupling.holding, geometry.robot1_offset,
        0.5 * config.robot.length, 0.5 * config.robot.width, 0.5 * config.trolley.length, 0.5 * config.trolley.width,
        1.0 if sys.version_info >= (3, 12) else 0.0,  # the reference's builtin sum() is compensated from 3.12 on
    ]
    assert len(head) == P_OFFSETS
    return np.array(head + [float(v) for v in geometry.trolley_offsets], dtype=np.float64)


class CompiledQueueDynamics(QueueDynamics):
    """:class:`QueueDynamics` computed by the compiled kernel: the same interface and forces.

    The inherited ``drives``, ``couplings`` and ``rolling`` carry the parameters (packed into ``params``);
    the controller, tyre and fastener state lives in ``state``, read it with :meth:`diagnostics`. The
    backend calls :func:`substep` on ``params``, ``state`` and ``tau`` directly.
    """

    def __init__(self, config: EnvConfig, geometry: ChainGeometry) -> None:
        super().__init__(config, geometry)
        self.params = pack_params(self, config)
        self.state = np.zeros(S_COUPLINGS + 2 * geometry.n_couplings)
        self.tau = np.zeros(geometry.n_joints)  #: the kernel's output
        # Load (or compile) the kernel now, at world build, not in the first physics step: on scratch copies,
        # with the hot path's argument types (~0.5 s from the cache once per process; a first compile takes longer).
        scratch = np.zeros(2 * geometry.n_joints)
        substep(scratch, self.params, self.state.copy(), self.tau.copy(), np.zeros((0, 7)), 0.0)

    def reset(self, q: FloatArray) -> None:
        """Reset controller and coupling state for a system at rest at joint coordinates ``q``."""
        super().reset(q)
        self.state[:] = 0.0
        m = self.geometry.n_couplings
        self.state[S_COUPLINGS : S_COUPLINGS + m] = self.couplings.slip  # the reference's relaxed slips

    def set_command(self, u: FloatArray) -> None:
        """Set the travel-frame command ``u = [v0, w0, v1, w1]`` (m/s, rad/s), held until changed.

        :func:`model.travel_to_chassis` without its (unused) heading wrap: the leader faces backward.
        """
        v0, w0, v1, w1 = self.command = (-float(u[0]), float(u[1]), float(u[2]), float(u[3]))
        st = self.state
        st[S_COMMAND], st[S_COMMAND + 1], st[S_COMMAND + 2], st[S_COMMAND + 3] = v0, w0, v1, w1

    def generalized_forces(self, q: Sequence[float], qd: Sequence[float]) -> list[float]:
        """Generalized forces ``tau`` (N or N m), length N + 4, at state ``q, qd`` (advances the state)."""
        joint = np.empty(2 * self.geometry.n_joints)
        joint[0::2], joint[1::2] = q, qd
        forces(joint, self.params, self.state, self.tau)
        return self.tau.tolist()

    def diagnostics(self) -> dict[str, FloatArray]:
        """The internal forces of the last physics step (keys of :meth:`QueueDynamics.diagnostics`)."""
        st, m = self.state, self.geometry.n_couplings
        drives = [st[S_DRIVE0 : S_DRIVE0 + D_SIZE], st[S_DRIVE1 : S_DRIVE1 + D_SIZE]]
        return {
            "coupling_tension": st[S_COUPLINGS + m : S_COUPLINGS + 2 * m].copy(),
            "coupling_slip": st[S_COUPLINGS : S_COUPLINGS + m].copy(),
            "lateral_speed": np.array([d[D_LATERAL_SPEED] for d in drives]),
            "lateral_force": np.array([d[D_LATERAL_FORCE] for d in drives]),
            "wheel_forces": np.array([d[D_WHEELS : D_WHEELS + 2] for d in drives]),
        }
