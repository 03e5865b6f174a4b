"""The residual action (trolley_env/residual.py) and its pure-pursuit tracker (trolley_env/tracking.py): the
tracker plus the scaled action inside the shield, steering toward the path, the midpoint on the path through a
bend, and never stopping (issue 17's deadlock)."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest

import trolley_env  # noqa: F401  (registers the envs)
from trolley_env import model
from trolley_env.planning.path import Path as RefPath
from trolley_env.residual import TrackerResidual
from trolley_env.tracking import PursuitTracker
from trolley_env.wrappers import SafetyShield


def test_tracker_residual_sends_the_tracker_plus_the_scaled_action() -> None:
    """An action of zeros drives the pursuit tracker's command; the policy's action moves it by scale."""
    env = TrackerResidual(SafetyShield(gym.make("TrolleyQueue-v0", scenario="right_angle")), scale=0.5)
    plain = gym.make("TrolleyQueue-v0", scenario="right_angle")
    assert env.observation_space.shape == (plain.observation_space.shape[0] + 4,)
    plain.close()
    obs, info = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    tracker = obs[-4:].copy()  # the tracker's next command, normalised, in the observation
    _, _, _, _, info = env.step(np.zeros(4, np.float32))
    # the observation and the action are float32, the tracker's command float64: 6e-8 at values <= 1
    np.testing.assert_allclose(info["tracker"]["action"], tracker, atol=1e-6)
    np.testing.assert_allclose(info["tracker"]["u_tracker"] / [0.6, 1.0, 0.6, 1.0], tracker, atol=1e-6)
    obs, _, _, _, info = env.step(np.array([-1.0, 0.0, -1.0, 0.0], np.float32))
    # the float32 action against float64 arithmetic: approx's 1e-6 relative covers float32's 6e-8
    assert info["tracker"]["action"][0] == pytest.approx(np.clip(info["tracker"]["u_tracker"][0] / 0.6 - 0.5, -1, 1))
    done, steps = False, 0
    while not done:  # the tracker alone, inside the shield, reaches the goal of this scenario
        obs, _, terminated, truncated, info = env.step(np.zeros(4, np.float32))
        done, steps = terminated or truncated, steps + 1
    assert info["termination"] == "goal_reached", info.get("termination")
    env.close()
    with pytest.raises(ValueError, match="scale must be"):
        TrackerResidual(gym.make("TrolleyQueue-v0"), scale=0.0)
    with pytest.raises(ValueError, match="speed must lie in"):
        TrackerResidual(gym.make("TrolleyQueue-v0"), speed=2.0)



def test_tracker_residual_flags_an_action_out_of_range() -> None:
    """An action outside [-1, 1] is clipped before it is scaled and flagged, as the bare env and the shield flag
    theirs (the shield below sees only the in-range sum, so the flag must come from here)."""
    env = TrackerResidual(SafetyShield(gym.make("TrolleyQueue-v0", scenario="straight")), scale=0.3)
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.array([0.5, 0.0, 0.5, 0.0], np.float32))
    assert info["action_clipped"] is False
    _, _, _, _, info = env.step(np.array([5.0, 0.0, 0.0, 0.0], np.float32))
    assert info["action_clipped"] is True
    u_tracker = info["tracker"]["u_tracker"] / np.array([0.6, 1.0, 0.6, 1.0])
    np.testing.assert_allclose(info["tracker"]["action"][0], min(u_tracker[0] + 0.3, 1.0), atol=1e-6)  # float32 action
    env.close()

def _straight_path(length: float = 10.0) -> RefPath:
    xs = np.linspace(0.0, length, 101)
    return RefPath.from_poses(np.column_stack([xs, np.zeros_like(xs), np.zeros_like(xs)]))


def test_pursuit_tracker_steers_toward_the_path_within_the_limits() -> None:
    tracker = PursuitTracker(v_max=0.6, w_max=1.0, speed=0.5, lookahead=0.6)
    path = _straight_path()
    on_path = np.array([2.0, 0.0, 0.0, 0.8, 0.0, 0.0])  # leader at x=2, follower at x=0.8, both along the path
    np.testing.assert_allclose(tracker.command(on_path, path, 1.4, 1.2), [0.5, 0.0, 0.5, 0.0], atol=1e-12)
    left = on_path + np.array([0.0, 0.3, 0.0, 0.0, 0.3, 0.0])  # both 0.3 m left of the path: turn right
    u = tracker.command(left, path, 1.4, 1.2)
    assert np.all(u[[1, 3]] < 0.0) and np.all(u[[0, 2]] == 0.5)
    sharp = tracker.command(on_path + np.array([0, 0, 1.2, 0, 0, 1.2]), path, 1.4, 1.2)  # headings 69 deg off
    assert np.all(np.abs(sharp[[1, 3]]) <= 1.0) and np.all(sharp[[1, 3]] == -1.0)  # saturated at w_max


def _bend_path(radius: float = 3.0) -> RefPath:
    """4 m straight, a quarter circle of ``radius`` (m) to the left, 6 m straight: a 90 deg bend."""
    th = np.linspace(0.0, 0.5 * math.pi, 200)
    lead_in = np.column_stack([np.linspace(-4.0, 0.0, 60, endpoint=False), np.zeros(60), np.zeros(60)])
    arc = np.column_stack([radius * np.sin(th), radius * (1.0 - np.cos(th)), th])
    ys = np.linspace(radius, radius + 6.0, 100)[1:]
    lead_out = np.column_stack([np.full_like(ys, radius), ys, np.full_like(ys, 0.5 * math.pi)])
    return RefPath.from_poses(np.vstack([lead_in, arc, lead_out]))


def test_pursuit_tracker_keeps_the_queues_midpoint_on_the_path_through_a_bend() -> None:
    """The tangent targets (issue 17's collisions): driven by the tracker alone on the kinematic model, the
    midpoint stays within 5 cm of the path through a 90 deg bend of radius 3 m (1.5 cm measured; targets on
    the path itself, ``P(s +- L/2 + lookahead)``, cut the corner by 16 cm on the same bend)."""
    tracker = PursuitTracker(v_max=0.6, w_max=1.0, speed=0.6, lookahead=0.6)
    path = _bend_path()
    arc = np.linspace(0.0, path.length, 3000)
    points = path.pose_at(arc)[:, :2]
    x = model.state_from_pose([-4.0, 0.0, 0.0], model.reference_distance(5))
    worst, s = 0.0, 0.0
    for _ in range(400):
        gaps = np.linalg.norm(points - 0.5 * (x[0:2] + x[3:5]), axis=1)
        worst, s = max(worst, float(np.min(gaps))), float(arc[np.argmin(gaps)])
        if s > path.length - 1.0:
            break
        x = model.step(x, tracker.command(x, path, s, float(np.hypot(*(x[0:2] - x[3:5])))), 0.1)
    assert s > path.length - 1.0 and worst < 0.05, (s, worst)  # through the bend, the midpoint on the path


def test_pursuit_tracker_never_stops_when_its_target_is_behind() -> None:
    """The deadlock of issue 17: robots turned away from their targets must keep moving, at the reduced speed."""
    tracker = PursuitTracker(v_max=0.6, w_max=1.0, speed=0.6, lookahead=0.6, min_speed_fraction=0.5)
    path = _straight_path()
    backwards = np.array([2.0, 0.0, math.pi, 0.8, 0.0, math.pi])  # both facing against the path
    u = tracker.command(backwards, path, 1.4, 1.2)
    np.testing.assert_allclose(u[[0, 2]], [0.3, 0.3])  # the tracker's floor speed, float64: rtol 1e-7
    assert np.all(np.abs(u[[1, 3]]) > 0.0)  # and turning back toward it
    past_end = np.array([10.5, 0.0, 0.0, 9.3, 0.0, 0.0])  # beyond the path's end: straight on, full speed
    np.testing.assert_allclose(tracker.command(past_end, path, 9.9, 1.2), [0.6, 0.0, 0.6, 0.0], atol=1e-9)
    # never, anywhere: robots at random poses around the path, facing anywhere, at any progress
    rng = np.random.default_rng(0)
    speeds = set()
    for _ in range(2000):
        state = np.concatenate([[*rng.uniform(-3, 13, 1), *rng.uniform(-4, 4, 1), rng.uniform(-math.pi, math.pi)]
                                for _ in range(2)])
        u = tracker.command(state, path, float(rng.uniform(0, path.length)), 1.2)
        speeds.update(np.round(u[[0, 2]], 12).tolist())
        assert np.all(np.abs(u[[1, 3]]) <= 1.0)
    assert speeds == {0.3, 0.6}  # the cruise speed, or the floor while the target is behind: never zero
