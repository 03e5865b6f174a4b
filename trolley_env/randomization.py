"""Per-reset draws of an imperfect world (``EnvConfig.randomization``): which physics an episode gets.

:func:`draw` turns the nominal :class:`~trolley_env.config.EnvConfig` and a seeded generator into

* the episode's *physical* config (robot, trolley and coupling sections replaced by the drawn values), which
  a backend that can change its physics receives through ``set_physics`` before its reset, and
* the episode's *sensing and actuation* levels (noise, latency, dead time, jitter), which
  :class:`trolley_env.backends.imperfect.ImperfectBackend` applies every step.

Every factor is drawn uniformly from its range, in the fixed order of
:data:`~trolley_env.config.RANDOMIZATION_BOUNDS`, one draw per factor that is not None: the same generator
state gives the same draws. No PyBullet here.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from trolley_env.config import RANDOMIZATION_BOUNDS, ConfigError, EnvConfig

#: Factors applied per reset to the physics (the others are per-step sensing and actuation levels).
PHYSICS_FACTORS = (
    "trolley_mass",
    "rolling_resistance",
    "free_play",
    "stiffness",
    "holding_force",
    "drive_force_max",
    "lateral_grip",
    "robot_mass",
)
#: Per-step sensing and actuation levels, and their value when not randomized.
SENSING_FACTORS = {"pose_noise": 0.0, "yaw_noise_deg": 0.0, "latency_s": 0.0, "dead_time_s": 0.0, "jitter_s": 0.0}


def draw(config: EnvConfig, rng: np.random.Generator) -> tuple[EnvConfig, dict[str, float]]:
    """The episode's physical config and all its draws ``{factor: value}`` (units of the config fields).

    The draws hold only the randomized factors (those whose range is not None), as plain floats: they are
    the reset's ``info["physics"]``. The returned config has the drawn physics and no randomization.
    """
    draws = {name: float(rng.uniform(low, high)) for name, (low, high) in config.randomization.factors.items()}
    return physical_config(config, draws), draws


def physical_config(config: EnvConfig, draws: dict[str, float]) -> EnvConfig:
    """``config`` with the drawn physical factors of ``draws`` applied (others keep their nominal values).

    A drawn ``robot_mass`` keeps the wheel loop's gains in N per m/s: ``speed_gain`` and
    ``speed_integral_gain`` (defined per kg, see :class:`~trolley_env.config.RobotConfig`) are scaled by
    nominal / drawn mass, so the nominal controller drives a heavier or lighter robot.
    """
    unknown = sorted(set(draws) - set(RANDOMIZATION_BOUNDS))
    if unknown:
        raise ValueError(f"unknown randomization factor(s) {unknown}; known: {sorted(RANDOMIZATION_BOUNDS)}")
    robot, trolley, coupling = config.robot, config.trolley, config.coupling
    robot_changes: dict[str, Any] = {k: draws[k] for k in ("drive_force_max", "lateral_grip") if k in draws}
    if "robot_mass" in draws:
        ratio = robot.mass / draws["robot_mass"]
        robot_changes.update(
            mass=draws["robot_mass"],
            speed_gain=robot.speed_gain * ratio,
            speed_integral_gain=robot.speed_integral_gain * ratio,
        )
    trolley_changes = {k: draws[k] for k in ("rolling_resistance",) if k in draws}
    if "trolley_mass" in draws:
        trolley_changes["mass"] = draws["trolley_mass"]
    coupling_changes = {k: draws[k] for k in ("free_play", "stiffness", "holding_force") if k in draws}
    return dataclasses.replace(
        config,
        robot=dataclasses.replace(robot, **robot_changes),
        trolley=dataclasses.replace(trolley, **trolley_changes),
        coupling=dataclasses.replace(coupling, **coupling_changes),
        randomization=dataclasses.replace(config.randomization, enabled=False),
    )


def sensing_levels(draws: dict[str, float]) -> dict[str, float]:
    """The per-step levels of :data:`SENSING_FACTORS` from ``draws`` (0 for the factors not drawn)."""
    return {name: draws.get(name, default) for name, default in SENSING_FACTORS.items()}


def randomizes_physics(config: EnvConfig) -> bool:
    """True if the randomization is on and draws any physical factor."""
    r = config.randomization
    return r.enabled and any(name in r.factors for name in PHYSICS_FACTORS)


def refuse_physics(config: EnvConfig, backend: str) -> None:
    """Refuse ``config`` if it randomizes a physical factor, for the backend named ``backend``, which cannot
    change its physics (real robots).

    Raises:
        ConfigError: naming the first physical factor drawn.
    """
    if randomizes_physics(config):
        physical = [k for k in config.randomization.factors if k in PHYSICS_FACTORS]
        raise ConfigError(
            f"randomization.{physical[0]}: the {backend} backend cannot change its physics "
            f"(no set_physics); randomize only sensing and actuation factors with it"
        )
