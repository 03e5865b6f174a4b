"""The QoS in rmw_zenoh's liveliness tokens (trolley_env/real/qos.py): golden strings, what rmw_zenoh refuses
and what it reads past, and that the tokens advertise the QoS the env really uses."""

from __future__ import annotations

import time

import pytest

from trolley_env.config import EnvConfig
from trolley_env.real import qos as token_qos
from trolley_env.real.backend import RealBackend
from trolley_env.real.config import LinkConfig
from tests.real_helpers import FakeRobots, alive_keys, free_endpoint


# Golden QoS strings, worked out by hand from ros2/rmw_zenoh rmw_zenoh_cpp/src/detail/liveliness_utils.cpp
# (rolling; the same function on the jazzy branch), qos_to_keyexpr: "reliability:durability:history,depth:
# deadline_s,deadline_ns:lifespan_s,lifespan_ns:liveliness,lease_s,lease_ns", each field empty where it equals
# the default profile of rmw_zenoh_cpp/src/detail/qos.cpp (KEEP_LAST 42, RELIABLE, VOLATILE since rmw_zenoh
# 0.2.3 on jazzy / 0.5.0 on rolling, "Switch default durability to volatile", infinite durations, AUTOMATIC).
# Enum values from ros2/rmw rmw/include/rmw/types.h (rolling): RELIABLE 1, BEST_EFFORT 2, TRANSIENT_LOCAL 1,
# VOLATILE 2, KEEP_LAST 1, KEEP_ALL 2.
@pytest.mark.parametrize(
    ("qos", "text"),
    [
        # rclcpp::SystemDefaultsQoS() adapted by rmw_zenoh's best_available_qos (qos.cpp): every field the
        # default; diff_drive_controller subscribes ~/cmd_vel with it (ros-controls/ros2_controllers
        # diff_drive_controller/src/diff_drive_controller.cpp, humble and jazzy branches)
        (token_qos.RMW_ZENOH_DEFAULT, "::,:,:,:,,"),
        # rmw_qos_profile_sensor_data (ros2/rmw rmw/include/rmw/qos_profiles.h, rolling): KEEP_LAST 5, BEST_EFFORT,
        # VOLATILE; vrpn_mocap publishes poses with rclcpp::SensorDataQoS() (alvinsunyixiao/vrpn_mocap
        # src/tracker.cpp, main, 1.1.0: sensor_data_qos defaults to true)
        (token_qos.SENSOR_DATA, "2::,5:,:,:,,"),
        (token_qos.CMD_VEL_PUBLISHER, "::,1:,:,:,,"),  # the env's cmd_vel: reliable, volatile, keep last 1
        (token_qos.POSE_SUBSCRIPTION, "2::,64:,:,:,,"),  # the env's poses: best effort, its ring of 64 samples
        # a latched topic
        (token_qos.Qos(token_qos.RELIABLE, token_qos.TRANSIENT_LOCAL, token_qos.KEEP_LAST, 1), ":1:,1:,:,:,,"),
        (token_qos.Qos(token_qos.BEST_EFFORT, token_qos.VOLATILE, token_qos.KEEP_ALL, 42), "2::2,:,:,:,,"),
    ],
)
def test_qos_strings_follow_rmw_zenoh(qos: token_qos.Qos, text: str) -> None:
    assert token_qos.qos_string(qos) == text
    assert token_qos.parse_qos(text) == qos


def test_the_tokens_say_the_qos_really_used() -> None:
    assert (token_qos.CMD_VEL_PUBLISHER.reliability, token_qos.CMD_VEL_PUBLISHER.depth) == (token_qos.RELIABLE, 1)
    assert token_qos.POSE_SUBSCRIPTION.reliability == token_qos.BEST_EFFORT  # what vrpn_mocap's SensorDataQoS offers
    assert str(token_qos.SENSOR_DATA) == "best effort, volatile, keep last 5"


@pytest.mark.parametrize("text", ["", "::,:,:,:", "x::,:,:,:,,", "::1:,:,:,,", "::,:,:,:,:", "5::,:,:,:,,",
                                  "::4,:,:,:,,", "::,:,:,:2,,", "::,x:,:,:,,", "::,:1.5,:,:,,"])
def test_malformed_qos_is_refused(text: str) -> None:
    """What rmw_zenoh's keyexpr_to_qos refuses: too few fields or components, a policy value it does not map, a
    number that is not a whole number."""
    with pytest.raises(ValueError, match="not an rmw_zenoh QoS"):
        token_qos.parse_qos(text)


@pytest.mark.parametrize(("text", "depth"), [("::,:,:,:,,,", 42), ("::,:,:,:,,:later", 42), ("2::,5,x:,:,:,,", 5),
                                             ("4:4:,:,:,:5,,", 42)])  # best available: rmw_zenoh's later releases
def test_qos_with_more_than_its_components_parses_as_rmw_zenoh_reads_it(text: str, depth: int) -> None:
    """keyexpr_to_qos checks each field's components at least, so a later format's additions still parse: a
    controller's token of a newer rmw_zenoh must not vanish from the graph (a misleading no_subscriber)."""
    assert token_qos.parse_qos(text).depth == depth


def test_the_pose_subscriptions_keep_as_many_samples_as_their_tokens_say() -> None:
    """The depth each pose subscription's token advertises is what its ring channel holds between two reads:
    poses streamed past it (100 Hz for 2 s, unread), each subscriber keeps exactly that many."""
    link = LinkConfig(endpoint=free_endpoint(), mode="rmw_zenoh", connect_timeout_s=1.0)
    robots = FakeRobots(link)
    try:
        backend = RealBackend(EnvConfig(), link)
        try:
            tokens = [k for k in alive_keys(robots.session, link.domain_id, 5) if "/MS/" in k]
            depths = {token_qos.parse_qos(k.split("/")[12]).depth for k in tokens}
            assert len(tokens) == 2 and depths == {64}
            time.sleep(2.0)  # ~200 poses per robot, more than the depth, and nothing reads them
            robots.streaming = False  # a pose arriving while the ring drains would be counted too (CI saw 65)
            time.sleep(0.3)  # the last ones in flight land: the rings are full and stay so
            for subscriber in backend.intake.subscribers:
                held = 0
                while subscriber.handler.try_recv() is not None:
                    held += 1
                assert held == 64
        finally:
            backend.close()
    finally:
        robots.close()
