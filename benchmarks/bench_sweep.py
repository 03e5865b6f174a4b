"""Sweep throughput: episodes/s of a plain loop and of baselines.sweep on Ray with 1 and 2 workers.

The same episodes (a sweep file's grid, ``configs/sweeps/smoke.yaml`` by default) run three ways:

* ``plain``: :func:`baselines.sweep_grid.run_episode` in a loop in this process (no Ray, no CSV);
* ``ray_1``, ``ray_2``: :func:`baselines.sweep.run_sweep` on a local Ray with 1 and 2 CPUs, rows to a temporary
  folder.

Fixed start-up costs are timed apart, since they do not grow with a sweep: Ray's start (``ray_init_s``) and a
warm-up sweep of one episode per grid cell on other seeds (``warmup_s``: each worker process starts, imports
the stack and builds its env and policy per cell; the plain loop warms up the same way). Then, per run:

* ``overhead_vs_plain`` = ``(t_ray_1 - t_plain) / t_plain`` on the warm episodes (target <= 10%);
* ``dispatch_overhead`` = ``(t_ray_1 - in_worker_s) / in_worker_s``: Ray's own cost per task (submission,
  scheduling, the result, the CSV row), ``in_worker_s`` being the rows' summed ``wall_s``, the episodes' time
  inside the worker;
* ``worker_slowdown`` = ``(in_worker_s - t_plain) / t_plain``: how much slower the same episodes run inside
  Ray's worker process (which Ray starts at nice 15 with ``OMP_NUM_THREADS=1``; neither explains it: a plain
  loop with ``OMP_NUM_THREADS=1`` is not slower, and workers at nice 0 measured the same spread).

``--repeats R`` runs the three ways R times in turn; the JSON keeps every run and the table shows the medians.

    python benchmarks/bench_sweep.py [--config FILE] [--episodes N] [--repeats R] [--json FILE]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

import ray
from common import machine_info

from baselines.sweep import EPISODES_FILE, read_rows, run_sweep
from baselines.sweep_grid import SweepConfig, load_sweep_config, run_episode

ROOT = Path(__file__).resolve().parents[1]


def _plain(config: SweepConfig) -> float:
    start = time.perf_counter()
    for cell in config.cells():
        run_episode(config.policy(cell["policy"]), cell["scenario"], config.condition(cell["condition"]), cell["seed"])
    return time.perf_counter() - start


def _ray(config: SweepConfig, warm: SweepConfig, workers: int) -> dict[str, Any]:
    t0 = time.perf_counter()
    ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False)
    init = time.perf_counter() - t0
    try:
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            run_sweep(warm, Path(tmp) / "warm", progress=False)
            warmup = time.perf_counter() - t0
            t0 = time.perf_counter()
            run_sweep(config, Path(tmp) / "run", progress=False)
            seconds = time.perf_counter() - t0
            in_worker = sum(float(row["wall_s"]) for row in read_rows(Path(tmp) / "run" / EPISODES_FILE))
    finally:
        ray.shutdown()
    return {"seconds": seconds, "ray_init_s": init, "warmup_s": warmup, "in_worker_s": in_worker}


def bench_once(config: SweepConfig, warm: SweepConfig) -> dict[str, Any]:
    """One run of the three ways (module docstring)."""
    warmup = time.perf_counter()
    _plain(warm)
    out: dict[str, Any] = {"plain": {"warmup_s": time.perf_counter() - warmup, "seconds": _plain(config)}}
    for workers in (1, 2):
        out[f"ray_{workers}"] = _ray(config, warm, workers)
    plain, ray_1 = out["plain"]["seconds"], out["ray_1"]
    out["overhead_vs_plain"] = (ray_1["seconds"] - plain) / plain
    out["dispatch_overhead"] = (ray_1["seconds"] - ray_1["in_worker_s"]) / ray_1["in_worker_s"]
    out["worker_slowdown"] = (ray_1["in_worker_s"] - plain) / plain
    return out


def bench(config_path: Path, episodes: int | None = None, repeats: int = 1) -> dict[str, Any]:
    config = load_sweep_config(config_path)
    if episodes is not None:
        config = dataclasses.replace(config, episodes=episodes)
    warm = dataclasses.replace(config, episodes=1, seed_start=config.seed_start + config.episodes)
    runs = [bench_once(config, warm) for _ in range(repeats)]
    n = len(config.cells())
    median = {
        key: statistics.median(run[key] for run in runs)
        for key in ("overhead_vs_plain", "dispatch_overhead", "worker_slowdown")
    }
    for way in ("plain", "ray_1", "ray_2"):
        median[f"{way}_episodes_per_s"] = statistics.median(n / run[way]["seconds"] for run in runs)
    return {"episodes": n, "repeats": repeats, "median": median, "runs": runs}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", default=str(ROOT / "configs" / "sweeps" / "smoke.yaml"))
    parser.add_argument("--episodes", type=int, help="seeds per cell (default: the sweep file's)")
    parser.add_argument("--repeats", type=int, default=1, help="runs of the three ways, in turn")
    parser.add_argument("--json", default=str(ROOT / "benchmarks" / "results" / "sweep.json"))
    args = parser.parse_args()
    result = bench(Path(args.config), args.episodes, args.repeats)
    m = result["median"]
    print(f"{result['episodes']} episodes, median of {result['repeats']} run(s)")
    print(f"{'way':<8} {'episodes/s':>10}")
    for way in ("plain", "ray_1", "ray_2"):
        print(f"{way:<8} {m[f'{way}_episodes_per_s']:>10.2f}")
    print(f"overhead vs plain {m['overhead_vs_plain']:+.1%} = Ray dispatch {m['dispatch_overhead']:+.1%}"
          f" and episodes inside the worker {m['worker_slowdown']:+.1%}")
    out = {"machine": machine_info(), "config": str(Path(args.config).resolve().relative_to(ROOT)), **result}
    Path(args.json).write_text(json.dumps(out, indent=2) + "\n")


if __name__ == "__main__":
    main()
