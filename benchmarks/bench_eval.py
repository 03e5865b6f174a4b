"""Benchmark training-time evaluation: ``eval.workers`` 1 against 2, the same held-out episodes side by side.

What ``agents/train_ppo.py`` does every ``eval.every_steps``: :class:`~agents.callbacks.TrolleyEvalCallback`
runs SB3's ``evaluate_policy`` over ``eval.episodes`` held-out episodes on the run's eval env (one env in
the training process, or ``eval.workers`` envs in a ``SubprocVecEnv`` with the policy acting on each env's
observation alone). Here the policy is a shipped run (default ``agents/pretrained/ppo_shielded``, its
observation statistics loaded into the eval env), so the episodes are the ones a trained policy drives.

Rounds alternate the order (1-2, 2-1, ...); each round times one evaluation per setting (the eval envs are
built once, before the rounds) and checks that both drove the same episodes: the same (return, length)
pairs, bit for bit. Reported: seconds per evaluation, and the paired ratio 1 worker / ``workers`` with a
bootstrap 95% interval over rounds (only paired ratios count on this VM).

Usage::

    python benchmarks/bench_eval.py [--run DIR] [--workers 2] [--episodes 30] [--rounds 5] [--json FILE]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path
from typing import Any

import torch
from common import bootstrap_median, fmt_ci, run_cli, run_stamp
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.vec_env import VecEnv

from agents import train_ppo
from agents.callbacks import eval_model
from agents.config import TrainConfig
from agents.policy import LoadedPolicy, load_policy
from trolley_env.files import output_file, write_json
from trolley_env.strict import positive_int

REPO = Path(__file__).resolve().parents[1]


def eval_env(policy: LoadedPolicy, workers: int, episodes: int) -> tuple[VecEnv, TrainConfig]:
    """The run's held-out eval env with ``workers`` envs, its normalisation the run's (frozen)."""
    config = policy.config
    config = dataclasses.replace(config, eval=dataclasses.replace(config.eval, workers=workers, episodes=episodes))
    env = train_ppo.held_out_env(config)
    if policy.normalizer is not None:
        env.obs_rms = policy.normalizer.obs_rms  # type: ignore[attr-defined]
    return env, config


def one_evaluation(policy: LoadedPolicy, env: VecEnv, config: TrainConfig) -> tuple[float, list[tuple[float, int]]]:
    """Seconds for one evaluation of ``config.eval.episodes`` episodes, and its sorted (return, length) pairs."""
    env.seed(config.eval.seed)
    model = eval_model(policy.model, env)
    t0 = time.perf_counter()
    returns, lengths = evaluate_policy(
        model, env, n_eval_episodes=config.eval.episodes, deterministic=True, return_episode_rewards=True
    )
    return time.perf_counter() - t0, sorted(zip(returns, lengths))  # type: ignore[arg-type]


def main(argv: list[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--run", default=str(REPO / "agents" / "pretrained" / "ppo_shielded"))
    parser.add_argument("--workers", type=positive_int, default=2)
    parser.add_argument("--episodes", type=positive_int, default=30)
    parser.add_argument("--rounds", type=positive_int, default=5)
    parser.add_argument("--json", type=output_file, metavar="FILE")
    args = parser.parse_args(argv)
    policy = load_policy(args.run)
    torch.set_num_threads(policy.config.torch_threads)  # as train_ppo runs the evaluations
    settings = (1, args.workers)
    envs = {n: eval_env(policy, n, args.episodes) for n in settings}
    rounds: list[dict[str, Any]] = []
    try:
        for k in range(args.rounds):
            seconds, pairs = {}, {}
            for n in settings if k % 2 == 0 else settings[::-1]:
                seconds[n], pairs[n] = one_evaluation(policy, *envs[n])
            rounds.append({"round": k, "seconds": {str(n): s for n, s in seconds.items()},
                           "ratio": seconds[1] / seconds[args.workers], "same_episodes": pairs[1] == pairs[args.workers],
                           "steps": sum(length for _, length in pairs[1])})
            print(f"round {k + 1}/{args.rounds}: {rounds[-1]['ratio']:.2f}x", file=sys.stderr)
    finally:
        for env, _ in envs.values():
            env.close()
    summary = {
        "seconds_1": list(bootstrap_median([r["seconds"]["1"] for r in rounds])),
        "seconds_n": list(bootstrap_median([r["seconds"][str(args.workers)] for r in rounds])),
        "ratio": list(bootstrap_median([r["ratio"] for r in rounds])),
        "same_episodes": all(r["same_episodes"] for r in rounds),
        "steps": rounds[0]["steps"],
    }
    result = {**run_stamp(), "settings": {k: v for k, v in vars(args).items() if k != "json"}, "summary": summary,
              "rounds": rounds}
    print(f"{args.episodes} held-out episodes ({summary['steps']:,} steps) of {Path(args.run).name}, "
          f"{args.rounds} paired rounds")
    print(f"  1 eval env (training process): {summary['seconds_1'][0]:.1f} s per evaluation")
    print(f"  {args.workers} eval workers:                {summary['seconds_n'][0]:.1f} s per evaluation")
    print(f"  speed-up {fmt_ci(tuple(summary['ratio']))}; the same episodes bit for bit: {summary['same_episodes']}")
    if args.json:
        write_json(args.json, json.dumps(result, indent=1))
    return result


if __name__ == "__main__":
    run_cli(main)
