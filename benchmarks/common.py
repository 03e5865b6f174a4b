"""What the benchmark scripts share: the ``machine`` entry of their JSON output.

The scripts run as ``python benchmarks/bench_x.py``, which puts this folder on ``sys.path``, so they
import this module as ``common``.
"""

from __future__ import annotations

import os
import platform


def machine_info() -> dict[str, object]:
    """The machine a benchmark ran on: ``{"cpu", "cores", "python", "platform"}``."""
    return {
        "cpu": platform.processor() or platform.machine(),
        "cores": os.cpu_count(),
        "python": platform.python_version(),
        "platform": platform.platform(),
    }
