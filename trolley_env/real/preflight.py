"""What the preflight check (:mod:`trolley_env.real.check`) measures: the probe on the link and its findings.

:class:`Probe` is the check's side of the link: the env's keys and QoS, its own ROS node under
rmw_zenoh, and zero twists only. The ``*_findings`` functions turn what it saw into rows of the
check's table, each :class:`Finding` ``ok``, ``info`` or a ``PROBLEM`` with what to do about it.
"""

from __future__ import annotations

import math
import statistics
import time
from dataclasses import dataclass, field
from typing import Any

import zenoh

from trolley_env import model
from trolley_env.config import EnvConfig
from trolley_env.real import graph, wire
from trolley_env.real.backend import formation_problems
from trolley_env.real.config import POSE_TYPE, LinkConfig
from trolley_env.scenarios import Scenario
from trolley_env.velocity import state_from_chassis_poses

#: the check's ROS node name in rmw_zenoh's graph (the env's is ``trolley_env``)
NODE_NAME = "trolley_env_check"
#: poses stamped further than this in this machine's future mean the clocks are apart (s); chrony on a
#: LAN keeps clocks within a few ms, and the emulator stamps a pose up to one physics tick (8.3 ms) ahead
CLOCK_TOLERANCE_S = 0.02
#: how long the round trip waits for the controller's ``cmd_vel_out`` after the zero twist (s)
ROUND_TRIP_TIMEOUT_S = 2.0
_POLL_S = 0.005


@dataclass
class Finding:
    """One row of the check's table: ``status`` is ``ok``, ``info`` or ``PROBLEM`` (then ``fix`` says what to do)."""

    item: str
    status: str
    detail: str
    fix: str = ""


@dataclass
class PoseStats:
    """What arrived on one robot's pose topic while the check listened (times in s)."""

    key: str
    arrivals: list[float] = field(default_factory=list)  #: monotonic arrival times of accepted poses
    stamps: list[float] = field(default_factory=list)  #: their stamps (mocap clock)
    latencies: list[float] = field(default_factory=list)  #: wall clock at arrival minus the pose's stamp
    rejected: dict[str, int] = field(default_factory=dict)  #: refused samples per reason
    last: wire.PlanarPose | None = None

    def take(self, sample: zenoh.Sample, link: LinkConfig) -> None:
        """Accept or refuse one pose sample as the env does (attachment, CDR, stamps going forward)."""
        arrived, wall = time.monotonic(), time.time()
        try:
            pose = wire.decode_pose(wire.sample_payload(sample, link), link.ros_distro)
        except ValueError as err:
            self._refuse("bad_attachment" if "attachment" in str(err) else "undecodable")
            return
        if self.last is not None and pose.stamp <= self.last.stamp:
            self._refuse("repeated_stamp" if pose.stamp == self.last.stamp else "backwards")
            return
        self.arrivals.append(arrived)
        self.stamps.append(pose.stamp)
        self.latencies.append(wall - pose.stamp)
        self.last = pose

    def _refuse(self, reason: str) -> None:
        self.rejected[reason] = self.rejected.get(reason, 0) + 1

    def summary(self, now: float) -> dict[str, Any]:
        """Count, rate (Hz), age of the last pose at monotonic ``now``, latency median/min/max (s).

        The rate is the poses that arrived over the span of their stamps: the mocap's rate less what
        was lost, whatever the delivery's jitter. ``arrival - stamp`` is the delay plus (this clock -
        the mocap's clock); the delay is >= 0, so the smallest value bounds how far this clock is
        ahead (``clock_offset_max_s``; negative: behind).
        """
        lat, t = self.latencies, self.arrivals
        span = self.stamps[-1] - self.stamps[0] if len(t) > 1 else 0.0
        return {
            "key": self.key,
            "poses": len(t),
            "rejected": dict(self.rejected),
            "rate_hz": (len(t) - 1) / span if span > 0 else 0.0,
            "age_s": now - t[-1] if t else math.inf,
            "latency_s": statistics.median(lat) if lat else math.nan,
            "latency_min_s": min(lat) if lat else math.nan,
            "latency_max_s": max(lat) if lat else math.nan,
            "clock_offset_max_s": min(lat) if lat else math.nan,
        }


class Probe:
    """The check's side of the link: a client of ``link.endpoint`` with the env's keys and QoS.

    Raises:
        ConnectionError: nothing listens on the endpoint within ``link.connect_timeout_s``.
    """

    def __init__(self, link: LinkConfig) -> None:
        self.link = link
        self.session = wire.open_session(link.endpoint, listen=False, timeout_s=link.connect_timeout_s)
        self.tokens = graph.GraphTokens(self.session, link, NODE_NAME)
        topics, msgtype = link.cmd_vel_topics, link.cmd_vel_type
        gids = [self.tokens.publisher(t, msgtype, graph.CMD_VEL_PUBLISHER) for t in topics]
        self.publishers = [wire.TopicPublisher(self.session, link, t, msgtype, g) for t, g in zip(topics, gids)]
        self.poses = [PoseStats(wire.topic_key(link, t, POSE_TYPE, any_hash=True)) for t in link.pose_topics]
        ring = graph.POSE_SUBSCRIPTION.depth
        self._subs = [self.session.declare_subscriber(p.key, zenoh.handlers.RingChannel(ring)) for p in self.poses]
        for topic in link.pose_topics:
            self.tokens.subscription(topic, POSE_TYPE, graph.POSE_SUBSCRIPTION)

    def router(self) -> str:
        """The Zenoh id of the router this session reached ("" if none)."""
        routers = list(self.session.info.routers_zid())
        return str(routers[0]) if routers else ""

    def listen(self, duration_s: float) -> None:
        """Read the pose subscribers every 5 ms for ``duration_s`` (s)."""
        end = time.monotonic() + duration_s
        while time.monotonic() < end:
            for stats, sub in zip(self.poses, self._subs):
                while (sample := sub.try_recv()) is not None:
                    stats.take(sample, self.link)
            time.sleep(_POLL_S)

    def zero_twist(self, robot: int) -> None:
        """Publish a zero twist to ``robot``: the only command the check ever sends."""
        link = self.link
        payload = wire.encode_twist(0.0, 0.0, link.cmd_vel_type, link.ros_distro, link.cmd_vel_frame_id)
        self.publishers[robot].put(payload, time.time_ns())

    def round_trip(self, robot: int, echo: graph.Entity) -> float | None:
        """Send ``robot`` a zero twist; the delay (s) until ``echo`` (its ``cmd_vel_out``) publishes, or None."""
        assert echo.topic is not None and echo.dds_type is not None
        key = f"{self.link.domain_id}/{echo.topic.strip('/')}/{echo.dds_type}/*"
        seen: list[float] = []
        sub = self.session.declare_subscriber(key, lambda _sample: seen.append(time.monotonic()))
        try:
            time.sleep(0.2)  # the router learns of the subscriber before the twist goes out
            sent = time.monotonic()
            self.zero_twist(robot)
            while not any(t >= sent for t in seen) and time.monotonic() - sent < ROUND_TRIP_TIMEOUT_S:
                time.sleep(_POLL_S)
            after = [t - sent for t in list(seen) if t >= sent]
            return after[0] if after else None
        finally:
            sub.undeclare()

    def close(self) -> None:
        """Send zero twists, withdraw the node from the graph and close the session (never raises)."""
        try:
            for robot in range(len(self.publishers)):
                self.zero_twist(robot)
            self.tokens.undeclare()
        finally:
            self.session.close()


# ---------------------------------------------------------------------------- findings
def _pose_problems(s: dict[str, Any], control_hz: int, stale_s: float) -> list[tuple[str, str]]:
    """(what is wrong, what to do) for one robot's pose :meth:`PoseStats.summary` ``s``."""
    problems = []
    if s["rate_hz"] < control_hz:
        problems.append((
            f"{s['rate_hz']:.1f} Hz is below the control rate {control_hz} Hz",
            "raise the mocap's rate (vrpn_mocap's update_freq) or find where poses are lost",
        ))
    if s["age_s"] > stale_s:
        problems.append((
            f"the last pose is {s['age_s']:.2f} s old (stale after {stale_s:.2f} s)",
            "the motion capture stopped or lost the rigid body: check it",
        ))
    if s["latency_s"] > stale_s:
        problems.append((
            f"poses arrive {1e3 * s['latency_s']:.0f} ms after their stamps, longer than the stale timeout",
            "synchronize this machine's clock with the mocap's (chrony, PTP), or find the delay",
        ))
    if s["clock_offset_max_s"] < -CLOCK_TOLERANCE_S:
        problems.append((
            f"poses are stamped up to {-1e3 * s['clock_offset_max_s']:.0f} ms in this machine's future: "
            "the mocap's clock is ahead of this one",
            "synchronize the clocks (chrony, PTP)",
        ))
    return problems


def pose_findings(probe: Probe, config: EnvConfig, now: float) -> list[Finding]:
    """One row per robot's poses, or a problem each for missing, slow, stale or late poses and clocks apart."""
    stale_s = probe.link.stale_timeout_periods * config.dt
    out = []
    for i, stats in enumerate(probe.poses):
        s, item = stats.summary(now), f"pose robot{i}"
        rejected = f"; refused: {s['rejected']}" if s["rejected"] else ""
        if not s["poses"]:
            fix = "start the motion capture (vrpn_mocap), check the rigid body's name and pose_topics"
            if probe.link.mode == "bridge":
                fix += ", and that the bridge config's allow.publishers has the topic"
            out.append(Finding(item, "PROBLEM", f"no pose on '{stats.key}'{rejected}", fix))
            continue
        offset = 1e3 * s["clock_offset_max_s"]
        clocks = (
            f"this clock is at most {offset:.1f} ms ahead of the mocap's"
            if offset >= 0
            else f"the mocap's clock is at least {-offset:.1f} ms ahead of this one"
        )
        detail = (
            f"'{stats.key}': {s['rate_hz']:.1f} Hz, last {1e3 * s['age_s']:.0f} ms ago, latency "
            f"{1e3 * s['latency_s']:.1f} ms (min {offset:.1f}, max {1e3 * s['latency_max_s']:.1f}): {clocks}{rejected}"
        )
        problems = _pose_problems(s, config.control_hz, stale_s)
        out += [Finding(item, "PROBLEM", f"{msg}; {detail}", fix) for msg, fix in problems]
        if not problems:
            out.append(Finding(item, "ok", detail))
    return out


def formation_finding(probe: Probe, scenario: Scenario, config: EnvConfig) -> tuple[Finding, dict[str, Any]]:
    """The measured formation against the scenario's queue, and its numbers (m, deg)."""
    last = [p.last for p in probe.poses]
    if last[0] is None or last[1] is None:
        return Finding("formation", "PROBLEM", "not measured: a robot's poses are missing", "see its poses"), {}
    poses = [(p.x, p.y, p.yaw) for p in (last[0], last[1])]
    state = state_from_chassis_poses(poses, (probe.link.leader_faces_backward, False))
    l_ref, length = model.reference_distance(scenario.trolleys), float(model.distance(state))
    phi = [math.degrees(a) for a in model.steering_angles(state)]
    numbers = {"L_m": length, "L_ref_m": l_ref, "phi_deg": phi, "trolleys": scenario.trolleys}
    term = config.termination
    detail = (
        f"L = {length:.3f} m, L_ref({scenario.trolleys} trolleys) = {l_ref:.3f} m (tolerance "
        f"{term.distance_tolerance} m); phi = {phi[0]:.1f}, {phi[1]:.1f} deg (limit {term.angle_limit_deg})"
    )
    if problems := formation_problems(state, scenario.trolleys, config):
        fix = f"place the robots {l_ref:.3f} m apart, queue straight (or check --scenario's trolley count)"
        return Finding("formation", "PROBLEM", "; ".join(problems), fix), numbers
    return Finding("formation", "ok", detail), numbers


def echo_of(entities: list[graph.Entity], route: graph.CmdVelRoute) -> graph.Entity | None:
    """The ``cmd_vel_out`` publisher of a node that receives ``route`` (the controller's echo), if the graph has one.

    ``diff_drive_controller`` publishes ``~/cmd_vel_out`` (``<node>/cmd_vel_out``) with
    ``publish_limited_velocity: true``; the emulator publishes ``<cmd_vel topic>_out``.
    """
    for sub in route.matching:
        names = (sub.node + "/cmd_vel_out", route.topic + "_out")
        for pub in entities:
            if pub.kind == graph.PUBLISHER and (pub.zid, pub.node_id) == (sub.zid, sub.node_id) and pub.topic in names:
                return pub
    return None


def cmd_vel_findings(
    probe: Probe, entities: list[graph.Entity], routes: list[graph.CmdVelRoute], waited_s: float
) -> list[Finding]:
    """Per robot: who subscribes (rmw_zenoh's graph), whether a subscriber matches the key, the round trip."""
    link, out = probe.link, []
    for i, publisher in enumerate(probe.publishers):
        item, route = f"cmd_vel robot{i}", (routes[i] if routes else None)
        if route is not None and (problem := route.problem(link, waited_s)):
            out.append(Finding(item, "PROBLEM", problem, route.fix(link)))
            continue
        if not publisher.matched:
            fix = "check that the robot's controller runs" + (
                " and that the topic is in the bridge config's allow.subscribers" if route is None else ""
            )
            out.append(Finding(item, "PROBLEM", f"no subscriber matches '{publisher.key}' on the router", fix))
            continue
        if route is None:
            out.append(Finding(item, "ok", f"a subscriber matches '{publisher.key}' (the bridge routes it)"))
        else:
            subs = ", ".join(f"{s.node} [{s.qos}]" for s in route.matching)
            digest = graph.describe_hash(route.msgtype, route.type_hash)
            out.append(Finding(item, "ok", f"{route.topic}: {subs} subscribe(s) with {route.msgtype} {digest}"))
        out.append(_round_trip(probe, i, echo_of(entities, route) if route else None))
    return out


def _round_trip(probe: Probe, robot: int, echo: graph.Entity | None) -> Finding:
    """Send ``robot`` a zero twist and, if the graph shows its controller's echo, time the answer."""
    item = f"round trip robot{robot}"
    if echo is None:
        probe.zero_twist(robot)
        why = "no cmd_vel_out in the graph shows it arrive (diff_drive_controller's publish_limited_velocity: true)"
        return Finding(item, "info", f"zero twist sent; {why}")
    delay = probe.round_trip(robot, echo)
    if delay is None:
        message = f"{echo.node} did not publish {echo.topic} within {ROUND_TRIP_TIMEOUT_S} s of a zero twist"
        return Finding(item, "PROBLEM", message, "check that the controller is active (ros2 control list_controllers)")
    return Finding(item, "ok", f"zero twist answered on {echo.topic} by {echo.node} after {1e3 * delay:.1f} ms")
