"""Figures of a sweep (called by the CLI, never by the sweep itself): rates per cell, metrics vs factors."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from trolley_env.evaluation.sweep.grid import PHYSICS  # noqa: E402
from trolley_env.files import make_folder  # noqa: E402


def plot_sweep(rows: Sequence[dict[str, Any]], summary: dict[str, Any], out: Path) -> list[Path]:
    """Write ``rates.png`` and one ``factor_<name>.png`` per randomized factor to ``out``; their paths."""
    make_folder(out, "--out")
    written = [_rates(summary["cells"], out / "rates.png")]
    ok = [r for r in rows if r.get("status") == "ok"]
    for column in PHYSICS:
        if any(r.get(column) not in (None, "") for r in ok):
            written.append(_factor(ok, column, out / f"factor_{column.split('.', 1)[1]}.png"))
    return written


def _rates(cells: Sequence[dict[str, Any]], path: Path) -> Path:
    labels = [f"{c['policy']}\n{c['scenario']}\n{c['condition']}" for c in cells]
    x = np.arange(len(cells))
    fig, ax = plt.subplots(figsize=(max(6.0, 1.7 * len(cells)), 4.0))
    for k, (key, colour) in enumerate((("success", "tab:green"), ("break", "tab:red"), ("collision", "tab:grey"))):
        rate = np.array([c[key]["rate"] or 0.0 for c in cells])
        low = np.array([c[key]["low"] or 0.0 for c in cells])
        high = np.array([c[key]["high"] or 0.0 for c in cells])
        ax.bar(x + (k - 1) * 0.27, rate, 0.27, yerr=[rate - low, high - rate], color=colour, label=key, capsize=2)
    ax.set_xticks(x, labels, fontsize=7)
    ax.set_ylabel("rate (95% Wilson interval)")
    ax.set_ylim(0.0, 1.05)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def _factor(rows: Sequence[dict[str, Any]], column: str, path: Path) -> Path:
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(6.0, 5.0), sharex=True)
    groups = sorted({str(r["policy"]) for r in rows})
    for name in groups:
        mine = [r for r in rows if str(r["policy"]) == name and r.get(column) not in (None, "")]
        x = np.array([float(r[column]) for r in mine])
        top.scatter(x, [float(r["phi_max_deg"]) for r in mine], s=8, label=name)
        bottom.scatter(x, [str(r["success"]).lower() == "true" for r in mine], s=8, label=name)
    top.axhline(50.0, color="k", lw=0.8, ls="--")
    top.set_ylabel("max |phi| (deg)")
    bottom.set_ylabel("success")
    bottom.set_xlabel(column.split(".", 1)[1])
    top.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
