"""``python -m trolley_env.evaluation.sweep``: run a sweep file's grid on Ray (:mod:`.run`), print its table."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path

from trolley_env.config import ConfigError
from trolley_env.evaluation.outputs import stop_signal
from trolley_env.evaluation.sweep.grid import load_sweep_config
from trolley_env.evaluation.sweep.rows import EPISODES_FILE, read_rows
from trolley_env.evaluation.sweep.run import run_sweep
from trolley_env.evaluation.sweep.summary import markdown_table
from trolley_env.strict import positive_int

PROG = "python -m trolley_env.evaluation.sweep"


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``python -m trolley_env.evaluation.sweep``."""
    parser = argparse.ArgumentParser(
        prog=PROG, description="Run a sweep file's grid of episodes on Ray (rows as they finish) and print its table."
    )
    parser.add_argument("--config", required=True, help="sweep YAML (configs/sweeps/*.yaml)")
    parser.add_argument("--address", help="Ray cluster address (auto, ray://host:10001); default: a local Ray")
    parser.add_argument("--out", help="output folder (default: sweeps/<name>)")
    parser.add_argument("--resume", action="store_true", help="keep OUT's rows, run only the missing episodes")
    parser.add_argument("--retry-failed", action="store_true",
                        help="with --resume: drop OUT's failed rows and run their episodes again")
    parser.add_argument("--workers", type=positive_int, help="local Ray: number of CPUs (default: all)")
    parser.add_argument("--no-plots", action="store_true", help="skip OUT/plots")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """The CLI; returns the exit status (0 ok, 2 bad input, 130 stopped by Ctrl-C, 143 by SIGTERM; either way the
    rows that finished are kept, whole)."""
    args = build_parser().parse_args(argv)
    out = Path(args.out or "sweeps")
    try:
        config = load_sweep_config(args.config)
        out = Path(args.out or Path("sweeps") / config.name)
        if not args.no_plots and (out / "plots").exists() and not (out / "plots").is_dir():
            raise ConfigError(f"--out {out}: {out / 'plots'} is a file, where the plots go (or give --no-plots)")
        summary = run_sweep(config, out, args.resume, args.address, args.workers, retry_failed=args.retry_failed)
        if not args.no_plots:
            from trolley_env.evaluation.sweep.plots import plot_sweep  # matplotlib only when plotting

            plot_sweep(read_rows(out / EPISODES_FILE), summary, out / "plots")
    except (ConfigError, OSError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as stop:  # the rows that finished are in the file, whole
        name, status = stop_signal(stop)
        print(f"\nstopped ({name}): the finished episodes are in {out / EPISODES_FILE}; --resume runs the rest",
              file=sys.stderr)
        return status
    print(markdown_table(summary["cells"]), file=sys.stderr)  # the table for people, as the evaluation CLIs do
    print(json.dumps({"out": str(out), "episodes": summary["episodes"]}))  # stdout: one JSON document
    return 0
