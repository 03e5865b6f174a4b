"""agents.train_ppo --resume: a stopped run continues from its latest checkpoint; what cannot be resumed is
refused, named."""

from __future__ import annotations

import dataclasses
import json
import pickle
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from agents import train_ppo
from agents.config import load_train_config

from tests.agents_helpers import tiny_config


def test_a_stopped_run_resumes_from_its_latest_checkpoint(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """--resume continues a run stopped after its 512-step checkpoint: the checkpoint's step count and
    statistics, the next worker seeds of the run's block (recorded in resumes.json), the evaluations after
    the checkpoint dropped and redone at the same steps, the run folder complete at the end. A finished run,
    a folder without a checkpoint and flags that would change the run's config are refused."""
    finished = tmp_path / "finished"
    assert train_ppo.main(["--config", str(tiny_config(tmp_path, True)), "--out", str(finished), "--seed", "3"]) == 0
    assert (finished / "learning_curve.png").stat().st_size > 1000
    stopped = tmp_path / "stopped"  # as a stop after the 512-step checkpoint (the second rollout's start) leaves it
    shutil.copytree(finished, stopped)
    assert sorted(p.name for p in (stopped / "checkpoints").iterdir()) == [
        "ppo_512_steps.zip", "ppo_vecnormalize_512_steps.pkl"]  # saved whole, after the first update
    for name in ("model.zip", "vecnormalize.pkl"):
        (stopped / name).unlink()
    before = (stopped / "eval_history.csv").read_text().splitlines()
    assert [line.split(",")[0] for line in before[1:]] == ["512", "1024"]
    checkpoints = stopped / "checkpoints"  # a later checkpoint cut short: it opens as its policy.pth's zip
    (checkpoints / "ppo_768_steps.zip").write_bytes((checkpoints / "ppo_512_steps.zip").read_bytes()[:50000])
    shutil.copy(checkpoints / "ppo_vecnormalize_512_steps.pkl", checkpoints / "ppo_vecnormalize_768_steps.pkl")
    capsys.readouterr()
    assert train_ppo.main(["--resume", str(stopped)]) == 0
    err = capsys.readouterr().err
    assert "resuming" in err and "skipped the checkpoint at step 768 (" in err and "not a whole SB3 model" in err
    assert "trained 512 steps in " in err and "(resumed at 512: 1,024 in all)" in err  # what this process trained
    for name in ("ppo_768_steps.zip", "ppo_vecnormalize_768_steps.pkl"):
        (checkpoints / name).unlink()
    assert json.loads((stopped / "resumes.json").read_text()) == [{"step": 512, "worker_seeds": [3002, 3003]}]
    after = (stopped / "eval_history.csv").read_text().splitlines()
    assert after[:2] == before[:2] and [line.split(",")[0] for line in after[1:]] == ["512", "1024"]
    with np.load(stopped / "evaluations.npz") as npz:
        assert npz["timesteps"].tolist() == [512, 1024]
    assert all((stopped / name).exists() for name in ("model.zip", "vecnormalize.pkl", "learning_curve.png"))
    assert "resumed at 512: " in (stopped / "training_time.txt").read_text()
    # TensorBoard: one value per step in the run's folder, the stopped run's after the checkpoint purged
    # (without the purge: [512, 1024, 1024])
    events = EventAccumulator(str(stopped / "tb" / "ppo_1"))
    events.Reload()
    assert [e.step for e in events.Scalars("eval/success_rate")] == [512, 1024]
    assert len(list((stopped / "tb" / "ppo_1").iterdir())) == 2  # the stopped run's file and the resumed run's
    model, whole = (PPO.load(run / "model.zip", device="cpu") for run in (stopped, finished))
    assert (model.num_timesteps, model._n_updates) == (whole.num_timesteps, whole._n_updates) == (1024, 4)  # no rollout lost
    # the observation statistics went on from the checkpoint's (2 first observations + 512 steps): the samples
    # of the run that never stopped, plus the 2 first observations of the episodes the resume starts (their
    # values differ: the resumed workers draw the next seeds of the block)
    stats = {run: pickle.loads((run / "vecnormalize.pkl").read_bytes()) for run in (stopped, finished)}
    saved = pickle.loads((checkpoints / "ppo_vecnormalize_512_steps.pkl").read_bytes())
    counts = [round(s.obs_rms.count) for s in (saved, stats[finished], stats[stopped])]  # RunningMeanStd starts at 1e-4
    assert counts == [2 + 512, 2 + 1024, 2 + 512 + 2 + 512], counts
    # refused: a finished run, a fresh run over a stopped one's checkpoints, a damaged checkpoint, none at all,
    # flags that would change the run
    assert train_ppo.main(["--resume", str(finished)]) == 2
    assert "the run has finished (model.zip)" in capsys.readouterr().err
    (stopped / "model.zip").unlink()
    assert train_ppo.main(["--config", str(tiny_config(tmp_path, True)), "--out", str(stopped)]) == 2
    assert "holds a stopped run's checkpoints (checkpoints/): --resume" in capsys.readouterr().err
    (stopped / "checkpoints" / "ppo_vecnormalize_512_steps.pkl").write_bytes(b"")  # a stop inside the write
    assert train_ppo.main(["--resume", str(stopped)]) == 2
    err = capsys.readouterr().err
    assert "skipped the checkpoint at step 512" in err and "no checkpoint that loads in" in err
    shutil.rmtree(stopped / "checkpoints")
    assert train_ppo.main(["--resume", str(stopped)]) == 2
    assert "no checkpoint that loads in" in capsys.readouterr().err
    assert train_ppo.main(["--resume", ""]) == 2 and "not a run folder" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        train_ppo.main(["--resume", str(stopped), "--seed", "4"])
    assert "--seed cannot change it" in capsys.readouterr().err


class _SeedSpy(BaseCallback):
    """torch's seed when training starts."""

    def __init__(self) -> None:
        super().__init__()
        self.torch_seed: int | None = None

    def _on_step(self) -> bool:
        return True

    def _on_training_start(self) -> None:
        self.torch_seed = torch.initial_seed()


def test_a_resume_draws_from_its_own_seed_not_the_runs_again(tmp_path: Path) -> None:
    """The run starts its generators from its seed (3); a resume from its first worker seed (3002, recorded in
    resumes.json): PPO.load once reseeded them with 3, drawing the run's first exploration noise again."""
    out = tmp_path / "run"
    spies = [_SeedSpy(), _SeedSpy()]
    config = dataclasses.replace(load_train_config(tiny_config(tmp_path, True)), seed=3)
    train_ppo.train(config, out, callbacks=[spies[0]])
    (out / "model.zip").unlink()
    train_ppo.resume(out, callbacks=[spies[1]])
    seeds = json.loads((out / "resumes.json").read_text())[0]["worker_seeds"]
    assert [spy.torch_seed for spy in spies] == [3, seeds[0]] == [3, 3002]
