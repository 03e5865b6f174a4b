"""The sweep CLI stopped by SIGTERM (``kill PID``, ``timeout``, a batch scheduler) as by Ctrl-C: the finished rows
whole, a hint to resume, exit status 143, Ray shut down with it."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
import yaml

from trolley_env.config import ConfigError
from trolley_env.evaluation.sweep.rows import EPISODES_FILE, read_rows

ROOT = Path(__file__).resolve().parents[1]
SMOKE = ROOT / "configs" / "sweeps" / "smoke.yaml"


def _rows_so_far(path: Path) -> list[dict[str, Any]]:
    """The rows of a file being written: [] while its last one is still being written."""
    try:
        return read_rows(path)
    except ConfigError:
        return []


@pytest.mark.slow
def test_a_sigterm_stops_a_sweep_as_ctrl_c_does(tmp_path: Path) -> None:
    """Before: ray.init's own SIGTERM handler ended the CLI on the spot (exit 1, no word of what was kept).
    Now the sweep stops as after Ctrl-C: the finished rows whole, a hint to resume, exit 143, Ray shut down."""
    grid = yaml.safe_load(SMOKE.read_text())
    grid.update(scenarios=["straight"], episodes=40, policies=grid["policies"][:1])  # far more than it will run
    config = tmp_path / "long.yaml"
    config.write_text(yaml.safe_dump(grid))
    out = tmp_path / "out"
    child = subprocess.Popen(
        [sys.executable, "-m", "trolley_env.evaluation.sweep", "--config", str(config), "--out", str(out),
         "--workers", "1", "--no-plots"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True, cwd=ROOT,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
    )
    try:
        deadline = time.monotonic() + 300.0
        while not _rows_so_far(out / EPISODES_FILE):  # a row has landed: it is dispatching
            assert child.poll() is None and time.monotonic() < deadline, child.communicate()[1][-2000:]
            time.sleep(0.5)
        child.send_signal(signal.SIGTERM)
        stdout, err = child.communicate(timeout=120)
    finally:
        if child.poll() is None:
            os.killpg(child.pid, signal.SIGKILL)
    assert child.returncode == 143, err[-2000:]
    assert f"stopped (SIGTERM): the finished episodes are in {out / EPISODES_FILE}; --resume runs the rest" in err
    assert "Traceback" not in err and stdout == ""
    rows = read_rows(out / EPISODES_FILE)
    assert 1 <= len(rows) < 40 and all(r["status"] == "ok" for r in rows)  # whole rows only
    deadline = time.monotonic() + 30.0  # Ray's own processes follow the driver out
    while time.monotonic() < deadline:
        try:
            os.killpg(child.pid, 0)
        except ProcessLookupError:
            break
        time.sleep(0.2)
    else:
        pytest.fail("a process of the sweep's Ray outlived it")
