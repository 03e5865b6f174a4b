"""The preflight check (python -m trolley_env.real.check) against the emulator and against robots whose cmd_vel
nobody subscribes to, and its findings (the shipped bridge config: tests/test_bridge_config.py)."""

from __future__ import annotations

import json
import re
from pathlib import Path
from dataclasses import replace
from types import SimpleNamespace

import pytest

from tests.real_helpers import CmdVelTap, EmulatorProcess, FakeRobots, free_endpoint, subscribe_in_graph, twists_of
from tests.real_helpers import wait_for
from trolley_env import model
from trolley_env.config import EnvConfig
from trolley_env.real import check, graph, qos
from trolley_env.real.config import LinkConfig
from trolley_env.real.emulator import cmd_vel_out_topic
from trolley_env.real.preflight import cmd_vel_out_of, pose_findings
from trolley_env.real.probe import PoseStats
from trolley_env.scenarios import load_scenario

#: rosidl's RIHS01 of geometry_msgs/msg/TwistStamped on Jazzy and later (its source: TWIST_STAMPED_HASH in
#: tests/test_real_wire.py)
TWIST_STAMPED_HASH = "RIHS01_5f0fcd4f81d5d06ad9b4c4c63e3ea51b82d6ae4d0558f1d475229b1121db6f64"

def _stats(rate_hz: float, latency_s: float, age_s: float, n: int = 50) -> PoseStats:
    """PoseStats of ``n`` poses ``1/rate_hz`` apart (monotonic, ending at 100 - age_s), each ``latency_s`` late."""
    stats = PoseStats("vrpn_mocap/robot0/pose")
    stats.arrivals = [100.0 - age_s - (n - 1 - k) / rate_hz for k in range(n)]
    stats.stamps = [t - latency_s for t in stats.arrivals]
    stats.latencies = [latency_s] * n
    return stats


@pytest.mark.parametrize(
    ("stats", "problem"),
    [
        (_stats(100.0, 0.002, 0.01), None),
        (_stats(5.0, 0.002, 0.01), "5.0 Hz is below the control rate 10 Hz"),
        (_stats(100.0, 0.002, 0.5), "the last pose is 0.50 s old (stale after 0.30 s)"),
        (_stats(100.0, 0.4, 0.01), "poses arrive 400 ms after their stamps"),
        (_stats(100.0, -0.05, 0.01), "poses are stamped up to 50 ms in this machine's future"),
        (_stats(100.0, -0.008, 0.01), "poses are stamped up to 8 ms in this machine's future"),  # a tick ahead
        (_stats(100.0, -0.004, 0.01), None),  # within CLOCK_TOLERANCE_S (5 ms): what chrony leaves
        (PoseStats("vrpn_mocap/robot0/pose"), "no pose on 'vrpn_mocap/robot0/pose'"),
    ],
)
def test_pose_findings_name_each_problem(stats: PoseStats, problem: str | None) -> None:
    probe = SimpleNamespace(link=LinkConfig(), poses=[stats], other_mode="rmw_zenoh", other_keys=["0/vrpn_mocap/*"],
                            other_poses=[0])
    findings = pose_findings(probe, EnvConfig(), now=100.0)  # type: ignore[arg-type]
    if problem is None:
        assert [f.status for f in findings] == ["ok"] and "100.0 Hz" in findings[0].detail
        clocks = {0.002: "this clock is at most 2.0 ms ahead of the mocap's",
                  -0.004: "the mocap's clock is at least 4.0 ms ahead of this one"}
        assert clocks[stats.latencies[0]] in findings[0].detail
    else:
        assert [f.status for f in findings] == ["PROBLEM"] and problem in findings[0].detail
        assert findings[0].fix


# ---------------------------------------------------------------------------- against the emulator
#: how far a pose may seem to arrive before its stamp on one shared clock (s): the arrival's ``time.time()`` and
#: the decoded stamp are float64 seconds, each rounded to ~0.24 us at today's epoch; a stamp a physics tick
#: (8.3 ms) or even 0.1 ms ahead of the clock is far beyond it
CLOCK_GRANULARITY_S = 1e-5


def run_check(
    tmp_path: Path, endpoint: str, mode: str, capsys: pytest.CaptureFixture[str], sample_s: float = 1.5, **link: object
) -> tuple[int, str, dict]:
    """``python -m trolley_env.real.check`` (in this process) on a link file for ``endpoint``: status, output, JSON."""
    # generous timeouts: a loaded 2-core machine can stall the emulator's real-time loop for a moment
    settings = {"mode": mode, "endpoint": endpoint, "connect_timeout_s": 3.0, "stale_timeout_periods": 20, **link}
    path = tmp_path / "link.yaml"
    path.write_text("".join(f"{k}: {v}\n" for k, v in settings.items()))
    report = tmp_path / "check.json"
    argv = ["--link", str(path), "--scenario", "straight", "--json", str(report), "--sample-s", str(sample_s)]
    for _ in range(3):  # the emulator's poses can stall for seconds on a loaded machine: then look again
        status = check.main(argv)
        out = capsys.readouterr().out
        result = json.loads(report.read_text())
        if not any(p["item"].startswith("pose ") for p in result["problems"]):
            break
    return status, out, result


@pytest.mark.parametrize("mode", ["rmw_zenoh", "bridge"])
def test_the_check_is_ready_against_the_emulator_and_sends_only_zeros(
    mode: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    with EmulatorProcess("--mode", mode, "--scenario", "straight") as emu:
        # no other subscriber on the link: the match the check sees is the emulated robots' own subscription
        status, out, report = run_check(tmp_path, emu.endpoint, mode, capsys)
        assert status == 0, out
        assert report["ready"] and report["problems"] == [] and "READY" in out
        graph_checked = ("the ROS graph, cmd_vel matched by a subscriber, " in out) == (mode == "rmw_zenoh")
        assert graph_checked, out  # the bridge shows no graph: its READY line does not claim one
        items = {f["item"]: f for f in report["findings"]}
        assert items["link"]["detail"].startswith(f"{mode} via {emu.endpoint}, router ")
        assert items["formation"]["status"] == "ok" and "L = 1.980 m, L_ref(5 trolleys) = 1.980 m" in out
        assert report["formation"]["L_ref_m"] == pytest.approx(1.98)
        for robot in (0, 1):
            assert items[f"pose robot{robot}"]["status"] == "ok"
            assert report["poses"][robot]["rate_hz"] > 20  # 100 Hz, less what a loaded machine loses
            # one clock: the emulator never stamps a pose ahead of it, so none arrives before its stamp
            assert report["poses"][robot]["latency_min_s"] >= -CLOCK_GRANULARITY_S, report["poses"][robot]
            assert "this clock is at most " in items[f"pose robot{robot}"]["detail"]
            matching = items[f"cmd_vel robot{robot}"]
            assert matching["status"] == "ok" and matching["detail"].startswith("matched by a subscriber: "), matching
            assert report["matching"][robot]["matched"] and report["matching"][robot]["losses"] == 0
        assert [m["key"] for m in report["matching"]] == (
            ["robot0/cmd_vel", "robot1/cmd_vel"] if mode == "bridge" else [
                f"0/robot{r}/cmd_vel/geometry_msgs::msg::dds_::TwistStamped_/{TWIST_STAMPED_HASH}" for r in (0, 1)
            ]
        )
        assert "round trip" not in out and "answered" not in out
        if mode == "rmw_zenoh":
            assert report["graph"]["nodes"] == ["/robot_emulator"]
            subs = report["graph"]["cmd_vel"][0]["subscriptions"]
            # the hash: rosidl's RIHS01 of TwistStamped (its source: TWIST_STAMPED_HASH in tests/test_real_wire.py);
            # the QoS: diff_drive_controller's SystemDefaultsQoS as rmw_zenoh adapts it (tests/test_real_graph.py)
            assert subs == [{
                "node": "/robot_emulator",
                "msgtype": "geometry_msgs/msg/TwistStamped",
                "type_hash": TWIST_STAMPED_HASH,
                "qos": "reliable, volatile, keep last 42",
            }]
            assert items["subscribers robot0"]["status"] == "ok"
            # the emulated controllers publish cmd_vel_out on their own cycle: the check sent nothing while it
            # listened (its zero twists go out as it closes), so this says the controller runs, not that a twist came
            for robot in (0, 1):
                controller = items[f"controller robot{robot}"]
                assert controller["status"] == "info", controller
                assert f"publishes /robot{robot}/diff_drive_controller/cmd_vel_out at " in controller["detail"]
                assert "this does not show that a twist arrived" in controller["detail"]
        else:
            assert not any(i.startswith(("subscribers ", "controller ")) for i in items)  # the bridge shows no graph
        tap = CmdVelTap(LinkConfig(mode=mode, endpoint=emu.endpoint))  # now what the robots receive
        try:
            assert run_check(tmp_path, emu.endpoint, mode, capsys, sample_s=0.5)[0] == 0
            for robot in (0, 1):  # the check talked to both robots, and only ever said "stop"
                assert wait_for(lambda robot=robot: bool(twists_of(tap.twists, robot)), timeout=5.0)
                assert not any(t.moving for t in twists_of(tap.twists, robot))
        finally:
            tap.close()  # its callbacks' thread would keep the interpreter alive
        assert emu.terminate() == 0
    # the robots' side took both checks' zero twists: delivered, as the matching said
    accepted = re.search(r"cmd_vel accepted \[(\d+), (\d+)\], dropped \[0, 0\]", "".join(emu.lines))
    assert accepted is not None and all(int(n) >= 2 for n in accepted.groups()), emu.lines


def test_the_check_measures_the_emulators_latency_fault(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """``--latency-ms 30`` holds each pose back 30 ms after it is stamped: on one clock the check measures at
    least that (and, the fault being no clock offset, still says this clock is not behind the mocap's)."""
    with EmulatorProcess("--scenario", "straight", "--latency-ms", "30") as emu:
        status, out, report = run_check(tmp_path, emu.endpoint, "bridge", capsys, sample_s=1.0)
    assert status == 0, out
    for robot, poses in enumerate(report["poses"]):
        assert poses["latency_min_s"] >= 0.03 - CLOCK_GRANULARITY_S, poses
        assert poses["latency_s"] < 0.03 + 0.1, poses  # the fault, plus what a loaded machine adds
        detail = {f["item"]: f["detail"] for f in report["findings"]}[f"pose robot{robot}"]
        assert "this clock is at most " in detail


@pytest.mark.parametrize("mode", ["bridge", "rmw_zenoh"])
def test_the_check_is_not_ready_when_nothing_subscribes_to_cmd_vel(
    mode: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Robots that stream poses but whose cmd_vel nobody subscribes to: under the bridge no route (no allowed ROS
    subscriber), under rmw_zenoh a controller's token in the graph without its subscriber (a router that does not
    route to it). The poses and the formation are fine; the check is not ready and says so per robot."""
    fake = FakeRobots(LinkConfig(mode=mode, endpoint=free_endpoint()))
    try:
        if mode == "rmw_zenoh":
            subscribe_in_graph(fake)  # the graph says the controllers subscribe ...
        fake.stop_listening()  # ... but nothing on the Zenoh network does
        status, out, report = run_check(tmp_path, fake.link.endpoint, mode, capsys, connect_timeout_s=2.0)
    finally:
        fake.close()
    assert status == 1 and not report["ready"], out
    assert [p["item"] for p in report["problems"]] == ["cmd_vel robot0", "cmd_vel robot1"], out
    items = {f["item"]: f["status"] for f in report["findings"]}
    assert items["formation"] == items["pose robot0"] == items["pose robot1"] == "ok"
    assert not any(m["matched"] for m in report["matching"])
    problem = report["problems"][1]
    assert problem["detail"].startswith("not matched by any subscriber after ")
    assert f"nothing would receive '{report['matching'][1]['key']}'" in problem["detail"]
    if mode == "bridge":
        assert "start the robot's controller" in problem["fix"] and "/robot1/cmd_vel is in the bridge config's" in (
            problem["fix"]
        )
        assert problem["fix"].endswith("the bridge was started with ROS_DISTRO set to the robots' distro")
    else:
        assert items["subscribers robot1"] == "ok"  # the graph alone would have passed
        assert "the ROS graph shows /diff_drive_controller subscribing" in problem["detail"]
        assert problem["fix"].startswith("the controller's graph token reached this router but no subscriber did")
    assert "NOT READY: 2 problem(s)" in out and "what to do: " in out


def test_cmd_vel_out_is_found_for_each_robot_in_the_graph() -> None:
    """The subscribing node's cmd_vel_out: a real controller's own ~/cmd_vel_out, or of one node that plays both
    robots (the emulator) the one nearest the cmd_vel topic; the emulator's topics are the controller's."""
    assert cmd_vel_out_topic("robot0/cmd_vel") == "robot0/diff_drive_controller/cmd_vel_out"
    assert cmd_vel_out_topic("/robot1/diff_drive_controller/cmd_vel") == "robot1/diff_drive_controller/cmd_vel_out"
    assert cmd_vel_out_topic("cmd_vel") == "diff_drive_controller/cmd_vel_out"
    link = LinkConfig(mode="rmw_zenoh")

    def entity(node: str, kind: str, topic: str) -> graph.Entity:
        namespace, _, name = node.rpartition("/")
        key = graph.token_key(link, "z" + node.replace("/", ""), name, 1, kind, topic.strip("/"),
                              "geometry_msgs/msg/TwistStamped", qos.RMW_ZENOH_DEFAULT)
        parsed = graph.parse_token(key)
        assert parsed is not None
        return replace(parsed, namespace=namespace or "/")

    outs = [f"/robot{r}/diff_drive_controller/cmd_vel_out" for r in (0, 1)]
    pairs = [((graph.SUBSCRIPTION, f"/robot{r}/cmd_vel"), (graph.PUBLISHER, outs[r])) for r in (0, 1)]
    real = [entity(f"/robot{r}/diff_drive_controller", k, t) for r in (0, 1) for k, t in pairs[r]]
    emulated = [entity("/robot_emulator", k, t) for r in (0, 1) for k, t in pairs[r]]
    for entities in (real, emulated):
        routes = graph.cmd_vel_routes(entities, link, own_zid="")
        found = [cmd_vel_out_of(entities, route) for route in routes]
        assert [e.topic for e in found if e is not None] == outs


def test_the_check_names_a_stopped_emulator(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    with EmulatorProcess("--scenario", "straight") as emu:
        endpoint = emu.endpoint
        assert emu.terminate() == 0
    status, out, report = run_check(tmp_path, endpoint, "bridge", capsys, connect_timeout_s=1.0)
    assert status == 1 and not report["ready"]
    assert [p["item"] for p in report["problems"]] == ["link"]
    assert f"cannot connect to the Zenoh endpoint {endpoint}" in out and "NOT READY: 1 problem(s)" in out
    assert "what to do: start what listens there" in out


def test_the_check_names_robots_of_another_distribution(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    with EmulatorProcess("--mode", "rmw_zenoh", "--ros-distro", "humble", "--scenario", "straight") as emu:
        status, out, report = run_check(tmp_path, emu.endpoint, "rmw_zenoh", capsys)
    assert status == 1, out
    assert [p["item"] for p in report["problems"]] == ["subscribers robot0", "subscribers robot1"]
    for robot in (0, 1):  # no key matches either: said once, where the graph says why
        matching = {f["item"]: f for f in report["findings"]}[f"cmd_vel robot{robot}"]
        assert matching["status"] == "info" and f"(see subscribers robot{robot})" in matching["detail"]
    problem = report["problems"][0]  # the hashes: Humble's placeholder and TWIST_STAMPED_HASH (tests/test_real_wire.py)
    assert "type hash TypeHashNotSupported (humble)" in problem["detail"]
    assert "RIHS01_5f0fcd4f81d5d06ad9b4c4c63e3ea51b82d6ae4d0558f1d475229b1121db6f64 (jazzy, kilted" in problem["detail"]
    assert problem["fix"] == "set ros_distro to the robots' distribution (humble) in the link file"
    assert {f["item"]: f["status"] for f in report["findings"]}["formation"] == "ok"  # the poses still came


@pytest.mark.parametrize(("robots", "link"), [("rmw_zenoh", "bridge"), ("bridge", "rmw_zenoh")])
def test_the_check_names_a_link_file_in_the_other_mode(
    robots: str, link: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Robots on one mode, the link file on the other: no pose on the link's keys, but on the other mode's, and
    the fix names the mode to set."""
    with EmulatorProcess("--mode", robots, "--scenario", "straight") as emu:
        status, out, report = run_check(tmp_path, emu.endpoint, link, capsys, sample_s=1.0)
    assert status == 1, out
    problems = {p["item"]: p for p in report["problems"]}
    for robot in (0, 1):
        problem = problems[f"pose robot{robot}"]
        assert f"', the key of mode {robots}" in problem["detail"] and " but " in problem["detail"], problem
        assert problem["fix"] == f"the robots' side speaks {robots}: set mode: {robots} in the link file"


def test_the_check_names_robots_too_far_apart(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    with EmulatorProcess("--scenario", "straight", "--start-offset", "0.3") as emu:
        status, out, report = run_check(tmp_path, emu.endpoint, "bridge", capsys)
    assert status == 1, out
    assert [p["item"] for p in report["problems"]] == ["formation"]
    assert "the robots are 2.280 m apart, L_ref(5 trolleys) = 1.980 m" in report["problems"][0]["detail"]
    assert "place the robots 1.980 m apart" in report["problems"][0]["fix"]
    assert report["formation"]["L_m"] == pytest.approx(2.28, abs=0.01)


def test_the_check_names_robots_still_at_the_goal(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Robots in formation but within straight's goal radius (where the previous episode left them): reset would
    refuse to start there, so the check is not ready and says to drive them back."""
    goal = load_scenario("straight").goal
    fake = FakeRobots(
        LinkConfig(endpoint=free_endpoint()), state=model.state_from_pose(list(goal), model.reference_distance(5))
    )
    try:
        status, out, report = run_check(tmp_path, fake.link.endpoint, "bridge", capsys)
    finally:
        fake.close()
    assert status == 1, out
    assert [p["item"] for p in report["problems"]] == ["start"], out
    assert "inside its goal_radius" in report["problems"][0]["detail"]
    assert report["problems"][0]["fix"] == "drive the robots back to the scenario's start"


def test_bad_input_is_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "link.yaml"
    path.write_text("mode: dds\n")
    assert check.main(["--link", str(path)]) == 2
    assert "mode: must be one of" in capsys.readouterr().err
    path.write_text(f"endpoint: {free_endpoint()}\n")
    assert check.main(["--link", str(path), "--sample-s", "0"]) == 2
    assert "--sample-s: must be a number > 0" in capsys.readouterr().err
