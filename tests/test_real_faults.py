"""TrolleyQueueReal-v0 against a fake robot side in this process: after an episode end nothing moves, and each
robot is stopped on its own when the other's publisher fails (rejected poses: tests/test_real_rejected_poses.py)."""

from __future__ import annotations

import time

import gymnasium as gym
import numpy as np
import pytest

from trolley_env import model
from trolley_env.backends.base import BackendError
from trolley_env.config import EnvConfig
from trolley_env.real.backend import RealBackend
from trolley_env.scenarios import load_scenario
from trolley_env.residual import TrackerResidual
from trolley_env.wrappers import SafetyShield
from tests.real_helpers import (
    L_REF,
    FakeRobots,
    free_endpoint,
    link_for,
    moving_speeds,
    real_env,
    step_action,
    step_speed,
    twists_of,
    wait_for,
    zeros_after_last_move,
)


# ---------------------------------------------------------------------------- latched ends: nothing moves after
V_MAX = EnvConfig().limits.v_max  #: m/s, the default limits the fake's env runs with
#: twists and expected speeds are the same float64 product (float32 action x v_max); 1e-9 m/s only absorbs
#: rounding, the steps' speeds are 0.006 m/s apart
SPEED_TOL = 1e-9


def expected_speeds(steps: int) -> list[object]:
    """The twist speeds (m/s) of :func:`step_action` 1..steps, as approx objects."""
    return [pytest.approx(step_speed(k, V_MAX), abs=SPEED_TOL) for k in range(1, steps + 1)]


def assert_latched_after(env: gym.Env, fake: FakeRobots, moved: int, zeros: int) -> None:  # type: ignore[type-arg]
    """After an episode end: a further step raises RuntimeError, and each robot got the moving twists of
    steps 1..``moved`` and after them nothing but at least ``zeros`` zero twists (plus the latched step's)."""
    with pytest.raises(RuntimeError, match="the episode has ended"):
        env.step(step_action(99))
    for robot in range(2):  # the latched step's stop is one more zero
        assert wait_for(lambda robot=robot: zeros_after_last_move(fake.twists, robot) >= zeros + 1), twists_of(
            fake.twists, robot
        )
    time.sleep(0.1)  # anything else in flight arrives
    for robot in range(2):
        assert moving_speeds(fake.twists, robot) == expected_speeds(moved)


@pytest.mark.parametrize("fault", ["stopped", "repeated_stamp"])
def test_poses_stale_before_a_step_send_only_zeros_and_latch(fault: str) -> None:
    """The mocap dies while the policy thinks: the next step's command must never go out."""
    fake = FakeRobots(link_for(free_endpoint()))
    try:
        env = real_env(fake)
        env.reset(seed=0)
        for k in (1, 2):
            _, _, terminated, _, _ = env.step(step_action(k))
            assert not terminated
        time.sleep(0.05)  # poses keep coming while the policy computes: they wait in the env's buffer ...
        if fault == "stopped":
            fake.streaming = False
        else:
            fake.repeat_stamp = True
        time.sleep(0.45)  # ... then none for longer than the stale timeout (0.3 s), before the next step
        _, _, terminated, truncated, info = env.step(step_action(3))
        assert terminated and not truncated and info["termination"] == "stale_pose"
        # step 3's twist never went out: the backend's stop and the env's end-of-episode stop are zeros
        assert_latched_after(env, fake, moved=2, zeros=2)
        env.close()
    finally:
        fake.close()


def test_a_failed_reset_latches_with_zeros() -> None:
    """A reset that raises mid-episode (the queue split while the user resets) leaves no episode to step: the
    next step raises and sends only zeros, not the stale episode's next command."""
    fake = FakeRobots(link_for(free_endpoint()))
    try:
        env = real_env(fake)
        env.reset(seed=0)
        for k in (1, 2):
            env.step(step_action(k))
        fake.state = model.state_from_pose([0.0, 0.0, 0.0], L_REF + 0.2)  # 20 cm too far apart
        time.sleep(0.05)
        with pytest.raises(BackendError, match="formation is broken at reset"):
            env.reset(seed=1)
        with pytest.raises(RuntimeError, match=r"the episode has ended \(the last reset\(\) failed\)"):
            env.step(step_action(3))
        for robot in range(2):
            assert wait_for(lambda robot=robot: zeros_after_last_move(fake.twists, robot) >= 1), twists_of(
                fake.twists, robot
            )
        time.sleep(0.1)  # anything else in flight arrives
        for robot in range(2):
            assert moving_speeds(fake.twists, robot) == expected_speeds(2)
        fake.state = model.state_from_pose([0.0, 0.0, 0.0], L_REF)  # the queue clamped again: a reset succeeds
        time.sleep(0.05)
        env.reset(seed=2)
        env.step(step_action(4))
        env.close()
    finally:
        fake.close()


@pytest.mark.parametrize("end", ["distance_break", "time_limit"])
def test_a_normal_episode_end_latches_with_zeros(end: str) -> None:
    fake = FakeRobots(link_for(free_endpoint()))
    try:
        env = real_env(fake, termination={"time_limit_s": 0.3 if end == "time_limit" else 60.0})
        env.reset(seed=0)
        for k in (1, 2):
            _, _, terminated, truncated, _ = env.step(step_action(k))
            assert not (terminated or truncated)
        if end == "distance_break":  # the queue splits: the robots 20 cm too far apart
            fake.state = model.state_from_pose([0.0, 0.0, 0.0], L_REF + 0.2)
            time.sleep(0.05)
        _, _, terminated, truncated, info = env.step(step_action(3))
        if end == "distance_break":
            assert terminated and info["termination"] == "distance_break"
        else:
            assert truncated and not terminated and "termination" not in info
        # the poses were fresh, so step 3's twist went out; then the env's end-of-episode stop
        assert_latched_after(env, fake, moved=3, zeros=1)
        env.close()
    finally:
        fake.close()


def test_a_slow_policy_with_live_poses_is_not_stale(robots: FakeRobots) -> None:
    """Poses dated from their stamps after a pause longer than the stale timeout are still fresh when live."""
    env = real_env(robots)
    env.reset(seed=0)
    env.step(step_action(1))
    time.sleep(0.5)  # the policy takes 5 control periods; the mocap keeps publishing
    _, _, terminated, _, info = env.step(step_action(2))
    assert not terminated, info.get("termination")
    # fresh poses read during the step's wait (every 10 ms from the fake mocap; 0.1 s, one control period, leaves
    # a loaded machine's thread stalls room), not the pose from before the pause
    assert info["overrun_s"] > 0.3 and info["pose_age_s"] < 0.1
    wait_for(lambda: len(moving_speeds(robots.twists, 1)) >= 2)
    assert moving_speeds(robots.twists, 1) == expected_speeds(2)
    env.close()


# ---------------------------------------------------------------------------- stop() zeroes each robot on its own
def _failing_put(payload: bytes, timestamp_ns: int) -> None:
    raise OSError("simulated publisher failure")


def _interrupt_once(target: object, name: str) -> None:
    """Make ``target.name`` raise KeyboardInterrupt on its next call only (a Ctrl-C that lands there)."""
    original = getattr(target, name)
    state = {"fired": False}

    def interrupted(*args: object, **kwargs: object) -> object:
        if not state["fired"]:
            state["fired"] = True
            raise KeyboardInterrupt
        return original(*args, **kwargs)

    setattr(target, name, interrupted)


@pytest.mark.parametrize(("broken", "failure"), [(0, "error"), (1, "error"), (0, "ctrl_c")])
def test_stop_zeroes_the_other_robot_when_one_put_raises(
    broken: int, failure: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A robot whose put fails does not keep the other from its zero: an error is swallowed (stop never raises
    on one); a Ctrl-C that lands in one robot's put goes on after the other robot's zero, and the robot it cut
    short gets its zero once more first (it was once left on its last command)."""
    fake = FakeRobots(link_for(free_endpoint()))
    backend = RealBackend(EnvConfig(), fake.link)
    try:
        backend.reset(load_scenario("straight"), np.zeros(6))
        backend.step(np.array([0.3, 0.0, 0.3, 0.0]))
        assert wait_for(lambda: all(twists_of(fake.twists, r) and twists_of(fake.twists, r)[-1].moving for r in (0, 1)))
        healthy = 1 - broken
        if failure == "error":
            monkeypatch.setattr(backend._publishers[broken], "put", _failing_put)
            backend.stop()  # must not raise
        else:
            _interrupt_once(backend._publishers[broken], "put")
            with pytest.raises(KeyboardInterrupt):
                backend.stop()
        assert wait_for(lambda: not twists_of(fake.twists, healthy)[-1].moving)
        # an error: its put failed, it never got the zero; a Ctrl-C: its zero sent again, after the other's
        if failure == "error":
            time.sleep(0.1)  # a zero that was sent would be here by now
            assert twists_of(fake.twists, broken)[-1].moving
        else:
            assert wait_for(lambda: not twists_of(fake.twists, broken)[-1].moving, 5.0)
        last = twists_of(fake.twists, healthy)[-1]
        assert (last.linear, last.angular) == (0.0, 0.0)  # ... and the other one got its zero all the same
    finally:
        backend.close()
        fake.close()


@pytest.mark.parametrize("broken", [0, 1])
def test_a_failing_publisher_in_step_still_stops_the_other_robot(broken: int, monkeypatch: pytest.MonkeyPatch) -> None:
    fake = FakeRobots(link_for(free_endpoint()))
    try:
        env = real_env(fake)
        env.reset(seed=0)
        env.step(step_action(1))
        monkeypatch.setattr(env.unwrapped.backend._publishers[broken], "put", _failing_put)
        _, _, terminated, _, info = env.step(step_action(2))
        assert terminated and info["termination"] == "backend_exception"
        healthy = 1 - broken
        assert wait_for(lambda: zeros_after_last_move(fake.twists, healthy) >= 2)  # the backend's and the env's stops
        time.sleep(0.1)
        # robot 0 publishes first: when it fails, robot 1 never got step 2's twist; when robot 1 fails, robot 0 did
        assert moving_speeds(fake.twists, healthy) == expected_speeds(2 if broken == 1 else 1)
        monkeypatch.undo()
        env.close()
    finally:
        fake.close()


# ---------------------------------------------------------------------------- rejected poses, counted and reported


# ---------------------------------------------------------------------------- a bad action stops the robots
@pytest.mark.parametrize("stack", ["bare", "shielded", "residual"])
def test_a_nan_action_stops_the_robots_before_it_raises(stack: str) -> None:
    """A policy that emits NaN gets ValueError, and the robots get zeros at once, not their last twist
    until the controllers' cmd_vel timeout; a valid action afterwards moves them again (the bare env, the
    shield, and the residual action in the shield, as the shipped PPO runs are stacked)."""
    fake = FakeRobots(link_for(free_endpoint()))
    try:
        env = real_env(fake)
        if stack != "bare":
            env = SafetyShield(env)
        if stack == "residual":
            env = TrackerResidual(env, scale=0.3)
        env.reset(seed=0)
        env.step(step_action(1))
        assert wait_for(lambda: all(moving_speeds(fake.twists, r) for r in (0, 1)))
        with pytest.raises(ValueError, match="finite"):
            env.step(np.array([np.nan, 0.0, 0.0, 0.0], np.float32))
        for robot in range(2):
            assert wait_for(lambda robot=robot: zeros_after_last_move(fake.twists, robot) >= 1), twists_of(
                fake.twists, robot
            )
        _, _, terminated, truncated, _ = env.step(step_action(2))
        assert not (terminated or truncated)
        assert wait_for(lambda: twists_of(fake.twists, 1)[-1].moving)
        env.close()
    finally:
        fake.close()


# ---------------------------------------------------------------------------- a Ctrl-C inside a step
@pytest.mark.parametrize("where", ["between_the_puts", "in_the_wait", "after_the_backend"])
def test_a_keyboard_interrupt_inside_a_step_stops_both_robots_and_latches(where: str) -> None:
    """A Ctrl-C between robot 0's and robot 1's twist, while the step waits out its period, or in the env's
    own bookkeeping after the twists went out: it propagates, both robots get zeros (never one of them on the
    new command and the other on the old one), and the env is latched until reset()."""
    fake = FakeRobots(link_for(free_endpoint()))
    try:
        env = real_env(fake)
        env.reset(seed=0)
        env.step(step_action(1))
        backend = env.unwrapped.backend
        if where == "between_the_puts":
            _interrupt_once(backend._publishers[1], "put")
        elif where == "in_the_wait":
            _interrupt_once(backend, "_wait_until")
        else:
            _interrupt_once(env.unwrapped, "_digest")
        with pytest.raises(KeyboardInterrupt):
            env.step(step_action(2))
        for robot in range(2):
            assert wait_for(lambda robot=robot: zeros_after_last_move(fake.twists, robot) >= 1), twists_of(
                fake.twists, robot
            )
        with pytest.raises(RuntimeError, match=r"the episode has ended \(interrupted by KeyboardInterrupt\)"):
            env.step(step_action(3))
        time.sleep(0.1)
        assert moving_speeds(fake.twists, 0) == expected_speeds(2)  # robot 0 got step 2's twist, then zeros
        assert moving_speeds(fake.twists, 1) == expected_speeds(1 if where == "between_the_puts" else 2)
        env.reset(seed=1)  # a reset starts the next episode
        env.step(step_action(4))
        env.close()
    finally:
        fake.close()


def test_a_reset_that_raises_mid_episode_stops_the_robots_at_once() -> None:
    """A reset refused before it reaches the robots (a bad option) must not leave the running episode's last
    twist in force until the controllers' cmd_vel timeout."""
    fake = FakeRobots(link_for(free_endpoint()))
    try:
        env = real_env(fake)
        env.reset(seed=0)
        env.step(step_action(1))
        with pytest.raises(ValueError, match="unknown reset option"):
            env.reset(options={"bogus": 1})
        for robot in range(2):
            assert wait_for(lambda robot=robot: zeros_after_last_move(fake.twists, robot) >= 1), twists_of(
                fake.twists, robot
            )
        env.close()
    finally:
        fake.close()


def test_the_backend_does_not_step_after_a_failed_reset() -> None:
    """The backend itself refuses step() after a reset that raised (not the previous episode's clock and map)."""
    fake = FakeRobots(link_for(free_endpoint()))
    backend = RealBackend(EnvConfig(), fake.link)
    try:
        backend.reset(load_scenario("straight"), np.zeros(6))
        backend.step(np.array([0.3, 0.0, 0.3, 0.0]))
        fake.state = model.state_from_pose([0.0, 0.0, 0.0], L_REF + 0.2)
        time.sleep(0.05)
        with pytest.raises(BackendError, match="formation is broken"):
            backend.reset(load_scenario("straight"), np.zeros(6))
        count = len(fake.twists)
        with pytest.raises(BackendError, match="before reset") as err:
            backend.step(np.array([0.3, 0.0, 0.3, 0.0]))
        assert err.value.reason == "not_reset"
        time.sleep(0.1)
        assert not any(t.moving for t in fake.twists[count:])
    finally:
        backend.close()
        fake.close()

