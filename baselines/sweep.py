"""Evaluation sweeps on Ray: policies x scenarios x conditions x seeds, one Ray actor task per episode.

    python -m baselines.sweep --config configs/sweeps/smoke.yaml [--address ADDR] [--out DIR] [--resume]
        [--workers N] [--no-plots]

The grid is a sweep file (:mod:`baselines.sweep_grid`). Episodes run as Ray tasks on one actor per CPU
(:mod:`baselines.sweep_pool`): a local Ray on all cores by default (``--workers N`` caps it), an existing
cluster with ``--address`` (``auto`` or ``ray://host:10001``). Ray is the optional extra ``scale``
(``pip install -e ".[scale]"``).

* ``OUT/episodes.csv`` (``--out``, default ``sweeps/<name>``): one row per finished episode, written and
  flushed the moment it finishes (columns :data:`baselines.sweep_grid.COLUMNS`: the grid cell, the seed,
  ``status`` ``ok`` or ``failed`` with its ``error``, the metrics, the physics draws ``physics.*``), so a
  crash loses nothing finished. ``--resume`` keeps the rows there and runs only the missing episodes
  (failed ones included: they were recorded, they are not re-run); without it an existing file is an error.
* An episode that raises, kills its worker or runs past ``timeout_s`` (its actor is killed and replaced)
  is tried once more; then it is recorded as ``failed`` with its error, never dropped.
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
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from tqdm import tqdm

from baselines.sweep_grid import COLUMNS, SweepConfig, empty_row, load_sweep_config, run_episode
from baselines.sweep_pool import EpisodePool
from baselines.sweep_summary import markdown_table, summarize_rows
from trolley_env.config import ConfigError

EPISODES_FILE = "episodes.csv"
SUMMARY_FILE = "summary.json"
TABLE_FILE = "summary.md"  #: the summary as a Markdown table (the README's robustness table)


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
    pool: EpisodePool | None = None,
) -> dict[str, Any]:
    """Run the missing episodes of ``config`` on Ray, writing rows to ``out/episodes.csv``; the summary.

    ``episode_fn(policy_spec, scenario, condition_spec, seed) -> row`` runs one episode (tests swap it).
    ``pool``: run on these warm actors instead (Ray already up; ``address``, ``workers`` and ``episode_fn``
    are then the pool's).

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
        if todo and pool is not None:
            _dispatch(pool, config, todo, writer, progress)
        elif todo:
            with ray_session(address, workers) as ray:
                with EpisodePool(ray, episode_fn, int(ray.cluster_resources().get("CPU", 1))) as own:
                    _dispatch(own, config, todo, writer, progress)
    finally:
        writer.close()
    order = {cell_key(c): i for i, c in enumerate(config.cells())}  # the summary in the grid's order
    rows = sorted(read_rows(path), key=lambda r: order.get(cell_key(r), len(order)))
    summary = {"sweep": config.name, "episodes": len(rows), "cells": summarize_rows(rows)}
    (out / SUMMARY_FILE).write_text(json.dumps(summary, indent=2) + "\n")
    (out / TABLE_FILE).write_text(markdown_table(summary["cells"]) + "\n")
    return summary


def _dispatch(
    pool: EpisodePool, config: SweepConfig, todo: list[dict[str, Any]], writer: RowWriter, progress: bool
) -> None:
    """Run ``todo`` on ``pool``, writing each row as it lands, under a progress bar."""
    failures = 0
    bar = tqdm(total=len(todo), desc=config.name, unit="ep", disable=not progress, file=sys.stderr)

    def args(cell: dict[str, Any]) -> tuple[Any, ...]:
        return config.policy(cell["policy"]), cell["scenario"], config.condition(cell["condition"]), cell["seed"]

    def record(cell: dict[str, Any], row: dict[str, Any] | None, attempts: int, error: str) -> None:
        nonlocal failures
        if row is None:
            writer.write({**empty_row(cell), "status": "failed", "error": error, "attempts": attempts})
            failures += 1
        else:
            writer.write({**empty_row(cell), **row, "status": "ok", "attempts": attempts})
        bar.update(1)
        bar.set_postfix(failed=failures)

    try:
        pool.run(todo, args, record, config.timeout_s)
    finally:
        bar.close()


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
