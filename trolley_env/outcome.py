"""What one step of ``TrolleyQueue-v0`` comes to: its termination, its reward terms and its info.

Pure functions of the env's config and the step's snapshots. Everything judged here is the *plant's*
(``plant``: the true state's snapshot); the measured snapshot (``sensed``) is only reported beside it.
Without randomization the two are one object. The env's docstring documents the terms and the keys.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from trolley_env.backends.base import Measurement
from trolley_env.config import EnvConfig
from trolley_env.observation import Snapshot
from trolley_env.scenarios import Scenario


def _phi_max(snap: Snapshot) -> float:
    """``max |phi_i|`` (rad) of ``snap``, on Python floats: the array's values, cheaper to compare."""
    return max(map(abs, snap.phi.tolist()))


def termination(config: EnvConfig, plant: Snapshot, collision: bool, scenario: Scenario) -> str | None:
    """Why the episode ends at ``plant`` (``collision``: the step touched an obstacle), or None."""
    term = config.termination
    if collision:
        return "collision"
    if abs(plant.l_error) > term.distance_tolerance:
        return "distance_break"
    if _phi_max(plant) > math.radians(term.angle_limit_deg):
        return "angle_break"
    goal, (x, y, _) = scenario.goal, plant.pose.tolist()
    if math.hypot(x - goal[0], y - goal[1]) <= scenario.goal_radius:
        return "goal_reached"
    return None


def max_steps(config: EnvConfig, path_length: float) -> int:
    """The episode's limit in control steps: ``config.termination.time_limit_s``, by default 3 x ``path_length``
    (m) / ``v_max`` + 20 s."""
    limit = config.termination.time_limit_s
    if limit is None:
        limit = 3.0 * path_length / config.limits.v_max + 20.0
    return int(math.ceil(limit * config.control_hz))


def reward_terms(
    config: EnvConfig, plant: Snapshot, progress: float, action: NDArray[np.float64], ending: str | None
) -> dict[str, float]:
    """The step's reward terms: ``progress`` (m of arc length gained this step), ``action`` the clipped
    normalised action (4,), ``ending`` the step's termination (None: none)."""
    w, term = config.reward, config.termination
    l_err = plant.l_error / term.distance_tolerance
    limit = math.radians(term.angle_limit_deg)
    phi0, phi1 = plant.phi.tolist()
    phi0, phi1 = phi0 / limit, phi1 / limit
    a0, a1, a2, a3 = action.tolist()
    # np.mean of the squares written out: x * x, as numpy squares (pow(x, 2) can differ in the last bit), and
    # the sums in numpy's order, at a fraction of its cost
    return {
        "progress": w.progress * progress / (config.limits.v_max * config.dt),
        "tracking": -w.tracking * plant.errors.lateral**2,
        "heading": -w.heading * plant.errors.heading**2,
        "formation": -w.formation * (l_err**2 + (phi0 * phi0 + phi1 * phi1) / 2),
        "effort": -w.effort * ((((a0 * a0 + a1 * a1) + a2 * a2) + a3 * a3) / 4),
        "success": w.success if ending == "goal_reached" else 0.0,
        "failure": -w.failure if ending not in (None, "goal_reached") else 0.0,
    }


def step_info(
    config: EnvConfig, plant: Snapshot, sensed: Snapshot, measurement: Measurement, ending: str | None
) -> dict[str, Any]:
    """The info every step and reset share (the env adds its step's or its reset's own keys)."""
    cost_cfg = config.cost
    phi_max = _phi_max(plant)
    unsafe = abs(plant.l_error) > cost_cfg.safe_distance or phi_max > math.radians(cost_cfg.safe_angle_deg)
    info: dict[str, Any] = {
        "state": measurement.state.copy(),
        "L_error": plant.l_error,
        "phi": plant.phi.copy(),
        "L_error_measured": sensed.l_error,
        "phi_measured": sensed.phi.copy(),
        "is_success": ending == "goal_reached",
        "cost": float(unsafe or ending not in (None, "goal_reached")),
        "progress": plant.errors.s,
        "progress_measured": sensed.errors.s,
        "time": measurement.time,
        **measurement.info,
    }
    if ending is not None:
        info["termination"] = ending
    return info
