"""Sweep throughput: episodes/s of a plain loop and of a sweep on Ray with 1 and 2 workers.

The same episodes (a sweep file's grid, ``configs/sweeps/smoke.yaml`` by default) run two ways:

* ``plain``: :func:`trolley_env.evaluation.sweep.grid.episode_row` in a loop in this process (no Ray, no CSV);
* ``ray_W``: :func:`trolley_env.evaluation.sweep.run.run_sweep` on a local Ray with W CPUs and a pool of W warm actors,
  rows to a temporary folder (CSV, summary JSON and table included).

Why paired rounds: this VM's two vCPUs change speed by up to 50% from one second to the next (the same
work took 23 or 35 ms on one vCPU, and in the next second the other vCPU was the slow one: the host's
other tenants, presumably), so two long runs one after the other measured the host, not Ray (session 2
got 6%, 11% and 22% from three of them). Here the grid is cut into ``--rounds`` blocks of ``--block`` seeds per cell, and
each block runs both ways back to back, the order swapped every round; a round's ratio compares two
stretches a few seconds apart. Per W:

* ``overhead`` = ``t_ray / t_plain - 1`` per round: the median over rounds with a bootstrap 95% interval
  (target <= 10% for W = 1), and the pooled ``sum t_ray / sum t_plain - 1``;
* ``dispatch`` = ``W sum t_ray / sum in_worker - 1``: the actors' time outside episodes, Ray's own cost
  (sending the call, the result back, the CSV row), ``in_worker`` being the rows' summed ``wall_s``;
  ``worker`` = ``sum in_worker / sum t_plain - 1``: the same episodes' time inside the actors against the
  plain loop's (for W = 2 that includes two episodes sharing the machine);
* ``speedup`` = ``sum t_plain / sum t_ray``.

Start-up costs are timed apart, as they do not grow with a sweep: Ray's start (``ray_init_s``) and a warm-up
of one episode per grid cell on other seeds (``warmup_s``: the actors start, import the stack and build
their envs and policies; the plain loop warms up the same way).

    python benchmarks/bench_sweep.py [--config FILE] [--rounds R] [--block B] [--json FILE]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import ray
from common import run_cli, run_stamp

from trolley_env.evaluation.sweep.grid import SweepConfig, load_sweep_config, episode_row
from trolley_env.evaluation.sweep.pool import EpisodePool
from trolley_env.evaluation.sweep.rows import EPISODES_FILE, read_rows
from trolley_env.evaluation.sweep.run import run_sweep
from trolley_env.files import output_file, write_json
from trolley_env.strict import positive_int

ROOT = Path(__file__).resolve().parents[1]


def _plain(config: SweepConfig) -> float:
    start = time.perf_counter()
    for cell in config.cells():
        episode_row(config.policy(cell["policy"]), cell["scenario"], config.condition(cell["condition"]), cell["seed"])
    return time.perf_counter() - start


def _ray(config: SweepConfig, pool: EpisodePool, out: Path) -> tuple[float, float]:
    """(seconds, in-worker seconds) of one sweep of ``config`` on ``pool``."""
    start = time.perf_counter()
    run_sweep(config, out, progress=False, pool=pool)
    seconds = time.perf_counter() - start
    return seconds, sum(float(row["wall_s"]) for row in read_rows(out / EPISODES_FILE))


def median_interval(values: list[float], resamples: int = 2000, seed: int = 0) -> tuple[float, float, float]:
    """The median of ``values`` and a bootstrap 95% interval for it."""
    data = np.asarray(values, dtype=float)
    rng = np.random.default_rng(seed)
    medians = np.median(rng.choice(data, size=(resamples, data.size)), axis=1)
    low, high = np.percentile(medians, [2.5, 97.5])
    return float(np.median(data)), float(low), float(high)


def bench_workers(config: SweepConfig, workers: int, rounds: int, block: int) -> dict[str, Any]:
    """``rounds`` paired rounds of the plain loop and the Ray path with ``workers`` CPUs (module docstring)."""
    warm = dataclasses.replace(config, episodes=1, seed_start=config.seed_start + rounds * block)
    start = time.perf_counter()
    ray.init(address="local", num_cpus=workers, include_dashboard=False, log_to_driver=False)
    out: dict[str, Any] = {"workers": workers, "ray_init_s": time.perf_counter() - start, "rounds": []}
    try:
        with EpisodePool(ray, episode_row, workers) as pool, tempfile.TemporaryDirectory() as tmp:
            start = time.perf_counter()
            run_sweep(warm, Path(tmp) / "warm", progress=False, pool=pool)
            out["warmup_s"] = time.perf_counter() - start
            _plain(warm)
            for r in range(rounds):
                part = dataclasses.replace(config, episodes=block, seed_start=config.seed_start + r * block)
                if r % 2 == 0:
                    plain = _plain(part)
                    seconds, in_worker = _ray(part, pool, Path(tmp) / str(r))
                else:
                    seconds, in_worker = _ray(part, pool, Path(tmp) / str(r))
                    plain = _plain(part)
                out["rounds"].append({"plain_s": plain, "ray_s": seconds, "in_worker_s": in_worker})
                print(f"  {workers} worker(s), round {r + 1}/{rounds}: plain {plain:.2f} s, Ray {seconds:.2f} s",
                      flush=True)
    finally:
        ray.shutdown()
    rows = out["rounds"]
    plain, ray_s, in_worker = (sum(row[k] for row in rows) for k in ("plain_s", "ray_s", "in_worker_s"))
    median, low, high = median_interval([row["ray_s"] / row["plain_s"] - 1.0 for row in rows])
    episodes = len(config.cells()) // config.episodes * block * rounds
    out.update(
        episodes=episodes,
        overhead_median=median, overhead_low=low, overhead_high=high,
        overhead_pooled=ray_s / plain - 1.0,
        dispatch=workers * ray_s / in_worker - 1.0,
        worker=in_worker / plain - 1.0,
        plain_episodes_per_s=episodes / plain,
        ray_episodes_per_s=episodes / ray_s,
        speedup=plain / ray_s,
    )
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", default=str(ROOT / "configs" / "sweeps" / "smoke.yaml"))
    parser.add_argument("--rounds", type=positive_int, default=30, help="paired rounds per worker count")
    parser.add_argument("--block", type=positive_int, default=5, help="seeds per grid cell in a round")
    parser.add_argument("--json", type=output_file, help="also write the results here (e.g. benchmarks/results/sweep.json)")
    args = parser.parse_args()
    config = load_sweep_config(Path(args.config))
    results = [bench_workers(config, w, args.rounds, args.block) for w in (1, 2)]
    print(f"{results[0]['episodes']} episodes per way and worker count, {args.rounds} paired rounds")
    print(f"{'workers':>7} {'plain ep/s':>10} {'Ray ep/s':>9} {'speed-up':>8} {'overhead: median [95%]':>24}"
          f" {'pooled':>7} {'dispatch':>8} {'worker':>7}")
    for r in results:
        interval = f"{r['overhead_median']:+.1%} [{r['overhead_low']:+.1%}, {r['overhead_high']:+.1%}]"
        print(f"{r['workers']:>7} {r['plain_episodes_per_s']:>10.2f} {r['ray_episodes_per_s']:>9.2f}"
              f" {r['speedup']:>8.2f} {interval:>24} {r['overhead_pooled']:>+7.1%} {r['dispatch']:>+8.1%}"
              f" {r['worker']:>+7.1%}")
    out = {
        **run_stamp(),
        "config": str(Path(args.config).resolve().relative_to(ROOT)),
        "rounds": args.rounds,
        "block": args.block,
        "results": results,
    }
    if args.json:
        write_json(args.json, json.dumps(out, indent=2) + "\n")


if __name__ == "__main__":
    run_cli(main)
