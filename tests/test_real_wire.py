"""The robot link's wire format (golden keys, CDR bytes, rmw_zenoh attachments), link config and velocity estimator."""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest

from trolley_env.config import ConfigError, EnvConfig, load_config
from trolley_env.real import wire
from trolley_env.real.config import LinkConfig, load_link_config
from trolley_env.velocity import PoseVelocityEstimator, state_from_chassis_poses

# RIHS01 type hashes as rosidl generates them: TwistStamped and Twist (its EXPECTED_HASH of the referenced
# type) from hpmicro/hpm_sdk middleware/microros/kilted/include/geometry_msgs/geometry_msgs/msg/detail/
# twist_stamped__description.c (rosidl_generator_c output for Kilted); PoseStamped from micro-ROS/micro_ros_arduino
# src/geometry_msgs/msg/detail/pose_stamped__struct.h (its geometry_msgs__msg__PoseStamped__TYPE_HASH)
TWIST_STAMPED_HASH = "RIHS01_5f0fcd4f81d5d06ad9b4c4c63e3ea51b82d6ae4d0558f1d475229b1121db6f64"
TWIST_HASH = "RIHS01_9c45bf16fe0983d80e3cfe750d6835843d265a9a6c46bd2e609fcddde6fb8d2a"
POSE_STAMPED_HASH = "RIHS01_10f3786d7d40fd2b54367835614bff85d4ad3b5dab62bf8bca0cc232d73b4cd8"


# ---------------------------------------------------------------------------- keys
def test_bridge_keys_drop_the_leading_slash_and_prefix_the_namespace() -> None:
    link = LinkConfig()
    assert wire.topic_key(link, "/robot0/cmd_vel", "geometry_msgs/msg/TwistStamped") == "robot0/cmd_vel"
    assert wire.topic_key(link, "vrpn_mocap/robot1/pose", "geometry_msgs/msg/PoseStamped") == "vrpn_mocap/robot1/pose"
    lab = LinkConfig(namespace="/lab1")
    assert wire.topic_key(lab, "robot0/cmd_vel", "geometry_msgs/msg/Twist") == "lab1/robot0/cmd_vel"


def test_rmw_zenoh_keys_carry_domain_dds_type_and_type_hash() -> None:
    link = LinkConfig(mode="rmw_zenoh")
    key = wire.topic_key(link, "robot0/cmd_vel", "geometry_msgs/msg/TwistStamped")
    assert key == f"0/robot0/cmd_vel/geometry_msgs::msg::dds_::TwistStamped_/{TWIST_STAMPED_HASH}"
    pose = wire.topic_key(
        LinkConfig(mode="rmw_zenoh", domain_id=42), "vrpn_mocap/robot0/pose", "geometry_msgs/msg/PoseStamped"
    )
    assert pose == f"42/vrpn_mocap/robot0/pose/geometry_msgs::msg::dds_::PoseStamped_/{POSE_STAMPED_HASH}"
    assert wire.type_hash("geometry_msgs/msg/Twist", "jazzy") == TWIST_HASH
    wild = wire.topic_key(link, "vrpn_mocap/robot0/pose", "geometry_msgs/msg/PoseStamped", any_hash=True)
    assert wild == "0/vrpn_mocap/robot0/pose/geometry_msgs::msg::dds_::PoseStamped_/*"


def test_humble_has_no_type_hash() -> None:
    link = LinkConfig(mode="rmw_zenoh", ros_distro="humble")
    key = wire.topic_key(link, "robot1/cmd_vel", "geometry_msgs/msg/Twist")
    assert key == "0/robot1/cmd_vel/geometry_msgs::msg::dds_::Twist_/TypeHashNotSupported"


@pytest.mark.parametrize("distro", ["iron", "jazzy", "kilted", "lyrical", "rolling"])
def test_the_link_messages_have_one_hash_from_iron_on(distro: str) -> None:
    """rosbags computes RIHS01 from each distribution's definitions (rolling: the newest release's store):
    these messages did not change after Iron, so a robot on Jazzy, Kilted, Lyrical or Rolling has the same keys."""
    assert wire.type_hash("geometry_msgs/msg/TwistStamped", distro) == TWIST_STAMPED_HASH
    assert wire.type_hash("geometry_msgs/msg/Twist", distro) == TWIST_HASH
    assert wire.type_hash("geometry_msgs/msg/PoseStamped", distro) == POSE_STAMPED_HASH


def test_a_hash_names_its_distributions() -> None:
    twist = "geometry_msgs/msg/TwistStamped"
    assert wire.distros_with_hash(twist, "TypeHashNotSupported") == ("humble",)
    assert wire.distros_with_hash(twist, TWIST_STAMPED_HASH) == ("iron", "jazzy", "kilted", "lyrical", "rolling")
    assert wire.distros_with_hash(twist, TWIST_HASH) == ()  # Twist's hash is no TwistStamped's


# ---------------------------------------------------------------------------- GIDs
def sanity_buffer(length: int) -> bytes:
    """xxHash's test input (Cyan4973/xxHash cli/xsum_sanity_check.c, XSUM_fillTestBuffer, dev branch at
    b2e9dbb, 2024-10): byte i is the top byte of PRIME32 * PRIME64**i (mod 2**64)."""
    prime64, gen, out = 11400714785074694797, 2654435761, bytearray()  # PRIME64, PRIME32 of that file
    for _ in range(length):
        out.append(gen >> 56)
        gen = (gen * prime64) % 2**64
    return bytes(out)


# (length, low64, high64) of XXH3_128bits with seed 0: Cyan4973/xxHash cli/xsum_sanity_check.c,
# XSUM_XXH128_testdata (dev branch at b2e9dbb, 2024-10; the seed-0 rows), the algorithm rmw_zenoh vendors as
# rmw_zenoh_cpp/src/detail/simplified_xxhash3.cpp
XXH128_VECTORS = [
    (0, 0x6001C324468D497F, 0x99AA06D3014798D8),
    (1, 0xC44BDFF4074EECDB, 0xA6CD5E9392000F6A),
    (6, 0x3E7039BDDA43CFC6, 0x082AFE0B8162D12A),
    (12, 0x061A192713F69AD9, 0x6E3EFD8FC7802B18),
    (24, 0x1E7044D28B1B901D, 0x0CE966E4678D3761),
    (48, 0xF942219AED80F67B, 0xA002AC4E5478227E),
    (81, 0x5E8BAFB9F95FB803, 0x4952F58181AB0042),
    (222, 0xF1AEBD597CEC6B3A, 0x337E09641B948717),  # 129-240 bytes: the length of a liveliness key
    (403, 0xCDEB804D65C6DEA4, 0x1B6DE21E332DD73D),
    (2048, 0xDD59E2C3A5F038E0, 0xF736557FD47073A5),
]


@pytest.mark.parametrize(("length", "low64", "high64"), XXH128_VECTORS)
def test_entity_gid_is_xxh3_128_low_half_first(length: int, low64: int, high64: int) -> None:
    # rmw_zenoh_cpp/src/detail/liveliness_utils.cpp (ros2/rmw_zenoh rolling, Entity::Entity): the GID is
    # memcpy(low64) then memcpy(high64), i.e. both halves in the machine's little-endian byte order
    expected = struct.pack("<QQ", low64, high64)
    assert wire.entity_gid(sanity_buffer(length)) == expected


def test_entity_gid_of_a_key_string() -> None:
    # the empty string's XXH3-128 is the first row of XSUM_XXH128_testdata (Cyan4973/xxHash, as above)
    assert wire.entity_gid("") == bytes.fromhex("7f498d4624c30160" "d8984701d306aa99")
    key = "@ros2_lv/0/1f2e/0/0/NN/%/%/trolley_env"
    assert wire.entity_gid(key) == wire.entity_gid(key.encode()) != wire.entity_gid(key + "x")
    assert len(wire.entity_gid(key)) == 16


# ---------------------------------------------------------------------------- CDR
def test_twist_stamped_cdr_layout() -> None:
    data = wire.encode_twist(0.5, -1.0, "geometry_msgs/msg/TwistStamped", "jazzy")
    assert data[:4] == b"\x00\x01\x00\x00"  # CDR little endian encapsulation header
    assert len(data) == 68
    assert struct.unpack_from("<iI", data, 4) == (0, 0)  # stamp zero: the controller uses its own clock
    assert struct.unpack_from("<I", data, 12) == (1,)  # frame_id "" is one NUL byte
    assert struct.unpack_from("<6d", data, 20) == (0.5, 0.0, 0.0, 0.0, 0.0, -1.0)  # linear, angular (8-aligned)
    assert wire.decode_twist(data, "geometry_msgs/msg/TwistStamped", "jazzy") == (0.5, -1.0)


def test_twist_cdr_layout() -> None:
    data = wire.encode_twist(-0.25, 0.75, "geometry_msgs/msg/Twist", "humble")
    assert data[:4] == b"\x00\x01\x00\x00" and len(data) == 52
    assert struct.unpack_from("<6d", data, 4) == (-0.25, 0.0, 0.0, 0.0, 0.0, 0.75)


def test_pose_stamped_cdr_round_trip_and_layout() -> None:
    stamp_ns = 1_700_000_000_123_456_789
    data = wire.encode_pose(1.5, -2.0, math.radians(170.0), stamp_ns, "jazzy")
    assert data[:4] == b"\x00\x01\x00\x00"
    assert struct.unpack_from("<iI", data, 4) == (1_700_000_000, 123_456_789)
    assert struct.unpack_from("<I", data, 12) == (6,) and data[16:22] == b"world\x00"  # frame_id
    assert struct.unpack_from("<3d", data, 28) == (1.5, -2.0, 0.0)  # position, 8-aligned after the header
    pose = wire.decode_pose(data, "jazzy")
    assert (pose.x, pose.y) == (1.5, -2.0)
    assert pose.yaw == pytest.approx(math.radians(170.0))
    assert pose.stamp == pytest.approx(stamp_ns * 1e-9)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_twists_are_refused(bad: float) -> None:
    with pytest.raises(ValueError, match="non-finite"):
        wire.encode_twist(bad, 0.0, "geometry_msgs/msg/TwistStamped", "jazzy")
    with pytest.raises(ValueError, match="non-finite"):
        wire.encode_twist(0.0, bad, "geometry_msgs/msg/Twist", "jazzy")


def test_garbage_is_not_a_pose() -> None:
    with pytest.raises(ValueError, match="PoseStamped"):
        wire.decode_pose(b"\x00\x01\x00\x00abc", "jazzy")


# ---------------------------------------------------------------------------- attachments
def test_attachment_layout() -> None:
    gid = bytes(range(100, 116))
    data = wire.Attachment(sequence=7, timestamp_ns=1_700_000_000_000_000_001, gid=gid).encode()
    assert len(data) == 33
    assert struct.unpack_from("<q", data, 0) == (7,)
    assert struct.unpack_from("<q", data, 8) == (1_700_000_000_000_000_001,)
    assert data[16] == 16 and data[17:] == gid
    assert wire.Attachment.decode(data) == wire.Attachment(7, 1_700_000_000_000_000_001, gid)


def test_attachment_source_counts_with_one_gid() -> None:
    source = wire.AttachmentSource()
    first, second = (wire.Attachment.decode(source.next(t)) for t in (10, 20))
    assert (first.sequence, second.sequence) == (1, 2)
    assert first.gid == second.gid == source.gid and len(source.gid) == 16
    assert wire.AttachmentSource().gid != source.gid


@pytest.mark.parametrize(
    ("data", "message"),
    [(None, "no attachment"), (b"\x00" * 32, "32 bytes"), (b"\x00" * 16 + b"\x0f" + b"\x00" * 16, "byte 16")],
)
def test_bad_attachments_are_named(data: bytes | None, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        wire.Attachment.decode(data)


# ---------------------------------------------------------------------------- link config
def test_link_defaults_come_from_the_file_and_a_dict_overrides_them() -> None:
    assert load_link_config() == LinkConfig()
    link = load_link_config({"mode": "rmw_zenoh", "domain_id": 3})
    assert (link.mode, link.domain_id, link.endpoint) == ("rmw_zenoh", 3, "tcp/127.0.0.1:7447")
    assert link.cmd_vel_type == "geometry_msgs/msg/TwistStamped" and link.leader_faces_backward


@pytest.mark.parametrize(
    ("override", "field"),
    [
        ({"modee": "bridge"}, "modee"),
        ({"mode": "dds"}, "mode"),
        ({"endpoint": "127.0.0.1:7447"}, "endpoint"),
        ({"ros_distro": "galactic"}, "ros_distro"),
        ({"mode": "rmw_zenoh", "ros_distro": "iron"}, "ros_distro: rmw_zenoh has no 'iron' release"),
        ({"cmd_vel_type": "geometry_msgs/msg/Vector3"}, "cmd_vel_type"),
        ({"cmd_vel_topics": ["a/cmd_vel", "a/cmd_vel"]}, "cmd_vel_topics"),
        ({"pose_topics": ["ok/pose", "bad topic"]}, "pose_topics[1]"),
        ({"stale_timeout_periods": 0}, "stale_timeout_periods"),
        ({"domain_id": 300}, "domain_id"),
    ],
)
def test_bad_link_config_names_the_field(override: dict, field: str) -> None:
    with pytest.raises(ConfigError, match=field.replace("[", r"\[").replace("]", r"\]")):
        load_link_config(override)


@pytest.mark.parametrize("field", ["leader_faces_backward", "publish_plan", "publish_queue", "require_certified"])
def test_a_link_config_built_directly_refuses_a_switch_that_is_not_a_bool(field: str) -> None:
    """``LinkConfig(leader_faces_backward="false")`` was truthy: the leader's direction flipped without a word
    (the YAML loader already refused it)."""
    with pytest.raises(ConfigError, match=f"{field}: must be True or False, got 'false'"):
        LinkConfig(**{field: "false"})  # type: ignore[arg-type]


@pytest.mark.parametrize("distro", ["humble", "jazzy", "kilted", "lyrical", "rolling"])
def test_rmw_zenoh_takes_the_distributions_it_is_released_for(distro: str) -> None:
    # ros/rosdistro: rmw_zenoh releases for humble (0.1), jazzy (0.2), kilted (0.6), lyrical (0.10) and rolling
    assert load_link_config({"mode": "rmw_zenoh", "ros_distro": distro}).ros_distro == distro
    assert load_link_config({"mode": "bridge", "ros_distro": "iron"}).ros_distro == "iron"  # Iron: DDS and the bridge


def test_link_yaml_file_errors_name_the_file(tmp_path) -> None:  # type: ignore[no-untyped-def]
    path = tmp_path / "link.yaml"
    path.write_text("mode: bridge\nstale_timeout: 3\n")
    with pytest.raises(ConfigError, match="link.yaml.*stale_timeout"):
        load_link_config(path)


def test_velocity_source_is_checked() -> None:
    assert (
        load_config({"observation": {"velocity_source": "pose_estimate"}}).observation.velocity_source
        == "pose_estimate"
    )
    with pytest.raises(ConfigError, match="observation.velocity_source"):
        load_config({"observation": {"velocity_source": "imu"}})
    assert EnvConfig().observation.velocity_source == "truth"


# ---------------------------------------------------------------------------- velocity estimator
def test_leader_chassis_flip() -> None:
    state = state_from_chassis_poses([(1.0, 0.0, math.pi), (-1.0, 0.0, 0.0)])
    np.testing.assert_allclose(state, [1.0, 0.0, 0.0, -1.0, 0.0, 0.0], atol=1e-12)


def test_estimator_recovers_a_steady_turn_with_the_leader_backward() -> None:
    v, w, dt = 0.4, 0.3, 0.01
    est = PoseVelocityEstimator(tau_s=0.0)
    for k in range(50):
        t = k * dt
        th = w * t
        r = v / w
        # the leader's chassis faces backward: its mocap yaw is th + pi
        poses = [
            (r * math.sin(th), r * (1 - math.cos(th)), th + math.pi),
            (r * math.sin(th) - 2, r * (1 - math.cos(th)), th),
        ]
        out = est.update(state_from_chassis_poses(poses), t)
    np.testing.assert_allclose(out[[1, 3]], [w, w], rtol=1e-6)
    # both robots run the same circle (robot 1's shifted 2 m along x): a pose difference over dt is the arc's
    # chord, (w dt)^2 / 24 = 3.75e-7 relative shorter than the arc; 1e-5 leaves libm's last bits room
    assert out[0] == pytest.approx(v, rel=1e-5)  # forward travel is positive although the chassis backs up
    assert out[2] == pytest.approx(v, rel=1e-5)


def test_estimator_filters_and_holds_on_repeated_stamps() -> None:
    est = PoseVelocityEstimator(tau_s=0.1)
    est.reset(np.zeros(6), 0.0)
    first = est.update([0.01, 0, 0, 0.01, 0, 0], 0.1)  # 0.1 m/s raw, gain 0.5
    assert first[0] == pytest.approx(0.05) and first[2] == pytest.approx(0.05)
    held = est.update([0.05, 0, 0, 0.05, 0, 0], 0.1)  # same stamp: a repeated pose changes nothing
    np.testing.assert_array_equal(held, first)
    with pytest.raises(ValueError):
        PoseVelocityEstimator(-1.0)


def test_a_negated_zero_twist_goes_out_as_plus_zero() -> None:
    """The leader faces backward, so its travel-frame stop is a chassis speed of -0.0: on the wire it is 0.0
    (``ros2 topic echo`` would show ``x: -0.0``), bit for bit the follower's stop."""
    for msgtype in ("geometry_msgs/msg/Twist", "geometry_msgs/msg/TwistStamped"):
        assert wire.encode_twist(-0.0, -0.0, msgtype, "jazzy") == wire.encode_twist(0.0, 0.0, msgtype, "jazzy")
        linear, angular = wire.decode_twist(wire.encode_twist(-0.0, -0.0, msgtype, "jazzy"), msgtype, "jazzy")
        assert math.copysign(1.0, linear) == math.copysign(1.0, angular) == 1.0
