"""The emulated motion capture's faults (trolley_env/real/mocap_faults.py): what each does, in which draw order."""

from __future__ import annotations

import math

import numpy as np
import pytest

from trolley_env.config import ConfigError
from trolley_env.real.mocap_faults import FaultConfig, mocap_stamp_ns, noisy_poses

POSES = [(1.0, 2.0, 0.5), (-1.0, 0.0, -3.0)]


def test_without_faults_the_poses_go_out_as_they_are() -> None:
    rng = np.random.default_rng(0)
    assert noisy_poses(POSES, FaultConfig(), rng) == [(0, 1.0, 2.0, 0.5), (1, -1.0, 0.0, -3.0)]
    assert rng.random() == np.random.default_rng(0).random()  # no draw was made


def test_noise_is_drawn_x_y_yaw_per_robot_in_si() -> None:
    faults = FaultConfig(pose_noise=0.01, yaw_noise_deg=2.0)
    out = noisy_poses(POSES, faults, np.random.default_rng(3))
    draws = np.random.default_rng(3)
    for robot, (x, y, yaw) in enumerate(POSES):  # exact: the same draws, added in the same order
        expected = (robot, x + draws.normal(0.0, 0.01), y + draws.normal(0.0, 0.01),
                    yaw + draws.normal(0.0, math.radians(2.0)))
        assert out[robot] == expected


def test_drops_remove_whole_messages_at_their_rate() -> None:
    rng = np.random.default_rng(1)
    kept = sum(len(noisy_poses(POSES, FaultConfig(drop=0.3), rng)) for _ in range(2000))
    assert abs(kept / 4000 - 0.7) < 0.03  # binomial, 4000 trials: 1 sigma 0.007


def test_stamps_never_lie_ahead_of_the_clock() -> None:
    assert mocap_stamp_ns(1_000, 0.5, 10**12) == 1_000 + 500_000_000
    assert mocap_stamp_ns(1_000, 0.5, 2_000) == 2_000


@pytest.mark.parametrize(
    "field, value", [("drop", 1.0), ("pose_noise", -0.1), ("latency_s", math.nan), ("up_axis", "x")]
)
def test_bad_faults_are_named(field: str, value: object) -> None:
    with pytest.raises(ConfigError, match=field):
        FaultConfig(**{field: value})
