"""TrolleyQueueReal-v0 against a fake robot side in this process: poses the backend rejects (stamps going
backwards, undecodable, tilted off the z axis, repeated) are counted by reason and reported, and end the episode as ``rejected_pose``."""

from __future__ import annotations

import time

import numpy as np
import pytest

from trolley_env.backends.base import BackendError
from trolley_env.config import EnvConfig
from trolley_env.real.backend import RealBackend
from trolley_env.scenarios import load_scenario
from tests.real_helpers import FakeRobots, free_endpoint, link_for, real_env, step_action


@pytest.mark.parametrize("fault", ["backwards", "undecodable", "tilted", "repeated_stamp", "rejected_then_stopped"])
def test_rejected_poses_are_counted_by_reason_and_reported(fault: str) -> None:
    """Poses that keep coming but are rejected end as ``rejected_pose``, counted by reason and named in the
    message; a repeated stamp (not rejected) and poses that stopped after a few rejected ones as ``stale_pose``."""
    fake = FakeRobots(link_for(free_endpoint()))
    backend = RealBackend(EnvConfig(), fake.link)
    try:
        backend.reset(load_scenario("straight"), np.zeros(6))
        backend.step(np.zeros(4))
        assert backend.rejected == [0, 0]
        if fault == "backwards":
            fake.rewind_s[0] = 5.0  # robot 0's mocap clock steps back 5 s: its poses are older than the last
        elif fault in ("undecodable", "rejected_then_stopped"):
            fake.garbage[0] = True
        elif fault == "tilted":
            fake.up_axis[0] = "y"  # robot 0's rigid body streamed Y-up: on its side, 90 deg from the z axis
        else:
            fake.repeat_stamp = True  # a frozen tracker: the same stamp again is not new, and not rejected
        if fault == "rejected_then_stopped":  # a few bad samples (10 ms apart), then the mocap dies
            time.sleep(0.035)
            fake.streaming = False
        with pytest.raises(BackendError) as err:
            for _ in range(10):
                backend.step(np.zeros(4))
        message = str(err.value)
        rejected = fault in ("backwards", "undecodable", "tilted")
        assert err.value.reason == ("rejected_pose" if rejected else "stale_pose"), message
        assert "no fresh pose of robot 0" in message, message
        assert message.startswith("rejected poses: " if rejected else "stale pose: "), message
        assert ("its poses kept coming but were rejected" in message) == rejected, message
        counts = backend.rejected_by_reason
        assert counts[1] == {"bad_attachment": 0, "undecodable": 0, "backwards": 0, "tilted": 0}
        assert backend.rejected == [sum(counts[0].values()), 0]
        if fault == "repeated_stamp":
            assert backend.rejected == [0, 0] and "rejected" not in message
            return
        kind = fault if fault in ("backwards", "tilted") else "undecodable"
        others = {"backwards", "undecodable", "tilted", "bad_attachment"} - {kind}
        # rejected: 0.3 s or more of a 100 Hz stream went bad before the stale timeout, 10 leaves room for a loaded
        # machine; stopped: the 35 ms of bad samples sent before the stream stopped (a stalled thread sends fewer)
        assert counts[0][kind] >= (10 if rejected else 1) and all(counts[0][other] == 0 for other in others), counts
        if not rejected:
            assert counts[0][kind] <= 6, counts
        why = {
            "backwards": "their stamps went backwards",
            "tilted": "they are tilted from the world's z axis by more than the link's max_pose_tilt_deg",
        }.get(kind, "their payload is not a CDR PoseStamped")
        assert f"{counts[0][kind]} poses of robot 0 were rejected since its last accepted one: {why}" in message
    finally:
        backend.close()
        fake.close()


def test_a_reset_after_the_mocap_clock_stepped_back_accepts_the_poses_again() -> None:
    """Stamps are ordered within an episode: after robot 0's mocap clock stepped back 5 s (its poses rejected as
    going backwards, ``rejected_pose``), the next reset takes the poses that keep coming, and steps go on."""
    fake = FakeRobots(link_for(free_endpoint()))
    backend = RealBackend(EnvConfig(), fake.link)
    try:
        scenario = load_scenario("straight")
        backend.reset(scenario, np.zeros(6))
        backend.step(np.zeros(4))
        fake.rewind_s[0] = 5.0
        with pytest.raises(BackendError) as err:
            for _ in range(10):
                backend.step(np.zeros(4))
        assert err.value.reason == "rejected_pose", str(err.value)
        backend.reset(scenario, np.zeros(6))  # raised no_pose before: every pose older than the last episode's
        for _ in range(3):
            backend.step(np.zeros(4))
        assert backend.rejected_by_reason[1]["backwards"] == 0
    finally:
        backend.close()
        fake.close()


def test_rejected_poses_end_the_episode_as_rejected_pose() -> None:
    """The env ends the episode with the backend's reason, ``rejected_pose``, not ``stale_pose``."""
    fake = FakeRobots(link_for(free_endpoint()))
    try:
        env = real_env(fake)
        env.reset(seed=0)
        env.step(step_action(1))
        fake.rewind_s[1] = 5.0  # the follower's mocap clock steps back
        for k in range(2, 12):
            _, _, terminated, _, info = env.step(step_action(k))
            if terminated:
                break
        assert terminated and info["termination"] == "rejected_pose" and not info["is_success"]
        env.close()
    finally:
        fake.close()
