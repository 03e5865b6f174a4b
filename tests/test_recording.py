"""``--record DIR``: a simulated run and a run against the emulator as rosbag2 bags (MCAP), read back with
both ``rosbags`` and ``mcap`` (trolley_env/evaluation/recording.py, trolley_env/real/bag.py)."""

from __future__ import annotations

import itertools
import json
import math
import subprocess
import sys
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rosbags.highlevel import AnyReader

import agents.evaluate
import baselines.evaluate
from tests.emulator_process import EmulatorProcess, free_endpoint
from trolley_env.config import EnvConfig
from trolley_env.evaluation import evaluate, make_eval_env, run_episode
from trolley_env.evaluation.recording import BagRecorder
from trolley_env.real import emulator
from trolley_env.real.bag import EVENT_ABORTED, EVENT_START, EVENT_TERMINATION
from trolley_env.real.config import LinkConfig
from trolley_env.wrappers import SafetyShield

REPO = Path(__file__).resolve().parents[1]
PRETRAINED = REPO / "agents" / "pretrained" / "ppo_shielded"
DT_NS = round(EnvConfig().dt * 1e9)
CMD, POSE = "geometry_msgs/msg/TwistStamped", "geometry_msgs/msg/PoseStamped"
ROBOT_TOPICS = {
    "/robot0/cmd_vel": CMD,
    "/robot1/cmd_vel": CMD,
    "/vrpn_mocap/robot0/pose": POSE,
    "/vrpn_mocap/robot1/pose": POSE,
}
EPISODE_TOPICS = {
    **ROBOT_TOPICS,
    "/trolley_env/path": "nav_msgs/msg/Path",
    "/trolley_env/goal": POSE,
    "/trolley_env/shield": "trolley_env_msgs/msg/ShieldReport",
    "/trolley_env/events": "trolley_env_msgs/msg/EpisodeEvent",
}
QUEUE = {"/trolley_env/queue": "geometry_msgs/msg/PoseArray"}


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
        return [
            Message(c.topic, c.msgtype, t, reader.deserialize(raw, c.msgtype), bytes(raw))
            for c, t, raw in reader.messages()
        ]


def read_mcap(bag: Path) -> list[Message]:
    """The MCAP file's messages in log-time order, decoded by mcap_ros2 from the schemas in the file."""
    (path,) = bag.glob("*.mcap")
    with path.open("rb") as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        out = []
        for schema, channel, message, decoded in reader.iter_decoded_messages():
            assert schema.encoding == "ros2msg" and channel.message_encoding == "cdr"
            out.append(Message(channel.topic, schema.name, message.log_time, decoded, bytes(message.data)))
        return out


def read_bag(bag: Path, version: int = 9) -> tuple[list[Message], list[Message]]:
    """Both readers' view of ``bag``: a rosbag2 directory (metadata.yaml naming one .mcap), the same messages."""
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["storage_identifier"] == "mcap" and meta["version"] == version
    assert sorted(p.name for p in bag.iterdir()) == sorted(["metadata.yaml", *meta["relative_file_paths"]])
    assert meta["relative_file_paths"] == [f"{bag.name}.mcap"]
    by_rosbags, by_mcap = read_rosbags(bag), read_mcap(bag)
    assert [(m.topic, m.msgtype, m.log_ns, m.raw) for m in by_rosbags] == [
        (m.topic, m.msgtype, m.log_ns, m.raw) for m in by_mcap
    ]
    counts = {t["topic_metadata"]["name"]: t["message_count"] for t in meta["topics_with_message_count"]}
    assert counts == dict(Counter(m.topic for m in by_rosbags))
    return by_rosbags, by_mcap


def stamp_ns(message: Any) -> int:
    return int(message.header.stamp.sec) * 1_000_000_000 + int(message.header.stamp.nanosec)


def yaw(q: Any) -> float:
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def check_episode(messages: list[Message], steps: int, termination: str, queue: bool, source: str) -> tuple[int, int]:
    """One episode's bag, whatever the reader: counts, types, frames, stamps; its (start, end) log times (ns)."""
    topics = {**EPISODE_TOPICS, **(QUEUE if queue else {})}
    assert {m.topic: m.msgtype for m in messages} == topics
    counts = Counter(m.topic for m in messages)
    per_step = {"/robot0/cmd_vel": steps, "/robot1/cmd_vel": steps, "/trolley_env/shield": steps}
    measured = {t: steps + 1 for t in topics if "pose" in t or "queue" in t}
    single = {"/trolley_env/path": 1, "/trolley_env/goal": 1, "/trolley_env/events": 2}
    assert counts == {**per_step, **measured, **single}
    start, end = (m for m in messages if m.topic == "/trolley_env/events")
    assert (start.data.kind, end.data.kind) == (EVENT_START, EVENT_TERMINATION)
    assert (end.data.reason, end.data.steps, end.data.success) == (termination, steps, termination == "goal_reached")
    assert start.log_ns == messages[0].log_ns and end.log_ns == messages[-1].log_ns
    assert [m.log_ns for m in messages] == sorted(m.log_ns for m in messages)
    for topic in topics:
        times = [m.log_ns for m in messages if m.topic == topic]
        assert all(a < b for a, b in itertools.pairwise(times)), topic  # strictly increasing per topic
        assert start.log_ns <= times[0] and times[-1] <= end.log_ns, topic
    for m in messages:
        if hasattr(m.data, "header") and m.msgtype != CMD:  # cmd_vel: the link's bytes, stamp zero
            assert stamp_ns(m.data) == m.log_ns, m.topic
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
    first = {m.topic: m.data.pose for m in messages if "mocap" in m.topic and m.log_ns == messages[0].log_ns}
    lead, follow = first["/vrpn_mocap/robot0/pose"], first["/vrpn_mocap/robot1/pose"]
    heading = math.atan2(lead.position.y - follow.position.y, lead.position.x - follow.position.x)
    assert abs(math.remainder(yaw(lead.orientation) - heading - math.pi, 2 * math.pi)) < 0.1
    assert abs(math.remainder(yaw(follow.orientation) - heading, 2 * math.pi)) < 0.1


def run_cli(module: str, *args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", module, *args], cwd=REPO, capture_output=True, text=True, timeout=300, check=False
    )


def test_a_simulated_run_is_a_bag_both_readers_open(tmp_path: Path) -> None:
    bag = tmp_path / "sim_bag"
    proc = run_cli("baselines.evaluate", "--scenario", "straight", "--record", str(bag))
    assert proc.returncode == 0, proc.stderr
    result = json.loads(proc.stdout)
    steps = result["steps"]
    for messages in read_bag(bag):
        start, end = check_episode(messages, steps, result["termination"], queue=True, source="policy")
        assert (start, end) == (0, steps * DT_NS)  # the sim time
        check_chassis_frames(messages)
        for m in messages:
            if m.topic == "/trolley_env/queue":  # five trolleys between the robots, heading along the queue
                poses = [m.data.poses[k].position for k in range(5)]
                now = [r for r in messages if "mocap" in r.topic and r.log_ns == m.log_ns]
                robots = {r.topic: r.data.pose.position for r in now}
                xs = [p.x for p in poses]
                assert robots["/vrpn_mocap/robot1/pose"].x < min(xs) and max(xs) < robots["/vrpn_mocap/robot0/pose"].x
                assert xs == sorted(xs, reverse=True)  # trolley 1 is the leader's
    assert (bag / "metadata.yaml").read_text().count("trolley_env.clock: sim_time") == 1


def test_a_run_against_the_emulator_is_recorded_on_both_sides(tmp_path: Path, short_scenario: Path) -> None:
    run_bag, emu_bag = tmp_path / "run", tmp_path / "emu"
    with EmulatorProcess("--scenario", str(short_scenario), "--record", str(emu_bag)) as emu:
        link = tmp_path / "link.yaml"
        # generous waits: a loaded CI machine can starve the emulator's real-time loop for a while
        link.write_text(f"endpoint: {emu.endpoint}\npose_wait_s: 10.0\nstale_timeout_periods: 10.0\n")
        proc = run_cli(
            "baselines.evaluate", "--scenario", str(short_scenario), "--env", "TrolleyQueueReal-v0", "--link", str(link),
            "--record", str(run_bag),
        )
        assert proc.returncode == 0, proc.stderr
        assert emu.terminate() == 0, emu.lines
    result = json.loads(proc.stdout)
    steps = result["steps"]
    accepted = next(line for line in emu.lines if line.startswith("emulator stopped"))
    for messages in read_bag(run_bag):  # the env's side: what it sent and measured, on the wall clock
        start, end = check_episode(messages, steps, result["termination"], queue=False, source="policy")
        assert (steps - 1) * EnvConfig().dt <= (end - start) / 1e9 < steps * EnvConfig().dt + 5.0  # each step a period
        check_chassis_frames(messages)
    for messages in read_bag(emu_bag):  # the robots' side: every twist accepted, every pose sent, the queue
        counts = Counter(m.topic for m in messages)
        assert {m.topic: m.msgtype for m in messages} == {**ROBOT_TOPICS, **QUEUE}
        assert f"accepted [{counts['/robot0/cmd_vel']}, {counts['/robot1/cmd_vel']}]" in accepted
        assert counts["/robot0/cmd_vel"] >= steps and counts["/vrpn_mocap/robot0/pose"] > steps
        for topic in counts:
            times = [m.log_ns for m in messages if m.topic == topic]
            assert times == sorted(times), topic
    sent, received = read_rosbags(run_bag), read_rosbags(emu_bag)
    for topic in ("/robot0/cmd_vel", "/robot1/cmd_vel"):  # each command of the episode, byte for byte, in order
        got = iter([(m.raw, m.log_ns) for m in received if m.topic == topic])
        for m in (m for m in sent if m.topic == topic):
            when = next(t for r, t in got if r == m.raw)
            assert m.log_ns <= when <= end + 1_000_000_000  # after the measurement it answered


class Forward:
    """A policy driving straight ahead inside a SafetyShield; ``fail_at``: act() raises at that step."""

    def __init__(self, fail_at: int | None = None) -> None:
        self.fail_at, self.steps = fail_at, 0

    def wrap_env(self, env: Any) -> Any:
        return SafetyShield(env)

    def reset(self, info: Any, env: Any) -> None:
        self.steps = 0

    def act(self, obs: Any, info: Any) -> np.ndarray:
        self.steps += 1
        if self.steps == self.fail_at:
            raise RuntimeError("the policy broke")
        return np.array([0.6, 0.0, 0.6, 0.0], np.float32)


def test_episodes_follow_each_other_in_one_bag_and_the_shield_reports_every_step(tmp_path: Path, short_scenario: Path) -> None:
    logs = evaluate(Forward(), [str(short_scenario)], EnvConfig(), episodes=2, record=tmp_path / "bag", progress=False)
    for messages in read_bag(tmp_path / "bag"):
        events = [m for m in messages if m.topic == "/trolley_env/events"]
        assert [(e.data.kind, e.data.episode) for e in events] == [(EVENT_START, 0), (EVENT_TERMINATION, 0),
                                                                    (EVENT_START, 1), (EVENT_TERMINATION, 1)]
        assert events[2].log_ns == events[1].log_ns + 1_000_000_000  # the next episode 1 s after the last
        cut = messages.index(events[2])
        for log, episode in zip(logs, (messages[:cut], messages[cut:])):
            check_episode(episode, log.steps, log.termination, queue=True, source="shield")
            reports = [m.data for m in episode if m.topic == "/trolley_env/shield"]
            np.testing.assert_allclose([r.u_safe for r in reports], log.commands, atol=1e-9)


def test_an_exception_inside_an_episode_ends_it_with_an_aborted_event(tmp_path: Path, short_scenario: Path) -> None:
    with pytest.raises(RuntimeError, match="the policy broke"):
        evaluate(Forward(fail_at=4), [str(short_scenario)], EnvConfig(), record=tmp_path / "bag", progress=False)
    for messages in read_bag(tmp_path / "bag"):
        events = [m.data for m in messages if m.topic == "/trolley_env/events"]
        assert [e.kind for e in events] == [EVENT_START, EVENT_ABORTED]
        assert events[1].steps == 3 and "RuntimeError: the policy broke" in events[1].detail
        assert Counter(m.topic for m in messages)["/robot0/cmd_vel"] == 3


def test_agents_evaluate_records_the_shielded_ppo_policy(
    tmp_path: Path, short_scenario: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bag = tmp_path / "ppo"
    assert agents.evaluate.main(["--model", str(PRETRAINED), "--scenario", str(short_scenario), "--record", str(bag)]) == 0
    result = json.loads(capsys.readouterr().out)
    for messages in read_bag(bag):
        check_episode(messages, result["steps"], result["termination"], queue=True, source="shield")


def test_the_links_namespace_and_distribution_shape_the_bag(tmp_path: Path, short_scenario: Path) -> None:
    link = LinkConfig(namespace="lab1", ros_distro="humble")
    recorder = BagRecorder(tmp_path / "bag", link)
    policy = Forward()
    env = make_eval_env(policy, [str(short_scenario)], EnvConfig())
    try:
        log = run_episode(env, policy, 0, recorder=recorder)
    finally:
        env.close()
        recorder.close()
    for messages in read_bag(tmp_path / "bag", version=8):
        assert {m.topic for m in messages} == {"/lab1" + t for t in {**EPISODE_TOPICS, **QUEUE}}
        assert Counter(m.topic for m in messages)["/lab1/robot1/cmd_vel"] == log.steps


def bad_dirs(tmp_path: Path) -> list[tuple[Path, str]]:
    """A --record DIR that exists and is not empty, and one that cannot be created (under a file)."""
    full = tmp_path / "full"
    full.mkdir()
    (full / "old.txt").write_text("keep me")
    blocker = tmp_path / "file"
    blocker.write_text("")
    return [(full, "exists and is not empty"), (blocker / "bag", "cannot write")]


def test_bad_record_dirs_exit_2_before_anything_runs(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    def must_not_run(*args: Any, **kwargs: Any) -> Any:
        raise AssertionError("ran with a bad --record")

    monkeypatch.setattr(baselines.evaluate, "evaluate", must_not_run)
    monkeypatch.setattr(agents.evaluate, "load_policy", must_not_run)
    monkeypatch.setattr(emulator, "Emulator", must_not_run)
    for target, message in bad_dirs(tmp_path):
        runs = [
            baselines.evaluate.main(["--scenario", "straight", "--record", str(target)]),
            agents.evaluate.main(["--model", str(PRETRAINED), "--record", str(target)]),
            emulator.main(["--endpoint", free_endpoint(), "--record", str(target)]),
        ]
        assert runs == [2, 2, 2]
        err = capsys.readouterr().err
        assert err.count(f"error: --record {target}: {message}") == 3, err
    assert (tmp_path / "full" / "old.txt").read_text() == "keep me"
    empty = tmp_path / "empty"  # an empty directory is fine: the bag goes there
    empty.mkdir()
    assert baselines.evaluate.check_record_dir(empty) == empty
