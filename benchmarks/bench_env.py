"""Benchmark ``TrolleyQueue-v0`` as an RL user sees it: env steps/s, resets/s, memory.

For each scenario it runs full episodes under random actions (smoothed so the system moves) with
the default config and reports env steps/s, the physics steps per env step, the raw
``stepSimulation`` rate of the same PyBullet world (so env + backend overhead shows as a ratio),
reset times (fixed scenarios reuse their plan and world; ``random`` plans a new hall each reset)
and the process's RSS. Targets (issue 2): >= 500 env steps/s, < 300 MB RSS.

Usage::

    python benchmarks/bench_env.py [--scenarios straight right_angle u_turn random]
                                   [--steps 3000] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import asdict, dataclass

import gymnasium as gym
import numpy as np
import psutil
from common import machine_info

import trolley_env  # noqa: F401  (registers the env)


@dataclass
class Row:
    """One scenario's measurements."""

    scenario: str
    env_steps_per_s: float
    physics_steps_per_env_step: int
    raw_physics_steps_per_s: float
    overhead_ratio: float
    reset_ms_median: float
    reset_ms_max: float
    episodes: int
    rss_mb: float


def raw_physics_rate(env: gym.Env, steps: int = 3000) -> float:  # type: ignore[type-arg]
    """stepSimulation calls per second on the env's current world, no Python forces."""
    client = env.unwrapped.backend.client  # the backend's BulletClient
    t0 = time.perf_counter()
    for _ in range(steps):
        client.stepSimulation()
    return steps / (time.perf_counter() - t0)


def bench_scenario(name: str, steps: int, seed: int) -> Row:
    env = gym.make("TrolleyQueue-v0", scenario=name)
    rng = np.random.default_rng(seed)
    reset_ms: list[float] = []
    step_time, done, episodes = 0.0, 0, 0
    while done < steps:
        t0 = time.perf_counter()
        env.reset(seed=seed + episodes)
        reset_ms.append(1e3 * (time.perf_counter() - t0))
        episodes += 1
        action = np.array([0.6, 0.0, 0.6, 0.0])
        while done < steps:
            action = np.clip(0.9 * action + 0.1 * rng.uniform(-1, 1, 4) + [0.05, 0, 0.05, 0], -1, 1)
            t0 = time.perf_counter()
            _, _, terminated, truncated, _ = env.step(action.astype(np.float32))
            step_time += time.perf_counter() - t0
            done += 1
            if terminated or truncated:
                break
    cfg = env.unwrapped.config
    raw = raw_physics_rate(env)
    env_rate = done / step_time
    row = Row(
        scenario=name,
        env_steps_per_s=env_rate,
        physics_steps_per_env_step=cfg.substeps,
        raw_physics_steps_per_s=raw,
        overhead_ratio=raw / (env_rate * cfg.substeps),
        reset_ms_median=float(np.median(reset_ms)),
        reset_ms_max=float(np.max(reset_ms)),
        episodes=episodes,
        rss_mb=psutil.Process().memory_info().rss / 2**20,
    )
    env.close()
    return row


def main(argv: list[str] | None = None) -> list[Row]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenarios", nargs="+", default=["straight", "right_angle", "u_turn", "random"])
    parser.add_argument("--steps", type=int, default=3000, help="env steps per scenario")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", metavar="FILE", help="also write the rows as JSON")
    args = parser.parse_args(argv)
    rows = [bench_scenario(name, args.steps, args.seed) for name in args.scenarios]
    header = f"{'scenario':<12} {'env steps/s':>11} {'phys/step':>9} {'raw phys/s':>10} {'raw/ours':>8} {'reset ms med':>12} {'max':>7} {'eps':>5} {'RSS MB':>7}"
    print(header)
    for r in rows:
        print(
            f"{r.scenario:<12} {r.env_steps_per_s:>11.0f} {r.physics_steps_per_env_step:>9d} "
            f"{r.raw_physics_steps_per_s:>10.0f} {r.overhead_ratio:>8.2f} {r.reset_ms_median:>12.2f} "
            f"{r.reset_ms_max:>7.1f} {r.episodes:>5d} {r.rss_mb:>7.0f}"
        )
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"machine": machine_info(), "rows": [asdict(r) for r in rows]}, fh, indent=2)
    return rows


if __name__ == "__main__":
    main()
