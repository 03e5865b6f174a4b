"""Whether a retrained study gives the committed one's runs: per run folder, its policy's weights, its
training-time evaluation history and its held-out evaluations, side by side with the committed run's.

For each run folder of ``NEW`` (a folder of ``agents.train_ppo`` run folders, e.g. from
``benchmarks/run_seed_study.py``) that ``COMMITTED`` also has, a row says:

* ``weights``: whether every tensor of the policy (``model.zip``'s ``policy.pth``) is equal, and the largest
  absolute difference over them (0.0 when equal);
* ``history``: which columns of ``eval_history.csv`` are equal in every row, as written (the strings), and
  which are not;
* ``heldout``: per ``heldout_*.json`` both folders have, whether the evaluation's figures are equal (its
  ``result`` without the ``run`` path, and its ``episodes``: the same sets and seeds), the figures that
  differ, and per evaluation set the headline figures (:data:`HEADLINE`) of both, [new, committed];
* ``training_time``: the new run's ``training_time.txt``, as written.

Where the committed run has no model (its folder keeps the history only) the weights are not compared.
A run of ``NEW`` without a ``model.zip`` has not finished: it is named on stderr and left out.

    python benchmarks/compare_runs.py NEW COMMITTED [--json FILE]
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import sys
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from common import rows_result, run_cli

from agents.archive import check_sb3_archive
from trolley_env.files import output_file, write_json

#: the figures of an evaluation set that :func:`compare_heldout` puts side by side, [new, committed]
HEADLINE = ("success_rate", "breaks", "collisions", "timeouts", "distance_error_cm/mean", "time_to_goal_s")


def policy_tensors(model: Path) -> dict[str, np.ndarray]:
    """The policy's tensors of an SB3 ``model.zip``, by name, as float64 arrays (a damaged or cut-short model
    is a ``ConfigError`` naming it, :func:`agents.archive.check_sb3_archive`)."""
    import torch

    check_sb3_archive(model)
    with zipfile.ZipFile(model) as archive:
        state = torch.load(io.BytesIO(archive.read("policy.pth")), weights_only=True)
    return {name: tensor.double().numpy() for name, tensor in state.items()}


def compare_weights(new: Path, committed: Path) -> dict[str, Any]:
    """``equal`` (every tensor, by name and shape too) and ``max_abs_diff`` of two ``model.zip``."""
    a, b = policy_tensors(new), policy_tensors(committed)
    if a.keys() != b.keys() or any(a[k].shape != b[k].shape for k in a):
        return {"equal": False, "max_abs_diff": None, "note": "the two policies have other tensors"}
    diff = max(float(np.max(np.abs(a[k] - b[k]), initial=0.0)) for k in a)
    return {"equal": diff == 0.0, "max_abs_diff": diff}  # a NaN anywhere makes diff NaN: not equal


def _csv_rows(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as handle:
        return list(csv.DictReader(handle))


def compare_history(new: Path, committed: Path) -> dict[str, Any]:
    """The columns of two ``eval_history.csv`` equal in every row (as strings), and those that are not; rows
    counted (a history of another length differs in every column)."""
    a, b = _csv_rows(new), _csv_rows(committed)
    columns = list(a[0]) if a else []
    same = [c for c in columns if len(a) == len(b) and all(r.get(c) == s.get(c) for r, s in zip(a, b))]
    return {"rows": [len(a), len(b)], "equal": same, "differ": [c for c in columns if c not in same]}


def _differences(a: Any, b: Any, where: str = "") -> list[str]:
    """The paths (``random halls/success_rate``) at which two JSON values differ."""
    if isinstance(a, dict) and isinstance(b, dict):
        return [d for k in sorted(a.keys() | b.keys()) for d in _differences(a.get(k), b.get(k), f"{where}/{k}")]
    return [] if a == b else [where.lstrip("/")]


def _pick(figures: Any, path: str) -> Any:
    """The value at ``path`` (``distance_error_cm/mean``) of a JSON mapping, None where it has none."""
    for key in path.split("/"):
        figures = figures.get(key) if isinstance(figures, dict) else None
    return figures


def compare_heldout(new: Path, committed: Path) -> dict[str, Any]:
    """``equal`` and the figures that ``differ`` of two held-out evaluations (``bench_ppo_seeds.py``'s JSON);
    the run's own path and the model's hash are not figures."""

    def figures(path: Path) -> dict[str, Any]:
        data = json.loads(path.read_text())
        result = {k: v for k, v in data["result"].items() if k != "run"}
        episodes = {k: v for k, v in data["episodes"].items() if k != "model_sha256"}
        return {"result": result, "episodes": episodes}

    a, b = figures(new), figures(committed)
    differ = _differences(a, b)
    sets = [name for name in a["result"] if isinstance(a["result"][name], dict) and name in b["result"]]
    headline = {s: {k: [_pick(a["result"][s], k), _pick(b["result"][s], k)] for k in HEADLINE} for s in sets}
    return {"equal": not differ, "differ": differ, "headline": headline}


def compare_run(new: Path, committed: Path) -> dict[str, Any]:
    """One row: a run folder of the retrained study against the committed one of the same name."""
    row: dict[str, Any] = {"run": new.name, "training_time": (new / "training_time.txt").read_text().strip()}
    has_model = (committed / "model.zip").is_file()
    row["weights"] = compare_weights(new / "model.zip", committed / "model.zip") if has_model else None
    row["history"] = compare_history(new / "eval_history.csv", committed / "eval_history.csv")
    names = sorted({p.name for p in new.glob("heldout_*.json")} & {p.name for p in committed.glob("heldout_*.json")})
    row["heldout"] = {name: compare_heldout(new / name, committed / name) for name in names}
    return row


def compare_study(new: Path, committed: Path) -> list[dict[str, Any]]:
    """A row per finished run folder that both studies have (by name), in name order."""
    for folder in (new, committed):
        if not folder.is_dir():
            raise FileNotFoundError(f"{folder} is not a folder of run folders")
    names = sorted(p.name for p in new.iterdir() if (p / "eval_history.csv").is_file() and (committed / p.name).is_dir())
    if not names:
        raise FileNotFoundError(f"{new} and {committed} have no run folder in common")
    unfinished = [name for name in names if not (new / name / "model.zip").is_file()]
    if unfinished:
        print(f"not finished (no model.zip), left out: {', '.join(unfinished)}", file=sys.stderr)
    return [compare_run(new / name, committed / name) for name in names if name not in unfinished]


def table(rows: list[dict[str, Any]]) -> str:
    """The rows as a plain-text table."""
    lines = [f"{'run':34s} {'weights':>14s} {'history: differ':28s} {'held-out evaluations':24s} training time"]
    for r in rows:
        w = r["weights"]
        weights = "-" if w is None else ("equal" if w["equal"] else f"max {w['max_abs_diff']:.3g}")
        history = ", ".join(r["history"]["differ"]) or "none"
        held = r["heldout"]
        heldout = f"{sum(h['equal'] for h in held.values())} of {len(held)} equal"
        lines.append(f"{r['run']:34s} {weights:>14s} {history:28s} {heldout:24s} {r['training_time']}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("new", type=Path, help="the retrained study (a folder of run folders)")
    parser.add_argument("committed", type=Path, help="the study to compare with")
    parser.add_argument("--json", type=output_file, help="write the rows here")
    args = parser.parse_args(argv)
    rows = compare_study(args.new, args.committed)
    print(table(rows))
    if args.json:
        write_json(args.json, json.dumps(rows_result(args, rows), indent=1, default=str))
    return 0


if __name__ == "__main__":
    run_cli(main)
