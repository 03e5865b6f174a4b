"""Solve times of the eq. 7 MPC tracker in closed loop along an arc (kinematic model).

Runs :class:`baselines.mpc.MpcTracker` with each solver setting on the same arc, starting with a
lateral offset, and prints the median and 99th-percentile wall time of one ``solve`` call (ms), the
SQP/IPOPT iterations per solve and the fallback counts.

    python benchmarks/bench_mpc.py [--radius 3] [--angle-deg 180] [--repeats 3] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import replace

import numpy as np
from common import run_cli, run_stamp

from baselines.mpc import MpcConfig, MpcTracker, track_kinematic
from trolley_env import model
from trolley_env.files import output_file, write_json
from trolley_env.planning.path import Path
from trolley_env.strict import finite_float, positive_float, positive_int

#: name -> changes to the default MpcConfig.
SETTINGS: dict[str, dict[str, object]] = {
    "sqpmethod+daqp": {},
    "sqpmethod+daqp (cold)": {"warm_start": False},
    "sqpmethod+qrqp": {"qpsol": "qrqp"},
    "sqpmethod+qrqp (cold)": {"qpsol": "qrqp", "warm_start": False},
    "ipopt": {"solver": "ipopt", "fallback_solver": None},
}


def arc_path(radius: float, angle: float, spacing: float = 0.1) -> Path:
    """A left turn of ``radius`` (m) through ``angle`` (rad) from the origin, heading +x."""
    t = np.linspace(0.0, angle, int(radius * angle / spacing) + 1)
    return Path.from_poses(np.c_[radius * np.sin(t), radius * (1.0 - np.cos(t)), model.wrap_angle(t)])


def bench(name: str, changes: dict[str, object], path: Path, offset: float, repeats: int) -> dict[str, object]:
    """Closed loops with one solver setting; timing statistics over all solves of all repeats."""
    t0 = time.perf_counter()
    tracker = MpcTracker(replace(MpcConfig(), **changes), model.reference_distance(5))
    build_ms = (time.perf_counter() - t0) * 1e3
    start = model.state_from_pose([0.0, offset, 0.0], tracker.l_ref)
    times, iterations, reached = [], [], []
    for _ in range(repeats):
        tracker.reset()
        states, results = track_kinematic(tracker, path, start, max_steps=1000)
        times += [r.solve_time_ms for r in results]
        iterations += [r.iterations for r in results]
        reached.append(bool(np.hypot(*(model.system_pose(states[-1])[:2] - path.poses[-1, :2])) <= 0.3))
    return {
        "setting": name,
        "solves": len(times),
        "median_ms": float(np.median(times)),
        "p99_ms": float(np.percentile(times, 99)),
        "max_ms": float(np.max(times)),
        "mean_iterations": float(np.mean(iterations)),
        "solver_fallbacks": tracker.solver_fallback_count,
        "plan_fallbacks": tracker.fallback_count,
        "goal_reached": all(reached),
        "build_ms": build_ms,
    }


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--radius", type=positive_float, default=3.0, help="arc radius (m)")
    parser.add_argument("--angle-deg", type=positive_float, default=180.0, help="arc angle (deg)")
    parser.add_argument("--offset", type=finite_float, default=0.2, help="initial lateral offset (m)")
    parser.add_argument("--repeats", type=positive_int, default=3, help="closed loops per setting")
    parser.add_argument("--json", type=output_file, metavar="FILE", help="also write the results as JSON")
    args = parser.parse_args(argv)
    path = arc_path(args.radius, np.radians(args.angle_deg))
    rows = [bench(name, changes, path, args.offset, args.repeats) for name, changes in SETTINGS.items()]
    print(f"MPC closed loop: arc r = {args.radius} m, {args.angle_deg} deg, offset {args.offset} m, N = 10")
    print(
        f"{'setting':<24}{'solves':>7}{'median ms':>11}{'p99 ms':>9}{'max ms':>9}{'iters':>7}"
        f"{'solver fb':>10}{'plan fb':>8}{'goal':>6}"
    )
    for r in rows:
        print(
            f"{r['setting']:<24}{r['solves']:>7}{r['median_ms']:>11.3f}{r['p99_ms']:>9.3f}{r['max_ms']:>9.3f}"
            f"{r['mean_iterations']:>7.2f}{r['solver_fallbacks']:>10}{r['plan_fallbacks']:>8}"
            f"{'yes' if r['goal_reached'] else 'no':>6}"
        )
    if args.json:
        settings = vars(args) | {"json": str(args.json)}
        write_json(args.json, json.dumps({**run_stamp(), "path": settings, "results": rows}, indent=2))


if __name__ == "__main__":
    run_cli(main)
