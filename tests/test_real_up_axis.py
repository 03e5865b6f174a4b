"""Poses of a motion capture that streams another up axis than z (OptiTrack Motive's default is Y-up): read as
Z-up they show the robots on their sides, with a yaw that is not the floor's. The link measures each pose's tilt
from the world's z axis and rejects poses tilted further than ``max_pose_tilt_deg``: a reset fails naming it,
and the preflight check says to set the motion capture to Z-up."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from tests.emulator_process import EmulatorProcess
from tests.real_helpers import FakeRobots, free_endpoint, link_for
from tests.test_real_check import run_check
from trolley_env.backends.base import BackendError
from trolley_env.config import ConfigError, EnvConfig
from trolley_env.real import wire
from trolley_env.real.backend import RealBackend
from trolley_env.real.mocap_faults import FaultConfig
from trolley_env.scenarios import load_scenario

#: float64 rounding of the quaternion's products and acos near 0 and 90 deg (rad); a wrong axis is off by 90 deg
TILT_TOL = 1e-7


def _rotation(q: tuple[float, float, float, float]) -> np.ndarray:
    """The rotation matrix of a unit quaternion ``(x, y, z, w)``, written out (the textbook formula)."""
    x, y, z, w = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def _pose_bytes(q: tuple[float, float, float, float]) -> bytes:
    store = wire.typestore("jazzy")
    t = store.types
    pose = t["geometry_msgs/msg/Pose"](
        position=t["geometry_msgs/msg/Point"](x=1.0, y=2.0, z=0.0), orientation=t["geometry_msgs/msg/Quaternion"](*q)
    )
    msg = t["geometry_msgs/msg/PoseStamped"](header=wire.header(store, 10**9, "world"), pose=pose)
    return bytes(store.serialize_cdr(msg, "geometry_msgs/msg/PoseStamped"))


@pytest.mark.parametrize("yaw", [0.0, 0.7, -2.9])
def test_a_z_up_pose_is_level_and_a_y_up_pose_lies_on_its_side(yaw: float) -> None:
    level = wire.decode_pose(wire.encode_pose(1.5, -2.0, yaw, 10**9, "jazzy"), "jazzy")
    assert level.tilt == 0.0 and level.yaw == pytest.approx(yaw, abs=1e-12) and (level.x, level.y) == (1.5, -2.0)
    raw = _pose_bytes((0, 0, 0, 1))  # the helper writes what encode_pose does
    assert wire.decode_pose(raw, "jazzy").tilt == 0.0
    side = wire.decode_pose(wire.encode_pose(1.5, -2.0, yaw, 10**9, "jazzy", up_axis="y"), "jazzy")
    assert side.tilt == pytest.approx(math.pi / 2, abs=TILT_TOL)
    # what a Y-up frame means: the chassis' z axis along the frame's y, its x axis at yaw in the floor (x, -z)
    m = wire.typestore("jazzy").deserialize_cdr(
        wire.encode_pose(1.5, -2.0, yaw, 10**9, "jazzy", up_axis="y"), "geometry_msgs/msg/PoseStamped"
    )
    o, p = m.pose.orientation, m.pose.position
    r = _rotation((o.x, o.y, o.z, o.w))
    np.testing.assert_allclose(r[:, 2], [0.0, 1.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(r[:, 0], [math.cos(yaw), 0.0, -math.sin(yaw)], atol=1e-12)
    assert (p.x, p.y, p.z) == (1.5, 0.0, 2.0)


@pytest.mark.parametrize("tilt_deg", [5.0, 10.0, 45.0, 120.0])
def test_the_tilt_is_the_angle_between_the_chassis_and_the_world_z_axes(tilt_deg: float) -> None:
    half = math.radians(tilt_deg) / 2  # a roll about an axis in the floor, then the quaternion scaled by 3
    axis = np.array([math.cos(0.4), math.sin(0.4), 0.0])
    q = (*(3 * math.sin(half) * axis), 3 * math.cos(half))
    pose = wire.decode_pose(_pose_bytes(q), "jazzy")
    z_axis = _rotation(tuple(np.array(q) / 3))[:, 2]
    assert pose.tilt == pytest.approx(math.acos(z_axis[2]), abs=TILT_TOL)
    assert pose.tilt == pytest.approx(math.radians(tilt_deg), abs=TILT_TOL)


def test_a_zero_quaternion_is_undecodable() -> None:
    with pytest.raises(ValueError, match="quaternion is not a rotation"):
        wire.decode_pose(_pose_bytes((0, 0, 0, 0)), "jazzy")


@pytest.mark.parametrize("bad", [0, 90, -5, "20", True])
def test_the_tilt_limit_is_checked(bad: object) -> None:
    with pytest.raises(ConfigError, match="max_pose_tilt_deg"):
        link_for(free_endpoint(), max_pose_tilt_deg=bad)


def test_the_emulators_up_axis_is_checked() -> None:
    with pytest.raises(ConfigError, match="up_axis: must be 'z' or 'y', got 'x'"):
        FaultConfig(up_axis="x")
    with pytest.raises(ValueError, match="up_axis must be 'z' or 'y'"):
        wire.encode_pose(0.0, 0.0, 0.0, 0, "jazzy", up_axis="x")


def test_a_reset_on_y_up_poses_fails_naming_the_tilt() -> None:
    fake = FakeRobots(link_for(free_endpoint()))
    fake.up_axis[:] = ["y", "y"]
    backend = RealBackend(EnvConfig(), fake.link)
    try:
        with pytest.raises(BackendError, match="no fresh pose") as err:
            backend.reset(load_scenario("straight"), np.zeros(6))
        assert "they are tilted from the world's z axis" in str(err.value)
        assert "set it to Z-up" in str(err.value) and "tilted 90 deg from the z axis" in str(err.value)
        assert min(r["tilted"] for r in backend.rejected_by_reason) > 10
        assert backend.rejected == [r["tilted"] for r in backend.rejected_by_reason]  # no other reason
    finally:
        backend.close()
        fake.close()


def test_the_check_names_a_y_up_motion_capture(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    with EmulatorProcess("--scenario", "straight", "--up-axis", "y") as emu:
        status, out, report = run_check(tmp_path, emu.endpoint, "bridge", capsys)
    assert status == 1 and not report["ready"], out
    problems = {p["item"]: p for p in report["problems"]}
    for robot in (0, 1):
        problem = problems[f"pose robot{robot}"]
        assert "tilted more than max_pose_tilt_deg (20 deg) from the world's z axis" in problem["detail"], problem
        assert "'tilted':" in problem["detail"] and "set it to Z-up" in problem["fix"]
