"""Held-out evaluation during training: the history rows, evaluation workers that drive the same episodes,
and evaluations at the steps the config names."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from agents import evaluate as agents_evaluate
from agents import train_ppo
from agents.callbacks import HISTORY_COLUMNS, history_row
from agents.config import load_train_config
from agents.plots import read_history
from trolley_env.config import ConfigError

def test_a_history_row_pools_the_intervention_rate_over_the_steps() -> None:
    """Two episodes of 2 and 8 steps, intervened on 1 and 8 of them: 9 of 10 steps (the mean of the episodes'
    rates would be 0.75); a time-out counts as such; an episode without a shield (NaN) adds no steps."""
    ends = [{"termination": "goal_reached", "intervention_rate": 0.5, "steps": 2},
            {"termination": "time_limit", "intervention_rate": 1.0, "steps": 8},
            {"termination": "collision", "intervention_rate": float("nan"), "steps": 5}]
    row = history_row(100, ends, [1.0, 2.0, 3.0], [2, 8, 5])
    assert row["intervention_rate"] == pytest.approx(0.9, rel=1e-15)
    assert (row["success_rate"], row["timeout_rate"], row["collision_rate"], row["break_rate"]) == (1 / 3, 1 / 3,
                                                                                                    1 / 3, 0.0)
    assert (row["timesteps"], row["episodes"], row["mean_return"], row["mean_length"]) == (100, 3, 2.0, 5.0)
    assert list(row) == list(HISTORY_COLUMNS)


@pytest.mark.slow
def test_evaluation_in_two_workers_drives_the_same_episodes_to_the_last_bit(tmp_path: Path) -> None:
    """eval.workers 2 against 1: the same held-out halls, each episode's return and length bit for bit."""
    data = {
        "scenarios": ["random"],
        "eval": {"every_steps": 256, "episodes": 4, "seed": 777},
        "timesteps": 512,
        "n_envs": 2,
        "checkpoint_every": 10**6,
        "ppo": {"n_steps": 128, "batch_size": 128, "n_epochs": 1, "policy_kwargs": {"net_arch": [8]}},
    }
    runs = {}
    for workers in (1, 2):
        config = load_train_config({**data, "eval": {**data["eval"], "workers": workers}})
        out = tmp_path / f"workers{workers}"
        train_ppo.train(config, out)
        with np.load(out / "evaluations.npz") as npz:
            pairs = [sorted(zip(r.tolist(), n.tolist())) for r, n in zip(npz["results"], npz["ep_lengths"])]
        history = read_history(out / "eval_history.csv")
        runs[workers] = (pairs, history)
    (pairs1, history1), (pairs2, history2) = runs[1], runs[2]
    assert len(pairs1) == 2 and pairs1 == pairs2  # exact: the same episodes in another order
    for column in ("episodes", "success_rate", "break_rate", "collision_rate", "timeout_rate", "mean_length"):
        assert np.array_equal(history1[column], history2[column]), column
    # the mean of the same 4 returns summed in another order: equal within a few ulps
    np.testing.assert_allclose(history1["mean_return"], history2["mean_return"], rtol=1e-12)


def test_eval_workers_must_divide_the_episodes() -> None:
    with pytest.raises(ConfigError, match=r"eval\.workers.*divide episodes=30"):
        load_train_config({"eval": {"episodes": 30, "workers": 4}})
    assert load_train_config({"eval": {"episodes": 30, "workers": 3}}).eval.workers == 3


def _short_episodes(tmp_path: Path) -> str:
    """An env config whose episodes time out after 3 s (30 steps): evaluations that take no time."""
    env_yaml = tmp_path / "env.yaml"
    env_yaml.write_text(yaml.safe_dump({"termination": {"time_limit_s": 3.0}}))
    return str(env_yaml)


def _train_evaluating_every_64(tmp_path: Path, timesteps: int, n_envs: int, n_steps: int) -> Path:
    """A tiny run on ``straight`` evaluating one episode every 64 steps; returns its folder."""
    data = {
        "scenarios": ["straight"],
        "env_config": _short_episodes(tmp_path),
        "eval": {"every_steps": 64, "episodes": 1},
        "timesteps": timesteps,
        "n_envs": n_envs,
        "checkpoint_every": 10**6,
        "ppo": {"n_steps": n_steps, "batch_size": n_steps, "n_epochs": 1, "policy_kwargs": {"net_arch": [8]}},
    }
    out = tmp_path / "run"
    train_ppo.train(load_train_config(data), out)
    return out


@pytest.mark.slow
def test_evaluations_inside_a_rollout_log_every_rate_at_their_step_and_keep_the_best_models_statistics(
    tmp_path: Path,
) -> None:
    """Evaluations every 64 steps, rollouts of 128: every eval/ scalar at the evaluation's step (the break,
    collision and intervention rates once went out with the rollout's dump, at 128 and 256 twice each); and
    best_model.zip loads with the statistics it was evaluated with (best_vecnormalize.pkl), not the final ones."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    out = _train_evaluating_every_64(tmp_path, timesteps=256, n_envs=2, n_steps=64)
    events = EventAccumulator(str(out / "tb" / "ppo_1"))
    events.Reload()
    for key in ("success_rate", "break_rate", "collision_rate", "intervention_rate"):
        assert [e.step for e in events.Scalars(f"eval/{key}")] == [64, 128, 192, 256], key
    history = read_history(out / "eval_history.csv")
    # TensorBoard stores float32: the CSV's float64 within approx's default 1e-6 relative
    assert [e.value for e in events.Scalars("eval/intervention_rate")] == pytest.approx(history["intervention_rate"])
    with np.load(out / "evaluations.npz") as npz:
        best_step = int(npz["timesteps"][int(np.argmax(npz["results"].mean(axis=1)))])
    # here the best is at 64 (mean returns 29.163, 29.160, 29.154, 29.155, AMD EPYC, 2026-12-25), so the best
    # model's statistics differ from the final ones; the near-tie may fall elsewhere under another CPU's kernels,
    # and at 256 the check below still holds, with the best's and the final statistics then the same
    best = agents_evaluate.load_policy(out / "best_model.zip")
    final = agents_evaluate.load_policy(out)
    assert best.normalizer is not None and final.normalizer is not None
    # 2 first observations, then 2 per vec step
    assert (round(best.normalizer.obs_rms.count), round(final.normalizer.obs_rms.count)) == (2 + best_step, 2 + 256)
    (out / "best_vecnormalize.pkl").unlink()  # a run folder from before the file: refused, named
    with pytest.raises(ConfigError, match="best_vecnormalize.pkl .*missing beside best_model.zip"):
        agents_evaluate.load_policy(out / "best_model.zip")


def test_with_workers_that_do_not_divide_the_interval_evaluations_fall_at_its_multiples(tmp_path: Path) -> None:
    """3 workers, evaluations every 64 steps: at the first step at or past each multiple (66, 129, 192), as the
    checkpoints fall; they once fell every 21 vec steps, at 63, 126 and 189, before the steps the config names."""
    out = _train_evaluating_every_64(tmp_path, timesteps=198, n_envs=3, n_steps=66)
    assert read_history(out / "eval_history.csv")["timesteps"].tolist() == [66, 129, 192]
    with np.load(out / "evaluations.npz") as npz:
        assert npz["timesteps"].tolist() == [66, 129, 192]
