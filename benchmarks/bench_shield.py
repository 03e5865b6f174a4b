"""The SafetyShield alone, in PyBullet: random actions with and without it, and a stress test of its settings.

* ``random``: uniform random actions on ``right_angle`` (5 trolleys), ``--episodes`` episodes (seeds 0..),
  unshielded, inside the default shield (``configs/shield.yaml``) and inside the paper's decentralized
  filter (gamma 5, equal QP weights).
* ``stress``: random actions biased to drive the queue forward or backward at 90% speed with slowly
  changing yaw rates, on 8-trolley random halls (the case that broke a shielded PPO policy), 30 episodes,
  for the shield settings that ``configs/shield.yaml`` was chosen from.

Each row: terminations, formation breaks, max ``|phi|`` (deg), max ``|L - L_ref|`` (cm), the share of
steps the shield changed the command and the share the CBF stage did, and env steps/s.

    python benchmarks/bench_shield.py [--only random|stress] [--episodes 100] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections import Counter
from typing import Any

import gymnasium as gym
import numpy as np
from common import run_cli, run_stamp
from tqdm import tqdm

import trolley_env  # noqa: F401  (registers the envs)
from trolley_env.evaluation.metrics import BREAKS
from trolley_env.files import output_file, write_json
from trolley_env.safety import SafetyConfig, clf_quadratic
from trolley_env.scenarios import RandomHalls
from trolley_env.strict import positive_int
from trolley_env.wrappers import SafetyShield

PAPER = {"mode": "decentralized", "gamma": 5.0, "r_cbf": [1.0, 1.0, 1.0, 1.0]}
#: name -> shield config (None: no shield; {}: configs/shield.yaml)
RANDOM_CASES: dict[str, dict[str, Any] | None] = {"no shield": None, "shield (default)": {}, "shield (paper)": PAPER}
STRESS_CASES: dict[str, dict[str, Any] | None] = {
    "no shield": None,
    "paper: decentralized, gamma 5, r_cbf 1": PAPER,
    "decentralized, gamma 5, r_cbf 10": {"mode": "decentralized", "gamma": 5.0},
    "centralized, gamma 5, r_cbf 10": {"gamma": 5.0},
    "default: centralized, gamma 3, r_cbf 10": {},
}


def clf_holds(state: np.ndarray, u: np.ndarray, l_ref: float, cfg: SafetyConfig) -> bool:
    """The DT-CLF condition ``V(e_{k+1}) <= (1 - c) V(e_k)`` for command ``u`` (with the filter's tolerance)."""
    quad = clf_quadratic(state, l_ref, cfg.dt)
    e_now, e_next = quad.k, quad(float(u[0]), float(u[2]))
    tol = cfg.tolerance
    return e_next**2 - (1.0 - cfg.c) * e_now**2 <= tol * (2.0 * abs(e_now) + tol)


def roundtrip(u_safe: np.ndarray, scale: np.ndarray) -> np.ndarray:
    """What the env applied before ``Command``: the certified command as a float32 normalised action."""
    return np.clip((u_safe / scale).astype(np.float32), -1.0, 1.0).astype(float) * scale


def run_case(name: str, scenario: Any, shield: dict[str, Any] | None, episodes: int, biased: bool) -> dict[str, Any]:
    env = gym.make("TrolleyQueue-v0", scenario=scenario)
    if shield is not None:
        env = SafetyShield(env, config=shield)
    rng = np.random.default_rng(1)
    ends: Counter[str] = Counter()
    phi_max = l_max = 0.0
    steps = intervened = cbf = checked = exact_fail = rounded_fail = 0
    scale = np.array(env.unwrapped.config.limits.command_scale)
    start = time.perf_counter()
    for seed in tqdm(range(episodes), desc=name, unit="ep", file=sys.stderr, leave=False):
        _, info = env.reset(seed=seed)
        sign, yaw = rng.choice([-1.0, 1.0]), rng.uniform(-1, 1, 2)
        done = False
        while not done:
            if biased:
                action = np.array([0.9 * sign, yaw[0], 0.9 * sign, yaw[1]]) + rng.normal(0.0, 0.5, 4)
                if rng.random() < 0.05:
                    yaw = rng.uniform(-1, 1, 2)
            else:
                action = rng.uniform(-1, 1, 4)
            state = info["state"]
            _, _, terminated, truncated, info = env.step(action.astype(np.float32))
            steps += 1
            if isinstance(env, SafetyShield) and info["shield"]["clf_satisfied"]:
                cfg, l_ref = env.safety_config, env.unwrapped.reference_distance
                checked += 1
                exact_fail += not clf_holds(state, info["command"], l_ref, cfg)
                rounded_fail += not clf_holds(state, roundtrip(info["shield"]["u_safe"], scale), l_ref, cfg)
            phi_max = max(phi_max, float(np.max(np.abs(info["phi"]))))
            l_max = max(l_max, abs(info["L_error"]))
            if "shield" in info:
                intervened += info["shield"]["intervened"]
                cbf += bool(np.any(info["shield"]["cbf_active"]))
            done = terminated or truncated
        ends[info.get("termination", "time_limit")] += 1
    seconds = time.perf_counter() - start
    env.close()
    return {
        "case": name,
        "episodes": episodes,
        "terminations": dict(ends),
        "breaks": sum(ends[b] for b in BREAKS),
        "phi_max_deg": float(np.degrees(phi_max)),
        "distance_error_max_cm": 100.0 * l_max,
        "intervention_rate": intervened / steps if shield is not None else None,
        "cbf_rate": cbf / steps if shield is not None else None,
        "steps_per_s": steps / seconds,
        # of the certified commands that meet the DT-CLF: the share that the applied command fails (exact
        # path) and that a float32 normalised round trip would have failed
        "clf_fail_applied": exact_fail / checked if checked else None,
        "clf_fail_float32_roundtrip": rounded_fail / checked if checked else None,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    parser.add_argument("--only", choices=("random", "stress"))
    parser.add_argument("--episodes", type=positive_int, default=100, help="episodes of the random-action case")
    parser.add_argument("--stress-episodes", type=positive_int, default=30)
    parser.add_argument("--json", type=output_file, metavar="FILE")
    args = parser.parse_args()
    rows = []
    if args.only in (None, "random"):
        for name, cfg in RANDOM_CASES.items():
            rows.append({"test": "random right_angle", **run_case(name, "right_angle", cfg, args.episodes, False)})
    if args.only in (None, "stress"):
        for name, cfg in STRESS_CASES.items():
            rows.append({"test": "stress 8 trolleys", **run_case(name, RandomHalls(8), cfg, args.stress_episodes, True)})
    print(f"{'test':<19} {'case':<40} {'breaks':>9} {'max phi':>8} {'max dL cm':>9} {'interv.':>7} {'CBF':>5} {'steps/s':>8}")
    for r in rows:
        rate = "-" if r["intervention_rate"] is None else f"{r['intervention_rate']:.0%}"
        cbf = "-" if r["cbf_rate"] is None else f"{r['cbf_rate']:.0%}"
        print(
            f"{r['test']:<19} {r['case']:<40} {r['breaks']:>4}/{r['episodes']:<4} {r['phi_max_deg']:>8.1f} "
            f"{r['distance_error_max_cm']:>9.2f} {rate:>7} {cbf:>5} {r['steps_per_s']:>8.0f}"
        )
        extra = ""
        if r["clf_fail_applied"] is not None:
            extra = (
                f"  DT-CLF fails: applied {r['clf_fail_applied']:.1%},"
                f" float32 round trip {r['clf_fail_float32_roundtrip']:.1%}"
            )
        print(f"{'':<19} {'':<40} {json.dumps(r['terminations'])}{extra}")
    if args.json:
        write_json(args.json, json.dumps({**run_stamp(), "rows": rows}, indent=2) + "\n")


if __name__ == "__main__":
    run_cli(main)
