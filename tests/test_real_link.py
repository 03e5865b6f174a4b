"""TrolleyQueueReal-v0 against a fake robot side in this process: safety of what goes on the wire and faults."""

from __future__ import annotations

import math
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import trolley_env  # noqa: F401  (registers the envs)
import trolley_env.planning.starts
from trolley_env import model
from trolley_env.backends.base import BackendError
from trolley_env.config import EnvConfig
from trolley_env.real import wire
from trolley_env.real.backend import RealBackend
from trolley_env.scenarios import load_scenario
from tests.real_helpers import (
    L_REF,
    FakeRobots,
    free_endpoint,
    link_for,
    real_env,
    subscribe_in_graph,
    wait_for,
    wait_for_twists,
)


def test_actions_are_clamped_finite_and_the_leader_twist_is_reversed(robots: FakeRobots) -> None:
    env = real_env(robots)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="finite"):
        env.step(np.array([np.nan, 0, 0, 0], np.float32))
    n = len(robots.twists)
    _, _, _, _, info = env.step(np.array([5.0, -5.0, 0.5, 3.0], np.float32))
    assert info["action_clipped"]
    wait_for_twists(robots, n + 2)
    last = {t.robot: t for t in robots.twists[n:]}
    assert last[0].linear == pytest.approx(-0.6) and last[0].angular == pytest.approx(-1.0)  # leader faces backward
    assert last[1].linear == pytest.approx(0.3) and last[1].angular == pytest.approx(1.0)
    env.close()
    for t in robots.twists:
        assert math.isfinite(t.linear) and math.isfinite(t.angular)
        assert abs(t.linear) <= 0.6 + 1e-12 and abs(t.angular) <= 1.0 + 1e-12


def test_backend_clamps_and_refuses_nan_with_zero_twists(robots: FakeRobots) -> None:
    backend = RealBackend(EnvConfig(), robots.link)
    try:
        np.testing.assert_allclose(backend.clamp([9.0, -9.0, -0.1, 0.2]), [0.6, -1.0, -0.1, 0.2])
        with pytest.raises(ValueError):
            backend.clamp([0.1, np.inf, 0.0, 0.0])
        backend.reset(load_scenario("straight"), np.zeros(6))
        n = len(robots.twists)
        with pytest.raises(ValueError):
            backend.step(np.array([0.2, 0.0, np.nan, 0.0]))
        wait_for_twists(robots, n + 2)
        assert [(t.linear, t.angular) for t in robots.twists[n:]] == [(0.0, 0.0), (0.0, 0.0)]  # only a stop went out
    finally:
        backend.close()


def test_close_sends_zero_twists(robots: FakeRobots) -> None:
    env = real_env(robots)
    env.reset(seed=0)
    for _ in range(3):
        env.step(np.array([0.5, 0.1, 0.5, 0.1], np.float32))
    wait_for_twists(robots, 1)
    assert any(t.linear != 0.0 for t in robots.twists)
    n = len(robots.twists)
    env.close()
    wait_for_twists(robots, n + 2)
    last = {t.robot: (t.linear, t.angular) for t in robots.twists[n:]}
    assert last == {0: (0.0, 0.0), 1: (0.0, 0.0)}
    env.close()  # idempotent


def test_rmw_zenoh_twists_carry_attachments() -> None:
    fake = subscribe_in_graph(FakeRobots(link_for(free_endpoint(), mode="rmw_zenoh")))
    try:
        env = real_env(fake)
        env.reset(seed=0)
        for _ in range(3):
            env.step(np.zeros(4, np.float32))
        env.close()
        wait_for_twists(fake, 8)
        for robot in (0, 1):
            atts = [wire.Attachment.decode(t.attachment) for t in fake.twists if t.robot == robot]
            assert [a.sequence for a in atts] == list(range(1, len(atts) + 1))
            assert len({a.gid for a in atts}) == 1
            assert all(abs(a.timestamp_ns - time.time_ns()) < 60e9 for a in atts)
    finally:
        fake.close()


def test_reset_names_the_missing_poses() -> None:
    fake = FakeRobots(link_for(free_endpoint()), streaming=False)
    try:
        env = real_env(fake)
        t = time.monotonic()
        with pytest.raises(BackendError, match="no fresh pose of robot 0 on 'vrpn_mocap/robot0/pose'") as err:
            env.reset(seed=0)
        assert err.value.reason == "no_pose" and time.monotonic() - t < 3.0
        env.close()
    finally:
        fake.close()


def test_rmw_zenoh_reset_fails_when_no_robot_subscribes_to_cmd_vel() -> None:
    """Nothing in the ROS graph takes the commands: reset says so after connect_timeout_s, and sends only zeros."""
    fake = FakeRobots(link_for(free_endpoint(), mode="rmw_zenoh"))  # poses, but no subscription tokens
    try:
        env = real_env(fake)
        began = time.monotonic()
        with pytest.raises(BackendError) as err:
            env.reset(seed=0)
        assert err.value.reason == "no_subscriber" and 1.0 <= time.monotonic() - began < 10.0
        for topic in ("/robot0/cmd_vel", "/robot1/cmd_vel"):
            assert f"no robot subscribes to {topic} (geometry_msgs/msg/TwistStamped)" in str(err.value)
        assert "ROS_DOMAIN_ID 0" in str(err.value)  # what to do
        env.close()
        time.sleep(0.1)
        assert fake.twists and not any(t.moving for t in fake.twists)
    finally:
        fake.close()


def test_rmw_zenoh_reset_fails_on_robots_of_another_distribution() -> None:
    """A Humble controller under a Jazzy env: keys never match, so reset fails naming both hashes at once."""
    fake = FakeRobots(link_for(free_endpoint(), mode="rmw_zenoh"))
    subscribe_in_graph(fake, link_for(fake.link.endpoint, mode="rmw_zenoh", ros_distro="humble"))
    try:
        env = real_env(fake)
        began = time.monotonic()
        with pytest.raises(BackendError) as err:
            env.reset(seed=0)
        message = str(err.value)
        assert err.value.reason == "type_hash_mismatch" and time.monotonic() - began < 1.0  # no wait: both answered
        theirs = "subscribes with geometry_msgs/msg/TwistStamped, type hash TypeHashNotSupported (humble)"
        assert f"/diff_drive_controller {theirs}" in message
        ours = wire.type_hash("geometry_msgs/msg/TwistStamped", "jazzy")  # tests/test_real_wire.py: its golden value
        assert f"{ours} (jazzy, kilted, lyrical, rolling)" in message
        assert "set ros_distro to the robots' distribution (humble)" in message
        env.close()
    finally:
        fake.close()


def test_poses_without_attachment_are_dropped_under_rmw_zenoh() -> None:
    """A PoseStamped without rmw_zenoh's attachment is not a pose (rmw_zenoh would drop it too)."""
    endpoint = free_endpoint()
    fake = FakeRobots(link_for(endpoint, mode="bridge"))  # publishes without attachments ...
    try:
        link = link_for(endpoint, mode="rmw_zenoh")
        subscribe_in_graph(fake, link)
        for i in range(2):  # ... on the rmw_zenoh keys
            fake._pubs[i] = wire.TopicPublisher(
                fake.session,
                link_for(endpoint),
                wire.topic_key(link, link.pose_topics[i], "geometry_msgs/msg/PoseStamped"),
                "x",
            )
        backend = RealBackend(EnvConfig(), link)
        try:
            with pytest.raises(BackendError, match="no fresh pose") as err:
                backend.reset(load_scenario("straight"), np.zeros(6))
            assert min(backend.rejected) > 10
            for robot in range(2):  # all of them for the attachment, none for another reason
                assert backend.rejected_by_reason[robot] == {
                    "bad_attachment": backend.rejected[robot], "undecodable": 0, "backwards": 0, "tilted": 0
                }
            assert "poses of robot 0 were rejected since its last accepted one: they carry no valid rmw_zenoh" in str(
                err.value
            )
        finally:
            backend.close()
    finally:
        fake.close()


@pytest.mark.parametrize(
    ("state", "message"),
    [
        (model.state_from_pose([0.0, 0.0, 0.0], L_REF + 0.2), r"2\.180 m apart, L_ref\(5 trolleys\) = 1\.980 m"),
        (model.state_from_pose([0.0, 0.0, 0.0], L_REF, phi=(math.radians(70.0), 0.0)), "robot 0 is turned 70.0 deg"),
    ],
    ids=["distance", "angle"],
)
def test_reset_with_a_broken_formation_says_what_is_off(state: np.ndarray, message: str) -> None:
    fake = FakeRobots(link_for(free_endpoint()), state=state)
    try:
        env = real_env(fake)
        with pytest.raises(BackendError, match=message) as err:
            env.reset(seed=0)
        assert err.value.reason == "formation_break"
        env.close()
    finally:
        fake.close()


def test_reset_plans_from_the_measured_pose(robots: FakeRobots, monkeypatch: pytest.MonkeyPatch) -> None:
    robots.state = model.state_from_pose([0.3, -0.2, math.radians(5.0)], L_REF)
    starts: list[tuple[float, float, float]] = []
    real_plan = trolley_env.planning.starts.plan  # every plan a reset makes goes through this module
    counted = lambda sc, cfg: starts.append(sc.start) or real_plan(sc, cfg)  # noqa: E731
    monkeypatch.setattr(trolley_env.planning.starts, "plan", counted)
    env = real_env(robots)
    _, info = env.reset(seed=0)
    assert starts == [pytest.approx((0.3, -0.2, math.radians(5.0)), abs=1e-6)]  # once, from the measured pose
    np.testing.assert_allclose(info["path"].poses[0], [0.3, -0.2, math.radians(5.0)], atol=1e-6)
    np.testing.assert_allclose(info["state"], robots.state, atol=1e-9)
    straight = load_scenario("straight")  # only the start moves to the measured pose: the goal is the scenario's
    assert info["scenario"].goal == straight.goal and info["scenario"].goal_radius == straight.goal_radius
    assert info["scenario"].start == pytest.approx((0.3, -0.2, math.radians(5.0)), abs=1e-6)
    env.close()


@pytest.mark.parametrize("fault", ["stopped", "repeated_stamp"])
def test_frozen_poses_end_the_episode_as_stale_pose(fault: str) -> None:
    fake = FakeRobots(link_for(free_endpoint()))
    try:
        env = real_env(fake)
        env.reset(seed=0)
        env.step(np.zeros(4, np.float32))
        if fault == "stopped":
            fake.streaming = False
        else:
            fake.repeat_stamp = True
        t = time.monotonic()
        for k in range(10):
            _, reward, terminated, _, info = env.step(np.full(4, 0.3, np.float32))
            if terminated:
                break
        assert info["termination"] == "stale_pose" and not info["is_success"]
        assert info["fault"].startswith("stale pose: no fresh pose of robot")  # the backend's own words
        assert time.monotonic() - t < 0.3 + 0.4  # 3 control periods, plus slack for a loaded machine
        assert reward < -10  # the failure penalty
        def last() -> dict[int, tuple[float, float]]:  # each robot's last twist
            return {t.robot: (t.linear, t.angular) for t in fake.twists}

        assert wait_for(lambda: last() == {0: (0.0, 0.0), 1: (0.0, 0.0)}, 5.0), last()  # stopped (once delivered)
        time.sleep(0.1)
        assert last() == {0: (0.0, 0.0), 1: (0.0, 0.0)}  # and nothing moved them after
        env.close()
    finally:
        fake.close()


def test_lost_link_ends_the_episode() -> None:
    fake = FakeRobots(link_for(free_endpoint()))
    env = real_env(fake)
    env.reset(seed=0)
    env.step(np.zeros(4, np.float32))
    fake.close()
    for _ in range(5):
        _, _, terminated, _, info = env.step(np.full(4, 0.3, np.float32))
        if terminated:
            break
    # either, by a race on the wall clock: Zenoh noticing the lost peer (link_lost) or the poses going
    # stale for three periods (stale_pose); both end the episode with the robots stopped
    assert info["termination"] in ("link_lost", "stale_pose")
    env.close()


def test_nothing_listening_is_a_clear_error() -> None:
    endpoint = free_endpoint()
    with pytest.raises(BackendError, match=f"cannot connect to the Zenoh endpoint {endpoint}") as err:
        gym.make("TrolleyQueueReal-v0", link={"endpoint": endpoint, "connect_timeout_s": 0.2})
    assert err.value.reason == "link_lost"
    assert ".rs:" not in str(err.value)  # zenoh's reason, without the line of its Rust source


def test_an_endpoint_in_use_is_a_clear_error_without_zenoh_source_lines() -> None:
    """Zenoh's listener error names two lines of its Rust source, one inside brackets (``... (os error 98) at
    .../tcp.rs:61.]``) and one at the end: neither is in the message."""
    endpoint = free_endpoint()
    first = wire.open_session(endpoint, listen=True)
    try:
        with pytest.raises(ConnectionError, match=f"cannot listen on the Zenoh endpoint {endpoint}") as err:
            wire.open_session(endpoint, listen=True)
        assert ".rs:" not in str(err.value), str(err.value)
    finally:
        first.close()


def test_step_info_reports_duration_and_overrun(robots: FakeRobots) -> None:
    env = real_env(robots)
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.zeros(4, np.float32))
    for _ in range(3):
        _, _, _, _, info = env.step(np.zeros(4, np.float32))
        assert info["step_duration_s"] == pytest.approx(0.1, abs=0.02) and info["overrun_s"] == 0.0
    time.sleep(0.15)  # a slow policy
    _, _, _, _, info = env.step(np.zeros(4, np.float32))
    # the poses come every 10 ms: one read within the step's last control period (0.1 s) is fresh, whatever a
    # loaded machine does to the fake mocap's thread for a few tens of ms
    assert info["overrun_s"] > 0.04 and info["pose_age_s"] < 0.1
    env.close()


def test_randomized_physics_is_refused_before_connecting() -> None:
    """Real robots cannot change their mass: the config fails at make, before the link is tried (nothing
    listens at the endpoint, so a connection attempt would be a BackendError instead)."""
    with pytest.raises(trolley_env.config.ConfigError,
                       match="randomization.trolley_mass: the RealBackend backend cannot change its physics"):
        gym.make("TrolleyQueueReal-v0", config=Path(__file__).resolve().parents[1] / "configs" / "randomized.yaml",
                 link={"endpoint": free_endpoint(), "connect_timeout_s": 0.2})


@pytest.mark.filterwarnings("ignore:.*render_mode")
def test_real_env_does_not_render() -> None:
    with pytest.raises(ValueError, match="does not render"):
        gym.make("TrolleyQueueReal-v0", render_mode="rgb_array", link={"endpoint": free_endpoint()})


# ---------------------------------------------------------------------------- construction and the CLI
def test_make_env_checks_the_id_and_the_link() -> None:
    from trolley_env.factory import make_env

    with pytest.raises(ValueError, match="unknown env id 'TrolleyQueue-v9'"):
        make_env("TrolleyQueue-v9", "straight")
    with pytest.raises(ValueError, match="link is for TrolleyQueueReal-v0 only"):
        make_env("TrolleyQueue-v0", "straight", link={"mode": "bridge"})
    with pytest.raises(trolley_env.config.ConfigError, match="link: unknown key.*speed"):
        make_env("TrolleyQueueReal-v0", "straight", link={"speed": 1})
    env = make_env("TrolleyQueue-v0", "straight", trolleys=3)
    _, info = env.reset(seed=0)
    assert info["scenario"].trolleys == 3
    env.close()


def test_evaluate_cli_takes_env_and_link(tmp_path, capsys) -> None:  # type: ignore[no-untyped-def]
    from baselines.evaluate import main

    link = tmp_path / "link.yaml"
    link.write_text(f"endpoint: {free_endpoint()}\nconnect_timeout_s: 0.2\n")
    assert main(["--scenario", "straight", "--link", str(link)]) == 2
    assert "--link: only with --env TrolleyQueueReal-v0" in capsys.readouterr().err
    assert main(["--scenario", "straight", "--env", "TrolleyQueueReal-v0", "--link", str(link)]) == 2
    assert "cannot connect to the Zenoh endpoint" in capsys.readouterr().err
    link.write_text("mode: dds\n")
    assert main(["--scenario", "straight", "--env", "TrolleyQueueReal-v0", "--link", str(link)]) == 2
    assert "link.yaml: mode: must be one of" in capsys.readouterr().err


def test_measured_footprint_on_an_obstacle_ends_the_episode_as_collision() -> None:
    scenario = load_scenario(
        {
            "name": "box_ahead",
            "trolleys": 5,
            "start": [0.0, 0.0, 0.0],
            "goal": [10.0, 3.0, 0.0],
            "map": {"obstacles": [{"type": "box", "center": [5.0, 0.0], "size": [1.0, 1.0], "yaw": 0.0}]},
        }
    )
    fake = FakeRobots(link_for(free_endpoint()))
    try:
        env = gym.make("TrolleyQueueReal-v0", scenario=scenario, link=fake.link)
        env.reset(seed=0)
        _, _, terminated, _, info = env.step(np.zeros(4, np.float32))
        assert not terminated
        fake.state = model.state_from_pose([3.0, 0.0, 0.0], L_REF)  # the leader 5 cm from the box
        time.sleep(0.05)
        _, _, terminated, _, info = env.step(np.zeros(4, np.float32))
        assert terminated and info["termination"] == "collision"
        env.close()
    finally:
        fake.close()


def test_interpreter_exit_sends_zero_twists() -> None:
    import subprocess
    import sys

    from tests.emulator_process import REPO_ROOT

    fake = FakeRobots(link_for(free_endpoint()))
    script = (
        "import gymnasium as gym, numpy as np, trolley_env\n"
        f"env = gym.make('TrolleyQueueReal-v0', link={{'endpoint': {fake.link.endpoint!r}, 'require_certified': False}})\n"
        "env.reset(seed=0)\n"
        "env.step(np.full(4, 0.5, np.float32))\n"
        "print('driving', flush=True)\n"  # and exit without close()
    )
    try:
        done = subprocess.run(
            [sys.executable, "-c", script], cwd=REPO_ROOT, capture_output=True, text=True, timeout=60
        )
        assert done.returncode == 0 and "driving" in done.stdout, done.stderr
        time.sleep(0.1)
        moving = [t for t in fake.twists if t.linear != 0.0]
        assert moving  # the step's command went out ...
        last = {t.robot: (t.linear, t.angular) for t in fake.twists}
        assert last == {0: (0.0, 0.0), 1: (0.0, 0.0)}  # ... and the exit handler stopped both robots
    finally:
        fake.close()
