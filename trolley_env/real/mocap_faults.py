"""What the emulated motion capture does wrong, and when it stamps a pose.

:class:`FaultConfig` holds the faults in SI, with the names of the simulated imperfections
(``EnvConfig.randomization``); :func:`noisy_poses` applies them to one sample of both robots' chassis poses;
:func:`mocap_stamp_ns` is the stamp ``vrpn_mocap`` would give a pose. Used by
:class:`~trolley_env.real.emulator.Emulator`.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from trolley_env.config import check_field


@dataclasses.dataclass(frozen=True)
class FaultConfig:
    """What the emulated motion capture does wrong, in SI and with the names of the simulated
    imperfections (``EnvConfig.randomization``'s sensing factors, at one level instead of a range)."""

    pose_noise: float = 0.0  #: std of the Gaussian noise on each published x and y (m)
    yaw_noise_deg: float = 0.0  #: std of the Gaussian noise on each published heading (deg)
    latency_s: float = 0.0  #: how long each pose message is held back before it goes out (s)
    drop: float = 0.0  #: probability that a pose message is not sent (-)
    freeze_after_s: float | None = None  #: physics time after which no more poses go out (s); None: never
    up_axis: str = "z"  #: the up axis of the poses' frame: "z", or "y" (a Y-up motion capture: wire.encode_pose)

    def __post_init__(self) -> None:
        check_field(0.0 <= self.drop < 1.0, "drop", f"must be a probability in [0, 1), got {self.drop!r}")
        check_field(self.up_axis in ("z", "y"), "up_axis", f"must be 'z' or 'y', got {self.up_axis!r}")
        for name in ("pose_noise", "yaw_noise_deg", "latency_s"):
            value = getattr(self, name)
            check_field(math.isfinite(value) and value >= 0, name, f"must be a number >= 0, got {value!r}")


def noisy_poses(
    poses: list[tuple[float, float, float]], faults: FaultConfig, rng: np.random.Generator
) -> list[tuple[int, float, float, float]]:
    """``(robot, x, y, yaw)`` of the chassis poses ``poses`` (m, m, rad; one per robot) that the mocap sends:
    each with Gaussian noise on x, y and yaw, dropped with probability ``faults.drop``.

    The draws per robot, in this order: x, y, yaw (each only when its noise is on), then the drop.
    """
    out = []
    for robot, (x, y, yaw) in enumerate(poses):
        x += rng.normal(0.0, faults.pose_noise) if faults.pose_noise else 0.0
        y += rng.normal(0.0, faults.pose_noise) if faults.pose_noise else 0.0
        yaw += rng.normal(0.0, math.radians(faults.yaw_noise_deg)) if faults.yaw_noise_deg else 0.0
        if faults.drop and rng.random() < faults.drop:
            continue
        out.append((robot, x, y, yaw))
    return out


def mocap_stamp_ns(wall0_ns: int, sim_time: float, now_ns: int) -> int:
    """The stamp (wall clock, ns) of a pose of the state at ``sim_time`` (s after ``wall0_ns``) sampled at ``now_ns``.

    The state's time on the wall clock, but never after ``now_ns`` (the emulator's clock as the pose is
    sampled, before any ``--latency-s`` holds it back): ``vrpn_mocap`` stamps each pose with ``now()`` as
    it receives it, so a pose's stamp never lies in the future of a clock shared with the receiver, and
    the latency fault shows as stamps that much older than the arrival.
    """
    return min(wall0_ns + round(sim_time * 1e9), now_ns)
