"""What the benchmark scripts share: the ``machine`` entry of their JSON output.

The scripts run as ``python benchmarks/bench_x.py``, which puts this folder on ``sys.path``, so they
import this module as ``common``.
"""

from __future__ import annotations

import importlib.util
import os
import platform
from pathlib import Path
from types import ModuleType


def cpu_model() -> str:
    """The CPU's model name and its widest vector extension (``/proc/cpuinfo``; the architecture elsewhere)."""
    try:
        text = open("/proc/cpuinfo").read()
    except OSError:
        return platform.processor() or platform.machine()
    name = next((line.split(":", 1)[1].strip() for line in text.splitlines() if line.startswith("model name")), "")
    flags = next((line.split(":", 1)[1].split() for line in text.splitlines() if line.startswith("flags")), [])
    widest = next((f for f in ("avx512f", "avx2", "avx", "sse4_2") if f in flags), "")
    return " ".join(part for part in (name or platform.machine(), widest.upper()) if part)


def machine_info() -> dict[str, object]:
    """The machine a benchmark ran on: ``{"cpu", "cores", "python", "platform"}``."""
    return {
        "cpu": cpu_model(),
        "cores": os.cpu_count(),
        "python": platform.python_version(),
        "platform": platform.platform(),
    }


def emulator_process() -> ModuleType:
    """The tests' emulator launcher (``tests/emulator_process.py``: ``EmulatorProcess``, ``free_endpoint``),
    loaded from its file: it is test and benchmark tooling, not part of the installed package."""
    path = Path(__file__).resolve().parents[1] / "tests" / "emulator_process.py"
    spec = importlib.util.spec_from_file_location("emulator_process", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module
