"""The reference stack on TrolleyQueueReal-v0 against the emulator, next to the simulation's metrics.

For each scenario and link mode it starts ``python -m trolley_env.real.emulator`` on a free loopback
port, runs :func:`baselines.evaluate.evaluate` on ``TrolleyQueueReal-v0`` (real time: an episode takes
its sim time in wall time) and compares with the same policy on ``TrolleyQueue-v0`` started at the
scenario's exact start (``config.start`` noise off, as the emulator starts there). Conditions:
``clean`` (no noise) and ``faulty`` (``--noise-mm 2 --latency-ms 30 --drop 0.05``).

    python benchmarks/bench_real.py [--scenarios straight right_angle u_turn] [--modes bridge rmw_zenoh]
        [--conditions clean faulty] [--ppo RUN] [--json FILE]

``--ppo RUN`` drives a PPO run folder inside its shield (:mod:`agents.evaluate`) instead of the reference
stack.

Prints one row per run: success, termination, steps, mean / max distance error (cm), max |phi| (deg),
and for clean runs the differences to the simulation (cm, deg).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

from trolley_env.evaluation.episode import EpisodeLog
from trolley_env.evaluation.metrics import distance_phi_stats
from baselines.evaluate import evaluate
from baselines.policy import load_controller_config
from common import emulator_process, run_cli, run_stamp
from trolley_env.config import load_config
from trolley_env.factory import REAL_ID
from trolley_env.evaluation.outputs import sigterm_as_interrupt
from trolley_env.files import output_file, write_json

EmulatorProcess = emulator_process().EmulatorProcess

CONDITIONS = {"clean": [], "faulty": ["--noise-mm", "2", "--latency-ms", "30", "--drop", "0.05"]}
#: the simulation starts exactly at the scenario's start, like the emulator
ENV = {"start": {"position_noise": 0.0, "yaw_noise_deg": 0.0}}


def _row(logs: list[EpisodeLog]) -> dict[str, Any]:
    (log,) = logs
    distance, phi_max = distance_phi_stats(logs)
    return {
        "success": log.success,
        "termination": log.termination,
        "steps": log.steps,
        "distance_error_cm": distance,
        "phi_max_deg": phi_max,
    }


def _episode(policy: Any, scenario: str, env_id: str = "TrolleyQueue-v0", link: Any = None) -> list[EpisodeLog]:
    """One episode of the reference stack (``policy`` None) or of a PPO run inside its shield."""
    if policy is None:
        controller = load_controller_config(None)
        return evaluate(scenario, controller, load_config(ENV), progress=False, env_id=env_id, link=link)
    from agents.evaluate import evaluate as evaluate_ppo

    return evaluate_ppo(policy, [scenario], True, load_config(ENV), 1, progress=False, env_id=env_id, link=link)


def run(scenarios: list[str], modes: list[str], conditions: list[str], ppo: Path | None = None) -> dict[str, Any]:
    """The sim reference and the emulator runs (see the module docstring)."""
    policy = None
    if ppo is not None:
        from agents.evaluate import load_policy

        policy = load_policy(ppo)
    out: dict[str, Any] = {**run_stamp(), "policy": str(ppo or "reference"), "sim": {}, "real": []}
    for scenario in scenarios:
        sim = _row(_episode(policy, scenario))
        out["sim"][scenario] = sim
        for mode in modes:
            for condition in conditions:
                with EmulatorProcess("--scenario", scenario, "--mode", mode, *CONDITIONS[condition]) as emu:
                    t = time.monotonic()
                    logs = _episode(policy, scenario, REAL_ID, {"mode": mode, "endpoint": emu.endpoint})
                    wall = time.monotonic() - t
                    emu.terminate()
                row = {"scenario": scenario, "mode": mode, "condition": condition, "wall_s": round(wall, 1)}
                row.update(_row(logs))
                row["delta_vs_sim"] = {
                    "distance_error_mean_cm": row["distance_error_cm"]["mean"] - sim["distance_error_cm"]["mean"],
                    "distance_error_max_cm": row["distance_error_cm"]["max"] - sim["distance_error_cm"]["max"],
                    "phi_max_deg": [a - b for a, b in zip(row["phi_max_deg"], sim["phi_max_deg"])],
                }
                out["real"].append(row)
                print_row(row, flush=True)
    return out


def print_row(row: dict[str, Any], flush: bool = False) -> None:
    d, e = row["delta_vs_sim"], row["distance_error_cm"]
    print(
        f"{row['scenario']:<12} {row['mode']:<9} {row['condition']:<7} {str(row['success']):<5} {row['termination']:<14} "
        f"{row['steps']:>5} {e['mean']:>6.2f} {e['max']:>6.2f} {max(row['phi_max_deg']):>6.1f} "
        f"{d['distance_error_mean_cm']:>+7.2f} {d['distance_error_max_cm']:>+7.2f} {max(map(abs, d['phi_max_deg'])):>6.2f}",
        flush=flush,
    )


HEADER = (
    f"{'scenario':<12} {'mode':<9} {'cond':<7} {'ok':<5} {'termination':<14} {'steps':>5} {'mean':>6} {'max':>6} "
    f"{'phi':>6} {'d_mean':>7} {'d_max':>7} {'d_phi':>6}\n"
    "(distance error mean / max in cm, max |phi| in deg; d_*: real minus sim, cm and |deg|)"
)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenarios", nargs="+", default=["straight", "right_angle", "u_turn"])
    parser.add_argument("--modes", nargs="+", default=["bridge", "rmw_zenoh"], choices=["bridge", "rmw_zenoh"])
    parser.add_argument("--conditions", nargs="+", default=list(CONDITIONS), choices=list(CONDITIONS))
    parser.add_argument("--ppo", type=Path, metavar="RUN", help="a PPO run folder, driven inside its shield")
    parser.add_argument("--json", type=output_file, metavar="FILE", help="write the results as JSON")
    args = parser.parse_args()
    print(HEADER, flush=True)
    with sigterm_as_interrupt():  # kill PID unwinds as Ctrl-C: the emulator child stopped, not left on its port
        out = run(args.scenarios, args.modes, args.conditions, args.ppo)
    for name, sim in out["sim"].items():
        e = sim["distance_error_cm"]
        print(
            f"sim {name:<12} {str(sim['success']):<5} {sim['termination']:<14} {sim['steps']:>5} "
            f"{e['mean']:>6.2f} {e['max']:>6.2f} {max(sim['phi_max_deg']):>6.1f}"
        )
    if args.json:
        write_json(args.json, json.dumps(out, indent=2) + "\n")


if __name__ == "__main__":
    run_cli(main)
