"""Benchmark PPO training inside the shield: env steps/s including the updates, working tree against a revision.

``configs/ppo_shielded.yaml`` (each tree its own copy; ``--config-tree old``: both the baseline's copy, so
both trees train the same settings and action mode), 4 envs run as the tree's config says (``vec_env``:
a ``DummyVecEnv`` in the worker process or a ``SubprocVecEnv`` (forkserver) of a process each; a tree
without the field: ``SubprocVecEnv``, as it trained; ``--vec-env-old/--vec-env-new`` override it) of
``agents.envs.env_factory`` envs (``Monitor(SafetyShield(ScenarioMix(env)))``, a ``TrackerResidual`` around
the shield where the tree's config has a residual action) under ``VecNormalize``,
``PPO("MlpPolicy", ..., **ppo_kwargs(config))`` on the CPU: what ``agents/train_ppo.py`` builds, from each
revision's own functions (``load_train_config``, ``ppo_kwargs``, ``env_factory``, ``train_ppo._normalized``,
all present in both) and, where the tree's config has it, its ``torch_threads`` as ``train_ppo`` sets
them. Not included: the run folder, held-out evaluations and checkpoints (every 100k and 250k steps; none
would fall into a 20k chunk).

Mode ``worker`` (default): one persistent process per tree builds its model once (start-up timed apart),
trains an untimed warm-up chunk, then the driver alternates ``model.learn(chunk, reset_num_timesteps=False)``
between the trees (old-new, new-old, ...), the same number of steps each. The rate of a round is
steps over the wall time of ``learn``; the ratio new/old of each round's pair, its median and a bootstrap
95% interval count (target >= 1.5x). Training diverges between the trees (their policies see different
floats), so each tree trains on its own trajectory from the same seeds.

Mode ``cli``: for trees whose functions differ, each round runs each tree's own
``python -m agents.train_ppo --config C --timesteps N --out TMP`` and a one-rollout run (same start-up and
teardown), and the rate is the step difference over the time difference.

Usage::

    python benchmarks/bench_train.py [--baseline REV] [--new WORKTREE|REV] [--config-tree own|old]
                                     [--vec-env-old K] [--vec-env-new K] [--rounds 3] [--chunk 20480]
                                     [--mode worker|cli] [--json FILE]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from common import (
    TreeError,
    Worker,
    add_revision_args,
    bootstrap_median,
    check_coordinator_args,
    fmt_ci,
    revision_tree,
    run_cli,
    run_stamp,
    serve,
    tree_check,
    write_coordinator_json,
)

CONFIG = "configs/ppo_shielded.yaml"


# --- worker side -------------------------------------------------------------------------------------------


def checked(thunk: Any, root: str) -> Any:
    """``thunk`` that also proves, inside the env's own subprocess, that it imported ``root``'s tree."""

    def make() -> Any:
        env = thunk()
        env.bench_tree = tree_check(root)
        return env

    return make


def tree_cpu_seconds() -> float:
    """User + system CPU seconds of this process and all its live descendants (the env workers)."""
    import psutil

    me = psutil.Process()
    total = 0.0
    for proc in [me, *me.children(recursive=True)]:
        try:
            t = proc.cpu_times()
            total += t.user + t.system
        except psutil.NoSuchProcess:
            pass
    return total


class TrainWorker:
    """One tree's PPO model and its training envs."""

    def __init__(self, root: str) -> None:
        self.root = root
        self.model: Any = None

    def setup(self, msg: dict[str, Any]) -> dict[str, Any]:
        """Build the training env and the model as agents/train_ppo.py does (module docstring)."""
        import dataclasses

        from stable_baselines3 import PPO
        from stable_baselines3.common.logger import Logger
        from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

        from agents.config import load_train_config, ppo_kwargs
        from agents.envs import env_factory
        from agents.train_ppo import _normalized

        t0 = time.perf_counter()
        config = dataclasses.replace(load_train_config(msg["config"]), n_envs=msg["n_envs"], seed=msg["seed"])
        # how the tree's own training runs its envs: its config's vec_env (a tree without one: subproc)
        kind = msg["vec_env"] or getattr(config, "vec_env", "subproc")
        threads = getattr(config, "torch_threads", None)  # a tree whose config has them: as its train_ppo does
        if threads is not None:
            import torch

            torch.set_num_threads(threads)
        scenarios, shield = config.stage_scenarios(0), config.shield.enabled
        thunks = [checked(env_factory(config, scenarios, shield), self.root) for _ in range(config.n_envs)]
        in_workers = kind == "subproc" and config.n_envs > 1
        venv = SubprocVecEnv(thunks, start_method="forkserver") if in_workers else DummyVecEnv(thunks)
        self.env = _normalized(venv, config, True)
        self.model = PPO("MlpPolicy", self.env, seed=config.seed, verbose=0, device="cpu", **ppo_kwargs(config))
        self.model.set_logger(Logger(None, []))  # no log output (SB3's default would make an empty /tmp/SB3-* each run)
        self.env.seed(config.seed * 1000)  # worker i first resets with seed * 1000 + i (both trees alike)
        trees = venv.get_attr("bench_tree")
        return {
            "setup_s": time.perf_counter() - t0,
            "env_imports": trees,
            "shield": shield,
            "scenarios": list(scenarios),
            "n_steps": int(self.model.n_steps),
            "n_envs": config.n_envs,
            "vec_env": "subproc" if in_workers else "dummy",
        }

    def chunk(self, steps: int) -> dict[str, Any]:
        """Train ``steps`` more env steps; the wall time of ``learn`` (rollouts and updates) and the CPU time
        of this process and its env processes over it."""
        before, cpu0 = self.model.num_timesteps, tree_cpu_seconds()
        t0 = time.perf_counter()
        self.model.learn(steps, reset_num_timesteps=False)
        seconds = time.perf_counter() - t0
        return {"steps": int(self.model.num_timesteps - before), "seconds": seconds, "cpu_s": tree_cpu_seconds() - cpu0}

    def handle(self, msg: dict[str, Any]) -> dict[str, Any]:
        if msg["cmd"] == "setup":
            return self.setup(msg)
        if msg["cmd"] == "chunk":
            return self.chunk(int(msg["steps"]))
        raise ValueError(f"unknown command {msg['cmd']!r}")

    def close(self) -> None:
        if self.model is not None:
            self.env.close()


def worker_main(root: str) -> None:
    worker = TrainWorker(root)
    try:
        serve(root, worker.handle, lambda: {"role": "bench_train"})
    finally:
        worker.close()


# --- driver side -------------------------------------------------------------------------------------------


def config_file(trees: dict[str, Path], args: argparse.Namespace) -> str:
    """The config each tree trains: ``--config`` in each tree's own root, or (``--config-tree old``) the baseline's."""
    return str(trees["old"] / args.config) if args.config_tree == "old" else args.config


def rounds_worker(trees: dict[str, Path], args: argparse.Namespace) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """Mode ``worker``: set-up and warm-up per tree, then ``args.rounds`` alternating chunks."""
    workers: dict[str, Worker] = {}
    info: dict[str, Any] = {}
    try:
        for tag, root in trees.items():
            workers[tag] = Worker(f"bench_train-{tag}", __file__, root)
            config = config_file(trees, args)
            kind = getattr(args, f"vec_env_{tag}")
            setup = workers[tag].request(cmd="setup", config=config, n_envs=args.n_envs, seed=args.seed, vec_env=kind)
            info[tag] = {**setup, "imports": workers[tag].hello["imports"], "digest": workers[tag].hello["digest"]}
            if args.warmup_steps:
                info[tag]["warmup"] = workers[tag].request(cmd="chunk", steps=args.warmup_steps)
        rounds = []
        for k in range(args.rounds):
            order = ["old", "new"] if k % 2 == 0 else ["new", "old"]
            replies = {tag: workers[tag].request(cmd="chunk", steps=args.chunk) for tag in order}
            rounds.append(paired(k, order, replies))
        for tag, worker in workers.items():
            info[tag]["digest_at_end"] = worker.request(cmd="check")["digest"]
    finally:
        for worker in workers.values():
            worker.close()
    return rounds, info


def paired(k: int, order: list[str], replies: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """One round's record: each tree's steps/s and the ratio new/old."""
    rates = {f"{tag}_steps_per_s": r["steps"] / r["seconds"] for tag, r in replies.items()}
    row = {
        "round": k,
        "first": order[0],
        **replies,
        **rates,
        "ratio": rates["new_steps_per_s"] / rates["old_steps_per_s"],
    }
    if all("cpu_s" in r for r in replies.values()):  # steps per CPU second (mode worker)
        row["ratio_cpu"] = (replies["new"]["steps"] / replies["new"]["cpu_s"]) / (
            replies["old"]["steps"] / replies["old"]["cpu_s"]
        )
    print(
        f"round {k + 1}: old {rates['old_steps_per_s']:.0f}, new {rates['new_steps_per_s']:.0f} steps/s, new/old {row['ratio']:.2f}",
        file=sys.stderr,
    )
    return row


def cli_run(root: Path, args: argparse.Namespace, timesteps: int, config: str) -> dict[str, Any]:
    """Wall time of ``python -m agents.train_ppo`` in ``root`` (its own tree, checked by its import path)."""
    with tempfile.TemporaryDirectory(prefix="bench_train.") as out:
        cmd = [
            sys.executable,
            "-m",
            "agents.train_ppo",
            "--config",
            config,
            "--timesteps",
            str(timesteps),
            "--out",
            out,
            "--n-envs",
            str(args.n_envs),
            "--seed",
            str(args.seed),
        ]
        env = {**os.environ, "PYTHONPATH": str(root), "PYTHONDONTWRITEBYTECODE": "1"}
        t0 = time.perf_counter()
        done = subprocess.run(cmd, cwd=root, env=env, capture_output=True, text=True, check=False)
        seconds = time.perf_counter() - t0
        if done.returncode != 0:
            raise RuntimeError(f"{' '.join(cmd)} in {root} failed:\n{done.stderr[-3000:]}")
        steps = int(Path(out, "training_time.txt").read_text().split(" for ")[1].split()[0])
    return {"steps": steps, "seconds": seconds}


def rounds_cli(trees: dict[str, Path], args: argparse.Namespace) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """Mode ``cli``: per round and tree (alternating), a ``warmup_steps`` run and a ``chunk`` run; the difference."""
    for tag, root in trees.items():  # the module path each CLI would import, checked as the workers do
        probe = subprocess.run(
            [sys.executable, "-c", "import agents.train_ppo as m; print(m.__file__)"],
            cwd=root,
            env={**os.environ, "PYTHONPATH": str(root)},
            capture_output=True,
            text=True,
            check=False,
        )
        if not Path(probe.stdout.strip()).resolve().is_relative_to(root.resolve()):
            raise TreeError(f"{tag}: agents.train_ppo comes from {probe.stdout.strip()!r}, not {root}")
    short = args.warmup_steps
    config = config_file(trees, args)
    rounds = []
    for k in range(args.rounds):
        order = ["old", "new"] if k % 2 == 0 else ["new", "old"]
        replies = {}
        for tag in order:
            base, full = cli_run(trees[tag], args, short, config), cli_run(trees[tag], args, args.chunk, config)
            replies[tag] = {
                "steps": full["steps"] - base["steps"],
                "seconds": full["seconds"] - base["seconds"],
                "startup_run": base,
                "full_run": full,
            }
        rounds.append(paired(k, order, replies))
    return rounds, {}


def print_table(
    rounds: list[dict[str, Any]], trees: dict[str, dict[str, Any]], info: dict[str, Any], stamp: dict[str, Any]
) -> dict[str, Any]:
    """The table (per round and the median ratio with its interval); returns the summary."""
    m = stamp["machine"]
    print(f"{stamp['date']}  {m['cpu']}, {m['cores']} CPUs, Python {m['python']}, {m['platform']}")
    for tag, t in trees.items():
        extra = f" + {t['modified_files']} modified files" if t["modified_files"] else ""
        setup = f", {info[tag].get('vec_env', 'subproc')}, start-up {info[tag]['setup_s']:.1f} s (not counted)" if tag in info else ""
        edited = tag in info and info[tag]["digest"] != info[tag]["digest_at_end"]
        setup += ", sources edited during the run (the worker kept what it imported)" if edited else ""
        print(f"  {tag}: {t['rev']} = {t['commit'][:10]}{extra}, {t['root']}{setup}")
    print("\nPPO in the shield, env steps/s including the updates (same steps per chunk in each tree)")
    cpu = "ratio_cpu" in rounds[0]
    head = f"{'round':<7}{'first':<7}{'steps':>7}{'old st/s':>10}{'new st/s':>10}{'new/old':>9}" + (
        f"{'CPU new/old':>13}" if cpu else ""
    )
    print(head + "\n" + "-" * len(head))
    for r in rounds:
        line = f"{r['round'] + 1:<7}{r['first']:<7}{r['new']['steps']:>7}{r['old_steps_per_s']:>10.0f}{r['new_steps_per_s']:>10.0f}{r['ratio']:>9.2f}"
        print(line + (f"{r['ratio_cpu']:>13.2f}" if cpu else ""))
    keys = ("old_steps_per_s", "new_steps_per_s", "ratio", *(("ratio_cpu",) if cpu else ()))
    summary = {key: list(bootstrap_median([r[key] for r in rounds])) for key in keys}
    print(
        f"{'median':<21}{summary['old_steps_per_s'][0]:>10.0f}{summary['new_steps_per_s'][0]:>10.0f}{summary['ratio'][0]:>9.2f}"
    )
    print(
        f"\nnew/old = {fmt_ci(tuple(summary['ratio']))} (wall time: median [bootstrap 95% CI] over {len(rounds)} paired rounds; target >= 1.5)"
    )
    if cpu:
        print(f"new/old = {fmt_ci(tuple(summary['ratio_cpu']))} per CPU second (the worker and its env processes)")
    return summary


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_revision_args(parser)
    parser.add_argument("--config", default=CONFIG, help="training YAML, relative to each tree (default %(default)s)")
    parser.add_argument(
        "--config-tree",
        choices=("own", "old"),
        default="own",
        help="own: each tree trains its own copy of --config; old: both train the baseline's copy (the same "
        "settings and action mode on both sides, loaded by each tree's own code)",
    )
    parser.add_argument("--n-envs", type=int, default=4, help="parallel training envs")
    for tag in ("old", "new"):
        parser.add_argument(
            f"--vec-env-{tag}",
            choices=("dummy", "subproc"),
            help=f"how the {tag} tree runs its envs (default: its config's vec_env; a tree without one: subproc)",
        )
    parser.add_argument("--rounds", type=int, default=3, help="paired rounds")
    parser.add_argument(
        "--chunk", type=int, default=20480, help="env steps per tree and round (a multiple of n_steps * n_envs)"
    )
    parser.add_argument(
        "--warmup-steps", type=int, default=2048, help="untimed first chunk (cli mode: the start-up run)"
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--mode", choices=("worker", "cli"), default="worker")
    parser.add_argument("--json", metavar="FILE", help="also write everything as JSON")
    parser.add_argument("--worker", metavar="ROOT", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if not args.worker:
        check_coordinator_args(parser, args, ("n_envs", "rounds", "chunk", "warmup_steps"), ("seed",))
    return args


def main(argv: list[str] | None = None) -> dict[str, Any]:
    args = parse_args(argv)
    if args.worker:
        worker_main(args.worker)
        return {}
    roots: dict[str, Path] = {}
    trees: dict[str, dict[str, Any]] = {}
    for tag, rev in (("old", args.baseline), ("new", args.new)):
        roots[tag], trees[tag] = revision_tree(rev)
    rounds, info = (rounds_worker if args.mode == "worker" else rounds_cli)(roots, args)
    stamp = run_stamp()
    summary = print_table(rounds, trees, info, stamp)
    result = {
        **stamp,
        "trees": trees,
        "workers": info,
        "settings": {k: v for k, v in vars(args).items() if k not in ("json", "worker")},
        "summary": summary,
        "rounds": rounds,
    }
    if args.json:
        write_coordinator_json(args.json, result)  # checked by check_coordinator_args
    return result


if __name__ == "__main__":
    run_cli(main)
