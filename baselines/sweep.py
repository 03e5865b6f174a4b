"""Evaluation sweeps on Ray: policies x scenarios x conditions x seeds, one Ray task per episode.

    python -m baselines.sweep --config configs/sweeps/smoke.yaml [--address ADDR] [--out DIR] [--resume]
        [--workers N] [--no-plots]

The grid is a sweep file (:mod:`baselines.sweep_grid`). Episodes run as Ray tasks: a local Ray on all
cores by default (``--workers N`` caps it), an existing cluster with ``--address`` (``auto`` or
``ray://host:10001``). Ray is the optional extra ``scale`` (``pip install -e ".[scale]"``).

* ``OUT/episodes.csv`` (``--out``, default ``sweeps/<name>``): one row per finished episode, written and
  flushed the moment it finishes (columns :data:`baselines.sweep_grid.COLUMNS`: the grid cell, the seed,
  ``status`` ``ok`` or ``failed`` with its ``error``, the metrics, the physics draws ``physics.*``), so a
  crash loses nothing finished. ``--resume`` keeps the rows there and runs only the missing episodes
  (failed ones included: they were recorded, they are not re-run); without it an existing file is an error.
* A task that raises is retried once by Ray (``retry_exceptions``); one that runs past ``timeout_s`` is
  cancelled and resubmitted once; then it is recorded as ``failed`` with its error, never dropped.
* ``OUT/summary.json``: per grid cell success, break and collision rates with 95% Wilson intervals,
  distance (tracking) error, max |phi|, share of steps above 50 deg, time to goal (:mod:`baselines.sweep_summary`);
  ``OUT/plots/``: rates per cell, max |phi| and success against each randomized factor.

A tqdm bar on stderr shows episodes done, failures and the ETA. Bad input prints ``error: ...``, exits 2.
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from tqdm import tqdm

from baselines.sweep_grid import COLUMNS, SweepConfig, empty_row, load_sweep_config, run_episode
from baselines.sweep_summary import markdown_table, summarize_rows
from trolley_env.config import ConfigError

EPISODES_FILE = "episodes.csv"
SUMMARY_FILE = "summary.json"
TABLE_FILE = "summary.md"  #: the summary as a Markdown table (the README's robustness table)
#: Ray task options: one retry of a task that raises or whose worker dies.
TASK_OPTIONS = {"max_retries": 1, "retry_exceptions": True, "num_cpus": 1}


def cell_key(row: dict[str, Any]) -> tuple[str, str, str, int]:
    """The grid cell and seed of a row (read back from CSV: the seed as int)."""
    return (str(row["policy"]), str(row["scenario"]), str(row["condition"]), int(row["seed"]))


def read_rows(path: Path) -> list[dict[str, Any]]:
    """The rows of an episodes CSV (strings, empty cells as None); [] when there is none."""
    if not path.is_file():
        return []
    with path.open(newline="") as f:
        return [{k: (v if v != "" else None) for k, v in row.items()} for row in csv.DictReader(f)]


class RowWriter:
    """Appends rows of :data:`COLUMNS` to a CSV file, flushing each one."""

    def __init__(self, path: Path) -> None:
        new = not path.is_file() or path.stat().st_size == 0
        self._file = path.open("a", newline="")
        self._writer = csv.DictWriter(self._file, fieldnames=COLUMNS, restval="", extrasaction="raise")
        if new:
            self._writer.writeheader()

    def write(self, row: dict[str, Any]) -> None:
        self._writer.writerow({k: ("" if v is None else v) for k, v in row.items()})
        self._file.flush()

    def close(self) -> None:
        self._file.close()


@contextmanager
def ray_session(address: str | None, workers: int | None) -> Iterator[Any]:
    """The ``ray`` module, initialised (a local Ray, or ``address``); shut down after if this started it."""
    try:
        import ray
    except ImportError:
        raise ConfigError('baselines.sweep needs Ray: pip install -e ".[scale]"') from None
    started = not ray.is_initialized()
    if started:
        kwargs: dict[str, Any] = {"address": address} if address else {"num_cpus": workers}
        ray.init(include_dashboard=False, log_to_driver=False, **kwargs)
    try:
        yield ray
    finally:
        if started:
            ray.shutdown()


def run_sweep(
    config: SweepConfig,
    out: Path,
    resume: bool = False,
    address: str | None = None,
    workers: int | None = None,
    episode_fn: Callable[..., dict[str, Any]] = run_episode,
    progress: bool = True,
) -> dict[str, Any]:
    """Run the missing episodes of ``config`` on Ray, writing rows to ``out/episodes.csv``; the summary.

    ``episode_fn(policy_spec, scenario, condition_spec, seed) -> row`` runs one episode (tests swap it).

    Raises:
        ConfigError: ``out`` already has rows and ``resume`` is False, or Ray is not installed.
    """
    out.mkdir(parents=True, exist_ok=True)
    path = out / EPISODES_FILE
    done = read_rows(path)
    if done and not resume:
        raise ConfigError(f"--out {out}: {EPISODES_FILE} exists; pass --resume to continue it or pick another --out")
    finished = {cell_key(r) for r in done}
    todo = [c for c in config.cells() if cell_key(c) not in finished]
    writer = RowWriter(path)
    try:
        if todo:
            with ray_session(address, workers) as ray:
                _dispatch(ray, config, todo, writer, episode_fn, progress)
    finally:
        writer.close()
    rows = read_rows(path)
    summary = {"sweep": config.name, "episodes": len(rows), "cells": summarize_rows(rows)}
    (out / SUMMARY_FILE).write_text(json.dumps(summary, indent=2) + "\n")
    (out / TABLE_FILE).write_text(markdown_table(summary["cells"]) + "\n")
    return summary


def _dispatch(
    ray: Any,
    config: SweepConfig,
    todo: list[dict[str, Any]],
    writer: RowWriter,
    episode_fn: Callable[..., dict[str, Any]],
    progress: bool,
) -> None:
    """Keep about two tasks per CPU in flight; write each result as it lands; time out and retry once."""
    task = ray.remote(**TASK_OPTIONS)(episode_fn)
    window = max(2, 2 * int(ray.cluster_resources().get("CPU", 1)))
    queue = [(cell, 1) for cell in todo]
    running: dict[Any, tuple[dict[str, Any], int, float]] = {}
    failures = 0
    bar = tqdm(total=len(todo), desc=config.name, unit="ep", disable=not progress, file=sys.stderr)

    def submit(cell: dict[str, Any], attempt: int) -> None:
        args = (config.policy(cell["policy"]), cell["scenario"], config.condition(cell["condition"]), cell["seed"])
        running[task.remote(*args)] = (cell, attempt, time.monotonic())

    def record(row: dict[str, Any]) -> None:
        nonlocal failures
        writer.write(row)
        failures += row["status"] == "failed"
        bar.update(1)
        bar.set_postfix(failed=failures)

    try:
        while queue or running:
            while queue and len(running) < window:
                submit(*queue.pop(0))
            ready, _ = ray.wait(list(running), num_returns=1, timeout=1.0)
            for ref in ready:
                cell, attempt, _ = running.pop(ref)
                try:
                    record({**empty_row(cell), **ray.get(ref), "status": "ok", "attempts": attempt})
                except Exception as err:  # noqa: BLE001 (the episode's own error, after Ray's retry)
                    cause = getattr(err, "cause", None) or err
                    message = f"{type(cause).__name__}: {cause}".splitlines()[0][:500]
                    record({**empty_row(cell), "status": "failed", "error": message, "attempts": attempt + 1})
            now = time.monotonic()
            for ref, (cell, attempt, started) in list(running.items()):
                if now - started > config.timeout_s:
                    ray.cancel(ref, force=True)
                    del running[ref]
                    if attempt < 2:
                        queue.insert(0, (cell, attempt + 1))
                    else:
                        error = f"timeout: over {config.timeout_s:g} s twice"
                        record({**empty_row(cell), "status": "failed", "error": error, "attempts": attempt})
    finally:
        bar.close()
        for ref in running:
            ray.cancel(ref, force=True)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m baselines.sweep", description=__doc__.splitlines()[0])
    parser.add_argument("--config", required=True, help="sweep YAML (configs/sweeps/*.yaml)")
    parser.add_argument("--address", help="Ray cluster address (auto, ray://host:10001); default: a local Ray")
    parser.add_argument("--out", help="output folder (default: sweeps/<name>)")
    parser.add_argument("--resume", action="store_true", help="keep OUT's rows, run only the missing episodes")
    parser.add_argument("--workers", type=int, help="local Ray: number of CPUs (default: all)")
    parser.add_argument("--no-plots", action="store_true", help="skip OUT/plots")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """The CLI; returns the exit status (0 ok, 2 bad input)."""
    args = build_parser().parse_args(argv)
    try:
        config = load_sweep_config(args.config)
        out = Path(args.out or Path("sweeps") / config.name)
        summary = run_sweep(config, out, args.resume, args.address, args.workers)
        if not args.no_plots:
            from baselines.sweep_plots import plot_sweep

            plot_sweep(read_rows(out / EPISODES_FILE), summary, out / "plots")
    except (ConfigError, OSError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(markdown_table(summary["cells"]))
    print(json.dumps({"out": str(out), "episodes": summary["episodes"]}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
