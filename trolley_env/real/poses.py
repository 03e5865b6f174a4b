"""The real link's pose intake: each robot's freshest mocap pose, its arrival, and the samples rejected.

A pose is fresh while a pose with a newer stamp came from its robot within ``stale_timeout_s``; a sample
that cannot be read, whose stamp goes backwards or that is tilted from the world's z axis (a motion capture
streaming another up axis) is rejected and counted per robot and reason. When a
robot's poses stop, :meth:`PoseIntake.poses` raises ``stale_pose``; when they still come but are all
rejected, ``rejected_pose``. :class:`~trolley_env.real.backend.RealBackend` reads it before each publish
and while it waits out the control period.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import zenoh

from trolley_env.backends.base import BackendError
from trolley_env.real import wire
from trolley_env.real.config import POSE_TYPE, LinkConfig

#: why a pose sample is rejected, and how the errors explain it
REJECT_REASONS = {
    "bad_attachment": "they carry no valid rmw_zenoh attachment",
    "undecodable": "their payload is not a CDR PoseStamped with finite numbers",
    "backwards": "their stamps went backwards, older than the robot's last accepted pose",
    "tilted": "they are tilted from the world's z axis by more than the link's max_pose_tilt_deg: the motion "
    "capture streams another up axis than z (set it to Z-up: Motive's streaming settings, Up Axis)",
}


@dataclass(frozen=True)
class FreshPose:
    """The latest pose of one robot and when (monotonic s) it arrived, as :meth:`PoseIntake.read` dates it."""

    pose: wire.PlanarPose
    received: float


@dataclass
class Rejections:
    """Pose samples of one robot rejected since its last accepted pose: count and last detail per reason."""

    counts: dict[str, int] = dataclasses.field(default_factory=dict)
    details: dict[str, str] = dataclasses.field(default_factory=dict)
    #: the earliest the latest one can have arrived (monotonic s): the read before the one that rejected it
    last_s: float = -math.inf

    def still_coming(self, now: float, window_s: float) -> bool:
        """Whether samples were rejected within ``window_s`` (s) before ``now`` (monotonic s): the robot's
        poses still arrive, and are refused, rather than having stopped."""
        return bool(self.counts) and now - self.last_s <= window_s

    def note(self, robot: int) -> str:
        """``"; N poses of robot i were rejected ...: why"`` for an error message ("" when none were)."""
        total = sum(self.counts.values())
        if not total:
            return ""
        why = ", ".join(
            f"{REJECT_REASONS[reason]} ({n}; last: {self.details[reason]})" for reason, n in sorted(self.counts.items())
        )
        return f"; {total} poses of robot {robot} were rejected since its last accepted one: {why}"


class PoseIntake:
    """Both robots' pose subscribers and what came through them (times on the monotonic clock, s).

    Args:
        session: the open Zenoh session.
        link: the link config (pose topics, attachment rules, ROS distribution).
        stale_timeout_s: no newer pose of a robot for longer than this: stale (s).
        buffer: samples a subscriber keeps between two reads (the oldest are dropped).
        tap: told ``(robot, payload)`` of every sample read that is a readable ``PoseStamped``, before its
            stamp is judged (the backend's recording tap).
    """

    def __init__(
        self, session: zenoh.Session, link: LinkConfig, stale_timeout_s: float, buffer: int,
        tap: Callable[[int, bytes], None],
    ) -> None:
        self.link, self.stale_timeout_s, self._tap = link, stale_timeout_s, tap
        self.keys = [wire.topic_key(link, t, POSE_TYPE, any_hash=True) for t in link.pose_topics]
        # channels read by this thread, not callbacks: zenoh runs Python callbacks on non-daemon threads,
        # which would keep the interpreter from ever reaching the backend's atexit stop
        self.subscribers = [session.declare_subscriber(key, zenoh.handlers.RingChannel(buffer)) for key in self.keys]
        self.fresh: list[FreshPose | None] = [None, None]  #: each robot's latest accepted pose
        self.rejected = [0, 0]  #: pose samples rejected per robot, all reasons together
        #: pose samples rejected per robot and reason (the keys of :data:`REJECT_REASONS`)
        self.rejected_by_reason = [dict.fromkeys(REJECT_REASONS, 0) for _ in range(2)]
        self.recent = [Rejections(), Rejections()]  #: since each robot's last accepted pose
        self._last_read = time.monotonic()  # no sample can have arrived before the subscribers exist

    def read(self) -> None:
        """Take the buffered pose samples; keep each robot's newest valid one.

        A pose with a newer stamp than the robot's last accepted one is accepted; one with the same
        stamp is not new (a frozen tracker repeating itself: the pose goes stale); one with an older
        stamp, or one that cannot be read, is rejected and counted. A sample arrived at some time
        between the previous read and now, and samples wait in the buffer while the caller computes
        its next command, so the arrival is dated from the stamps: the previous accepted pose's
        arrival plus the stamps' difference, kept within [previous read, now] (a robot's first pose:
        the previous read). A pose buffered long before a late read is thus not taken for a fresh
        one; during the waits of ``step`` (a read every 5 ms) the date is the arrival within 5 ms.
        """
        now = time.monotonic()
        since, self._last_read = self._last_read, now
        for robot, subscriber in enumerate(self.subscribers):
            while (sample := subscriber.try_recv()) is not None:
                self._take(robot, sample, since, now)

    def restart(self) -> None:
        """Begin a new episode's intake (:meth:`RealBackend.reset`): take the buffered samples, then forget each
        robot's last accepted pose and its rejections, so this episode's poses are judged against each other only.

        Without it, a mocap clock stepped back (an NTP step, a restarted tracker) during or between episodes
        left every later pose older than the last one accepted: rejected as going backwards, and every reset
        of the env failing with ``no_pose`` while the poses kept coming. The first pose after this is dated at
        this read, the earliest it can have arrived.
        """
        self.read()
        self.fresh = [None, None]
        self.recent = [Rejections(), Rejections()]

    def _take(self, robot: int, sample: zenoh.Sample, since: float, now: float) -> None:
        """Accept or reject one pose ``sample`` of ``robot`` read at ``now``, the previous read at ``since`` (s)."""
        try:
            payload = wire.sample_payload(sample, self.link)
        except ValueError as err:
            self._reject(robot, "bad_attachment", str(err), since)
            return
        try:
            pose = wire.decode_pose(payload, self.link.ros_distro)
        except ValueError as err:
            self._reject(robot, "undecodable", str(err), since)
            return
        self._tap(robot, payload)  # every readable pose, the ones whose stamps go backwards too
        if self.link.pose_tilted(pose.tilt):
            self._reject(robot, "tilted", f"tilted {math.degrees(pose.tilt):.0f} deg from the z axis", since)
            return
        last = self.fresh[robot]
        if last is None:  # the first pose: dated at the earliest it can have arrived
            self.fresh[robot] = FreshPose(pose, since)
        elif pose.stamp > last.pose.stamp:
            arrived = min(now, max(since, last.received + (pose.stamp - last.pose.stamp)))
            self.fresh[robot] = FreshPose(pose, arrived)
        elif pose.stamp < last.pose.stamp:
            detail = f"stamp {pose.stamp:.6f} s after {last.pose.stamp:.6f} s was accepted"
            self._reject(robot, "backwards", detail, since)
            return
        else:
            return  # the same stamp again: not new, not rejected
        self.recent[robot] = Rejections()

    def _reject(self, robot: int, reason: str, detail: str, arrived: float) -> None:
        """Count a rejected pose sample of ``robot`` (``reason`` a key of :data:`REJECT_REASONS`) that arrived
        at ``arrived`` (monotonic s) or later."""
        self.rejected[robot] += 1
        self.rejected_by_reason[robot][reason] += 1
        recent = self.recent[robot]
        recent.counts[reason] = recent.counts.get(reason, 0) + 1
        recent.details[reason] = detail
        recent.last_s = arrived

    def poses(self, since: float | None = None) -> tuple[list[FreshPose], list[float]]:
        """Both robots' freshest poses and their ages (s); BackendError when one is missing or stale.

        The reason is ``rejected_pose`` when the robot's poses still come but are rejected (stamps
        going backwards, undecodable, bad attachment; the latest rejected within half the stale
        timeout), ``stale_pose`` when they stopped coming or repeat their stamp; either message
        counts the rejections since the robot's last accepted pose and says why.
        """
        self.read()
        now = time.monotonic()
        fresh = list(self.fresh)
        ages = [
            math.inf if f is None or (since is not None and f.received < since) else now - f.received for f in fresh
        ]
        for i, age in enumerate(ages):
            if age > self.stale_timeout_s:
                recent = self.recent[i]
                # still coming: rejected within half the timeout (1.5 periods by default, >= 1 pose at the
                # control rate); one bad sample before the mocap died is a stale pose with a rejection noted
                rejected = recent.still_coming(now, self.stale_timeout_s / 2)
                what = "rejected poses" if rejected else "stale pose"
                coming = ": its poses kept coming but were rejected" if rejected else ""
                raise BackendError(
                    f"{what}: no fresh pose of robot {i} on '{self.keys[i]}' for {age:.3f} s "
                    f"(timeout {self.stale_timeout_s:.3f} s){coming}{recent.note(i)}",
                    "rejected_pose" if rejected else "stale_pose",
                )
        return [f for f in fresh if f is not None], ages
