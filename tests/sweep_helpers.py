"""Stand-in episodes for tests/test_sweep.py, in a module Ray's workers can import (``tests.sweep_helpers``)."""

from __future__ import annotations

import os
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


def mended_episode(policy: Any, scenario: str, condition: Any, seed: int) -> dict[str, Any]:
    """:func:`fake_episode` once its seed 13 is fixed: the same rows, and a success for 13 too."""
    return fake_episode(policy, scenario, condition, 12 if seed == 13 else seed)


def slow_episode(policy: Any, scenario: str, condition: Any, seed: int) -> dict[str, Any]:
    """An episode that takes 30 s (for the timeout)."""
    time.sleep(30.0)
    return {}


def crashing_episode(policy: Any, scenario: str, condition: Any, seed: int) -> dict[str, Any]:
    """Kills its worker process for seed 11 after 1.5 s (a crash in native code), else :func:`fake_episode`.

    (The wait lets the reply of the call before it leave the worker: an actor that dies at once can take
    that reply with it, and the pool then charges that call, the oldest unfinished one, for the death; 1.5 s,
    not less, as a loaded 2-core machine can hold Ray's reply back for a while.)
    """
    if seed == 11:
        time.sleep(1.5)
        os._exit(3)
    return fake_episode(policy, scenario, condition, seed)


def pid_episode(policy: Any, scenario: str, condition: Any, seed: int) -> dict[str, Any]:
    """:func:`fake_episode` with the worker's process id as its ``steps``."""
    return {**fake_episode(policy, scenario, condition, seed), "steps": os.getpid()}


def slow_for_10(policy: Any, scenario: str, condition: Any, seed: int) -> dict[str, Any]:
    """:func:`slow_episode` for seed 10, else :func:`fake_episode`."""
    episode = slow_episode if seed == 10 else fake_episode
    return episode(policy, scenario, condition, seed)


def sleepy_episode(seconds: float, policy: Any, scenario: str, condition: Any, seed: int) -> dict[str, Any]:
    """:func:`pid_episode` after sleeping ``seconds`` (s); bind them with :func:`functools.partial`."""
    time.sleep(seconds)
    return pid_episode(policy, scenario, condition, seed)


class SlowToStart:
    """``episode`` (an episode function) that takes ``seconds`` (s) to unpickle: an actor given it starts late."""

    def __init__(self, seconds: float, episode: Any) -> None:
        self.seconds, self.episode = seconds, episode

    def __setstate__(self, state: dict[str, Any]) -> None:
        time.sleep(state["seconds"])  # in the new actor's process, building the actor
        self.__dict__.update(state)

    def __call__(self, policy: Any, scenario: str, condition: Any, seed: int) -> dict[str, Any]:
        return self.episode(policy, scenario, condition, seed)


def any_policy(**kwargs: Any) -> Any:
    """An entry point that takes any keyword (``**kwargs``), for the check of what a sweep file may set."""
    return kwargs
