"""Tests of the reference policy (baselines/policy.py): MPC -> DT-CLF -> CBF as a Gymnasium policy."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path as FilePath
from typing import Any

import gymnasium as gym
import numpy as np
import pytest

import trolley_env  # noqa: F401  (registers TrolleyQueue-v0)
from baselines.config import ControllerConfig, default_controller_path, load_controller_config
from baselines.mpc import MpcConfig
from baselines.policy import ReferencePolicy
from trolley_env import model
from trolley_env.config import ConfigError, EnvConfig, LimitsConfig
from trolley_env.planning import Path, plan
from trolley_env.safety import SafetyConfig
from trolley_env.scenarios import Scenario, builtin_names, load_scenario

L_REF = model.reference_distance(5)


@pytest.fixture(scope="module")
def u_turn() -> tuple[Scenario, Path]:
    scenario = load_scenario("u_turn")
    return scenario, plan(scenario)


@pytest.fixture(scope="module")
def policy(u_turn: tuple[Scenario, Path]) -> ReferencePolicy:
    """One policy for the unit tests (building the MPC takes ~50 ms); reset per test."""
    return ReferencePolicy()


def reset_on(policy: ReferencePolicy, u_turn: tuple[Scenario, Path]) -> ReferencePolicy:
    scenario, path = u_turn
    policy.reset({"path": path, "scenario": scenario})
    return policy


def near_bound_state() -> np.ndarray:
    """3 cm too long, leader steered 49 deg (1 deg inside the CBF's bound): both stages have work."""
    return model.state_from_pose([1.0, 0.0, 0.0], L_REF + 0.03, phi=(math.radians(49.0), math.radians(-10.0)))


# ---------------------------------------------------------------------------------------------- config
def test_packaged_yaml_loads_with_the_paper_parameters() -> None:
    assert default_controller_path().is_file()
    cfg = load_controller_config()
    assert (cfg.mpc.horizon, cfg.safety.c, cfg.safety.gamma, cfg.safety.phi_max_deg) == (10, 0.5, 5.0, 50.0)
    assert cfg.safety.mode == "decentralized" and cfg.safety.enable_clf and cfg.safety.enable_cbf
    assert ReferencePolicy().config == cfg.for_env(EnvConfig())  # the policy's default is the YAML


def test_unknown_or_bad_keys_name_the_field(tmp_path: FilePath) -> None:
    bad = tmp_path / "controller.yaml"
    bad.write_text("mpc:\n  horizn: 10\n")
    with pytest.raises(ConfigError, match="mpc.horizn"):
        load_controller_config(bad)
    with pytest.raises(ConfigError, match="safety.mode"):
        load_controller_config({"safety": {"mode": "distributed"}})
    with pytest.raises(ConfigError, match="safety.gamma"):
        load_controller_config({"safety": {"gamma": -1.0}})
    with pytest.raises(ConfigError, match="no such file") as err:
        load_controller_config(tmp_path / "missing.yaml")
    assert str(err.value).count("missing.yaml") == 1  # the path is named once


def test_for_env_takes_dt_and_limits_from_the_env() -> None:
    env_config = EnvConfig(control_hz=20, limits=LimitsConfig(v_max=0.4, w_max=0.8))
    cfg = ControllerConfig(mpc=MpcConfig(v_max=0.3), safety=SafetyConfig()).for_env(env_config)
    assert cfg.mpc.dt == cfg.safety.dt == pytest.approx(0.05)
    assert (cfg.mpc.v_max, cfg.mpc.w_max) == (0.3, 0.8)  # a lower MPC speed is kept, the rest capped
    assert (cfg.safety.v_max, cfg.safety.w_max) == (0.4, 0.8)


def test_with_modules_switches_only_what_is_asked() -> None:
    base = ControllerConfig()
    assert base.with_modules(cbf=False).safety == dataclasses.replace(base.safety, enable_cbf=False)
    assert base.with_modules(clf=False).safety.enable_cbf
    assert base.with_modules(centralized=True).safety.mode == "centralized"
    assert base.with_modules().safety == base.safety


# ---------------------------------------------------------------------------------------------- act
def test_actions_are_bounded_finite_float32(policy: ReferencePolicy, u_turn: tuple[Scenario, Path]) -> None:
    reset_on(policy, u_turn)
    rng = np.random.default_rng(0)
    for _ in range(40):
        pose = [rng.uniform(-1.0, 2.0), rng.uniform(-0.5, 1.0), rng.uniform(-np.pi, np.pi)]
        phi = np.radians(rng.uniform(-70.0, 70.0, 2))
        state = model.state_from_pose(pose, L_REF + rng.uniform(-0.06, 0.06), phi)
        action = policy.act(None, {"state": state})
        assert action.dtype == np.float32 and action.shape == (4,)
        assert np.all(np.isfinite(action)) and np.all(np.abs(action) <= 1.0)
    assert len(policy.records) == 40
    record = policy.records[-1]
    assert record.u_mpc.shape == record.u_clf.shape == record.u_safe.shape == (4,)
    assert record.step_ms >= record.mpc_ms > 0.0
    stacked = policy.record_arrays()
    assert stacked["u_safe"].shape == (40, 4) and stacked["cbf_residuals"].shape == (40, 2)


def test_module_switches_change_the_command(u_turn: tuple[Scenario, Path]) -> None:
    state = near_bound_state()
    out: dict[str, Any] = {}
    for name, switches in {
        "full": {},
        "no-clf": {"clf": False},
        "no-cbf": {"cbf": False},
        "none": {"clf": False, "cbf": False},
        "centralized": {"centralized": True},
    }.items():
        switched = reset_on(ReferencePolicy(load_controller_config().with_modules(**switches)), u_turn)
        switched.act(None, {"state": state})
        out[name] = switched.records[-1]
    full, no_clf, no_cbf, none = out["full"], out["no-clf"], out["no-cbf"], out["none"]
    np.testing.assert_array_equal(none.u_safe, none.u_mpc)  # nothing filters: the same floats, passed through
    assert math.isnan(none.clf_ms) and math.isnan(none.cbf_ms)
    np.testing.assert_array_equal(no_clf.u_clf, no_clf.u_mpc)
    assert full.clf_active and not np.allclose(full.u_clf, full.u_mpc)
    np.testing.assert_array_equal(no_cbf.u_safe, no_cbf.u_clf)
    assert full.cbf_active[0] and not np.allclose(full.u_safe, full.u_clf)
    # residuals to 1e-9, the exact solvers' feasibility tolerance
    assert no_cbf.cbf_residuals[0] > 0.0 >= full.cbf_residuals[0] - 1e-9  # the CBF is what makes it hold
    assert none.clf_residual > 0.0 and no_cbf.clf_residual <= 1e-9  # the CLF is what makes it hold
    assert not np.allclose(out["centralized"].u_safe, full.u_safe)  # the decentralized shares differ


def test_a_failing_mpc_falls_back_and_is_counted(u_turn: tuple[Scenario, Path]) -> None:
    cfg = ControllerConfig(mpc=MpcConfig(max_iter=1, fallback_solver=None))  # one SQP step never converges
    failing = reset_on(ReferencePolicy(cfg), u_turn)
    state = model.state_from_pose([0.0, 0.3, 0.2], L_REF + 0.02)
    for _ in range(5):
        action = failing.act(None, {"state": state})
        assert np.all(np.isfinite(action)) and np.all(np.abs(action) <= 1.0)
        state = model.step(state, failing.records[-1].u_safe, 0.1)
    assert failing.counts["mpc_fallback"] == 5
    assert all(r.mpc_fallback in ("stop", "shifted") and r.mpc_solver == "" for r in failing.records)
    # The filter still acts on the fallback command: the stop becomes a motion that shrinks the distance error
    # (from 2 cm to 0.355 cm in these 5 steps, measured; standing still would leave it at 2 cm).
    assert abs(model.distance(state) - L_REF) < 0.01


def test_an_mpc_exception_becomes_a_counted_stop(
    policy: ReferencePolicy, u_turn: tuple[Scenario, Path], monkeypatch: pytest.MonkeyPatch
) -> None:
    reset_on(policy, u_turn)

    def broken(*args: Any, **kwargs: Any) -> None:
        raise RuntimeError("solver plugin crashed")

    monkeypatch.setattr(policy.tracker, "solve", broken)
    action = policy.act(None, {"state": model.state_from_pose([0.0, 0.0, 0.0], L_REF)})
    assert np.all(action == 0.0)
    assert policy.counts["mpc_fallback"] == 1 and policy.records[-1].mpc_fallback == "error"


def test_a_non_finite_state_gives_a_stop(policy: ReferencePolicy, u_turn: tuple[Scenario, Path]) -> None:
    reset_on(policy, u_turn)
    state = model.state_from_pose([0.0, 0.0, 0.0], L_REF)
    state[2] = np.nan
    action = policy.act(None, {"state": state})
    assert np.all(action == 0.0) and action.dtype == np.float32
    assert policy.counts["stop_fallback"] == 1 and policy.records[-1].fallback == "state"


def test_act_needs_reset_and_reset_needs_a_scenario(u_turn: tuple[Scenario, Path]) -> None:
    fresh = ReferencePolicy()
    with pytest.raises(RuntimeError, match="reset"):
        fresh.act(None, {"state": np.zeros(6)})
    with pytest.raises(ValueError, match="scenario"):
        fresh.reset({"path": u_turn[1]})
    fresh.reset({"scenario": u_turn[0].with_trolleys(3)})  # no path: the policy plans it, timed
    assert fresh.planner_ms is not None and fresh.planner_ms > 0.0
    assert fresh.l_ref == pytest.approx(model.reference_distance(3))


# ---------------------------------------------------------------------------------------------- closed loop
def run_closed_loop(
    scenario: str | Scenario,
    config: ControllerConfig | None = None,
    env_config: EnvConfig | None = None,
    seed: int = 0,
) -> dict[str, Any]:
    """A plain Gymnasium loop with the policy; returns the termination and the formation extremes."""
    env = gym.make("TrolleyQueue-v0", scenario=scenario, config=env_config)
    try:
        policy = ReferencePolicy.for_env(env, config)
        obs, info = env.reset(seed=seed)
        policy.reset(info, env)
        errors, phis = [], []
        terminated = truncated = False
        while not (terminated or truncated):
            obs, _, terminated, truncated, info = env.step(policy.act(obs, info))
            errors.append(abs(info["L_error"]))
            phis.append(np.abs(info["phi"]))
    finally:
        env.close()
    return {
        "termination": info.get("termination", "time_limit"),
        "mean_cm": 100.0 * float(np.mean(errors)),
        "max_cm": 100.0 * float(np.max(errors)),
        "phi_max_deg": np.degrees(np.max(phis, axis=0)),
        "fallbacks": policy.counts["mpc_fallback"] + policy.counts["stop_fallback"],
    }


def assert_paper_numbers(result: dict[str, Any]) -> None:
    """Goal reached, max distance error < 2 cm, mean < 0.5 cm, both |phi| <= 50 deg throughout."""
    assert result["termination"] == "goal_reached", result
    assert result["max_cm"] < 2.0 and result["mean_cm"] < 0.5, result
    assert np.all(result["phi_max_deg"] <= 50.0), result
    assert result["fallbacks"] == 0, result


@pytest.mark.parametrize("name", builtin_names())
def test_closed_loop_reaches_the_goal_with_the_paper_numbers(name: str) -> None:
    assert_paper_numbers(run_closed_loop(name))


@pytest.mark.slow
@pytest.mark.parametrize("trolleys", [3, 8])
@pytest.mark.parametrize("name", builtin_names() + [f"{n}_mirror" for n in builtin_names()])
def test_closed_loop_other_queue_lengths_and_mirrors(name: str, trolleys: int) -> None:
    assert_paper_numbers(run_closed_loop(load_scenario(name).with_trolleys(trolleys)))


@pytest.mark.slow
@pytest.mark.parametrize("name", [f"{n}_mirror" for n in builtin_names()])
def test_closed_loop_mirrored(name: str) -> None:
    assert_paper_numbers(run_closed_loop(name))


@pytest.mark.slow
@pytest.mark.parametrize("steer_deg", [None, 55.0])
@pytest.mark.parametrize("name", ["u_turn", "u_turn_mirror"])
def test_the_cbf_keeps_the_u_turn_in_the_safe_band(name: str, steer_deg: float | None) -> None:
    # The ablation of paper 4.2.3. How far the leader steers without the CBF depends on the planned path;
    # planned at 55 deg steering (the default is 40) the U-turn certainly leaves the 50 deg band without it.
    env_config = EnvConfig()
    if steer_deg is not None:
        planner = dataclasses.replace(env_config.planner, steer_deg=steer_deg)
        env_config = dataclasses.replace(env_config, planner=planner)
    with_cbf = run_closed_loop(name, load_controller_config(), env_config)
    assert with_cbf["termination"] == "goal_reached" and np.all(with_cbf["phi_max_deg"] <= 50.0), with_cbf
    without = run_closed_loop(name, load_controller_config().with_modules(cbf=False), env_config)
    assert without["phi_max_deg"][0] > with_cbf["phi_max_deg"][0] + 1.0, without  # the CBF holds the leader back
    if steer_deg is not None:
        assert without["phi_max_deg"][0] > 50.0, without


def test_the_envs_period_and_limits_are_the_stacks_and_a_mismatched_env_is_refused() -> None:
    """A controller file may not set them (for_env takes the env's); a policy fitted to one env config and
    reset on an env with another period or other limits is refused: its certified commands would be clipped."""
    for key in ("mpc", "safety"):
        with pytest.raises(ConfigError, match=rf"{key}.dt cannot be set here \(the env's control period"):
            load_controller_config({key: {"dt": 0.2}})
    with pytest.raises(ConfigError, match=r"safety.v_max cannot be set here"):
        load_controller_config({"safety": {"v_max": 2.0}})
    assert load_controller_config({"mpc": {"v_max": 0.4}}).mpc.v_max == 0.4  # a lower cap is a tuning choice
    env = gym.make("TrolleyQueue-v0", scenario="straight", config={"control_hz": 20, "limits": {"v_max": 0.3}})
    _, info = env.reset(seed=0)
    with pytest.raises(ConfigError, match=r"fitted to dt 0.1 s, v_max 0.6 m/s.*this env has dt 0.05 s, v_max 0.3"):
        ReferencePolicy().reset(info, env)
    ReferencePolicy.for_env(env).reset(info, env)
    env.close()
