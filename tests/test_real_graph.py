"""rmw_zenoh's ROS graph (trolley_env/real/graph.py): golden token keys and QoS strings, GIDs, reading the
robots' tokens and the cmd_vel type-hash check."""

from __future__ import annotations

import time

import numpy as np
import pytest
import zenoh

from trolley_env.backends.base import BackendError
from trolley_env.config import EnvConfig
from trolley_env.real import check, graph, wire
from trolley_env.real import qos as token_qos
from trolley_env.real.backend import RealBackend
from trolley_env.real.config import POSE_TYPE, LinkConfig
from trolley_env.scenarios import load_scenario
from tests.real_helpers import FakeRobots, alive_keys, free_endpoint, wait_for

ZID = "67a16db87b224567e44f443bb178b8a9"
TWIST = "geometry_msgs/msg/TwistStamped"
# RIHS01 of TwistStamped as rosidl generates it (hpmicro/hpm_sdk middleware/microros/kilted/include/geometry_msgs/
# geometry_msgs/msg/detail/twist_stamped__description.c, Kilted; the same from Iron on, tests/test_real_wire.py)
TWIST_HASH = "RIHS01_5f0fcd4f81d5d06ad9b4c4c63e3ea51b82d6ae4d0558f1d475229b1121db6f64"


# ---------------------------------------------------------------------------- keys and QoS
def test_token_keys_follow_rmw_zenoh() -> None:
    # the layout: ros2/rmw_zenoh rmw_zenoh_cpp/src/detail/liveliness_utils.cpp (rolling), enum KeyexprIndex
    # AdminSpace/DomainId/Zid/Nid/Id/EntityStr/Enclave/Namespace/NodeName/TopicName/TopicType/TopicTypeHash/TopicQoS,
    # names mangled ('/' -> '%'), NN/MP/MS for node/publisher/subscription
    link = LinkConfig(mode="rmw_zenoh")
    assert graph.token_key(link, ZID, "trolley_env", 0, graph.NODE) == f"@ros2_lv/0/{ZID}/0/0/NN/%/%/trolley_env"
    key = graph.token_key(
        link, ZID, "trolley_env", 1, graph.PUBLISHER, "robot0/cmd_vel", TWIST, token_qos.CMD_VEL_PUBLISHER
    )
    assert key == (
        f"@ros2_lv/0/{ZID}/0/1/MP/%/%/trolley_env/%robot0%cmd_vel/"
        f"geometry_msgs::msg::dds_::TwistStamped_/{TWIST_HASH}/::,1:,:,:,,"
    )


def test_token_keys_carry_domain_namespace_and_humble_hash() -> None:
    link = LinkConfig(mode="rmw_zenoh", domain_id=7, namespace="lab1", ros_distro="humble")
    key = graph.token_key(
        link, ZID, "trolley_env", 3, graph.SUBSCRIPTION, "vrpn_mocap/robot0/pose", POSE_TYPE,
        token_qos.POSE_SUBSCRIPTION,
    )
    parts = key.split("/")
    assert parts[:9] == ["@ros2_lv", "7", ZID, "0", "3", "MS", "%", "%lab1", "trolley_env"]
    assert parts[9:12] == [
        "%lab1%vrpn_mocap%robot0%pose", "geometry_msgs::msg::dds_::PoseStamped_", "TypeHashNotSupported"
    ]
    assert len(parts) == 13  # no chunk is empty: rmw_zenoh drops tokens with empty parts
    assert all(parts)


def test_token_key_refuses_unknown_kinds_and_missing_topics() -> None:
    link = LinkConfig(mode="rmw_zenoh")
    with pytest.raises(ValueError, match="entity kind"):
        graph.token_key(link, ZID, "n", 1, "XX", "a", "geometry_msgs/msg/Twist", token_qos.RMW_ZENOH_DEFAULT)
    with pytest.raises(ValueError, match="topic, message type and QoS"):
        graph.token_key(link, ZID, "n", 1, graph.PUBLISHER)
    with pytest.raises(ValueError, match="topic, message type and QoS"):
        graph.token_key(link, ZID, "n", 1, graph.PUBLISHER, "a", "geometry_msgs/msg/Twist")


def test_tokens_parse_back_into_entities() -> None:
    link = LinkConfig(mode="rmw_zenoh", namespace="lab1")
    key = graph.token_key(link, ZID, "ctrl", 4, graph.SUBSCRIPTION, "robot0/cmd_vel", TWIST,
                          token_qos.RMW_ZENOH_DEFAULT)
    entity = graph.parse_token(key)
    assert entity is not None
    assert (entity.zid, entity.kind, entity.node, entity.topic) == (ZID, "MS", "/lab1/ctrl", "/lab1/robot0/cmd_vel")
    assert (entity.msgtype, entity.type_hash, entity.qos) == (TWIST, TWIST_HASH, token_qos.RMW_ZENOH_DEFAULT)
    node = graph.parse_token(f"@ros2_lv/0/{ZID}/0/0/NN/%/%/trolley_env")
    assert node is not None and node.node == "/trolley_env" and node.topic is None and node.msgtype is None


@pytest.mark.parametrize("extra", ["/backends:cuda:device%3A0;cpu:", "/backends:", "/x/y"])
def test_a_token_with_chunks_after_its_own_parses_as_rmw_zenoh_reads_it(extra: str) -> None:
    """Lyrical and Rolling 0.12 tokens of types with Buffer fields end in a backends chunk (escaped as
    rmw_zenoh's escape_backend_field does: ``%3A`` for ``:``); rmw_zenoh's Entity::make reads the mandatory
    chunks of any token (13 for a publisher or subscription, 9 for a node) and refuses an empty chunk."""
    link = LinkConfig(mode="rmw_zenoh", ros_distro="rolling")
    key = graph.token_key(link, ZID, "ctrl", 4, graph.PUBLISHER, "robot0/cmd_vel", TWIST, token_qos.RMW_ZENOH_DEFAULT)
    plain, longer = graph.parse_token(key), graph.parse_token(key + extra)
    assert plain is not None and longer is not None
    assert (longer.topic, longer.msgtype, longer.type_hash, longer.qos) == (
        plain.topic, plain.msgtype, plain.type_hash, plain.qos
    )
    node = graph.parse_token(f"@ros2_lv/0/{ZID}/0/0/NN/%/%/trolley_env{extra}")
    assert node is not None and node.node == "/trolley_env" and node.topic is None
    assert graph.parse_token(key + "/") is None and graph.parse_token(key + "//x") is None  # an empty chunk


@pytest.mark.parametrize(
    "key",
    [
        f"@ros2_lv/0/{ZID}/0/0/NN/%/%",  # too short
        f"@other/0/{ZID}/0/0/NN/%/%/n",  # another admin space
        f"@ros2_lv/0/{ZID}/0/1/MP/%/%/n",  # a publisher without its topic
        f"@ros2_lv/0/{ZID}/0/1/MP/%/%/n/%t/T_/H/::,:,:,:,,",  # not a DDS type name
        f"@ros2_lv/0/{ZID}/0/1/MP/%/%/n/%t/a::msg::dds_::T_/H/nonsense",  # bad QoS
        f"@ros2_lv/0/{ZID}/0/1/SS/%/%/n/%t/a::srv::dds_::T_/H/::,:,:,:,,",  # a service: not read
    ],
)
def test_keys_rmw_zenoh_would_refuse_are_skipped(key: str) -> None:
    assert graph.parse_token(key) is None


# ---------------------------------------------------------------------------- the cmd_vel check
def _subscription(
    distro: str, msgtype: str = TWIST, zid: str = "b" * 32, node: str = "diff_drive_controller"
) -> graph.Entity:
    """A controller's (or ``node``'s) cmd_vel subscription on ``distro`` as its token says it (parsed back)."""
    link = LinkConfig(mode="rmw_zenoh", ros_distro=distro)
    qos = token_qos.RMW_ZENOH_DEFAULT
    key = graph.token_key(link, zid, node, 2, graph.SUBSCRIPTION, "robot0/cmd_vel", msgtype, qos)
    entity = graph.parse_token(key)
    assert entity is not None
    return entity


def test_a_humble_robot_under_a_jazzy_env_is_a_named_mismatch() -> None:
    link = LinkConfig(mode="rmw_zenoh", ros_distro="jazzy")
    route = graph.cmd_vel_routes([_subscription("humble")], link, own_zid=ZID)[0]
    assert route.topic == "/robot0/cmd_vel" and not route.matching
    problem = route.problem(link, 0.1)
    assert problem is not None
    assert "type hash mismatch on /robot0/cmd_vel" in problem
    assert "type hash TypeHashNotSupported (humble)" in problem  # theirs, with its distribution
    assert f"type hash {TWIST_HASH} (jazzy, kilted, lyrical, rolling)" in problem  # the env's, with its distributions
    assert route.fix(link) == "set ros_distro to the robots' distribution (humble) in the link file"


def test_a_jazzy_robot_under_a_humble_env_names_its_distributions() -> None:
    link = LinkConfig(mode="rmw_zenoh", ros_distro="humble")
    route = graph.cmd_vel_routes([_subscription("kilted")], link, own_zid=ZID)[0]
    assert "TypeHashNotSupported (humble)" in (route.problem(link, 0.1) or "")
    assert "jazzy or kilted or lyrical or rolling" in route.fix(link)


def test_another_message_type_and_no_subscriber_are_named() -> None:
    link = LinkConfig(mode="rmw_zenoh")
    twist = graph.cmd_vel_routes([_subscription("jazzy", "geometry_msgs/msg/Twist")], link, ZID)[0]
    assert (twist.problem(link, 0.1) or "").startswith(  # another type, not only another hash
        "type mismatch on /robot0/cmd_vel: /diff_drive_controller subscribes with geometry_msgs/msg/Twist,")
    assert twist.fix(link).startswith("set cmd_vel_type: geometry_msgs/msg/Twist")
    routes = graph.cmd_vel_routes([_subscription("jazzy", zid=ZID)], link, own_zid=ZID)  # only our own: none
    assert routes[0].problem(link, 5.0) == (
        "no robot subscribes to /robot0/cmd_vel (geometry_msgs/msg/TwistStamped) after 5.0 s: nothing would receive "
        "the env's commands"
    )
    assert routes[1].subscriptions == () and "remapped to /robot1/cmd_vel" in routes[1].fix(link)
    ok = graph.cmd_vel_routes([_subscription("rolling")], link, own_zid=ZID)[0]
    assert ok.matching and ok.problem(link, 0.1) is None


#: the node ``ros2 topic echo`` runs as (ros2cli names its node ``_ros2cli_<pid>``)
ECHO_NODE = "_ros2cli_4242"


@pytest.mark.parametrize(("controller", "echo"), [("jazzy", "humble"), ("humble", "jazzy")])
def test_a_mismatching_subscription_beside_a_matching_one_is_named(controller: str, echo: str) -> None:
    """A ``ros2 topic echo`` of one distribution beside a controller of another: a problem whichever of the two
    matches the env (jazzy), naming the node that does not, both hashes and their distributions."""
    link = LinkConfig(mode="rmw_zenoh", ros_distro="jazzy")
    subs = [_subscription(controller), _subscription(echo, zid="c" * 32, node=ECHO_NODE)]
    route = graph.cmd_vel_routes(subs, link, own_zid=ZID)[0]
    nodes = {controller: "/diff_drive_controller", echo: "/" + ECHO_NODE}
    theirs, ours = nodes["humble"], nodes["jazzy"]  # the node that misses the env's commands, the one that gets them
    assert [s.node for s in route.matching] == [ours] and [s.node for s in route.mismatching] == [theirs]
    problem = route.problem(link, 0.1)
    assert problem is not None
    assert problem.startswith(
        f"type hash mismatch on /robot0/cmd_vel: {theirs} subscribes with {TWIST}, type hash TypeHashNotSupported "
        f"(humble); the env (ros_distro: jazzy) publishes {TWIST}, type hash {TWIST_HASH} (jazzy, kilted, lyrical, "
        "rolling)"
    ), problem
    assert problem.endswith(f": only {ours} would receive its commands, not {theirs}")
    fix = route.fix(link)
    assert fix.startswith(f"find which node on /robot0/cmd_vel is the robot's controller; if it is one of {theirs}, "
                          "set ros_distro to the robots' distribution (humble) in the link file; then stop the others")


def test_a_ros2_topic_echo_alone_is_not_a_robot() -> None:
    """The guide's own test step leaves ``ros2 topic echo /robot0/cmd_vel`` running: with the controller not
    remapped (or not started), the echo alone matches the env's key; it must not pass for the robot."""
    link = LinkConfig(mode="rmw_zenoh", ros_distro="jazzy")
    route = graph.cmd_vel_routes([_subscription("jazzy", node=ECHO_NODE)], link, own_zid=ZID)[0]
    assert route.matching and not route.mismatching and route.robot_side == ()
    assert route.problem(link, 0.1) == (
        f"only the ROS 2 command line subscribes to /robot0/cmd_vel (/{ECHO_NODE}) after 0.1 s: no robot's "
        "controller does, so no command would drive a robot"
    )
    assert route.fix(link).startswith("start the robot's controller (a ros2 topic echo is not one) on rmw_zenoh")
    beside = graph.cmd_vel_routes([_subscription("jazzy", node=ECHO_NODE), _subscription("jazzy")], link, ZID)[0]
    assert [s.node for s in beside.robot_side] == ["/diff_drive_controller"] and beside.problem(link, 0.1) is None


def test_require_cmd_vel_subscribers_waits_past_an_echo_and_refuses_it() -> None:
    """Only ``ros2 topic echo`` nodes on both topics: reset waits its whole timeout for a controller, then fails
    with ``no_subscriber`` naming the command line."""
    link = LinkConfig(endpoint=free_endpoint(), mode="rmw_zenoh", connect_timeout_s=1.0)
    fake = FakeRobots(link)
    tokens = _declare_robot_side(fake, "jazzy", node=ECHO_NODE)
    session = wire.open_session(link.endpoint, listen=False, timeout_s=5.0)
    try:
        began = time.monotonic()
        with pytest.raises(BackendError) as err:
            graph.require_cmd_vel_subscribers(session, link, timeout_s=1.0)
        assert err.value.reason == "no_subscriber" and time.monotonic() - began >= 1.0
        assert f"only the ROS 2 command line subscribes to /robot1/cmd_vel (/{ECHO_NODE})" in str(err.value)
    finally:
        session.close()
        tokens.undeclare()
        fake.close()


def _declare_robot_side(
    fake: FakeRobots, distro: str, node: str = "diff_drive_controller", session: zenoh.Session | None = None
) -> graph.GraphTokens:
    """The robots' cmd_vel subscriptions in the graph, as a controller (or ``node``) of ``distro`` declares them
    (on ``session``, default the fake's)."""
    link = LinkConfig(mode="rmw_zenoh", ros_distro=distro)
    tokens = graph.GraphTokens(session or fake.session, link, node)
    for topic in fake.link.cmd_vel_topics:
        tokens.subscription(topic, fake.link.cmd_vel_type, token_qos.RMW_ZENOH_DEFAULT)
    return tokens


@pytest.mark.parametrize(
    ("distro", "reason"), [("jazzy", None), ("humble", "type_hash_mismatch"), (None, "no_subscriber")]
)
def test_require_cmd_vel_subscribers_reads_the_robots_tokens(distro: str | None, reason: str | None) -> None:
    link = LinkConfig(endpoint=free_endpoint(), mode="rmw_zenoh", connect_timeout_s=1.0)
    fake = FakeRobots(link)
    tokens = None if distro is None else _declare_robot_side(fake, distro)  # kept: a dropped token is undeclared
    session = wire.open_session(link.endpoint, listen=False, timeout_s=5.0)
    try:
        began = time.monotonic()
        if reason is None:
            routes = graph.require_cmd_vel_subscribers(session, link, timeout_s=5.0)
            assert [r.matching[0].node for r in routes] == ["/diff_drive_controller"] * 2
            return
        with pytest.raises(BackendError) as err:
            graph.require_cmd_vel_subscribers(session, link, timeout_s=1.0)
        took = time.monotonic() - began
        assert err.value.reason == reason
        if reason == "no_subscriber":
            assert took >= 1.0 and "no robot subscribes to /robot0/cmd_vel" in str(err.value)
            assert "no robot subscribes to /robot1/cmd_vel" in str(err.value)
        else:
            assert took < 1.0  # both robots answered, with the wrong hash: no need to wait
            assert "TypeHashNotSupported (humble)" in str(err.value) and TWIST_HASH in str(err.value)
    finally:
        session.close()
        if tokens is not None:
            tokens.undeclare()
        fake.close()


def test_a_mismatching_echo_beside_the_controller_fails_reset_and_the_check() -> None:
    """A jazzy env, jazzy controllers and a humble ``ros2 topic echo`` of both cmd_vel topics (its own session):
    reset fails at once with ``type_hash_mismatch`` and the preflight check is not ready, each naming the echo,
    both hashes and their distributions, though a subscriber matches the env's key."""
    link = LinkConfig(endpoint=free_endpoint(), mode="rmw_zenoh", ros_distro="jazzy", connect_timeout_s=1.0)
    fake = FakeRobots(link)
    echo_session = wire.open_session(link.endpoint, listen=False, timeout_s=5.0)
    tokens = [_declare_robot_side(fake, "jazzy"), _declare_robot_side(fake, "humble", ECHO_NODE, echo_session)]
    backend = RealBackend(EnvConfig(), link)
    try:
        with pytest.raises(BackendError) as err:
            backend.reset(load_scenario("straight"), np.zeros(6))
        backend.close()
        report = check.run_check(link, load_scenario("straight"), EnvConfig(), sample_s=0.5)
    finally:
        backend.close()
        for t in tokens:
            t.undeclare()
        echo_session.close()
        fake.close()
    assert err.value.reason == "type_hash_mismatch", str(err.value)
    assert [p["item"] for p in report["problems"]] == ["subscribers robot0", "subscribers robot1"], report
    for robot, topic in enumerate(("/robot0/cmd_vel", "/robot1/cmd_vel")):
        named = (
            f"type hash mismatch on {topic}: /{ECHO_NODE} subscribes with {TWIST}, type hash TypeHashNotSupported "
            f"(humble); the env (ros_distro: jazzy) publishes {TWIST}, type hash {TWIST_HASH} (jazzy, kilted, "
            f"lyrical, rolling): only /diff_drive_controller would receive its commands, not /{ECHO_NODE}"
        )
        assert named in str(err.value) and report["problems"][robot]["detail"] == named
        assert report["problems"][robot]["fix"].startswith(f"find which node on {topic} is the robot's controller")


# ---------------------------------------------------------------------------- the env's own tokens and GIDs
@pytest.mark.parametrize("mode", ["rmw_zenoh", "bridge"])
def test_the_env_shows_its_topics_in_the_ros_graph_while_connected(mode: str) -> None:
    link = LinkConfig(endpoint=free_endpoint(), mode=mode, connect_timeout_s=1.0, pose_wait_s=1.0)
    robots = FakeRobots(link)  # the robots' side: the router the env connects to
    try:
        backend = RealBackend(EnvConfig(), link)
        expected = 5 if mode == "rmw_zenoh" else 0  # the node, 2 cmd_vel publishers, 2 pose subscriptions
        keys = alive_keys(robots.session, link.domain_id, expected)
        assert len(keys) == expected
        if mode == "rmw_zenoh":
            kinds = sorted(k.split("/")[5] for k in keys)
            assert kinds == ["MP", "MP", "MS", "MS", "NN"]
            topics = sorted(k.split("/")[9] for k in keys if "/MP/" in k)
            assert topics == ["%robot0%cmd_vel", "%robot1%cmd_vel"]
            assert {k.split("/")[2] for k in keys} == {str(backend._require_open().zid())}
            assert {k.split("/")[12] for k in keys if "/MP/" in k} == {"::,1:,:,:,,"}
            assert {k.split("/")[12] for k in keys if "/MS/" in k} == {"2::,64:,:,:,,"}
        backend.close()
        assert alive_keys(robots.session, link.domain_id, 0) == []  # gone from `ros2 topic list` once closed
    finally:
        robots.close()


def test_each_twist_carries_the_gid_of_its_publishers_token() -> None:
    """``ros2 topic info -v`` shows the GID rmw_zenoh hashes from the token; each message's publisher_gid is it."""
    link = LinkConfig(endpoint=free_endpoint(), mode="rmw_zenoh", connect_timeout_s=1.0)
    fake = FakeRobots(link)
    try:
        backend = RealBackend(EnvConfig(), link)
        try:
            backend.stop()  # a zero twist to each robot
            assert wait_for(lambda: {t.robot for t in fake.twists} == {0, 1})
            published = {k.split("/")[9]: wire.entity_gid(k) for k in backend._graph.keys if "/MP/" in k}
            for twist in fake.twists:
                gid = wire.Attachment.decode(twist.attachment).gid
                assert gid == published[f"%robot{twist.robot}%cmd_vel"]
            assert published["%robot0%cmd_vel"] != published["%robot1%cmd_vel"]
        finally:
            backend.close()
    finally:
        fake.close()
