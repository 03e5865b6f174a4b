"""Reading a recorded rosbag2 bag back with both ``rosbags`` and ``mcap``, and checking what an episode left in it:
the topics, their types and offered QoS, the message counts, the stamps and the events."""

from __future__ import annotations

import itertools
import math
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rosbags.highlevel import AnyReader

from trolley_env.real.bag import EVENT_START, EVENT_TERMINATION

CMD, POSE = "geometry_msgs/msg/TwistStamped", "geometry_msgs/msg/PoseStamped"
ROBOT_TOPICS = {"/robot0/cmd_vel": CMD, "/robot1/cmd_vel": CMD, "/vrpn_mocap/robot0/pose": POSE,
                "/vrpn_mocap/robot1/pose": POSE}
EPISODE_TOPICS = {**ROBOT_TOPICS, "/trolley_env/path": "nav_msgs/msg/Path", "/trolley_env/goal": POSE,
                  "/trolley_env/shield": "trolley_env_msgs/msg/ShieldReport",
                  "/trolley_env/events": "trolley_env_msgs/msg/EpisodeEvent"}
QUEUE = {"/trolley_env/queue": "geometry_msgs/msg/PoseArray"}
QUEUE_ESTIMATED = {"/trolley_env/queue_estimated": "geometry_msgs/msg/PoseArray"}  # the real robots'
INFINITE = {"sec": 9223372036, "nsec": 854775807}  # RMW_DURATION_INFINITE (rmw/types.h)
#: each topic's offered QoS: (reliability, durability, history, depth), rmw's enum names (version 9) and values
#: (8): the env's cmd_vel publishers (qos.CMD_VEL_PUBLISHER), vrpn_mocap's SensorDataQoS (depth 5, best
#: effort), the live plan's publishers (bag.PLAN_QOS), rclcpp's QoS(10) for topics nobody publishes
QOS = {"cmd_vel": ("reliable", "volatile", "keep_last", 1), "pose": ("best_effort", "volatile", "keep_last", 5),
       "path": ("reliable", "volatile", "keep_last", 1), "goal": ("reliable", "volatile", "keep_last", 1),
       "events": ("reliable", "volatile", "keep_last", 10), "shield": ("reliable", "volatile", "keep_last", 10)}
ENUMS = {"reliable": 1, "best_effort": 2, "volatile": 2, "keep_last": 1}


@dataclass(frozen=True)
class Message:
    """One message as a reader gives it: topic, type, log time (ns), the decoded message and its CDR."""

    topic: str
    msgtype: str
    log_ns: int
    data: Any
    raw: bytes


def read_rosbags(bag: Path) -> list[Message]:
    """The bag's messages in log-time order, decoded by rosbags from the definitions stored in the bag."""
    with AnyReader([bag]) as reader:
        return [Message(c.topic, c.msgtype, t, reader.deserialize(raw, c.msgtype), bytes(raw))
                for c, t, raw in reader.messages()]


def read_mcap(bag: Path) -> list[Message]:
    """The MCAP file's messages in log-time order, decoded by mcap_ros2 from the schemas in the file; each
    channel's metadata as rosbag2's MCAP plugin writes it (``offered_qos_profiles``; ``topic_type_hash``, the
    ``type_description_hash`` of metadata.yaml, but on Humble, whose rosbag2 has no type hashes)."""
    (path,) = bag.glob("*.mcap")
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    hashes = {t["topic_metadata"]["name"]: t["topic_metadata"]["type_description_hash"]
              for t in meta["topics_with_message_count"]}
    with path.open("rb") as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        for channel in reader.get_summary().channels.values():
            keys = ["offered_qos_profiles"] + (["topic_type_hash"] if meta["ros_distro"] != "humble" else [])
            assert sorted(channel.metadata) == keys, channel.metadata
            assert channel.metadata.get("topic_type_hash", hashes[channel.topic]) == hashes[channel.topic]
            assert hashes[channel.topic].startswith("RIHS01_"), hashes
        out = []
        for schema, channel, message, decoded in reader.iter_decoded_messages():
            assert schema.encoding == "ros2msg" and channel.message_encoding == "cdr"
            out.append(Message(channel.topic, schema.name, message.log_time, decoded, bytes(message.data)))
        (record,) = reader.iter_metadata()  # rosbag2's record, naming the distribution as metadata.yaml does
        inner = yaml.safe_load(record.metadata["serialized_metadata"])
        assert record.name == "rosbag2" and inner["ros_distro"] == meta["ros_distro"] != "rosbags"
        return out


def read_bag(bag: Path, version: int = 9, distro: str = "jazzy") -> tuple[list[Message], list[Message]]:
    """Both readers' view of ``bag``: a rosbag2 directory (metadata.yaml naming one .mcap), the same messages;
    the version, the distribution and each topic's offered QoS as rosbag2 writes them for that version."""
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert (meta["storage_identifier"], meta["version"], meta["ros_distro"]) == ("mcap", version, distro)
    assert sorted(p.name for p in bag.iterdir()) == sorted(["metadata.yaml", *meta["relative_file_paths"]])
    assert meta["relative_file_paths"] == [f"{bag.name}.mcap"]
    by_rosbags, by_mcap = read_rosbags(bag), read_mcap(bag)
    assert [(m.topic, m.msgtype, m.log_ns, m.raw) for m in by_rosbags] == [
        (m.topic, m.msgtype, m.log_ns, m.raw) for m in by_mcap
    ]
    counts = {t["topic_metadata"]["name"]: t["message_count"] for t in meta["topics_with_message_count"]}
    assert counts == dict(Counter(m.topic for m in by_rosbags))
    for entry in meta["topics_with_message_count"]:
        check_qos(entry["topic_metadata"], version)
    return by_rosbags, by_mcap


def check_qos(topic: dict[str, Any], version: int) -> None:
    """``offered_qos_profiles``: version 9 a list with rmw's names, version 8 a YAML string with its values."""
    name = topic["name"].rsplit("/", 1)[-1]
    profiles = topic["offered_qos_profiles"]
    (offered,) = profiles if version == 9 else yaml.safe_load(profiles)
    reliability, durability, history, depth = QOS.get(name, QOS["events"])
    if version == 8:
        reliability, durability, history = ENUMS[reliability], ENUMS[durability], ENUMS[history]
    assert offered == {"reliability": reliability, "durability": durability, "history": history, "depth": depth,
                       "deadline": INFINITE, "lifespan": INFINITE, "liveliness": "automatic" if version == 9 else 1,
                       "liveliness_lease_duration": INFINITE, "avoid_ros_namespace_conventions": False}, name


def stamp_ns(message: Any) -> int:
    return int(message.header.stamp.sec) * 1_000_000_000 + int(message.header.stamp.nanosec)


def yaw(q: Any) -> float:
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def events_of(messages: list[Message]) -> list[Message]:
    return [m for m in messages if m.topic.endswith("/trolley_env/events")]


def check_episode(messages: list[Message], steps: int, termination: str, queue: bool, source: str,
                  tapped: bool = False) -> tuple[int, int]:
    """One episode's bag, whatever the reader: counts, types, frames, stamps; its (start, end) log times (ns).
    ``tapped``: the link's own traffic (cmd_vel and poses not one per step; some before START, after the end)."""
    topics = {**EPISODE_TOPICS, **(QUEUE if queue else QUEUE_ESTIMATED)}
    assert {m.topic: m.msgtype for m in messages} == topics
    counts = Counter(m.topic for m in messages)
    single = {"/trolley_env/path": 1, "/trolley_env/goal": 1, "/trolley_env/events": 2, "/trolley_env/shield": steps}
    if tapped:
        assert {t: counts[t] for t in single} == single
        assert [counts[t] for t in QUEUE_ESTIMATED] == [steps + 1]  # at reset and after each step
        assert all(counts[t] > steps for t in ROBOT_TOPICS), counts  # the zeros; more poses than steps
    else:
        robots = {t: steps + ("pose" in t) for t in ROBOT_TOPICS}
        assert counts == {**single, **robots, **{t: steps + 1 for t in QUEUE if queue}}
    start, end = events_of(messages)
    assert (start.data.kind, end.data.kind) == (EVENT_START, EVENT_TERMINATION)
    assert (end.data.reason, end.data.steps, end.data.success) == (termination, steps, termination == "goal_reached")
    assert [m.log_ns for m in messages] == sorted(m.log_ns for m in messages)
    ours = [t for t in topics if not tapped or t not in ROBOT_TOPICS]
    assert tapped or (start.log_ns, end.log_ns) == (messages[0].log_ns, messages[-1].log_ns)
    for topic in ours:
        times = [m.log_ns for m in messages if m.topic == topic]
        assert all(a < b for a, b in itertools.pairwise(times)), topic  # strictly increasing per topic
        assert start.log_ns <= times[0] and times[-1] <= end.log_ns, topic
    for m in (m for m in messages if m.topic in ours and hasattr(m.data, "header") and m.msgtype != CMD):
        assert stamp_ns(m.data) == m.log_ns, m.topic  # cmd_vel: the link's bytes, stamp zero
        assert m.data.header.frame_id == ("world" if "shield" not in m.topic and "events" not in m.topic else "")
    reports = [m.data for m in messages if m.topic == "/trolley_env/shield"]
    assert [r.step for r in reports] == list(range(steps)) and {r.source for r in reports} == {source}
    (path,) = (m.data for m in messages if m.topic == "/trolley_env/path")
    assert len(path.poses) >= 2 and path.poses[0].header.frame_id == "world"
    return start.log_ns, end.log_ns


def check_chassis_frames(messages: list[Message]) -> None:
    """Driving forward, the leader's chassis twist is backward (it faces the follower), the follower's forward;
    the leader's mocap yaw is its travel heading + pi."""
    leader = [m.data.twist.linear.x for m in messages if m.topic == "/robot0/cmd_vel"]
    follower = [m.data.twist.linear.x for m in messages if m.topic == "/robot1/cmd_vel"]
    assert max(leader) <= 0.0 < -min(leader) and min(follower) >= 0.0 < max(follower)
    lead, follow = (next(m.data.pose for m in messages if m.topic == f"/vrpn_mocap/robot{i}/pose") for i in (0, 1))
    heading = math.atan2(lead.position.y - follow.position.y, lead.position.x - follow.position.x)
    assert abs(math.remainder(yaw(lead.orientation) - heading - math.pi, 2 * math.pi)) < 0.1
    assert abs(math.remainder(yaw(follow.orientation) - heading, 2 * math.pi)) < 0.1
