"""The preflight check's side of the link (:mod:`trolley_env.real.check`): :class:`Probe`, a client of the
link's endpoint with the env's keys and QoS, its own ROS node under rmw_zenoh, and zero twists only, and what it
records while it listens: a :class:`PoseStats` per robot's pose topic and a :class:`MatchWatch` per ``cmd_vel``
publisher (:mod:`trolley_env.real.preflight` turns them into the check's findings).
"""

from __future__ import annotations

import dataclasses
import math
import statistics
import time
from dataclasses import dataclass, field
from typing import Any

import zenoh

from trolley_env.config import ConfigError
from trolley_env.real import graph, qos, wire
from trolley_env.real.config import MODES, POSE_TYPE, LinkConfig

#: the check's ROS node name in rmw_zenoh's graph (the env's is ``trolley_env``)
NODE_NAME = "trolley_env_check"
_POLL_S = 0.005
#: the key of every ``cmd_vel_out`` under rmw_zenoh, after the domain id: ``<topic>/<dds type>/<type hash>``
_CMD_VEL_OUT = "**/cmd_vel_out/*/*"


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
        """Accept or refuse one pose sample as the env does (attachment, CDR, tilt, stamps going forward)."""
        arrived, wall = time.monotonic(), time.time()
        try:
            pose = wire.decode_pose(wire.sample_payload(sample, link), link.ros_distro)
        except ValueError as err:
            self._refuse("bad_attachment" if "attachment" in str(err) else "undecodable")
            return
        if link.pose_tilted(pose.tilt):
            self._refuse("tilted")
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


@dataclass
class MatchWatch:
    """Whether a subscriber on the Zenoh network matches one ``cmd_vel`` publisher's key, as polled (times in s).

    ``matched`` is Zenoh's matching status at the last poll; ``matched_after_s`` how long after the
    publisher was declared it was first seen matched (None: never); ``losses`` how often it went
    from matched to unmatched (a controller or a route that went away).
    """

    key: str
    declared: float  #: monotonic time the publisher was declared
    matched: bool = False
    matched_after_s: float | None = None
    losses: int = 0

    def update(self, matched: bool, now: float) -> None:
        """Record the matching status ``matched`` polled at monotonic ``now``."""
        if matched and self.matched_after_s is None:
            self.matched_after_s = now - self.declared
        self.losses += int(self.matched and not matched)
        self.matched = matched


class Probe:
    """The check's side of the link: a client of ``link.endpoint`` with the env's keys and QoS.

    :meth:`listen` fills ``poses`` (a :class:`PoseStats` per robot), ``matches`` (a :class:`MatchWatch`
    per ``cmd_vel`` publisher) and, under rmw_zenoh, ``cmd_vel_out`` (arrivals per controller topic).

    Raises:
        ConnectionError: nothing listens on the endpoint within ``link.connect_timeout_s``.
    """

    def __init__(self, link: LinkConfig) -> None:
        self.link = link
        self.session = wire.open_session(link.endpoint, listen=False, timeout_s=link.connect_timeout_s)
        self.tokens = graph.GraphTokens(self.session, link, NODE_NAME)
        topics, msgtype, declared = link.cmd_vel_topics, link.cmd_vel_type, time.monotonic()
        gids = [self.tokens.publisher(t, msgtype, qos.CMD_VEL_PUBLISHER) for t in topics]
        self.publishers = [wire.TopicPublisher(self.session, link, t, msgtype, g) for t, g in zip(topics, gids)]
        self.poses = [PoseStats(wire.topic_key(link, t, POSE_TYPE, any_hash=True)) for t in link.pose_topics]
        ring = qos.POSE_SUBSCRIPTION.depth
        self._subs = [self.session.declare_subscriber(p.key, zenoh.handlers.RingChannel(ring)) for p in self.poses]
        for topic in link.pose_topics:
            self.tokens.subscription(topic, POSE_TYPE, qos.POSE_SUBSCRIPTION)
        self.matches = [MatchWatch(p.key, declared) for p in self.publishers]
        #: poses per robot on the other link mode's keys (a link file set to the wrong mode sees them only there)
        self.other_mode, self.other_keys = _other_mode_keys(link)
        self.other_poses = [0] * len(self.other_keys)
        self._other_subs = [self.session.declare_subscriber(k, zenoh.handlers.RingChannel(ring)) for k in self.other_keys]
        #: arrival times (monotonic s) of ``cmd_vel_out`` messages per ROS topic (rmw_zenoh only)
        self.cmd_vel_out: dict[str, list[float]] = {}
        self._out_sub = (
            self.session.declare_subscriber(f"{link.domain_id}/{_CMD_VEL_OUT}", zenoh.handlers.RingChannel(ring))
            if link.mode == "rmw_zenoh"
            else None
        )

    def router(self) -> str:
        """The Zenoh id of the router this session reached ("" if none)."""
        routers = list(self.session.info.routers_zid())
        return str(routers[0]) if routers else ""

    def listen(self, duration_s: float, until_matched: bool = False) -> None:
        """Read the pose and ``cmd_vel_out`` subscribers and poll the matching status every 5 ms for
        ``duration_s`` (s), or until every ``cmd_vel`` publisher is matched when ``until_matched``."""
        end = time.monotonic() + duration_s
        while (now := time.monotonic()) < end:
            for stats, sub in zip(self.poses, self._subs):
                while (sample := sub.try_recv()) is not None:
                    stats.take(sample, self.link)
            for i, sub in enumerate(self._other_subs):
                while sub.try_recv() is not None:
                    self.other_poses[i] += 1
            while self._out_sub is not None and (sample := self._out_sub.try_recv()) is not None:
                parts = str(sample.key_expr).split("/")
                self.cmd_vel_out.setdefault("/" + "/".join(parts[1:-2]), []).append(now)
            for watch, publisher in zip(self.matches, self.publishers):
                watch.update(publisher.matched, now)
            if until_matched and all(w.matched for w in self.matches):
                return
            time.sleep(_POLL_S)

    def zero_twist(self, robot: int) -> None:
        """Publish a zero twist to ``robot``: the only command the check ever sends."""
        link = self.link
        payload = wire.encode_twist(0.0, 0.0, link.cmd_vel_type, link.ros_distro, link.cmd_vel_frame_id)
        self.publishers[robot].put(payload, time.time_ns())

    def close(self) -> None:
        """Send zero twists, withdraw the node from the graph and close the session (never raises)."""
        try:
            for robot in range(len(self.publishers)):
                self.zero_twist(robot)
            self.tokens.undeclare()
        finally:
            self.session.close()


def _other_mode_keys(link: LinkConfig) -> tuple[str, list[str]]:
    """The other link mode and its pose keys for ``link``'s pose topics (none where that mode cannot be:
    rmw_zenoh has no Iron release)."""
    other = MODES[1 - MODES.index(link.mode)]
    try:
        twin = dataclasses.replace(link, mode=other)
    except ConfigError:
        return other, []
    return other, [wire.topic_key(twin, t, POSE_TYPE, any_hash=True) for t in link.pose_topics]
