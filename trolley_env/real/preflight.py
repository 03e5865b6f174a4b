"""What the preflight check (:mod:`trolley_env.real.check`) finds: the ``*_findings`` functions turn what its
:class:`~trolley_env.real.probe.Probe` saw on the link into rows of the check's table, each :class:`Finding`
``ok``, ``info`` or a ``PROBLEM`` with what to do about it.

Whether a twist can reach a robot is read from Zenoh's matching status of the env's ``cmd_vel``
publishers (:class:`~trolley_env.real.probe.MatchWatch`): matched when a subscriber on the Zenoh network declares a key
expression that intersects the publisher's key (under rmw_zenoh the controller's subscription;
under the bridge the bridge's route, which it declares only while it sees an allowed ROS
subscriber). Nothing is inferred from a controller's ``~/cmd_vel_out``: ``diff_drive_controller``
publishes it on every update whether or not a command came, so it shows only that the controller
runs (:func:`controller_finding`, info, not a readiness criterion).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from trolley_env import model
from trolley_env.config import EnvConfig
from trolley_env.planning.errors import PlanningError
from trolley_env.planning.starts import plan_from
from trolley_env.real import graph
from trolley_env.real.backend import formation_problems
from trolley_env.real.probe import Probe
from trolley_env.scenarios import Scenario
from trolley_env.velocity import state_from_chassis_poses

#: poses stamped further than this in this machine's future mean the clocks are apart (s): a pose never
#: arrives before its stamp on one clock (``vrpn_mocap`` stamps it with ``now()`` on receipt, the emulator
#: never after its clock's now), so this is only what clock synchronization leaves, which chrony on a LAN
#: keeps within about a millisecond
CLOCK_TOLERANCE_S = 0.005


@dataclass
class Finding:
    """One row of the check's table: ``status`` is ``ok``, ``info`` or ``PROBLEM`` (then ``fix`` says what to do)."""

    item: str
    status: str
    detail: str
    fix: str = ""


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


def _no_poses(probe: Probe, robot: int, key: str, rejected: str) -> Finding:
    """The problem of a robot without poses: a link in the other mode when its keys carried them, else where
    to look."""
    other, seen = probe.other_mode, probe.other_poses[robot] if probe.other_keys else 0
    if seen:
        return Finding(
            f"pose robot{robot}", "PROBLEM",
            f"no pose on '{key}'{rejected}, but {seen} on '{probe.other_keys[robot]}', the key of mode {other}",
            f"the robots' side speaks {other}: set mode: {other} in the link file",
        )
    if "tilted" in rejected:
        return Finding(
            f"pose robot{robot}", "PROBLEM",
            f"no pose on '{key}'{rejected}: tilted more than max_pose_tilt_deg "
            f"({probe.link.max_pose_tilt_deg:g} deg) from the world's z axis",
            "the motion capture streams another up axis: set it to Z-up (OptiTrack Motive: the streaming "
            "settings' Up Axis, Y-up by default), so the poses' x, y and yaw are the floor's",
        )
    fix = "start the motion capture (vrpn_mocap), check the rigid body's name and pose_topics"
    if probe.link.mode == "bridge":
        fix += (", that the bridge config's allow.publishers has the topic and that the bridge was started with "
                "ROS_DISTRO set to the robots' distro")
    fix += f"; and that the robots' side runs mode {probe.link.mode} (under {other} its keys differ: none matches)"
    return Finding(f"pose robot{robot}", "PROBLEM", f"no pose on '{key}'{rejected}", fix)


def pose_findings(probe: Probe, config: EnvConfig, now: float) -> list[Finding]:
    """One row per robot's poses, or a problem each for missing, slow, stale or late poses and clocks apart."""
    stale_s = probe.link.stale_timeout_periods * config.dt
    out = []
    for i, stats in enumerate(probe.poses):
        s, item = stats.summary(now), f"pose robot{i}"
        rejected = f"; refused: {s['rejected']}" if s["rejected"] else ""
        if not s["poses"]:
            out.append(_no_poses(probe, i, stats.key, rejected))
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


def measured_state(probe: Probe) -> NDArray[np.float64] | None:
    """The system state ``(6,)`` from the robots' last poses the probe received, or None when one has none."""
    last = [p.last for p in probe.poses]
    if last[0] is None or last[1] is None:
        return None
    poses = [(p.x, p.y, p.yaw) for p in (last[0], last[1])]
    return state_from_chassis_poses(poses, (probe.link.leader_faces_backward, False))


def formation_finding(probe: Probe, scenario: Scenario, config: EnvConfig) -> tuple[Finding, dict[str, Any]]:
    """The measured formation against the scenario's queue, and its numbers (m, deg)."""
    state = measured_state(probe)
    if state is None:
        return Finding("formation", "PROBLEM", "not measured: a robot's poses are missing", "see its poses"), {}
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


def start_finding(probe: Probe, scenario: Scenario, config: EnvConfig) -> Finding | None:
    """Whether a reset could plan from where the robots stand (as ``reset`` does on the robots,
    :func:`~trolley_env.planning.starts.plan_from`): not within the goal's radius, and a path leads from
    there. ``None`` when a robot's poses are missing (the formation finding says so)."""
    state = measured_state(probe)
    if state is None:
        return None
    pose = model.system_pose(state)
    try:
        plan_from(scenario, (float(pose[0]), float(pose[1]), float(pose[2])), config)
    except PlanningError as err:
        return Finding("start", "PROBLEM", str(err), "drive the robots back to the scenario's start")
    return Finding("start", "ok", f"a path leads from where the robots stand to {scenario.name}'s goal")


def cmd_vel_out_of(entities: list[graph.Entity], route: graph.CmdVelRoute) -> graph.Entity | None:
    """The ``cmd_vel_out`` publisher of a node that receives ``route``, if the graph has one.

    ``diff_drive_controller`` publishes ``~/cmd_vel_out`` (``<node>/cmd_vel_out``) with
    ``publish_limited_velocity: true``; of a node's several (the emulator plays both robots' controllers in
    one node) the one that shares the longest prefix with the ``cmd_vel`` topic.
    """
    topic = route.topic.strip("/").split("/")
    best: tuple[tuple[bool, int], graph.Entity] | None = None
    for sub in route.matching:
        for pub in entities:
            if pub.kind != graph.PUBLISHER or (pub.zid, pub.node_id) != (sub.zid, sub.node_id) or pub.topic is None:
                continue
            if not pub.topic.endswith("/cmd_vel_out"):
                continue
            own = pub.topic == sub.node + "/cmd_vel_out"  # the subscribing node's own ~/cmd_vel_out first
            score = (own, len(os.path.commonprefix([topic, pub.topic.strip("/").split("/")])))
            if best is None or score > best[0]:
                best = (score, pub)
    return None if best is None else best[1]


def cmd_vel_findings(
    probe: Probe, entities: list[graph.Entity], routes: list[graph.CmdVelRoute], waited_s: float
) -> list[Finding]:
    """Per robot: who subscribes (rmw_zenoh's graph), whether a subscriber matches the publisher's key (the
    readiness criterion for delivery) and, for information only, whether its controller publishes cmd_vel_out."""
    link, out = probe.link, []
    for i in range(len(probe.publishers)):
        route = routes[i] if routes else None
        problem = route.problem(link, waited_s) if route is not None else None
        if route is not None:
            if problem:
                out.append(Finding(f"subscribers robot{i}", "PROBLEM", problem, route.fix(link)))
            else:
                subs = ", ".join(f"{s.node} [{s.qos}]" for s in route.matching)
                digest = graph.describe_hash(route.msgtype, route.type_hash)
                detail = f"{route.topic}: {subs} subscribe(s) with {route.msgtype} {digest}"
                out.append(Finding(f"subscribers robot{i}", "ok", detail))
        out.append(matching_finding(probe, i, route, problem is not None, waited_s))
        if route is not None and not problem:
            out.append(controller_finding(probe, i, cmd_vel_out_of(entities, route)))
    return out


def matching_finding(
    probe: Probe, robot: int, route: graph.CmdVelRoute | None, explained: bool, waited_s: float
) -> Finding:
    """``cmd_vel robotN``: whether a subscriber matches the publisher's key after ``waited_s`` (s).

    A problem unless matched; only ``info`` when the graph's row (``explained``) already names why not.
    """
    item, watch, link = f"cmd_vel robot{robot}", probe.matches[robot], probe.link
    if watch.matched:
        lost = f" (it lost its match {watch.losses} time(s) while the check ran)" if watch.losses else ""
        bridge = "the bridge's route, there while an allowed ROS node subscribes"
        who = bridge if route is None else f"see subscribers robot{robot}"
        detail = f"matched by a subscriber: '{watch.key}' ({who}): a twist published now is routed to it{lost}"
        return Finding(item, "ok", detail)
    if explained:
        return Finding(item, "info", f"not matched by any subscriber: '{watch.key}' (see subscribers robot{robot})")
    detail = f"not matched by any subscriber after {waited_s:.1f} s: nothing would receive '{watch.key}'"
    if route is None:
        fix = (
            "start the robot's controller (the bridge routes the topic only while a ROS node subscribes to it); "
            f"check that /{link.topic(link.cmd_vel_topics[robot])} is in the bridge config's allow.subscribers and "
            "the bridge's domain and namespace are the link's, and that the bridge was started with ROS_DISTRO set "
            "to the robots' distro"
        )
    else:
        subs = ", ".join(s.node for s in route.matching)
        detail += f", though the ROS graph shows {subs} subscribing (a liveliness token; no subscriber reaches here)"
        fix = (
            "the controller's graph token reached this router but no subscriber did: check the routers' configs "
            "for access control or filters on the key, that the robots' Zenoh speaks this one's (1.x), or "
            "restart the robot's controller"
        )
    return Finding(item, "PROBLEM", detail, fix)


def controller_finding(probe: Probe, robot: int, echo: graph.Entity | None) -> Finding:
    """``controller robotN`` (info, not a readiness criterion): whether the controller publishes ``cmd_vel_out``.

    ``diff_drive_controller`` publishes it on every update while active, command or not: it shows the
    controller alive, not that a twist of the check's (or the env's) arrived.
    """
    item = f"controller robot{robot}"
    if echo is None or echo.topic is None:
        why = "diff_drive_controller's publish_limited_velocity: true would show the controller alive"
        return Finding(item, "info", f"no cmd_vel_out of the subscribing node in the graph ({why})")
    seen = probe.cmd_vel_out.get(echo.topic, [])
    if len(seen) < 2:
        detail = (
            f"{echo.node} declares {echo.topic} but published {len(seen)} message(s) while the check listened: "
            "is the controller active? (ros2 control list_controllers)"
        )
        return Finding(item, "info", detail)
    rate = (len(seen) - 1) / (seen[-1] - seen[0]) if seen[-1] > seen[0] else math.inf
    detail = (
        f"{echo.node} publishes {echo.topic} at {rate:.0f} Hz: the controller is alive (it publishes on every "
        "update, command or not: this does not show that a twist arrived)"
    )
    return Finding(item, "info", detail)
