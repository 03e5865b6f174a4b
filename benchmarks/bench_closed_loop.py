"""Closed-loop metrics and per-module times of the reference policy (PyBullet) on the built-in scenarios.

Runs :class:`baselines.policy.ReferencePolicy` through :func:`baselines.evaluate.evaluate` on every built-in
scenario and its mirror with 3, 5 and 8 trolleys, the ablations (no CBF, no DT-CLF, neither, the
centralized CBF, the robust CBF) with 5 trolleys, and a stress case: the U-turns planned at 55 deg steering (the built-in
planner setting is 40 deg), with and without the CBF. Then it prints one row per case: success, termination,
mean / max distance error (cm), max ``|phi|`` per robot (deg), median / p99 time of the MPC, the DT-CLF, the CBF
and the whole control step (ms).

    python benchmarks/bench_closed_loop.py [--only u_turn] [--seed 0] [--episodes 1] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
from dataclasses import dataclass, replace
from typing import Any

from common import run_cli, run_stamp

from baselines.evaluate import evaluate, summarize
from baselines.policy import ControllerConfig, load_controller_config
from trolley_env.config import EnvConfig, load_config
from trolley_env.files import output_file, write_json
from trolley_env.planning import PlanningError
from trolley_env.scenarios import builtin_names
from trolley_env.strict import non_negative_int, positive_int

#: Ablation name -> ControllerConfig.with_modules arguments.
ABLATIONS: dict[str, dict[str, bool]] = {
    "no-cbf": {"cbf": False},
    "no-clf": {"clf": False},
    "mpc-only": {"clf": False, "cbf": False},
    "centralized-cbf": {"centralized": True},
    "robust-cbf": {"robust": True},
}


#: Planning steering angle (deg) of the stress cases: a U-turn planned this tight needs the CBF.
TIGHT_STEER_DEG = 55.0


@dataclass(frozen=True)
class Case:
    """One benchmark row: a scenario, a trolley count, a module setting, optionally a planner steering angle."""

    scenario: str
    trolleys: int
    ablation: str = ""
    steer_deg: float | None = None  #: planner.steer_deg override (deg); None keeps the env config's

    @property
    def label(self) -> str:
        tight = f" steer={self.steer_deg:g}" if self.steer_deg is not None else ""
        return f"{self.scenario} n={self.trolleys}{tight}" + (f" {self.ablation}" if self.ablation else "")


def all_cases() -> list[Case]:
    """Every scenario and mirror with 3/5/8 trolleys, the ablations with 5 trolleys, and the tight U-turns."""
    names = [name for base in builtin_names() for name in (base, f"{base}_mirror")]
    cases = [Case(name, n) for n in (5, 3, 8) for name in names]
    cases += [Case(name, 5, ablation) for ablation in ABLATIONS for name in names]
    for name in ("u_turn", "u_turn_mirror"):
        cases += [Case(name, 5, ablation, TIGHT_STEER_DEG) for ablation in ("", "no-cbf")]
    return cases


def run_case(
    case: Case, controller: ControllerConfig, env_config: EnvConfig, seed: int, episodes: int
) -> dict[str, Any] | None:
    """The evaluation summary of one case, with its label; None (and a message) when it cannot be planned."""
    config = controller.with_modules(**ABLATIONS.get(case.ablation, {}))
    if case.steer_deg is not None:
        env_config = replace(env_config, planner=replace(env_config.planner, steer_deg=case.steer_deg))
    try:
        logs = evaluate(case.scenario, config, env_config, case.trolleys, seed, episodes, progress=False)
    except PlanningError as err:
        print(f"{case.label:<40} unplannable: {err}", flush=True)
        return None
    return {"case": case.label, "ablation": case.ablation or "full", **summarize(logs)}


def _ms(stats: dict[str, float] | None) -> str:
    return "      -     " if stats is None else f"{stats['median']:5.2f}/{stats['p99']:5.2f}"


def format_table(rows: list[dict[str, Any]]) -> str:
    """The rows as a fixed-width text table."""
    head = (
        f"{'case':<40}{'ok':>4} {'termination':<15}{'steps':>6}{'mean cm':>8}{'max cm':>8}{'phi0':>6}{'phi1':>6}"
        f"  {'mpc med/p99':<12}{'clf med/p99':<12}{'cbf med/p99':<12}{'step med/p99':<12}{'fb':>3}"
    )
    lines = [head, "-" * len(head)]
    for r in rows:
        t, d, phi = r["timing_ms"], r["distance_error_cm"], r["phi_max_deg"]
        fallbacks = r["fallbacks"]["mpc_fallback"] + r["fallbacks"]["stop_fallback"]
        lines.append(
            f"{r['case']:<40}{'yes' if r['success'] else 'NO':>4} {r['termination']:<15}{r['steps']:>6}"
            f"{d['mean']:>8.3f}{d['max']:>8.3f}{phi[0]:>6.1f}{phi[1]:>6.1f}"
            f"  {_ms(t['mpc'])} {_ms(t['clf'])} {_ms(t['cbf'])} {_ms(t['step'])}{fallbacks:>3}"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    parser.add_argument("--only", help="run only the cases whose label contains this text")
    parser.add_argument("--seed", type=non_negative_int, default=0, help="reset seed of each case's first episode")
    parser.add_argument("--episodes", type=positive_int, default=1, help="episodes per case")
    parser.add_argument("--controller", metavar="FILE", help="controller YAML (default: configs/controller.yaml)")
    parser.add_argument("--env-config", metavar="FILE", help="environment YAML (default: the env defaults)")
    parser.add_argument("--json", type=output_file, metavar="FILE",
                        help="also write the rows, machine and date as JSON")
    args = parser.parse_args(argv)
    controller, env_config = load_controller_config(args.controller), load_config(args.env_config)
    cases = [c for c in all_cases() if args.only is None or args.only in c.label]
    if not cases:
        parser.error(f"argument --only: no case's label contains {args.only!r}")
    rows, skipped = [], []
    for case in cases:
        row = run_case(case, controller, env_config, args.seed, args.episodes)
        if row is None:
            skipped.append(case.label)
            continue
        rows.append(row)
        print(format_table(rows[-1:]).splitlines()[-1] if len(rows) > 1 else format_table(rows), flush=True)
    print()
    print(format_table(rows))
    if skipped:
        print(f"unplannable (no row): {', '.join(skipped)}")
    if args.json:  # the rows with the machine and the date they were measured on
        write_json(args.json, json.dumps({**run_stamp(), "rows": rows}, indent=2) + "\n")


if __name__ == "__main__":
    run_cli(main)
