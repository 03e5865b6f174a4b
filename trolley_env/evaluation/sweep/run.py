"""Evaluation sweeps on Ray: policies x scenarios x conditions x seeds, one Ray actor task per episode.

    python -m trolley_env.evaluation.sweep --config configs/sweeps/smoke.yaml [--address ADDR] [--out DIR]
        [--resume [--retry-failed]] [--workers N] [--no-plots]

The grid is a sweep file (:mod:`.grid`). Episodes run as Ray tasks on one actor per CPU
(:mod:`.pool`): a local Ray on all cores by default (``--workers N`` caps it), an existing
cluster with ``--address`` (``auto`` or ``ray://host:10001``). Ray is the optional extra ``scale``
(``pip install -e ".[scale]"``).

* ``OUT/episodes.csv`` (``--out``, default ``sweeps/<name>``): one row per finished episode, written and
  flushed the moment it finishes (columns :data:`ROW_COLUMNS`: the grid cell, the seed, the cell's
  fingerprint ``cell_hash``, ``status`` ``ok`` or ``failed`` with its ``error``, the metrics, the physics
  draws ``physics.*``), so a crash loses nothing finished. ``--resume`` keeps the rows there and runs only
  the missing episodes (failed ones count as done: they were recorded; ``--retry-failed`` drops them from
  the file and runs them again); without it an existing file is an error. ``--resume`` refuses
  (:func:`check_resumable`) rows run with another definition of a cell of the same name
  (:func:`cell_fingerprints`: the policy spec, the scenario, the condition's env config, as read from their
  files now), rows without a fingerprint (written before there were any) and a file with other columns (an
  older version's).
* An episode that raises, kills its worker or runs past ``timeout_s`` (counted from when it starts
  running; its actor is killed and replaced) is tried once more; then it is recorded as ``failed`` with
  its error, never dropped.
* ``OUT/summary.json``: per grid cell success, break and collision rates with 95% Wilson intervals,
  distance (tracking) error, max |phi|, share of steps above 50 deg, time to goal (:mod:`.summary`);
  ``OUT/plots/``: rates per cell, max |phi| and success against each randomized factor.

A tqdm bar on stderr shows episodes done, failures and the ETA. Bad input prints ``error: ...``, exits 2; SIGTERM
stops it as Ctrl-C does (the finished rows kept, whole).
"""

from __future__ import annotations

import json
import re
import socket
import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager, nullcontext
from pathlib import Path
from typing import Any

from tqdm import tqdm

from trolley_env.config import ConfigError
from trolley_env.evaluation.outputs import sigterm_as_interrupt
from trolley_env.evaluation.sweep.grid import SweepConfig, check_policies, empty_row, episode_row
from trolley_env.evaluation.sweep.pool import EpisodePool
from trolley_env.evaluation.sweep.rows import (
    EPISODES_FILE,
    HASH_COLUMN,
    SUMMARY_FILE,
    TABLE_FILE,
    Cell,
    RowWriter,
    cell_fingerprints,
    cell_key,
    check_resumable,
    drop_failed_rows,
    drop_torn_row,
    read_header,
    read_rows,
    sweep_lock,
)
from trolley_env.evaluation.sweep.summary import markdown_table, summarize_rows
from trolley_env.files import make_folder, write_text_whole


#: ``HOST:PORT`` (a cluster's GCS) or ``ray://HOST:PORT`` (its Ray Client server); IPv6 hosts in brackets
_TCP_ADDRESS = re.compile(r"(?:ray://)?\[?(?P<host>[^\[\]/]+?)\]?:(?P<port>\d{1,5})")
#: s to wait for a cluster's port to accept a connection
CONNECT_TIMEOUT_S = 5.0


def check_cluster_reachable(address: str, timeout_s: float = CONNECT_TIMEOUT_S) -> None:
    """Refuse an ``--address`` of the form ``HOST:PORT`` or ``ray://HOST:PORT`` where nothing accepts a TCP
    connection within ``timeout_s`` (s): Ray itself retries an unreachable GCS for minutes without a word.
    Other forms (``auto``, ``local``, a client builder's scheme) are left to Ray.

    Raises:
        ConfigError: the address's port does not answer, naming the address and why.
    """
    match = _TCP_ADDRESS.fullmatch(address.strip())
    if match is None:
        return
    try:
        with socket.create_connection((match["host"], int(match["port"])), timeout=timeout_s):
            pass
    except OSError as err:
        why = err.strerror or type(err).__name__
        raise ConfigError(
            f"--address {address}: no Ray cluster answers there ({why}); start one with `ray start --head` "
            "(its GCS listens on port 6379, its Ray Client on ray://HOST:10001), or leave --address out for a local Ray"
        ) from None


def ray_initialized() -> bool:
    """Whether this process already runs a Ray session (then ``--address`` is not used), without importing Ray."""
    ray = sys.modules.get("ray")
    return bool(ray is not None and ray.is_initialized())


@contextmanager
def ray_session(address: str | None, workers: int | None) -> Iterator[Any]:
    """The ``ray`` module, initialised (a local Ray, or ``address``); shut down after if this started it."""
    try:
        import ray
    except ImportError:
        raise ConfigError('sweeps need Ray: pip install -e ".[scale]"') from None
    started = not ray.is_initialized()
    if started:  # "local": a Ray of this process's own, never a cluster `ray start` left running here
        kwargs: dict[str, Any] = {"address": address} if address else {"address": "local", "num_cpus": workers}
        try:
            ray.init(include_dashboard=False, log_to_driver=False, **kwargs)
        except ValueError as err:  # e.g. "Invalid address format"
            raise ConfigError(f"--address {address}: Ray refused it: {err}") from None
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
    episode_fn: Callable[..., dict[str, Any]] = episode_row,
    progress: bool = True,
    pool: EpisodePool | None = None,
    retry_failed: bool = False,
) -> dict[str, Any]:
    """Run the missing episodes of ``config`` on Ray, writing rows to ``out/episodes.csv``; the summary.

    ``episode_fn(policy_spec, scenario, condition_spec, seed) -> row`` runs one episode (tests swap it).
    ``pool``: run on these warm actors instead (Ray already up; ``address``, ``workers`` and ``episode_fn``
    are then the pool's). ``retry_failed`` (with ``resume``): the failed rows' episodes run again.

    Raises:
        ConfigError: ``address`` does not answer (:func:`check_cluster_reachable`); ``out`` already has rows
            and ``resume`` is False; ``retry_failed`` without ``resume``; ``resume`` and rows that may not
            be this grid's (:func:`check_resumable`); a policy whose entry point rejects its arguments
            (:func:`~.grid.check_policies`, before any episode); or Ray is not installed.
    """
    if retry_failed and not resume:
        raise ConfigError("--retry-failed reruns the failed rows of a sweep that --resume continues: pass both")
    if address and pool is None and not ray_initialized():
        check_cluster_reachable(address)  # before anything is made or written
    if episode_fn is episode_row and pool is None:
        check_policies(config)  # a bad argument fails here, named, not in every episode (and before --out is made)
    make_folder(out, "--out")
    with sweep_lock(out):
        _run_rows(config, out, resume, retry_failed, address, workers, episode_fn, progress, pool)
    return _write_summary(config, out)


def _run_rows(
    config: SweepConfig,
    out: Path,
    resume: bool,
    retry_failed: bool,
    address: str | None,
    workers: int | None,
    episode_fn: Callable[..., dict[str, Any]],
    progress: bool,
    pool: EpisodePool | None,
) -> None:
    """:func:`run_sweep`'s episodes: those ``out/episodes.csv`` lacks (and its failed ones with
    ``retry_failed``), each row appended as it lands."""
    path = out / EPISODES_FILE
    if resume and drop_torn_row(path):
        print(f"{path}: its last row was cut off as it was written (the sweep stopped in it): dropped, "
              "its episode runs again", file=sys.stderr)
    done = read_rows(path)
    if done and not resume:
        raise ConfigError(f"--out {out}: {EPISODES_FILE} exists; pass --resume to continue it or pick another --out")
    hashes = cell_fingerprints(config)
    if done:
        check_resumable(out, read_header(path), done, hashes)
    retried = {cell_key(r) for r in done if r.get("status") != "ok"} if retry_failed else set()
    finished = {cell_key(r) for r in done} - retried
    todo = [c for c in config.cells() if cell_key(c) not in finished]
    if not todo:
        return
    # SIGTERM stops the dispatch as Ctrl-C does (the rows that finished stay whole, Ray shuts down); installed
    # once Ray is up, as ray.init sets a SIGTERM handler of its own that would exit on the spot
    with ray_session(address, workers) if pool is None else nullcontext(None) as ray, sigterm_as_interrupt():
        if retried and (dropped := drop_failed_rows(path)):  # only once Ray is up: a refused run keeps them
            print(f"{path}: {dropped} failed row(s) dropped; their episodes run again", file=sys.stderr)
        writer = RowWriter(path, fresh=not done)  # a file without rows has nothing to keep, maybe an old header
        try:
            if pool is not None:
                _dispatch(pool, config, todo, hashes, writer, progress)
            else:
                with EpisodePool(ray, episode_fn, int(ray.cluster_resources().get("CPU", 1))) as own:
                    _dispatch(own, config, todo, hashes, writer, progress)
        finally:
            writer.close()


def _write_summary(config: SweepConfig, out: Path) -> dict[str, Any]:
    """``summary.json`` and ``summary.md`` of the rows of ``out/episodes.csv`` that are this grid's episodes,
    in the grid's order (rows of seeds the file kept from a larger grid are left out, and counted); the summary."""
    path = out / EPISODES_FILE
    order = {cell_key(c): i for i, c in enumerate(config.cells())}  # the summary in the grid's order
    every = read_rows(path)
    rows = sorted((r for r in every if cell_key(r) in order), key=lambda r: order[cell_key(r)])
    summary = {"sweep": config.name, "episodes": len(rows), "cells": summarize_rows(rows)}
    if len(rows) < len(every):
        summary["rows_outside_the_grid"] = len(every) - len(rows)
        print(f"{path}: {len(every) - len(rows)} row(s) of episodes outside this grid (kept in the file, "
              "left out of the summary)", file=sys.stderr)
    write_text_whole(out / SUMMARY_FILE, json.dumps(summary, indent=2))  # whole, or the old file
    write_text_whole(out / TABLE_FILE, markdown_table(summary["cells"]))
    return summary


def _dispatch(
    pool: EpisodePool,
    config: SweepConfig,
    todo: list[dict[str, Any]],
    hashes: dict[Cell, str],
    writer: RowWriter,
    progress: bool,
) -> None:
    """Run ``todo`` on ``pool``, writing each row (with its cell's hash) as it lands, under a progress bar."""
    failures = 0
    bar = tqdm(total=len(todo), desc=config.name, unit="ep", disable=not progress, file=sys.stderr)

    def args(cell: dict[str, Any]) -> tuple[Any, ...]:
        return config.policy(cell["policy"]), cell["scenario"], config.condition(cell["condition"]), cell["seed"]

    def record(cell: dict[str, Any], row: dict[str, Any] | None, attempts: int, error: str) -> None:
        nonlocal failures
        mark = {HASH_COLUMN: hashes[(cell["policy"], cell["scenario"], cell["condition"])]}
        if row is None:
            writer.write({**empty_row(cell), **mark, "status": "failed", "error": error, "attempts": attempts})
            failures += 1
        else:
            writer.write({**empty_row(cell), **row, **mark, "status": "ok", "attempts": attempts})
        bar.update(1)
        bar.set_postfix(failed=failures)

    try:
        pool.run(todo, args, record, config.timeout_s)
    finally:
        bar.close()
