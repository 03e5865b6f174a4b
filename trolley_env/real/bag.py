"""rosbag2 bags (MCAP storage) of the link's topics: the project's message types, a writer, the emulator's recorder.

Every bag (``--record DIR`` on ``baselines.evaluate``, ``agents.evaluate`` and the emulator) is written by
:class:`BagWriter`: a directory ``DIR`` with rosbag2's ``metadata.yaml`` and one ``DIR.mcap`` (rosbags'
writer, MCAP storage), CDR from the type store of the link's distribution (:func:`bag_typestore`), every
message definition embedded (the project's :data:`MESSAGES` too), so ``ros2 bag``, Foxglove and the
``mcap`` and ``rosbags`` readers open it without a ROS install; complete even when it got no message.
It is rosbag2 version 8 for Humble and Iron links (the newest their ``ros2 bag`` reads) and 9 (what rosbag2
writes there) for Jazzy and later; ``metadata.yaml`` and the MCAP's ``rosbag2`` record name the link's
``ros_distro``, each topic's ``offered_qos_profiles`` is what its publisher offers (:func:`offered_qos`), and
each MCAP channel carries its type's ``topic_type_hash`` (RIHS01) as rosbag2 writes it since Iron.

Topics (the link's ``namespace`` in front): ``/robot{0,1}/cmd_vel`` (``link.cmd_vel_type``, chassis frame),
``/vrpn_mocap/robot{0,1}/pose`` (``PoseStamped``, ``world``) with the link's own bytes, and the project's
``/trolley_env/{path,goal,queue,shield,events}`` (``Path``, ``PoseStamped``, ``PoseArray``, :data:`MESSAGES`).
Which a bag has and how it is stamped: :class:`LinkRecorder` (the emulator's side),
:mod:`trolley_env.evaluation.recording` (an evaluation run), docs/recording.md.
:func:`~trolley_env.real.bag_shift.shift_bag` moves a bag's times and topics, to lay two runs over each
other in one viewer.
"""

from __future__ import annotations

import contextlib
import functools
import math
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from rosbags.typesys import get_types_from_msg
from rosbags.typesys.store import Typestore

from trolley_env.backends.base import BackendError
from trolley_env.backends.queue_dynamics import JOINT_HINGE0
from trolley_env.config import ConfigError
from trolley_env.files import cannot_write_in
from trolley_env.real import wire
from trolley_env.real import qos as token_qos
from trolley_env.real.bag_storage import DistroWriter
from trolley_env.real.config import POSE_TYPE, LinkConfig

FloatArray = NDArray[np.float64]

EPISODE_EVENT = "trolley_env_msgs/msg/EpisodeEvent"
SHIELD_REPORT = "trolley_env_msgs/msg/ShieldReport"
PATH_TYPE = "nav_msgs/msg/Path"
GOAL_TYPE = POSE_TYPE
QUEUE_TYPE = "geometry_msgs/msg/PoseArray"
#: the project's topics beside the link's (without namespace or leading slash)
PATH_TOPIC, GOAL_TOPIC, QUEUE_TOPIC = "trolley_env/path", "trolley_env/goal", "trolley_env/queue"
#: where only the robots are measured (``TrolleyQueueReal-v0``): the queue as their poses place it
QUEUE_ESTIMATE_TOPIC = "trolley_env/queue_estimated"
SHIELD_TOPIC, EVENTS_TOPIC = "trolley_env/shield", "trolley_env/events"
#: ``metadata.yaml`` ``custom_data`` key naming the bag's clock: ``sim_time`` or ``wall_clock``
CLOCK_KEY = "trolley_env.clock"
#: ``EpisodeEvent.kind``: the constants of its definition
EVENT_START, EVENT_TERMINATION, EVENT_ABORTED, EVENT_FAILED = 0, 1, 2, 3
#: the frame of every pose: the motion capture's (``vrpn_mocap`` publishes in ``world``)
WORLD_FRAME = "world"

#: The project's message definitions (ROS 2 ``.msg`` syntax), registered with the bag's type store.
MESSAGES = {
    EPISODE_EVENT: """\
# An episode's start or end (episodes of one run are separated by these), or a run that failed outside one.
uint8 START=0
uint8 TERMINATION=1
uint8 ABORTED=2
uint8 FAILED=3
std_msgs/Header header       # stamp: the event's time on the bag's clock
uint8 kind                   # START, TERMINATION, ABORTED (an exception ended the episode) or FAILED (making
                             # the env or a reset raised: no episode began; then seed -1, scenario "", zeros)
uint32 episode               # index of the episode in the run, from 0 (FAILED: of the one that did not begin)
int64 seed                   # the reset seed
string scenario              # the scenario's name
uint16 trolleys              # queue length
float64 l_ref                # reference distance of the robots (m)
float64 goal_radius          # m
string reason                # TERMINATION: info["termination"] or time_limit; ABORTED, FAILED: the BackendError's
                             # reason (link_lost, no_pose, type_hash_mismatch, ...) or the exception's type; "" at START
bool success                 # the goal was reached
uint32 steps                 # control steps so far
float64 episode_time         # the env's own time since reset (s)
string detail                # the backend's fault message, or "<exception type>: <message>"
""",
    SHIELD_REPORT: """\
# What the safety filter did to one control step's command; commands [v0, w0, v1, w1] in the travel
# frame (m/s, rad/s).
std_msgs/Header header       # stamp: when the command was issued (the measurement it answered)
uint32 episode               # index of the episode in the run, from 0
uint32 step                  # control step in the episode, from 0
string source                # "shield" (a SafetyShield in the env stack) or "policy" (the policy's own filter)
bool intervened              # the filter changed the command
float64[4] u_nominal         # the policy's command before the filter
float64[4] u_safe            # the command after the filter
float64 correction           # norm of (u_safe - u_nominal) over the limits (normalised units)
bool clf_active              # the DT-CLF stage changed the command
bool[2] cbf_active           # CBF row i (robot i's constraint) binds
bool feasible                # both stages could meet their constraints
string[] infeasible          # why not: clf, cbf, cbf_split, cbf_constraint
""",
}

#: distributions whose bags are version 8: their rosbag2 writes 5 and 7 (rosbags cannot) and reads 8 (a string
#: ``offered_qos_profiles``), not 9; Jazzy and later write and read 9
_VERSION_8 = ("humble", "iron")
#: s between the emulator's bag checkpoints: a killed emulator loses at most this much of its recording
CHECKPOINT_S = 1.0
#: the plan's live publishers (:mod:`trolley_env.real.live`): reliable, volatile, the last plan only
PLAN_QOS = token_qos.Qos(token_qos.RELIABLE, token_qos.VOLATILE, token_qos.KEEP_LAST, 1)
#: the project's other topics (queue, shield, events; the estimated queue's live publisher): rclcpp's default ``QoS(10)``
DEFAULT_QOS = token_qos.Qos(token_qos.RELIABLE, token_qos.VOLATILE, token_qos.KEEP_LAST, 10)
#: ``RMW_DURATION_INFINITE`` (s, ns): the deadline, lifespan and liveliness lease of every profile here
_INFINITE = QosTime(9223372036, 854775807)


@functools.cache
def bag_typestore(ros_distro: str) -> Typestore:
    """The link's type store of ``ros_distro`` (:func:`~trolley_env.real.wire.typestore`) with :data:`MESSAGES`
    registered (they only add types: the link's messages are unchanged)."""
    store = wire.typestore(ros_distro)
    for name, text in MESSAGES.items():
        if name not in store.types:
            store.register(get_types_from_msg(text, name))
    return store


def check_record_dir(path: str | Path, what: str = "--record") -> Path:
    """``path`` as a :class:`~pathlib.Path`, checked as a bag directory to be: absent or empty, and writable.

    Proves it can be written by creating it (and its missing parents) and a probe file, then removes what it
    created, so a run that stops on another bad input before it starts leaves nothing behind;
    :class:`BagWriter` creates the bag there when it opens.

    Raises:
        ConfigError: naming ``what`` (the option or argument that gave ``path``): ``path`` is a file, a
            directory that is not empty, or cannot be created or written.
    """
    out = Path(path)
    if out.exists() and not out.is_dir():
        raise ConfigError(f"{what} {out}: exists and is not a directory")
    if out.is_dir() and any(out.iterdir()):
        raise ConfigError(f"{what} {out}: exists and is not empty (a bag is never overwritten)")
    made = [d for d in (out, *out.parents) if not d.exists()]  # deepest first
    try:
        out.mkdir(parents=True, exist_ok=True)
        why = cannot_write_in(out)
    except OSError as err:
        why = str(err.strerror or err)
    finally:
        for folder in made:
            with contextlib.suppress(OSError):
                folder.rmdir()
    if why is not None:
        raise ConfigError(f"{what} {out}: cannot write: {why}")
    return out


def clear_for_rosbags(path: Path) -> None:
    """Remove the checked, empty bag folder ``path`` if it is there: rosbags' writer creates it itself."""
    if path.exists():
        path.rmdir()


def offered_qos(link: LinkConfig, topic: str) -> token_qos.Qos:
    """The QoS the publisher of ``topic`` (a bag's full name) offers on ``link``: the env's ``cmd_vel``
    publishers (:data:`~trolley_env.real.qos.CMD_VEL_PUBLISHER`), ``vrpn_mocap``'s ``SensorDataQoS``
    (:data:`~trolley_env.real.qos.SENSOR_DATA`), the plan's (:data:`PLAN_QOS`), else :data:`DEFAULT_QOS`."""
    offers = {full_topic(link, t): token_qos.CMD_VEL_PUBLISHER for t in link.cmd_vel_topics}
    offers.update({full_topic(link, t): token_qos.SENSOR_DATA for t in link.pose_topics})
    offers.update({full_topic(link, t): PLAN_QOS for t in (PATH_TOPIC, GOAL_TOPIC)})
    return offers.get(topic, DEFAULT_QOS)


def rosbags_qos(qos: token_qos.Qos) -> Qos:
    """``qos`` as rosbags writes it into ``offered_qos_profiles`` (the same rmw enum values; deadline, lifespan
    and lease infinite, liveliness automatic: what rmw_zenoh gives a profile that does not set them)."""
    return Qos(
        QosHistory(qos.history), qos.depth, QosReliability(qos.reliability), QosDurability(qos.durability),
        _INFINITE, _INFINITE, QosLiveliness.AUTOMATIC, _INFINITE, False,
    )


class BagWriter:
    """One rosbag2 bag (MCAP) written message by message, thread-safe; a topic's connection is added on its
    first message, with the QoS its publisher offers (:func:`offered_qos`). The bag is opened at the first
    message or at :meth:`close`, so a run that writes nothing still leaves a readable, empty bag.

    Args:
        path: the bag directory (:func:`check_record_dir`).
        link: the link (its ROS distribution: type store, bag version, ``ros_distro``; its topics' QoS).
        custom_data: strings for ``metadata.yaml``'s ``custom_data`` (e.g. which clock stamps the bag).

    Raises:
        ConfigError: ``path`` is not a usable bag directory.
    """

    def __init__(self, path: str | Path, link: LinkConfig, custom_data: dict[str, str] | None = None) -> None:
        self.path = check_record_dir(path)
        self.link = link
        self.custom_data = dict(custom_data or {})
        self.store = bag_typestore(link.ros_distro)
        self.version = 8 if link.ros_distro in _VERSION_8 else 9  #: rosbag2's bag format version
        self._writer: DistroWriter | None = None
        self._connections: dict[str, Any] = {}
        self._lock = threading.Lock()
        self._closed = False
        self.counts: dict[str, int] = {}  #: messages written per topic

    def write(self, topic: str, msgtype: str, message: Any, stamp_ns: int | None = None) -> None:
        """Serialize ``message`` (a type-store object of ``msgtype``) and write it at ``stamp_ns`` (ns; None: now)."""
        self.write_cdr(topic, msgtype, bytes(self.store.serialize_cdr(message, msgtype)), stamp_ns)

    def write_cdr(self, topic: str, msgtype: str, cdr: bytes, stamp_ns: int | None = None) -> None:
        """Write CDR bytes of ``msgtype`` on ``topic`` (a full name, ``/...``) at log time ``stamp_ns`` (ns;
        None: the wall clock now, read under the lock so the file stays in time order)."""
        with self._lock:
            if self._closed:
                return
            writer = self._open()
            connection = self._connections.get(topic)
            if connection is None:
                offered = [rosbags_qos(offered_qos(self.link, topic))]
                connection = writer.add_connection(topic, msgtype, typestore=self.store, offered_qos_profiles=offered)
                self._connections[topic] = connection
            when = time.time_ns() if stamp_ns is None else int(stamp_ns)
            writer.write(connection, max(0, when), cdr)
            self.counts[topic] = self.counts.get(topic, 0) + 1

    def checkpoint(self) -> None:
        """Everything written so far into the file and synced (:meth:`DistroWriter.checkpoint`): a process killed
        after it leaves those messages for :func:`~trolley_env.real.bag_recover.recover_bag`. Nothing once closed."""
        with self._lock:
            if not self._closed:
                self._open().checkpoint()

    def _open(self) -> DistroWriter:
        if self._writer is None:
            clear_for_rosbags(self.path)
            writer = DistroWriter(self.path, self.version, self.link.ros_distro)
            for key, value in self.custom_data.items():
                writer.set_custom_data(key, value)
            writer.open()
            self._writer = writer
        return self._writer

    def close(self) -> None:
        """Write the MCAP summary and ``metadata.yaml``, of an empty bag too (idempotent; later messages are
        ignored)."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            writer, self._writer = self._open(), None
            writer.close()


# ---------------------------------------------------------------------------- messages
def full_topic(link: LinkConfig, name: str) -> str:
    """The bag's name of topic ``name``: the link's namespace in front, a leading slash."""
    return "/" + link.topic(name)


def header(store: Typestore, stamp_ns: int, frame_id: str = "") -> Any:
    """A ``std_msgs/msg/Header`` (:func:`~trolley_env.real.wire.header`; a bag's times are never negative)."""
    return wire.header(store, max(0, int(stamp_ns)), frame_id)


def planar_pose(store: Typestore, x: float, y: float, yaw: float) -> Any:
    """A ``geometry_msgs/msg/Pose`` at ``x, y`` (m), ``z = 0``, turned ``yaw`` (rad) about z."""
    t = store.types
    return t["geometry_msgs/msg/Pose"](
        position=t["geometry_msgs/msg/Point"](x=float(x), y=float(y), z=0.0),
        orientation=t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=math.sin(0.5 * yaw), w=math.cos(0.5 * yaw)),
    )


def pose_stamped(store: Typestore, pose: Sequence[float], stamp_ns: int) -> Any:
    """A ``PoseStamped`` of the planar ``pose = (x m, y m, yaw rad)`` in the world frame."""
    return store.types[POSE_TYPE](header=header(store, stamp_ns, WORLD_FRAME), pose=planar_pose(store, *pose[:3]))


def path_message(store: Typestore, poses: FloatArray, stamp_ns: int) -> Any:
    """A ``nav_msgs/msg/Path`` of ``poses`` ``(K, 3)`` (m, m, rad), every pose stamped ``stamp_ns``, world frame."""
    stamped = [pose_stamped(store, p, stamp_ns) for p in np.asarray(poses, dtype=float)]
    return store.types[PATH_TYPE](header=header(store, stamp_ns, WORLD_FRAME), poses=stamped)


def pose_array(store: Typestore, poses: FloatArray, stamp_ns: int) -> Any:
    """A ``geometry_msgs/msg/PoseArray`` of ``poses`` ``(N, 3)`` (m, m, rad), world frame."""
    items = [planar_pose(store, *p) for p in np.asarray(poses, dtype=float)]
    return store.types[QUEUE_TYPE](header=header(store, stamp_ns, WORLD_FRAME), poses=items)


def trolley_poses(backend: Any, trolleys: int) -> FloatArray | None:
    """Each trolley's centre and heading ``(N, 3)`` (m, m, rad; heading follower to leader), trolley 1 the
    leader's, read from a PyBullet backend (:mod:`trolley_env.backends.pybullet_scene`: trolley ``k`` is link
    ``JOINT_HINGE0 + k - 1``, its inertial frame at the trolley's centre); None for a backend without a
    PyBullet world (the real robots: only the robots' poses are known there) or before its first reset."""
    try:
        client, body = backend.client, backend.body
    except (AttributeError, BackendError):
        return None
    if body < 0:
        return None
    states = client.getLinkStates(body, list(range(JOINT_HINGE0, JOINT_HINGE0 + int(trolleys))))
    poses = np.empty((len(states), 3))
    for k, state in enumerate(states):
        (x, y, _), (qx, qy, qz, qw) = state[0], state[1]
        poses[k] = (x, y, math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz)))
    return poses


# ---------------------------------------------------------------------------- the emulator's side
class LinkRecorder:
    """The robots' side of the link as a bag (the emulator's ``--record DIR``): every ``cmd_vel`` sample a
    robot accepted and every mocap pose that went out, as their CDR bytes, and the queue's trolley poses at
    each mocap tick; log times are the wall clock (ns) when a sample arrived or went out.

    Raises:
        ConfigError: ``path`` is not a usable bag directory.
    """

    def __init__(self, path: str | Path, link: LinkConfig) -> None:
        self.link = link
        self.bag = BagWriter(path, link, {CLOCK_KEY: "wall_clock", "trolley_env.side": "robots"})
        self._cmd_topics = [full_topic(link, t) for t in link.cmd_vel_topics]
        self._pose_topics = [full_topic(link, t) for t in link.pose_topics]
        self._queue_topic = full_topic(link, QUEUE_TOPIC)
        self._checkpointed = time.monotonic()

    def cmd_vel(self, robot: int, payload: bytes) -> None:
        """A ``cmd_vel`` sample ``robot`` accepted (CDR of ``link.cmd_vel_type``)."""
        self.bag.write_cdr(self._cmd_topics[robot], self.link.cmd_vel_type, payload)

    def pose(self, robot: int, payload: bytes) -> None:
        """A mocap pose of ``robot`` that went out (CDR ``PoseStamped``); at most :data:`CHECKPOINT_S` after
        the last, what the bag holds goes into the file (:meth:`BagWriter.checkpoint`)."""
        self.bag.write_cdr(self._pose_topics[robot], POSE_TYPE, payload)
        if time.monotonic() - self._checkpointed >= CHECKPOINT_S:
            self.bag.checkpoint()
            self._checkpointed = time.monotonic()

    def queue(self, poses: FloatArray | None, stamp_ns: int) -> None:
        """The trolleys' poses ``(N, 3)`` (m, m, rad) at ``stamp_ns`` (the mocap's stamp, ns); None: nothing."""
        if poses is not None:
            self.bag.write(self._queue_topic, QUEUE_TYPE, pose_array(self.bag.store, poses, stamp_ns))

    def close(self) -> None:
        """Finish the bag (idempotent)."""
        self.bag.close()


__all__ = [
    "EPISODE_EVENT", "EVENT_ABORTED", "EVENT_FAILED", "EVENT_START", "EVENT_TERMINATION", "MESSAGES", "SHIELD_REPORT",
    "BagWriter", "LinkRecorder", "bag_typestore", "check_record_dir", "offered_qos", "trolley_poses",
]
