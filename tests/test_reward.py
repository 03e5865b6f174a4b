"""Reward terms (sign and size of each), the continuous path projection behind progress and the lookahead, and
the termination thresholds and precedence."""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import numpy as np
import pytest

import trolley_env  # noqa: F401  (registers the envs)
from trolley_env import model
from trolley_env.config import EnvConfig, RewardConfig, load_config
from trolley_env.observation import Snapshot
from trolley_env.outcome import max_steps, reward_terms, termination
from trolley_env.planning import plan
from trolley_env.scenarios import load_scenario
from trolley_env.tracking import PathErrors, PathProgress

NO_NOISE = {"start": {"position_noise": 0.0, "yaw_noise_deg": 0.0}}


def kinematic_env(kinematic_backend: Any, scenario: str = "straight") -> gym.Env[Any, Any]:
    env = gym.make("TrolleyQueue-v0", scenario=scenario, config=NO_NOISE, backend=kinematic_backend)
    env.reset(seed=0)
    return env


def place(env: gym.Env[Any, Any], state: np.ndarray) -> None:
    """Move the kinematic backend's robots (tests only), so the next step starts from ``state``."""
    env.unwrapped.backend.state = np.array(state, dtype=float)


def test_default_weights_are_the_documented_ones() -> None:
    w = RewardConfig()
    assert (w.progress, w.tracking, w.heading, w.formation, w.effort, w.success, w.failure) == (
        1.0, 0.05, 0.05, 0.2, 0.01, 50.0, 20.0,
    )
    assert EnvConfig().reward == w  # configs/env.yaml agrees (test_config checks the file is the defaults)


def test_progress_is_smooth_at_constant_speed(kinematic_backend: Any) -> None:
    """Full speed along the straight path: progress 1.0 every step (not 0 / 1.67 as the nearest pose gave)."""
    env = kinematic_env(kinematic_backend)
    progress, obs15 = [], []
    for _ in range(40):
        obs, _, terminated, _, info = env.step(np.array([1.0, 0.0, 1.0, 0.0], dtype=np.float32))
        progress.append(info["reward_terms"]["progress"])
        obs15.append(obs[15])
        assert not terminated
    env.close()
    np.testing.assert_allclose(progress, 1.0, atol=1e-6)
    np.testing.assert_allclose(np.diff(obs15), 0.06 / 8.0, atol=1e-6)  # 6 cm a step of an 8 m path


def test_projection_is_continuous_on_a_curved_path() -> None:
    """Poses 5 cm beside the U-turn, 3 cm of arc apart: s, the errors and the lookahead move smoothly."""
    scenario = load_scenario("u_turn")
    path = plan(scenario, EnvConfig())
    tracker = PathProgress(path)
    s_ref = np.arange(0.0, path.length - 0.5, 0.03)
    poses = path.pose_at(s_ref)
    poses[:, 0] -= 0.05 * np.sin(poses[:, 2])
    poses[:, 1] += 0.05 * np.cos(poses[:, 2])
    s, lateral, first = [], [], []
    for pose in poses:
        errors = tracker.update(pose)
        s.append(errors.s)
        lateral.append(errors.lateral)
        first.append(tracker.lookahead(pose, 1, 0.5)[0, :2])
    steps = np.diff(s)
    assert np.all(steps > 0.0)
    assert np.max(np.abs(steps - 0.03)) < 0.01  # the nearest pose jumps by 0 or 0.1 m
    np.testing.assert_allclose(lateral, 0.05, atol=0.005)
    assert np.max(np.linalg.norm(np.diff(first, axis=0), axis=1)) < 0.03  # nearest pose: 0.1 m jumps


def test_tracking_and_heading_penalties(kinematic_backend: Any) -> None:
    env = kinematic_env(kinematic_backend)
    w = env.unwrapped.config.reward
    l_ref = env.unwrapped.reference_distance
    start = model.state_from_pose([0.0, 0.3, 0.0], l_ref)  # 0.3 m left of the straight path
    place(env, start)
    *_, info = env.step(np.zeros(4, dtype=np.float32))
    terms = info["reward_terms"]
    assert terms["tracking"] == pytest.approx(-w.tracking * 0.3**2)
    assert terms["heading"] == pytest.approx(0.0, abs=1e-12)
    place(env, model.state_from_pose([0.0, 0.0, 0.2], l_ref))  # turned 0.2 rad on the path
    *_, info = env.step(np.zeros(4, dtype=np.float32))
    assert info["reward_terms"]["heading"] == pytest.approx(-w.heading * 0.2**2)
    assert info["reward_terms"]["tracking"] == pytest.approx(0.0, abs=1e-12)
    env.close()


def test_formation_and_effort_penalties(kinematic_backend: Any) -> None:
    env = kinematic_env(kinematic_backend)
    cfg = env.unwrapped.config
    l_ref = env.unwrapped.reference_distance
    phi = (math.radians(30.0), math.radians(-15.0))
    place(env, model.state_from_pose([0.0, 0.0, 0.0], l_ref + 0.02, phi=phi))
    action = np.array([0.0, 0.5, 0.0, -0.5], dtype=np.float32)
    *_, info = env.step(action)
    terms = info["reward_terms"]
    measured_phi = np.asarray(info["phi"]) / math.radians(cfg.termination.angle_limit_deg)
    expected = -cfg.reward.formation * ((info["L_error"] / 0.05) ** 2 + np.mean(measured_phi**2))
    assert info["L_error"] == pytest.approx(0.02, abs=1e-9)
    assert terms["formation"] == pytest.approx(expected) and terms["formation"] < -0.03
    assert terms["effort"] == pytest.approx(-cfg.reward.effort * 0.125)  # mean of 0, 0.25, 0, 0.25
    env.close()


def test_progress_is_negative_when_reversing(kinematic_backend: Any) -> None:
    env = kinematic_env(kinematic_backend)
    env.step(np.array([1.0, 0.0, 1.0, 0.0], dtype=np.float32))
    *_, info = env.step(np.array([-0.5, 0.0, -0.5, 0.0], dtype=np.float32))
    assert info["reward_terms"]["progress"] == pytest.approx(-0.5, abs=1e-6)
    env.close()


def test_success_and_failure_are_paid_once(kinematic_backend: Any) -> None:
    env = kinematic_env(kinematic_backend)
    w = env.unwrapped.config.reward
    l_ref = env.unwrapped.reference_distance
    goal = env.unwrapped._current.goal
    place(env, model.state_from_pose([goal[0] - 0.05, goal[1], 0.0], l_ref))
    _, reward, terminated, _, info = env.step(np.array([1.0, 0.0, 1.0, 0.0], dtype=np.float32))
    assert terminated and info["termination"] == "goal_reached"
    assert info["reward_terms"]["success"] == w.success and info["reward_terms"]["failure"] == 0.0
    assert reward == pytest.approx(sum(info["reward_terms"].values()))
    env.reset(seed=0)
    place(env, model.state_from_pose([0.0, 0.0, 0.0], l_ref + 0.06))
    _, reward, terminated, _, info = env.step(np.zeros(4, dtype=np.float32))
    assert terminated and info["termination"] == "distance_break"
    assert info["reward_terms"]["failure"] == -w.failure and info["reward_terms"]["success"] == 0.0
    env.close()


def test_full_speed_progress_outweighs_the_shaping_penalties() -> None:
    """The weights' intent (README, Reward): driving at full speed 0.5 m off the path, 0.3 rad off its
    heading, 2 cm off L_ref with both robots at 40 deg still earns more than standing still on it."""
    config = EnvConfig()
    off = Snapshot(np.zeros(3), np.radians([40.0, -40.0]), 0.02, PathErrors(0, 0.0, 0.5, 0.3))
    full_speed = config.limits.v_max * config.dt  # m of progress in one step
    moving = reward_terms(config, off, full_speed, np.ones(4), None)  # the env's own reward
    on_path = Snapshot(np.zeros(3), np.zeros(2), 0.0, PathErrors(0, 0.0, 0.0, 0.0))
    standing = reward_terms(config, on_path, 0.0, np.zeros(4), None)
    assert sum(standing.values()) == 0.0
    assert sum(moving.values()) > 0.8  # 1 - 0.25 w_tracking - 0.09 w_heading - 0.604 w_formation - w_effort
    w = RewardConfig()  # each term as the README's Reward section writes it
    assert moving["formation"] == pytest.approx(-w.formation * (0.4**2 + (40 / 60) ** 2), rel=1e-12)


def _snapshot(l_error: float = 0.0, phi_deg: tuple[float, float] = (0.0, 0.0), xy: tuple[float, float] = (0.0, 0.0)
              ) -> Snapshot:
    """A plant snapshot with the given distance error (m), steering angles (deg) and midpoint (m)."""
    return Snapshot(np.array([*xy, 0.0]), np.radians(phi_deg), l_error, PathErrors(0, 0.0, 0.0, 0.0))


def test_termination_thresholds_and_precedence() -> None:
    """outcome.termination: strict limits (a break past 5 cm or 60 deg, the goal within its radius inclusive),
    and one reason when several hold at once: collision, then distance, then angle, then the goal."""
    config, scenario = EnvConfig(), load_scenario("straight")  # goal (8, 0), radius 0.3 m
    tol, limit = config.termination.distance_tolerance, config.termination.angle_limit_deg
    at_goal = (scenario.goal[0] - scenario.goal_radius, 0.0)
    cases = [
        (_snapshot(l_error=tol), False, None),  # on the limit: not yet broken
        (_snapshot(l_error=-math.nextafter(tol, 1.0)), False, "distance_break"),
        (_snapshot(phi_deg=(limit, -limit)), False, None),
        (_snapshot(phi_deg=(0.0, -(limit + 1e-9))), False, "angle_break"),
        (_snapshot(xy=at_goal), False, "goal_reached"),  # on the radius: reached
        (_snapshot(xy=(at_goal[0] - 1e-9, 0.0)), False, None),
        (_snapshot(l_error=2 * tol, phi_deg=(90.0, 0.0), xy=at_goal), True, "collision"),
        (_snapshot(l_error=2 * tol, phi_deg=(90.0, 0.0), xy=at_goal), False, "distance_break"),
        (_snapshot(phi_deg=(90.0, 0.0), xy=at_goal), False, "angle_break"),
    ]
    assert [termination(config, snap, collision, scenario) for snap, collision, _ in cases] == [c[2] for c in cases]


def test_the_step_limit_defaults_to_three_times_the_path_at_full_speed() -> None:
    cfg = EnvConfig()  # 3 x 12 m / 0.6 m/s + 20 s = 80 s: 800 steps at 10 Hz
    assert max_steps(cfg, 12.0) == math.ceil((3.0 * 12.0 / cfg.limits.v_max + 20.0) * cfg.control_hz)
    assert max_steps(load_config({"termination": {"time_limit_s": 0.55}}), 12.0) == math.ceil(0.55 * cfg.control_hz)
    env = gym.make("TrolleyQueue-v0", scenario="straight")
    _, info = env.reset(seed=0)
    assert env.unwrapped._max_steps == max_steps(cfg, info["path"].length)
    env.close()
