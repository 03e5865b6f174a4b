"""One env's memory: a fresh process that makes one ``TrolleyQueue-v0`` and steps it, its resident set size.

The target is < 300 MB per env. ``bench_env.py``'s RSS column is a worker holding seven envs and their shields;
this is one env alone (and, as a second row, inside the shield), each in its own fresh process: the RSS after
the imports, after ``gym.make`` and after ``--steps`` steps on random halls (a new hall, planned, every reset).

    python benchmarks/bench_memory.py [--steps N] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from typing import Any

from common import revision_tree, rss_mb, run_cli, run_stamp

from trolley_env.files import output_file, write_json
from trolley_env.strict import positive_int

TARGET_MB = 300.0


def _child(steps: int, shield: bool) -> dict[str, Any]:
    """The measurements of the module docstring, in this process."""
    import gymnasium as gym
    import numpy as np

    import trolley_env  # noqa: F401  (registers the envs)
    from trolley_env.wrappers import SafetyShield

    imported = rss_mb()
    env = gym.make("TrolleyQueue-v0", scenario="random")
    if shield:
        env = SafetyShield(env)
    made = rss_mb()
    rng = np.random.default_rng(0)
    env.reset(seed=0)
    episodes = 1
    for _ in range(steps):
        action = rng.uniform(-0.2, 0.6, 4).astype(np.float32)
        _, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            env.reset()
            episodes += 1
    stepped = rss_mb()
    env.close()
    return {"shield": shield, "steps": steps, "episodes": episodes, "imported_mb": imported, "made_mb": made,
            "stepped_mb": stepped, "target_mb": TARGET_MB, "met": stepped < TARGET_MB}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--steps", type=positive_int, default=500, help="env steps on random halls (default 500)")
    parser.add_argument("--json", type=output_file, help="write the rows here")
    parser.add_argument("--child", choices=("env", "shield"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        print(json.dumps(_child(args.steps, args.child == "shield")))
        return
    rows = []
    for kind in ("env", "shield"):
        done = subprocess.run([sys.executable, __file__, "--child", kind, "--steps", str(args.steps)],
                              capture_output=True, text=True, check=True)
        rows.append(json.loads(done.stdout.strip().splitlines()[-1]))
    print("| stack | after imports (MB) | after make | after steps | < 300 MB |\n|---|---|---|---|---|")
    for r in rows:
        name = "SafetyShield(env)" if r["shield"] else "env"
        print(f"| {name} | {r['imported_mb']:.0f} | {r['made_mb']:.0f} | {r['stepped_mb']:.0f} "
              f"| {'yes' if r['met'] else 'no'} |")
    if args.json:
        result = {**run_stamp(), "tree": revision_tree("WORKTREE")[1], "rows": rows}
        write_json(args.json, json.dumps(result, indent=2) + "\n")


if __name__ == "__main__":
    run_cli(main)
