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


@pytest.mark.parametrize(
    ("stack", "kwargs", "message"),
    [
        ("bare", {"seed": -1}, "Seed must be greater or equal to zero"),  # gymnasium's own check, in the env
        ("mix", {"seed": -1}, "reset seed must be a non-negative integer or None, got -1"),
        ("mix", {"seed": "abc"}, "reset seed must be a non-negative integer or None, got 'abc'"),
        ("mix", {"options": "x"}, "reset options must be a mapping"),
    ],
)
def test_a_reset_refused_before_the_env_plans_stops_the_robots_and_latches(
    stack: str, kwargs: dict[str, object], message: str
) -> None:
    """A reset refused on its seed or options, in the env before its own checks or in ScenarioMix before the env
    is reached, stops the running episode's robots and latches as any failed reset does (they once drove on
    and the next step applied its command), with an error that names what was wrong."""
    from trolley_env.wrappers import ScenarioMix

    factory, counters = _counting_factory()
    env: gym.Env = gym.make("TrolleyQueue-v0", scenario="straight", backend=factory)  # type: ignore[type-arg]
    if stack == "mix":
        env = ScenarioMix(env, ["straight"])
    env.reset(seed=0)
    forward = np.array([0.5, 0.0, 0.5, 0.0], dtype=np.float32)
    env.step(forward)
    backend = counters[0]
    with pytest.raises(Exception, match=message):
        env.reset(**kwargs)  # type: ignore[arg-type]
    assert backend.stops == 1  # the robots were stopped
    with pytest.raises(RuntimeError, match=r"episode has ended \(the last reset\(\) failed\)"):
        env.step(forward)
    assert len(backend.commands) == 1  # the old episode's next command never applied
    env.reset(seed=1)
    env.step(forward)
    assert len(backend.commands) == 2
    env.close()


@pytest.mark.parametrize("where", ["shield_certify", "shield_report", "residual_report"])
def test_an_interrupt_inside_a_wrappers_step_stops_the_robots_and_latches(
    where: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A Ctrl-C that lands in a wrapper's step (the shield's QP before the env steps, its bookkeeping after, the
    residual's tracker after) stops the robots and latches the env as one inside the env's own step does: it
    once left the robots on their command and the next step drove on."""
    import trolley_env.wrappers
    from trolley_env.residual import TrackerResidual
    from trolley_env.wrappers import SafetyShield

    factory, counters = _counting_factory()
    env: gym.Env = SafetyShield(gym.make("TrolleyQueue-v0", scenario="straight", backend=factory))  # type: ignore[type-arg]
    if where.startswith("residual"):
        env = TrackerResidual(env)
    env.reset(seed=0)
    forward = np.array([0.5, 0.0, 0.5, 0.0], dtype=np.float32)
    env.step(forward)

    def ctrl_c(*args: object, **kwargs: object) -> None:
        raise KeyboardInterrupt

    target = {"shield_certify": (trolley_env.wrappers, "certify"), "shield_report": (SafetyShield, "_take_state"),
              "residual_report": (TrackerResidual, "_observe")}[where]
    monkeypatch.setattr(*target, ctrl_c)
    backend = counters[0]
    with pytest.raises(KeyboardInterrupt):
        env.step(forward)
    applied = len(backend.commands)
    assert applied == (1 if where == "shield_certify" else 2) and backend.stops == 1
    monkeypatch.undo()
    with pytest.raises(RuntimeError, match=r"episode has ended \(interrupted by KeyboardInterrupt\)"):
        env.step(forward)
    assert len(backend.commands) == applied and backend.stops == 2
    env.reset(seed=1)
    env.step(forward)
    assert len(backend.commands) == applied + 1
    env.close()


def test_an_interrupt_in_the_stop_at_an_episodes_end_stops_the_robots_again(monkeypatch: pytest.MonkeyPatch) -> None:
    """A Ctrl-C inside the stop at an episode's end (the time limit): the env stops the robots once more before
    the interrupt goes on, since it may have cut the first stop short; the end's reason is kept."""
    factory, counters = _counting_factory()
    env = gym.make("TrolleyQueue-v0", scenario="straight", config={"termination": {"time_limit_s": 0.3}},
                   backend=factory)
    env.reset(seed=0)
    backend = counters[0]
    stop = backend.stop

    def ctrl_c_once() -> None:
        monkeypatch.setattr(backend, "stop", stop)
        stop()  # counted
        raise KeyboardInterrupt

    monkeypatch.setattr(backend, "stop", ctrl_c_once)
    with pytest.raises(KeyboardInterrupt):
        run(env, [0.5, 0.0, 0.5, 0.0], 10)
    assert len(backend.commands) == 3 and backend.stops == 2
    with pytest.raises(RuntimeError, match=r"episode has ended \(time_limit\)"):
        env.step(np.zeros(4, dtype=np.float32))
    env.close()


def test_a_close_cut_short_still_refuses_to_step(monkeypatch: pytest.MonkeyPatch) -> None:
    """A Ctrl-C inside close() (in its stop): the env is closed all the same, step() refuses (it once stepped
    on, the backend's session still open)."""
    env = make()
    env.reset(seed=0)
    backend = env.unwrapped.backend  # type: ignore[attr-defined]
    close = backend.close

    def ctrl_c() -> None:
        monkeypatch.setattr(backend, "close", close)
        raise KeyboardInterrupt

    monkeypatch.setattr(backend, "close", ctrl_c)
    with pytest.raises(KeyboardInterrupt):
        env.close()
    with pytest.raises(RuntimeError, match="the env is closed"):
        env.step(np.zeros(4, dtype=np.float32))
    env.close()  # the backend's own close, this time


def test_a_measurement_that_fails_after_the_imperfect_world_stepped_latches(monkeypatch: pytest.MonkeyPatch) -> None:
    """A ValueError from the imperfect world's measurement, after the plant has moved, is not a refused command
    (which leaves the episode running): it comes up as a RuntimeError and the episode is stopped and latched."""
    from trolley_env.backends.imperfect import ImperfectBackend

    env = make(config={"randomization": {"enabled": True, "pose_noise": [0.01, 0.01]}})
    env.reset(seed=0)

    def bad_sense(*args: object) -> None:
        raise ValueError("a bad measurement")

    monkeypatch.setattr(ImperfectBackend, "_sense", bad_sense)
    with pytest.raises(RuntimeError, match="measurement failed after the step: a bad measurement"):
        env.step(np.zeros(4, dtype=np.float32))
    with pytest.raises(RuntimeError, match=r"episode has ended \(interrupted by RuntimeError\)"):
        env.step(np.zeros(4, dtype=np.float32))
    env.close()


def test_a_residual_reset_cut_short_steps_nothing_on_the_old_path(monkeypatch: pytest.MonkeyPatch) -> None:
    """A Ctrl-C in TrackerResidual's reset after the env's reset (in its tracker): the wrapper refuses to step
    (it once stepped the new episode on the last one's tracker command) and the env is latched as after a
    failed reset."""
    from trolley_env.residual import TrackerResidual

    factory, counters = _counting_factory()
    env = TrackerResidual(gym.make("TrolleyQueue-v0", scenario="straight", backend=factory))
    env.reset(seed=0)
    env.step(np.zeros(4, dtype=np.float32))

    def ctrl_c(*args: object) -> None:
        raise KeyboardInterrupt

    monkeypatch.setattr(TrackerResidual, "_observe", ctrl_c)
    with pytest.raises(KeyboardInterrupt):
        env.reset(seed=1)
    monkeypatch.undo()
    with pytest.raises(RuntimeError, match=r"call reset\(\) before step\(\)"):
        env.step(np.zeros(4, dtype=np.float32))
    with pytest.raises(RuntimeError, match=r"episode has ended \(the last reset\(\) failed\)"):
        env.unwrapped.step(np.zeros(4, dtype=np.float32))
    assert len(counters[0].commands) == 1
    env.reset(seed=2)
    env.step(np.zeros(4, dtype=np.float32))
    assert len(counters[0].commands) == 2
    env.close()
