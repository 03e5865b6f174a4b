"""``--record DIR``: simulated runs, runs against the emulator and the fake robots, and failed runs as rosbag2
bags (MCAP), read back with both ``rosbags`` and ``mcap`` (trolley_env/evaluation/recording.py,
trolley_env/real/bag.py, the recording tap of trolley_env/real/backend.py). The readers and the checks of an
episode's messages are in ``tests/bag_helpers.py``."""

from __future__ import annotations

import dataclasses
import itertools
import json
import statistics
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import agents.evaluate
import baselines.evaluate
import baselines.policy
from tests.bag_helpers import (
    CMD,
    EPISODE_TOPICS,
    QUEUE,
    ROBOT_TOPICS,
    Message,
    check_chassis_frames,
    check_episode,
    events_of,
    read_bag,
    read_rosbags,
    stamp_ns,
)
from tests.emulator_process import EmulatorProcess, free_endpoint
from tests.real_helpers import FakeRobots, link_for, subscribe_in_graph, twists_of, wait_for
from trolley_env.backends.base import BackendError
from trolley_env.config import EnvConfig, load_config
from trolley_env.evaluation import evaluate, make_eval_env, run_episode
from trolley_env.evaluation.outputs import check_record_dir
from trolley_env.evaluation.recording import BagRecorder
from trolley_env.real import emulator
from trolley_env.real.bag import EVENT_ABORTED, EVENT_FAILED, EVENT_START, EVENT_TERMINATION, BagWriter
from trolley_env.real.bag_shift import shift_bag
from trolley_env.real.config import LinkConfig
from trolley_env.wrappers import SafetyShield

REPO = Path(__file__).resolve().parents[1]
PRETRAINED = REPO / "agents" / "pretrained" / "ppo_shielded"
REAL = "TrolleyQueueReal-v0"
DT_NS = round(EnvConfig().dt * 1e9)


def run_cli(module: str, *args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", module, *args], cwd=REPO, capture_output=True, text=True, timeout=300, check=False
    )


def test_a_simulated_run_is_a_bag_both_readers_open(tmp_path: Path) -> None:
    bag, before = tmp_path / "sim_bag", time.time_ns()
    proc = run_cli("baselines.evaluate", "--scenario", "straight", "--record", str(bag))
    assert proc.returncode == 0, proc.stderr
    result, after = json.loads(proc.stdout), time.time_ns()
    steps = result["steps"]
    for messages in read_bag(bag):
        start, end = check_episode(messages, steps, result["termination"], queue=True, source="policy")
        assert before < start < after and end - start == steps * DT_NS  # the reset's wall clock + the sim time
        check_chassis_frames(messages)
        for m in messages:
            if m.topic == "/trolley_env/queue":  # five trolleys between the robots, heading along the queue
                xs = [m.data.poses[k].position.x for k in range(5)]
                robots = {r.topic: r.data.pose.position for r in messages if "mocap" in r.topic and r.log_ns == m.log_ns}
                assert robots["/vrpn_mocap/robot1/pose"].x < min(xs) and max(xs) < robots["/vrpn_mocap/robot0/pose"].x
                assert xs == sorted(xs, reverse=True)  # trolley 1 is the leader's
    assert (bag / "metadata.yaml").read_text().count("trolley_env.clock: sim_time") == 1


def mocap_period_ns(messages: list[Message], topic: str) -> float:
    """The median interval (ns) of the header stamps on ``topic``, which must increase strictly."""
    stamps = [stamp_ns(m.data) for m in messages if m.topic == topic]
    assert all(a < b for a, b in itertools.pairwise(stamps)), topic
    return statistics.median(b - a for a, b in itertools.pairwise(stamps))


@pytest.mark.parametrize("mode", ["bridge", "rmw_zenoh"])
def test_a_run_against_the_emulator_is_recorded_on_both_sides(tmp_path: Path, short_scenario: Path, mode: str) -> None:
    run_bag, emu_bag = tmp_path / "run", tmp_path / "emu"
    with EmulatorProcess("--scenario", str(short_scenario), "--mode", mode, "--record", str(emu_bag)) as emu:
        link = tmp_path / "link.yaml"
        # generous waits: a loaded CI machine can starve the emulator's real-time loop for a while
        link.write_text(f"endpoint: {emu.endpoint}\nmode: {mode}\npose_wait_s: 10.0\nstale_timeout_periods: 10.0\n")
        proc = run_cli("baselines.evaluate", "--scenario", str(short_scenario), "--env", REAL, "--link", str(link),
                       "--record", str(run_bag))
        assert proc.returncode == 0, proc.stderr
        assert emu.terminate() == 0, emu.lines
    result = json.loads(proc.stdout)
    steps = result["steps"]
    accepted = next(line for line in emu.lines if line.startswith("emulator stopped"))
    for sent in read_bag(run_bag):  # the env's side: every twist sent and every pose received, on the wall clock
        start, end = check_episode(sent, steps, result["termination"], queue=False, source="policy", tapped=True)
        assert (steps - 1) * EnvConfig().dt <= (end - start) / 1e9 < steps * EnvConfig().dt + 5.0  # each step a period
        check_chassis_frames(sent)
    # the robots' side: every twist accepted, every pose sent, the queue; no events (it cannot see episodes)
    for received in read_bag(emu_bag):
        counts = Counter(m.topic for m in received)
        assert {m.topic: m.msgtype for m in received} == {**ROBOT_TOPICS, **QUEUE}
        assert f"accepted [{counts['/robot0/cmd_vel']}, {counts['/robot1/cmd_vel']}]" in accepted
    sent, received = read_rosbags(run_bag), read_rosbags(emu_bag)
    # the env's estimated queue (from the robots' measured poses) matches the emulator's own trolleys at one of
    # its mocap ticks within 0.3 s of it (the recorder logs the estimate after the step, a loaded machine some
    # time after the poses it rests on): within 5 cm (it leaves out the fasteners' slides, ~1-2 cm), where a
    # layout off by a trolley's pitch (19 cm) would match none
    truth = [(m.log_ns, m.data.poses) for m in received if m.topic == "/trolley_env/queue"]
    estimates = [m for m in sent if m.topic == "/trolley_env/queue_estimated"]
    assert len(estimates) == steps + 1 and all(len(m.data.poses) == len(truth[0][1]) for m in estimates)
    for m in estimates:
        gaps = [max(np.hypot(a.position.x - b.position.x, a.position.y - b.position.y)
                    for a, b in zip(m.data.poses, poses)) for when, poses in truth if abs(when - m.log_ns) < 0.3e9]
        assert gaps and min(gaps) < 0.05, (m.log_ns, min(gaps, default=None))
    for i in (0, 1):
        pose, cmd = f"/vrpn_mocap/robot{i}/pose", f"/robot{i}/cmd_vel"
        # the mocap's own messages at its rate (100 Hz), not re-encoded at the control rate
        out = {m.raw for m in received if m.topic == pose}
        mine = [m for m in sent if m.topic == pose]
        # each read no earlier than its stamp: both are this machine's wall clock in ns, and the emulator never
        # stamps a pose ahead of its clock (trolley_env/real/mocap_faults.py, mocap_stamp_ns)
        assert all(m.raw in out and stamp_ns(m.data) <= m.log_ns for m in mine)
        period = mocap_period_ns(received, pose)  # 100 Hz from the 120 Hz physics ticks: 8.3 ms apart mostly
        assert len(mine) > 5 * steps and abs(mocap_period_ns(sent, pose) - period) < 1e5 and period < 0.02e9
        # every twist the robots accepted was sent, in order, sent before accepted; the last ones are zeros
        twists = [(m.raw, m.log_ns) for m in sent if m.topic == cmd]
        got = iter(twists)
        for m in (m for m in received if m.topic == cmd):
            assert any(raw == m.raw and when <= m.log_ns for raw, when in got), "a twist the env did not send"
        last, got_last = [m for m in sent if m.topic == cmd][-1], [m for m in received if m.topic == cmd][-1]
        assert last.data.twist.linear.x == 0.0 and last.log_ns > end  # close()'s zero twist, after the episode's end
        assert got_last.raw == last.raw  # and the robot got it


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


def test_the_real_backends_traffic_is_recorded_as_it_went(tmp_path: Path, robots: FakeRobots) -> None:
    """Against the fake robots (100 Hz poses stamped when sent; both link modes): every pose with the mocap's
    stamp, every twist the robots got (the zeros of reset, of the episode's end and of close() included)."""
    config = load_config({"termination": {"time_limit_s": 1.0}})
    # a loaded 2-core machine can hold the fake's pose thread off for 0.3 s (the stale timeout: CI saw a
    # stale_pose here once in four runs); staleness is not what this test is about: 1 s, as the emulator's test
    link = dataclasses.replace(robots.link, stale_timeout_periods=10.0)
    (log,) = evaluate(Forward(), ["straight"], config, env_id=REAL, link=link, record=tmp_path / "bag",
                      progress=False)
    assert log.termination == "time_limit"
    for messages in read_bag(tmp_path / "bag"):
        start, end = check_episode(messages, log.steps, "time_limit", queue=False, source="shield", tapped=True)
        sent = sum(m.topic.endswith("cmd_vel") for m in messages)
        wait_for(lambda: len(robots.twists) >= sent)  # noqa: B023  (called here, at once)
        for i in (0, 1):
            twists = [m for m in messages if m.topic == f"/robot{i}/cmd_vel"]
            got = twists_of(robots.twists, i)
            assert [(m.data.twist.linear.x, m.data.twist.angular.z) for m in twists] == [
                (t.linear, t.angular) for t in got]
            assert twists[0].log_ns < start and twists[0].data.twist.linear.x == 0.0  # the reset's zero
            assert [t.data.twist.linear.x for t in twists if t.log_ns > end] == [0.0]  # close()'s
            assert [t.moving for t in got[-3:]] == [True, False, False]  # the episode's end, then close()
            poses = [m for m in messages if m.topic == f"/vrpn_mocap/robot{i}/pose"]
            assert all(stamp_ns(m.data) < m.log_ns for m in poses)  # the mocap's stamps, read after them
            assert len(poses) > 5 * log.steps and 0.008e9 < mocap_period_ns(messages, poses[0].topic) < 0.02e9


@pytest.mark.parametrize("reason", ["link_lost", "no_pose", "type_hash_mismatch"])
def test_a_failed_run_leaves_a_complete_bag_saying_why(
    tmp_path: Path, reason: str, capsys: pytest.CaptureFixture[str]
) -> None:
    """Nothing listening (through the CLI: exit 2 as before), robots without a mocap, robots of another
    distribution (the error propagates as before): the bag has a FAILED event with the reason and message."""
    endpoint, bag = free_endpoint(), tmp_path / "bag"
    if reason == "link_lost":
        link_file = tmp_path / "link.yaml"
        link_file.write_text(f"endpoint: {endpoint}\nconnect_timeout_s: 0.5\n")
        args = ["--scenario", "straight", "--env", REAL, "--link", str(link_file), "--record", str(bag)]
        assert baselines.evaluate.main(args) == 2
    else:
        link = link_for(endpoint, mode="rmw_zenoh" if reason == "type_hash_mismatch" else "bridge")
        fake = FakeRobots(link, streaming=reason != "no_pose")
        if reason == "type_hash_mismatch":
            subscribe_in_graph(fake, link_for(endpoint, mode="rmw_zenoh", ros_distro="humble"))
        try:
            with pytest.raises(BackendError) as err:
                evaluate(Forward(), ["straight"], EnvConfig(), env_id=REAL, link=link, record=bag, progress=False)
        finally:
            fake.close()
        assert err.value.reason == reason
    stderr = capsys.readouterr().err
    for messages in read_bag(bag):
        (event,) = events_of(messages)
        assert (event.data.kind, event.data.reason, event.data.episode, event.data.seed) == (EVENT_FAILED, reason, 0, -1)
        assert event.data.detail.startswith("BackendError: ") and event.log_ns == messages[-1].log_ns
        assert reason != "link_lost" or f"error: {event.data.detail.removeprefix('BackendError: ')}" in stderr
        twists = {(m.topic, m.data.twist.linear.x, m.data.twist.angular.z) for m in messages if m.msgtype == CMD}
        if reason == "link_lost":  # no backend: nothing went over the link
            assert not twists and len(messages) == 1
        else:  # the zero twists the reset sent first, to both robots
            assert twists == {("/robot0/cmd_vel", 0.0, 0.0), ("/robot1/cmd_vel", 0.0, 0.0)}
            assert str(err.value) in event.data.detail


def test_episodes_follow_each_other_in_one_bag_and_the_shield_reports_every_step(tmp_path: Path, short_scenario: Path) -> None:
    logs = evaluate(Forward(), [str(short_scenario)], EnvConfig(), episodes=2, record=tmp_path / "bag", progress=False)
    for messages in read_bag(tmp_path / "bag"):
        events = events_of(messages)
        assert [(e.data.kind, e.data.episode) for e in events] == [(EVENT_START, 0), (EVENT_TERMINATION, 0),
                                                                    (EVENT_START, 1), (EVENT_TERMINATION, 1)]
        assert events[2].log_ns >= events[1].log_ns + 1_000_000_000  # the next one 1 s after the last, at least
        cut = messages.index(events[2])
        for log, episode in zip(logs, (messages[:cut], messages[cut:])):
            check_episode(episode, log.steps, log.termination, queue=True, source="shield")
            reports = [m.data for m in episode if m.topic == "/trolley_env/shield"]
            np.testing.assert_array_equal([r.u_safe for r in reports], log.commands)  # float64 through CDR: exact


def test_an_exception_inside_an_episode_ends_it_with_an_aborted_event(tmp_path: Path, short_scenario: Path) -> None:
    with pytest.raises(RuntimeError, match="the policy broke"):
        evaluate(Forward(fail_at=4), [str(short_scenario)], EnvConfig(), record=tmp_path / "bag", progress=False)
    for messages in read_bag(tmp_path / "bag"):
        events = [m.data for m in events_of(messages)]
        assert [e.kind for e in events] == [EVENT_START, EVENT_ABORTED]
        assert events[1].steps == 3 and events[1].detail == "RuntimeError: the policy broke"
        assert events[1].reason == "RuntimeError" and Counter(m.topic for m in messages)["/robot0/cmd_vel"] == 3


def test_an_aborted_episode_of_a_policy_with_its_own_filter_keeps_its_filter_reports(
    tmp_path: Path, short_scenario: Path
) -> None:
    """The reference stack filters its own commands (no SafetyShield): an episode cut short, before any log
    exists, still has its filter's report of every step it drove, as a finished one has."""
    stack = baselines.policy.load()

    class Breaking:  # the reference stack, whose act() raises at the 4th step
        safety_config = stack.safety_config
        episode_records, episode_counts = stack.episode_records, stack.episode_counts

        def __init__(self) -> None:
            self.steps = 0

        def reset(self, info: Any, env: Any) -> None:
            stack.reset(info, env)

        def act(self, obs: Any, info: Any) -> np.ndarray:
            self.steps += 1
            if self.steps == 4:
                raise RuntimeError("the policy broke")
            return stack.act(obs, info)

    with pytest.raises(RuntimeError, match="the policy broke"):
        evaluate(Breaking(), [str(short_scenario)], EnvConfig(), record=tmp_path / "bag", progress=False)
    for messages in read_bag(tmp_path / "bag"):
        assert [e.data.kind for e in events_of(messages)] == [EVENT_START, EVENT_ABORTED]
        reports = [m.data for m in messages if m.topic == "/trolley_env/shield"]
        twists = [m.data for m in messages if m.topic == "/robot1/cmd_vel"]
        assert [r.step for r in reports] == [0, 1, 2] and {r.source for r in reports} == {"policy"}
        assert len(twists) == 3
        # float64 through CDR: exact
        np.testing.assert_array_equal([r.u_safe for r in reports], stack.episode_records()["u_safe"])


def test_agents_evaluate_records_the_shielded_ppo_policy(
    tmp_path: Path, short_scenario: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bag = tmp_path / "ppo"
    assert agents.evaluate.main(["--model", str(PRETRAINED), "--scenario", str(short_scenario), "--record", str(bag)]) == 0
    result = json.loads(capsys.readouterr().out)
    for messages in read_bag(bag):
        check_episode(messages, result["steps"], result["termination"], queue=True, source="shield")


def record_one(path: Path, scenario: Path, link: LinkConfig | None = None) -> Any:
    """One episode of :class:`Forward` on ``scenario`` recorded into ``path``; its log."""
    recorder, policy = BagRecorder(path, link), Forward()
    env = make_eval_env(policy, [str(scenario)], EnvConfig())
    try:
        return run_episode(env, policy, 0, recorder=recorder)
    finally:
        env.close()
        recorder.close()


def test_the_links_namespace_and_distribution_shape_the_bag(tmp_path: Path, short_scenario: Path) -> None:
    log = record_one(tmp_path / "bag", short_scenario, LinkConfig(namespace="lab1", ros_distro="humble"))
    for messages in read_bag(tmp_path / "bag", version=8, distro="humble"):  # Humble's ros2 bag reads 8, not 9
        assert {m.topic for m in messages} == {"/lab1" + t for t in {**EPISODE_TOPICS, **QUEUE}}
        assert Counter(m.topic for m in messages)["/lab1/robot1/cmd_vel"] == log.steps


def test_shift_bag_moves_the_times_and_the_topics(tmp_path: Path, short_scenario: Path) -> None:
    record_one(tmp_path / "sim", short_scenario)
    offset = -3_600_000_000_123  # an hour and a bit earlier
    assert shift_bag(tmp_path / "sim", tmp_path / "shifted", offset, namespace="/sim/") == tmp_path / "shifted"
    before, _ = read_bag(tmp_path / "sim")
    for after in read_bag(tmp_path / "shifted"):
        assert [(f"/sim{a.topic}", a.log_ns + offset) for a in before] == [(b.topic, b.log_ns) for b in after]
        for a, b in zip(before, after):
            if hasattr(a.data, "header"):  # the zero stamps of cmd_vel stay zero
                assert stamp_ns(b.data) == (stamp_ns(a.data) + offset if stamp_ns(a.data) else 0), a.topic
        ((old, new),) = [(a.data, b.data) for a, b in zip(before, after) if a.topic.endswith("path")]
        assert [stamp_ns(p) for p in new.poses] == [stamp_ns(p) + offset for p in old.poses]  # nested stamps too
    assert "trolley_env.shift_ns: '-3600000000123'" in (tmp_path / "shifted" / "metadata.yaml").read_text()


def test_a_bag_without_messages_is_complete(tmp_path: Path) -> None:
    BagWriter(tmp_path / "empty", LinkConfig(ros_distro="kilted")).close()
    assert read_bag(tmp_path / "empty", distro="kilted") == ([], [])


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
    assert check_record_dir(empty) == empty


def test_a_scenario_refused_before_the_run_leaves_no_bag(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """An unknown scenario is found when the env is made, before the bag: no bag (docs/recording.md)."""
    for main, argv in ((baselines.evaluate.main, []), (agents.evaluate.main, ["--model", str(PRETRAINED)])):
        bag = tmp_path / f"bag{len(argv)}"
        assert main([*argv, "--scenario", "nope", "--record", str(bag)]) == 2
        assert "nope" in capsys.readouterr().err and not bag.exists()
