"""The robot link's configuration: ``configs/real_robot.yaml``, loaded strictly like the env's."""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from trolley_env.config import (
    check_bool,
    check_field,
    check_non_negative,
    check_positive,
    default_config_file,
    load_layered,
)

#: a Zenoh locator the env can connect to: ``tcp/HOST:PORT`` (HOST a name, an IPv4 or ``[IPv6]``, with a
#: ``%zone`` for a link-local one; PORT up to 65535) and the same for udp, tls, quic and ws, or
#: ``unixsock-stream/PATH``; Zenoh's ``?metadata`` and ``#config`` may follow
ENDPOINT = re.compile(
    r"(?:(?:tcp|udp|tls|quic|ws)/(?:\[[0-9A-Fa-f:.]+(?:%[0-9A-Za-z_.-]+)?\]|[^/\s:\[\]?#]+)"
    r":(?P<port>\d{1,5})|unixsock-stream/\S+)(?:[?#]\S*)?"
)


def _locator(endpoint: str) -> bool:
    """Whether ``endpoint`` is a locator of :data:`ENDPOINT` with a port that exists."""
    match = ENDPOINT.fullmatch(endpoint)
    return match is not None and (match["port"] is None or int(match["port"]) <= 65535)


#: the two robot-side setups (DESIGN.md 5)
MODES = ("bridge", "rmw_zenoh")
#: the message types a ``cmd_vel`` topic may carry
CMD_VEL_TYPES = ("geometry_msgs/msg/TwistStamped", "geometry_msgs/msg/Twist")
#: what the motion capture publishes (``vrpn_mocap``'s type)
POSE_TYPE = "geometry_msgs/msg/PoseStamped"
#: ROS 2 distributions the link knows (Humble has no type hashes: ``TypeHashNotSupported``)
ROS_DISTROS = ("humble", "iron", "jazzy", "kilted", "lyrical", "rolling")
#: the distributions rmw_zenoh is released for (ros/rosdistro: rmw_zenoh 0.1 in humble, 0.2 in jazzy,
#: 0.6 in kilted, 0.10 in lyrical, and rolling; no Iron release): Iron robots need the bridge
RMW_ZENOH_DISTROS = ("humble", "jazzy", "kilted", "lyrical", "rolling")


@dataclass(frozen=True)
class LinkConfig:
    """How the env talks to the robots over Zenoh (``TrolleyQueueReal-v0``, the emulator).

    Topics are ROS 2 names without the leading slash; ``namespace`` is prefixed to all of them
    (the bridge's ``-n`` namespace, or a ROS namespace under rmw_zenoh).
    """

    mode: str = "bridge"  #: "bridge" (zenoh-bridge-ros2dds) or "rmw_zenoh" (nodes on rmw_zenoh)
    endpoint: str = "tcp/127.0.0.1:7447"  #: the robots' side listens here; the env connects as a client
    domain_id: int = 0  #: ROS_DOMAIN_ID (the first key chunk under rmw_zenoh)
    ros_distro: str = "jazzy"  #: the robots' ROS 2 distribution (type hashes; humble: none; rmw_zenoh: no iron)
    namespace: str = ""  #: prefix of every topic, e.g. "lab1" for the bridge's `-n /lab1`
    cmd_vel_topics: tuple[str, str] = ("robot0/cmd_vel", "robot1/cmd_vel")  #: leader, follower
    cmd_vel_type: str = "geometry_msgs/msg/TwistStamped"  #: or geometry_msgs/msg/Twist
    cmd_vel_frame_id: str = ""  #: header.frame_id of a TwistStamped (its stamp is always zero)
    pose_topics: tuple[str, str] = ("vrpn_mocap/robot0/pose", "vrpn_mocap/robot1/pose")  #: PoseStamped, world
    leader_faces_backward: bool = True  #: the leader's chassis faces the follower: forward travel is -linear.x
    stale_timeout_periods: float = 3.0  #: no fresh pose from a robot for this many control periods: stop
    pose_wait_s: float = 2.0  #: reset waits at most this long for fresh poses of both robots (s)
    #: how long to retry connecting to the endpoint, and (rmw_zenoh) to wait for the robots' cmd_vel subscriptions (s)
    connect_timeout_s: float = 5.0
    #: inflation (m) of the planner's footprint for the collision check on the measured pose; the
    #: planner plans with planner.margin (0.15 m) and tracking uses some of it, so less here
    collision_margin: float = 0.05
    #: a pose whose chassis z axis is further than this from the world's (deg) is rejected: the robots stand on
    #: a floor, so a larger tilt means the motion capture streams another up axis (Motive's default is Y-up)
    max_pose_tilt_deg: float = 20.0
    #: publish each episode's plan (nav_msgs/Path) and goal (PoseStamped) on the link at reset, on the bag's
    #: topics (trolley_env/path, trolley_env/goal), for RViz or Foxglove on the robots' network
    publish_plan: bool = False
    #: publish the queue where the measured robot poses place it (geometry_msgs/PoseArray,
    #: model.nominal_trolley_poses) at reset and after every step, on trolley_env/queue_estimated
    publish_queue: bool = False
    #: move the robots only on commands a safety filter certified (SafetyShield's, the reference stack's:
    #: :class:`~trolley_env.actions.Command` marked ``certified``); false lets any action through
    require_certified: bool = True

    def __post_init__(self) -> None:
        check_field(self.mode in MODES, "mode", f"must be one of {MODES}, got {self.mode!r}")
        check_field(
            self.ros_distro in ROS_DISTROS, "ros_distro", f"must be one of {ROS_DISTROS}, got {self.ros_distro!r}"
        )
        check_field(
            self.mode != "rmw_zenoh" or self.ros_distro in RMW_ZENOH_DISTROS,
            "ros_distro",
            f"rmw_zenoh has no {self.ros_distro!r} release (it has {RMW_ZENOH_DISTROS}); "
            "robots on Iron need mode: bridge",
        )
        check_field(
            self.cmd_vel_type in CMD_VEL_TYPES,
            "cmd_vel_type",
            f"must be one of {CMD_VEL_TYPES}, got {self.cmd_vel_type!r}",
        )
        check_field(
            isinstance(self.domain_id, int) and 0 <= self.domain_id <= 232,
            "domain_id",
            f"must be an integer in [0, 232], got {self.domain_id!r}",
        )
        check_field(
            isinstance(self.endpoint, str) and _locator(self.endpoint),
            "endpoint",
            f"must be a Zenoh endpoint like 'tcp/127.0.0.1:7447' (tcp, udp, tls, quic or ws with host:port, or "
            f"unixsock-stream/PATH), got {self.endpoint!r}",
        )
        for name in ("cmd_vel_topics", "pose_topics"):
            topics = getattr(self, name)
            for i, topic in enumerate(topics):
                check_field(
                    _valid_topic(topic),
                    f"{name}[{i}]",
                    f"must be a ROS topic name like 'robot0/cmd_vel', got {topic!r}",
                )
            check_field(topics[0] != topics[1], name, f"the two robots need different topics, got {list(topics)}")
        check_field(
            not self.namespace or _valid_topic(self.namespace), "namespace", f"not a ROS namespace: {self.namespace!r}"
        )
        check_positive(self, "stale_timeout_periods", "pose_wait_s", "connect_timeout_s")
        check_non_negative(self, "collision_margin")
        check_field(
            isinstance(self.max_pose_tilt_deg, (int, float)) and not isinstance(self.max_pose_tilt_deg, bool)
            and 0 < self.max_pose_tilt_deg < 90,
            "max_pose_tilt_deg", f"must be a number of degrees in (0, 90), got {self.max_pose_tilt_deg!r}",
        )
        check_bool(self, "leader_faces_backward", "publish_plan", "publish_queue", "require_certified")

    def pose_tilted(self, tilt: float) -> bool:
        """Whether a pose tilted ``tilt`` (rad) from the world's z axis is past ``max_pose_tilt_deg``."""
        return tilt > math.radians(self.max_pose_tilt_deg)

    def topic(self, name: str) -> str:
        """``name`` with the namespace prefixed, no leading or trailing slash."""
        parts = [p.strip("/") for p in (self.namespace, name) if p.strip("/")]
        return "/".join(parts)


def _valid_topic(name: str) -> bool:
    stripped = name.strip("/")
    return bool(stripped) and all(c.isalnum() or c in "_/" for c in stripped) and "//" not in stripped


def default_link_file() -> Path:
    """The shipped ``configs/real_robot.yaml`` (``trolley_env.configs``)."""
    return default_config_file("real_robot.yaml")


def load_link_config(source: str | Path | dict[str, Any] | LinkConfig | None = None) -> LinkConfig:
    """A :class:`LinkConfig`: ``configs/real_robot.yaml`` (the defaults) with a mapping's or a YAML file's
    keys over it, or a config as it is. Unknown keys and bad values raise ``ConfigError`` naming them."""
    return load_layered(LinkConfig, source, default_link_file(), "link")
