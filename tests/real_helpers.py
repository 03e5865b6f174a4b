"""Helpers for the real-robot tests: a fake robot side in this process (the emulator process is
:class:`tests.emulator_process.EmulatorProcess`)."""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import dataclasses

import gymnasium as gym
import numpy as np

import trolley_env  # noqa: F401  (registers the envs)
from trolley_env import model
from trolley_env.real import graph, qos, wire
from trolley_env.real.config import POSE_TYPE, LinkConfig
from tests.emulator_process import EmulatorProcess, free_endpoint

__all__ = [
    "L_REF",
    "CmdVelTap",
    "EmulatorProcess",
    "FakeRobots",
    "Twist",
    "free_endpoint",
    "link_for",
    "moving_speeds",
    "real_env",
    "step_action",
    "step_speed",
    "subscribe_in_graph",
    "twists_of",
    "wait_for",
    "wait_for_twists",
    "zeros_after_last_move",
]


@dataclass
class Twist:
    """One received cmd_vel sample: the robot, its chassis ``linear.x`` (m/s), ``angular.z`` (rad/s)."""

    robot: int
    linear: float
    angular: float
    attachment: bytes | None

    @property
    def moving(self) -> bool:
        """Whether this twist asks for any motion (non-zero speed or yaw rate)."""
        return self.linear != 0.0 or self.angular != 0.0


def twists_of(twists: list[Twist], robot: int) -> list[Twist]:
    """The twists ``robot`` received, in the order it received them."""
    return [t for t in list(twists) if t.robot == robot]


def moving_speeds(twists: list[Twist], robot: int) -> list[float]:
    """``|linear.x|`` (m/s) of each twist of ``robot`` that asks for motion, in order."""
    return [abs(t.linear) for t in twists_of(twists, robot) if t.moving]


def zeros_after_last_move(twists: list[Twist], robot: int) -> int:
    """How many twists ``robot`` received after its last moving one (all of them zero, by definition)."""
    mine = twists_of(twists, robot)
    moving = [k for k, t in enumerate(mine) if t.moving]
    return len(mine) - 1 - moving[-1] if moving else len(mine)


def step_action(k: int) -> np.ndarray:
    """Step ``k``'s normalised action: both robots straight ahead at ``0.3 + 0.01 k`` of ``v_max``.

    Each step's speed is its own (0.006 m/s apart at ``v_max`` 0.6 m/s), so a twist tells which step sent it.
    """
    a = 0.3 + 0.01 * k
    return np.array([a, 0.0, a, 0.0], np.float32)


def step_speed(k: int, v_max: float) -> float:
    """The twist speed (m/s) of :func:`step_action` ``k``, computed as the env does (float32 action x v_max)."""
    return float(step_action(k)[0]) * v_max


def wait_for(condition: Callable[[], bool], timeout: float = 2.0) -> bool:
    """Poll ``condition`` every 5 ms until it holds or ``timeout`` (s) passes; its last value."""
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            return condition()
        time.sleep(0.005)
    return True


L_REF = model.reference_distance(5)  #: m, the straight scenario's queue


def alive_keys(session: Any, domain_id: int, expected: int, timeout_s: float = 3.0) -> list[str]:
    """The ROS graph's token keys (:func:`graph.graph_keys`) once there are ``expected`` of them, or at the timeout."""
    deadline = time.monotonic() + timeout_s
    keys = graph.graph_keys(session, domain_id)
    while len(keys) != expected and time.monotonic() < deadline:
        time.sleep(0.05)
        keys = graph.graph_keys(session, domain_id)
    return keys


def link_for(endpoint: str, **kw: object) -> LinkConfig:
    """A link to ``endpoint`` with waits short enough for tests (1 s); ``kw`` sets other fields.

    ``require_certified`` is False unless ``kw`` sets it: these tests drive the link's mechanics with raw
    actions (test_real_link.py tests the certification gate itself, with the default True)."""
    kw.setdefault("require_certified", False)
    return LinkConfig(endpoint=endpoint, pose_wait_s=1.0, connect_timeout_s=1.0, **kw)  # type: ignore[arg-type]


def real_env(fake: "FakeRobots", **config: object) -> gym.Env:  # type: ignore[type-arg]
    """``TrolleyQueueReal-v0`` on ``straight`` over ``fake``'s link; ``config`` overrides env config keys."""
    return gym.make("TrolleyQueueReal-v0", scenario="straight", link=fake.link, config=config or None)


def wait_for_twists(fake: "FakeRobots", count: int, timeout: float = 5.0) -> None:
    """Wait until ``fake`` has received ``count`` cmd_vel samples; fail the test if they do not come within
    ``timeout`` (s: Zenoh's delivery on a loaded machine, returned from as soon as they are there)."""
    assert wait_for(lambda: len(fake.twists) >= count, timeout), (
        f"only {len(fake.twists)} of {count} cmd_vel samples arrived within {timeout} s"
    )


def subscribe_in_graph(fake: "FakeRobots", link: LinkConfig | None = None) -> "FakeRobots":
    """Declare the robots' cmd_vel subscriptions in rmw_zenoh's graph on the fake's session, as the robots'
    controllers would (``link``'s distribution; default the fake's): the env's reset looks for them."""
    link = link or fake.link
    tokens = graph.GraphTokens(fake.session, dataclasses.replace(link, mode="rmw_zenoh"), "diff_drive_controller")
    for topic in link.cmd_vel_topics:
        tokens.subscription(topic, link.cmd_vel_type, qos.RMW_ZENOH_DEFAULT)
    fake.graph_tokens = tokens  # type: ignore[attr-defined]  # kept alive: a dropped token is undeclared
    return fake


def _decode_cmd(link: LinkConfig, robot: int, sample: Any) -> Twist:
    linear, angular = wire.decode_twist(sample.payload.to_bytes(), link.cmd_vel_type, link.ros_distro)
    attachment = None if sample.attachment is None else sample.attachment.to_bytes()
    return Twist(robot, linear, angular, attachment)


class CmdVelTap:
    """A second client on a running robot side (the emulator process): records every cmd_vel sample the
    robots get and when (monotonic s) each robot's pose last arrived.

    The router forwards the env's twists to this session as to the robots, so :attr:`twists` is what the
    robots receive; :attr:`pose_arrivals` tells when the emulated motion capture went quiet.
    """

    def __init__(self, link: LinkConfig, settle_s: float = 0.3) -> None:
        self.link = link
        self.twists: list[Twist] = []
        self.pose_arrivals = [math.nan, math.nan]
        self.session = wire.open_session(link.endpoint, listen=False, timeout_s=5.0)
        self._subs = [
            self.session.declare_subscriber(
                wire.topic_key(link, t, link.cmd_vel_type, any_hash=True),
                lambda s, i=i: self.twists.append(_decode_cmd(self.link, i, s)),
            )
            for i, t in enumerate(link.cmd_vel_topics)
        ] + [
            self.session.declare_subscriber(
                wire.topic_key(link, t, POSE_TYPE, any_hash=True), lambda _s, i=i: self._on_pose(i)
            )
            for i, t in enumerate(link.pose_topics)
        ]
        time.sleep(settle_s)  # the router learns of the subscriptions before the env publishes

    def _on_pose(self, robot: int) -> None:
        self.pose_arrivals[robot] = time.monotonic()

    def poses_quiet_for(self) -> float:
        """How long (s) since the later of the two robots' last pose arrived (inf before any)."""
        if any(math.isnan(t) for t in self.pose_arrivals):
            return math.inf
        return time.monotonic() - max(self.pose_arrivals)

    def close(self) -> None:
        for sub in self._subs:
            sub.undeclare()
        self.session.close()


@dataclass
class FakeRobots:
    """The robots' side in this process: records every cmd_vel sample and streams mocap poses.

    ``state`` is the travel-frame state the poses show (the leader's chassis yaw is ``th0 + pi``);
    ``streaming`` False freezes the mocap; ``repeat_stamp`` keeps publishing one stamp (a frozen tracker);
    ``rewind_s[i]`` (s) sets robot i's stamps back by that much (a mocap clock stepped back: its poses
    are older than the ones already sent); ``garbage[i]`` sends robot i bytes that are no PoseStamped;
    ``up_axis[i]`` ``"y"`` sends robot i's poses as a Y-up motion capture streams them (``wire.encode_pose``).
    """

    link: LinkConfig
    state: np.ndarray = field(
        default_factory=lambda: model.state_from_pose([0.0, 0.0, 0.0], model.reference_distance(5))
    )
    streaming: bool = True
    repeat_stamp: bool = False
    rewind_s: list[float] = field(default_factory=lambda: [0.0, 0.0])
    garbage: list[bool] = field(default_factory=lambda: [False, False])
    up_axis: list[str] = field(default_factory=lambda: ["z", "z"])
    twists: list[Twist] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.session = wire.open_session(self.link.endpoint, listen=True)
        self._subs = [
            self.session.declare_subscriber(
                wire.topic_key(self.link, t, self.link.cmd_vel_type, any_hash=True), lambda s, i=i: self._on_cmd(i, s)
            )
            for i, t in enumerate(self.link.cmd_vel_topics)
        ]
        self._pubs = [wire.TopicPublisher(self.session, self.link, t, POSE_TYPE) for t in self.link.pose_topics]
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._stream, daemon=True)
        self._thread.start()

    def _on_cmd(self, robot: int, sample: Any) -> None:
        self.twists.append(_decode_cmd(self.link, robot, sample))

    def stop_listening(self) -> None:
        """Undeclare the cmd_vel subscribers: robots whose controllers receive nothing (the poses go on)."""
        for sub in self._subs:
            sub.undeclare()
        self._subs = []

    def _stream(self) -> None:
        now = time.time_ns()
        while not self._stop.wait(0.01):
            if not self.streaming:
                continue
            if not self.repeat_stamp:  # a frozen tracker repeats the last stamp it sent
                now = time.time_ns()
            for i in range(2):
                stamp = now - int(self.rewind_s[i] * 1e9)
                x, y, th = self.state[3 * i : 3 * i + 3]
                yaw = th + math.pi if (i == 0 and self.link.leader_faces_backward) else th
                payload = b"\x00\x01\x00\x00garbage" if self.garbage[i] else wire.encode_pose(
                    x, y, yaw, stamp, self.link.ros_distro, up_axis=self.up_axis[i]
                )
                self._pubs[i].put(payload, time.time_ns())

    def close(self) -> None:
        self._stop.set()
        self._thread.join(1.0)
        self.session.close()
