"""agents: strict training configs, the env stack, a short PPO run through both CLIs, the shipped policy."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import yaml

from agents import evaluate as agents_evaluate
from agents import train_ppo
from agents.config import TrainConfig, load_train_config, ppo_kwargs
from agents.envs import ScenarioMix, make_env
from agents.plots import read_history
from trolley_env.config import ConfigError
from trolley_env.wrappers import SafetyShield

ROOT = Path(__file__).resolve().parents[1]
PRETRAINED = ROOT / "agents" / "pretrained" / "ppo_shielded"
PRETRAINED_RANDOMIZED = ROOT / "agents" / "pretrained" / "ppo_shielded_randomized"
EVAL_KEYS = {
    "episodes",
    "success_rate",
    "break_rate",
    "collision_rate",
    "terminations",
    "shield_intervention_rate",
    "mean_return",
    "distance_error_cm",
    "phi_max_deg",
    "time_to_goal_s",
}


@pytest.mark.parametrize("name", ["ppo.yaml", "ppo_shielded.yaml", "ppo_shielded_randomized.yaml"])
def test_shipped_training_configs_load(name: str) -> None:
    config = load_train_config(ROOT / "configs" / name)
    assert config.shield.enabled == (name != "ppo.yaml")
    assert config.scenarios == ("random",)
    kwargs = ppo_kwargs(config)
    assert kwargs["policy_kwargs"]["activation_fn"].__name__ == "Tanh"


@pytest.mark.parametrize(
    ("data", "field"),
    [
        ({"timestep": 10}, "timestep"),
        ({"shield": {"penalty": -1.0}}, "shield.penalty"),
        ({"shield": {"enable": True}}, "shield.enable"),
        ({"ppo": {"n_step": 128}}, "n_step"),
        ({"ppo": {"seed": 3}}, "seed"),
        ({"ppo": {"policy_kwargs": {"activation_fn": "sigmoid"}}}, "activation_fn"),
        ({"n_envs": 0}, "n_envs"),
        ({"seed": 20000}, "seed"),
        ({"curriculum": [{"scenarios": ["straight"]}, {"scenarios": ["random"]}]}, "until_steps"),
        ({"scenarios": []}, "scenarios"),
    ],
)
def test_bad_training_configs_name_the_field(data: dict[str, Any], field: str) -> None:
    with pytest.raises(ConfigError, match=field):
        load_train_config(data)


def test_curriculum_stages() -> None:
    config = load_train_config(
        {"curriculum": [{"scenarios": ["straight"], "until_steps": 1000}, {"scenarios": ["random", "u_turn"]}]}
    )
    assert config.stage_scenarios(0) == ("straight",)
    assert config.stage_scenarios(1000) == ("random", "u_turn")
    assert config.all_scenarios == ("straight", "random", "u_turn")


def test_env_stack_order_and_scenario_mix() -> None:
    config = TrainConfig(scenarios=("straight", "u_turn"))
    env = make_env(config, config.scenarios, shield=True)
    assert type(env).__name__ == "Monitor" and isinstance(env.env, SafetyShield)  # Monitor outside the shield
    names = [env.reset(seed=s)[1]["scenario"].name for s in range(12)]
    assert set(names) == {"straight", "u_turn"}
    assert names == [env.reset(seed=s)[1]["scenario"].name for s in range(12)]  # follows the seed
    mix = env.env.env
    assert isinstance(mix, ScenarioMix)
    mix.set_scenarios(["right_angle"])
    assert env.reset()[1]["scenario"].name == "right_angle"
    env.close()


def _tiny_config(tmp_path: Path, shield: bool) -> Path:
    data = {
        "scenarios": ["straight"],
        "shield": {"enabled": shield, "penalty": 0.5},
        "eval": {"every_steps": 512, "episodes": 2},
        "timesteps": 1024,
        "n_envs": 2,
        "checkpoint_every": 512,
        "ppo": {"n_steps": 256, "batch_size": 128, "n_epochs": 2, "policy_kwargs": {"net_arch": [16, 16]}},
    }
    path = tmp_path / f"tiny_{shield}.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


@pytest.mark.slow
def test_short_run_trains_saves_reloads_and_evaluates(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "run"
    assert train_ppo.main(["--config", str(_tiny_config(tmp_path, True)), "--out", str(out), "--seed", "3"]) == 0
    for name in ("model.zip", "vecnormalize.pkl", "config.yaml", "env_config.yaml", "command.txt", "eval_history.csv"):
        assert (out / name).is_file(), name
    assert (out / "learning_curve.png").stat().st_size > 1000
    assert list((out / "checkpoints").glob("*.zip")) and list((out / "tb").rglob("events.*"))
    history = read_history(out / "eval_history.csv")
    assert list(history["timesteps"]) == [512.0, 1024.0] and np.all(history["episodes"] == 2)
    assert np.all((history["intervention_rate"] >= 0) & (history["intervention_rate"] <= 1))
    assert load_train_config(out / "config.yaml").seed == 3
    capsys.readouterr()

    results = {}
    for flag in ("--shield", "--no-shield"):
        json_path = tmp_path / f"{flag}.json"
        argv = ["--model", str(out), flag, "--episodes", "2", "--json", str(json_path), "--plot", str(tmp_path / flag)]
        assert agents_evaluate.main(argv) == 0
        printed = json.loads(capsys.readouterr().out)
        results[flag] = json.loads(json_path.read_text())
        assert printed == results[flag]
        assert EVAL_KEYS <= set(printed) and printed["episodes"] == 2
        assert sum(printed["terminations"].values()) == 2
        assert (tmp_path / flag / "episode_000" / "overview.png").is_file()
    assert results["--shield"]["shield"] and 0 <= results["--shield"]["shield_intervention_rate"] <= 1
    assert results["--no-shield"]["shield_intervention_rate"] is None

    # the same policy from its .zip; the run folder's normalisation is found beside it
    policy = agents_evaluate.load_policy(out / "model.zip")
    assert policy.normalizer is not None and policy.config.shield.enabled


def test_evaluate_bad_input(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert agents_evaluate.main(["--model", str(tmp_path / "missing")]) == 2
    assert "no such file" in capsys.readouterr().err
    assert agents_evaluate.main(["--model", str(tmp_path)]) == 2
    assert "no model.zip" in capsys.readouterr().err
    assert train_ppo.main(["--config", str(tmp_path / "nope.yaml")]) == 2
    assert "no such file" in capsys.readouterr().err


@pytest.mark.slow
def test_shipped_policy_reaches_the_goal_inside_the_shield() -> None:
    policy = agents_evaluate.load_policy(PRETRAINED)
    logs = agents_evaluate.evaluate(policy, ["right_angle"], True, policy.env_config, episodes=2, progress=False)
    assert all(log.success for log in logs), [log.termination for log in logs]
    assert max(np.max(np.abs(log.l_error)) for log in logs) < 0.05


@pytest.mark.slow
def test_shipped_randomized_policy_reaches_the_goal_in_the_randomized_world() -> None:
    policy = agents_evaluate.load_policy(PRETRAINED_RANDOMIZED)
    assert policy.env_config.randomization.enabled and policy.env_config.randomization.velocity_from_poses
    assert policy.config.shield.config == {"cbf": "robust", "clf": "robust", "dead_time_s": 0.07}
    logs = agents_evaluate.evaluate(policy, ["right_angle"], True, policy.env_config, episodes=2, progress=False)
    assert all(log.success for log in logs), [log.termination for log in logs]
    assert max(np.max(np.abs(log.l_error)) for log in logs) < 0.05


@pytest.mark.parametrize("run", [PRETRAINED, PRETRAINED_RANDOMIZED], ids=["nominal", "randomized"])
def test_shipped_policy_is_small_and_complete(run: Path) -> None:
    files = {p.name for p in run.iterdir()}
    assert {"model.zip", "vecnormalize.pkl", "config.yaml", "eval_history.csv", "learning_curve.png"} <= files
    size = sum(p.stat().st_size for p in run.rglob("*") if p.is_file())
    assert size < 2.5e6
    policy = agents_evaluate.load_policy(run)
    env = gym.make("TrolleyQueue-v0", scenario="straight")
    obs, _ = env.reset(seed=0)
    action = policy.act(obs)
    assert action.shape == (4,) and np.all(np.isfinite(action))
    env.close()
