"""``--record DIR``: an evaluation run as one rosbag2 bag (MCAP storage), episode after episode.

:class:`BagRecorder` is the recorder :func:`~trolley_env.evaluation.episode.run_episode` reports to
(``begin`` after reset, ``step`` after every step, ``end`` with the episode's log); the bag itself, its
topics, types, QoS and frames and the project's message types are :mod:`trolley_env.real.bag`'s. The
topics are the link's (:class:`~trolley_env.real.config.LinkConfig`: the ``--link`` file on
``TrolleyQueueReal-v0``, ``configs/real_robot.yaml`` in the simulation). docs/recording.md says it all
with examples; in short:

* ``/trolley_env/events``: an ``EpisodeEvent`` ``START`` at reset and a ``TERMINATION`` after the last
  step (the env's termination reason, ``time_limit`` when truncated, success, steps, the backend's fault
  message); ``ABORTED`` when an exception stops the run inside an episode, ``FAILED`` when making the env
  or a reset raises (the ``BackendError``'s reason, e.g. ``link_lost``, ``no_pose``,
  ``type_hash_mismatch``, and its message): every run, a failed one too, leaves a complete bag;
* ``/trolley_env/path`` (``nav_msgs/msg/Path``) and ``/trolley_env/goal`` (``PoseStamped``), one each at reset;
* ``/robot{0,1}/cmd_vel`` and ``/vrpn_mocap/robot{0,1}/pose``: on a backend with a recording tap
  (:attr:`~trolley_env.real.backend.RealBackend.taps`: ``TrolleyQueueReal-v0``) the traffic as it went
  over the link: every twist the backend published, its payload as sent, the zero twists of ``stop()``,
  of each reset and of ``close()`` included, logged when it went out, and every readable pose it received,
  the motion capture's own payload (its stamps, its rate), logged when it was read. In the simulation the
  messages the same topics would carry: the measured chassis poses (``info["state"]``) at reset and after
  each step, and the command the env applied at each step (``info["command"]``), logged at the time of
  the measurement it answered (header stamp zero, as the link's twists);
* ``/trolley_env/queue`` (``PoseArray``): the trolleys' poses at reset and after every step, in the
  simulation (:func:`~trolley_env.real.bag.trolley_poses`: the plant's true poses); on the real robots, where
  only the robots are measured, ``/trolley_env/queue_estimated`` instead: the trolleys where the measured
  robot poses place them (:func:`~trolley_env.model.nominal_trolley_poses`, within ~1-2 cm in the simulation);
* ``/trolley_env/shield`` (``ShieldReport``), one per step, stamped with the measurement the command
  answered: from ``info["shield"]`` under a :class:`~trolley_env.wrappers.SafetyShield` (``source:
  shield``), else from the policy's own records when it filters its commands (``source: policy``).

Clock (log times and header stamps alike, ns): on ``TrolleyQueueReal-v0`` the wall clock (the clock of the
emulator's bag and of the motion capture's stamps); in the simulation each episode starts at the wall
clock of its reset (or :data:`EPISODE_GAP_S` after the previous episode's last message, if that is later:
a simulation runs faster than real time), its sim time added to it. Episodes go into one bag in time
order. Messages are kept in memory and written, sorted by time, when an episode ends and at :meth:`close`.
"""

from __future__ import annotations

import itertools
import threading
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from trolley_env import model
from trolley_env.evaluation.episode import EpisodeLog
from trolley_env.real import bag, wire
from trolley_env.real.config import POSE_TYPE, LinkConfig, load_link_config
from trolley_env.safety import SafetyConfig

#: time (s) between one episode's last message and the next episode's reset in a simulated run, at least
EPISODE_GAP_S = 1.0
_NS = 1_000_000_000


@dataclass
class _Episode:
    """What the recorder keeps of the episode under way; stamps in ns on the bag's clock."""

    index: int
    seed: int
    scenario: Any
    l_ref: float
    base_ns: int  #: the bag time of the env's time 0 (the simulation)
    last_ns: int  #: the latest measurement's stamp (the next command answers it)
    tapped: bool  #: the backend reports its link traffic (cmd_vel and poses are not synthesized)
    last_time_s: float = 0.0  #: the env's time of the latest measurement (s since reset)
    steps: int = 0
    shielded: bool = False  #: info["shield"] reports were recorded
    command_ns: list[int] = field(default_factory=list)
    commands: list[Any] = field(default_factory=list)  #: the commands the env applied ((4,) arrays)
    last_info: Mapping[str, Any] = field(default_factory=dict)
    policy: Any = None  #: the policy driving it (its own filter's records, when the episode is cut short)
    scale: Any = None  #: the env's command scale ``(4,)``


class BagRecorder:
    """Records the episodes of one run into the bag ``path`` (see the module docstring).

    Args:
        path: the bag directory: absent or empty (:func:`~trolley_env.real.bag.check_record_dir`).
        link: the link whose topics, types and ROS distribution the bag uses (None: ``configs/real_robot.yaml``).
        wall_clock: the run is on ``TrolleyQueueReal-v0``: stamp with the wall clock, and record the
            link's traffic from the :class:`~trolley_env.real.backend.RealBackend`'s taps (:meth:`attach`
            before the first reset records that reset's traffic too; :meth:`begin` attaches otherwise).

    Raises:
        ConfigError: ``path`` is not a usable bag directory.
    """

    def __init__(self, path: str | Path, link: LinkConfig | None = None, wall_clock: bool = False) -> None:
        self.link = link or load_link_config()
        clock = "wall_clock" if wall_clock else "sim_time"
        self.bag = bag.BagWriter(path, self.link, {bag.CLOCK_KEY: clock, "trolley_env.side": "env"})
        self.store = self.bag.store
        self.wall_clock = wall_clock
        self._faces = (self.link.leader_faces_backward, False)
        self._episode: _Episode | None = None
        self._episodes = 0
        self._next_ns = 0  # the earliest stamp of the next episode
        self._order = itertools.count()
        self._lock = threading.Lock()
        #: (stamp ns, order, full topic, type, CDR) not yet written
        self._pending: list[tuple[int, int, str, str, bytes]] = []
        self._closed = False
        self._taps: list[list[Any]] = []  # the backends' tap lists this recorder is in

    @property
    def path(self) -> Path:
        """The bag directory."""
        return self.bag.path

    # ------------------------------------------------------------------ the recorder protocol
    def attach(self, env: Any) -> bool:
        """Record the link traffic of ``env``'s backend from now on (a real run; before its first reset, so
        that reset's zero twists are in the bag); whether the backend has taps (the simulation has none)."""
        taps = getattr(env.unwrapped.backend, "taps", None) if self.wall_clock else None
        if taps is None:
            return False
        if self._on_link not in taps:
            taps.append(self._on_link)
            self._taps.append(taps)
        return True

    def begin(self, env: Any, info: Mapping[str, Any], seed: int, policy: Any = None) -> None:
        """After ``env.reset``: the START event, the plan, the goal, the first poses."""
        if self._episode is not None:
            self._abort("", "the next episode began before this one ended")
        tapped = self.attach(env)  # a no-op when the runner attached before the reset
        now_s = float(info["time"])
        start = max(time.time_ns(), self._next_ns)
        scenario = info["scenario"]
        l_ref = float(model.reference_distance(scenario.trolleys))
        base = start - round(now_s * _NS)
        ep = _Episode(self._episodes, int(seed), scenario, l_ref, base, start, tapped, now_s)
        self._episode, self._episodes = ep, self._episodes + 1
        ep.last_info, ep.policy = info, policy
        ep.scale = np.asarray(env.unwrapped.config.limits.command_scale, dtype=float)
        self._event(bag.EVENT_START, ep.last_ns)
        self._add_message(bag.PATH_TOPIC, bag.PATH_TYPE, bag.path_message(self.store, info["path"].poses, ep.last_ns))
        self._add_message(bag.GOAL_TOPIC, bag.GOAL_TYPE, bag.pose_stamped(self.store, scenario.goal, ep.last_ns))
        self._measurement(env, info, ep.last_ns)

    def step(self, env: Any, info: Mapping[str, Any]) -> None:
        """After ``env.step``: the command (at the previous measurement's time), the shield's report, the poses."""
        ep = self._require_episode()
        issued = ep.last_ns
        if not ep.tapped:
            self._commands(np.asarray(info["command"], dtype=float), issued)
        if "shield" in info:
            ep.shielded = True
            self._shield_report(issued, ep.steps, "shield", info["shield"])
        ep.command_ns.append(issued)
        ep.commands.append(np.asarray(info["command"], dtype=float))
        ep.steps += 1
        ep.last_time_s = float(info["time"])
        measured = time.time_ns() if self.wall_clock else ep.base_ns + round(ep.last_time_s * _NS)
        ep.last_ns = max(issued, measured)
        ep.last_info = info
        self._measurement(env, info, ep.last_ns)

    def end(self, log: EpisodeLog) -> None:
        """With the episode's log: the policy's filter reports (without a shield), the TERMINATION event."""
        ep = self._require_episode()
        if not ep.shielded:
            self._policy_reports(log.records, log.nominal, log.safety)
        self._finish(bag.EVENT_TERMINATION, log.termination, str(ep.last_info.get("fault", "")), log.success)

    def _abort(self, reason: str, detail: str) -> None:
        """End the open episode with an ABORTED event, after the filter reports of its steps so far (a policy
        with its own filter keeps them in its records; without a log, read from the policy itself)."""
        ep = self._require_episode()
        records = getattr(ep.policy, "episode_records", None)
        if not ep.shielded and records is not None:
            safety = getattr(ep.policy, "safety_config", None)
            self._policy_reports(records(), np.asarray(ep.commands).reshape(-1, 4), safety)
        self._finish(bag.EVENT_ABORTED, reason, detail)

    def close(self, error: BaseException | None = None) -> None:
        """Finish the bag (idempotent): an episode still open ends with an ABORTED event naming ``error``; an
        ``error`` outside an episode (making the env, a reset) is a FAILED event. The bag is complete
        (``metadata.yaml`` and the ``.mcap``) whatever happened; the caller re-raises ``error``."""
        if self._closed:
            return
        if error is not None:
            reason, detail = getattr(error, "reason", type(error).__name__), f"{type(error).__name__}: {error}"
            if self._episode is not None:
                self._abort(str(reason), detail)
            else:
                self._failed(str(reason), detail)
        elif self._episode is not None:
            self._abort("", "the recorder was closed inside the episode")
        with self._lock:
            self._closed = True
        for taps in self._taps:  # the backend may outlive the recorder
            if self._on_link in taps:
                taps.remove(self._on_link)
        self._taps.clear()
        self._flush()
        self.bag.close()

    # ------------------------------------------------------------------ the link's traffic
    def _on_link(self, topic: str, msgtype: str, cdr: bytes, log_ns: int) -> None:
        """The backend's tap (:data:`~trolley_env.real.backend.LinkTap`): a message that went over the link."""
        with self._lock:
            if not self._closed:
                self._pending.append((int(log_ns), next(self._order), bag.full_topic(self.link, topic), msgtype, cdr))

    # ------------------------------------------------------------------ messages
    def _require_episode(self) -> _Episode:
        if self._episode is None:
            raise RuntimeError("BagRecorder: step() or end() before begin()")
        return self._episode

    def _add(self, name: str, msgtype: str, cdr: bytes, stamp_ns: int) -> None:
        """Queue one message on topic ``name`` (without namespace) at ``stamp_ns``."""
        with self._lock:
            self._pending.append((int(stamp_ns), next(self._order), bag.full_topic(self.link, name), msgtype, cdr))

    def _add_message(self, name: str, msgtype: str, message: Any) -> None:
        stamp = message.header.stamp
        self._add(name, msgtype, bytes(self.store.serialize_cdr(message, msgtype)), stamp.sec * _NS + stamp.nanosec)

    def _measurement(self, env: Any, info: Mapping[str, Any], stamp_ns: int) -> None:
        """Both robots' measured chassis poses (unless the backend taps its own) and the queue's, at ``stamp_ns``."""
        ep = self._require_episode()
        if not ep.tapped:
            state = np.asarray(info["state"], dtype=float)
            for robot, topic in enumerate(self.link.pose_topics):
                x, y, theta = state[3 * robot : 3 * robot + 3]
                yaw, _, _ = model.travel_to_chassis(float(theta), 0.0, 0.0, self._faces[robot])
                self._add(topic, POSE_TYPE, wire.encode_pose(x, y, yaw, stamp_ns, self.link.ros_distro), stamp_ns)
        poses = bag.trolley_poses(env.unwrapped.backend, ep.scenario.trolleys)
        topic = bag.QUEUE_TOPIC
        if poses is None:  # only the robots are measured: the queue where their poses place it
            length = env.unwrapped.config.trolley.length
            poses = model.nominal_trolley_poses(info["state"], ep.scenario.trolleys, length)
            topic = bag.QUEUE_ESTIMATE_TOPIC
        self._add_message(topic, bag.QUEUE_TYPE, bag.pose_array(self.store, poses, stamp_ns))

    def _commands(self, command: np.ndarray, stamp_ns: int) -> None:
        """The travel-frame ``command`` (4,) (m/s, rad/s) as both robots' chassis twists, the link's bytes."""
        link = self.link
        for robot, topic in enumerate(link.cmd_vel_topics):
            _, linear, angular = model.travel_to_chassis(
                0.0, float(command[2 * robot]), float(command[2 * robot + 1]), self._faces[robot]
            )
            payload = wire.encode_twist(linear, angular, link.cmd_vel_type, link.ros_distro, link.cmd_vel_frame_id)
            self._add(topic, link.cmd_vel_type, payload, stamp_ns)

    def _shield_report(self, stamp_ns: int, step: int, source: str, report: Mapping[str, Any]) -> None:
        """One ``ShieldReport`` from a mapping with ``info["shield"]``'s keys (absent ones: nothing happened)."""
        ep = self._require_episode()
        u_nominal = np.asarray(report["u_nominal"], dtype=float).reshape(4)
        u_safe = np.asarray(report["u_safe"], dtype=float).reshape(4)
        message = self.store.types[bag.SHIELD_REPORT](
            header=bag.header(self.store, stamp_ns),
            episode=ep.index,
            step=step,
            source=source,
            intervened=bool(report.get("intervened", bool(np.any(u_safe != u_nominal)))),
            u_nominal=u_nominal,
            u_safe=u_safe,
            correction=float(report.get("correction", 0.0)),
            clf_active=bool(report.get("clf_active", False)),
            cbf_active=np.asarray(report.get("cbf_active", (False, False)), dtype=bool).reshape(2),
            feasible=bool(report.get("feasible", True)),
            infeasible=[str(r) for r in report.get("infeasible", ())],
        )
        self._add_message(bag.SHIELD_TOPIC, bag.SHIELD_REPORT, message)

    def _policy_reports(self, records: Mapping[str, Any], nominal: Any, safety: SafetyConfig | None) -> None:
        """``ShieldReport`` s from the policy's own records (``u_safe`` and, when kept, the stages' flags);
        ``nominal``: the commands before its filter when the records have no ``u_nominal``."""
        ep = self._require_episode()
        if "u_safe" not in records:
            return
        safe = np.asarray(records["u_safe"], dtype=float).reshape(-1, 4)
        nominal = np.asarray(records.get("u_nominal", nominal), dtype=float).reshape(-1, 4)
        scale = ep.scale
        stages = (("clf", safety is not None and safety.enable_clf), ("cbf", safety is not None and safety.enable_cbf))
        for k in range(min(len(safe), len(nominal), len(ep.command_ns))):
            infeasible = [s for s, on in stages if on and not records.get(f"{s}_feasible", np.ones(k + 1, bool))[k]]
            report = {
                "u_nominal": nominal[k],
                "u_safe": safe[k],
                "correction": float(np.linalg.norm((safe[k] - nominal[k]) / scale)),
                "feasible": not infeasible,
                "infeasible": infeasible,
                **{key: records[key][k] for key in ("clf_active", "cbf_active") if key in records},
            }
            self._shield_report(ep.command_ns[k], k, "policy", report)

    def _event(self, kind: int, stamp_ns: int, reason: str = "", detail: str = "", success: bool = False) -> None:
        """An ``EpisodeEvent`` of the episode under way (none: a FAILED one, its episode's fields unknown)."""
        ep = self._episode
        known = ep is not None and kind != bag.EVENT_FAILED
        message = self.store.types[bag.EPISODE_EVENT](
            header=bag.header(self.store, stamp_ns),
            kind=kind,
            episode=ep.index if known else self._episodes,
            seed=ep.seed if known else -1,
            scenario=str(ep.scenario.name) if known else "",
            trolleys=int(ep.scenario.trolleys) if known else 0,
            l_ref=ep.l_ref if known else 0.0,
            goal_radius=float(ep.scenario.goal_radius) if known else 0.0,
            reason=reason,
            success=bool(success),
            steps=ep.steps if known else 0,
            episode_time=ep.last_time_s if known else 0.0,
            detail=detail,
        )
        self._add_message(bag.EVENTS_TOPIC, bag.EPISODE_EVENT, message)

    def _latest_ns(self) -> int:
        """The latest stamp queued (0 when none)."""
        with self._lock:
            return max((stamp for stamp, *_ in self._pending), default=0)

    def _finish(self, kind: int, reason: str, detail: str, success: bool = False) -> None:
        """The episode's closing event (TERMINATION or ABORTED) after its last message; write what is queued."""
        self._require_episode()
        last = self._latest_ns()
        self._event(kind, last, reason, detail, success)
        self._episode = None
        self._next_ns = last + (1 if self.wall_clock else round(EPISODE_GAP_S * _NS))  # the wall clock as it is
        self._flush()
        self.bag.checkpoint()  # in the file now: a process killed later leaves it to bag_recover

    def _failed(self, reason: str, detail: str) -> None:
        """A FAILED event now (after everything queued): making the env or a reset raised."""
        self._event(bag.EVENT_FAILED, max(time.time_ns(), self._next_ns, self._latest_ns()), reason, detail)
        self._flush()
        self.bag.checkpoint()

    def _flush(self) -> None:
        """Write every queued message, in time order."""
        with self._lock:
            pending, self._pending = sorted(self._pending), []
        for stamp, _, topic, msgtype, cdr in pending:
            self.bag.write_cdr(topic, msgtype, cdr, stamp)
