"""Sweep throughput: episodes/s of a plain loop and of baselines.sweep on Ray with 1 and 2 workers.

The same episodes (a sweep file's grid, ``configs/sweeps/smoke.yaml`` by default) run three ways:

* ``plain``: :func:`baselines.sweep_grid.run_episode` in a loop in this process (no Ray, no CSV);
* ``ray_1``, ``ray_2``: :func:`baselines.sweep.run_sweep` on a local Ray with 1 and 2 CPUs, rows to a temporary
  folder. Ray's start-up (``ray.init``, a few seconds) is timed apart, as ``ray_init_s``.

``overhead_vs_plain`` is ``(t_ray_1 - t_plain) / t_plain`` (target <= 10%): the cost of tasks, workers
building their env and policy, the CSV rows and the summary. Every worker builds its env and policy once
per grid cell, like the plain loop does.

    python benchmarks/bench_sweep.py [--config FILE] [--episodes N] [--json FILE]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import tempfile
import time
from pathlib import Path
from typing import Any

import ray
from common import machine_info

from baselines.sweep import run_sweep
from baselines.sweep_grid import load_sweep_config, run_episode

ROOT = Path(__file__).resolve().parents[1]


def bench(config_path: Path, episodes: int | None = None) -> dict[str, Any]:
    config = load_sweep_config(config_path)
    if episodes is not None:
        config = dataclasses.replace(config, episodes=episodes)
    cells = config.cells()
    start = time.perf_counter()
    for cell in cells:
        run_episode(config.policy(cell["policy"]), cell["scenario"], config.condition(cell["condition"]), cell["seed"])
    plain = time.perf_counter() - start
    out: dict[str, Any] = {"episodes": len(cells), "plain": {"seconds": plain, "episodes_per_s": len(cells) / plain}}
    for workers in (1, 2):
        t0 = time.perf_counter()
        ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False)
        init = time.perf_counter() - t0
        try:
            with tempfile.TemporaryDirectory() as tmp:
                t0 = time.perf_counter()
                run_sweep(config, Path(tmp), progress=False)
                seconds = time.perf_counter() - t0
        finally:
            ray.shutdown()
        out[f"ray_{workers}"] = {"seconds": seconds, "episodes_per_s": len(cells) / seconds, "ray_init_s": init}
    out["overhead_vs_plain"] = (out["ray_1"]["seconds"] - plain) / plain
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", default=str(ROOT / "configs" / "sweeps" / "smoke.yaml"))
    parser.add_argument("--episodes", type=int, help="seeds per cell (default: the sweep file's)")
    parser.add_argument("--json", default=str(ROOT / "benchmarks" / "results" / "sweep.json"))
    args = parser.parse_args()
    result = {"machine": machine_info(), "config": str(Path(args.config).relative_to(ROOT)), **bench(Path(args.config), args.episodes)}
    text = json.dumps(result, indent=2)
    Path(args.json).write_text(text + "\n")
    print(text)


if __name__ == "__main__":
    main()
