"""Train stable-baselines3 PPO on ``TrolleyQueue-v0``, inside the safety shield or not.

    python -m agents.train_ppo --config configs/ppo_shielded.yaml [--timesteps N] [--out DIR]
        [--seed K] [--n-envs N]

One run folder (``--out``, default ``runs/<config name>_seed<K>``) holds everything evaluation needs:

* ``model.zip`` and ``vecnormalize.pkl`` (the observation statistics), written at the end;
* ``config.yaml`` (the resolved :class:`~agents.config.TrainConfig`), ``env_config.yaml``, ``command.txt``;
* ``worker_seeds.json``: the seed each training worker's first reset received (``seed * 1000 + i`` for
  worker ``i``, :attr:`~agents.config.TrainConfig.worker_seeds`; checked against what the workers report
  once SB3 has reset them), so runs of different ``--seed`` share no worker seed;
* ``eval_history.csv`` (success, break, collision and intervention rates on held-out seeds) and
  ``evaluations.npz`` (SB3's), ``best_model.zip``, ``learning_curve.png``;
* ``checkpoints/`` (model and normalisation every ``checkpoint_every`` steps), ``tb/`` (TensorBoard).

The ``n_envs`` training envs, each ``Monitor(SafetyShield(ScenarioMix(env)))`` (:mod:`agents.envs`), run as
``vec_env`` says: in the training process (``dummy``, the default) or a process each (``subproc``), the
same training bit for bit; the training process runs torch on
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
import shlex
import sys
import time
from collections.abc import Sequence
from pathlib import Path

import torch
import yaml
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback, CallbackList, CheckpointCallback
from stable_baselines3.common.vec_env import VecEnv, VecNormalize

from agents.callbacks import CurriculumCallback, ProgressCallback, TrolleyEvalCallback, WorkerSeedsCallback
from agents.config import TrainConfig, load_train_config, ppo_kwargs
from agents.envs import env_factory, vec_env
from trolley_env.config import ConfigError, config_to_dict, load_config
from trolley_env.planning import PlanningError

MODEL_FILE = "model.zip"
NORMALIZE_FILE = "vecnormalize.pkl"
CONFIG_FILE = "config.yaml"
ENV_CONFIG_FILE = "env_config.yaml"
HISTORY_FILE = "eval_history.csv"
WORKER_SEEDS_FILE = "worker_seeds.json"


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
    if not (norm.observation or norm.reward):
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
    out.mkdir(parents=True, exist_ok=True)
    env_config = load_config(config.env_config)
    (out / CONFIG_FILE).write_text(yaml.safe_dump(config_to_dict(config), sort_keys=False))
    (out / ENV_CONFIG_FILE).write_text(yaml.safe_dump(config_to_dict(env_config), sort_keys=False))
    if command:
        (out / "command.txt").write_text(command + "\n")
    (out / HISTORY_FILE).unlink(missing_ok=True)
    (out / WORKER_SEEDS_FILE).unlink(missing_ok=True)  # written once the workers have reset from them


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


def _callbacks(config: TrainConfig, out: Path, eval_env: VecEnv) -> list[BaseCallback]:
    """The script's callbacks: the worker-seed check, held-out evaluation, checkpoints, progress, curriculum."""
    every = max(config.eval.every_steps // config.n_envs, 1)
    callbacks: list[BaseCallback] = [
        WorkerSeedsCallback(config.worker_seeds, out / WORKER_SEEDS_FILE),
        TrolleyEvalCallback(
            eval_env,
            n_eval_episodes=config.eval.episodes,
            eval_freq=every,
            log_path=str(out),
            best_model_save_path=str(out),
            deterministic=True,
            eval_seed=config.eval.seed,
            history_path=out / HISTORY_FILE,
            verbose=0,
        ),
        CheckpointCallback(
            max(config.checkpoint_every // config.n_envs, 1),
            str(out / "checkpoints"),
            name_prefix="ppo",
            save_vecnormalize=True,
        ),
        ProgressCallback(config.timesteps),
    ]
    if config.curriculum:
        callbacks.append(CurriculumCallback(config))
    return callbacks


def train(config: TrainConfig, out: Path, command: str = "", callbacks: Sequence[BaseCallback] = ()) -> PPO:
    """Train PPO with ``config``, writing the run folder ``out`` (module docstring); returns the model.

    ``callbacks`` run after the script's own ones.
    """
    if (out / MODEL_FILE).exists():
        raise ConfigError(f"--out {out}: it holds a trained run ({MODEL_FILE}); give another folder or remove it")
    shield = config.shield.enabled
    venv = _vec_env(config, config.n_envs, config.stage_scenarios(0), shield, kind=config.vec_env)
    train_env = _normalized(venv, config, True)
    eval_env = None
    threads = torch.get_num_threads()
    torch.set_num_threads(config.torch_threads)  # process-wide: restored below
    try:
        eval_env = held_out_env(config)
        eval_env.seed(config.eval.seed)  # and again before every evaluation (TrolleyEvalCallback)
        model = _model(config, train_env, out)
        _write_run_files(config, out, command)  # only once everything the config names has been built
        seed_workers(train_env, config.worker_seeds)  # PPO(seed=K) has just set them to K + i
        callback = CallbackList([*_callbacks(config, out, eval_env), *callbacks])
        start = time.perf_counter()
        model.learn(config.timesteps, callback=callback, tb_log_name="ppo")
        minutes = (time.perf_counter() - start) / 60.0
        model.save(out / MODEL_FILE)
        if isinstance(train_env, VecNormalize):
            train_env.save(str(out / NORMALIZE_FILE))
        (out / "training_time.txt").write_text(f"{minutes:.2f} min for {model.num_timesteps} steps\n")
        print(f"trained {model.num_timesteps:,} steps in {minutes:.1f} min -> {out}", file=sys.stderr)
    finally:
        torch.set_num_threads(threads)
        train_env.close()
        if eval_env is not None:
            eval_env.close()
    if (out / HISTORY_FILE).exists():
        from agents.plots import plot_learning_curve

        plot_learning_curve({out.name: out / HISTORY_FILE}, out / "learning_curve.png")
    return model


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m agents.train_ppo",
        description="Train stable-baselines3 PPO on TrolleyQueue-v0, inside the safety shield or not, into a run folder.",
    )
    parser.add_argument("--config", required=True, help="training YAML (configs/ppo.yaml, configs/ppo_shielded.yaml)")
    parser.add_argument("--timesteps", type=int, help="total environment steps (overrides the config)")
    parser.add_argument("--out", help="run folder (default: runs/<config name>_seed<K>)")
    parser.add_argument("--seed", type=int, help="PPO and env seed (overrides the config)")
    parser.add_argument("--n-envs", type=int, help="parallel training envs (overrides the config)")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """The CLI; returns the exit status (0 ok, 2 bad input)."""
    args = build_parser().parse_args(argv)
    try:
        config = load_train_config(args.config)
        overrides = {
            k: v
            for k, v in (("timesteps", args.timesteps), ("seed", args.seed), ("n_envs", args.n_envs))
            if v is not None
        }
        if overrides:
            config = load_train_config({**config_to_dict(config), **overrides})
        out = Path(args.out or f"runs/{Path(args.config).stem}_seed{config.seed}")
        command = "python -m agents.train_ppo " + shlex.join(sys.argv[1:] if argv is None else list(argv))
        train(config, out, command)
    except (ConfigError, PlanningError, OSError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
