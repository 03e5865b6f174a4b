"""The plan and the queue live on the robots' network: ``link.publish_plan`` and ``link.publish_queue`` on
``TrolleyQueueReal-v0``.

At every reset, once the env has planned from the measured pose, :class:`PlanPublisher` publishes the
planned path (``nav_msgs/msg/Path``, the system poses) and the goal (``geometry_msgs/msg/PoseStamped``) in
the ``world`` frame of the motion capture, on the topics and with the messages a recorded bag has
(:mod:`trolley_env.real.bag`: ``/trolley_env/path`` and ``/trolley_env/goal``, the link's namespace in
front), so RViz or Foxglove on the robots' network shows the plan next to the mocap poses while the run goes.
Under rmw_zenoh both publishers are in the ROS graph (``ros2 topic list`` shows them) with the QoS their
tokens give: reliable, volatile, depth 1, so a viewer shows the plan of the resets after it subscribed.

At reset and after every step, :class:`QueuePublisher` publishes the queue where the measured robot poses
place it (``geometry_msgs/msg/PoseArray`` of :func:`~trolley_env.model.nominal_trolley_poses`: on the robots
only the robots are measured) on ``/trolley_env/queue_estimated``, the topic and message a recorded real run
has, with rclcpp's default QoS (reliable, volatile, depth 10) that a bag of it names. Both are off by default.
"""

from __future__ import annotations

import time

import numpy as np
import zenoh
from numpy.typing import NDArray

from trolley_env import model
from trolley_env.real import bag, graph, wire
from trolley_env.real.config import POSE_TYPE, LinkConfig


def _publisher(
    session: zenoh.Session, link: LinkConfig, tokens: graph.GraphTokens, topic: str, msgtype: str
) -> wire.TopicPublisher:
    """A publisher on ``topic`` announced in rmw_zenoh's graph with the QoS a recorded bag says it offers
    (:func:`~trolley_env.real.bag.offered_qos`), so a live view and a replayed bag agree."""
    qos = bag.offered_qos(link, bag.full_topic(link, topic))
    return wire.TopicPublisher(session, link, topic, msgtype, tokens.publisher(topic, msgtype, qos))


class PlanPublisher:
    """Publishes each episode's plan and goal on the link (module docstring).

    Args:
        session: the backend's Zenoh session.
        link: the link config (mode, namespace, distribution: keys, type hashes and CDR).
        tokens: the backend's node in rmw_zenoh's graph, where the two publishers are announced.
    """

    def __init__(self, session: zenoh.Session, link: LinkConfig, tokens: graph.GraphTokens) -> None:
        self._store = bag.bag_typestore(link.ros_distro)
        self._path = _publisher(session, link, tokens, bag.PATH_TOPIC, bag.PATH_TYPE)
        self._goal = _publisher(session, link, tokens, bag.GOAL_TOPIC, POSE_TYPE)

    def publish(self, path_poses: NDArray[np.float64], goal: tuple[float, ...], stamp_ns: int | None = None) -> None:
        """Publish ``path_poses`` ``(K, 3)`` and ``goal`` ``(x, y, yaw)`` (m, m, rad), stamped ``stamp_ns``
        (ns; None: the wall clock now, the clock of the mocap's stamps)."""
        stamp = time.time_ns() if stamp_ns is None else int(stamp_ns)
        path = bag.path_message(self._store, np.asarray(path_poses, dtype=float), stamp)
        target = bag.pose_stamped(self._store, goal, stamp)
        self._path.put(bytes(self._store.serialize_cdr(path, bag.PATH_TYPE)), stamp)
        self._goal.put(bytes(self._store.serialize_cdr(target, POSE_TYPE)), stamp)

    def undeclare(self) -> None:
        """Withdraw both publishers (the tokens go with the backend's node)."""
        self._path.undeclare()
        self._goal.undeclare()


class QueuePublisher:
    """Publishes the queue's estimated trolley poses on the link (module docstring).

    Args:
        session, link, tokens: as for :class:`PlanPublisher`.
        trolley_length: one trolley's length (m, ``config.trolley.length``): where the nest puts each one.
    """

    def __init__(
        self, session: zenoh.Session, link: LinkConfig, tokens: graph.GraphTokens, trolley_length: float
    ) -> None:
        self._store = bag.bag_typestore(link.ros_distro)
        self._trolley_length = float(trolley_length)
        self._queue = _publisher(session, link, tokens, bag.QUEUE_ESTIMATE_TOPIC, bag.QUEUE_TYPE)

    def publish(self, state: NDArray[np.float64], trolleys: int, stamp_ns: int) -> None:
        """Publish the ``trolleys`` trolleys where the measured travel-frame ``state`` ``(6,)`` (m, rad) places
        them, stamped ``stamp_ns`` (ns; the older of the two poses' motion capture stamps)."""
        poses = model.nominal_trolley_poses(state, trolleys, self._trolley_length)
        message = bag.pose_array(self._store, poses, int(stamp_ns))
        self._queue.put(bytes(self._store.serialize_cdr(message, bag.QUEUE_TYPE)), time.time_ns())

    def undeclare(self) -> None:
        """Withdraw the publisher (its token goes with the backend's node)."""
        self._queue.undeclare()
