"""SafetyShield: the band on the model, breaks in PyBullet, exact commands, info, penalty, vector envs, bad input."""

from __future__ import annotations

import math
import warnings
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

import trolley_env  # noqa: F401  (registers the envs)
from trolley_env import model
from trolley_env.config import ConfigError
from trolley_env.actions import Command
from trolley_env.safety import SafetyConfig, certify
from trolley_env.wrappers import SafetyShield, shield_config

SHIELD_KEYS = {
    "intervened",
    "u_nominal",
    "u_safe",
    "correction",
    "clf_active",
    "cbf_active",
    "cbf_changed",
    "feasible",
    "infeasible",
    "events",
    "clf_satisfied",
    "cbf_satisfied",
}


def shielded(scenario: str = "straight", config: Any = None, penalty: float = 0.0, **kwargs: Any) -> SafetyShield:
    return SafetyShield(gym.make("TrolleyQueue-v0", scenario=scenario, **kwargs), config=config, penalty=penalty)


def random_episode(env: gym.Env[Any, Any], rng: np.random.Generator, seed: int, steps: int | None = None) -> list[dict[str, Any]]:
    """Uniform random actions until the episode ends (or ``steps``); the infos."""
    _, info = env.reset(seed=seed)
    infos = [info]
    for _ in range(steps or 10**9):
        _, _, terminated, truncated, info = env.step(rng.uniform(-1, 1, 4).astype(np.float32))
        infos.append(info)
        if terminated or truncated:
            break
    return infos


PAPER_DECENTRALIZED = {"mode": "decentralized", "gamma": 5.0, "r_cbf": [1.0, 1.0, 1.0, 1.0]}


def _kinematic_extremes(config: Any, backend: Any) -> tuple[float, float]:
    """Max |phi| (deg) and max |L - L_ref| (m) over random-action episodes on the kinematic model."""
    env = shielded("straight", config=config, backend=backend)
    rng = np.random.default_rng(0)
    phi_max = l_max = 0.0
    for seed in range(4):
        for info in random_episode(env, rng, seed, steps=400):
            phi_max = max(phi_max, float(np.max(np.abs(info["phi"]))))
            l_max = max(l_max, abs(info["L_error"]))
    env.close()
    return math.degrees(phi_max), l_max


@pytest.mark.parametrize("config", [None, PAPER_DECENTRALIZED], ids=["default", "paper-decentralized"])
def test_band_holds_on_the_kinematic_model(config: Any, kinematic_backend: Any) -> None:
    """On the model the filter was written for, random actions never take a robot past 50 deg (+1 deg)."""
    phi_max, _ = _kinematic_extremes(config, kinematic_backend)
    assert 40.0 < phi_max <= 51.0  # random actions do push against the bound


def test_default_shield_holds_the_distance_where_the_decentralized_split_does_not(kinematic_backend: Any) -> None:
    """The decentralized split hands the follower part of the leader's row, which it can only meet with v1:
    it undoes the DT-CLF even on the model. The default (centralized, speed corrections 10x dearer) holds."""
    _, l_default = _kinematic_extremes(None, kinematic_backend)
    _, l_split = _kinematic_extremes(PAPER_DECENTRALIZED, kinematic_backend)
    # m: 0.0040 measured (AMD EPYC, 2026-12-24), the split 0.0227. A closed loop of 1600 random steps moves with
    # another CPU's sin/cos; 0.01 leaves it 2.5x and stays under half the split's
    assert l_default < 0.01
    assert l_split > 2 * l_default


def test_without_shield_the_kinematic_model_leaves_the_band(kinematic_backend: Any) -> None:
    env = gym.make("TrolleyQueue-v0", scenario="straight", backend=kinematic_backend)
    rng = np.random.default_rng(0)
    infos = random_episode(env, rng, 0, steps=400)
    env.close()
    assert infos[-1].get("termination") in ("angle_break", "distance_break")


@pytest.mark.slow
def test_random_actions_rarely_break_inside_the_shield_in_pybullet() -> None:
    """right_angle, uniform random actions: most episodes break unshielded, (almost) none inside the shield."""
    rng = np.random.default_rng(1)
    results = {}
    for name, env in (("raw", gym.make("TrolleyQueue-v0", scenario="right_angle")), ("shield", shielded("right_angle"))):
        ends = [random_episode(env, rng, seed)[-1].get("termination") for seed in range(10)]
        env.close()
        results[name] = sum(t in ("distance_break", "angle_break") for t in ends)
    # bounds, not counts: a random-action episode at a break's edge may end otherwise on another CPU
    # (docs/reproducibility.md), and what is claimed is "most" and "(almost) none"
    assert results["raw"] >= 7
    assert results["shield"] <= 1


def test_safe_actions_pass_unchanged(kinematic_backend: Any) -> None:
    env = shielded("straight", backend=kinematic_backend)
    env.reset(seed=0)
    for action in ([0.0, 0.0, 0.0, 0.0], [0.5, 0.0, 0.5, 0.0]):
        _, _, _, _, info = env.step(np.array(action, dtype=np.float32))
        shield = info["shield"]
        assert not shield["intervened"] and shield["correction"] == 0.0
        np.testing.assert_array_equal(shield["u_safe"], np.array(action) * [0.6, 1.0, 0.6, 1.0])
    env.close()


def test_shield_is_idempotent_and_the_backend_gets_u_safe_exactly() -> None:
    env = shielded("right_angle")
    env.reset(seed=3)
    received: list[np.ndarray] = []
    backend = env.unwrapped.backend
    original = backend.step

    def spy(command: np.ndarray) -> Any:
        received.append(np.array(command))
        return original(command)

    backend.step = spy
    rng = np.random.default_rng(2)
    scale = np.array([0.6, 1.0, 0.6, 1.0])
    interventions = 0
    for _ in range(60):
        action = rng.uniform(-1, 1, 4).astype(np.float32)
        _, u_safe, report = env.certify(action)
        _, u_again, _ = env.certify((u_safe / scale).astype(np.float64))
        # certifying a certified command changes nothing; u_safe / scale * scale may round in the last bit, which
        # the exact solvers carry through: 1e-9 m/s, rad/s
        np.testing.assert_allclose(u_again, u_safe, atol=1e-9)
        _, _, terminated, truncated, info = env.step(action)
        np.testing.assert_array_equal(received[-1], info["shield"]["u_safe"])
        np.testing.assert_array_equal(info["command"], info["shield"]["u_safe"])
        assert info["shield"]["clf_satisfied"] == report.clf_satisfied
        interventions += info["shield"]["intervened"]
        if terminated or truncated:
            break
    env.close()
    assert interventions > 10


def test_command_action_is_applied_exactly_and_validated() -> None:
    env = gym.make("TrolleyQueue-v0", scenario="straight")
    env.reset(seed=0)
    u = np.array([0.123456789012345, 0.1, 0.123456789012344, -0.1])
    _, _, _, _, info = env.step(Command(u))
    np.testing.assert_array_equal(info["command"], u)
    assert not info["action_clipped"]
    _, _, _, _, info = env.step(Command([1.0, 0.0, 0.3, 0.0]))
    assert info["action_clipped"] and info["command"][0] == pytest.approx(0.6)
    with pytest.raises(ValueError, match="finite"):
        Command([math.nan, 0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="shape"):
        Command([0.0, 0.0])
    env.close()


def test_info_every_step_and_episode_summary(kinematic_backend: Any) -> None:
    env = shielded("straight", backend=kinematic_backend)
    _, info = env.reset(seed=0)
    assert info["shield"]["config"]["mode"] == "centralized" and info["shield"]["penalty"] == 0.0
    rng = np.random.default_rng(4)
    infos = random_episode(env, rng, 0)[1:]
    env.close()
    for info in infos:
        shield = info["shield"]
        assert SHIELD_KEYS <= set(shield)
        assert shield["u_nominal"].shape == (4,) and shield["u_safe"].shape == (4,) and shield["cbf_active"].shape == (2,)
        assert shield["intervened"] == bool(np.any(shield["u_safe"] != shield["u_nominal"]))
        expected = np.linalg.norm((shield["u_safe"] - shield["u_nominal"]) / [0.6, 1.0, 0.6, 1.0])
        assert shield["correction"] == expected  # the shield's own formula on the same floats: exact
    last = infos[-1]["shield"]
    rate = np.mean([i["shield"]["intervened"] for i in infos])
    assert last["episode_intervention_rate"] == pytest.approx(rate)
    assert last["episode_mean_correction"] == pytest.approx(np.mean([i["shield"]["correction"] for i in infos]))
    assert "episode_intervention_rate" not in infos[-2]["shield"]


def test_penalty_is_subtracted_and_reported(kinematic_backend: Any) -> None:
    plain, penalized = (shielded("straight", penalty=p, backend=kinematic_backend) for p in (0.0, 2.0))
    rng = np.random.default_rng(5)
    plain.reset(seed=1)
    penalized.reset(seed=1)
    for _ in range(30):
        action = rng.uniform(-1, 1, 4).astype(np.float32)
        _, r0, *_, i0 = plain.step(action)
        _, r1, *_, i1 = penalized.step(action)
        corr = i1["shield"]["correction"]
        assert i1["reward_terms"]["shield"] == pytest.approx(-2.0 * corr**2)
        assert i0["reward_terms"]["shield"] == 0.0
        assert r1 == pytest.approx(r0 - 2.0 * corr**2)
        assert r1 == pytest.approx(sum(i1["reward_terms"].values()))


def test_split_infeasibility_is_reported_apart_from_an_infeasible_constraint() -> None:
    """phi0 = 55 deg, follower aligned: the follower's share of the leader's row cannot be met, the row can."""
    l_ref = model.reference_distance(5)
    state = model.state_from_pose([0.0, 0.0, 0.0], l_ref, phi=(math.radians(55.0), 0.0))
    cfg = SafetyConfig(mode="decentralized", split_fallback="least_violating")
    _, report = certify(state, [0.3, 0.0, 0.3, 0.0], l_ref, cfg)
    assert not report.cbf_feasible and report.cbf_infeasibility == "split" and not report.cbf_fallback
    _, report = certify(state, [0.3, 0.0, 0.3, 0.0], l_ref, SafetyConfig(mode="decentralized"))
    assert report.cbf_feasible and report.cbf_infeasibility == "split" and report.cbf_fallback
    assert report.cbf_satisfied
    # far outside the band with a fast rate: no command within |w| <= 1 rad/s meets the row
    state = model.state_from_pose([0.0, 0.0, 0.0], l_ref, phi=(math.radians(59.0), 0.0))
    for mode in ("decentralized", "centralized"):
        _, report = certify(state, [0.3, 0.0, 0.3, 0.0], l_ref, SafetyConfig(mode=mode, gamma=50.0))
        assert not report.cbf_feasible and report.cbf_infeasibility == "constraint"


def test_shield_reports_why_it_is_infeasible(kinematic_backend: Any) -> None:
    env = shielded("straight", config={"mode": "decentralized"}, backend=kinematic_backend)
    env.reset(seed=0)
    env.unwrapped.backend.state = model.state_from_pose([0.0, 0.0, 0.0], env.unwrapped.reference_distance, phi=(math.radians(55.0), 0.0))
    env._state = env.unwrapped.backend.state.copy()
    _, _, _, _, info = env.step(np.array([0.5, 0.0, 0.5, 0.0], dtype=np.float32))
    assert info["shield"]["infeasible"] == ["cbf_split"] and info["shield"]["feasible"]
    assert info["shield"]["events"] == ("cbf_split_fallback",)  # the name the reference policy counts it by
    env.close()


@pytest.mark.parametrize("scenario", ["straight", "random"])
def test_check_env_on_the_shielded_env(scenario: str) -> None:
    env = shielded(scenario)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        gym_check_env(env)
        sb3_check_env(env, warn=True)
    env.close()
    # check_env advises checking env.unwrapped whenever it is handed a wrapper: here the wrapper is the subject
    messages = [str(w.message) for w in caught if "different from the unwrapped version" not in str(w.message)]
    assert messages == []


def _make_shielded() -> gym.Env[Any, Any]:
    return shielded("right_angle")


def test_dummy_and_subproc_vec_envs_agree() -> None:
    rng = np.random.default_rng(6)
    actions = rng.uniform(-1, 1, (40, 2, 4)).astype(np.float32)
    results = []
    for cls in (DummyVecEnv, SubprocVecEnv):
        venv = cls([_make_shielded, _make_shielded])
        venv.seed(11)
        obs = [venv.reset()]
        rewards, u_safe = [], []
        for a in actions:
            o, r, _, infos = venv.step(a)
            obs.append(o)
            rewards.append(r)
            u_safe.append([i["shield"]["u_safe"] for i in infos])
        venv.close()
        # DummyVecEnv keeps rewards in a float32 buffer, SubprocVecEnv passes the env's floats: compare as float32;
        # exact: the same machine, and the forked workers inherit the process's kernel settings
        results.append((np.array(obs), np.array(rewards, dtype=np.float32), np.array(u_safe)))
    for a, b in zip(*results):
        np.testing.assert_array_equal(a, b)


def test_bad_input_is_named() -> None:
    env = shielded("straight")
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(4, dtype=np.float32))
    env.reset(seed=0)
    with pytest.raises(ValueError, match="finite"):
        env.step(np.array([math.nan, 0, 0, 0], dtype=np.float32))
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(3, dtype=np.float32))
    env.close()
    with pytest.raises(ValueError, match="penalty"):
        shielded("straight", penalty=-1.0)
    with pytest.raises(ConfigError, match="gamm"):
        shielded("straight", config={"gamm": 3.0})
    with pytest.raises(ConfigError, match="mode"):
        shielded("straight", config={"mode": "sideways"})
    with pytest.raises(ConfigError, match="dt"):
        shielded("straight", config={"dt": 0.2})
    with pytest.raises(TypeError, match="TrolleyQueue"):
        SafetyShield(gym.make("CartPole-v1"))


def test_config_sources(tmp_path: Any) -> None:
    env = gym.make("TrolleyQueue-v0", scenario="straight", config={"limits": {"v_max": 0.4}})
    packaged = shield_config(None, env)
    assert packaged.mode == "centralized" and packaged.v_max == 0.4 and packaged.dt == 0.1
    assert shield_config({"mode": "decentralized"}, env).gamma == packaged.gamma  # a mapping overrides the file
    path = tmp_path / "shield.yaml"
    path.write_text("enable_cbf: false\n")
    from_file = shield_config(str(path), env)
    assert not from_file.enable_cbf and from_file.mode == "centralized"  # a file: configs/shield.yaml beneath
    given = SafetyConfig(gamma=2.0, v_max=0.4)
    assert shield_config(given, env) is given  # it matches the env: used as it is
    path.write_text("bogus: 1\n")
    with pytest.raises(ConfigError, match=str(path)):
        shield_config(str(path), env)
    env.close()


def test_a_shield_mapping_may_not_set_what_follows_the_env_and_is_told_why() -> None:
    """dt and the limits come from the env: a mapping setting one is refused saying so, and an unknown key's
    message does not offer them."""
    env = gym.make("TrolleyQueue-v0", scenario="straight")
    with pytest.raises(ConfigError, match=r"dt cannot be set here \(they follow the env: its control period"):
        SafetyShield(env, {"dt": 0.2})
    with pytest.raises(ConfigError, match="unknown key\\(s\\) gama; allowed: ") as err:
        SafetyShield(env, {"gama": 3.0})
    allowed = str(err.value).split("allowed: ")[1].split(", ")
    assert "gamma" in allowed and not {"dt", "v_max", "w_max"} & set(allowed)
    env.close()


def test_a_safety_config_with_other_limits_takes_the_envs() -> None:
    """A SafetyConfig with wider limits or another period would certify commands the env then clips."""
    env = gym.make("TrolleyQueue-v0", scenario="straight")
    with pytest.warns(UserWarning, match=r"dt=0.5, v_max=2.*w_max=3.*the env's dt=0.1, v_max=0.6, w_max=1.0"):
        shield = SafetyShield(env, SafetyConfig(v_max=2.0, w_max=3.0, dt=0.5, gamma=2.0))
    cfg = shield.safety_config
    assert (cfg.dt, cfg.v_max, cfg.w_max, cfg.gamma) == (0.1, 0.6, 1.0, 2.0)
    shield.reset(seed=0)
    rng = np.random.default_rng(1)
    for _ in range(30):
        _, _, terminated, truncated, info = shield.step(rng.uniform(-1.5, 1.5, 4).astype(np.float32))
        scale = np.array([0.6, 1.0, 0.6, 1.0])
        assert np.all(np.abs(info["shield"]["u_safe"]) <= scale + 1e-12)  # certified inside the env's limits
        np.testing.assert_array_equal(info["command"], info["shield"]["u_safe"])  # and applied as certified
        if terminated or truncated:
            break
    shield.close()


def test_the_shield_flags_a_clipped_action() -> None:
    env = SafetyShield(gym.make("TrolleyQueue-v0", scenario="straight"))
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.array([0.5, 0.0, 0.5, 0.0], dtype=np.float32))
    assert not info["action_clipped"]
    _, _, _, _, info = env.step(np.array([1.5, 0.0, 0.5, 0.0], dtype=np.float32))
    assert info["action_clipped"] and info["shield"]["u_nominal"][0] == pytest.approx(0.6)
    env.close()


def test_the_shield_can_show_the_policy_its_correction() -> None:
    env = SafetyShield(gym.make("TrolleyQueue-v0", scenario="straight"), observe_correction=True)
    plain = gym.make("TrolleyQueue-v0", scenario="straight")
    assert env.observation_space.shape == (plain.observation_space.shape[0] + 4,)
    obs, _ = env.reset(seed=0)
    assert env.observation_space.contains(obs) and np.all(obs[-4:] == 0.0)
    obs, _, _, _, info = env.step(np.array([1.0, 1.0, -1.0, -1.0], dtype=np.float32))  # a command the filter changes
    scale = np.array([0.6, 1.0, 0.6, 1.0])
    correction = (info["shield"]["u_safe"] - info["shield"]["u_nominal"]) / scale
    np.testing.assert_allclose(obs[-4:], correction, atol=1e-6)  # the observation is float32: 1e-7 at values <= 2
    assert info["shield"]["intervened"] and np.any(obs[-4:] != 0.0) and env.observation_space.contains(obs)
    env.close()
    plain.close()


def test_a_halt_on_a_bad_action_enters_the_robust_pipeline() -> None:
    """A NaN action stops the robots (zeros sent); the robust filter's pipeline records those zeros, so its next
    prediction does not replay the command the halt cancelled."""
    env = SafetyShield(gym.make("TrolleyQueue-v0", scenario="straight"), config={"cbf": "robust"})
    env.reset(seed=0)
    env.step(np.array([0.8, 0.3, 0.8, 0.3], dtype=np.float32))
    with pytest.raises(ValueError, match="finite"):
        env.step(np.array([np.nan, 0.0, 0.0, 0.0], dtype=np.float32))
    assert np.array_equal(env._pipeline.commands[-1], np.zeros(4))
    env.close()
