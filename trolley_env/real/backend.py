"""The real-robot backend: twists out and mocap poses in over Zenoh, behind ``TrolleyQueueReal-v0``.

Each ``step`` clamps the travel-frame command to the limits, converts it to each robot's chassis
twist (the leader faces backward: forward travel is a negative ``linear.x``), publishes both, waits
out the control period on the monotonic clock and reads the freshest poses. Velocities are the
filtered pose differences of :mod:`trolley_env.velocity` (motion capture gives none). Collisions are
predicted from the measured system pose: the planner's footprint check against the scenario's map,
with the footprint inflated by ``link.collision_margin`` (5 cm) instead of the planner's 15 cm, so
the episode ends as ``collision`` before contact where the map is right.

Safety: every command is finite and clamped before it is encoded, and it goes out only after the
link and both robots' poses were found fresh at that moment: no command goes out on stale poses.
A pose is stale when no pose with a newer stamp came from its robot for more than
``link.stale_timeout_periods`` control periods (3 x 0.1 s = 0.3 s with ``configs/real_robot.yaml``
and ``control_hz: 10``). Freshness is checked before each publish and at the end of each control
period, so with back-to-back steps the robots get zero twists 3 to 4 periods (0.3 to 0.4 s) after
the last fresh pose, not at once. A lost link, an exception in ``step``, ``stop()``, ``close()``
and interpreter exit publish zero twists at once; ``stop()`` zeroes each robot on its own, so a
failing publisher of one robot does not keep the other from stopping. Poses that cannot be read or
whose stamps go backwards are rejected and counted per robot and reason (``rejected_by_reason``);
when a robot's poses still come but are all rejected, the episode ends as ``rejected_pose`` (not
``stale_pose``, which is for poses that stopped or repeat their stamp), and either error says how
many were rejected and why. Nothing republishes a command on its own, so a
stalled process lets the robots' ``cmd_vel`` timeout stop them. Under rmw_zenoh, ``reset`` fails
unless the robots' ROS graph shows a subscription to each ``cmd_vel`` topic with the env's type hash.
"""

from __future__ import annotations

import atexit
import contextlib
import dataclasses
import time
import weakref
from collections.abc import Callable
from typing import Any

import numpy as np
import zenoh
from numpy.typing import NDArray

from trolley_env import model
from trolley_env.backends.base import BackendError, Measurement
from trolley_env.config import EnvConfig
from trolley_env.planning import build_map
from trolley_env.real import graph, live, qos, wire
from trolley_env.real.config import POSE_TYPE, LinkConfig
from trolley_env.real.poses import FreshPose, PoseIntake
from trolley_env.scenarios import Scenario
from trolley_env.velocity import PoseVelocityEstimator, state_from_chassis_poses

FloatArray = NDArray[np.float64]
#: how often reset and step read the pose subscribers while they wait (s)
_POLL_S = 0.005
#: samples a pose subscriber buffers between two reads (the oldest are dropped), as its token says
_BUFFER = qos.POSE_SUBSCRIPTION.depth
#: the env's ROS node name in rmw_zenoh's graph
NODE_NAME = "trolley_env"
#: ``tap(topic, msgtype, cdr, log_ns)``: a message that went over the link: ``topic`` the link's name
#: (no namespace), its CDR payload as sent or received, and the wall clock (ns) when it was sent or read;
#: a recorder appends one to :attr:`RealBackend.taps` (:mod:`trolley_env.evaluation.recording`)
LinkTap = Callable[[str, str, bytes, int], None]


class RealBackend:
    """Two robots over a Zenoh link (:class:`~trolley_env.real.config.LinkConfig`); cannot place them.

    Args:
        config: the env config (control rate, limits, termination thresholds, velocity filter, planner footprint).
        link: the link config.

    Raises:
        BackendError: (reason ``link_lost``) nothing listens on ``link.endpoint`` within ``link.connect_timeout_s``.
    """

    can_place = False  #: real robots are not teleported: reset measures where they are

    def __init__(self, config: EnvConfig, link: LinkConfig) -> None:
        self.config, self.link = config, link
        #: the env refuses every action but a certified Command (link ``require_certified``)
        self.requires_certified = link.require_certified
        self._session: zenoh.Session | None = None  # first, so close() works if connecting fails
        self._plan: live.PlanPublisher | None = None
        self._queue: live.QueuePublisher | None = None
        self._trolleys = 0  # the episode's queue, set at reset
        self.taps: list[LinkTap] = []  #: told every twist sent and every readable pose read (recording)
        self.stale_timeout_s = link.stale_timeout_periods * config.dt  #: no fresh pose for this long: stop (s)
        self._faces = (link.leader_faces_backward, False)
        self._estimator = PoseVelocityEstimator(config.observation.velocity_filter_tau_s)
        self._map: Any = None
        self._t0 = 0.0
        self._deadline: float | None = None
        try:
            self._session = wire.open_session(link.endpoint, listen=False, timeout_s=link.connect_timeout_s)
        except ConnectionError as err:
            raise BackendError(f"{err} (is the bridge, rmw_zenohd or the emulator running?)", "link_lost") from None
        self._graph = graph.GraphTokens(self._session, link, NODE_NAME)  # rmw_zenoh: in `ros2 topic list`
        topics, msgtype = link.cmd_vel_topics, link.cmd_vel_type
        gids = [self._graph.publisher(t, msgtype, qos.CMD_VEL_PUBLISHER) for t in topics]
        # each with the GID of its token, as rmw_zenoh's attachments carry it
        self._publishers = [wire.TopicPublisher(self._session, link, t, msgtype, g) for t, g in zip(topics, gids)]
        #: the poses as they come (:class:`~trolley_env.real.poses.PoseIntake`: freshness, rejections)
        self.intake = PoseIntake(self._session, link, self.stale_timeout_s, _BUFFER, self._tap_pose)
        for topic in link.pose_topics:
            self._graph.subscription(topic, POSE_TYPE, qos.POSE_SUBSCRIPTION)
        self._plan = live.PlanPublisher(self._session, link, self._graph) if link.publish_plan else None
        if link.publish_queue:
            self._queue = live.QueuePublisher(self._session, link, self._graph, config.trolley.length)
        atexit.register(_close_at_exit, weakref.ref(self))

    # ------------------------------------------------------------------ receiving
    @property
    def rejected(self) -> list[int]:
        """Pose samples rejected per robot, all reasons together."""
        return self.intake.rejected

    @property
    def rejected_by_reason(self) -> list[dict[str, int]]:
        """Pose samples rejected per robot and reason (the keys of :data:`~trolley_env.real.poses.REJECT_REASONS`)."""
        return self.intake.rejected_by_reason

    def _wait_until(self, deadline: float) -> None:
        """Sleep until ``deadline`` (monotonic s), reading the poses every few ms (their arrival times)."""
        while (left := deadline - time.monotonic()) > 0:
            time.sleep(min(left, _POLL_S))
            self.intake.read()

    def _state(self, fresh: list[FreshPose]) -> tuple[FloatArray, FloatArray]:
        """Travel-frame state (6,) and pose stamps (2,) s."""
        poses = [(f.pose.x, f.pose.y, f.pose.yaw) for f in fresh]
        return state_from_chassis_poses(poses, self._faces), np.array([f.pose.stamp for f in fresh])

    def _check_link(self) -> None:
        """BackendError ``link_lost`` when the Zenoh router is gone (``closed`` once closed)."""
        session = self._require_open()
        if not wire.connected(session):
            raise BackendError(f"link lost: no Zenoh router on {self.link.endpoint} any more", "link_lost")

    # ------------------------------------------------------------------ sending
    def _publish(self, u: FloatArray) -> None:
        """Publish the travel-frame command ``u`` (4,), already finite and clamped, as two chassis twists."""
        stamp = time.time_ns()
        for robot in range(len(self._publishers)):
            self._publish_robot(robot, float(u[2 * robot]), float(u[2 * robot + 1]), stamp)

    def _publish_robot(self, robot: int, v: float, w: float, stamp_ns: int) -> None:
        """Publish one robot's travel-frame ``v`` (m/s), ``w`` (rad/s) as its chassis twist (wall clock ns)."""
        _, linear, angular = model.travel_to_chassis(0.0, v, w, self._faces[robot])
        link = self.link
        payload = wire.encode_twist(linear, angular, link.cmd_vel_type, link.ros_distro, link.cmd_vel_frame_id)
        self._publishers[robot].put(payload, stamp_ns)
        self._tap(link.cmd_vel_topics[robot], link.cmd_vel_type, payload, stamp_ns)

    def clamp(self, command: Any) -> FloatArray:
        """``command`` (4,) as finite numbers clamped to ``config.limits``; ValueError if not 4 finite numbers."""
        u = model.finite_vector(command, 4, "command")
        scale = np.array(self.config.limits.command_scale)
        return np.clip(u, -scale, scale)

    def stop(self) -> None:
        """Publish a zero twist to each robot at once, each its own attempt (no-op once closed; never raises
        but a ``KeyboardInterrupt`` or ``SystemExit`` that lands in it, after both robots were tried).

        A robot whose publisher fails does not keep the other from getting its zero; one whose zero an interrupt
        cut short gets it once more, after the other's, before the interrupt goes on (a second interrupt then
        goes up at once).
        """
        if self._session is None:
            return
        stamp = time.time_ns()
        interrupt: BaseException | None = None
        cut_short = []
        for robot in range(len(self._publishers)):
            try:
                self._publish_robot(robot, 0.0, 0.0, stamp)
            except Exception:  # a failing publisher: the other robot still gets its zero
                pass
            except BaseException as err:  # a Ctrl-C or SystemExit: the other robot's zero first, then it goes on
                interrupt = interrupt or err
                cut_short.append(robot)
        for robot in cut_short:
            with contextlib.suppress(Exception):
                self._publish_robot(robot, 0.0, 0.0, stamp)
        if interrupt is not None:
            raise interrupt

    # ------------------------------------------------------------------ recording
    def _tap(self, topic: str, msgtype: str, payload: bytes, log_ns: int | None = None) -> None:
        """Tell :attr:`taps` of a message on the link at ``log_ns`` (wall clock ns; None: now). Never raises:
        a failing recorder must not keep a zero twist from going out."""
        when = time.time_ns() if log_ns is None else log_ns
        for tap in list(self.taps):
            with contextlib.suppress(Exception):
                tap(topic, msgtype, payload, when)

    def _tap_pose(self, robot: int, payload: bytes) -> None:
        """Tell :attr:`taps` of a readable ``PoseStamped`` of ``robot`` just read (:class:`PoseIntake`'s tap;
        one a bag reader could not decode is not passed on: the intake counts it as rejected)."""
        if self.taps:
            self._tap(self.link.pose_topics[robot], POSE_TYPE, payload)

    # ------------------------------------------------------------------ Backend API
    def reset(self, scenario: Scenario, start_state: FloatArray) -> Measurement:
        """Stop the robots, check who listens, wait for fresh poses of both, check the formation (no placing).

        Raises:
            BackendError: ``link_lost``; under rmw_zenoh ``type_hash_mismatch`` or ``no_subscriber`` (no
                robot receives a ``cmd_vel`` topic within ``link.connect_timeout_s``); ``no_pose`` (no fresh
                pose of a robot within ``link.pose_wait_s``); ``formation_break`` (``|L - L_ref|`` or a
                ``|phi_i|`` beyond the termination limits).
        """
        self._deadline = None  # no episode to step until this reset succeeds
        self.stop()
        self._check_link()
        if self.link.mode == "rmw_zenoh":
            graph.require_cmd_vel_subscribers(self._require_open(), self.link, self.link.connect_timeout_s)
        began = time.monotonic()
        self.intake.restart()  # stamps ordered within an episode: a mocap clock stepped back does not lock resets out
        while True:
            try:
                fresh, ages = self.intake.poses(since=began)
                break
            except BackendError as err:
                self._check_link()
                if time.monotonic() - began > self.link.pose_wait_s:
                    intake = self.intake
                    missing = [i for i, f in enumerate(intake.fresh) if f is None or f.received < began]
                    keys = ", ".join(f"robot {i} on '{intake.keys[i]}'" for i in missing)
                    notes = "".join(intake.recent[i].note(i) for i in missing)
                    raise BackendError(
                        f"no fresh pose of {keys} within {self.link.pose_wait_s} s after reset (is the motion "
                        f"capture publishing, mode={self.link.mode!r}, endpoint {self.link.endpoint}? the preflight "
                        f"check, python -m trolley_env.real.check, names a robots' side in the other mode){notes}",
                        "no_pose",
                    ) from err
                self._wait_until(time.monotonic() + _POLL_S)
        state, stamps = self._state(fresh)
        if problems := formation_problems(state, scenario.trolleys, self.config):
            raise BackendError("the formation is broken at reset: " + "; ".join(problems), "formation_break")
        planner = dataclasses.replace(self.config.planner, margin=self.link.collision_margin)
        self._map = build_map(scenario, dataclasses.replace(self.config, planner=planner))
        self._estimator.reset(state, stamps)
        self._trolleys = scenario.trolleys
        self._show_queue(state, stamps)
        self._t0 = self._deadline = time.monotonic()
        return Measurement(state, np.zeros(4), 0.0, self._collides(state), {"pose_age_s": max(ages)})

    def step(self, command: FloatArray) -> Measurement:
        """Send ``command = [v0, w0, v1, w1]`` (travel frame, m/s, rad/s), wait one period, measure.

        The command goes out only once the link is up and both robots' poses are fresh (no older
        than ``stale_timeout_s``) at that moment; otherwise only zero twists go out.

        ``info``: ``step_duration_s`` (since the previous step's end), ``overrun_s`` (how late the
        command came after the period's end; the period then restarts from now), ``pose_age_s``
        (since the older robot's freshest pose arrived), ``pose_latency_s`` (wall clock now minus
        its stamp: the mocap's latency, if the clocks are synchronized); all in s.

        Raises:
            ValueError: ``command`` is not 4 finite numbers (nothing is sent but zero twists).
            BackendError: ``stale_pose`` or, when the robot's poses still come but are rejected,
                ``rejected_pose`` (before sending or after the period; the message counts the poses
                rejected since the robot's last fresh one, and why), ``link_lost``, ``not_reset``,
                ``backend_exception``; the robots have been sent zero twists.
        """
        try:
            return self._step(command)
        except (BackendError, ValueError):
            self.stop()
            raise
        except Exception as err:
            self.stop()
            raise BackendError(f"exception in step: {err!r}", "backend_exception") from err
        except BaseException:  # a Ctrl-C or SystemExit: between the two robots' twists or in the wait
            self.stop()
            raise

    def _step(self, command: FloatArray) -> Measurement:
        """:meth:`step` without the stop on errors."""
        u = self.clamp(command)
        if self._deadline is None:
            raise BackendError("step() before reset()", "not_reset")
        self._check_link()
        self.intake.poses()  # fresh now, or stale_pose before anything but zeros went out
        self._publish(u)
        now = time.monotonic()
        target = self._deadline + self.config.dt
        overrun = max(0.0, now - target)
        if overrun > 0.0:
            target = now + self.config.dt
        self._wait_until(target)
        duration, self._deadline = target - self._deadline, target
        self._check_link()
        fresh, ages = self.intake.poses()
        state, stamps = self._state(fresh)
        velocity = self._estimator.update(state, stamps)
        self._show_queue(state, stamps)
        latency = time.time() - float(np.min(stamps))  # meaningful with synchronized clocks (NTP, PTP)
        info = {"step_duration_s": duration, "overrun_s": overrun, "pose_age_s": max(ages), "pose_latency_s": latency}
        return Measurement(state, velocity, target - self._t0, self._collides(state), info)

    def _show_queue(self, state: FloatArray, stamps: FloatArray) -> None:
        """Publish the queue where ``state`` places it when ``link.publish_queue`` is on, stamped with the older
        pose's stamp (``stamps`` (2,), s); nothing otherwise."""
        if self._queue is not None:
            self._queue.publish(state, self._trolleys, round(float(np.min(stamps)) * 1e9))

    def _collides(self, state: FloatArray) -> bool:
        occupancy, footprint = self._map
        return bool(occupancy.pose_in_collision(model.system_pose(state), footprint))

    def render(self) -> NDArray[np.uint8] | None:
        """No frames from the real robots."""
        return None

    # ------------------------------------------------------------------ life cycle
    @property
    def closed(self) -> bool:
        """True after :meth:`close`."""
        return self._session is None

    def _require_open(self) -> zenoh.Session:
        if self._session is None:
            raise BackendError("the real-robot backend is closed", "closed")
        return self._session

    def show_plan(self, path_poses: FloatArray, goal: tuple[float, ...], goal_radius: float) -> None:
        """Publish the episode's plan ``(K, 3)`` and goal pose on the link when ``link.publish_plan`` is on
        (:mod:`trolley_env.real.live`); nothing otherwise. ``goal_radius`` (m) is not published."""
        if self._plan is not None:
            self._require_open()
            self._plan.publish(path_poses, goal)

    def close(self) -> None:
        """Send zero twists, then close the link (idempotent)."""
        if self._session is None:
            return
        self.stop()
        session, self._session = self._session, None
        with contextlib.suppress(Exception):
            self._graph.undeclare()
            for live_publisher in (self._plan, self._queue):
                if live_publisher is not None:
                    live_publisher.undeclare()
            for entity in [*self.intake.subscribers, *self._publishers]:
                entity.undeclare()
            session.close()

    def __del__(self) -> None:
        with contextlib.suppress(Exception):
            self.close()


def formation_problems(state: FloatArray, trolleys: int, config: EnvConfig) -> list[str]:
    """What is off in the formation of travel-frame ``state`` for a queue of ``trolleys`` (empty: nothing).

    Off is ``|L - L_ref|`` beyond ``termination.distance_tolerance`` (m) or a ``|phi_i|`` beyond
    ``termination.angle_limit_deg``: what would end an episode at once.
    """
    term = config.termination
    l_ref = model.reference_distance(trolleys)
    length = float(model.distance(state))
    phi = np.degrees(model.steering_angles(state))
    problems = []
    if abs(length - l_ref) > term.distance_tolerance:
        problems.append(
            f"the robots are {length:.3f} m apart, L_ref({trolleys} trolleys) = {l_ref:.3f} m "
            f"(|L - L_ref| = {abs(length - l_ref):.3f} m > {term.distance_tolerance} m)"
        )
    for i in range(2):
        if abs(phi[i]) > term.angle_limit_deg:
            problems.append(f"robot {i} is turned {phi[i]:.1f} deg against the queue (limit {term.angle_limit_deg})")
    return problems


def _close_at_exit(ref: weakref.ReferenceType[RealBackend]) -> None:
    """atexit: stop the robots and close the link of a backend still alive at interpreter exit."""
    backend = ref()
    if backend is not None:
        backend.close()
