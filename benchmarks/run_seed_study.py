"""Train and evaluate independent seeds of PPO configs, a few runs at a time: the five-seed study's driver.

For each config and seed it runs ``python -m agents.train_ppo --config configs/CONFIG.yaml --seed K --out
OUT/CONFIG_seedK`` and then ``bench_ppo_seeds.py RUN --runs-only`` on the held-out episodes (``--eval-seed``;
``--nominal`` too for configs whose world is randomized), ``--parallel`` jobs at once. A run whose
``model.zip`` exists is not trained again and an evaluation already made of the same model on the same
episodes is read back, so the study resumes where a stop left it (a model retrained in place is evaluated
again). Every job's output goes to ``OUT/CONFIG_seedK/study.log``; one line per finished job
to stdout. The table is made afterwards by ``bench_ppo_seeds.py RUN ... --label CONFIG --json FILE``.

    python benchmarks/run_seed_study.py --configs ppo_shielded ppo_shielded_randomized ppo \\
        --seeds 0 1 2 3 4 --out benchmarks/results/ppo_runs/five_seeds [--eval-seed 3000000] [--parallel 2]
        [--halls 100] [--builtin-episodes 10] [--timesteps N]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from common import run_cli
from trolley_env.config import load_config
from trolley_env.strict import non_negative_int, positive_int, read_yaml

from agents.config import load_train_config

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent


def _randomized(config: str) -> bool:
    """Whether the config trains in a randomized world (its evaluation then also runs at nominal physics)."""
    data = read_yaml(ROOT / "configs" / f"{config}.yaml")
    if data.get("env_config"):  # relative to the repository, wherever the study runs from
        data["env_config"] = str(ROOT / data["env_config"])
    train = load_train_config(data)
    return load_config(train.env_config).randomization.enabled


def _job(config: str, seed: int, out: Path, args: argparse.Namespace) -> str:
    """Train one seed of ``config`` into ``out`` (unless its model exists) and evaluate it; a line of what it did."""
    run = out / f"{config}_seed{seed}"
    run.mkdir(parents=True, exist_ok=True)
    started = time.monotonic()
    with open(run / "study.log", "a") as log:
        if not (run / "model.zip").is_file():
            train = [sys.executable, "-m", "agents.train_ppo", "--config", f"configs/{config}.yaml",
                     "--seed", str(seed), "--out", str(run)]
            train += [] if args.timesteps is None else ["--timesteps", str(args.timesteps)]
            subprocess.run(train, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT, check=True)
        evaluate = [sys.executable, str(HERE / "bench_ppo_seeds.py"), str(run), "--label", config, "--runs-only",
                    "--seed", str(args.eval_seed), "--halls", str(args.halls),
                    "--builtin-episodes", str(args.builtin_episodes)] + (["--nominal"] if _randomized(config) else [])
        subprocess.run(evaluate, cwd=HERE, stdout=log, stderr=subprocess.STDOUT, check=True)
    return f"{run.name}: trained and evaluated in {(time.monotonic() - started) / 60:.1f} min"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--configs", nargs="+", required=True, help="config names under configs/")
    parser.add_argument("--seeds", nargs="+", type=non_negative_int, required=True)
    parser.add_argument("--out", type=Path, required=True, help="folder of the run folders")
    parser.add_argument("--eval-seed", type=non_negative_int, default=3_000_000,
                        help="first reset seed of the held-out halls")
    parser.add_argument("--halls", type=positive_int, default=100)
    parser.add_argument("--builtin-episodes", type=positive_int, default=10, help="episodes per built-in and mirror")
    parser.add_argument("--timesteps", type=positive_int, help="training steps per run (default: the config's budget)")
    parser.add_argument("--parallel", type=positive_int, default=2, help="jobs at once")
    args = parser.parse_args(argv)
    missing = [c for c in args.configs if not (ROOT / "configs" / f"{c}.yaml").is_file()]
    if missing:
        parser.error(f"argument --configs: no configs/{missing[0]}.yaml (give names of configs/*.yaml, no suffix)")
    jobs = [(config, seed) for seed in args.seeds for config in args.configs]  # every config's seed 0 first
    with ThreadPoolExecutor(args.parallel) as pool:
        futures = [pool.submit(_job, c, s, args.out.resolve(), args) for c, s in jobs]
        failed = 0
        for (config, seed), future in zip(jobs, futures):
            try:
                print(future.result(), flush=True)
            except subprocess.CalledProcessError:  # its error is in the run's log; the other jobs go on
                failed += 1
                print(f"{config}_seed{seed}: failed, see {args.out / f'{config}_seed{seed}' / 'study.log'}", flush=True)
    return 1 if failed else 0


if __name__ == "__main__":
    run_cli(main)
