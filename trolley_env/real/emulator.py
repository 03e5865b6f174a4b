"""The robots' side of the link on one machine: PyBullet physics in real time behind Zenoh.

    python -m trolley_env.real.emulator [--scenario S] [--link FILE] [--mode M] [--endpoint E]
        [--pose-rate HZ] [--pose-noise M | --noise-mm X] [--yaw-noise-deg D | --noise-deg D]
        [--latency-s S | --latency-ms X] [--drop P] [--freeze-after S] [--env-config FILE] [--seed K]
        [--ros-distro D] [--start-offset M] [--up-axis {z,y}]

It listens on the link's endpoint in Zenoh router mode, as ``zenoh-bridge-ros2dds`` or
``rmw_zenohd`` would, and plays both robots and the motion capture:

* the PyBullet backend (:class:`~trolley_env.backends.pybullet_sim.PyBulletBackend`) runs in real
  time at the physics rate from the scenario's start (robots ``L_ref`` apart, queue straight;
  ``--start-offset M`` starts the follower M further back: a formation that is off);
* it decodes each robot's ``cmd_vel`` as the robot would (chassis frame; under ``rmw_zenoh`` a
  sample without a valid 33-byte attachment is dropped) and holds it; a robot brakes (zero
  command) when no command came for 0.5 s (``diff_drive_controller``'s ``cmd_vel_timeout``);
* under ``rmw_zenoh`` it publishes, as ``diff_drive_controller`` with ``publish_limited_velocity: true``
  does, each robot's command in force (zero after the timeout) on its ``~/cmd_vel_out``
  (``/robot0/diff_drive_controller/cmd_vel_out`` for ``robot0/cmd_vel``: :func:`cmd_vel_out_topic`) at
  every update of its own cycle (:data:`CONTROLLER_RATE_HZ`), whether or not a command came: a message
  there shows the controller alive, never that a given twist arrived;
* under ``rmw_zenoh`` it subscribes with the type hash of its ``--ros-distro`` (the link's by
  default), as a robot of that distribution would, and declares its side of the ROS graph (the
  node, and the QoS of ``diff_drive_controller`` and ``vrpn_mocap``): with another distribution
  than the env's, no command arrives and the env's reset names both hashes;
* it publishes ``PoseStamped`` chassis poses (world frame, m; the leader's chassis faces backward)
  at ``--pose-rate`` Hz, each sampled once the physics time of the state it shows has come and stamped
  with that time on the wall clock, never after the clock's now
  (:func:`~trolley_env.real.mocap_faults.mocap_stamp_ns`: ``vrpn_mocap`` stamps a pose with ``now()`` as it
  receives it; on a shared clock no pose arrives before its stamp), with the faults of
  :class:`~trolley_env.real.mocap_faults.FaultConfig` (SI, the units and names of the simulated imperfections,
  ``EnvConfig.randomization``): Gaussian noise (``--pose-noise`` m on x and y, ``--yaw-noise-deg`` on
  yaw), a fixed latency (``--latency-s``) and random dropouts (probability ``--drop`` per pose message);
  ``--freeze-after S`` stops the poses after S s (a motion-capture fault, for rehearsals and tests);
  ``--up-axis y`` streams them Y-up, as OptiTrack Motive does by default (the env rejects them as tilted).
  ``--noise-mm``, ``--noise-deg`` and ``--latency-ms`` are the same faults in mm, deg and ms.

``--record DIR`` writes what went over the link as a rosbag2 bag (MCAP): every ``cmd_vel`` accepted, every
pose sent and the queue's trolley poses (:class:`~trolley_env.real.bag.LinkRecorder`, wall clock).

Prints ``emulator ready: ...`` on stderr once it listens, and stops cleanly on SIGTERM or SIGINT.
"""

from __future__ import annotations

import argparse
import dataclasses
import heapq
import itertools
import math
import signal
import sys
import threading
import time
from collections.abc import Iterator, Sequence
from functools import partial
from typing import Any

import numpy as np
import zenoh

from trolley_env import model
from trolley_env.backends.pybullet_sim import PyBulletBackend
from trolley_env.config import ConfigError, EnvConfig, load_config
from trolley_env.real import wire
from trolley_env.real.bag import LinkRecorder, trolley_poses
from trolley_env.real.config import MODES, POSE_TYPE, ROS_DISTROS, LinkConfig, load_link_config
from trolley_env.real.graph import GraphTokens
from trolley_env.real.mocap_faults import FaultConfig, mocap_stamp_ns, noisy_poses
from trolley_env.real.qos import RMW_ZENOH_DEFAULT, SENSOR_DATA
from trolley_env.scenarios import Scenario, load_scenario
from trolley_env.strict import non_negative_float, non_negative_int

#: the emulator's ROS node name in rmw_zenoh's graph
NODE_NAME = "robot_emulator"
#: ``diff_drive_controller``'s default ``cmd_vel_timeout`` (s): a robot without a command for this long brakes
CMD_TIMEOUT_S = 0.5
#: the type of ``diff_drive_controller``'s ``~/cmd_vel_out`` echo (its ``TwistStamped``, on Humble too)
ECHO_TYPE = "geometry_msgs/msg/TwistStamped"
#: the emulated controllers' update rate (Hz): each update publishes ``~/cmd_vel_out``, as
#: ``diff_drive_controller`` does (ros-controls/ros2_controllers, diff_drive_controller/src/diff_drive_controller.cpp:
#: ``update()`` on humble at ad559d9, ``update_and_write_commands()`` on jazzy at ed360c9, every cycle while active)
CONTROLLER_RATE_HZ = 50.0
#: the controller's name: its node is ``/<namespace>/diff_drive_controller``
CONTROLLER = "diff_drive_controller"


def cmd_vel_out_topic(cmd_vel_topic: str) -> str:
    """The controller's ``~/cmd_vel_out`` for a ``cmd_vel`` topic (no leading slash).

    ``robot0/cmd_vel`` (remapped) and ``robot0/diff_drive_controller/cmd_vel`` (its own) both give
    ``robot0/diff_drive_controller/cmd_vel_out``.
    """
    parent = cmd_vel_topic.strip("/").rpartition("/")[0]
    if parent.rpartition("/")[2] != CONTROLLER:
        parent = f"{parent}/{CONTROLLER}" if parent else CONTROLLER
    return f"{parent}/cmd_vel_out"


class Emulator:
    """Both robots and the motion capture of ``scenario`` behind ``link`` (see the module docstring).

    Args:
        scenario: where the system starts (and its map's obstacles, as PyBullet bodies).
        link: the link config (mode, endpoint, topics, types).
        config: the env config for the physics (its ``control_hz`` is ignored: physics runs per tick).
        pose_rate_hz: how often poses are published (Hz).
        faults: motion-capture noise, latency, dropouts and freezing.
        seed: seed of the noise and dropouts.
        start_offset: the robots start ``L_ref + start_offset`` apart (m; to rehearse a broken formation).
    """

    recorder: LinkRecorder | None = None  #: the ``--record`` bag, if any

    def __init__(
        self,
        scenario: Scenario,
        link: LinkConfig,
        config: EnvConfig | None = None,
        pose_rate_hz: float = 100.0,
        faults: FaultConfig = FaultConfig(),
        seed: int = 0,
        start_offset: float = 0.0,
    ) -> None:
        if not (math.isfinite(pose_rate_hz) and pose_rate_hz > 0):
            raise ConfigError(f"--pose-rate: must be a number > 0, got {pose_rate_hz!r}")
        length = model.reference_distance(scenario.trolleys) + start_offset  # m, leader to follower at the start
        if not (math.isfinite(start_offset) and length > 0):
            raise ConfigError(f"--start-offset: must keep the robots apart (L_ref + M > 0 m), got {start_offset!r}")
        config = config or EnvConfig()
        self.config = dataclasses.replace(config, control_hz=config.physics.rate_hz)  # one physics step per tick
        self.scenario, self.link, self.faults = scenario, link, faults
        self.pose_period = 1.0 / pose_rate_hz
        self._faces = (link.leader_faces_backward, False)
        self._rng = np.random.default_rng(seed)
        self._lock = threading.Lock()
        self._commands: list[tuple[float, float, float]] = [(0.0, 0.0, -math.inf)] * 2  # (v, w, received)
        self.received = [0, 0]  #: cmd_vel samples accepted per robot
        self.dropped = [0, 0]  #: cmd_vel samples refused (bad attachment or payload) per robot
        self._stopping = False  # a plain flag: a signal handler must not take a lock (see stop())
        self._sim = PyBulletBackend(self.config)
        start = model.state_from_pose(scenario.start, length)
        self._sim.reset(scenario, start)
        self._sim.step(np.zeros(4))  # the first step loads the compiled physics (~1 s): before listening, not after
        self._state = self._sim.reset(scenario, start).state
        self._session = wire.open_session(link.endpoint, listen=True)
        self._graph = GraphTokens(self._session, link, NODE_NAME)  # rmw_zenoh: the robots' side of the graph
        session, tokens = self._session, self._graph
        self._publishers = [  # vrpn_mocap's SensorDataQoS: best effort
            wire.TopicPublisher(session, link, t, POSE_TYPE, tokens.publisher(t, POSE_TYPE, SENSOR_DATA), False)
            for t in link.pose_topics
        ]
        # diff_drive_controller's ~/cmd_vel_out (rmw_zenoh only: the bridge's allow list does not route it)
        echoes = [cmd_vel_out_topic(t) for t in link.cmd_vel_topics] if link.mode == "rmw_zenoh" else []
        self._echoes = [
            wire.TopicPublisher(session, link, t, ECHO_TYPE, tokens.publisher(t, ECHO_TYPE, RMW_ZENOH_DEFAULT))
            for t in echoes
        ]
        self._subscribers = [  # the exact key, as rmw_zenoh subscribes: the type hash must match
            self._session.declare_subscriber(wire.topic_key(link, t, link.cmd_vel_type), partial(self._on_cmd, i))
            for i, t in enumerate(link.cmd_vel_topics)
        ]
        for topic in link.cmd_vel_topics:  # diff_drive_controller's SystemDefaultsQoS, as rmw_zenoh adapts it
            self._graph.subscription(topic, link.cmd_vel_type, RMW_ZENOH_DEFAULT)

    def _on_cmd(self, robot: int, sample: zenoh.Sample) -> None:
        """Zenoh callback: decode a robot's twist (chassis frame) into its travel-frame command."""
        try:
            payload = wire.sample_payload(sample, self.link)
            linear, angular = wire.decode_twist(payload, self.link.cmd_vel_type, self.link.ros_distro)
            if not (math.isfinite(linear) and math.isfinite(angular)):
                raise ValueError("non-finite twist")
        except Exception:  # a robot ignores what it cannot read
            self.dropped[robot] += 1
            return
        _, v, w = model.chassis_to_travel(0.0, linear, angular, self._faces[robot])
        with self._lock:
            self._commands[robot] = (v, w, time.monotonic())
            self.received[robot] += 1
        if self.recorder is not None:
            self.recorder.cmd_vel(robot, payload)

    def _command(self, now: float) -> np.ndarray:
        """The travel-frame command (4,) in force: zero for a robot without a command for 0.5 s."""
        with self._lock:
            commands = list(self._commands)
        u = np.zeros(4)
        for i, (v, w, received) in enumerate(commands):
            if now - received <= CMD_TIMEOUT_S:
                u[2 * i : 2 * i + 2] = (v, w)
        return u

    def _echo(self, now: float) -> None:
        """One controller update's ``cmd_vel_out`` per robot: the command in force at ``now`` (monotonic s),
        chassis frame, zero after the timeout, whether or not a command came since the last update."""
        u, stamp = self._command(now), time.time_ns()
        for robot, echo in enumerate(self._echoes):
            _, linear, angular = model.travel_to_chassis(0.0, u[2 * robot], u[2 * robot + 1], self._faces[robot])
            echo.put(wire.encode_twist(linear, angular, ECHO_TYPE, self.link.ros_distro, stamp_ns=stamp), stamp)

    def _pose_messages(self, stamp_ns: int) -> list[tuple[int, bytes]]:
        """The mocap messages (robot, CDR) of the current state, after noise and dropouts."""
        chassis = []
        for i in range(2):
            x, y, theta = self._state[3 * i : 3 * i + 3]
            chassis.append((x, y, model.travel_to_chassis(float(theta), 0.0, 0.0, self._faces[i])[0]))
        distro, up_axis = self.link.ros_distro, self.faults.up_axis
        return [
            (i, wire.encode_pose(x, y, yaw, stamp_ns, distro, up_axis=up_axis))
            for i, x, y, yaw in noisy_poses(chassis, self.faults, self._rng)
        ]

    @property
    def pose_keys(self) -> list[str]:
        """The Zenoh keys the poses go out on."""
        return [p.key for p in self._publishers]

    def stop(self) -> None:
        """Ask :meth:`run` to return within one physics tick (thread- and signal-safe).

        It only sets a flag. A ``threading.Event`` would deadlock here: its ``set()`` takes the lock that
        :meth:`run`'s own ``wait()`` holds for a moment on every tick, and a signal handler runs in that thread.
        """
        self._stopping = True

    def _sample(
        self, stamp_ns: int, release: float, outbox: list[tuple[float, int, int, bytes]], order: Iterator[int]
    ) -> None:
        """The mocap's sample of the current state, stamped ``stamp_ns`` (wall clock, ns): its messages (after
        noise and dropouts) into ``outbox`` to go out at ``release`` (monotonic s), the queue to the recorder."""
        if self.recorder is not None:
            self.recorder.queue(trolley_poses(self._sim, self.scenario.trolleys), stamp_ns)
        for robot, payload in self._pose_messages(stamp_ns):
            heapq.heappush(outbox, (release, next(order), robot, payload))

    def run(self, duration_s: float | None = None) -> None:
        """Run in real time until :meth:`stop` (or for ``duration_s`` s).

        The state after ``k`` physics ticks is the one of ``start + k * tick`` (monotonic s): the mocap
        samples it only once that time has come, never while it is still ahead of the clock.
        """
        tick = self.config.dt
        wall0_ns, start = time.time_ns(), time.monotonic()  # wall0_ns: the wall clock no later than at start
        next_pose, ticks = 0.0, 0
        next_echo, echo_period = start, 1.0 / CONTROLLER_RATE_HZ
        outbox: list[tuple[float, int, int, bytes]] = []  # (release time, order, robot, payload)
        order = itertools.count()
        latency = self.faults.latency_s
        freeze = self.faults.freeze_after_s
        while not self._stopping:
            now = time.monotonic()
            if duration_s is not None and now - start >= duration_s:
                break
            while start + ticks * tick <= now:  # catch up in real time: the state of tick `ticks` is due
                sim_time = ticks * tick
                if sim_time + 1e-9 >= next_pose:
                    next_pose += self.pose_period
                    if freeze is None or sim_time < freeze:
                        stamp = mocap_stamp_ns(wall0_ns, sim_time, time.time_ns())
                        self._sample(stamp, now + latency, outbox, order)
                self._state = self._sim.step(self._command(now)).state
                ticks += 1
            if self._echoes and now >= next_echo:  # the controllers' update cycle, command or not
                self._echo(now)
                next_echo = max(next_echo + echo_period, now)
            while outbox and outbox[0][0] <= now:
                _, _, robot, payload = heapq.heappop(outbox)
                self._publishers[robot].put(payload, time.time_ns())
                if self.recorder is not None:
                    self.recorder.pose(robot, payload)
            wake = min(start + ticks * tick, next_echo) if self._echoes else start + ticks * tick
            if outbox:
                wake = min(wake, outbox[0][0])
            time.sleep(max(0.0, wake - time.monotonic()))  # a signal wakes it, then it sleeps the rest

    def close(self) -> None:
        """Close the Zenoh session and the simulation (idempotent)."""
        session, self._session = getattr(self, "_session", None), None
        if session is not None:
            session.close()
        self._sim.close()
        if self.recorder is not None:
            self.recorder.close()


def stop_on_signals(emulator: Emulator, signums: Sequence[int] = (signal.SIGTERM, signal.SIGINT)) -> None:
    """Make each of ``signums`` stop ``emulator`` cleanly: its :meth:`Emulator.run` returns (call this from the
    main thread, where Python runs signal handlers)."""
    for signum in signums:
        signal.signal(signum, lambda *_: emulator.stop())


def build_parser() -> argparse.ArgumentParser:
    """The CLI's argument parser."""
    parser = argparse.ArgumentParser(prog="python -m trolley_env.real.emulator", description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="straight", help="built-in name or YAML file (default: straight)")
    parser.add_argument("--link", metavar="FILE", help="link YAML (default: configs/real_robot.yaml)")
    parser.add_argument("--mode", choices=MODES, help="override the link's mode")
    parser.add_argument("--endpoint", help="override the link's endpoint, e.g. tcp/127.0.0.1:7447")
    parser.add_argument("--ros-distro", choices=ROS_DISTROS, help="play robots of this distribution (type hashes)")
    parser.add_argument(
        "--start-offset", type=float, default=0.0, metavar="M", help="start the follower M further back (m)"
    )
    parser.add_argument("--env-config", metavar="FILE", help="environment YAML for the physics")
    parser.add_argument("--pose-rate", type=float, default=100.0, metavar="HZ", help="mocap rate (default 100)")
    noise = parser.add_mutually_exclusive_group()
    noise.add_argument("--pose-noise", type=float, metavar="M", help="position noise, 1 sigma (m)")
    noise.add_argument("--noise-mm", type=float, metavar="X", help="the same in mm")
    yaw = parser.add_mutually_exclusive_group()
    yaw.add_argument("--yaw-noise-deg", type=float, metavar="D", help="yaw noise, 1 sigma (deg)")
    yaw.add_argument("--noise-deg", type=float, dest="yaw_noise_deg", metavar="D", help="the same (an older name)")
    latency = parser.add_mutually_exclusive_group()
    latency.add_argument("--latency-s", type=float, metavar="S", help="pose latency (s)")
    latency.add_argument("--latency-ms", type=float, metavar="X", help="the same in ms")
    parser.add_argument("--drop", type=float, default=0.0, metavar="P", help="probability of dropping a pose message")
    parser.add_argument("--freeze-after", type=non_negative_float, metavar="S", help="stop publishing poses after S s")
    parser.add_argument("--seed", type=non_negative_int, default=0, help="seed of noise and dropouts")
    parser.add_argument("--up-axis", choices=("z", "y"), default="z", help="the poses' up axis (y: as Motive's default)")
    parser.add_argument("--record", metavar="DIR", help="write the link's traffic as a rosbag2 bag (MCAP) to DIR")
    return parser


def fault_config(args: argparse.Namespace) -> FaultConfig:
    """The CLI's faults in SI (``--noise-mm`` and ``--latency-ms`` converted); ConfigError naming the field."""
    pose_noise = args.pose_noise if args.noise_mm is None else args.noise_mm / 1000.0
    latency = args.latency_s if args.latency_ms is None else args.latency_ms / 1000.0
    try:
        return FaultConfig(
            pose_noise or 0.0, args.yaw_noise_deg or 0.0, latency or 0.0, args.drop, args.freeze_after, args.up_axis
        )
    except ConfigError as err:
        raise ConfigError(f"faults: {err}") from None


def main(argv: Sequence[str] | None = None) -> int:
    """The CLI; returns the exit status (0 ok, 2 bad input or an endpoint it cannot listen on)."""
    args = build_parser().parse_args(argv)
    try:
        pairs = (("mode", args.mode), ("endpoint", args.endpoint), ("ros_distro", args.ros_distro))
        overrides: dict[str, Any] = {k: v for k, v in pairs if v}
        link = (
            dataclasses.replace(load_link_config(args.link), **overrides) if overrides else load_link_config(args.link)
        )
        faults = fault_config(args)
        recorder = None if args.record is None else LinkRecorder(args.record, link)  # checked before it listens
        emulator = Emulator(
            load_scenario(args.scenario), link, load_config(args.env_config), args.pose_rate, faults, args.seed,
            start_offset=args.start_offset,
        )
    except (ConfigError, ConnectionError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    emulator.recorder = recorder
    stop_on_signals(emulator)
    keys = ", ".join(emulator.pose_keys)
    print(
        f"emulator ready: mode={link.mode} ros_distro={link.ros_distro} endpoint={link.endpoint} "
        f"scenario={emulator.scenario.name} "
        f"poses {args.pose_rate:g} Hz on {keys}",
        file=sys.stderr,
        flush=True,
    )
    try:
        emulator.run()
    finally:
        emulator.close()
    print(
        f"emulator stopped: cmd_vel accepted {emulator.received}, dropped {emulator.dropped}",
        file=sys.stderr,
        flush=True,
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
