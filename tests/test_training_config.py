"""The training config as it loads, and a short run of the randomized config through both CLIs."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from agents import evaluate as agents_evaluate
from agents import train_ppo
from agents.config import load_run_config, load_train_config
from trolley_env.config import ConfigError, load_config

from tests.agents_helpers import tiny_config


@pytest.mark.parametrize(("overrides", "match"), [
    ({"shield": {"config": {"cbff": "x"}}}, r"shield config: unknown key\(s\) cbff; allowed: "),
    ({"shield": {"config": {"dead_time_s": -1}}}, r"shield config: dead_time_s: must be a finite number >= 0"),
    ({"shield": {"enabled": False, "config": {"gamma": 0}}}, r"shield config: gamma"),  # evaluated in it later?
    ({"action": {"tracker_speed": 5.0}}, r"action.tracker_speed: must lie in \(0, v_max=0.6\] m/s, got 5.0"),
    ({"env_config": "no_such_env.yaml"}, r"no_such_env.yaml: no such file"),
])
def test_what_only_the_env_config_can_check_is_refused_when_the_training_config_loads(
    overrides: dict[str, object], match: str
) -> None:
    """They were taken as the config loaded and refused only when the envs were built (training itself stops
    before it writes anything, but whatever only loads the config, a seed study's plan, took them)."""
    with pytest.raises(ConfigError, match=match):
        load_train_config(overrides)


@pytest.mark.slow
def test_a_short_randomized_run_trains_and_evaluates_through_both_clis(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """``configs/ppo_shielded_randomized.yaml`` at a smoke budget through the CLIs: its imperfect world (the
    robust shield, velocities from the poses) in training and in the evaluation of the run folder."""
    out = tmp_path / "run"
    config = tiny_config(tmp_path, True, base="ppo_shielded_randomized.yaml")
    assert train_ppo.main(["--config", str(config), "--out", str(out)]) == 0
    recorded = load_run_config(out / "config.yaml")
    assert recorded.shield.config == {"cbf": "robust", "clf": "robust", "dead_time_s": 0.07}
    world = load_config(out / "env_config.yaml")
    assert world.randomization.enabled and world.randomization.velocity_from_poses
    capsys.readouterr()
    assert agents_evaluate.main(["--model", str(out), "--episodes", "1", "--seed", "3000000"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["episodes"] == 1 and result["shield"] and sum(result["terminations"].values()) == 1
