"""Per-cell statistics of a sweep's rows: rates with Wilson intervals, errors, max |phi|, time to goal.

Rows are the CSV rows of a sweep (:mod:`trolley_env.evaluation.sweep.rows` (strings as read back, or native values). Failed episodes
(``status: failed``) are counted per cell but enter no rate: they are not outcomes of the controller.
"""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Sequence
from typing import Any

import numpy as np

from trolley_env.evaluation.metrics import BREAKS
from trolley_env.evaluation.stats import wilson

def _floats(rows: Sequence[dict[str, Any]], key: str) -> np.ndarray:
    values = [float(r[key]) for r in rows if r.get(key) not in (None, "")]
    return np.array([v for v in values if math.isfinite(v)])


def _max(rows: Sequence[dict[str, Any]], key: str) -> float | None:
    values = _floats(rows, key)
    return float(np.max(values)) if values.size else None


def _pooled(rows: Sequence[dict[str, Any]], key: str) -> float | None:
    """The per-episode means ``key`` of ``rows`` pooled over their steps (each weighted by its ``steps``): the
    mean over every step of those episodes, as the evaluation CLIs pool their episodes; None without any."""
    pairs = [(float(r[key]), float(r["steps"])) for r in rows if r.get(key) not in (None, "") and r.get("steps")]
    pairs = [(v, n) for v, n in pairs if math.isfinite(v) and n > 0]
    total = sum(n for _, n in pairs)
    return sum(v * n for v, n in pairs) / total if total else None


def _truth(value: Any) -> bool:
    return value is True or str(value).lower() == "true"


def summarize_cell(rows: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Statistics of one cell's rows (module docstring)."""
    ok = [r for r in rows if r.get("status") == "ok"]
    n = len(ok)
    terms = [r.get("termination") for r in ok]
    phi, err_max = _floats(ok, "phi_max_deg"), _floats(ok, "distance_error_cm_max")
    goal = _floats([r for r in ok if _truth(r.get("success"))], "time_s")
    return {
        "episodes": n,
        "failed": len(rows) - n,
        "success": wilson(sum(_truth(r.get("success")) for r in ok), n),
        "break": wilson(sum(t in BREAKS for t in terms), n),
        "collision": wilson(terms.count("collision"), n),
        "distance_error_cm_mean": _pooled(ok, "distance_error_cm_mean"),  # over every step, as the CLIs' mean
        "distance_error_cm_max": float(np.max(err_max)) if err_max.size else None,
        "distance_error_cm_max_measured": _max(ok, "distance_error_cm_max_measured"),
        "phi_max_deg": {
            "max": float(np.max(phi)) if phi.size else None,
            "mean": float(np.mean(phi)) if phi.size else None,
            "episodes_above_50": int(np.sum(phi > 50.0)),
            "max_measured": _max(ok, "phi_max_deg_measured"),
        },
        "phi_above_50_share": _pooled(ok, "phi_above_50_share"),  # steps above 50 deg over all steps of the cell
        "time_to_goal_s": {
            "mean": float(np.mean(goal)) if goal.size else None,
            "max": float(np.max(goal)) if goal.size else None,
        },
    }


def summarize_rows(rows: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """One entry per grid cell ``(policy, scenario, condition)``, in first-seen order."""
    cells: dict[tuple[str, str, str], list[dict[str, Any]]] = defaultdict(list)
    for row in rows:
        cells[(str(row["policy"]), str(row["scenario"]), str(row["condition"]))].append(row)
    return [
        {"policy": p, "scenario": s, "condition": c, **summarize_cell(cell)} for (p, s, c), cell in cells.items()
    ]


def _rate(stats: dict[str, Any]) -> str:
    """``"99.0% [98.2, 99.5]"``: a Wilson rate with its interval."""
    if stats.get("rate") is None:
        return "-"
    return f"{100 * stats['rate']:.1f}% [{100 * stats['low']:.1f}, {100 * stats['high']:.1f}]"


def markdown_table(cells: Sequence[dict[str, Any]]) -> str:
    """The summary's cells as a Markdown table (``OUT/summary.md``, the CLI's stderr), one row per cell."""
    lines = [
        "| policy | scenario | physics | episodes | success | breaks | collisions | max abs(phi) (deg) "
        "| episodes above 50 deg | steps above 50 deg | mean / max abs(L - L_ref) (cm) | time to goal (s) |",
        "|---" * 12 + "|",
    ]
    for c in cells:
        phi, goal = c["phi_max_deg"], c["time_to_goal_s"]["mean"]
        phi_max = _with_measured(phi["max"], phi.get("max_measured"), 1)
        share = "-" if c["phi_above_50_share"] is None else f"{100 * c['phi_above_50_share']:.3f}%"
        mean, worst = c["distance_error_cm_mean"], c["distance_error_cm_max"]
        worst_text = _with_measured(worst, c.get("distance_error_cm_max_measured"), 2)
        dist = "-" if mean is None else f"{mean:.2f} / {worst_text}"
        lines.append(
            f"| {c['policy']} | {c['scenario']} | {c['condition']} | {c['episodes']} | {_rate(c['success'])} "
            f"| {_rate(c['break'])} | {_rate(c['collision'])} | {phi_max} "
            f"| {phi['episodes_above_50']} | {share} | {dist} | {'-' if goal is None else f'{goal:.1f}'} |"
        )
    return "\n".join(lines)


def _with_measured(true: float | None, measured: float | None, digits: int) -> str:
    """``"50.8"``, or ``"50.8 (measured 53.1)"`` where the measured maximum differs at the shown precision."""
    if true is None:
        return "-"
    text = f"{true:.{digits}f}"
    if measured is not None and f"{measured:.{digits}f}" != text:
        text += f" (measured {measured:.{digits}f})"
    return text
