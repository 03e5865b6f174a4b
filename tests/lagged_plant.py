"""A kinematic plant whose velocities follow the command through a dead time and a first-order lag: the
setting in which the robust CBF and DT-CLF (trolley_env.safety) must hold where the paper's do not."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from trolley_env import model
from trolley_env.safety import CommandPipeline, SafetyConfig, certify

TAU, DEAD = 0.11, 0.05  # the PyBullet robots' measured yaw-rate lag (s), a link's dead time (s)


@dataclass(frozen=True)
class Outcome:
    max_phi_deg: float  #: largest |phi_i| (deg)
    max_distance_error_cm: float  #: largest |L - L_ref| (cm)


def simulate(
    config: SafetyConfig,
    nominal: Callable[[int], tuple[float, ...]],
    tau: float = TAU,
    dead: float = DEAD,
    steps: int = 60,
    pose_noise: float = 0.0,
    history: bool = True,
) -> Outcome:
    """Filter ``nominal(k)`` at every control step ``k`` and drive the lagged plant (5 trolleys, from rest on
    the x axis, integrated at 200 Hz). ``pose_noise``: std (m) of the Gaussian noise on the measured
    positions (seeded). ``history`` False hands the filter only the last command (the old prediction)."""
    rng = np.random.default_rng(0)
    l_ref = model.reference_distance(5)
    x = model.state_from_pose(np.array([0.0, 0.0, 0.0]), l_ref)
    velocity, active, in_flight = np.zeros(4), np.zeros(4), []
    pipeline = CommandPipeline(config)
    sub, t, phi, dist = 20, 0.0, 0.0, 0.0
    h = config.dt / sub
    for k in range(steps):
        measured = x + rng.normal(0.0, pose_noise, 6) * np.array([1, 1, 0, 1, 1, 0])
        sent = pipeline.commands
        previous = sent if history or sent is None else sent[-1]
        u, _ = certify(measured, np.array(nominal(k)), l_ref, config, u_previous=previous)
        pipeline.push(u)
        in_flight.append((t + dead, u))
        for _ in range(sub):
            while in_flight and in_flight[0][0] <= t + 1e-12:
                active = in_flight.pop(0)[1]
            velocity = velocity + (active - velocity) * (1.0 - math.exp(-h / tau))
            x = model.step(x, velocity, h)
            t += h
            phi = max(phi, float(np.max(np.abs(model.steering_angles(x)))))
            dist = max(dist, abs(float(model.distance(x)) - l_ref))
    return Outcome(math.degrees(phi), 100.0 * dist)
