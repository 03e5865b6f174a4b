"""Solve times of the safety filter (trolley_env/safety/) and its small solvers (trolley_env/safety/qp.py).

For each CBF mode, runs :func:`trolley_env.safety.certify` on two workloads and prints the median and
99th-percentile time per stage (ms), as the report measures them, plus how often each stage acted:

* ``tracking``: states near the formation (``|L - L_ref|`` ~ 1 cm, ``|phi|`` <= 40 deg) and nominal commands
  close to a steady drive, as the MPC hands them over in closed loop;
* ``random``: any steering angle up to 55 deg, ``|L - L_ref|`` ~ 5 cm, uniform commands (some out of bounds).

Then the solvers alone: the hand-written projections against OSQP on the same 2- and 4-variable CBF-QPs.

    python benchmarks/bench_safety.py [--samples 5000] [--seed 0] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Callable

import numpy as np
from common import run_cli, run_stamp

from trolley_env import model
from trolley_env.files import output_file, write_json
from trolley_env.safety import SafetyConfig, certify, decentralized_split
from trolley_env.safety.qp import project_onto_polytope
from trolley_env.strict import non_negative_int, positive_int

L_REF = model.reference_distance(5)


def workload(name: str, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """One ``(state, nominal command)`` pair of the named workload."""
    pose = [rng.uniform(-5, 5), rng.uniform(-5, 5), rng.uniform(-np.pi, np.pi)]
    if name == "tracking":
        x = model.state_from_pose(pose, L_REF + rng.normal(0, 0.01), np.radians(rng.uniform(-40, 40, 2)))
        speed, turn = rng.uniform(0.2, 0.6), rng.uniform(-0.5, 0.5)
        u = np.array([speed, turn, speed, turn]) + rng.normal(0, 0.02, 4)
        return x, u
    x = model.state_from_pose(pose, L_REF + rng.normal(0, 0.05), np.radians(rng.uniform(-55, 55, 2)))
    return x, rng.uniform([-0.7, -1.2, -0.7, -1.2], [0.7, 1.2, 0.7, 1.2])


def stats(values: list[float]) -> dict[str, float]:
    arr = np.asarray(values)
    return {"median": float(np.median(arr)), "p99": float(np.percentile(arr, 99))}


def bench_certify(mode: str, name: str, samples: int, seed: int) -> dict[str, object]:
    """Per-stage times of ``certify`` (ms) and activity rates on ``samples`` pairs."""
    cfg = SafetyConfig(mode=mode)
    rng = np.random.default_rng(seed)
    cases = [workload(name, rng) for _ in range(samples)]
    for x, u in cases[:200]:  # warm-up
        certify(x, u, L_REF, cfg)
    clf, cbf, total, wall = [], [], [], []
    clf_active = cbf_active = infeasible = undone = 0
    for x, u in cases:
        start = time.perf_counter()
        _, report = certify(x, u, L_REF, cfg)
        wall.append((time.perf_counter() - start) * 1e3)
        clf.append(report.clf_time_ms)
        cbf.append(report.cbf_time_ms)
        total.append(report.total_time_ms)
        clf_active += report.clf_active
        cbf_active += any(report.cbf_active)
        infeasible += not (report.clf_feasible and report.cbf_feasible)
        undone += report.clf_feasible and not report.clf_satisfied  # the CBF undid the CLF's correction
    return {
        "clf_ms": stats(clf),
        "cbf_ms": stats(cbf),
        "certify_ms": stats(total),
        "wall_ms": stats(wall),
        "clf_active": clf_active / samples,
        "cbf_active": cbf_active / samples,
        "infeasible": infeasible / samples,
        "clf_undone_by_cbf": undone / samples,
    }


def timed(fn: Callable[[], object], repeats: int) -> dict[str, float]:
    """Median / p99 time (ms) of ``repeats`` calls of ``fn``."""
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append((time.perf_counter() - start) * 1e3)
    return stats(times)


def bench_solvers(samples: int, seed: int) -> dict[str, dict[str, float]]:
    """The CBF-QPs of binding cases, solved by hand and by OSQP (setup + solve, as a per-step call pays)."""
    import osqp  # optional: only the benchmark and the tests need it
    import scipy.sparse as sp

    cfg = SafetyConfig()
    rng = np.random.default_rng(seed)
    problems = []
    while len(problems) < samples:
        x = model.state_from_pose(
            [0, 0, 0], L_REF, np.radians(rng.uniform(40, 55, 2) * rng.choice([-1, 1], 2))
        )
        u = rng.uniform([-0.6, -1, -0.6, -1], [0.6, 1, 0.6, 1])
        rows, rhs = model.cbf_rows(x), cfg.gamma * model.barrier(x, cfg.phi_max)
        if np.any(rows @ u > rhs):  # a binding case: the solver has work to do
            problems.append((u, rows, rhs))

    def hand(n: int) -> Callable[[], object]:
        def run() -> None:
            for u, rows, rhs in problems:
                if n == 4:
                    project_onto_polytope(
                        u.tolist(), cfg.r_cbf, rows.tolist(), rhs.tolist(), cfg.lower, cfg.upper
                    )
                else:
                    rows_0, rhs_0 = decentralized_split(rows.tolist(), rhs.tolist(), cfg.shares)[0]
                    project_onto_polytope(
                        u[:2].tolist(), cfg.r_cbf[:2], rows_0, rhs_0, cfg.lower[:2], cfg.upper[:2]
                    )

        return run

    def library(n: int) -> Callable[[], object]:
        def run() -> None:
            for u, rows, rhs in problems:
                a, b, t = (rows, rhs, u) if n == 4 else (rows[:, :2], rhs / 2, u[:2])
                solver = osqp.OSQP(algebra="builtin")
                solver.setup(
                    sp.csc_matrix(2 * np.eye(n)),
                    -2 * t,
                    sp.csc_matrix(np.vstack([a, np.eye(n)])),
                    np.r_[-np.inf, -np.inf, cfg.lower[:n]],
                    np.r_[b, cfg.upper[:n]],
                    verbose=False,
                )
                solver.solve(raise_error=False)

        return run

    out = {}
    for label, fn in (
        ("hand 2-var", hand(2)),
        ("osqp 2-var", library(2)),
        ("hand 4-var", hand(4)),
        ("osqp 4-var", library(4)),
    ):
        per_batch = timed(fn, 3)
        out[label] = {k: v / samples for k, v in per_batch.items()}  # per problem (ms), median over 3 batches
    return out


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=positive_int, default=5000, help="pairs per workload and mode")
    parser.add_argument("--seed", type=non_negative_int, default=0)
    parser.add_argument("--json", type=output_file, metavar="FILE", help="also write the results as JSON")
    args = parser.parse_args(argv)

    results: dict[str, object] = {**run_stamp(), "certify": {}, "solvers": {}}
    print(f"certify(), {args.samples} calls per row; times in ms (median / p99)")
    header = f"{'mode':14s} {'workload':9s} {'CLF':>15s} {'CBF':>15s} {'certify':>15s} {'wall':>15s}  CLF act  CBF act  infeas  undone"
    print(header)
    print("-" * len(header))
    for mode in ("decentralized", "centralized"):
        for name in ("tracking", "random"):
            row = bench_certify(mode, name, args.samples, args.seed)
            results["certify"][f"{mode}/{name}"] = row  # type: ignore[index]
            cells = " ".join(
                f"{row[k]['median']:7.4f}/{row[k]['p99']:7.4f}"
                for k in ("clf_ms", "cbf_ms", "certify_ms", "wall_ms")
            )  # type: ignore[index]
            rates = "  ".join(
                f"{row[k]:6.1%}" for k in ("clf_active", "cbf_active", "infeasible", "clf_undone_by_cbf")
            )
            print(f"{mode:14s} {name:9s} {cells}  {rates}")
    print(
        f"\nCBF-QP solvers on {min(args.samples, 2000)} binding instances, ms per problem (median / p99 of 3 batches)"
    )
    solvers = bench_solvers(min(args.samples, 2000), args.seed)
    results["solvers"] = solvers
    for label, row in solvers.items():
        print(f"  {label:12s} {row['median']:.4f} / {row['p99']:.4f}")
    if args.json:
        write_json(args.json, json.dumps(results, indent=2))


if __name__ == "__main__":
    run_cli(main)
