"""The preflight check: what a lab needs to know before it presses go.

    python -m trolley_env.real.check --link FILE [--scenario NAME] [--json FILE] [--env-config FILE]
        [--sample-s S]

It connects as the env would (a Zenoh client of ``link.endpoint`` with the env's keys and QoS; under
``rmw_zenoh`` its own node ``/trolley_env_check`` in the ROS graph), listens ``--sample-s`` seconds
(2 by default) and prints one table (:mod:`trolley_env.real.preflight` measures it):

* ``link``: the mode and the endpoint reached (the router's Zenoh id);
* ``ros graph`` (rmw_zenoh): the nodes it sees;
* ``pose robotN``: the pose topic's rate, the age of the last pose, its latency (arrival on this
  machine's clock minus the stamp) and the clock offset that implies;
* ``formation``: ``L`` against ``L_ref`` of the scenario's queue, both steering angles;
* ``start``: whether a reset could plan from where the robots stand (not within the goal's radius,
  a path from there), as ``reset`` does;
* ``subscribers robotN`` (rmw_zenoh): who subscribes to the ``cmd_vel`` topic in the ROS graph,
  with which type and type hash;
* ``cmd_vel robotN``: whether Zenoh's matching status shows a subscriber for the env's ``cmd_vel``
  key (the robot's controller under rmw_zenoh, the bridge's route under the bridge): "matched by
  a subscriber", or a problem saying what to do. This is what shows a twist can be delivered;
* ``controller robotN`` (rmw_zenoh, info only): whether the subscribing node publishes
  ``cmd_vel_out`` and how often. ``diff_drive_controller`` publishes it on every update, command
  or not: it shows the controller alive, not that a twist arrived, and does not count for readiness.

The exit status is 0 only when everything is ready; 1 when it is not, after the list of problems,
each with what to do about it; 2 for bad input. It never moves the robots: the only twists it
sends are zeros (when it closes). ``--json FILE`` writes the same as one JSON object: always ``ready``,
``findings`` and ``problems``; once the link is up also ``poses``, ``formation`` and ``matching``, and under
``rmw_zenoh`` ``graph``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any

from trolley_env.config import ConfigError, EnvConfig, load_config
from trolley_env.files import check_output_paths, write_json
from trolley_env.real import graph
from trolley_env.real.config import LinkConfig, load_link_config
from trolley_env.real.preflight import Finding, cmd_vel_findings, formation_finding, pose_findings, start_finding
from trolley_env.real.probe import Probe
from trolley_env.scenarios import Scenario, load_scenario

#: how long the check listens to the poses by default (s)
SAMPLE_S = 2.0


def _graph_data(entities: list[graph.Entity], routes: list[graph.CmdVelRoute], own: str) -> dict[str, Any]:
    """The ROS graph as the report's JSON has it: node names and each cmd_vel topic's subscriptions."""
    nodes = sorted({e.node for e in entities if e.kind == graph.NODE and e.zid != own})
    cmd_vel = [
        {
            "topic": r.topic,
            "msgtype": r.msgtype,
            "type_hash": r.type_hash,
            "subscriptions": [
                {"node": s.node, "msgtype": s.msgtype, "type_hash": s.type_hash, "qos": str(s.qos)}
                for s in r.subscriptions
            ],
        }
        for r in routes
    ]
    return {"nodes": nodes, "cmd_vel": cmd_vel}


def _connected_findings(
    probe: Probe, scenario: Scenario, config: EnvConfig, sample_s: float, report: dict[str, Any]
) -> list[Finding]:
    """Everything the check measures once connected; fills ``report``'s graph, poses and formation."""
    link, began = probe.link, time.monotonic()
    findings = [Finding("link", "ok", f"{link.mode} via {link.endpoint}, router {probe.router() or '?'}")]
    probe.listen(sample_s)
    now = time.monotonic()
    entities: list[graph.Entity] = []
    routes: list[graph.CmdVelRoute] = []
    if link.mode == "rmw_zenoh":
        routes = graph.wait_for_cmd_vel_subscribers(probe.session, link, max(0.0, link.connect_timeout_s - sample_s))
        entities = graph.read_graph(probe.session, link.domain_id)
        report["graph"] = _graph_data(entities, routes, str(probe.session.zid()))
        nodes = report["graph"]["nodes"]
        seen = f"{len(nodes)} node(s) in domain {link.domain_id}: {', '.join(nodes)}" if nodes else "no ROS node"
        findings.append(Finding("ros graph", "info", seen))
    findings += pose_findings(probe, config, now)
    report["poses"] = [p.summary(now) for p in probe.poses]
    formation, report["formation"] = formation_finding(probe, scenario, config)
    findings.append(formation)
    if (start := start_finding(probe, scenario, config)) is not None:
        findings.append(start)
    probe.listen(max(0.0, link.connect_timeout_s - (time.monotonic() - began)), until_matched=True)
    report["matching"] = [
        {"key": w.key, "matched": w.matched, "matched_after_s": w.matched_after_s, "losses": w.losses}
        for w in probe.matches
    ]
    findings += cmd_vel_findings(probe, entities, routes, time.monotonic() - began)
    return findings


def run_check(link: LinkConfig, scenario: Scenario, config: EnvConfig, sample_s: float = SAMPLE_S) -> dict[str, Any]:
    """Connect as the env would, measure, and return the report (``ready``, ``findings``, ``problems``, ...)."""
    report: dict[str, Any] = {
        "mode": link.mode,
        "endpoint": link.endpoint,
        "ros_distro": link.ros_distro,
        "scenario": scenario.name,
        "trolleys": scenario.trolleys,
    }
    try:
        probe = Probe(link)
    except ConnectionError as err:
        fix = (
            "start what listens there (zenoh-bridge-ros2dds -c configs/zenoh_bridge_ros2dds.json5, rmw_zenohd, "
            "or python -m trolley_env.real.emulator), or fix endpoint in the link file"
        )
        findings = [Finding("link", "PROBLEM", f"{err} within {link.connect_timeout_s} s", fix)]
    else:
        try:
            findings = _connected_findings(probe, scenario, config, sample_s, report)
        finally:
            probe.close()
    report["findings"] = [asdict(f) for f in findings]
    report["problems"] = [asdict(f) for f in findings if f.status == "PROBLEM"]
    report["ready"] = not report["problems"]
    return report


def format_report(report: dict[str, Any]) -> str:
    """The report as the table the CLI prints, then READY or the numbered problems with what to do."""
    head = (
        f"preflight check: mode {report['mode']}, endpoint {report['endpoint']}, ros_distro "
        f"{report['ros_distro']}, scenario {report['scenario']} ({report['trolleys']} trolleys)"
    )
    width = max(len("ITEM"), *(len(f["item"]) for f in report["findings"]))
    lines = [head, f"{'ITEM':<{width}}  {'STATUS':<7}  DETAIL"]
    lines += [f"{f['item']:<{width}}  {f['status']:<7}  {f['detail']}" for f in report["findings"]]
    problems = report["problems"]
    if not problems:
        graph_checked = "the ROS graph, " if report["mode"] == "rmw_zenoh" else ""
        lines.append(
            f"READY: the link, {graph_checked}cmd_vel matched by a subscriber, the poses, the formation and the start"
        )
    else:
        lines.append(f"NOT READY: {len(problems)} problem(s)")
        for n, p in enumerate(problems, 1):
            lines += [f"  {n}. {p['item']}: {p['detail']}", f"     what to do: {p['fix']}"]
    return "\n".join(lines)


def _json_safe(value: Any) -> Any:
    """``value`` with inf and NaN as None (JSON has neither)."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    return value


def build_parser() -> argparse.ArgumentParser:
    """The CLI's argument parser."""
    parser = argparse.ArgumentParser(prog="python -m trolley_env.real.check", description=__doc__.splitlines()[0])
    parser.add_argument("--link", metavar="FILE", required=True, help="the link YAML the env will run with")
    parser.add_argument("--scenario", default="straight", help="built-in name or YAML file: its queue's L_ref")
    parser.add_argument("--json", metavar="FILE", help="also write the report as JSON")
    parser.add_argument("--env-config", metavar="FILE", help="environment YAML (control rate, termination limits)")
    parser.add_argument("--sample-s", type=float, default=SAMPLE_S, metavar="S", help="how long to listen (s)")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """The CLI; returns 0 when ready, 1 when not, 2 for bad input, 130 when stopped by Ctrl-C (the probe closed:
    zero twists sent, its node withdrawn; an earlier ``--json`` file kept)."""
    args = build_parser().parse_args(argv)
    try:
        if not (math.isfinite(args.sample_s) and args.sample_s > 0):
            raise ConfigError(f"--sample-s: must be a number > 0, got {args.sample_s!r}")
        link, scenario, config = load_link_config(args.link), load_scenario(args.scenario), load_config(args.env_config)
        check_output_paths(args.json, None)  # before the check runs, so its report is not lost
    except (ConfigError, ValueError, OSError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    try:
        report = run_check(link, scenario, config, args.sample_s)
    except KeyboardInterrupt:
        print("\nstopped: nothing reported", file=sys.stderr)
        return 130
    print(format_report(report), flush=True)
    if args.json:
        try:
            write_json(Path(args.json), json.dumps(_json_safe(report), indent=2))
        except OSError as err:
            print(f"error: {err}", file=sys.stderr)
            return 2
    return 0 if report["ready"] else 1


if __name__ == "__main__":
    sys.exit(main())
