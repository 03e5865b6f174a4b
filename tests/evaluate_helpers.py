"""Running ``python -m baselines.evaluate`` as a user would, for the evaluation CLI's tests."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def run_cli(*args: str) -> subprocess.CompletedProcess[str]:
    """``python -m baselines.evaluate ARGS`` in the repository root: its exit code, stdout and stderr."""
    return subprocess.run(
        [sys.executable, "-m", "baselines.evaluate", *args],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
