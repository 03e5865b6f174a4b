"""Learning curves of PPO runs (matplotlib Agg, no display): success and break rate against timesteps."""

from __future__ import annotations

import csv
import sys
from collections.abc import Mapping
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from trolley_env.config import ConfigError
from trolley_env.evaluation.stats import iqm_interval
from trolley_env.files import check_output_paths


#: Columns a learning curve needs from ``eval_history.csv``.
CURVE_COLUMNS = ("timesteps", "success_rate", "break_rate")


def read_history(path: Path) -> dict[str, np.ndarray]:
    """``eval_history.csv`` as columns of floats.

    Raises:
        ValueError: naming the file, when a value is not a number or a row lacks a column.
    """
    try:
        with Path(path).open(newline="") as fh:
            rows = list(csv.DictReader(fh))
    except (UnicodeDecodeError, csv.Error) as err:
        raise ValueError(f"{path}: not a history of agents.train_ppo ({err})") from None
    if not rows:
        return {}
    try:
        return {key: np.array([float(r[key]) for r in rows]) for key in rows[0]}
    except (TypeError, ValueError) as err:
        raise ValueError(f"{path}: not a history of agents.train_ppo ({err})") from None


def plot_learning_curve(histories: Mapping[str, Path], out: Path) -> Path:
    """Success and formation-break rate on the held-out evaluation episodes against timesteps, one line per run.

    ``histories`` maps a label to an ``eval_history.csv``; runs whose label shares the text before
    ``"_seed"`` get one colour, and each run of a group its own line style and marker, so seeds stay apart.
    """
    fig = Figure(figsize=(10.0, 4.0), layout="constrained")
    ax_s, ax_b = fig.subplots(1, 2, sharex=True)
    groups: dict[str, int] = {}
    members: dict[str, int] = {}
    styles = [("-", "o"), ("--", "s"), (":", "^"), ("-.", "D"), ((0, (5, 1, 1, 1)), "v")]
    for label, path in histories.items():
        data = read_history(path)
        if not data:
            continue
        group = label.split("_seed")[0]
        color = f"C{groups.setdefault(group, len(groups))}"
        linestyle, marker = styles[members.get(group, 0) % len(styles)]
        members[group] = members.get(group, 0) + 1
        steps = data["timesteps"] / 1e3
        style = {"color": color, "ls": linestyle, "marker": marker, "ms": 3.5, "lw": 1.2, "label": label}
        ax_s.plot(steps, 100 * data["success_rate"], **style)
        ax_b.plot(steps, 100 * data["break_rate"], **style)
    for ax, title in ((ax_s, "success rate (%)"), (ax_b, "formation-break rate (%)")):
        ax.set_xlabel("timesteps (thousands)")
        ax.set_title(title + ", held-out episodes")
        ax.set_ylim(-3, 103)
        ax.grid(alpha=0.3)
    ax_s.legend(fontsize=7, loc="lower right")
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    return out


def plot_seed_curves(histories: Mapping[str, Path], out: Path, title: str) -> Path:
    """Seeds of one config: each seed's held-out success, break and shield-intervention rate (thin, told apart
    by colour and label), and their interquartile mean with its bootstrap 95% interval at every evaluation
    the seeds share (thick line, band); the intervention panel only when every seed logged it (not a run without
    the shield, whose column is empty). ``histories`` maps a seed's label to its ``eval_history.csv``."""
    data = {label: read_history(path) for label, path in histories.items()}
    data = {label: d for label, d in data.items() if d}
    panels = [("success_rate", "success"), ("break_rate", "formation-break")]
    if data and all("intervention_rate" in d and np.isfinite(d["intervention_rate"]).any() for d in data.values()):
        panels.append(("intervention_rate", "shield intervention"))
    fig = Figure(figsize=(5.0 * len(panels), 4.0), layout="constrained")
    axes = fig.subplots(1, len(panels), sharex=True)
    for ax, (key, name) in zip(axes, panels):
        for i, (label, d) in enumerate(data.items()):
            ax.plot(d["timesteps"] / 1e3, 100 * d[key], color=f"C{i}", marker=".", lw=0.9, alpha=0.8, label=label)
        common = sorted(set.intersection(*(set(d["timesteps"]) for d in data.values()))) if data else []
        if common:
            values = [[d[key][list(d["timesteps"]).index(t)] for d in data.values()] for t in common]
            ci = [iqm_interval(v) for v in values]
            steps = np.array(common) / 1e3
            ax.plot(steps, [100 * c["iqm"] for c in ci], color="k", lw=2.2, label=f"IQM of {len(data)} seeds")
            ax.fill_between(steps, [100 * c["low"] for c in ci], [100 * c["high"] for c in ci], color="k", alpha=0.12)
        ax.set_xlabel("timesteps (thousands)")
        ax.set_title(f"{name} rate (%), held-out episodes")
        ax.set_ylim(-3, 103)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7, loc="lower right")
    fig.suptitle(title)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    return out


def main(argv: list[str] | None = None) -> int:
    """``python -m agents.plots --out FILE.png RUN [RUN ...]``: the learning curves of run folders in one figure."""
    import argparse

    parser = argparse.ArgumentParser(
        prog="python -m agents.plots", description="Draw the learning curves of run folders in one figure."
    )
    parser.add_argument("runs", nargs="+", type=Path, help="run folders with an eval_history.csv")
    parser.add_argument("--out", type=Path, required=True, help="PNG to write")
    args = parser.parse_args(argv)
    missing = [str(run) for run in args.runs if not (run / "eval_history.csv").is_file()]
    problems = [f"no eval_history.csv in {', '.join(missing)}"] if missing else []
    if args.out.is_dir() or args.out.suffix.lower() != ".png":
        problems.append(f"--out {args.out}: give a .png file name")
    else:
        try:
            check_output_paths(str(args.out), None)
        except ConfigError as err:
            problems.append(str(err).replace("--json", "--out"))
    for run in (r for r in args.runs if str(r) not in missing):
        try:
            data = read_history(run / "eval_history.csv")
        except ValueError as err:
            problems.append(str(err))
            continue
        lacking = [c for c in CURVE_COLUMNS if c not in data]
        if lacking:
            problems.append(f"{run / 'eval_history.csv'}: no rows, or no column(s) {', '.join(lacking)}")
    if problems:
        print("error: " + "; ".join(problems), file=sys.stderr)
        return 2
    try:
        plot_learning_curve({label: run / "eval_history.csv" for label, run in run_labels(args.runs).items()}, args.out)
    except OSError as err:
        print(f"error: --out {args.out}: cannot write: {err.strerror or err}", file=sys.stderr)
        return 2
    return 0


def run_labels(runs: list[Path]) -> dict[str, Path]:
    """A legend label per run folder: its name, or as much of its path as tells it from the others."""
    for depth in range(1, max(len(r.resolve().parts) for r in runs) + 1):
        labels = ["/".join(r.resolve().parts[-depth:]) for r in runs]
        if len(set(labels)) == len(labels):
            return dict(zip(labels, runs))
    return {f"{i}: {r}": r for i, r in enumerate(runs)}  # the same folder twice


if __name__ == "__main__":
    sys.exit(main())
