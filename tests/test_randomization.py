"""The imperfect world (EnvConfig.randomization): off changes nothing, draws, physics, noise, latency, dead time."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest

import trolley_env  # noqa: F401  (registers the envs)
from tests.conftest import KinematicBackend
from trolley_env import model
from trolley_env.backends.imperfect import ImperfectBackend
from trolley_env.config import RANDOMIZATION_BOUNDS, ConfigError, EnvConfig, config_to_dict, load_config
from trolley_env.evaluation.episode import run_episode
from trolley_env.evaluation.metrics import episode_metrics
from trolley_env.randomization import PHYSICS_FACTORS, physical_config
from trolley_env.tracking import PathProgress

RANDOMIZED = Path(__file__).resolve().parents[1] / "configs" / "randomized.yaml"


def randomized(**factors: Any) -> dict[str, Any]:
    """An env config mapping with randomization on and only ``factors`` set."""
    return {"randomization": {"enabled": True, **factors}}


def kinematic_env(**factors: Any) -> tuple[gym.Env, list[KinematicBackend]]:  # type: ignore[type-arg]
    built: list[KinematicBackend] = []

    def factory(config: EnvConfig, render_mode: str | None) -> KinematicBackend:
        built.append(KinematicBackend(config, render_mode))
        return built[-1]

    env = gym.make("TrolleyQueue-v0", scenario="straight", config=randomized(**factors), backend=factory)
    return env, built


def rollout(config: Any, seed: int, steps: int = 25) -> list[tuple[np.ndarray, dict[str, Any]]]:
    env = gym.make("TrolleyQueue-v0", scenario="random", config=config)
    obs, info = env.reset(seed=seed)
    out = [(obs, info)]
    rng = np.random.default_rng(1)
    for _ in range(steps):
        obs, _, terminated, truncated, info = env.step(rng.uniform(-0.3, 1.0, 4).astype(np.float32))
        out.append((obs, info))
        if terminated or truncated:
            break
    env.close()
    return out


def test_section_off_is_bit_identical() -> None:
    # exact: both rollouts run in this process on the same kernels; only the wrapping could differ
    disabled = config_to_dict(load_config(RANDOMIZED))
    disabled["randomization"]["enabled"] = False
    plain, off = rollout(None, seed=11), rollout(disabled, seed=11)
    assert len(plain) == len(off)
    for (obs_a, info_a), (obs_b, info_b) in zip(plain, off):
        assert np.array_equal(obs_a, obs_b)
        assert info_a.keys() == info_b.keys()
        assert "physics" not in info_a
        for key in ("state", "phi", "L_error", "progress", "time", "cost"):
            assert np.array_equal(info_a[key], info_b[key]), key


def test_nominal_switches_the_section_off_and_keeps_the_rest() -> None:
    randomized = load_config(RANDOMIZED)
    nominal = randomized.nominal()
    assert randomized.randomization.enabled and not nominal.randomization.enabled
    assert nominal.randomization.pose_noise == randomized.randomization.pose_noise
    assert dataclasses.replace(nominal, randomization=randomized.randomization) == randomized


def test_draws_stay_in_range_and_repeat_with_the_seed() -> None:
    config = load_config(RANDOMIZED)
    env = gym.make("TrolleyQueue-v0", scenario="straight", config=config)
    draws = [env.reset(seed=s)[1]["physics"] for s in range(6)]
    assert env.reset(seed=3)[1]["physics"] == draws[3]
    env.close()
    factors = config.randomization.factors
    assert set(factors) == set(RANDOMIZATION_BOUNDS)
    for d in draws:
        assert d.keys() == factors.keys()
        for name, value in d.items():
            low, high = factors[name]
            assert low <= value <= high, name
    for name in factors:  # six seeds, six different values of every factor
        assert len({d[name] for d in draws}) == 6, name


def test_drawn_physics_reaches_pybullet() -> None:
    env = gym.make("TrolleyQueue-v0", scenario="straight", config=RANDOMIZED)
    for seed in (0, 1):
        _, info = env.reset(seed=seed)
        d = info["physics"]
        sim = env.unwrapped.backend.inner
        client, body = sim.client, sim.body
        assert client.getDynamicsInfo(body, 2)[0] == pytest.approx(d["robot_mass"])
        assert client.getDynamicsInfo(body, 4)[0] == pytest.approx(d["trolley_mass"])
        dyn = sim._dynamics
        assert dyn.drives[0].force_max == pytest.approx(0.5 * d["drive_force_max"])
        assert dyn.couplings.holding == pytest.approx(d["holding_force"])
        assert dyn.rolling == pytest.approx(d["rolling_resistance"] * d["trolley_mass"] * 9.81)
        # the wheel loop keeps its nominal gain in N per m/s
        assert dyn.drives[1].gain == pytest.approx(0.5 * 40.0 * 8.0)
    env.close()


def test_physical_config_applies_every_factor() -> None:
    base = EnvConfig()
    draws = {name: float(np.mean(RANDOMIZATION_BOUNDS[name][:2])) for name in PHYSICS_FACTORS}
    cfg = physical_config(base, draws)
    assert (cfg.trolley.mass, cfg.trolley.rolling_resistance) == (draws["trolley_mass"], draws["rolling_resistance"])
    assert (cfg.coupling.free_play, cfg.coupling.stiffness) == (draws["free_play"], draws["stiffness"])
    assert cfg.coupling.holding_force == draws["holding_force"]
    assert (cfg.robot.drive_force_max, cfg.robot.lateral_grip) == (draws["drive_force_max"], draws["lateral_grip"])
    assert cfg.robot.mass * cfg.robot.speed_gain == pytest.approx(base.robot.mass * base.robot.speed_gain)
    with pytest.raises(ValueError, match="unknown randomization factor"):
        physical_config(base, {"mass": 1.0})


def test_pose_noise_is_applied_with_its_std() -> None:
    env, _ = kinematic_env(pose_noise=[0.01, 0.01], yaw_noise_deg=[2.0, 2.0])
    env.reset(seed=0)
    errors = []
    for _ in range(400):
        _, _, _, _, info = env.step(np.zeros(4, dtype=np.float32))
        errors.append(info["state"] - info["true_state"])
    e = np.array(errors)
    assert np.std(e[:, [0, 1, 3, 4]]) == pytest.approx(0.01, rel=0.1)
    assert np.std(e[:, [2, 5]]) == pytest.approx(math.radians(2.0), rel=0.1)
    assert abs(np.mean(e)) < 0.002


def test_latency_delivers_the_state_of_one_period_ago() -> None:
    env, built = kinematic_env(latency_s=[0.1, 0.1])
    env.reset(seed=0)
    truths = []
    for _ in range(8):
        _, _, _, _, info = env.step(np.array([1.0, 0.5, 1.0, 0.5], dtype=np.float32))
        truths.append(info["true_state"])
        if len(truths) > 1:
            np.testing.assert_allclose(info["state"], truths[-2], atol=1e-12)
    assert not np.allclose(truths[-1], truths[-2])
    # half a period: halfway between the last two true states
    env, _ = kinematic_env(latency_s=[0.05, 0.05])
    env.reset(seed=0)
    a = env.step(np.array([1.0, 0.0, 1.0, 0.0], dtype=np.float32))[4]["true_state"]
    info = env.step(np.array([1.0, 0.0, 1.0, 0.0], dtype=np.float32))[4]
    np.testing.assert_allclose(info["state"], 0.5 * (a + info["true_state"]), atol=1e-12)


def test_dead_time_delays_the_commands_the_backend_receives() -> None:
    env, built = kinematic_env(dead_time_s=[0.2, 0.2])
    env.reset(seed=0)
    action = np.array([1.0, 0.0, 1.0, 0.0], dtype=np.float32)
    for _ in range(4):
        env.step(action)
    sent = np.array(built[0].commands)
    np.testing.assert_array_equal(sent[:2], 0.0)
    np.testing.assert_allclose(sent[2:], [[0.6, 0.0, 0.6, 0.0]] * 2)
    env, built = kinematic_env(dead_time_s=[0.025, 0.025])  # a quarter period: 3/4 of the first step
    env.reset(seed=0)
    env.step(action)
    env.step(action)
    np.testing.assert_allclose(np.array(built[0].commands)[:, 0], [0.45, 0.6])


def test_dead_time_is_visible_in_pybullet_velocities() -> None:
    def speeds(config: Any) -> np.ndarray:
        env = gym.make("TrolleyQueue-v0", scenario="straight", config=config)
        env.reset(seed=0)
        out = [env.step(np.array([1.0, 0.0, 1.0, 0.0], dtype=np.float32))[4] for _ in range(3)]
        env.close()
        return np.array([info.get("true_state", info["state"])[0] for info in out])

    delayed, prompt = speeds(randomized(dead_time_s=[0.2, 0.2])), speeds(None)
    x0 = delayed[0]
    assert abs(delayed[1] - x0) < 1e-6 and prompt[1] - prompt[0] > 0.01


def test_jitter_moves_the_sample_between_neighbouring_instants() -> None:
    env, _ = kinematic_env(jitter_s=[0.04, 0.04], latency_s=[0.05, 0.05])
    env.reset(seed=0)
    previous = None
    offsets = []
    for _ in range(30):
        info = env.step(np.array([1.0, 0.0, 1.0, 0.0], dtype=np.float32))[4]
        if previous is not None:  # straight at 0.6 m/s: x is linear in time
            offsets.append((info["true_state"][0] - info["state"][0]) / 0.6)
        previous = info
    offsets = np.array(offsets)
    assert np.all(offsets >= 0.01 - 1e-9) and np.all(offsets <= 0.09 + 1e-9)
    assert np.std(offsets) > 0.01


def test_velocities_from_noisy_poses() -> None:
    env, _ = kinematic_env(pose_noise=[0.005, 0.005], velocity_from_poses=True)
    env.reset(seed=0)
    obs = [env.step(np.array([0.5, 0.0, 0.5, 0.0], dtype=np.float32))[0] for _ in range(30)]
    v0 = np.array([o[5] for o in obs[10:]]) * 0.6  # measured v0 (m/s)
    assert np.mean(v0) == pytest.approx(0.3, abs=0.03)
    assert np.std(v0) > 0.01  # truth would be exactly 0.3 every step


@pytest.mark.parametrize(
    ("section", "match"),
    [
        ({"trolley_mass": [20.0, 10.0]}, "randomization.trolley_mass: must be a range"),
        ({"latency_s": [10.0, 20.0]}, r"randomization.latency_s: must lie within \[0, 0.5\] s"),
        ({"mass": [1.0, 2.0]}, "unknown key.*randomization.mass"),
        ({"pose_noise": [0.01]}, "randomization.pose_noise: must have 2 entries"),
    ],
)
def test_bad_sections_name_the_field(section: dict[str, Any], match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        load_config({"randomization": section})


def test_physical_factors_need_a_backend_that_can_change_physics() -> None:
    with pytest.raises(ConfigError, match="randomization.trolley_mass: the KinematicBackend backend cannot"):
        config = load_config(randomized(trolley_mass=[10.0, 12.0]))
        ImperfectBackend(KinematicBackend(EnvConfig()), config, np.random.default_rng)


def test_pose_noise_alone_never_ends_an_episode() -> None:
    """A queue splits by its true geometry: 3 cm of mocap noise on a standing system breaks nothing."""
    env = gym.make("TrolleyQueue-v0", scenario="straight", config=randomized(pose_noise=[0.03, 0.03]))
    _, info = env.reset(seed=0)
    measured, plant, costs = [info["L_error_measured"]], [info["L_error"]], []
    for _ in range(100):
        _, _, terminated, truncated, info = env.step(np.zeros(4, dtype=np.float32))
        assert not (terminated or truncated), info.get("termination")
        measured.append(info["L_error_measured"])
        plant.append(info["L_error"])
        costs.append(info["cost"])
        assert info["L_error"] == pytest.approx(
            float(np.hypot(*(info["true_state"][:2] - info["true_state"][3:5]))) - env.unwrapped.reference_distance
        )
    env.close()
    assert max(abs(e) for e in measured) > 0.05  # the sensor alone would have called a distance break
    assert max(abs(e) for e in plant) < 0.005 and not any(costs)  # the plant stands still, in the safe set


def test_progress_is_the_plants_and_progress_measured_the_sensors() -> None:
    """``info["progress"]`` projects the true pose, ``progress_measured`` the measured one (what the
    observation and ``TrackerResidual`` use), each with its own projection window moved along."""
    env = gym.make("TrolleyQueue-v0", scenario="right_angle", config=randomized(pose_noise=[0.05, 0.05]))
    _, info = env.reset(seed=3)
    plant, sensor = PathProgress(info["path"]), PathProgress(info["path"])
    differ = 0
    for step in range(60):
        assert info["progress"] == plant.update(model.system_pose(info.get("true_state", info["state"]))).s
        assert info["progress_measured"] == sensor.update(model.system_pose(info["state"])).s
        differ += info["progress"] != info["progress_measured"]
        _, _, terminated, truncated, info = env.step(np.array([0.8, 0.0, 0.8, 0.0], dtype=np.float32))
        assert not (terminated or truncated)
    env.close()
    assert differ > 50  # 5 cm of pose noise moves the measured projection off the true one


class _StandStill:
    """A policy (the evaluation layer's ``reset(info, env)`` / ``act(obs, info)``) that commands zeros."""

    def reset(self, info: dict[str, Any], env: gym.Env) -> None:  # type: ignore[type-arg]
        pass

    def act(self, obs: Any, info: dict[str, Any]) -> np.ndarray:
        return np.zeros(4, dtype=np.float32)


def test_episode_metrics_are_the_plants_and_the_sensors_are_reported_beside() -> None:
    """The evaluation layer's log and metrics (what the evaluation JSON and every sweep row hold) are the true
    state's; the measured maxima sit beside them under their own ``*_measured`` names."""
    env = gym.make("TrolleyQueue-v0", scenario="straight", config=randomized(pose_noise=[0.03, 0.03]),
                   max_episode_steps=40)
    infos: list[dict[str, Any]] = []
    log = run_episode(env, _StandStill(), seed=0, recorder=None)
    env.reset(seed=0)  # the same episode again, read step by step
    for _ in range(40):
        infos.append(env.step(np.zeros(4, dtype=np.float32))[4])
    l_ref = env.unwrapped.reference_distance
    env.close()
    true_err = [abs(float(np.hypot(*(i["true_state"][:2] - i["true_state"][3:5]))) - l_ref) for i in infos]
    measured_err = [abs(float(np.hypot(*(i["state"][:2] - i["state"][3:5]))) - l_ref) for i in infos]
    np.testing.assert_array_equal(log.states[1:], [i["true_state"] for i in infos])  # exact: same process
    metrics = episode_metrics(log)
    assert metrics["termination"] == "time_limit" and metrics["steps"] == 40
    assert metrics["distance_error_cm_max"] == pytest.approx(100 * max(true_err), abs=1e-9)
    assert metrics["distance_error_cm_max_measured"] == pytest.approx(100 * max(measured_err), abs=1e-9)
    assert metrics["distance_error_cm_max"] < 0.5 < metrics["distance_error_cm_max_measured"]  # the plant stands
