"""Train stable-baselines3 PPO on ``TrolleyQueue-v0``, inside the safety shield or not.

    python -m agents.train_ppo --config configs/ppo_shielded.yaml [--timesteps N] [--out DIR]
        [--seed K] [--n-envs N]
    python -m agents.train_ppo --resume DIR      # a stopped run, from its latest checkpoint

One run folder (``--out``, default ``runs/<config name>_seed<K>``) holds everything evaluation needs:

* ``model.zip`` and ``vecnormalize.pkl`` (the observation statistics), written at the end;
* ``config.yaml`` (the resolved :class:`~agents.config.TrainConfig`), ``env_config.yaml``, ``command.txt``;
* ``worker_seeds.json``: the seed each training worker's first reset received (``seed * 1000 + i`` for
  worker ``i``, :attr:`~agents.config.TrainConfig.worker_seeds`; checked against what the workers report
  once SB3 has reset them), so runs of different ``--seed`` share no worker seed;
* ``eval_history.csv`` (success, break, collision and intervention rates on held-out seeds) and
  ``evaluations.npz`` (SB3's), ``best_model.zip`` with ``best_vecnormalize.pkl`` (the statistics it was evaluated
  with); ``learning_curve.png`` of that history, drawn by the CLI
  (:func:`train` and :func:`resume` return the model and write data only);
* ``scenarios/``: copies of the scenario files the config names (its ``config.yaml`` names the copies);
* ``checkpoints/`` (model and normalisation every ``checkpoint_every`` steps), ``tb/`` (TensorBoard);
* ``resumes.json`` after a ``--resume`` (:func:`resume`): each resume's step and worker seeds.

The ``n_envs`` training envs, each ``Monitor(TrackerResidual(SafetyShield(ScenarioMix(env))))``
(:mod:`agents.envs`), run as ``vec_env`` says: in the training process (``dummy``, the default) or a process
each (``subproc``), the same training bit for bit; the training process runs torch on
``torch_threads`` threads (default 1, restored afterwards). A bad config prints ``error: ...`` and
exits 2.

Seeding: ``PPO(seed=K)`` seeds python, numpy and torch and then (SB3 2.x ``set_random_seed``) calls
``env.seed(K)`` on the training env, which would make worker ``i`` reset with ``K + i``. The worker
seeds are therefore set after the model is built, right before ``learn()`` consumes them in its first
reset. The eval env is never passed to PPO; :class:`~agents.callbacks.TrolleyEvalCallback` seeds it with
``eval.seed`` before every evaluation.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import pickle
import re
import shlex
import sys
import time
import zipfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import torch
import yaml
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback, CallbackList
from stable_baselines3.common.vec_env import VecEnv, VecNormalize

from agents.archive import check_sb3_archive
from agents.callbacks import (
    TB_NAME,
    CurriculumCallback,
    ProgressCallback,
    RolloutCheckpoint,
    TrolleyEvalCallback,
    WorkerSeedsCallback,
    resumed_logger,
)
from agents.config import TrainConfig, load_run_config, load_train_config, ppo_kwargs, with_scenario_copies
from agents.envs import env_factory, stop_workers, vec_env
from trolley_env.config import ConfigError, config_to_dict, load_config
from trolley_env.evaluation.outputs import sigterm_as_interrupt, stop_signal
from trolley_env.files import check_folder, make_folder, write_text_whole, write_whole
from trolley_env.planning import PlanningError
from trolley_env.strict import non_negative_int, positive_int

MODEL_FILE = "model.zip"
NORMALIZE_FILE = "vecnormalize.pkl"
CONFIG_FILE = "config.yaml"
ENV_CONFIG_FILE = "env_config.yaml"
HISTORY_FILE = "eval_history.csv"
WORKER_SEEDS_FILE = "worker_seeds.json"
RESUMES_FILE = "resumes.json"
CHECKPOINTS = "checkpoints"


def _vec_env(
    config: TrainConfig,
    n_envs: int,
    scenarios: Sequence[str],
    shield: bool,
    seed_step: int = 0,
    kind: str = "subproc",
) -> VecEnv:
    """``n_envs`` envs of the run's stack as :func:`~agents.envs.vec_env` of ``kind`` builds them."""
    return vec_env([env_factory(config, scenarios, shield, seed_step) for _ in range(n_envs)], kind)


def seed_workers(venv: VecEnv, seeds: Sequence[int]) -> None:
    """Make env ``i`` of ``venv`` reset with ``seeds[i]`` at the next ``reset()`` (consecutive seeds).

    SB3's ``VecEnv.seed(s)`` gives env ``i`` the seed ``s + i``; it only stores them, the next reset uses them.

    Raises:
        ValueError: ``seeds`` is not one consecutive seed per env.
        RuntimeError: ``venv.seed`` stored other seeds than asked for.
    """
    seeds = [int(s) for s in seeds]
    if len(seeds) != venv.num_envs or seeds != list(range(seeds[0], seeds[0] + len(seeds))):
        raise ValueError(f"need {venv.num_envs} consecutive seeds, got {seeds}")
    got = list(venv.seed(seeds[0]))
    if got != seeds:
        raise RuntimeError(f"VecEnv.seed({seeds[0]}) set the seeds {got}, not {seeds}")


def _normalized(venv: VecEnv, config: TrainConfig, training: bool) -> VecEnv:
    norm = config.normalize
    if not config.normalize.enabled:
        return venv
    return VecNormalize(
        venv,
        training=training,
        norm_obs=norm.observation,
        norm_reward=norm.reward and training,
        clip_obs=norm.clip_obs,
        gamma=float(config.ppo.get("gamma", 0.99)),
    )


def held_out_env(config: TrainConfig) -> VecEnv:
    """The run's held-out eval env: ``eval.workers`` envs (frozen normalisation) whose episode ``i``, taken by
    turns, is the episode of seed ``eval.seed + i`` once seeded with ``eval.seed`` (as ``agents.evaluate
    --seed eval.seed`` runs it)."""
    workers = config.eval.workers
    venv = _vec_env(config, workers, config.all_scenarios, config.shield.enabled, seed_step=workers)
    return _normalized(venv, config, False)


def _write_run_files(config: TrainConfig, out: Path, command: str) -> None:
    """The run folder's config files; a previous run's history and worker seeds removed."""
    make_folder(out, "--out")
    env_config = load_config(config.env_config)
    recorded = with_scenario_copies(config, out)  # its scenario files copied in: it loads from anywhere
    (out / CONFIG_FILE).write_text(yaml.safe_dump(config_to_dict(recorded), sort_keys=False))
    (out / ENV_CONFIG_FILE).write_text(yaml.safe_dump(config_to_dict(env_config), sort_keys=False))
    if command:
        (out / "command.txt").write_text(command + "\n")
    (out / HISTORY_FILE).unlink(missing_ok=True)
    (out / WORKER_SEEDS_FILE).unlink(missing_ok=True)  # written once the workers have reset from them
    (out / RESUMES_FILE).unlink(missing_ok=True)


def _model(config: TrainConfig, train_env: VecEnv, out: Path) -> PPO:
    """SB3's PPO on ``train_env`` with the config's settings; settings SB3 refuses are a ConfigError naming them.

    Raises:
        ConfigError: SB3 or torch rejected a ``ppo`` setting (e.g. ``n_steps: 0``, a learning rate that is
            not a number, a ``net_arch`` that is not a list of layer sizes).
    """
    try:
        return PPO("MlpPolicy", train_env, seed=config.seed, tensorboard_log=str(out / "tb"), verbose=0,
                   device="cpu", **ppo_kwargs(config))
    except (AssertionError, TypeError, ValueError) as err:
        raise ConfigError(f"ppo: stable-baselines3 refused these settings: {err}") from None


def _callbacks(config: TrainConfig, out: Path, eval_env: VecEnv, start: Start) -> list[BaseCallback]:
    """The script's callbacks: the worker-seed check, held-out evaluation, checkpoints, progress, curriculum.
    A resumed run's evaluations and checkpoints fall on the steps an uninterrupted run's would."""
    if start.step:
        seeds = WorkerSeedsCallback(start.seeds, out / RESUMES_FILE, resumed_at=start.step)
    else:
        seeds = WorkerSeedsCallback(start.seeds, out / WORKER_SEEDS_FILE)
    evaluation = TrolleyEvalCallback(
        eval_env,
        n_eval_episodes=config.eval.episodes,
        every_steps=config.eval.every_steps,
        log_path=str(out),
        best_model_save_path=str(out),
        deterministic=True,
        eval_seed=config.eval.seed,
        history_path=out / HISTORY_FILE,
        verbose=0,
    )
    checkpoints = RolloutCheckpoint(config.checkpoint_every, out / CHECKPOINTS, start.step)
    if start.step:
        evaluation.continue_from(start.step)
    callbacks: list[BaseCallback] = [seeds, evaluation, checkpoints, ProgressCallback(config.timesteps)]
    if config.curriculum:
        callbacks.append(CurriculumCallback(config))
    return callbacks


@dataclass(frozen=True)
class Start:
    """Where a training starts: ``step`` 0 and the run's worker seeds, or a resume at a checkpoint's step with
    its ``model`` and ``normalization`` files and the next worker seeds (:meth:`TrainConfig.resumed_worker_seeds`)."""

    step: int
    seeds: tuple[int, ...]
    model: Path | None = None
    normalization: Path | None = None


def train(config: TrainConfig, out: Path, command: str = "", callbacks: Sequence[BaseCallback] = ()) -> PPO:
    """Train PPO with ``config``, writing the run folder ``out`` (module docstring); returns the model.

    ``callbacks`` run after the script's own ones.
    """
    check_folder(out, "--out")  # before anything is built (the folder is made once it is)
    if (out / MODEL_FILE).exists():
        raise ConfigError(f"--out {out}: it holds a trained run ({MODEL_FILE}); give another folder or remove it")
    if any((out / CHECKPOINTS).glob("ppo_*_steps.zip")):
        raise ConfigError(f"--out {out}: it holds a stopped run's checkpoints ({CHECKPOINTS}/): --resume {out} "
                          f"continues it; or give another folder, or remove {out / CHECKPOINTS}")
    return _learn(config, out, Start(0, config.worker_seeds), command, callbacks)


def resume(out: Path, callbacks: Sequence[BaseCallback] = ()) -> PPO:
    """Continue the stopped run in ``out`` from its latest checkpoint to its config's ``timesteps``.

    The model (weights, optimizer state, step count) and the observation statistics come from the
    checkpoint; the workers reset from the next seeds of the run's block (``resumes.json`` records each
    resume's step and seeds); the evaluations after the checkpoint are dropped and done again at the same
    steps. Not the same training to the last bit as an uninterrupted run: the workers' episodes start afresh
    at the checkpoint, and python's, numpy's and torch's generators from the resume's first worker seed (not the
    run's seed, whose draws the run made at its start).

    Raises:
        ConfigError: ``out`` holds no run config, a finished run (``model.zip``), or no checkpoint.
    """
    if not (out / CONFIG_FILE).exists():
        raise ConfigError(f"--resume {out}: no {CONFIG_FILE}: not a run folder of agents.train_ppo")
    if (out / MODEL_FILE).exists():
        raise ConfigError(f"--resume {out}: the run has finished ({MODEL_FILE}); nothing to resume")
    # the run's own record, its env config the one it wrote (what agents.evaluate uses), not the file it named
    config = dataclasses.replace(load_run_config(out / CONFIG_FILE), env_config=str(out / ENV_CONFIG_FILE))
    step, model, normalization = _latest_checkpoint(out, config)
    resumes = json.loads((out / RESUMES_FILE).read_text()) if (out / RESUMES_FILE).exists() else []
    start = Start(step, config.resumed_worker_seeds(len(resumes) + 1), model, normalization)
    print(f"resuming {out} at step {step:,} of {config.timesteps:,}", file=sys.stderr)
    return _learn(config, out, start, "", callbacks)


def _latest_checkpoint(out: Path, config: TrainConfig) -> tuple[int, Path, Path]:
    """The newest checkpoint of ``out`` that loads: its step, model and statistics files (older ones are tried
    when a newer one is damaged or half there, each skipped with a note).

    Raises:
        ConfigError: no checkpoint that loads.
    """
    found = sorted(
        ((int(m.group(1)), p) for p in (out / CHECKPOINTS).glob("ppo_*_steps.zip")
         if (m := re.fullmatch(r"ppo_(\d+)_steps\.zip", p.name))),
        reverse=True,
    )
    for step, model in found:
        normalization = out / CHECKPOINTS / f"ppo_vecnormalize_{step}_steps.pkl"
        try:
            check_sb3_archive(model)
            if config.normalize.enabled:
                with normalization.open("rb") as fh:
                    pickle.load(fh)
            return step, model, normalization
        except (OSError, EOFError, zipfile.BadZipFile, pickle.UnpicklingError, ConfigError) as err:
            print(f"--resume: skipped the checkpoint at step {step:,} ({err})", file=sys.stderr)
    raise ConfigError(f"--resume {out}: no checkpoint that loads in {out / CHECKPOINTS} (one is saved every "
                      f"{config.checkpoint_every:,} steps): train the run again, into a new folder or into this "
                      f"one once {out / CHECKPOINTS} is removed")


def _learn(config: TrainConfig, out: Path, start: Start, command: str, callbacks: Sequence[BaseCallback]) -> PPO:
    """The training of :func:`train` and :func:`resume` from ``start``; the run files written at the end."""
    venv = _vec_env(config, config.n_envs, config.stage_scenarios(start.step), config.shield.enabled,
                    kind=config.vec_env)
    if start.model is None:
        train_env = _normalized(venv, config, True)
    else:
        train_env = VecNormalize.load(str(start.normalization), venv) if config.normalize.enabled else venv
    eval_env = None
    threads = torch.get_num_threads()
    torch.set_num_threads(config.torch_threads)  # process-wide: restored below
    try:
        eval_env = held_out_env(config)
        eval_env.seed(config.eval.seed)  # and again before every evaluation (TrolleyEvalCallback)
        if start.model is None:
            model = _model(config, train_env, out)
            _write_run_files(config, out, command)  # only once everything the config names has been built
        else:
            model = PPO.load(start.model, env=train_env, device="cpu", tensorboard_log=str(out / "tb"))
            model.set_logger(resumed_logger(out / "tb", start.step))
            # PPO.load has reseeded python, numpy and torch with the run's seed, which would draw the start's
            # exploration noise again: the resume's own seed, its first worker seed (unique in the run's block)
            model.set_random_seed(start.seeds[0])
        seed_workers(train_env, start.seeds)  # PPO(seed=K) and PPO.load have just set them to K + i
        callback = CallbackList([*_callbacks(config, out, eval_env, start), *callbacks])
        began = time.perf_counter()
        model.learn(config.timesteps - start.step, callback=callback, tb_log_name=TB_NAME,
                    reset_num_timesteps=start.model is None)
        _save(model, train_env, out, (time.perf_counter() - began) / 60.0, start)
    except KeyboardInterrupt:  # their close() could wait forever on a pipe the stop left out of step
        for venv in (train_env, eval_env):
            if venv is not None:
                stop_workers(venv)
        raise
    finally:
        torch.set_num_threads(threads)
        train_env.close()
        if eval_env is not None:
            eval_env.close()
    return model


def _plot_history(out: Path) -> None:
    """The CLI's ``learning_curve.png`` of the run's ``eval_history.csv`` (none before the first evaluation)."""
    if (out / HISTORY_FILE).exists():
        from agents.plots import plot_learning_curve  # matplotlib only when plotting

        plot_learning_curve({out.name: out / HISTORY_FILE}, out / "learning_curve.png")


def _save(model: PPO, train_env: VecEnv, out: Path, minutes: float, start: Start) -> None:
    """The trained model, its observation statistics and its training time (a resume's is appended), each
    written whole, ``model.zip`` last: it marks the run finished, so a stop before it leaves a run that
    ``--resume`` continues from its checkpoint, never a finished run with a torn model."""
    if isinstance(train_env, VecNormalize):
        write_whole(out / NORMALIZE_FILE, lambda tmp: train_env.save(str(tmp)))
    line = f"{minutes:.2f} min for {model.num_timesteps - start.step} steps"
    timing = out / "training_time.txt"
    if start.step:
        line = (timing.read_text() if timing.exists() else "") + f"resumed at {start.step}: {line}"
    write_text_whole(timing, line)
    write_whole(out / MODEL_FILE, model.save)
    done = f"trained {model.num_timesteps - start.step:,} steps in {minutes:.1f} min"
    if start.step:
        done += f" (resumed at {start.step:,}: {model.num_timesteps:,} in all)"
    print(f"{done} -> {out}", file=sys.stderr)


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``python -m agents.train_ppo``."""
    parser = argparse.ArgumentParser(
        prog="python -m agents.train_ppo",
        description="Train stable-baselines3 PPO on TrolleyQueue-v0, inside the safety shield or not, into a run folder.",
    )
    start = parser.add_mutually_exclusive_group(required=True)
    start.add_argument("--config", help="training YAML (configs/ppo.yaml, configs/ppo_shielded.yaml)")
    start.add_argument("--resume", metavar="RUN", help="continue the stopped run RUN from its latest checkpoint")
    parser.add_argument("--timesteps", type=positive_int, help="total environment steps (overrides the config)")
    parser.add_argument("--out", help="run folder (default: runs/<config name>_seed<K>)")
    parser.add_argument("--seed", type=non_negative_int, help="PPO and env seed (overrides the config)")
    parser.add_argument("--n-envs", type=positive_int, help="parallel training envs (overrides the config)")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """The CLI; returns the exit status (0 ok, 2 bad input, 130 stopped by Ctrl-C, 143 by SIGTERM)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.resume is not None:
        given = [flag for flag, value in (("--timesteps", args.timesteps), ("--out", args.out), ("--seed", args.seed),
                                          ("--n-envs", args.n_envs)) if value is not None]
        if given:
            parser.error(f"--resume: continues the run's own config.yaml; {', '.join(given)} cannot change it")
    folder = None if args.resume is None else Path(args.resume)
    with sigterm_as_interrupt():  # kill PID stops it as Ctrl-C does: the workers closed, exit 143
        try:
            if folder is not None:
                resume(folder)
                _plot_history(folder)
                return 0
            config = load_train_config(args.config)
            pairs = (("timesteps", args.timesteps), ("seed", args.seed), ("n_envs", args.n_envs))
            overrides = {k: v for k, v in pairs if v is not None}
            if overrides:
                config = load_train_config({**config_to_dict(config), **overrides})
            folder = Path(args.out or f"runs/{Path(args.config).stem}_seed{config.seed}")
            command = "python -m agents.train_ppo " + shlex.join(sys.argv[1:] if argv is None else list(argv))
            train(config, folder, command)
            _plot_history(folder)
        except (ConfigError, PlanningError, OSError) as err:
            print(f"error: {err}", file=sys.stderr)
            return 2
        except KeyboardInterrupt as stop:
            how, status = stop_signal(stop)
            print(f"\nstopped ({how}): {_what_next(folder)}", file=sys.stderr)
            return status
        return 0


def _what_next(folder: Path | None) -> str:
    """What a run stopped by Ctrl-C or SIGTERM can do: ``--resume`` once ``folder`` holds a checkpoint, else
    start again."""
    if folder is None:
        return "nothing was trained"
    if any((folder / CHECKPOINTS).glob("ppo_*_steps.zip")):
        return f"--resume {folder} continues from its latest checkpoint"
    return (f"no checkpoint in {folder} yet (the first comes at checkpoint_every steps): the same command starts "
            "the run over in it")


if __name__ == "__main__":
    sys.exit(main())
