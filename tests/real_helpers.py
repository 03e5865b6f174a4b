"""Helpers for the real-robot tests: a fake robot side in this process (the emulator process is
:class:`trolley_env.real.launch.EmulatorProcess`)."""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from trolley_env import model
from trolley_env.real import wire
from trolley_env.real.config import POSE_TYPE, LinkConfig
from trolley_env.real.launch import EmulatorProcess, free_endpoint

__all__ = ["EmulatorProcess", "FakeRobots", "Twist", "free_endpoint"]


@dataclass
class Twist:
    robot: int
    linear: float
    angular: float
    attachment: bytes | None


@dataclass
class FakeRobots:
    """The robots' side in this process: records every cmd_vel sample and streams mocap poses.

    ``state`` is the travel-frame state the poses show (the leader's chassis yaw is ``th0 + pi``);
    ``streaming`` False freezes the mocap; ``repeat_stamp`` keeps publishing one stamp (a frozen tracker).
    """

    link: LinkConfig
    state: np.ndarray = field(
        default_factory=lambda: model.state_from_pose([0.0, 0.0, 0.0], model.reference_distance(5))
    )
    streaming: bool = True
    repeat_stamp: bool = False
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
        linear, angular = wire.decode_twist(sample.payload.to_bytes(), self.link.cmd_vel_type, self.link.ros_distro)
        attachment = None if sample.attachment is None else sample.attachment.to_bytes()
        self.twists.append(Twist(robot, linear, angular, attachment))

    def _stream(self) -> None:
        first = time.time_ns()
        while not self._stop.wait(0.01):
            if not self.streaming:
                continue
            stamp = first if self.repeat_stamp else time.time_ns()
            for i in range(2):
                x, y, th = self.state[3 * i : 3 * i + 3]
                yaw = th + math.pi if (i == 0 and self.link.leader_faces_backward) else th
                self._pubs[i].put(wire.encode_pose(x, y, yaw, stamp, self.link.ros_distro), time.time_ns())

    def close(self) -> None:
        self._stop.set()
        self._thread.join(1.0)
        self.session.close()
