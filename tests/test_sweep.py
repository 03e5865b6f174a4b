"""Sweeps (trolley_env.evaluation.sweep) on a local Ray with 2 workers: rows and summary, --resume, failures
(sweep files and the statistics: tests/test_sweep_files.py)."""

from __future__ import annotations

import dataclasses
import functools
import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import ray

from tests.sweep_helpers import (
    SlowToStart,
    crashing_episode,
    fake_episode,
    mended_episode,
    pid_episode,
    sleepy_episode,
    slow_episode,
    slow_for_10,
)
from trolley_env.config import ConfigError
from trolley_env.evaluation.sweep.cli import main
from trolley_env.evaluation.sweep.grid import load_sweep_config
from trolley_env.evaluation.sweep.pool import EpisodePool
from trolley_env.evaluation.sweep.rows import (
    EPISODES_FILE,
    HASH_COLUMN,
    ROW_COLUMNS,
    SUMMARY_FILE,
    TABLE_FILE,
    read_rows,
    sweep_lock,
)
from trolley_env.evaluation.sweep.run import run_sweep

REFERENCE = "baselines.policy:load"
ROOT = Path(__file__).resolve().parents[1]
SMOKE = ROOT / "configs" / "sweeps" / "smoke.yaml"


@pytest.fixture(scope="module")
def local_ray() -> Iterator[None]:
    ray.init(address="local", num_cpus=2, include_dashboard=False, log_to_driver=False)  # never a cluster left running
    yield
    ray.shutdown()


def test_smoke_sweep_writes_rows_and_summary(
    local_ray: None, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["--config", str(SMOKE), "--out", str(tmp_path)]) == 0
    printed = capsys.readouterr()  # stdout one JSON document, the table for people on stderr
    assert json.loads(printed.out) == {"out": str(tmp_path), "episodes": 8}
    assert "| policy | scenario | physics | episodes |" in printed.err
    rows = read_rows(tmp_path / EPISODES_FILE)
    assert len(rows) == 8 and list(rows[0]) == list(ROW_COLUMNS)
    assert len({r[HASH_COLUMN] for r in rows}) == 4  # one fingerprint per grid cell
    cells = {(r["policy"], r["scenario"], r["condition"], int(r["seed"])) for r in rows}
    assert cells == {
        (p, s, "nominal", k)
        for p in ("paper_cbf", "robust_cbf")
        for s in ("straight", "straight_mirror")
        for k in (0, 1)
    }
    assert all(r["status"] == "ok" and r["termination"] == "goal_reached" for r in rows)
    summary = json.loads((tmp_path / SUMMARY_FILE).read_text())
    assert summary["episodes"] == 8 and len(summary["cells"]) == 4
    for cell in summary["cells"]:
        assert cell["episodes"] == 2 and cell["success"]["rate"] == 1.0 and cell["break"]["rate"] == 0.0
        assert 0.0 < cell["success"]["low"] < 1.0 and cell["phi_max_deg"]["max"] < 50.0
    assert (tmp_path / "plots" / "rates.png").is_file()
    table = (tmp_path / TABLE_FILE).read_text().splitlines()
    assert len(table) == 2 + 4 and table[2].startswith("| paper_cbf | straight | nominal | 2 | 100.0% [")


def grid(episodes: int, seed_start: int = 10, env_config: Path | None = None) -> Any:
    """Policies a and b on straight; the condition ``world`` runs ``env_config`` (None: the defaults)."""
    return load_sweep_config(
        {
            "name": "fake",
            "policies": [{"name": "a", "entry_point": REFERENCE},
                         {"name": "b", "entry_point": REFERENCE, "kwargs": {"cbf": "robust"}}],
            "scenarios": ["straight"],
            "conditions": [{"name": "world", "env_config": None if env_config is None else str(env_config)}],
            "seed_start": seed_start,
            "episodes": episodes,
        }
    )


def test_resume_runs_only_what_is_missing(local_ray: None, tmp_path: Path) -> None:
    run_sweep(grid(2), tmp_path, episode_fn=fake_episode, progress=False)
    first = read_rows(tmp_path / EPISODES_FILE)
    assert len(first) == 4 and all(r["status"] == "ok" for r in first)
    assert {r["physics.trolley_mass"] for r in first} == {"25.0", "26.0"}
    with pytest.raises(ConfigError, match="pass --resume"):
        run_sweep(grid(3), tmp_path, episode_fn=fake_episode, progress=False)
    summary = run_sweep(grid(3), tmp_path, resume=True, episode_fn=fake_episode, progress=False)
    rows = read_rows(tmp_path / EPISODES_FILE)
    assert rows[:4] == first  # kept, not rewritten
    assert sorted((r["policy"], r["seed"]) for r in rows[4:]) == [("a", "12"), ("b", "12")]
    assert summary["episodes"] == 6
    run_sweep(grid(3), tmp_path, resume=True, episode_fn=fake_episode, progress=False)  # nothing left to run
    assert len(read_rows(tmp_path / EPISODES_FILE)) == 6


def test_resume_survives_a_torn_row_and_refuses_what_two_writers_leave(
    local_ray: None, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A stop inside a row's write (a crash, a full disk) leaves its line without a newline: --resume cuts it
    and runs that episode again, instead of gluing the next row onto it. A damaged line elsewhere, a cell and
    seed twice (two sweeps into one folder) and a sweep while another holds the folder are refused, named."""
    run_sweep(grid(2), tmp_path, episode_fn=fake_episode, progress=False)
    path = tmp_path / EPISODES_FILE
    whole = path.read_bytes()
    path.write_bytes(whole[: whole.rfind(b",", 0, len(whole) - 1)])  # the last row cut in its metrics
    summary = run_sweep(grid(2), tmp_path, resume=True, episode_fn=fake_episode, progress=False)
    assert "its last row was cut off" in capsys.readouterr().err and summary["episodes"] == 4
    assert path.read_bytes().count(b"\n") == whole.count(b"\n") and len(read_rows(path)) == 4
    lines = path.read_text().splitlines(keepends=True)
    path.write_text("".join([*lines, lines[1]]))  # a row twice
    with pytest.raises(ConfigError, match="same cell and seed more than once"):
        run_sweep(grid(2), tmp_path, resume=True, episode_fn=fake_episode, progress=False)
    path.write_text("".join([lines[0], lines[1][:20] + "\n", *lines[2:]]))  # a damaged line in the middle
    with pytest.raises(ConfigError, match="line\\(s\\) 2 have not the .* fields of its header: the file is damaged"):
        run_sweep(grid(2), tmp_path, resume=True, episode_fn=fake_episode, progress=False)
    path.write_text("".join(lines))
    with sweep_lock(tmp_path):  # another sweep writing into the folder
        with pytest.raises(ConfigError, match=rf"another sweep \(pid {os.getpid()}\) is writing into it"):
            run_sweep(grid(3), tmp_path, resume=True, episode_fn=fake_episode, progress=False)
    assert path.read_text() == "".join(lines)  # untouched


def test_resume_refuses_a_condition_whose_env_config_changed_under_its_name(local_ray: None, tmp_path: Path) -> None:
    world = tmp_path / "world.yaml"
    world.write_text("trolley:\n  mass: 20.0\n")
    out = tmp_path / "out"
    run_sweep(grid(1, env_config=world), out, episode_fn=fake_episode, progress=False)
    first = read_rows(out / EPISODES_FILE)
    world.write_text("# the same world, commented\ntrolley: {mass: 20.0}\n")  # same content: resumes
    run_sweep(grid(2, env_config=world), out, resume=True, episode_fn=fake_episode, progress=False)
    rows = read_rows(out / EPISODES_FILE)
    assert rows[:2] == first and sorted((r["policy"], r["seed"]) for r in rows[2:]) == [("a", "11"), ("b", "11")]
    world.write_text("trolley:\n  mass: 30.0\n")  # another world under the same name and file
    with pytest.raises(ConfigError, match=r"changed under the same name.*policy 'a', scenario 'straight', "
                                          r"condition 'world' \(2 rows\).*another --out"):
        run_sweep(grid(3, env_config=world), out, resume=True, episode_fn=fake_episode, progress=False)
    assert read_rows(out / EPISODES_FILE) == rows  # nothing run, nothing written


def test_a_failing_episode_is_retried_once_then_recorded(local_ray: None, tmp_path: Path) -> None:
    summary = run_sweep(grid(4), tmp_path, episode_fn=fake_episode, progress=False)
    rows = read_rows(tmp_path / EPISODES_FILE)
    failed = [r for r in rows if r["status"] == "failed"]
    assert len(rows) == 8 and {r["seed"] for r in failed} == {"13"} and len(failed) == 2
    for r in failed:
        assert "RuntimeError: episode 13 broke" in r["error"] and r["attempts"] == "2"
    cell = summary["cells"][0]
    assert cell["episodes"] == 3 and cell["failed"] == 1 and cell["success"]["rate"] == 1.0


def test_retry_failed_reruns_only_the_failed_rows(
    local_ray: None, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """--resume counts a failed row as done; --resume --retry-failed drops it and runs its episode again."""
    run_sweep(grid(4), tmp_path, episode_fn=fake_episode, progress=False)
    path = tmp_path / EPISODES_FILE
    ok = [r for r in read_rows(path) if r["status"] == "ok"]
    run_sweep(grid(4), tmp_path, resume=True, episode_fn=mended_episode, progress=False)
    assert [r["status"] for r in read_rows(path)].count("failed") == 2  # recorded: not run again
    before = path.read_bytes()
    with pytest.raises(ConfigError, match="--retry-failed reruns the failed rows of a sweep that --resume"):
        run_sweep(grid(4), tmp_path, episode_fn=mended_episode, progress=False, retry_failed=True)
    assert path.read_bytes() == before
    summary = run_sweep(grid(4), tmp_path, resume=True, retry_failed=True, episode_fn=mended_episode, progress=False)
    assert "2 failed row(s) dropped; their episodes run again" in capsys.readouterr().err
    rows = read_rows(path)
    assert rows[:6] == ok  # the finished rows kept, in their order
    assert sorted((r["policy"], r["seed"], r["status"], r["attempts"]) for r in rows[6:]) == [
        ("a", "13", "ok", "1"), ("b", "13", "ok", "1")]
    assert summary["episodes"] == 8 and all(c["failed"] == 0 for c in summary["cells"])


def test_a_refused_retry_keeps_the_failed_rows_and_the_summary_keeps_to_the_grid(
    local_ray: None, tmp_path: Path
) -> None:
    """--resume --retry-failed with an address Ray refuses: an error (exit 2), the failed rows still there (they
    are dropped only once Ray is up). A resume with a smaller grid: the summary has only its episodes."""
    out = tmp_path / "out"
    run_sweep(grid(4), out, episode_fn=fake_episode, progress=False)
    before = (out / EPISODES_FILE).read_bytes()
    data = {"name": "fake", "policies": [{"name": "a", "entry_point": REFERENCE},
                                         {"name": "b", "entry_point": REFERENCE, "kwargs": {"cbf": "robust"}}],
            "scenarios": ["straight"], "conditions": [{"name": "world", "env_config": None}],
            "seed_start": 10, "episodes": 4}
    (tmp_path / "fake.yaml").write_text(json.dumps(data))
    run = subprocess.run(
        [sys.executable, "-m", "trolley_env.evaluation.sweep", "--config", str(tmp_path / "fake.yaml"), "--out", str(out),
         "--resume", "--retry-failed", "--address", "no-such-address", "--no-plots"],
        capture_output=True, text=True, timeout=300, cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)},
    )
    assert run.returncode == 2 and "error: --address no-such-address: Ray refused it: " in run.stderr, run.stderr[-2000:]
    assert (out / EPISODES_FILE).read_bytes() == before
    summary = run_sweep(grid(2), out, resume=True, episode_fn=fake_episode, progress=False)
    assert summary["episodes"] == 4 and summary["rows_outside_the_grid"] == 4  # seeds 12 and 13 left out
    assert all(c["episodes"] == 2 and c["failed"] == 0 for c in summary["cells"])


def test_a_local_sweep_ignores_a_cluster_ray_start_noted_here(tmp_path: Path) -> None:
    """Without --address the sweep starts a Ray of its own, even where `ray start` left its note (here: of a
    head that is gone); ray.init() would join (or fail on) the noted cluster."""
    note = Path(tempfile.gettempdir()) / "ray" / "ray_current_cluster"
    kept = note.read_bytes() if note.is_file() else None
    note.parent.mkdir(parents=True, exist_ok=True)
    note.write_text("127.0.0.1:1\n")
    try:
        run = subprocess.run(
            [sys.executable, "-m", "trolley_env.evaluation.sweep", "--config", str(SMOKE), "--out", str(tmp_path),
             "--workers", "1", "--no-plots"],
            capture_output=True, text=True, timeout=600, cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)},
        )
    finally:
        note.unlink() if kept is None else note.write_bytes(kept)
    assert run.returncode == 0, run.stderr[-2000:]
    assert len(read_rows(tmp_path / EPISODES_FILE)) == 8


def test_a_real_unplannable_scenario_is_recorded_as_failed(local_ray: None, tmp_path: Path) -> None:
    scenario = tmp_path / "blocked.yaml"
    scenario.write_text(
        "name: blocked\ntrolleys: 5\nstart: [0.0, 0.0, 0.0]\ngoal: [8.0, 0.0, 0.0]\n"
        "map:\n  bounds: [-3.0, -3.0, 11.0, 3.0]\n  obstacles:\n"
        "    - {type: box, center: [5.0, 0.0], size: [1.0, 6.0], yaw: 0.0}\n"
    )
    config = load_sweep_config({"name": "blocked", "policies": [{"name": "paper", "entry_point": REFERENCE}], "scenarios": [str(scenario)]})
    run_sweep(config, tmp_path / "out", progress=False)
    (row,) = read_rows(tmp_path / "out" / EPISODES_FILE)
    assert row["status"] == "failed" and "PlanningError" in row["error"]


def test_timeouts_are_retried_once_then_failed(local_ray: None, tmp_path: Path) -> None:
    config = load_sweep_config({"name": "slow", "policies": [{"name": "a", "entry_point": REFERENCE}], "scenarios": ["straight"],
                                "timeout_s": 1.0})
    run_sweep(config, tmp_path, episode_fn=slow_episode, progress=False)
    (row,) = read_rows(tmp_path / EPISODES_FILE)
    assert row["status"] == "failed" and row["error"].startswith("timeout") and row["attempts"] == "2"


def test_a_crashed_worker_is_replaced_and_its_episode_retried_once(local_ray: None, tmp_path: Path) -> None:
    run_sweep(grid(3), tmp_path, episode_fn=crashing_episode, progress=False)
    rows = read_rows(tmp_path / EPISODES_FILE)
    assert len(rows) == 6
    crashed = [r for r in rows if r["seed"] == "11"]
    assert len(crashed) == 2 and all(r["status"] == "failed" and r["attempts"] == "2" for r in crashed)
    assert all("died" in r["error"].lower() for r in crashed)
    assert all(r["status"] == "ok" and r["attempts"] == "1" for r in rows if r["seed"] != "11")


def test_the_call_queued_behind_a_timeout_runs_uncharged(local_ray: None, tmp_path: Path) -> None:
    config = load_sweep_config({"name": "slow", "policies": [{"name": "a", "entry_point": REFERENCE}], "scenarios": ["straight"],
                                "seed_start": 10, "episodes": 2, "timeout_s": 2.0})
    with EpisodePool(ray, slow_for_10, size=1) as pool:
        run_sweep(config, tmp_path, progress=False, pool=pool)
    rows = {r["seed"]: r for r in read_rows(tmp_path / EPISODES_FILE)}
    assert rows["10"]["status"] == "failed" and rows["10"]["error"].startswith("timeout")
    assert rows["10"]["attempts"] == "2"
    assert rows["11"]["status"] == "ok" and rows["11"]["attempts"] == "1"


def test_a_pool_keeps_its_actors_warm_across_sweeps(local_ray: None, tmp_path: Path) -> None:
    with EpisodePool(ray, pid_episode, size=1) as pool:
        run_sweep(grid(2), tmp_path / "one", progress=False, pool=pool)
        run_sweep(grid(2, seed_start=20), tmp_path / "two", progress=False, pool=pool)
    pids = {r["steps"] for name in ("one", "two") for r in read_rows(tmp_path / name / EPISODES_FILE)}
    assert len(pids) == 1  # one worker process ran all eight episodes
    with pytest.raises(RuntimeError, match="after close"):
        pool.run([], lambda cell: (), lambda *a: None, 1.0)


def test_a_short_sweep_is_spread_over_the_actors(local_ray: None, tmp_path: Path) -> None:
    config = dataclasses.replace(grid(2), policies=grid(2).policies[:1])  # 2 episodes
    with EpisodePool(ray, pid_episode, size=2) as pool:
        run_sweep(config, tmp_path, progress=False, pool=pool)
    rows = read_rows(tmp_path / EPISODES_FILE)
    assert len(rows) == 2 and len({r["steps"] for r in rows}) == 2  # one episode on each actor's process


def test_a_queued_episode_gets_its_whole_timeout(local_ray: None, tmp_path: Path) -> None:
    """Two episodes queued at once on one actor, each 0.6 timeout_s: neither clock counts the wait."""
    config = dataclasses.replace(grid(2), policies=grid(2).policies[:1], timeout_s=5.0)
    with EpisodePool(ray, functools.partial(sleepy_episode, 3.0), size=1) as pool:
        run_sweep(config, tmp_path, progress=False, pool=pool)
    rows = read_rows(tmp_path / EPISODES_FILE)
    assert len(rows) == 2 and all(r["status"] == "ok" and r["attempts"] == "1" for r in rows), rows
    assert len({r["steps"] for r in rows}) == 1  # both ran on the one actor, one after the other


def test_a_new_actors_start_up_is_on_no_clock(local_ray: None, tmp_path: Path) -> None:
    """An actor that takes 5 s to start, episodes with timeout_s 2.5: they run once, in time."""
    config = dataclasses.replace(grid(2), policies=grid(2).policies[:1], timeout_s=2.5)
    with EpisodePool(ray, SlowToStart(5.0, pid_episode), size=1) as pool:
        run_sweep(config, tmp_path, progress=False, pool=pool)
    rows = read_rows(tmp_path / EPISODES_FILE)
    assert len(rows) == 2 and all(r["status"] == "ok" and r["attempts"] == "1" for r in rows), rows


@pytest.mark.slow
def test_the_cli_runs_on_an_existing_cluster(tmp_path: Path) -> None:
    """``--address``: a Ray head started apart (``ray start --head``), the sweep a separate process."""
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    head = subprocess.Popen(
        [sys.executable, "-m", "ray.scripts.scripts", "start", "--head", "--block", f"--port={port}", "--num-cpus=2",
         "--include-dashboard=false", "--node-ip-address=127.0.0.1"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True,
    )
    try:
        run = subprocess.run(
            [sys.executable, "-m", "trolley_env.evaluation.sweep", "--config", str(SMOKE), "--address", f"127.0.0.1:{port}",
             "--out", str(tmp_path), "--no-plots"],
            capture_output=True, text=True, timeout=600, cwd=ROOT,
        )
    finally:
        os.killpg(head.pid, signal.SIGTERM)
        head.wait(120)
        # `ray start` notes its head here for a later ray.init() to join; stopped by a signal, it leaves the note
        note = Path(tempfile.gettempdir()) / "ray" / "ray_current_cluster"
        if note.is_file() and note.read_text().strip().endswith(f":{port}"):
            note.unlink()
    assert run.returncode == 0, run.stderr[-2000:]
    rows = read_rows(tmp_path / EPISODES_FILE)
    assert len(rows) == 8 and all(r["status"] == "ok" and r["attempts"] == "1" for r in rows)


@pytest.mark.parametrize("scheme", ["", "ray://"])
def test_an_address_where_no_cluster_answers_fails_at_once(tmp_path: Path, scheme: str) -> None:
    """Ray would retry an unreachable GCS for minutes; the CLI names the address before it makes anything.
    (A process of its own: in this one the tests' local Ray may be up, and then --address is not used.)"""
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]  # nothing listens there once the socket is closed
    address = f"{scheme}127.0.0.1:{port}"
    run = subprocess.run(
        [sys.executable, "-m", "trolley_env.evaluation.sweep", "--config", str(SMOKE), "--address", address,
         "--out", str(tmp_path / "out"), "--no-plots"],
        capture_output=True, text=True, timeout=120, cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)},
    )
    assert run.returncode == 2, run.stderr[-2000:]
    assert f"error: --address {address}: no Ray cluster answers there (Connection refused)" in run.stderr
    assert not (tmp_path / "out").exists()
