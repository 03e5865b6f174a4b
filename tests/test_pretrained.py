"""The shipped runs in agents/pretrained/: they reach the goal in their world, are small and complete, and load
and drive from any working directory."""

from __future__ import annotations

import base64
import dataclasses
import json
import pickle
import shutil
import warnings
import zipfile
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest

from agents import evaluate as agents_evaluate
from agents.envs import make_env

ROOT = Path(__file__).resolve().parents[1]
#: seed 0 of the five-seed study of each config as it ships (the residual action; issue 17)
PRETRAINED = ROOT / "agents" / "pretrained" / "ppo_shielded"
PRETRAINED_RANDOMIZED = ROOT / "agents" / "pretrained" / "ppo_shielded_randomized"
PRETRAINED_UNSHIELDED = ROOT / "agents" / "pretrained" / "ppo_unshielded"
SHIPPED = [PRETRAINED, PRETRAINED_RANDOMIZED, PRETRAINED_UNSHIELDED]
SHIPPED_IDS = ["nominal", "randomized", "unshielded"]
#: bound on the true max |L - L_ref| (m) in the episodes below: measured 0.9-1.7 cm on 2026-12-24 (the break is at
#: 5 cm); across CPUs such maxima moved by at most 0.05 cm (docs/reproducibility.md), so 3 cm fails only a policy
#: that holds the formation worse
MAX_L_ERROR = 0.03


@pytest.mark.slow
def test_shipped_policy_reaches_the_goal_inside_the_shield() -> None:
    policy = agents_evaluate.load_policy(PRETRAINED)
    logs = agents_evaluate.evaluate(policy, ["right_angle"], True, policy.env_config, episodes=2, progress=False)
    assert all(log.success for log in logs), [log.termination for log in logs]
    assert max(np.max(np.abs(log.l_error)) for log in logs) < MAX_L_ERROR


@pytest.mark.slow
def test_shipped_randomized_policy_reaches_the_goal_in_the_randomized_world() -> None:
    policy = agents_evaluate.load_policy(PRETRAINED_RANDOMIZED)
    assert policy.env_config.randomization.enabled and policy.env_config.randomization.velocity_from_poses
    assert policy.config.shield.config == {"cbf": "robust", "clf": "robust", "dead_time_s": 0.07}
    logs = agents_evaluate.evaluate(policy, ["right_angle"], True, policy.env_config, episodes=2, progress=False)
    assert all(log.success for log in logs), [log.termination for log in logs]
    assert max(np.max(np.abs(log.l_error)) for log in logs) < MAX_L_ERROR


@pytest.mark.slow
@pytest.mark.parametrize("run", SHIPPED, ids=SHIPPED_IDS)
def test_shipped_policies_reach_the_u_turn_goal_in_their_world(run: Path) -> None:
    policy = agents_evaluate.load_policy(run)
    assert policy.config.action.mode == "residual"
    assert policy.config.shield.enabled == (run != PRETRAINED_UNSHIELDED)
    logs = agents_evaluate.evaluate(policy, ["u_turn"], policy.config.shield.enabled, policy.env_config, episodes=2,
                                    progress=False)  # the unshielded run without the shield: as it trained
    assert all(log.success for log in logs), [log.termination for log in logs]
    assert max(np.max(np.abs(log.l_error)) for log in logs) < MAX_L_ERROR


@pytest.mark.parametrize("run", SHIPPED, ids=SHIPPED_IDS)
def test_shipped_policy_is_small_and_complete(run: Path) -> None:
    files = {p.name for p in run.iterdir()}
    assert {"model.zip", "vecnormalize.pkl", "config.yaml", "eval_history.csv", "learning_curve.png"} <= files
    size = sum(p.stat().st_size for p in run.rglob("*") if p.is_file())
    assert size < 2.5e6
    policy = agents_evaluate.load_policy(run)
    env = policy.wrap_env(gym.make("TrolleyQueue-v0", scenario="straight"))  # its shield and action, as trained
    obs, _ = env.reset(seed=0)
    assert obs.shape == policy.model.observation_space.shape
    action = policy.act(obs)
    assert action.shape == (4,) and np.all(np.isfinite(action))
    env.close()


#: the mean |action| below which a shipped residual policy would be the tracker alone: an untrained network of
#: the same architecture (SB3's initialisation, seed 0) gave 0.005-0.006 on the episode below, the shipped runs
#: 0.19-0.28 (measured 2026-12-25), so a shipped model that lost its training fails it
LEARNED_RESIDUAL = 0.05


@pytest.mark.parametrize("run", SHIPPED, ids=SHIPPED_IDS)
def test_the_shipped_policies_are_trained_not_the_tracker_alone(run: Path) -> None:
    """The tracker alone reaches these goals too (a zero residual), so reaching them tells a trained model from
    an untrained one nothing: its residual does."""
    policy = agents_evaluate.load_policy(run)
    env = policy.wrap_env(gym.make("TrolleyQueue-v0", scenario="u_turn", config=policy.env_config))
    obs, _ = env.reset(seed=0)
    actions, done = [], False
    while not done:
        actions.append(policy.act(obs))
        obs, _, terminated, truncated, info = env.step(actions[-1])
        done = terminated or truncated
    env.close()
    assert info["termination"] == "goal_reached"
    assert float(np.mean(np.abs(actions))) > LEARNED_RESIDUAL


def test_a_run_that_observed_the_shields_correction_drives_without_the_shield() -> None:
    """Out of its shield the correction entries are zeros (nothing corrects the commands): the same space."""
    policy = agents_evaluate.load_policy(PRETRAINED)
    assert policy.config.shield.observe_correction
    shielded = policy.wrap_env(gym.make("TrolleyQueue-v0", scenario="straight"))
    bare = dataclasses.replace(policy, shield=False).wrap_env(gym.make("TrolleyQueue-v0", scenario="straight"))
    assert bare.observation_space == shielded.observation_space == policy.model.observation_space
    obs, _ = bare.reset(seed=0)
    for _ in range(5):
        assert np.all(obs[-8:-4] == 0.0)  # the correction's 4 entries, before the tracker's 4
        obs, _, terminated, truncated, info = bare.step(policy.act(obs))
        assert "shield" not in info and not (terminated or truncated)
    bare.close()
    shielded.close()


@pytest.mark.parametrize("run", SHIPPED, ids=SHIPPED_IDS)
def test_run_folder_loads_and_steps_from_another_working_directory(
    run: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.chdir(tmp_path)  # the randomized run's config names configs/randomized.yaml (relative)
    policy = agents_evaluate.load_policy(run)
    assert policy.config.env_config == str((run / "env_config.yaml").resolve())
    env = make_env(policy.config, ["straight"], policy.config.shield.enabled)  # the run's world, from here
    assert env.unwrapped.config == policy.env_config
    obs, _ = env.reset(seed=0)
    for _ in range(20):
        obs, _, terminated, truncated, _ = env.step(policy.act(obs))
        assert not (terminated or truncated)
    env.close()
    assert agents_evaluate.main(["--model", str(run), "--scenario", "straight", "--episodes", "1"]) == 0
    assert json.loads(capsys.readouterr().out)["success_rate"] == 1.0


def test_run_folder_without_env_config_names_the_missing_file(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    run = tmp_path / "run"
    run.mkdir()
    for name in ("model.zip", "config.yaml"):
        (run / name).write_bytes((PRETRAINED_RANDOMIZED / name).read_bytes())
    monkeypatch.chdir(tmp_path)
    assert agents_evaluate.main(["--model", str(run), "--episodes", "1"]) == 2
    err = capsys.readouterr().err
    assert "no env_config.yaml" in err and "configs/randomized.yaml" in err


def test_an_env_config_with_other_observations_is_refused_naming_both_sizes() -> None:
    """Another ``observation`` section changes the vector's size: refused when the env is wrapped, not at the
    first step inside VecNormalize (a broadcasting error)."""
    from trolley_env.config import ConfigError
    from trolley_env.evaluation import make_eval_env

    policy = agents_evaluate.load_policy(PRETRAINED)
    other = dataclasses.replace(policy.env_config, observation=dataclasses.replace(
        policy.env_config.observation, lookahead_points=3))
    with pytest.raises(ConfigError, match=r"the run observes \(44,\) values, this env gives \(36,\)"):
        make_eval_env(policy, ["straight"], other)


class _ForeignPickle:
    """Unpickles as another Python's or SB3's closure may: a TypeError (here from ``int("1", 2, 3)``)."""

    def __reduce__(self) -> tuple[Any, tuple[Any, ...]]:
        return int, ("1", 2, 3)


def test_a_model_whose_training_schedules_cannot_be_read_still_acts(tmp_path: Path) -> None:
    """The training schedules in ``model.zip`` are cloudpickled closures; acting never uses them, so loading
    does not unpickle them (SB3 would warn "Could not deserialize object lr_schedule") and acts as before."""
    run = tmp_path / "run"
    shutil.copytree(PRETRAINED, run)
    with zipfile.ZipFile(PRETRAINED / "model.zip") as src, zipfile.ZipFile(run / "model.zip", "w") as dst:
        for item in src.infolist():
            data = src.read(item)
            if item.filename == "data":
                fields = json.loads(data)
                for key in ("lr_schedule", "clip_range"):
                    fields[key][":serialized:"] = base64.b64encode(pickle.dumps(_ForeignPickle())).decode()
                data = json.dumps(fields).encode()
            dst.writestr(item, data)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        policy = agents_evaluate.load_policy(run)
    shipped = agents_evaluate.load_policy(PRETRAINED)
    env = make_env(policy.config, ["u_turn"], policy.config.shield.enabled)
    obs, _ = env.reset(seed=0)
    env.close()
    assert np.array_equal(policy.act(obs), shipped.act(obs))  # the same weights and statistics, in one process
