"""How far results move when another processor picks other kernels: a sweep's rows under several settings.

torch, numpy (OpenBLAS) and MKL choose their kernels by CPU at run time, so the same closed-loop episode on
another machine computes its last bits differently, and a closed loop amplifies them. These environment
variables make this machine pick the kernels another CPU would:

* ``ATEN_CPU_CAPABILITY=default`` (or ``avx2``): torch's kernels (the PPO policy's MLP);
* ``OPENBLAS_CORETYPE=Prescott``: numpy's BLAS (matrix products, solves);
* ``MKL_ENABLE_INSTRUCTIONS=SSE4_2``: MKL's, where a library uses it;
* ``NPY_DISABLE_CPU_FEATURES=X86_V3``: numpy's own SIMD loops as on an x86-64 CPU without AVX2 (its float64
  ``tanh`` and float32 transcendentals, among others, round differently). An AVX-512 CPU's loops (numpy's
  float64 ``sin``, ``cos``, ``exp``, ...) cannot be had on a machine without AVX-512;
* ``GLIBC_TUNABLES=glibc.cpu.hwcaps=-AVX2,-FMA,-FMA4,-AVX``: glibc's libm as on a CPU without AVX2 and FMA;
* ``ci_second_run``: all of these at once, as ``.ci/run``'s second run of the suite sets them.

Each setting runs the first ``--seeds`` seeds of every cell of a sweep file in its own process (a plain loop of
:func:`trolley_env.evaluation.sweep.grid.episode_row`, no Ray); rows are compared with the ``native`` setting's and, with
``--committed CSV``, with committed rows (e.g. ones produced on another processor). Per setting: how many rows
changed termination, success or step count (exact things), and per metric the largest relative difference.

    python benchmarks/bench_reproducibility.py [--config FILE] [--seeds N] [--committed CSV] [--json FILE]
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import math
import os
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

from common import run_cli, run_stamp

from trolley_env.evaluation.metrics import METRICS
from trolley_env.evaluation.sweep.grid import CELL, load_sweep_config, episode_row
from trolley_env.files import output_file, write_json
from trolley_env.strict import positive_int

ROOT = Path(__file__).resolve().parents[1]
_ATEN_DEFAULT = {"ATEN_CPU_CAPABILITY": "default"}
_BLAS_PRESCOTT = {"OPENBLAS_CORETYPE": "Prescott", "MKL_ENABLE_INSTRUCTIONS": "SSE4_2"}
_NUMPY_BASELINE = {"NPY_DISABLE_CPU_FEATURES": "X86_V3"}
#: glibc's libm (``exp``, ``sin``, ... called by numpy's scalar paths, CasADi and PyBullet) as on a CPU without
#: AVX2 and FMA: its other code paths round differently
_LIBM_BASELINE = {"GLIBC_TUNABLES": "glibc.cpu.hwcaps=-AVX2,-FMA,-FMA4,-AVX"}
SETTINGS: dict[str, dict[str, str]] = {
    "native": {},
    "aten_default": _ATEN_DEFAULT,
    "aten_avx2": {"ATEN_CPU_CAPABILITY": "avx2"},
    "blas_prescott": _BLAS_PRESCOTT,
    "all_other": {**_ATEN_DEFAULT, **_BLAS_PRESCOTT},
    "numpy_baseline": _NUMPY_BASELINE,
    "libm_baseline": _LIBM_BASELINE,
    "ci_second_run": {**_ATEN_DEFAULT, **_BLAS_PRESCOTT, **_NUMPY_BASELINE, **_LIBM_BASELINE},
}
EXACT = ("termination", "success", "steps")
#: every variable a setting sets: cleared from the inherited environment, so each setting runs with its own alone
KERNEL_VARIABLES = tuple(sorted({name for setting in SETTINGS.values() for name in setting}))


def _worker(config_path: str, seeds: int, out: str) -> None:
    """Run the episodes in this process and write their rows (JSON list) to ``out``."""
    config = dataclasses.replace(load_sweep_config(config_path), episodes=seeds)
    rows = []
    for cell in config.cells():
        row = episode_row(config.policy(cell["policy"]), cell["scenario"], config.condition(cell["condition"]),
                          cell["seed"])
        rows.append({**cell, **{k: row[k] for k in METRICS}})
    Path(out).write_text(json.dumps(rows))


def _run_setting(name: str, config_path: str, seeds: int) -> list[dict[str, Any]]:
    env = {k: v for k, v in os.environ.items() if k not in KERNEL_VARIABLES}
    env.update(SETTINGS[name])
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "rows.json"
        cmd = [sys.executable, __file__, "--worker", str(out), "--config", config_path, "--seeds", str(seeds)]
        subprocess.run(cmd, env=env, check=True, cwd=ROOT)
        return json.loads(out.read_text())


def _key(row: dict[str, Any]) -> tuple[str, ...]:
    return tuple(str(row[k]) for k in CELL)


def _number(value: Any) -> float | None:
    try:
        number = float(value)
    except (TypeError, ValueError):
        return None
    return number if math.isfinite(number) else None


def compare(rows: list[dict[str, Any]], reference: dict[tuple[str, ...], dict[str, Any]]) -> dict[str, Any]:
    """Per policy: rows compared, exact mismatches (row counts), and the largest relative difference of
    each float metric over the rows whose outcome (termination, success, steps) is the same."""
    out: dict[str, Any] = {}
    for row in rows:
        old = reference.get(_key(row))
        if old is None:
            continue
        res = out.setdefault(row["policy"], {"rows": 0, "changed": dict.fromkeys(EXACT, 0), "same_outcome": 0,
                                             "max_rel_diff": {}})
        res["rows"] += 1
        exact = {k: str(row[k]) != str(old[k]) for k in EXACT}
        for k, differs in exact.items():
            res["changed"][k] += int(differs)
        if any(exact.values()):
            continue  # a different outcome: its floats are another episode's
        res["same_outcome"] += 1
        for k in METRICS:
            a, b = _number(row.get(k)), _number(old.get(k))  # older rows may lack a column
            if k in EXACT or a is None or b is None:
                continue
            rel = abs(a - b) / max(abs(a), abs(b), 1e-12)
            res["max_rel_diff"][k] = max(res["max_rel_diff"].get(k, 0.0), rel)
    return out


def _table(results: dict[str, dict[str, Any]]) -> str:
    lines = ["| setting | against | policy | rows | termination / success / steps changed | largest rel. diff (metric) |",
             "|---|---|---|---|---|---|"]
    for name, res in results.items():
        for policy, r in res["policies"].items():
            worst = max(r["max_rel_diff"].items(), key=lambda kv: kv[1], default=("-", 0.0))
            c = r["changed"]
            lines.append(f"| {name} | {res['against']} | {policy} | {r['rows']} | {c['termination']} / "
                         f"{c['success']} / {c['steps']} | {worst[1]:.2e} ({worst[0]}) |")
    return "\n".join(lines)


def _read_csv(path: str, conditions: list[str] | None) -> list[dict[str, Any]]:
    with open(path, newline="") as f:
        return [r for r in csv.DictReader(f) if r.get("status", "ok") == "ok"
                and (conditions is None or r["condition"] in conditions)]


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", default=str(ROOT / "configs" / "sweeps" / "robustness.yaml"))
    parser.add_argument("--seeds", type=positive_int, default=10, help="seeds per cell, from the file's seed_start")
    parser.add_argument("--settings", nargs="+", default=list(SETTINGS), choices=list(SETTINGS))
    parser.add_argument("--committed", help="episodes.csv of committed rows to compare with too")
    parser.add_argument("--committed-label", default="committed", help="what produced them (e.g. a CPU)")
    parser.add_argument("--committed-conditions", nargs="+", help="compare only these conditions' rows with them")
    parser.add_argument("--rows", help="compare this episodes.csv with --committed instead of running episodes")
    parser.add_argument("--json", type=output_file, help="write the results as JSON")
    parser.add_argument("--worker", help=argparse.SUPPRESS)
    return parser


def main() -> None:
    args = _parser().parse_args()
    if args.worker:
        _worker(args.config, args.seeds, args.worker)
        return
    results: dict[str, dict[str, Any]] = {}
    if args.rows:
        rows = {"this machine": _read_csv(args.rows, args.committed_conditions)}
    else:
        rows = {}
        for name in ["native", *[s for s in args.settings if s != "native"]]:
            rows[name] = _run_setting(name, args.config, args.seeds)
            if args.json:  # the raw rows first: a failed comparison loses no episodes
                write_json(args.json.with_suffix(".rows.json"), json.dumps(rows))
        native = {_key(r): r for r in rows["native"]}
        for name in list(rows)[1:]:
            results[name] = {"against": "native", "policies": compare(rows[name], native)}
    if args.committed:
        committed = {_key(r): r for r in _read_csv(args.committed, None)}
        keep = set(args.committed_conditions or [r["condition"] for r in next(iter(rows.values()))])
        for name, own in rows.items():
            mine = [r for r in own if r["condition"] in keep]
            results[f"{name} vs {args.committed_label}"] = {"against": args.committed_label,
                                                             "policies": compare(mine, committed)}
    print(_table(results))
    if args.json:
        report = {**run_stamp(), "config": args.config, "seeds": args.seeds, "results": results}
        write_json(args.json, json.dumps(report, indent=2) + "\n")


if __name__ == "__main__":
    run_cli(main)
