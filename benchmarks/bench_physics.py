"""Benchmark the PyBullet backend: control steps/s, physics steps/s, and the raw PyBullet rate.

For each scenario and trolley count it times ``PyBulletBackend.step`` (6-second episodes of a gentle
turn, fast-path resets between them, not timed), then the same world stepped by
``stepSimulation`` alone with no Python force computation, so the backend's overhead shows as a
ratio. It also times the fast-path ``reset`` and reports the process's RSS.

Usage::

    python benchmarks/bench_physics.py [--trolleys 3 5 8] [--scenarios open straight u_turn]
                                       [--steps 2000] [--repeats 3] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import asdict, dataclass

import numpy as np
import pybullet
from common import machine_info, rss_mb, run_cli, run_stamp

from trolley_env import model
from trolley_env.backends.pybullet_sim import PyBulletBackend
from trolley_env.config import EnvConfig
from trolley_env.files import output_file, write_json
from trolley_env.scenarios import Scenario, load_scenario
from trolley_env.strict import positive_int

EPISODE_STEPS = 60  # 6 s at 10 Hz: the system stays inside every built-in map
COMMAND = np.array([0.3, 0.02, 0.3, 0.02])  # m/s, rad/s: a gentle left turn


@dataclass
class Row:
    """One benchmark result (rates are best of the repeats)."""

    scenario: str
    trolleys: int
    control_steps_per_s: float
    physics_steps_per_step: int
    physics_steps_per_s: float
    raw_physics_steps_per_s: float
    overhead_ratio: float
    step_ms: float
    reset_us: float
    collisions: int


def scenario_for(name: str, trolleys: int) -> Scenario:
    if name == "open":
        return Scenario("open", trolleys, (0.0, 0.0, 0.0), (10.0, 0.0, 0.0))
    return load_scenario(name).with_trolleys(trolleys)


def bench_one(config: EnvConfig, scenario: Scenario, steps: int, repeats: int) -> Row:
    """Time the backend and the bare PyBullet world for one scenario."""
    backend = PyBulletBackend(config)
    start = model.state_from_pose(scenario.start, model.reference_distance(scenario.trolleys))
    substeps = config.substeps
    try:
        best_step, collisions = float("inf"), 0
        for _ in range(repeats):
            elapsed, done = 0.0, 0
            while done < steps:
                backend.reset(scenario, start)
                n = min(EPISODE_STEPS, steps - done)
                t0 = time.perf_counter()
                for _ in range(n):
                    collisions += backend.step(COMMAND).collision
                elapsed += time.perf_counter() - t0
                done += n
            best_step = min(best_step, elapsed / steps)
        t0 = time.perf_counter()
        for _ in range(steps):
            backend.reset(scenario, start)
        reset_s = (time.perf_counter() - t0) / steps
        # The same world with no forces and no Python per physics step.
        client = backend.client
        best_raw = float("inf")
        for _ in range(repeats):
            backend.reset(scenario, start)
            t0 = time.perf_counter()
            for _ in range(steps * substeps):
                client.stepSimulation()
            best_raw = min(best_raw, (time.perf_counter() - t0) / (steps * substeps))
    finally:
        backend.close()
    physics_rate = substeps / best_step
    return Row(
        scenario=scenario.name,
        trolleys=scenario.trolleys,
        control_steps_per_s=1.0 / best_step,
        physics_steps_per_step=substeps,
        physics_steps_per_s=physics_rate,
        raw_physics_steps_per_s=1.0 / best_raw,
        overhead_ratio=(1.0 / best_raw) / physics_rate,
        step_ms=best_step * 1e3,
        reset_us=reset_s * 1e6,
        collisions=collisions,
    )


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--trolleys", type=positive_int, nargs="+", default=[3, 5, 8])
    parser.add_argument("--scenarios", nargs="+", default=["open", "straight", "u_turn"])
    parser.add_argument("--steps", type=positive_int, default=2000, help="control steps per timing run")
    parser.add_argument("--repeats", type=positive_int, default=3, help="timing runs; the best counts")
    parser.add_argument("--json", type=output_file, metavar="FILE", help="also write the results as JSON")
    args = parser.parse_args(argv)

    config = EnvConfig()
    rows = [
        bench_one(config, scenario_for(s, n), args.steps, args.repeats) for s in args.scenarios for n in args.trolleys
    ]
    machine = machine_info()
    physics = {
        "pybullet_api": pybullet.getAPIVersion(),
        "physics_hz": config.physics.rate_hz,
        "control_hz": config.control_hz,
        "solver_iterations": config.physics.solver_iterations,
    }
    header = (
        f"{'scenario':<12}{'N':>3}{'control/s':>11}{'phys/step':>10}{'phys/s':>9}"
        f"{'raw phys/s':>12}{'raw/phys':>10}{'step ms':>9}{'reset us':>10}{'coll':>6}"
    )
    print(
        f"PyBullet backend, {physics['physics_hz']} Hz physics, {physics['control_hz']} Hz control, "
        f"{machine['cores']} CPUs, {machine['platform']}"
    )
    print(header)
    print("-" * len(header))
    for r in rows:
        print(
            f"{r.scenario:<12}{r.trolleys:>3}{r.control_steps_per_s:>11.0f}{r.physics_steps_per_step:>10d}"
            f"{r.physics_steps_per_s:>9.0f}{r.raw_physics_steps_per_s:>12.0f}{r.overhead_ratio:>10.2f}"
            f"{r.step_ms:>9.3f}{r.reset_us:>10.0f}{r.collisions:>6d}"
        )
    rss = rss_mb()
    print(f"RSS: {rss:.0f} MB")
    result = {**run_stamp(), "physics": physics, "rss_mb": rss, "rows": [asdict(r) for r in rows]}
    if args.json:
        write_json(args.json, json.dumps(result, indent=2))
    return result


if __name__ == "__main__":
    run_cli(main)
