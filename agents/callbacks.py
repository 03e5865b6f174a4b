"""Training callbacks: held-out evaluation with formation-break and shield statistics, curriculum, progress,
and the check that the training workers reset from their seeds; the TensorBoard logger of a resumed run."""

from __future__ import annotations

import csv
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback, EvalCallback
from stable_baselines3.common.logger import Logger, TensorBoardOutputFormat
from stable_baselines3.common.utils import get_latest_run_id
from stable_baselines3.common.vec_env import VecEnv
from tqdm import tqdm

from agents.config import TrainConfig
from trolley_env.evaluation.metrics import pooled_share, termination_rates
from trolley_env.files import write_whole


#: SB3's ``tb_log_name`` of the runs: their TensorBoard events go to ``OUT/tb/ppo_1``
TB_NAME = "ppo"
#: SB3's ``EvalCallback`` model of the best evaluation, in the run folder
BEST_MODEL_FILE = "best_model.zip"
#: the observation statistics ``best_model.zip`` was evaluated with, saved beside it
BEST_NORMALIZE_FILE = "best_vecnormalize.pkl"


class _PurgingTensorBoard(TensorBoardOutputFormat):
    """SB3's TensorBoard output, its writer opened with ``purge_step``: TensorBoard then drops the events
    logged in that folder before at or after ``purge_step``."""

    def __init__(self, folder: str, purge_step: int) -> None:  # not SB3's, which opens a writer without it
        from torch.utils.tensorboard import SummaryWriter

        self.writer = SummaryWriter(log_dir=folder, purge_step=purge_step)
        self._is_closed = False


def resumed_logger(tb: Path, step: int) -> Logger:
    """The logger of a run resumed at ``step``: TensorBoard, in the run's folder (``tb/ppo_N``, as SB3's
    ``learn(reset_num_timesteps=False)`` continues it), whose events after ``step`` (what the stopped run
    logged after its checkpoint, logged again now) TensorBoard drops, so each step has one value."""
    folder = str(tb / f"{TB_NAME}_{max(get_latest_run_id(str(tb), TB_NAME), 1)}")
    return Logger(folder, [_PurgingTensorBoard(folder, step + 1)])


#: Columns of ``eval_history.csv``.
HISTORY_COLUMNS = (
    "timesteps",
    "episodes",
    "success_rate",
    "break_rate",
    "collision_rate",
    "timeout_rate",
    "intervention_rate",
    "mean_return",
    "mean_length",
)


class RowwisePredictor:
    """``model`` whose ``predict`` acts on each row of a batch of observations alone, in a batch of one.

    A batch of several rows takes other matrix-multiply kernels than a batch of one, whose results differ
    in the last bits, and a closed loop amplifies them: with one row at a time, an episode in one of several
    eval envs gets the actions it gets in a single env. Everything else is ``model``'s.
    """

    def __init__(self, model: Any) -> None:
        self._model = model

    def predict(
        self, observation: np.ndarray, state: Any = None, episode_start: Any = None, deterministic: bool = False
    ) -> tuple[np.ndarray, None]:
        """``model.predict`` of each row of ``observation`` ``(n, obs_dim)``, stacked: ``((n, action_dim), None)``."""
        if state is not None:
            raise ValueError("RowwisePredictor is for feed-forward policies (no recurrent state)")
        rows = [self._model.predict(observation[i : i + 1], deterministic=deterministic)[0] for i in range(len(observation))]
        return np.concatenate(rows), None

    def __getattr__(self, name: str) -> Any:
        return getattr(self._model, name)


def eval_model(model: Any, eval_env: VecEnv) -> Any:
    """What ``evaluate_policy`` should predict with on ``eval_env``: ``model`` for one env, else
    :class:`RowwisePredictor` (``evaluate_policy`` predicts for every env at once)."""
    return model if eval_env.num_envs == 1 else RowwisePredictor(model)


def history_row(
    timesteps: int, ends: Sequence[dict[str, Any]], returns: Sequence[float], lengths: Sequence[int]
) -> dict[str, Any]:
    """One row of ``eval_history.csv`` (:data:`HISTORY_COLUMNS`) from an evaluation's episode ends (each its
    ``termination``, the shield's ``intervention_rate`` of the episode, NaN without one, and its ``steps``),
    returns and lengths: the rates as :func:`~trolley_env.evaluation.metrics.summarize` computes them, the
    intervention rate pooled over the steps (histories before 2026-12-24: the mean of the episodes' rates)."""
    return {
        "timesteps": timesteps,
        "episodes": len(ends),
        **termination_rates([e["termination"] for e in ends]),
        "intervention_rate": pooled_share([e["intervention_rate"] for e in ends], [e["steps"] for e in ends]),
        "mean_return": float(np.mean(returns)) if len(returns) else float("nan"),
        "mean_length": float(np.mean(lengths)) if len(lengths) else float("nan"),
    }


class TrolleyEvalCallback(EvalCallback):
    """``EvalCallback`` on fixed held-out seeds that also logs break, collision and intervention rates.

    Before every evaluation the eval env is reseeded with ``eval_seed``; with one env it resets episode ``i``
    with seed ``eval_seed + i`` (``ScenarioMix(seed_step=1)``), so each evaluation drives the same episodes,
    the ones ``agents.evaluate --seed eval_seed`` drives. With ``n`` envs (``eval.workers``, each env
    ``ScenarioMix(seed_step=n)``) env ``j`` drives ``eval_seed + j, eval_seed + j + n, ...``: the same
    episodes, and the policy acts on each env's observation alone (:class:`RowwisePredictor`), so they
    are the same to the last bit. Each evaluation appends a row to ``history_path`` (CSV, :data:`HISTORY_COLUMNS`) and
    records ``eval/success_rate``, ``eval/break_rate``, ``eval/collision_rate``,
    ``eval/intervention_rate`` in the logger (TensorBoard). It evaluates at the first step at or past each
    multiple of ``every_steps`` (environment steps, all workers together), as the checkpoints fall: on that
    multiple when ``n_envs`` divides it.
    """

    def __init__(self, *args: Any, every_steps: int, eval_seed: int, history_path: Path, **kwargs: Any) -> None:
        super().__init__(*args, eval_freq=1, **kwargs)  # every_steps decides; EvalCallback's n_calls test passes
        self.every_steps = every_steps
        self.eval_seed = eval_seed
        self.history_path = history_path
        self._next = every_steps
        self._ends: list[dict[str, Any]] = []

    def _log_success_callback(self, locals_: dict[str, Any], globals_: dict[str, Any]) -> None:
        super()._log_success_callback(locals_, globals_)
        if locals_["done"]:
            info = locals_["info"]
            shield = info.get("shield", {})
            self._ends.append(
                {
                    "termination": info.get("termination", "time_limit"),
                    "intervention_rate": shield.get("episode_intervention_rate", float("nan")),
                    "steps": int(info["episode"]["l"]),  # Monitor's episode length
                }
            )

    def _on_step(self) -> bool:
        if self.num_timesteps < self._next:
            return True
        self._next = (self.num_timesteps // self.every_steps + 1) * self.every_steps
        self.eval_env.seed(self.eval_seed)
        self._ends = []
        model = self.model
        best = self.best_mean_reward
        self.model = eval_model(model, self.eval_env)  # type: ignore[assignment]
        try:
            keep_going = super()._on_step()
        finally:
            self.model = model
        if self.best_mean_reward > best:
            self._save_best_normalization()
        self._record()
        # EvalCallback has dumped its own eval/ values at this step already; without a dump of ours, these
        # would go out with the rollout's next dump, at the step its rollout ends (or the next evaluation's)
        self.logger.dump(self.num_timesteps)
        return keep_going

    def _save_best_normalization(self) -> None:
        """``best_vecnormalize.pkl`` beside ``best_model.zip``: the statistics the best model was evaluated with
        (``vecnormalize.pkl`` holds the ones at the end of training, not the best model's)."""
        normalization = self.model.get_vec_normalize_env()
        if normalization is not None and self.best_model_save_path is not None:
            path = Path(self.best_model_save_path, BEST_NORMALIZE_FILE)
            write_whole(path, lambda tmp: normalization.save(str(tmp)))

    def continue_from(self, step: int) -> None:
        """A run resumed at ``step``: the evaluations up to it are kept (``evaluations.npz`` and
        ``eval_history.csv`` cut after it, the best mean return among them kept for ``best_model.zip``); the
        later ones, of the training that was lost, are dropped and done again. If a dropped one had saved
        ``best_model.zip``, the file is removed, and the first evaluation after the resume saves it again."""
        self._next = (step // self.every_steps + 1) * self.every_steps
        npz = Path(f"{self.log_path}.npz")
        if self.log_path is not None and npz.exists():
            with np.load(npz) as data:
                keep = data["timesteps"] <= step
                kept = {key: data[key][keep].tolist() for key in data.files}
                data_results = data["results"].tolist()
            self.evaluations_timesteps = kept["timesteps"]
            self.evaluations_results, self.evaluations_length = kept["results"], kept["ep_lengths"]
            self.evaluations_successes = kept.get("successes", [])
            np.savez(npz, **kept)
            best_kept = max((float(np.mean(r)) for r in self.evaluations_results), default=-np.inf)
            best_all = max((float(np.mean(r)) for r in data_results), default=-np.inf)
            if best_all > best_kept and self.best_model_save_path is not None:  # best_model.zip: a dropped one's
                Path(self.best_model_save_path, BEST_MODEL_FILE).unlink(missing_ok=True)
                Path(self.best_model_save_path, BEST_NORMALIZE_FILE).unlink(missing_ok=True)
                best_kept = -np.inf  # the next evaluation writes it again
            self.best_mean_reward = best_kept
        if self.history_path.exists():
            with self.history_path.open(newline="") as fh:
                reader = csv.DictReader(fh)
                rows, columns = [r for r in reader if float(r["timesteps"]) <= step], reader.fieldnames or []
            with self.history_path.open("w", newline="") as fh:
                writer = csv.DictWriter(fh, fieldnames=columns)
                writer.writeheader()
                writer.writerows(rows)

    def _record(self) -> None:
        returns = self.evaluations_results[-1] if self.evaluations_results else []
        lengths = self.evaluations_length[-1] if self.evaluations_length else []
        row = history_row(self.num_timesteps, self._ends, returns, lengths)
        for key in ("break_rate", "collision_rate", "intervention_rate"):
            self.logger.record(f"eval/{key}", row[key])
        new = not self.history_path.exists()
        with self.history_path.open("a", newline="") as fh:
            writer = csv.DictWriter(fh, fieldnames=HISTORY_COLUMNS)
            if new:
                writer.writeheader()
            writer.writerow(row)
        print(
            f"eval @ {row['timesteps']:,}: success {row['success_rate']:.0%}, breaks {row['break_rate']:.0%}, "
            f"collisions {row['collision_rate']:.0%}, interventions {row['intervention_rate']:.0%}",
            file=sys.stderr,
        )


class CurriculumCallback(BaseCallback):
    """Switches the training envs' scenarios (``ScenarioMix.set_scenarios``) at the curriculum's stage bounds."""

    def __init__(self, config: TrainConfig) -> None:
        super().__init__()
        self.config = config
        self._current: tuple[str, ...] | None = None

    def _on_training_start(self) -> None:
        # the stage the training envs were built with (train_ppo: stage_scenarios of the start step), so a
        # bound crossed within the first vec step still switches them
        self._current = self.config.stage_scenarios(self.num_timesteps)

    def _on_step(self) -> bool:
        wanted = self.config.stage_scenarios(self.num_timesteps)
        if wanted != self._current:
            if self._current is not None:
                self.training_env.env_method("set_scenarios", list(wanted))
                print(f"curriculum @ {self.num_timesteps:,}: {', '.join(wanted)}", file=sys.stderr)
            self._current = wanted
        return True


class WorkerSeedsCallback(BaseCallback):
    """Checks that each training worker reset from its seed, then writes the seeds to ``path`` (JSON).

    At training start (after SB3's first reset of the training envs) worker ``i`` must have reset with
    ``seeds[i]`` and with no other seed; ``path`` then gets ``seeds`` as a JSON list of ints (with
    ``resumed_at``, a resume's step: ``{"step", "worker_seeds"}`` appended to the JSON list in ``path``). The workers
    report their seeded resets through ``ScenarioMix.seeded_resets`` (:mod:`trolley_env.wrappers`).

    Raises:
        RuntimeError: a worker reset with another seed, or more than once with one (something reseeded it).
    """

    def __init__(self, seeds: Sequence[int], path: Path, resumed_at: int | None = None) -> None:
        super().__init__()
        self.seeds = [int(s) for s in seeds]
        self.path = path
        self.resumed_at = resumed_at

    def _on_training_start(self) -> None:
        records = self.training_env.get_attr("seeded_resets")
        received = [[seed for seed, _ in record] for record in records]
        if received != [[s] for s in self.seeds]:
            raise RuntimeError(
                f"the training workers' seeded resets were {received}; expected one each, with {self.seeds}: "
                "something else seeded the training envs"
            )
        if self.resumed_at is None:
            self.path.write_text(json.dumps(self.seeds) + "\n")
        else:  # a resume: appended to the run's list of resumes
            resumes = json.loads(self.path.read_text()) if self.path.exists() else []
            resumes.append({"step": self.resumed_at, "worker_seeds": self.seeds})
            self.path.write_text(json.dumps(resumes) + "\n")

    def _on_step(self) -> bool:
        return True


class RolloutCheckpoint(BaseCallback):
    """Saves the model and its observation statistics every ``every`` steps, at the start of a rollout: after
    PPO has trained on every step collected so far, so a run resumed from it loses no rollout (SB3's
    ``CheckpointCallback`` saves inside a rollout, before its update). ``checkpoints/ppo_<steps>_steps.zip``
    and ``ppo_vecnormalize_<steps>_steps.pkl``, each written whole (a temporary file, then renamed: a stop
    in the middle leaves no truncated checkpoint), the statistics first."""

    def __init__(self, every: int, path: Path, start: int = 0) -> None:
        super().__init__()
        self.every, self.path = every, path
        self._next = (start // every + 1) * every

    def _on_rollout_start(self) -> None:
        if self.num_timesteps < self._next:
            return
        self._next = (self.num_timesteps // self.every + 1) * self.every
        self.path.mkdir(parents=True, exist_ok=True)
        normalization = self.model.get_vec_normalize_env()
        if normalization is not None:
            pkl = self.path / f"ppo_vecnormalize_{self.num_timesteps}_steps.pkl"
            write_whole(pkl, lambda tmp: normalization.save(str(tmp)))
        write_whole(self.path / f"ppo_{self.num_timesteps}_steps.zip", self.model.save)

    def _on_step(self) -> bool:
        return True


class ProgressCallback(BaseCallback):
    """A tqdm bar over the environment steps with the recent training success rate (stderr)."""

    def __init__(self, total: int) -> None:
        super().__init__()
        self.total = total
        self.bar: tqdm[Any] | None = None

    def _on_training_start(self) -> None:
        self.bar = tqdm(total=self.steps_to_run(), unit="step", file=sys.stderr, dynamic_ncols=True, mininterval=5.0)
        self.bar.update(self.num_timesteps)

    def steps_to_run(self) -> int:
        """The steps training will really take: SB3 collects whole rollouts (``n_steps`` x ``num_envs`` each),
        so it rounds ``total`` up to a multiple of one (25,000 steps of 4 x 512 train 26,624)."""
        rollout = int(getattr(self.model, "n_steps", 1)) * self.training_env.num_envs
        return -(-self.total // rollout) * rollout

    def _on_step(self) -> bool:
        assert self.bar is not None
        self.bar.update(self.training_env.num_envs)
        if self.n_calls % 200 == 0 and self.model.ep_success_buffer:
            self.bar.set_postfix(success=f"{np.mean(self.model.ep_success_buffer):.0%}")
        return True

    def _on_training_end(self) -> None:
        if self.bar is not None:
            self.bar.close()
