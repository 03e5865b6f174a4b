"""``python -m baselines.sweep`` moved: sweeps are part of the evaluation layer now.

Run ``python -m trolley_env.evaluation.sweep`` with the same arguments; this one says so on stderr and runs it.
"""

from __future__ import annotations

import sys

from trolley_env.evaluation.sweep.cli import PROG, main

if __name__ == "__main__":
    print(f"note: python -m baselines.sweep moved to {PROG}; running that", file=sys.stderr)
    sys.exit(main())
