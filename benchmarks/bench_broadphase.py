"""Bullet's two broadphases in the env's worlds: the env step and bare ``stepSimulation``, simple against dbvt.

Why ``physics.broadphase: auto`` picks what it picks (``trolley_env.backends.pybullet_scene``'s
``SIMPLE_BROADPHASE_MAX_STATIC``). For each world, two envs in this process differ only in
``physics.broadphase`` (``dbvt``: PyBullet's default tree; ``simple``: every pair of bounding boxes tested);
each round runs the same open-loop episode in both, in alternating order, then bare ``stepSimulation`` of
each world at rest and with its base joint gliding at 1 mm/s (``bench_env.GLIDE``), and reports simple's time
over dbvt's per measure (median and bootstrap 95% interval over rounds: only paired ratios mean anything on a
VM whose speed swings). The worlds: the built-ins and random halls (4-13 static bodies), and open floor with
``--grids`` rows of pillars beside a straight path (``N`` pillars plus four walls).

Usage::

    python benchmarks/bench_broadphase.py [--scenarios ...] [--grids 10 20 40 80] [--rounds 8] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import time
from typing import Any

import gymnasium as gym
from bench_env import GLIDE
from bench_env_episodes import bare_physics, run_episodes
from common import bootstrap_median, fmt_ci, rows_result, run_cli

import trolley_env  # noqa: F401  (registers the env)
from trolley_env.backends.pybullet_scene import static_shapes
from trolley_env.files import output_file, write_json
from trolley_env.scenarios import CylinderObstacle, MapSpec, Scenario
from trolley_env.strict import non_negative_int, positive_int

SCENARIOS = ["straight", "right_angle", "u_turn", "random"]
MEASURES = ("env_step", "bare_rest", "bare_glide")


def pillar_grid(n: int) -> Scenario:
    """Open floor 26 m long with ``n`` pillars (r 0.2 m) in rows of 25, 1 m apart, 4 m and more beside a straight
    12 m path; walls around."""
    pillars = tuple(CylinderObstacle((-5.0 + (i % 25), 4.0 + i // 25), 0.2) for i in range(n))
    top = 4.0 + (n + 24) // 25 + 1.0
    return Scenario(f"pillars_{n}", 5, (0.0, 0.0, 0.0), (12.0, 0.0, 0.0), map=MapSpec((-6.0, -3.0, 20.0, top), pillars))


def timings(env: Any, seed: int, steps: int, bare_steps: int) -> dict[str, float]:
    """Seconds per env step over one open-loop episode, and per bare call at rest and gliding; the world's
    static bodies."""
    statics = len(static_shapes(env.reset(seed=seed)[1]["scenario"].map))
    episode = run_episodes(env, [seed], steps)
    rest = bare_physics(env, seed, bare_steps)[0] / bare_steps
    glide = bare_physics(env, seed, bare_steps, GLIDE)[0] / bare_steps
    return {"env_step": episode["step_s"] / episode["steps"], "bare_rest": rest, "bare_glide": glide,
            "episode_steps": episode["steps"], "static_bodies": statics}


def measure(world: str | Scenario, rounds: int, steps: int, bare_steps: int, seed: int) -> dict[str, Any]:
    """One world's row: per measure the medians (us) of both broadphases and simple's paired ratio to dbvt."""
    envs = {kind: gym.make("TrolleyQueue-v0", scenario=world, config={"physics": {"broadphase": kind}})
            for kind in ("dbvt", "simple")}
    raw: dict[str, list[dict[str, float]]] = {"dbvt": [], "simple": []}
    try:
        for k in range(rounds):
            for kind in ("dbvt", "simple") if k % 2 == 0 else ("simple", "dbvt"):
                raw[kind].append(timings(envs[kind], seed + k, steps, bare_steps))
        used = {kind: env.unwrapped.backend.broadphase for kind, env in envs.items()}
    finally:
        for env in envs.values():
            env.close()
    if used != {"dbvt": "dbvt", "simple": "simple"}:
        raise RuntimeError(f"the envs ran broadphases {used}")
    same = all(a["episode_steps"] == b["episode_steps"] for a, b in zip(raw["dbvt"], raw["simple"]))
    statics = sorted({int(r["static_bodies"]) for r in raw["simple"]})
    row: dict[str, Any] = {"world": world if isinstance(world, str) else world.name,
                           "static_bodies": [statics[0], statics[-1]], "same_episode_lengths": same}
    for m in MEASURES:
        row[m] = {kind: bootstrap_median([1e6 * r[m] for r in raw[kind]]) for kind in raw}
        row[m]["simple_over_dbvt"] = bootstrap_median([s[m] / d[m] for s, d in zip(raw["simple"], raw["dbvt"])])
    row["raw"] = raw
    return row


def print_table(rows: list[dict[str, Any]]) -> None:
    """Per world: static bodies, then per measure dbvt's and simple's us and simple/dbvt [95% CI]."""
    print("us per env step / per bare call (medians over rounds); simple/dbvt: paired ratio [bootstrap 95% CI]")
    head = f"{'world':<14}{'static':>7}" + "".join(f"  {m + ': dbvt, simple us, simple/dbvt':<44}" for m in MEASURES)
    print(head + "\n" + "-" * len(head))
    for r in rows:
        cells = "".join(f"  {r[m]['dbvt'][0]:>7.1f} {r[m]['simple'][0]:>7.1f} {fmt_ci(r[m]['simple_over_dbvt']):<28}"
                        for m in MEASURES)
        low, high = r["static_bodies"]
        print(f"{r['world']:<14}{str(low) if low == high else f'{low}-{high}':>7}{cells}")


def main(argv: list[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenarios", nargs="+", default=SCENARIOS)
    parser.add_argument("--grids", nargs="*", type=non_negative_int, default=[10, 20, 40, 80],
                        help="pillars per open-floor world")
    parser.add_argument("--rounds", type=positive_int, default=8)
    parser.add_argument("--steps", type=positive_int, default=200, help="env steps per episode at most")
    parser.add_argument("--bare-steps", type=positive_int, default=2400, help="bare calls per measurement")
    parser.add_argument("--seed", type=non_negative_int, default=0)
    parser.add_argument("--json", type=output_file, metavar="FILE")
    args = parser.parse_args(argv)
    worlds: list[str | Scenario] = [*args.scenarios, *(pillar_grid(n) for n in args.grids)]
    t0, rows = time.perf_counter(), []
    for world in worlds:
        rows.append(measure(world, args.rounds, args.steps, args.bare_steps, args.seed))
        print(f"{rows[-1]['world']}: done ({time.perf_counter() - t0:.0f} s)", flush=True)
    print_table(rows)
    result = rows_result(args, rows)
    if args.json:
        write_json(args.json, json.dumps(result, indent=1))
    return result


if __name__ == "__main__":
    run_cli(main)
