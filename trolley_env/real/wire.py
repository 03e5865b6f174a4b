"""What goes over the wire: Zenoh key expressions, ROS 2 CDR payloads and rmw_zenoh attachments.

Two robot-side setups (``LinkConfig.mode``):

* ``bridge`` (``zenoh-bridge-ros2dds``): the key is the ROS topic without its leading slash, with
  the bridge's namespace prefixed (``robot0/cmd_vel``); the payload is the raw CDR.
* ``rmw_zenoh``: the key is ``<domain_id>/<topic>/<dds type>/<type hash>``, e.g.
  ``0/robot0/cmd_vel/geometry_msgs::msg::dds_::TwistStamped_/RIHS01_<64 hex>`` (Humble:
  ``TypeHashNotSupported``), and every sample carries a 33-byte attachment: int64 LE sequence
  number, int64 LE source timestamp (ns), then the 16-byte publisher GID with its length (one byte
  16) in front, which is Zenoh's own serialization of ``(int64, int64, bytes)``. The GID is the one
  rmw_zenoh gives every entity (:func:`entity_gid`): the XXH3-128 of its liveliness key
  (:mod:`trolley_env.real.graph`), so ``ros2 topic info -v`` and each message's ``publisher_gid`` agree.

Payloads are ROS 2 CDR from the ``rosbags`` type store, whose ``serialize_cdr`` output starts with
the 4-byte encapsulation header (``00 01 00 00``: CDR little endian).
"""

from __future__ import annotations

import functools
import json
import math
import os
import re
import time
from dataclasses import dataclass
from typing import Any

import xxhash
import zenoh
from rosbags.typesys import Stores, get_typestore
from rosbags.typesys.store import Typestore
from zenoh import ext

from trolley_env.real.config import POSE_TYPE, LinkConfig

#: rmw_zenoh's attachment: 8 + 8 + 1 + 16 bytes
ATTACHMENT_SIZE = 33
GID_SIZE = 16
#: the type hash of distributions without type hashes (Humble)
NO_TYPE_HASH = "TypeHashNotSupported"
#: the ``rosbags`` type store of each distribution; rosbags has none for Rolling, whose definitions of
#: the link's messages are the newest release's (tests/test_real_wire.py: their RIHS01 hashes agree)
ROSBAGS_STORES = {
    "humble": Stores.ROS2_HUMBLE,
    "iron": Stores.ROS2_IRON,
    "jazzy": Stores.ROS2_JAZZY,
    "kilted": Stores.ROS2_KILTED,
    "lyrical": Stores.ROS2_LYRICAL,
    "rolling": Stores.ROS2_LYRICAL,
}


@functools.cache
def typestore(ros_distro: str) -> Typestore:
    """The ``rosbags`` type store of ``ros_distro`` (``humble``, ``jazzy``, ...)."""
    try:
        return get_typestore(ROSBAGS_STORES[ros_distro])
    except KeyError:
        raise ValueError(f"unknown ROS 2 distribution {ros_distro!r}; known: {sorted(ROSBAGS_STORES)}") from None


def dds_type_name(msgtype: str) -> str:
    """The DDS name of a ROS message type: ``geometry_msgs/msg/Twist`` -> ``geometry_msgs::msg::dds_::Twist_``."""
    package, kind, name = msgtype.split("/")
    return f"{package}::{kind}::dds_::{name}_"


def type_hash(msgtype: str, ros_distro: str) -> str:
    """The RIHS01 type hash of ``msgtype`` as rmw_zenoh puts it in keys (Humble: ``TypeHashNotSupported``)."""
    if ros_distro == "humble":
        return NO_TYPE_HASH
    return typestore(ros_distro).hash_rihs01(msgtype)


def distros_with_hash(msgtype: str, digest: str, distros: tuple[str, ...] | None = None) -> tuple[str, ...]:
    """The distributions (of ``distros``, default all known) whose type hash of ``msgtype`` is ``digest``."""
    names = tuple(ROSBAGS_STORES) if distros is None else distros
    return tuple(d for d in names if type_hash(msgtype, d) == digest)


def entity_gid(liveliness_key: str | bytes) -> bytes:
    """rmw_zenoh's 16-byte GID of an entity: the XXH3-128 (seed 0) of its liveliness key, low 64 bits first.

    rmw_zenoh copies the hash's ``low64`` then its ``high64`` into the GID with ``memcpy`` (native,
    little-endian byte order), which is the 128-bit value in little-endian bytes.
    """
    data = liveliness_key.encode() if isinstance(liveliness_key, str) else bytes(liveliness_key)
    return xxhash.xxh3_128_intdigest(data).to_bytes(GID_SIZE, "little")


def topic_key(link: LinkConfig, topic: str, msgtype: str, any_hash: bool = False) -> str:
    """The Zenoh key expression of ``topic`` (without namespace) carrying ``msgtype``.

    ``any_hash`` puts ``*`` in place of the type hash (for subscribers under rmw_zenoh, so a
    publisher's hash from another distribution still matches).
    """
    name = link.topic(topic)
    if link.mode == "bridge":
        return name
    digest = "*" if any_hash else type_hash(msgtype, link.ros_distro)
    return f"{link.domain_id}/{name}/{dds_type_name(msgtype)}/{digest}"


# ---------------------------------------------------------------------------- CDR payloads
def header(store: Typestore, stamp_ns: int, frame_id: str = "") -> Any:
    """A ``std_msgs/msg/Header`` of ``store``'s distribution stamped ``stamp_ns`` (ns)."""
    sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
    t = store.types
    return t["std_msgs/msg/Header"](stamp=t["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec), frame_id=frame_id)


def encode_twist(
    linear_x: float, angular_z: float, msgtype: str, ros_distro: str, frame_id: str = "", stamp_ns: int = 0
) -> bytes:
    """CDR of a ``Twist`` or ``TwistStamped``, m/s, rad/s; a ``TwistStamped`` stamped ``stamp_ns`` (ns; the
    default zero, as the env's commands go out: the receiver uses its own clock).

    Raises:
        ValueError: a speed is not finite (a NaN must never reach a robot).
    """
    if not (math.isfinite(linear_x) and math.isfinite(angular_z)):
        raise ValueError(f"refusing to encode a non-finite twist: linear.x={linear_x!r}, angular.z={angular_z!r}")
    store = typestore(ros_distro)
    t = store.types
    vector = t["geometry_msgs/msg/Vector3"]
    twist = t["geometry_msgs/msg/Twist"](  # + 0.0: a negated zero (the leader's, facing backward) goes out as 0.0
        linear=vector(x=float(linear_x) + 0.0, y=0.0, z=0.0), angular=vector(x=0.0, y=0.0, z=float(angular_z) + 0.0)
    )
    message: object = twist
    if msgtype == "geometry_msgs/msg/TwistStamped":
        message = t[msgtype](header=header(store, stamp_ns, frame_id), twist=twist)
    elif msgtype != "geometry_msgs/msg/Twist":
        raise ValueError(f"cmd_vel type must be Twist or TwistStamped, got {msgtype!r}")
    return bytes(store.serialize_cdr(message, msgtype))


def decode_twist(payload: bytes, msgtype: str, ros_distro: str) -> tuple[float, float]:
    """``(linear.x, angular.z)`` of a CDR ``Twist`` or ``TwistStamped``."""
    message = typestore(ros_distro).deserialize_cdr(payload, msgtype)
    twist = message.twist if msgtype == "geometry_msgs/msg/TwistStamped" else message
    return float(twist.linear.x), float(twist.angular.z)


def encode_pose(
    x: float, y: float, yaw: float, stamp_ns: int, ros_distro: str, frame_id: str = "world", up_axis: str = "z"
) -> bytes:
    """CDR of a planar ``PoseStamped``: position (m), yaw (rad) as a z-axis quaternion, stamp (ns).

    ``up_axis="y"`` writes the same pose as a Y-up motion capture streams it (OptiTrack Motive's default up
    axis): position ``(x, 0, -y)`` and the orientation turned -90 deg about x, so the body's z axis lies along
    the frame's y axis, a robot on its side to a reader that expects Z-up (:attr:`PlanarPose.tilt` 90 deg).
    """
    store = typestore(ros_distro)
    t = store.types
    half = 0.5 * yaw
    if up_axis == "z":
        position, quaternion = (x, y, 0.0), (0.0, 0.0, math.sin(half), math.cos(half))
    elif up_axis == "y":  # q_x(-90 deg) * q_z(yaw)
        c, s = math.sqrt(0.5), math.sin(half)
        position, quaternion = (x, 0.0, -y), (-c * math.cos(half), c * s, c * s, c * math.cos(half))
    else:
        raise ValueError(f"up_axis must be 'z' or 'y', got {up_axis!r}")
    pose = t["geometry_msgs/msg/Pose"](
        position=t["geometry_msgs/msg/Point"](*(float(v) for v in position)),
        orientation=t["geometry_msgs/msg/Quaternion"](*(float(v) for v in quaternion)),
    )
    return bytes(store.serialize_cdr(t[POSE_TYPE](header=header(store, stamp_ns, frame_id), pose=pose), POSE_TYPE))


@dataclass(frozen=True)
class PlanarPose:
    """A decoded mocap pose: ``x, y`` (m), ``yaw`` (rad) of the chassis in the world frame, ``stamp`` (s), and
    ``tilt`` (rad), the angle between the chassis' z axis and the world's (0 for a robot on a level floor, 90 deg
    when the motion capture streams another up axis than z)."""

    x: float
    y: float
    yaw: float
    stamp: float
    tilt: float = 0.0


def decode_pose(payload: bytes, ros_distro: str) -> PlanarPose:
    """The planar part of a CDR ``PoseStamped`` (yaw and tilt from the normalised quaternion).

    Raises:
        ValueError: the payload is not a PoseStamped, its numbers are not finite, or its quaternion is zero.
    """
    try:
        message = typestore(ros_distro).deserialize_cdr(payload, POSE_TYPE)
    except Exception as err:  # rosbags raises several types for truncated or foreign bytes
        raise ValueError(f"not a CDR {POSE_TYPE} ({len(payload)} bytes): {err}") from None
    p, q = message.pose.position, message.pose.orientation
    norm2 = q.x * q.x + q.y * q.y + q.z * q.z + q.w * q.w
    if not norm2 > 0.0:  # NaN too
        raise ValueError(f"the pose's quaternion is not a rotation: {(q.x, q.y, q.z, q.w)}")
    yaw = math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))
    up_z = 1.0 - 2.0 * (q.x * q.x + q.y * q.y) / norm2  # the z component of the chassis' z axis
    tilt = math.acos(min(1.0, max(-1.0, up_z)))
    stamp = message.header.stamp.sec + 1e-9 * message.header.stamp.nanosec
    pose = PlanarPose(float(p.x), float(p.y), yaw, stamp, tilt)
    if not all(math.isfinite(v) for v in (pose.x, pose.y, pose.yaw, pose.stamp, pose.tilt)):
        raise ValueError(f"non-finite pose {pose}")
    return pose


# ---------------------------------------------------------------------------- attachments
@dataclass(frozen=True)
class Attachment:
    """rmw_zenoh's per-sample attachment: ``sequence`` number, source ``timestamp_ns``, publisher ``gid`` (16 bytes)."""

    sequence: int
    timestamp_ns: int
    gid: bytes

    def encode(self) -> bytes:
        """The 33 bytes (Zenoh's serialization of ``(int64, int64, bytes)``)."""
        if len(self.gid) != GID_SIZE:
            raise ValueError(f"a GID has {GID_SIZE} bytes, got {len(self.gid)}")
        data = ext.z_serialize((ext.Int64(self.sequence), ext.Int64(self.timestamp_ns), bytes(self.gid))).to_bytes()
        assert len(data) == ATTACHMENT_SIZE
        return data

    @classmethod
    def decode(cls, data: bytes | None) -> Attachment:
        """Parse an attachment; ``ValueError`` saying what is wrong when it is missing or malformed."""
        if data is None:
            raise ValueError("no attachment (rmw_zenoh requires one)")
        if len(data) != ATTACHMENT_SIZE:
            raise ValueError(f"attachment has {len(data)} bytes, rmw_zenoh's has {ATTACHMENT_SIZE}")
        if data[16] != GID_SIZE:
            raise ValueError(f"attachment byte 16 (the GID length) is {data[16]}, expected {GID_SIZE}")
        sequence, stamp, gid = ext.z_deserialize(tuple[ext.Int64, ext.Int64, bytes], zenoh.ZBytes(data))
        return cls(int(sequence), int(stamp), bytes(gid))


class AttachmentSource:
    """The attachments of one publisher: its GID (random if none is given) and sequence numbers from 1."""

    def __init__(self, gid: bytes | None = None) -> None:
        self.gid = os.urandom(GID_SIZE) if gid is None else bytes(gid)
        self.sequence = 0

    def next(self, timestamp_ns: int) -> bytes:
        """The encoded attachment of the next sample, stamped ``timestamp_ns`` (wall clock, ns)."""
        self.sequence += 1
        return Attachment(self.sequence, int(timestamp_ns), self.gid).encode()


# ---------------------------------------------------------------------------- sessions and publishers
def open_session(endpoint: str, *, listen: bool, timeout_s: float = 0.0) -> zenoh.Session:
    """A Zenoh session on ``endpoint``, multicast scouting off.

    ``listen=True``: router mode listening there (the robots' side: the bridge, ``rmw_zenohd``, the
    emulator); ``listen=False``: client mode connecting to it, retried for up to ``timeout_s`` (s).

    Raises:
        ConnectionError: nothing listens on ``endpoint`` within the timeout.
    """
    config = zenoh.Config()
    config.insert_json5("mode", json.dumps("router" if listen else "client"))
    config.insert_json5("listen/endpoints" if listen else "connect/endpoints", json.dumps([endpoint]))
    config.insert_json5("scouting/multicast/enabled", "false")
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            return zenoh.open(config)
        except zenoh.ZError as err:
            if listen or time.monotonic() >= deadline:
                verb = "listen on" if listen else "connect to"
                reason = re.sub(r"\s+at \S+\.rs:\d+\.?(?=\]|$)", "", str(err)).strip()  # zenoh's source lines
                raise ConnectionError(f"cannot {verb} the Zenoh endpoint {endpoint}: {reason}") from None
            time.sleep(0.1)


def connected(session: zenoh.Session) -> bool:
    """Whether a client ``session`` still has its router (or a peer)."""
    info = session.info
    return bool(info.routers_zid() or info.peers_zid())


class TopicPublisher:
    """Publishes CDR payloads of one ROS topic in the link's mode (with attachments under rmw_zenoh).

    Args:
        gid: the publisher's GID under rmw_zenoh, :func:`entity_gid` of its liveliness token
            (:meth:`trolley_env.real.graph.GraphTokens.publisher` returns it); random when None.
        reliable: Zenoh reliability, as the QoS in its token says (rmw_zenoh maps RELIABLE and
            BEST_EFFORT to Zenoh's, and congestion control DROP for KEEP_LAST).
    """

    def __init__(
        self,
        session: zenoh.Session,
        link: LinkConfig,
        topic: str,
        msgtype: str,
        gid: bytes | None = None,
        reliable: bool = True,
    ) -> None:
        self.key = topic_key(link, topic, msgtype)
        reliability = zenoh.Reliability.RELIABLE if reliable else zenoh.Reliability.BEST_EFFORT
        self._publisher = session.declare_publisher(self.key, reliability=reliability)
        self._attachments = AttachmentSource(gid) if link.mode == "rmw_zenoh" else None

    @property
    def matched(self) -> bool:
        """Whether a subscriber somewhere matches this key (a robot would receive what is put now)."""
        return bool(self._publisher.matching_status.matching)

    @property
    def gid(self) -> bytes | None:
        """The publisher GID under rmw_zenoh, else None."""
        return None if self._attachments is None else self._attachments.gid

    def put(self, payload: bytes, timestamp_ns: int) -> None:
        """Publish ``payload``; ``timestamp_ns`` (wall clock) goes in the rmw_zenoh attachment."""
        if self._attachments is None:
            self._publisher.put(payload)
        else:
            self._publisher.put(payload, attachment=self._attachments.next(timestamp_ns))

    def undeclare(self) -> None:
        self._publisher.undeclare()


def sample_payload(sample: zenoh.Sample, link: LinkConfig) -> bytes:
    """The CDR bytes of a received ``sample``; under rmw_zenoh only with a valid attachment.

    Raises:
        ValueError: rmw_zenoh mode and the attachment is missing or malformed (rmw_zenoh drops it).
    """
    if link.mode == "rmw_zenoh":
        Attachment.decode(None if sample.attachment is None else sample.attachment.to_bytes())
    return sample.payload.to_bytes()
