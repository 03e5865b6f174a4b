"""Bare ``stepSimulation`` of the env's worlds at rest against the same worlds in motion.

Why ``bench_env.py`` has two bare measures: a world exactly at rest is a special case for Bullet. Its
broadphase keeps every link's bounding box in a tree and updates a leaf whenever the box changes; at rest
no box changes, so a step skips that work. This script shows that any motion at all pays it, whatever the
speed. For each scenario's world (``env.reset(seed)``, then no env step: the env's force model does not
run) it times ``steps`` bare ``stepSimulation`` calls at rest and with the system's base joint (world x)
gliding at each speed of ``--speeds``, in an order that rotates from round to round, and reports the time
per call and each speed's paired ratio to rest (median and bootstrap 95% interval over rounds; only
paired ratios mean anything on a VM whose speed swings).

Usage::

    python benchmarks/bench_bare_motion.py [--scenarios ...] [--speeds 1e-6 1e-4 1e-3 0.01]
                                           [--rounds 8] [--steps 2400] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
from typing import Any

import gymnasium as gym
from bench_env_episodes import bare_physics
from common import bootstrap_median, fmt_ci, rows_result, run_cli

import trolley_env  # noqa: F401  (registers the env)
from trolley_env.files import output_file, write_json
from trolley_env.strict import non_negative_int, positive_float, positive_int

SCENARIOS = ["straight", "right_angle", "u_turn", "random"]


def bare_step_us(env: Any, seed: int, speed: float, steps: int) -> float:
    """Microseconds per bare ``stepSimulation`` of the env's world after ``reset(seed)``, its base joint
    gliding at ``speed`` m/s (0: at rest): :func:`bench_env_episodes.bare_physics`'s wall time per call."""
    return 1e6 * bare_physics(env, seed, steps, speed)[0] / steps


def measure(scenario: str, speeds: list[float], rounds: int, steps: int, seed: int) -> dict[str, Any]:
    """One scenario's row: per speed the median time per call and its paired ratio to rest."""
    env = gym.make("TrolleyQueue-v0", scenario=scenario)
    levels = [0.0, *speeds]
    times: dict[float, list[float]] = {v: [] for v in levels}
    try:
        for k in range(rounds):
            order = levels[k % len(levels) :] + levels[: k % len(levels)]
            for v in order:
                times[v].append(bare_step_us(env, seed + k, v, steps))
    finally:
        env.close()
    row: dict[str, Any] = {"scenario": scenario, "rest_us": bootstrap_median(times[0.0])}
    row["speeds"] = [
        {
            "speed": v,
            "us": bootstrap_median(times[v]),
            "over_rest": bootstrap_median([a / b for a, b in zip(times[v], times[0.0])]),
        }
        for v in speeds
    ]
    row["raw_us"] = {str(v): times[v] for v in levels}
    return row


def print_table(rows: list[dict[str, Any]], speeds: list[float]) -> None:
    """Per scenario: us per call at rest, then per speed its us and its ratio to rest [95% CI]."""
    print("bare stepSimulation, us per call (medians over rounds); x rest: paired ratio [bootstrap 95% CI]")
    head = f"{'scenario':<14}{'rest us':>9}" + "".join(f"  {f'{v:g} m/s: us, x rest':<30}" for v in speeds)
    print(head + "\n" + "-" * len(head))
    for r in rows:
        cells = "".join(f"  {s['us'][0]:>6.1f} {fmt_ci(s['over_rest']):<23}" for s in r["speeds"])
        print(f"{r['scenario']:<14}{r['rest_us'][0]:>9.1f}{cells}")


def main(argv: list[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenarios", nargs="+", default=SCENARIOS)
    parser.add_argument("--speeds", nargs="+", type=positive_float, default=[1e-6, 1e-4, 1e-3, 0.01], help="m/s")
    parser.add_argument("--rounds", type=positive_int, default=8)
    parser.add_argument("--steps", type=positive_int, default=2400, help="bare calls per measurement")
    parser.add_argument("--seed", type=non_negative_int, default=0)
    parser.add_argument("--json", type=output_file, metavar="FILE")
    args = parser.parse_args(argv)
    if any(v <= 0 for v in args.speeds):
        parser.error(f"--speeds must be > 0 m/s (rest is always measured), got {args.speeds}")
    rows = [measure(s, args.speeds, args.rounds, args.steps, args.seed) for s in args.scenarios]
    print_table(rows, args.speeds)
    result = rows_result(args, rows)
    if args.json:
        write_json(args.json, json.dumps(result, indent=1))
    return result


if __name__ == "__main__":
    run_cli(main)
