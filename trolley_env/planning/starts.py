"""Where an episode's plan starts: a random hall that can be planned, or the pose the robots stand at.

The env plans every episode through :class:`EpisodePlans` (a fixed scenario once, a random hall at every
reset) or :func:`plan_from`: a simulated episode starts at its scenario's start; robots that cannot be placed
start where they stand.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from numpy.typing import NDArray

from trolley_env import model
from trolley_env.config import EnvConfig, StartConfig
from trolley_env.planning.errors import PlanningError, format_pose
from trolley_env.planning.path import Path
from trolley_env.planning.planner import plan
from trolley_env.halls import random_hall
from trolley_env.scenarios import RandomHalls, Scenario

#: How many random halls ``scenario="random"`` draws before giving up on a plannable one.
RANDOM_ATTEMPTS = 20


def plannable_random_hall(rng: np.random.Generator, trolleys: int | None, config: EnvConfig) -> tuple[Scenario, Path]:
    """A random hall drawn from ``rng`` (:func:`~trolley_env.halls.random_hall`) and its plan: the first of
    :data:`RANDOM_ATTEMPTS` draws that plans.

    Raises:
        PlanningError: none of them did (the last one's reason named).
    """
    errors = []
    for _ in range(RANDOM_ATTEMPTS):
        scenario = random_hall(rng, trolleys)
        try:
            return scenario, plan(scenario, config)
        except PlanningError as err:
            errors.append(str(err))
    raise PlanningError(f"no plannable random hall in {RANDOM_ATTEMPTS} draws; last: {errors[-1]}")


class EpisodePlans:
    """The scenario and path of each episode: a fixed scenario planned once and its plan reused while the
    scenario stays the same, a random hall drawn and planned at every reset."""

    def __init__(self, config: EnvConfig) -> None:
        self._config = config
        self._cached: tuple[Scenario, Path] | None = None  # the last fixed scenario and its plan

    def plan(self, spec: Scenario | RandomHalls, rng: np.random.Generator) -> tuple[Scenario, Path, bool]:
        """The episode's scenario, its path, and whether this call planned it (False: the cached plan); a random
        hall is drawn from ``rng``.

        Raises:
            PlanningError: no path, or a start within the goal's radius (:func:`check_start`).
        """
        if not isinstance(spec, Scenario):
            return (*plannable_random_hall(rng, spec.trolleys, self._config), True)
        check_start(spec)
        planned = self._cached is None or self._cached[0] != spec
        if planned:
            self._cached = (spec, plan(spec, self._config))
        assert self._cached is not None
        return (*self._cached, planned)


def goal_gap(scenario: Scenario, pose: tuple[float, float, float]) -> float:
    """How far (m) the system ``pose``'s midpoint is from ``scenario``'s goal: within ``goal_radius`` an
    episode ends at its first step."""
    return math.hypot(pose[0] - scenario.goal[0], pose[1] - scenario.goal[1])


def perturbed_start(
    scenario: Scenario, l_ref: float, noise: StartConfig, rng: np.random.Generator
) -> NDArray[np.float64]:
    """The state ``(6,)`` an episode starts from: ``scenario``'s start pose moved uniformly by ``noise``
    (position +- ``position_noise`` m on each axis, yaw +- ``yaw_noise_deg``), the robots ``l_ref`` (m) apart."""
    dxy = rng.uniform(-noise.position_noise, noise.position_noise, 2)
    dyaw = math.radians(rng.uniform(-noise.yaw_noise_deg, noise.yaw_noise_deg))
    pose = np.array([scenario.start[0] + dxy[0], scenario.start[1] + dxy[1], scenario.start[2] + dyaw])
    return model.state_from_pose(pose, l_ref)


def check_start(scenario: Scenario) -> None:
    """Refuse a ``scenario`` whose start lies within its goal's radius (its episodes would end at their first
    step, rewarded as reached, whatever the policy does).

    Raises:
        PlanningError: naming the scenario, the distance and the radius.
    """
    gap = goal_gap(scenario, scenario.start)
    if gap <= scenario.goal_radius:
        raise PlanningError(
            f"{scenario.name}: its start {format_pose(scenario.start)} is {gap:.2f} m from its goal, inside its "
            f"goal_radius {scenario.goal_radius} m: an episode there would end at once; move the start or the goal"
        )


def plan_from(scenario: Scenario, pose: tuple[float, float, float], config: EnvConfig) -> tuple[Scenario, Path]:
    """``scenario`` started at the system ``pose`` ``(x m, y m, yaw rad)`` where the robots stand (robots that
    cannot be placed start every episode there: one after the first where the one before it ended), and its
    plan.

    Raises:
        PlanningError: the pose is within the goal's radius already (the episode would end at its first
            step), or no path leads from it; either message says where the robots stand.
    """
    gap = goal_gap(scenario, pose)
    where = f"the robots stand at {format_pose(pose)}, {gap:.2f} m from {scenario.name}'s goal"
    if gap <= scenario.goal_radius:
        raise PlanningError(
            f"{where}, inside its goal_radius {scenario.goal_radius} m: an episode there would end at once; "
            "drive them back (to the scenario's start, as for the first episode) before this reset"
        )
    here = dataclasses.replace(scenario, start=pose)
    try:
        return here, plan(here, config)
    except PlanningError as err:
        raise PlanningError(f"{where} (each episode starts where they stand): {err}") from None
