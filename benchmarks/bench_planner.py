"""Planning times of the Hybrid A* planner on the built-in scenarios and on seeded random halls.

Each built-in scenario (and its mirror image) is planned ``--repeats`` times after one warm-up
call; each random hall ``random_hall(np.random.default_rng(seed))`` for seeds ``0 .. --halls - 1``
is planned once, and so is a dense hall of the same seed (10-14 pillars, 4-6 counters), which makes
the search expand nodes rather than finish with one analytic shot. Prints one row per built-in and
one per hall family: success rate, median and max
wall time of ``plan`` (ms, map building included), median node expansions and path length.
Targets (issue 2): median under 50 ms on each built-in, under 1 s on random halls.

    python benchmarks/bench_planner.py [--repeats 20] [--halls 20] [--json FILE]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time

import numpy as np
from common import machine_info, run_cli, run_stamp

from trolley_env.config import EnvConfig
from trolley_env.files import output_file, write_json
from trolley_env.planning import PlanningError, plan_with_stats
from trolley_env.halls import random_hall
from trolley_env.scenarios import Scenario, builtin_names, load_scenario
from trolley_env.strict import positive_int


def run(scenario: Scenario, config: EnvConfig) -> dict[str, object]:
    """One timed planning call."""
    t0 = time.perf_counter()
    try:
        path, stats = plan_with_stats(scenario, config)
    except PlanningError as err:
        return {"ok": False, "ms": (time.perf_counter() - t0) * 1e3, "error": str(err)}
    ms = (time.perf_counter() - t0) * 1e3
    return {"ok": True, "ms": ms, "expansions": stats.expansions, "length_m": path.length}


def summarize(name: str, runs: list[dict[str, object]]) -> dict[str, object]:
    """Statistics over runs of one scenario (or one family of scenarios)."""
    times = [float(r["ms"]) for r in runs]
    good = [r for r in runs if r["ok"]]
    return {
        "scenario": name,
        "runs": len(runs),
        "success_rate": len(good) / len(runs),
        "median_ms": float(np.median(times)),
        "max_ms": float(np.max(times)),
        "median_expansions": float(np.median([r["expansions"] for r in good])) if good else None,
        "median_length_m": float(np.median([r["length_m"] for r in good])) if good else None,
        "errors": sorted({str(r["error"]) for r in runs if not r["ok"]}),
    }


def print_table(rows: list[dict[str, object]]) -> None:
    header = (
        f"{'scenario':<22}{'runs':>6}{'success':>9}{'median ms':>11}{'max ms':>9}{'expansions':>12}{'length m':>10}"
    )
    print(header)
    print("-" * len(header))
    for r in rows:
        exp = "-" if r["median_expansions"] is None else f"{r['median_expansions']:.0f}"
        length = "-" if r["median_length_m"] is None else f"{r['median_length_m']:.2f}"
        print(
            f"{r['scenario']:<22}{r['runs']:>6}{100 * float(r['success_rate']):>8.0f}%"
            f"{r['median_ms']:>11.1f}{r['max_ms']:>9.1f}{exp:>12}{length:>10}"
        )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=positive_int, default=20, help="timed runs per built-in scenario")
    parser.add_argument("--halls", type=positive_int, default=20, help="random halls (seeds 0 .. N-1)")
    parser.add_argument("--json", type=output_file, metavar="FILE", help="also write the results as JSON")
    args = parser.parse_args()
    config = EnvConfig()
    rows = []
    for base in builtin_names():
        for name in (base, f"{base}_mirror"):
            scenario = load_scenario(name)
            run(scenario, config)  # warm-up
            rows.append(summarize(name, [run(scenario, config) for _ in range(args.repeats)]))
    halls = [run(random_hall(np.random.default_rng(seed)), config) for seed in range(args.halls)]
    rows.append(summarize(f"random_hall x{args.halls}", halls))
    dense = [
        run(random_hall(np.random.default_rng(seed), n_pillars=(10, 14), n_counters=(4, 6)), config)
        for seed in range(args.halls)
    ]
    rows.append(summarize(f"dense_hall x{args.halls}", dense))
    machine = machine_info()
    print(f"Hybrid A* planning time ({machine['cpu']}, {machine['cores']} cores, Python {machine['python']})")
    print_table(rows)
    if args.json:
        out = {**run_stamp(), "planner": dataclasses.asdict(config.planner), "results": rows}
        write_json(args.json, json.dumps(out, indent=2))


if __name__ == "__main__":
    run_cli(main)
