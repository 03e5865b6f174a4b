"""Stand-in episodes for tests/test_sweep.py, in a module Ray's workers can import (``tests.sweep_helpers``)."""

from __future__ import annotations

import time
from typing import Any


def fake_episode(policy: Any, scenario: str, condition: Any, seed: int) -> dict[str, Any]:
    """A cheap episode: raises for seed 13, else a success whose metrics and physics draw follow the seed."""
    if seed == 13:
        raise RuntimeError(f"episode {seed} broke")
    return {
        "termination": "goal_reached",
        "success": True,
        "steps": 10,
        "time_s": 1.0,
        "phi_max_deg": 40.0 + seed,
        "distance_error_cm_mean": 0.1,
        "distance_error_cm_max": 0.2,
        "phi_above_50_share": 0.0,
        "physics.trolley_mass": 15.0 + seed,
    }


def slow_episode(policy: Any, scenario: str, condition: Any, seed: int) -> dict[str, Any]:
    """An episode that takes 30 s (for the timeout)."""
    time.sleep(30.0)
    return {}
