"""TrolleyQueue-v0 after an episode ends or a reset fails: latched, nothing applied, zeros sent, until a reset
succeeds (the same rule on the real robots: tests/test_real_faults.py)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import trolley_env  # noqa: F401  (registers the envs)
from trolley_env.config import ConfigError
from tests.test_env import make, run


def test_bad_reset_options_leave_the_env_usable() -> None:
    """A reset with bad options raises naming them, latches (the old episode is not stepped on), and the next
    good reset works with the env's own scenario."""
    env = make("random")
    env.reset(seed=0)
    with pytest.raises(ConfigError, match="nope"):
        env.reset(options={"scenario": "nope"})
    with pytest.raises(RuntimeError, match=r"the last reset\(\) failed"):
        env.step(np.zeros(4, dtype=np.float32))
    with pytest.raises(ValueError, match="scenaro"):
        env.reset(options={"scenaro": "u_turn"})
    _, info = env.reset(seed=1)  # still a random hall, and it works
    assert info["scenario"].name.startswith("random_hall")
    env.close()


class _StopCounter:
    """Wraps a backend; counts stop() calls and records every command it is asked to apply."""

    def __init__(self, inner):  # type: ignore[no-untyped-def]
        self.inner, self.stops, self.commands = inner, 0, []

    def __getattr__(self, name):  # type: ignore[no-untyped-def]
        return getattr(self.inner, name)

    def step(self, command):  # type: ignore[no-untyped-def]
        self.commands.append(np.array(command))
        return self.inner.step(command)

    def stop(self) -> None:
        self.stops += 1
        self.inner.stop()


def _counting_factory():  # type: ignore[no-untyped-def]
    """A backend factory for gym.make whose PyBullet backends are wrapped in :class:`_StopCounter`, and the list
    of the counters it made."""
    from trolley_env.backends.pybullet_sim import PyBulletBackend

    counters: list[_StopCounter] = []

    def factory(config, render_mode):  # type: ignore[no-untyped-def]
        counters.append(_StopCounter(PyBulletBackend(config)))
        return counters[-1]

    return factory, counters


@pytest.mark.parametrize("end", ["distance_break", "time_limit"])
def test_an_ended_episode_is_latched_until_reset(end: str) -> None:
    """After any episode end, step() stops the robots again, applies nothing and raises; reset() unlatches."""
    factory, counters = _counting_factory()
    config = {"termination": {"time_limit_s": 1.0}} if end == "time_limit" else None
    env = gym.make("TrolleyQueue-v0", scenario="straight", config=config, backend=factory)
    env.reset(seed=0)
    action = [1.0, 0.0, -1.0, 0.0] if end == "distance_break" else [0.0, 0.0, 0.0, 0.0]
    info, _ = run(env, action, 100)
    assert info.get("termination", "time_limit") == end
    backend = counters[0]
    applied, stops = len(backend.commands), backend.stops
    assert stops == 1  # the env stopped the robots at the episode's end
    for _ in range(3):
        with pytest.raises(RuntimeError, match=f"episode has ended \\({end}\\); call reset"):
            env.step(np.array(action, dtype=np.float32))
    assert len(backend.commands) == applied and backend.stops == stops + 3  # nothing applied; stopped again
    env.reset(seed=1)
    env.step(np.zeros(4, dtype=np.float32))
    assert len(backend.commands) == applied + 1
    env.close()


@pytest.mark.parametrize(("stack", "limit"), [("shield", "gym.make"), ("shield", "env"), ("bare", "gym.make")])
def test_a_wrappers_time_limit_stops_and_latches_as_the_envs_own_does(stack: str, limit: str) -> None:
    """gym.make(..., max_episode_steps=5) truncates in gymnasium's TimeLimit, which the env never sees: the
    ``EpisodeEnd`` wrapper gym.make puts around it, and the shield, end the env's episode for it (the robots
    stopped once, the sixth command never applied, step() raises and stops them again), as its own ends are; an
    end of the env's own (termination.time_limit_s) keeps its reason and its one stop. After a reset it drives."""
    from trolley_env.wrappers import SafetyShield

    factory, counters = _counting_factory()
    kwargs = {"max_episode_steps": 5} if limit == "gym.make" else {"config": {"termination": {"time_limit_s": 0.5}}}
    env = gym.make("TrolleyQueue-v0", scenario="straight", backend=factory, **kwargs)
    if stack == "shield":
        env = SafetyShield(env)
    env.reset(seed=0)
    forward = np.array([0.5, 0.0, 0.5, 0.0], dtype=np.float32)
    for _ in range(5):
        _, _, terminated, truncated, _ = env.step(forward)
    assert truncated and not terminated
    backend = counters[0]
    assert len(backend.commands) == 5 and backend.stops == 1
    reason = "ended by a wrapper: truncated" if limit == "gym.make" else "time_limit"
    with pytest.raises(RuntimeError, match=f"episode has ended \\({reason}\\); call reset"):
        env.step(forward)
    assert len(backend.commands) == 5 and backend.stops == 2  # the sixth command never reached the robots; zeros
    env.reset(seed=1)
    env.step(forward)
    assert len(backend.commands) == 6
    env.close()


def test_a_failed_reset_is_latched_until_a_reset_succeeds() -> None:
    """A reset that raises mid-episode (here: no path at 30 deg of steering) leaves no episode to step; the
    old episode's next command is never applied, and the next reset that succeeds unlatches."""
    from trolley_env.planning import PlanningError

    env = gym.make("TrolleyQueue-v0", scenario="straight", config={"planner": {"steer_deg": 30.0}})
    env.reset(seed=0)
    env.step(np.zeros(4, dtype=np.float32))
    with pytest.raises(PlanningError, match="no path"):
        env.reset(seed=1, options={"scenario": "u_turn"})
    with pytest.raises(RuntimeError, match=r"episode has ended \(the last reset\(\) failed\)"):
        env.step(np.zeros(4, dtype=np.float32))
    env.reset(seed=2, options={"scenario": "straight"})
    _, _, terminated, truncated, _ = env.step(np.zeros(4, dtype=np.float32))
    assert not (terminated or truncated)
    env.close()


def test_a_closed_env_refuses_to_step_and_to_be_copied() -> None:
    """step() after close() raises (it returned a made-up end-of-episode step before); reset() fails in the
    closed backend; an env, which owns its simulation, cannot be copied or pickled into a second driver of it."""
    import copy
    import pickle

    from trolley_env.backends.base import BackendError

    env = make()
    env.reset(seed=0)
    for clone in (copy.copy, copy.deepcopy, pickle.dumps):
        with pytest.raises(TypeError, match="cannot be copied or pickled"):
            clone(env.unwrapped)
    env.close()
    with pytest.raises(RuntimeError, match="the env is closed"):
        env.step(np.zeros(4, dtype=np.float32))
    with pytest.raises(BackendError, match="closed"):
        env.reset(seed=1)
    env.close()  # idempotent
