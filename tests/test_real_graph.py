"""rmw_zenoh's ROS graph: the liveliness tokens of the env and of the emulator (trolley_env/real/graph.py)."""

from __future__ import annotations

import time

import pytest

from trolley_env.config import EnvConfig
from trolley_env.real import graph, wire
from trolley_env.real.backend import RealBackend
from trolley_env.real.config import POSE_TYPE, LinkConfig
from tests.real_helpers import FakeRobots, free_endpoint

ZID = "67a16db87b224567e44f443bb178b8a9"
TWIST_HASH = wire.type_hash("geometry_msgs/msg/TwistStamped", "jazzy")


def test_token_keys_follow_rmw_zenoh() -> None:
    link = LinkConfig(mode="rmw_zenoh")
    assert graph.token_key(link, ZID, "trolley_env", 0, graph.NODE) == f"@ros2_lv/0/{ZID}/0/0/NN/%/%/trolley_env"
    key = graph.token_key(link, ZID, "trolley_env", 1, graph.PUBLISHER, "robot0/cmd_vel", "geometry_msgs/msg/TwistStamped")
    assert key == (
        f"@ros2_lv/0/{ZID}/0/1/MP/%/%/trolley_env/%robot0%cmd_vel/"
        f"geometry_msgs::msg::dds_::TwistStamped_/{TWIST_HASH}/::,:,:,:,,"
    )
    assert TWIST_HASH.startswith("RIHS01_") and len(TWIST_HASH) == 7 + 64


def test_token_keys_carry_domain_namespace_and_humble_hash() -> None:
    link = LinkConfig(mode="rmw_zenoh", domain_id=7, namespace="lab1", ros_distro="humble")
    key = graph.token_key(link, ZID, "trolley_env", 3, graph.SUBSCRIPTION, "vrpn_mocap/robot0/pose", POSE_TYPE)
    parts = key.split("/")
    assert parts[:9] == ["@ros2_lv", "7", ZID, "0", "3", "MS", "%", "%lab1", "trolley_env"]
    assert parts[9:12] == ["%lab1%vrpn_mocap%robot0%pose", "geometry_msgs::msg::dds_::PoseStamped_", "TypeHashNotSupported"]
    assert len(parts) == 13  # no chunk is empty: rmw_zenoh drops tokens with empty parts
    assert all(parts)


def test_token_key_refuses_unknown_kinds_and_missing_topics() -> None:
    link = LinkConfig(mode="rmw_zenoh")
    with pytest.raises(ValueError, match="entity kind"):
        graph.token_key(link, ZID, "n", 1, "XX", "a", "geometry_msgs/msg/Twist")
    with pytest.raises(ValueError, match="topic and message type"):
        graph.token_key(link, ZID, "n", 1, graph.PUBLISHER)


def _alive(session, domain_id: int, expected: int, timeout_s: float = 3.0) -> list[str]:  # type: ignore[no-untyped-def]
    deadline = time.monotonic() + timeout_s
    keys = graph.graph_keys(session, domain_id)
    while len(keys) != expected and time.monotonic() < deadline:
        time.sleep(0.05)
        keys = graph.graph_keys(session, domain_id)
    return keys


@pytest.mark.parametrize("mode", ["rmw_zenoh", "bridge"])
def test_the_env_shows_its_topics_in_the_ros_graph_while_connected(mode: str) -> None:
    link = LinkConfig(endpoint=free_endpoint(), mode=mode, connect_timeout_s=1.0, pose_wait_s=1.0)
    robots = FakeRobots(link)  # the robots' side: the router the env connects to
    try:
        backend = RealBackend(EnvConfig(), link)
        expected = 5 if mode == "rmw_zenoh" else 0  # the node, 2 cmd_vel publishers, 2 pose subscriptions
        keys = _alive(robots.session, link.domain_id, expected)
        assert len(keys) == expected
        if mode == "rmw_zenoh":
            kinds = sorted(k.split("/")[5] for k in keys)
            assert kinds == ["MP", "MP", "MS", "MS", "NN"]
            topics = sorted(k.split("/")[9] for k in keys if "/MP/" in k)
            assert topics == ["%robot0%cmd_vel", "%robot1%cmd_vel"]
            assert {k.split("/")[2] for k in keys} == {str(backend._require_open().zid())}
        backend.close()
        assert _alive(robots.session, link.domain_id, 0) == []  # gone from `ros2 topic list` once closed
    finally:
        robots.close()
