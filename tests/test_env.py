"""TrolleyQueue-v0: the Gymnasium contract, physics outcomes, bad input and resource use."""

from __future__ import annotations

import math
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import yaml
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import trolley_env  # noqa: F401  (registers the envs)
from trolley_env.config import ConfigError
from trolley_env.planning import Path as RefPath
from trolley_env.planning import PlanningError
from trolley_env.model import reference_distance
from trolley_env.scenarios import RandomHalls, builtin_names, load_scenario
from trolley_env.wrappers import SafetyShield

SCENARIOS = builtin_names() + ["random"]


def make(scenario: str = "straight", **kwargs):  # type: ignore[no-untyped-def]
    return gym.make("TrolleyQueue-v0", scenario=scenario, **kwargs)


def run(env: gym.Env, action, steps: int) -> tuple[dict, int]:  # type: ignore[type-arg]
    """Apply a constant action until the episode ends; return the last info and step count."""
    info: dict = {}
    for k in range(1, steps + 1):
        _, _, terminated, truncated, info = env.step(np.asarray(action, dtype=np.float32))
        if terminated or truncated:
            return info, k
    return info, steps


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_gymnasium_check_env(scenario: str) -> None:
    env = make(scenario, render_mode="rgb_array")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        gym_check_env(env.unwrapped)
    env.close()
    messages = [str(w.message) for w in caught]
    assert messages == [], messages


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_sb3_check_env(scenario: str) -> None:
    env = make(scenario)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        sb3_check_env(env.unwrapped, warn=True)
    env.close()
    messages = [str(w.message) for w in caught]
    assert messages == [], messages


def test_reset_info_and_spaces() -> None:
    env = make("right_angle")
    obs, info = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    assert obs.dtype == np.float32 and obs.shape == (36,)
    assert isinstance(info["path"], RefPath) and info["path"].poses.shape[1] == 3
    assert info["state"].shape == (6,) and info["phi"].shape == (2,)
    assert abs(info["L_error"]) < 1e-3
    assert "termination" not in info and info["is_success"] is False
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    assert set(info["reward_terms"]) == {"progress", "tracking", "heading", "formation", "effort", "success", "failure"}
    assert reward == pytest.approx(sum(info["reward_terms"].values()))
    assert info["cost"] in (0.0, 1.0)
    env.close()


def test_determinism_under_seed() -> None:
    actions = np.random.default_rng(1).uniform(-0.3, 1.0, (30, 4)).astype(np.float32)
    traces = []
    for _ in range(2):
        env = make("random")
        obs, _ = env.reset(seed=42)
        trace = [obs]
        for a in actions:
            trace.append(env.step(a)[0])
        traces.append(np.array(trace))
        env.close()
    # exact: both runs are in this process, on the same kernels; determinism under a seed is bit for bit
    np.testing.assert_array_equal(traces[0], traces[1])
    env = make("random")
    other, _ = env.reset(seed=43)
    env.close()
    assert not np.array_equal(other, traces[0][0])


def test_straight_drive_keeps_formation() -> None:
    env = make("straight")
    env.reset(seed=0)
    worst = 0.0
    for _ in range(60):
        _, _, terminated, truncated, info = env.step(np.array([0.8, 0.0, 0.8, 0.0], np.float32))
        worst = max(worst, abs(info["L_error"]))
        if terminated:
            break
    env.close()
    assert worst < 0.005  # the break is at 0.05 m; a straight drive stays well inside the free play
    assert "termination" not in info and not terminated  # 60 steps at 0.48 m/s: ~2.9 m of straight's 8 m
    assert info["progress"] > 2.0


def test_driving_apart_breaks_distance() -> None:
    env = make("straight")
    env.reset(seed=0)
    info, _ = run(env, [1.0, 0.0, -1.0, 0.0], 100)
    env.close()
    assert info["termination"] == "distance_break"
    assert abs(info["L_error"]) > 0.05


def test_spinning_one_robot_breaks_angle() -> None:
    env = make("straight")
    env.reset(seed=0)
    info, _ = run(env, [0.0, 1.0, 0.0, 0.0], 100)
    env.close()
    assert info["termination"] == "angle_break"
    assert abs(info["phi"][0]) > math.radians(60)


def test_reversing_into_wall_collides() -> None:
    env = make("straight")
    env.reset(seed=0)
    info, _ = run(env, [-1.0, 0.0, -1.0, 0.0], 200)
    env.close()
    assert info["termination"] == "collision"
    assert info["is_success"] is False and info["cost"] == 1.0


def test_time_limit_truncates() -> None:
    env = make("straight", config={"termination": {"time_limit_s": 1.0}})
    env.reset(seed=0)
    steps = 0
    while True:
        steps += 1
        _, _, terminated, truncated, _ = env.step(np.zeros(4, np.float32))
        if terminated or truncated:
            break
    env.close()
    assert truncated and not terminated and steps == 10


@pytest.mark.parametrize("bad", [
    np.array([np.nan, 0, 0, 0]), np.array([0, np.inf, 0, 0]), [0.0, 0.0, 0.0],
    ["0.1", "0", "0", "0"], np.array([0.1 + 1j, 0, 0, 0]), np.array([True, False, True, False]),  # not real numbers
])
def test_bad_actions_raise(bad: object) -> None:
    """Bare and under the shield: a ValueError naming the action, and nothing moves: the next good step is the
    episode's first, and lands bit for bit where a twin env that never saw the bad action does."""
    zeros = np.zeros(4, np.float32)
    for wrap in (lambda e: e, SafetyShield):
        env, twin = wrap(make("straight")), wrap(make("straight"))
        env.reset(seed=0)
        twin.reset(seed=0)
        with pytest.raises(ValueError, match="action"):
            env.step(bad)
        info, twin_info = env.step(zeros)[4], twin.step(zeros)[4]
        assert info["time"] == twin_info["time"] and np.array_equal(info["state"], twin_info["state"])
        env.close()
        twin.close()


def test_out_of_range_action_is_clipped_and_flagged() -> None:
    env = make("straight")
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.array([3.0, 0.0, 0.5, 0.0], np.float32))
    assert info["action_clipped"] is True
    assert info["command"][0] == pytest.approx(env.unwrapped.config.limits.v_max)
    _, _, _, _, info = env.step(np.array([0.5, 0.0, 0.5, 0.0], np.float32))
    assert info["action_clipped"] is False
    env.close()


def test_rgb_array_frames() -> None:
    env = make("u_turn", render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    env.close()
    cfg = env.unwrapped.config.render
    assert frame.shape == (cfg.height, cfg.width, 3) and frame.dtype == np.uint8
    assert frame.std() > 5.0  # not a blank image
    assert env.metadata["render_fps"] == 10


def test_scenario_file_and_options(tmp_path: Path) -> None:
    spec = load_scenario("straight").to_dict()
    spec.update(name="short", goal=[3.0, 0.0, 0.0], trolleys=3)
    path = tmp_path / "short.yaml"
    path.write_text(yaml.safe_dump(spec))
    env = make(str(path))
    _, info = env.reset(seed=0)
    assert info["scenario"].name == "short" and info["scenario"].trolleys == 3
    _, info = env.reset(seed=0, options={"scenario": "u_turn"})
    assert info["scenario"].name == "u_turn"
    env.close()


def test_a_reset_that_fails_keeps_the_envs_scenario(tmp_path: Path) -> None:
    """An option's scenario replaces the env's only once its reset succeeds: one that cannot be planned, or
    whose start is already at its goal, raises and leaves the next plain reset on the env's own scenario."""
    walled = load_scenario("straight").to_dict()
    walled.update(name="walled", map={**walled["map"], "obstacles": [{"type": "box", "center": [4.0, 0.0],
                                                                      "size": [0.4, 40.0]}]})
    at_goal = {**load_scenario("straight").to_dict(), "name": "at_goal", "goal": [0.1, 0.0, 0.0]}
    at_goal["start"] = [0.0, 0.0, 0.0]
    env = make("u_turn")
    env.reset(seed=0)
    for spec, match in ((walled, "goal unreachable"), (at_goal, r"at_goal: its start .* is 0.10 m from its goal, inside its "
                                                       r"goal_radius 0.3 m: an episode there would end at once")):
        path = tmp_path / f"{spec['name']}.yaml"
        path.write_text(yaml.safe_dump(spec))
        with pytest.raises(PlanningError, match=match):
            env.reset(options={"scenario": str(path)})
        with pytest.raises(RuntimeError, match="the last reset\\(\\) failed"):
            env.step(np.zeros(4, np.float32))
        _, info = env.reset(seed=0)
        assert info["scenario"].name == "u_turn"
    _, info = env.reset(seed=0, options={"scenario": "straight"})
    _, info = env.reset(seed=0)  # a reset that succeeded: its scenario stays
    assert info["scenario"].name == "straight"
    for bad in (["scenario"], "u_turn"):
        with pytest.raises(ValueError, match="options must be a mapping such as"):
            env.reset(options=bad)  # type: ignore[arg-type]
    env.close()


def test_mirrored_scenarios_pass_check_env() -> None:
    for name in ("right_angle_mirror", "u_turn_mirror"):
        env = make(name)
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            gym_check_env(env.unwrapped, skip_render_check=True)
            sb3_check_env(env.unwrapped, warn=True)
        env.close()
        assert [str(w.message) for w in caught] == []


def test_bad_config_and_scenario_fail_at_make() -> None:
    with pytest.raises(ConfigError, match=r"robot\.mass"):
        make("straight", config={"robot": {"mass": 0}})
    with pytest.raises(ConfigError, match="no_such"):
        make("no_such")
    with pytest.raises(ValueError, match="render_mode"), pytest.warns(UserWarning, match="render_mode"):
        make("straight", render_mode="ascii")


def test_random_halls_with_a_fixed_queue_length() -> None:
    env = make(RandomHalls(trolleys=4))
    names = set()
    for seed in range(3):
        _, info = env.reset(seed=seed)
        assert info["scenario"].trolleys == 4
        assert env.unwrapped.reference_distance == pytest.approx(reference_distance(4))
        names.add(info["scenario"].name)
    env.close()
    assert len(names) == 3
    with pytest.raises(ConfigError, match="trolleys"):
        RandomHalls(trolleys=0)


def test_random_scenarios_vary() -> None:
    env = make("random")
    seen = set()
    for seed in range(4):
        _, info = env.reset(seed=seed)
        seen.add((info["scenario"].name, info["scenario"].trolleys))
        assert info["path"].length > 1.0
    env.close()
    assert len(seen) == 4


def test_making_an_env_prints_nothing_on_stdout(capfd: pytest.CaptureFixture[str]) -> None:
    """PyBullet's connect message goes to stderr: a tool printing JSON on stdout keeps it clean."""
    env = make("straight")
    env.reset(seed=0)
    env.close()
    out, _ = capfd.readouterr()
    assert out == ""


def test_a_frame_shows_the_planned_path_and_the_goal() -> None:
    """rgb_array frames draw the plan on the floor: path-coloured pixels lie along the planned path."""
    from trolley_env.backends import pybullet_scene as scene

    env = make("right_angle", render_mode="rgb_array")
    _, info = env.reset(seed=0)
    frame = env.render()
    backend = env.unwrapped.backend
    window = scene.view_window(backend.config.render, info["scenario"].map, (0.0, 0.0))
    height, width = frame.shape[:2]
    cx, cy, half_w, half_h = window
    pixels = np.argwhere(np.all(frame == scene.PATH_COLOUR, axis=2))  # (row, col)
    assert len(pixels) > 100
    world = np.column_stack([cx - half_w + (pixels[:, 1] + 0.5) * 2 * half_w / width,
                             cy + half_h - (pixels[:, 0] + 0.5) * 2 * half_h / height])
    ref = info["path"]
    path = ref.pose_at(np.linspace(0.0, ref.length, 2000))[:, :2]  # every ~1 cm along the plan
    gap = np.min(np.linalg.norm(world[:, None, :] - path[None, :, :], axis=2), axis=1)
    metres_per_pixel = 2 * half_w / width
    assert np.max(gap) < 3 * metres_per_pixel  # every green pixel on the plan, within the line's 2 px
    # and the plan drawn along its whole length: every point past the queue standing on its start (the first
    # ~0.8 m of the midpoint's path lie under the trolleys) has a path pixel within 3 px
    ahead = path[np.linspace(0.0, ref.length, 2000) > 1.5]
    reach = np.min(np.linalg.norm(ahead[:, None, :] - world[None, :, :], axis=2), axis=1)
    assert np.max(reach) < 3 * metres_per_pixel, np.mean(reach < 3 * metres_per_pixel)
    goal = np.argwhere(np.all(frame == scene.GOAL_COLOUR, axis=2))
    goal_xy = np.column_stack([cx - half_w + (goal[:, 1] + 0.5) * 2 * half_w / width,
                               cy + half_h - (goal[:, 0] + 0.5) * 2 * half_h / height])
    radius = np.linalg.norm(goal_xy - np.array(info["scenario"].goal[:2]), axis=1)
    assert len(goal) > 20 and np.all(np.abs(radius - info["scenario"].goal_radius) < 0.1)
    env.close()


def test_a_fresh_process_prints_nothing_of_pybullet() -> None:
    """Making, stepping and closing an env prints nothing on stdout and no PyBullet banner on stderr."""
    import subprocess
    import sys

    script = ("import gymnasium as gym, numpy as np, trolley_env\n"
              "for _ in range(2):\n"
              "    env = gym.make('TrolleyQueue-v0', scenario='straight')\n"
              "    env.reset(seed=0)\n"
              "    env.step(np.zeros(4, np.float32))\n"
              "    env.close()\n")
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout == ""
    assert "argv[0]" not in done.stderr and "build time" not in done.stderr, done.stderr


def test_clearance_observation_shape_bounds_and_meaning() -> None:
    """observation.clearance: 11 more entries, each the distance (m) from a probe to the nearest obstacle."""
    from trolley_env.observation import CLEARANCE_RANGE, clearance_probes

    plain = make("straight")
    env = make("straight", config={"observation": {"clearance": True}})
    assert env.observation_space.shape == (plain.observation_space.shape[0] + 11,)
    obs, info = env.reset(seed=0)
    base, _ = plain.reset(seed=0)
    np.testing.assert_array_equal(obs[:-11], base)  # the other entries are unchanged
    clearance = obs[-11:]
    assert env.observation_space.contains(obs) and np.all(clearance <= CLEARANCE_RANGE)
    # straight: an empty corridor, walls at y = -2.5 and 2.5 (configs/scenarios/straight.yaml)
    from trolley_env.model import system_pose
    from trolley_env.planning.occupancy import Footprint

    scenario = info["scenario"]
    x, y, yaw = system_pose(info["state"])
    footprint = Footprint.for_system(scenario.trolleys)  # L_ref + a robot's length, the wider of trolley and robot
    probes = clearance_probes(footprint.length, footprint.width)
    px = x + math.cos(yaw) * probes[:, 0] - math.sin(yaw) * probes[:, 1]
    py = y + math.sin(yaw) * probes[:, 0] + math.cos(yaw) * probes[:, 1]
    x0, y0, x1, y1 = scenario.map.bounds
    walls = np.minimum.reduce([px - x0, x1 - px, py - y0, y1 - py])
    np.testing.assert_allclose(clearance, np.minimum(walls, CLEARANCE_RANGE), atol=1e-5)  # float32 entries
    assert np.all(clearance[6:8] < CLEARANCE_RANGE) and np.all(clearance[:6] == CLEARANCE_RANGE)  # the back wall is near
    for _ in range(5):
        obs, *_ = env.step(np.array([0.5, 0.0, 0.5, 0.0], np.float32))
        assert env.observation_space.contains(obs)
    env.close()
    plain.close()
    with pytest.raises(ConfigError, match="observation.clearance"):
        make("straight", config={"observation": {"clearance": "yes"}})
