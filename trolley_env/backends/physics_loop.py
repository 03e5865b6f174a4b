"""One control period of PyBullet physics steps: the compiled loop with its contact gate, and the reference loop.

:func:`run_compiled` is the hot path of :class:`~trolley_env.backends.pybullet_sim.PyBulletBackend`. Per
physics step it makes three PyBullet calls, with the raw client id (``BulletClient``'s ``functools.partial``
and keyword arguments cost ~1.5 us a call): ``getJointStates``, ``setJointMotorControlArray`` (the
generalized forces, ``TORQUE_CONTROL``) and ``stepSimulation``, and one compiled call in between,
:func:`~trolley_env.backends.compiled_forces.substep`, for the forces and the contact gate.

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
from typing import Any

import numpy as np

from trolley_env.backends.compiled_forces import CompiledQueueDynamics, substep
from trolley_env.backends.queue_dynamics import QueueDynamics
from trolley_env.backends.quiet import pybullet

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
