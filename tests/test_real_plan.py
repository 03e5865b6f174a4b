"""``link.publish_plan`` and ``link.publish_queue``: the planned path and the goal on the robots' network at
reset, the estimated queue at reset and every step, and nothing of them by default."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from tests.real_helpers import FakeRobots, free_endpoint, link_for, real_env, subscribe_in_graph, wait_for
from trolley_env import model
from trolley_env.real import bag, graph, wire


@pytest.mark.parametrize("mode", ["bridge", "rmw_zenoh"])
def test_publish_plan_puts_the_plan_and_goal_on_the_link_at_reset(mode: str) -> None:
    """``link.publish_plan``: the reset's path and goal arrive as the bag's messages (world frame), under
    rmw_zenoh with the distribution's type hash in the key and the publishers in the ROS graph."""
    fake = FakeRobots(link_for(free_endpoint(), mode=mode, publish_plan=True))
    if mode == "rmw_zenoh":
        subscribe_in_graph(fake)
    store, got = bag.bag_typestore(fake.link.ros_distro), {}

    def keep(topic: str, msgtype: str, sample: object) -> None:
        got[topic] = (str(sample.key_expr), store.deserialize_cdr(wire.sample_payload(sample, fake.link), msgtype))

    topics = {bag.PATH_TOPIC: bag.PATH_TYPE, bag.GOAL_TOPIC: "geometry_msgs/msg/PoseStamped"}
    subs = [
        fake.session.declare_subscriber(wire.topic_key(fake.link, t, m, any_hash=True), lambda s, t=t, m=m: keep(t, m, s))
        for t, m in topics.items()
    ]
    time.sleep(0.3)
    env = real_env(fake)
    try:
        _, info = env.reset(seed=0)
        assert wait_for(lambda: len(got) == 2), got.keys()
        key, path = got[bag.PATH_TOPIC]
        poses = info["path"].poses
        assert path.header.frame_id == "world" and len(path.poses) == len(poses)
        xy = [(p.pose.position.x, p.pose.position.y) for p in path.poses]
        yaw = [2.0 * math.atan2(p.pose.orientation.z, p.pose.orientation.w) for p in path.poses]
        np.testing.assert_allclose(xy, poses[:, :2], atol=1e-12)
        np.testing.assert_allclose(np.cos(np.subtract(yaw, poses[:, 2])), 1.0, atol=1e-12)
        goal = got[bag.GOAL_TOPIC][1].pose.position
        assert (goal.x, goal.y) == pytest.approx(info["scenario"].goal[:2], abs=1e-12)
        if mode == "rmw_zenoh":
            assert key.endswith(wire.type_hash(bag.PATH_TYPE, fake.link.ros_distro))
            published = {e.topic for e in graph.read_graph(fake.session, 0) if e.kind == graph.PUBLISHER}
            assert {"/trolley_env/path", "/trolley_env/goal"} <= published
    finally:
        env.close()
        for sub in subs:
            sub.undeclare()
        fake.close()


def test_the_plan_and_the_queue_stay_off_the_link_by_default(robots: FakeRobots) -> None:
    seen: list[object] = []
    subs = [
        robots.session.declare_subscriber(wire.topic_key(robots.link, topic, msgtype, any_hash=True), seen.append)
        for topic, msgtype in ((bag.PATH_TOPIC, bag.PATH_TYPE), (bag.QUEUE_ESTIMATE_TOPIC, bag.QUEUE_TYPE))
    ]
    env = real_env(robots)
    env.reset(seed=0)
    env.step(np.zeros(4, dtype=np.float32))
    time.sleep(0.2)
    env.close()
    for sub in subs:
        sub.undeclare()
    assert not robots.link.publish_plan and not robots.link.publish_queue and seen == []


@pytest.mark.parametrize("mode", ["bridge", "rmw_zenoh"])
def test_publish_queue_puts_the_estimated_queue_on_the_link_at_reset_and_every_step(mode: str) -> None:
    """``link.publish_queue``: at reset and after each step the trolleys where the measured poses place them
    (``model.nominal_trolley_poses`` of ``info["state"]``), as the bag's ``PoseArray`` in the world frame,
    stamped with the older pose's stamp; under rmw_zenoh with the type hash in the key and the publisher in the
    graph with the QoS a bag of it names."""
    fake = FakeRobots(link_for(free_endpoint(), mode=mode, publish_queue=True))
    if mode == "rmw_zenoh":
        subscribe_in_graph(fake)
    store, got = bag.bag_typestore(fake.link.ros_distro), []

    def keep(sample: object) -> None:
        payload = wire.sample_payload(sample, fake.link)
        got.append((str(sample.key_expr), store.deserialize_cdr(payload, bag.QUEUE_TYPE), time.time()))

    key = wire.topic_key(fake.link, bag.QUEUE_ESTIMATE_TOPIC, bag.QUEUE_TYPE, any_hash=True)
    sub = fake.session.declare_subscriber(key, keep)
    time.sleep(0.3)
    env = real_env(fake)
    try:
        _, info = env.reset(seed=0)
        infos = [info] + [env.step(np.zeros(4, dtype=np.float32))[4] for _ in range(2)]
        assert wait_for(lambda: len(got) == 3), len(got)
        expected = model.nominal_trolley_poses(infos[-1]["state"], 5, env.unwrapped.config.trolley.length)
        for (key_expr, queue, arrived), step_info in zip(got, infos):
            assert queue.header.frame_id == "world" and len(queue.poses) == 5
            poses = model.nominal_trolley_poses(step_info["state"], 5, env.unwrapped.config.trolley.length)
            xy = [(p.position.x, p.position.y) for p in queue.poses]
            yaw = [2.0 * math.atan2(p.orientation.z, p.orientation.w) for p in queue.poses]
            np.testing.assert_allclose(xy, poses[:, :2], atol=1e-12)
            np.testing.assert_allclose(np.cos(np.subtract(yaw, poses[:, 2])), 1.0, atol=1e-12)
            stamp = queue.header.stamp.sec + 1e-9 * queue.header.stamp.nanosec
            assert 0.0 <= arrived - stamp < 1.0  # a mocap stamp of this run, not a zero or a step count
            if mode == "rmw_zenoh":
                assert key_expr.endswith(wire.type_hash(bag.QUEUE_TYPE, fake.link.ros_distro))
        np.testing.assert_allclose(poses, expected, atol=1e-12)  # the fake robots stand still
        if mode == "rmw_zenoh":
            published = [e for e in graph.read_graph(fake.session, 0) if e.kind == graph.PUBLISHER]
            (entity,) = [e for e in published if e.topic == "/trolley_env/queue_estimated"]
            assert entity.qos == bag.offered_qos(fake.link, bag.full_topic(fake.link, bag.QUEUE_ESTIMATE_TOPIC))
    finally:
        env.close()
        sub.undeclare()
        fake.close()
