"""Why the direct-action randomized PPO run timed out at nominal physics: its 145 time-outs replayed step by step.

The robustness sweep committed at 83ec3e0 (2026-12-18) ran the randomized PPO run shipped then (direct action,
robust CBF in its shield) on 1000 random halls at nominal physics; 145 ended at the time limit. The sweep keeps
one row per episode, not the steps, so this script replays each of those episodes in that revision's own source
tree (extracted with ``git archive`` as ``common.revision_tree`` does, in a worker process that imports only
from it; the run's model ships in that tree) and summarises the last 100 control steps of each:

* ``progress_m``: how far the queue advanced along its path (m);
* ``policy_speed``: the mean of the policy's own speed commands, ``|v0|, |v1|`` over ``v_max`` (normalised);
* ``applied_speed_mps``: the same of the certified command the robots got (m/s);
* ``phi_end_deg``: the larger steering angle, mean over the window (deg);
* ``cbf_share``: the share of the window's steps on which the CBF constraint was active.

A replay that does not end at the sweep row's step is reported (``same_steps``): it would not be the episode.

    python benchmarks/bench_old_timeouts.py [--rev 83ec3e0] [--limit N] [--json FILE]
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np

from common import (
    check_coordinator_args,
    git,
    machine_info,
    revision_tree,
    run_cli,
    run_stamp,
    tree_check,
    write_coordinator_json,
)

POLICY, CONDITION = "ppo_shielded_randomized", "nominal"
SWEEP_CSV = "benchmarks/results/sweep_robustness/episodes.csv"
WINDOW = 100  #: control steps at the end of each episode that are summarised


def timeouts(rev: str) -> list[dict[str, str]]:
    """The sweep rows of ``rev`` that are this policy's time-outs at nominal physics."""
    rows = csv.DictReader(io.StringIO(git("show", f"{rev}:{SWEEP_CSV}")))
    return [r for r in rows if r["policy"] == POLICY and r["condition"] == CONDITION and r["termination"] == "time_limit"]


def replay(root: str, seeds: list[int]) -> list[dict[str, Any]]:
    """In the worker (imports from ``root`` only): each seed's episode as the sweep drove it, summarised."""
    tree_check(root)
    from agents.policy import load
    from trolley_env.config import load_config
    from trolley_env.evaluation.runner import make_eval_env

    policy = load(str(Path(root) / "agents/pretrained/ppo_shielded_randomized"), shield=True, cbf="robust")
    env = make_eval_env(policy, ["random"], load_config(None))
    out = []
    for k, seed in enumerate(seeds):
        obs, info = env.reset(seed=seed)
        policy.reset(info, env)
        steps, ended, window = 0, False, []
        while not ended:
            action = policy.act(obs, info)
            obs, _, terminated, truncated, info = env.step(action)
            ended, steps = terminated or truncated, steps + 1
            shield = info["shield"]
            window.append((float(info["progress"]), float(np.abs(action[[0, 2]]).mean()),
                           float(np.abs(np.asarray(shield["u_safe"])[[0, 2]]).mean()),
                           float(np.degrees(np.abs(np.asarray(info["phi"]))).max()), bool(np.any(shield["cbf_active"]))))
            window = window[-WINDOW:]
        last = np.array(window)
        out.append({"seed": seed, "steps": steps, "termination": info.get("termination", "time_limit"),
                    "progress_m": last[-1, 0] - last[0, 0], "policy_speed": last[:, 1].mean(),
                    "applied_speed_mps": last[:, 2].mean(), "phi_end_deg": last[:, 3].mean(),
                    "cbf_share": last[:, 4].mean()})
        print(f"{k + 1}/{len(seeds)} seed {seed}", file=sys.stderr, flush=True)
    env.close()
    return out


def summary(episodes: list[dict[str, Any]]) -> dict[str, Any]:
    """Counts over the replayed time-outs (what the docs cite)."""
    def count(test: Any) -> int:
        return int(sum(bool(test(e)) for e in episodes))

    return {
        "episodes": len(episodes),
        "same_steps": count(lambda e: e["steps"] == e["sweep_steps"] and e["termination"] == "time_limit"),
        "standing_still": count(lambda e: abs(e["progress_m"]) < 0.01),
        "policy_speed_median": float(np.median([e["policy_speed"] for e in episodes])),
        "applied_speed_mps_median": float(np.median([e["applied_speed_mps"] for e in episodes])),
        "phi_end_deg_quartiles": [float(q) for q in np.percentile([e["phi_end_deg"] for e in episodes], [25, 50, 75])],
        "at_the_boundary": count(lambda e: e["phi_end_deg"] >= 48.0),
        "cbf_active_most_steps": count(lambda e: e["cbf_share"] > 0.5),
        "phi_max_ever_48": count(lambda e: e["sweep_phi_max_deg"] >= 48.0),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--rev", default="83ec3e0", help="the revision whose sweep and run are replayed")
    parser.add_argument("--limit", type=int, default=None, help="only the first N time-outs")
    parser.add_argument("--json", type=Path, help="write the episodes and the summary here")
    parser.add_argument("--worker", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.worker:  # seeds on stdin, results on stdout
        json.dump(replay(args.worker, json.load(sys.stdin)), sys.stdout)
        return 0
    check_coordinator_args(parser, args, ("limit",) if args.limit is not None else ())
    rows = timeouts(args.rev)[: args.limit]
    root, tree = revision_tree(args.rev)
    env = {**os.environ, "PYTHONPATH": str(root)}
    proc = subprocess.run([sys.executable, str(Path(__file__).resolve()), "--worker", str(root)], cwd=root, env=env,
                          input=json.dumps([int(r["seed"]) for r in rows]), stdout=subprocess.PIPE, text=True)
    if proc.returncode:  # its traceback went to stderr, as its progress did
        raise SystemExit(f"the worker in {root} failed (exit code {proc.returncode})")
    episodes = [{**e, "sweep_steps": int(r["steps"]), "sweep_phi_max_deg": float(r["phi_max_deg"])}
                for e, r in zip(json.loads(proc.stdout), rows, strict=True)]
    result = {"machine": machine_info(), **run_stamp(), "tree": tree, "window_steps": WINDOW,
              "summary": summary(episodes), "episodes": episodes}
    for key, value in result["summary"].items():
        print(f"| {key} | {value} |")
    if args.json:
        write_coordinator_json(args.json, result)  # checked by check_coordinator_args
    return 0


if __name__ == "__main__":
    run_cli(main)
