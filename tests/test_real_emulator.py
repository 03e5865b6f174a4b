"""TrolleyQueueReal-v0 end to end against the emulator, started as a separate process on a free port."""

from __future__ import annotations

import os
import signal
import sys
import threading
import time
import warnings
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import trolley_env  # noqa: F401  (registers the envs)
from tests.real_helpers import (
    CmdVelTap,
    EmulatorProcess,
    free_endpoint,
    moving_speeds,
    step_action,
    step_speed,
    twists_of,
    wait_for,
    zeros_after_last_move,
)
from trolley_env.backends.base import BackendError
from trolley_env.config import ConfigError, EnvConfig
from trolley_env.real import graph, wire
from trolley_env.real.config import LinkConfig

FORWARD = np.array([0.5, 0.0, 0.5, 0.0], np.float32)  # 0.3 m/s each
V_MAX = EnvConfig().limits.v_max  #: m/s
#: the tapped twists and the expected speeds are the same float64 product (float32 action x v_max): 1e-9 m/s
#: only absorbs rounding, the steps' speeds are 0.006 m/s apart
SPEED_TOL = 1e-9


def real_env(emu: EmulatorProcess, mode: str = "bridge", time_limit_s: float | None = None, **config: object) -> gym.Env:  # type: ignore[type-arg]
    """TrolleyQueueReal-v0 on ``straight`` against ``emu``, taking raw actions (``require_certified: false``:
    these tests drive the link's mechanics; the reference stack's and the shield's runs keep the default)."""
    if time_limit_s is not None:
        config["termination"] = {"time_limit_s": time_limit_s}
    link = {"mode": mode, "endpoint": emu.endpoint, "require_certified": False}
    return gym.make("TrolleyQueueReal-v0", scenario="straight", link=link, config=config or None)


def drive(env: gym.Env, steps: int) -> tuple[dict, int]:  # type: ignore[type-arg]
    info: dict = {}
    for k in range(1, steps + 1):
        _, _, terminated, truncated, info = env.step(FORWARD)
        if terminated or truncated:
            return info, k
    return info, steps


def assert_nothing_moves_after_the_end(env: gym.Env, tap: CmdVelTap, zeros: int) -> None:  # type: ignore[type-arg]
    """A step after the episode's end raises RuntimeError, and each robot's last moving twist is followed by
    at least ``zeros`` zero twists from the episode's end plus the latched step's."""
    with pytest.raises(RuntimeError, match="the episode has ended"):
        env.step(step_action(99))
    for robot in range(2):
        assert wait_for(lambda robot=robot: zeros_after_last_move(tap.twists, robot) >= zeros + 1), twists_of(
            tap.twists, robot
        )
    time.sleep(0.1)  # anything else in flight arrives


def speeds(steps: range) -> list[object]:
    """The twist speeds (m/s) of :func:`step_action` over ``steps``, as approx objects."""
    return [pytest.approx(step_speed(k, V_MAX), abs=SPEED_TOL) for k in steps]


def graph_nodes(endpoint: str, expected: int, timeout_s: float = 3.0) -> dict[str, list[str]]:
    """The entity kinds per node name in rmw_zenoh's graph, seen by a fresh client on ``endpoint``."""
    session = wire.open_session(endpoint, listen=False, timeout_s=2.0)
    try:
        deadline = time.monotonic() + timeout_s
        while len(keys := graph.graph_keys(session, 0)) != expected and time.monotonic() < deadline:
            time.sleep(0.05)
    finally:
        session.close()
    nodes: dict[str, list[str]] = {}
    for key in keys:
        parts = key.split("/")
        nodes.setdefault(parts[8], []).append(parts[5])
    return {name: sorted(kinds) for name, kinds in nodes.items()}


@pytest.mark.parametrize("mode", ["bridge", "rmw_zenoh"])
def test_episode_against_the_emulator(mode: str) -> None:
    with EmulatorProcess("--mode", mode, "--scenario", "straight") as emu:
        tap = CmdVelTap(LinkConfig(mode=mode, endpoint=emu.endpoint))  # what the robots receive
        env = real_env(emu, mode, time_limit_s=2.0)
        _, info = env.reset(seed=0)
        np.testing.assert_allclose(info["state"], [0.99, 0, 0, -0.99, 0, 0], atol=1e-6)  # the scenario's start
        start = info["state"].copy()
        nodes = graph_nodes(emu.endpoint, 12 if mode == "rmw_zenoh" else 0)
        if mode == "rmw_zenoh":  # both sides in rmw_zenoh's graph: the emulator also echoes on cmd_vel_out
            assert nodes == {
                "robot_emulator": ["MP", "MP", "MP", "MP", "MS", "MS", "NN"],
                "trolley_env": ["MP", "MP", "MS", "MS", "NN"],
            }
        else:
            assert nodes == {}  # the bridge announces the topics to DDS itself
        stamp = env.unwrapped.backend.intake.fresh[0].pose.stamp  # the emulator's physics time (s, on the wall clock)
        info, steps = drive(env, 40)
        # physics time, not wall time: a loaded machine stalls the emulator's real-time loop, which then catches
        # up with the newest command, so the robots may travel 0.3 m/s x more than the episode's 2 s
        span = env.unwrapped.backend.intake.fresh[0].pose.stamp - stamp
        assert steps == 20 and "termination" not in info  # truncated at the 2 s limit, formation intact
        travelled = info["state"][[0, 3]] - start[[0, 3]]
        assert np.all(travelled > 0.4) and np.all(travelled < 0.3 * span + 0.05), (travelled, span)  # <= 0.3 m/s
        # bounds, not reproductions: these runs go by the wall clock, so their numbers move from run to run
        assert abs(info["L_error"]) < 0.02
        assert info["step_duration_s"] == pytest.approx(0.1, abs=0.03)
        assert 0.2 < env.unwrapped._measurement.velocity[0] < 0.35  # estimated from poses, leader flipped
        assert_nothing_moves_after_the_end(env, tap, zeros=1)  # the env's stop at the time limit
        for robot in range(2):  # one moving twist per step, the last one the 20th step's
            assert len(moving_speeds(tap.twists, robot)) == 20
        env.close()
        tap.close()
        assert emu.terminate() == 0
        assert any("cmd_vel accepted" in line for line in emu.lines)
        accepted = [line for line in emu.lines if "cmd_vel accepted" in line][0]
        assert "dropped [0, 0]" in accepted


@pytest.mark.parametrize(("robots", "env"), [("humble", "jazzy"), ("jazzy", "humble")])
def test_a_distro_mismatch_fails_at_reset_naming_both_hashes(robots: str, env: str) -> None:
    """The emulator plays robots of another distribution: its subscriptions carry their hash, no command
    would ever match, and reset fails at once naming both hashes and their distributions."""
    # rosidl's RIHS01 of TwistStamped (hpmicro/hpm_sdk middleware/microros/kilted/include/geometry_msgs/geometry_msgs/
    # msg/detail/twist_stamped__description.c, Kilted; the same from Iron on, tests/test_real_wire.py); Humble has none
    twist_hash = "RIHS01_5f0fcd4f81d5d06ad9b4c4c63e3ea51b82d6ae4d0558f1d475229b1121db6f64"
    hashes = {"humble": "TypeHashNotSupported (humble)", "jazzy": f"{twist_hash} (jazzy, kilted, lyrical, rolling)"}
    with EmulatorProcess("--mode", "rmw_zenoh", "--ros-distro", robots, "--scenario", "straight") as emu:
        link = {"mode": "rmw_zenoh", "endpoint": emu.endpoint, "ros_distro": env}
        env_ = gym.make("TrolleyQueueReal-v0", scenario="straight", link=link)
        with pytest.raises(BackendError) as err:
            env_.reset(seed=0)
        message = str(err.value)
        assert err.value.reason == "type_hash_mismatch", message
        for topic in ("/robot0/cmd_vel", "/robot1/cmd_vel"):
            assert f"type hash mismatch on {topic}: /robot_emulator subscribes with geometry_msgs/msg/TwistStamped, " \
                f"type hash {hashes[robots]}; the env (ros_distro: {env}) publishes geometry_msgs/msg/TwistStamped, " \
                f"type hash {hashes[env]}" in message
        assert "set ros_distro to the robots' distribution" in message
        env_.close()
        assert emu.terminate() == 0
        assert "cmd_vel accepted [0, 0]" in "".join(emu.lines)  # not even reset's zero twists matched


def test_the_emulator_refuses_bad_distros_and_offsets(capsys: pytest.CaptureFixture[str]) -> None:
    from trolley_env.real.emulator import main

    assert main(["--mode", "rmw_zenoh", "--ros-distro", "iron", "--endpoint", "tcp/127.0.0.1:1"]) == 2
    assert "rmw_zenoh has no 'iron' release" in capsys.readouterr().err
    assert main(["--start-offset", "-5", "--endpoint", "tcp/127.0.0.1:1"]) == 2
    assert "--start-offset: must keep the robots apart" in capsys.readouterr().err


@pytest.mark.timeout(60)  # a lock taken in the handler would hang here, not fail
def test_a_signal_stops_the_emulator_wherever_it_interrupts_the_loop() -> None:
    """A signal handler runs in the thread it interrupts, between any two bytecodes of the run loop, so stopping
    must take no lock the loop may hold (a ``threading.Event`` did: a SIGTERM that came while the loop's own
    ``wait()`` held the event's lock deadlocked the emulator, once in CI)."""
    from trolley_env.real.emulator import Emulator, stop_on_signals
    from trolley_env.scenarios import load_scenario

    emulator = Emulator(load_scenario("straight"), LinkConfig(endpoint=free_endpoint()))
    # SIGUSR1, not SIGALRM: pytest-timeout's alarm guards this test against a hang
    previous = signal.getsignal(signal.SIGUSR1)
    timer = threading.Timer(0.3, os.kill, (os.getpid(), signal.SIGUSR1))  # a signal while it runs
    try:
        stop_on_signals(emulator, (signal.SIGUSR1,))
        t = time.monotonic()
        timer.start()
        emulator.run(duration_s=10.0)
        assert 0.25 < time.monotonic() - t < 2.0  # stopped by the signal, within a tick or so of it
        calls: list[str] = []  # what stop() calls in threading (an Event's set() and its lock) and any acquire

        def profile(frame: Any, event: str, arg: Any) -> None:
            if event == "call" and frame.f_code.co_filename == threading.__file__:
                calls.append(frame.f_code.co_name)
            elif event == "c_call" and getattr(arg, "__name__", "") in ("acquire", "__enter__"):
                calls.append(arg.__name__)

        sys.setprofile(profile)
        try:
            emulator.stop()
        finally:
            sys.setprofile(None)
        assert calls == []
        with emulator._lock:  # the lock the loop holds while it reads the command in force
            signal.raise_signal(signal.SIGUSR1)  # the handler runs now, in this thread
        t = time.monotonic()
        emulator.run(duration_s=10.0)  # asked to stop: returns at once
        assert time.monotonic() - t < 0.5
    finally:
        timer.cancel()
        timer.join()
        signal.signal(signal.SIGUSR1, previous)
        emulator.close()


def test_killed_emulator_ends_the_episode_within_the_timeout() -> None:
    with EmulatorProcess("--scenario", "straight") as emu:
        env = real_env(emu)
        env.reset(seed=0)
        drive(env, 3)
        emu.kill()
        t = time.monotonic()
        info, steps = drive(env, 10)
        # either, by a race on the wall clock: Zenoh noticing the lost peer (link_lost) or the poses going
        # stale for three periods (stale_pose); both end the episode with the robots stopped
        assert info["termination"] in ("link_lost", "stale_pose")
        assert time.monotonic() - t <= 0.3 + 0.4  # the stale timeout (3 periods), plus slack for a loaded machine
        env.close()


def test_frozen_mocap_ends_the_episode_as_stale_pose() -> None:
    """The mocap freezes during the episode (2 s after the emulator started: at about step 18 of 30)."""
    warm = gym.make("TrolleyQueue-v0", scenario="straight")  # the env's compiled kernels loaded before the clock
    warm.reset(seed=0)  # runs: a first make in a fresh process took 1.1-1.6 s, 0.2 s once they are loaded
    warm.close()
    with EmulatorProcess("--scenario", "straight", "--freeze-after", "2.0") as emu:
        tap = CmdVelTap(LinkConfig(endpoint=emu.endpoint))
        env = real_env(emu)
        env.reset(seed=0)  # the emulator has run for well under 2 s
        for k in range(1, 31):
            _, _, terminated, truncated, info = env.step(step_action(k))
            if terminated or truncated:
                break
        assert terminated and info["termination"] == "stale_pose"
        # the fault came before step k's publish (then only its stops) or after its period (its twist went out)
        assert_nothing_moves_after_the_end(env, tap, zeros=2)
        for robot in range(2):
            sent = moving_speeds(tap.twists, robot)
            assert sent in (speeds(range(1, k)), speeds(range(1, k + 1))), (k, sent)
        env.close()
        tap.close()


def test_poses_stale_before_a_step_send_the_emulator_only_zeros() -> None:
    """The mocap freezes while the env waits between steps: the next step's command never reaches a robot."""
    with EmulatorProcess("--scenario", "straight", "--freeze-after", "4.0") as emu:
        tap = CmdVelTap(LinkConfig(endpoint=emu.endpoint))
        env = real_env(emu)
        env.reset(seed=0)
        for k in (1, 2, 3):
            _, _, terminated, _, info = env.step(step_action(k))
            assert not terminated, f"the poses froze before step {k}: {info.get('termination')} (a slow machine?)"
        # the emulator's poses stop 4 s after it started; wait until none came for longer than the 0.3 s timeout
        assert wait_for(lambda: tap.poses_quiet_for() > 0.5, timeout=15.0), "the emulator's poses never froze"
        _, _, terminated, _, info = env.step(step_action(4))
        assert terminated and info["termination"] == "stale_pose"
        assert_nothing_moves_after_the_end(env, tap, zeros=2)  # the backend's stop and the env's
        for robot in range(2):  # steps 1-3 only: step 4's twist never went out
            assert moving_speeds(tap.twists, robot) == speeds(range(1, 4))
        env.close()
        tap.close()


def test_latency_noise_and_dropouts_still_drive() -> None:
    with EmulatorProcess("--scenario", "straight", "--noise-mm", "2", "--latency-ms", "30", "--drop", "0.2") as emu:
        env = real_env(emu, time_limit_s=1.5)
        env.reset(seed=0)
        ages = []
        for _ in range(15):
            _, _, terminated, truncated, info = env.step(FORWARD)
            ages.append(info["pose_latency_s"])
            assert not terminated
        assert truncated
        # the 30 ms latency shows in the stamps, never less (the emulator stamps no pose ahead of its clock; 10 us:
        # the float64 seconds of the stamp and of time.time())
        assert min(ages) >= 0.03 - 1e-5 and np.median(ages) < 0.08, ages
        assert abs(info["L_error"]) < 0.03  # 2 mm noise is no break
        env.close()


def test_emulator_drops_twists_without_attachment_and_brakes_without_commands() -> None:
    with EmulatorProcess("--mode", "rmw_zenoh", "--scenario", "straight") as emu:
        link = LinkConfig(mode="rmw_zenoh", endpoint=emu.endpoint)
        session = wire.open_session(link.endpoint, listen=False, timeout_s=2.0)
        poses: list[wire.PlanarPose] = []
        key = wire.topic_key(link, link.pose_topics[1], "geometry_msgs/msg/PoseStamped", any_hash=True)
        sub = session.declare_subscriber(key, lambda s: poses.append(wire.decode_pose(s.payload.to_bytes(), "jazzy")))
        twist = wire.encode_twist(0.5, 0.0, link.cmd_vel_type, "jazzy")
        raw = session.declare_publisher(wire.topic_key(link, link.cmd_vel_topics[1], link.cmd_vel_type))
        assert wait_for(lambda: bool(poses), timeout=10.0)  # a loaded machine can hold the first poses back
        for _ in range(10):  # no attachment: must be ignored
            raw.put(twist)
            time.sleep(0.05)
        assert poses and abs(poses[-1].x - poses[0].x) < 1e-6
        good = wire.TopicPublisher(session, link, link.cmd_vel_topics[1], link.cmd_vel_type)
        good.put(twist, time.time_ns())  # one valid command, then silence
        time.sleep(1.5)
        x_moved = poses[-1].x
        time.sleep(0.3)
        assert x_moved - poses[0].x > 0.02  # it moved on the one command ...
        assert abs(poses[-1].x - x_moved) < 1e-3  # ... and braked after the 0.5 s timeout
        sub.undeclare()
        session.close()
        assert emu.terminate() == 0
        assert "dropped [0, 10]" in "".join(emu.lines)


@pytest.mark.slow
@pytest.mark.parametrize("checker", ["gymnasium", "sb3"])
def test_check_env_against_the_emulator(checker: str) -> None:
    with EmulatorProcess("--scenario", "straight") as emu:
        # small limits: the checkers' random actions must not break the formation between resets
        env = real_env(emu, time_limit_s=1.0, limits={"v_max": 0.05, "w_max": 0.05})
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            if checker == "gymnasium":
                gym_check_env(env.unwrapped)
            else:
                sb3_check_env(env.unwrapped, warn=True)
        env.close()
        # the checkers' own warnings; a ResourceWarning is the garbage collector closing another object then
        messages = [str(w.message) for w in caught if not issubclass(w.category, ResourceWarning)]
        assert messages == [], messages


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["bridge", "rmw_zenoh"])
def test_reference_stack_completes_straight_on_the_emulator(mode: str) -> None:
    from baselines.evaluate import evaluate
    from baselines.policy import load_controller_config
    from trolley_env.config import load_config

    with EmulatorProcess("--mode", mode, "--scenario", "straight") as emu:
        logs = evaluate(
            "straight",
            load_controller_config(None),
            load_config(None),
            progress=False,
            env_id="TrolleyQueueReal-v0",
            link={"mode": mode, "endpoint": emu.endpoint},
        )
        assert logs[0].success and logs[0].termination == "goal_reached"
        assert np.max(np.abs(logs[0].l_error)) < 0.03  # a wall-clock run: a bound (the sim's straight: < 0.01 cm)


def test_the_emulators_faults_are_si_and_the_mm_flags_convert() -> None:
    from trolley_env.real.emulator import build_parser, fault_config

    si = fault_config(build_parser().parse_args(["--pose-noise", "0.002", "--latency-s", "0.03", "--drop", "0.05"]))
    mm = fault_config(build_parser().parse_args(["--noise-mm", "2", "--latency-ms", "30", "--drop", "0.05"]))
    assert si == mm and si.pose_noise == pytest.approx(0.002) and si.latency_s == pytest.approx(0.03)
    with pytest.raises(ConfigError, match=r"faults: drop: must be a probability in \[0, 1\), got 1.5"):
        fault_config(build_parser().parse_args(["--drop", "1.5"]))


@pytest.mark.slow
def test_a_second_episode_from_the_goal_is_refused_and_the_first_kept(tmp_path: Any) -> None:
    """The emulator's robots, as real ones, stay where an episode left them: the reference stack's second
    episode of straight would start inside the goal's radius. Its reset refuses, naming where the robots
    stand; the CLI writes the first episode with ``aborted`` and exits 2 (not a one-step 'goal_reached')."""
    import json

    from baselines.evaluate import main

    with EmulatorProcess("--scenario", "straight") as emu:
        link = tmp_path / "link.yaml"
        link.write_text(f"mode: bridge\nendpoint: {emu.endpoint}\n")
        out = tmp_path / "run.json"
        code = main(["--scenario", "straight", "--env", "TrolleyQueueReal-v0", "--link", str(link),
                     "--episodes", "2", "--json", str(out)])
    result = json.loads(out.read_text())
    assert code == 2 and result["episodes"] == 1 and result["terminations"] == {"goal_reached": 1}
    assert result["aborted"]["episode"] == 1 and result["aborted"]["episodes"] == 2
    assert "inside its goal_radius 0.3 m: an episode there would end at once" in result["aborted"]["error"]
