"""agents.train_ppo stopped by SIGTERM (``kill PID``, ``timeout``, a batch scheduler) as by Ctrl-C: its training
workers closed, a hint of what to do next, exit status 143."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from tests.agents_helpers import tiny_config


def _group_alive(pgid: int) -> bool:
    try:
        os.killpg(pgid, 0)
    except ProcessLookupError:
        return False
    return True


@pytest.mark.slow
def test_a_sigterm_stops_training_as_ctrl_c_does_and_leaves_no_worker(tmp_path: Path) -> None:
    """Before: Python's default SIGTERM ended the process on the spot (no hint, its SubprocVecEnv workers left to
    notice their pipe closing). Now the run unwinds: the training and the evaluation workers are stopped (no
    process of its group is left)."""
    config = tiny_config(tmp_path, shield=True)
    data = yaml.safe_load(config.read_text())
    data.update(timesteps=1_000_000, vec_env="subproc", checkpoint_every=500_000)  # it is stopped long before
    data["eval"]["workers"] = 2  # the held-out evaluations in worker processes too (they run every 512 steps)
    config.write_text(yaml.safe_dump(data))
    out = tmp_path / "run"
    child = subprocess.Popen(
        [sys.executable, "-m", "agents.train_ppo", "--config", str(config), "--out", str(out)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
        cwd=Path(__file__).resolve().parents[1],
    )
    try:
        deadline = time.monotonic() + 180.0
        while not (out / "config.yaml").exists():  # written once the envs and PPO are built: it is training
            assert child.poll() is None and time.monotonic() < deadline, child.stderr.read() if child.stderr else ""
            time.sleep(0.2)
        time.sleep(3.0)  # inside model.learn
        child.send_signal(signal.SIGTERM)
        _, err = child.communicate(timeout=120)
    finally:
        if child.poll() is None:
            os.killpg(child.pid, signal.SIGKILL)
    assert child.returncode == 143, err
    assert f"stopped (SIGTERM): no checkpoint in {out} yet" in err, err
    assert "Traceback" not in err, err
    deadline = time.monotonic() + 10.0  # multiprocessing's forkserver follows its parent out within moments
    while _group_alive(child.pid) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not _group_alive(child.pid), "a training worker outlived the run"
