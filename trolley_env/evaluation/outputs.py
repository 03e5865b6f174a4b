"""What the evaluation CLIs write: the JSON file, the figure panels, the video, a summary table.

Both CLIs take the same output options (:func:`add_output_args`), checked before anything runs
(:func:`checked_outputs`), and end the same way (:func:`run_cli`: the report, the exit code, Ctrl-C). The bag of ``--record DIR`` is written during the run
(:mod:`trolley_env.evaluation.recording`); its directory is checked here (:func:`check_record_dir`);
``--json`` and ``--plot`` by :func:`trolley_env.files.check_output_paths`.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from trolley_env.backends.base import BackendError
from trolley_env.config import ConfigError
from trolley_env.evaluation.episode import EpisodeLog
from trolley_env.evaluation.metrics import BREAKS, summarize
from trolley_env.evaluation.runner import EvaluationAborted
from trolley_env.evaluation.video import Recording, check_video_path, write_video
from trolley_env.files import check_output_paths, write_json
from trolley_env.planning import PlanningError


#: The endings the summary table has a column of; any other (a stale pose, a lost link) is named in its last.
COUNTED = frozenset({"goal_reached", *BREAKS, "collision", "time_limit"})
#: What bad input raises in an evaluation CLI: ``error: ...`` and exit status 2 (:func:`run_cli`).
BAD_INPUT: tuple[type[Exception], ...] = (ConfigError, PlanningError, BackendError, OSError)


@dataclass(frozen=True)
class Outputs:
    """What an evaluation CLI was asked to write, checked (:func:`checked_outputs`); ``None``: not asked."""

    json: str | None = None  #: ``--json FILE``
    plot: str | None = None  #: ``--plot DIR``
    video: Path | None = None  #: ``--video FILE`` (.gif)
    record: Path | None = None  #: ``--record DIR``, checked (the bag is made there when the run starts)
    recording: Recording | None = None  #: the video's frames, collected during the run (with ``video``)


def add_output_args(parser: argparse.ArgumentParser) -> None:
    """The evaluation CLIs' output options: ``--json``, ``--plot``, ``--video`` and ``--record``."""
    parser.add_argument("--json", metavar="FILE", help="also write the JSON object to FILE")
    parser.add_argument("--plot", metavar="DIR", help="write the figure panels as PNG to DIR")
    parser.add_argument("--video", metavar="FILE", help="record the (first) episode as an animated GIF (.gif)")
    parser.add_argument("--record", metavar="DIR", help="write the run as a rosbag2 bag (MCAP) to DIR (new or empty)")


def checked_outputs(args: argparse.Namespace, reads: Mapping[str, Sequence[Path]] | None = None) -> Outputs:
    """:func:`add_output_args`'s options checked before anything runs, so a run's results are not lost at its
    end: the video's suffix, the outputs apart from each other and from the run's inputs (:func:`check_apart`),
    the JSON file, the plot folder and the
    video's folder (:func:`~trolley_env.files.check_output_paths`), then the bag's folder
    (:func:`check_record_dir`).

    Raises:
        ConfigError, OSError: naming the option and what is wrong.
    """
    video = None if args.video is None else check_video_path(args.video)
    check_apart(args, reads)
    check_output_paths(args.json, args.plot, args.video)
    record = None if args.record is None else check_record_dir(args.record)
    return Outputs(args.json, args.plot, video, record, None if video is None else Recording())


#: the options that may name a file the run reads
INPUT_OPTIONS = ("model", "controller", "config", "scenario", "link")


def check_apart(args: argparse.Namespace, reads: Mapping[str, Sequence[Path]] | None = None) -> None:
    """Refuse outputs that would land on each other (the same path; anything inside the bag's folder, which
    holds the bag alone) or on a file the run reads: one that ``--controller``, ``--config``, ``--scenario``,
    ``--link`` or ``--model`` names, or one of ``reads`` (an option's files the CLI knows, e.g. ``--model``'s
    run folder's): each would be lost or destroyed at the end of the run.

    Raises:
        ConfigError: naming both options.
    """
    outputs = [(f"--{k}", Path(v).resolve()) for k in ("json", "video", "plot", "record") if (v := getattr(args, k, None))]
    for i, (flag, path) in enumerate(outputs):
        for other, place in outputs[i + 1:]:
            inside = (other == "--record" and place in path.parents) or (flag == "--record" and path in place.parents)
            if path == place or inside:
                raise ConfigError(f"{flag} {path} and {other} {place}: one would land on the other; give each its own place")
    named = {f"--{k}": [Path(getattr(args, k))] for k in INPUT_OPTIONS if getattr(args, k, None)}
    inputs = [(flag, f.resolve()) for flag, files in {**named, **(reads or {})}.items() for f in files if f.is_file()]
    for flag, path in outputs:
        for key, source in inputs:
            if path == source:
                raise ConfigError(f"{flag} {path}: it is {key}'s {source.name}, which the run reads; write elsewhere")


def check_record_dir(path: str | Path) -> Path:
    """``--record DIR`` checked before anything runs: absent or empty, and writable (proved by creating it,
    then removing what was created: the bag is made when the run starts).

    Raises:
        ConfigError: naming ``--record``: a file, a directory that is not empty, one that cannot be written,
            or the ``rosbags`` package (the ``real`` extra) is missing.
    """
    try:
        from trolley_env.real.bag import check_record_dir as check  # rosbags only when recording
    except ImportError as err:
        raise ConfigError(f"--record {path}: recording needs the 'real' extra (pip install '.[real]'): {err}") from None
    return check(path)


def write_outputs(
    text: str,
    logs: Sequence[EpisodeLog],
    json_path: str | None = None,
    plot_dir: str | None = None,
    video: Path | None = None,
    recording: Recording | None = None,
) -> list[str]:
    """``--json FILE`` (``text``), ``--plot DIR`` (one folder per episode when there are several) and
    ``--video FILE`` (the ``recording``'s frames), each only when asked for, each tried whatever another
    did. Returns what failed, one message per output naming its flag (empty: all written)."""
    failed = []
    if json_path:
        try:
            write_json(Path(json_path), text)
        except OSError as err:
            failed.append(str(err))  # names --json
    if plot_dir:
        from trolley_env.evaluation.plots import plot_episode  # matplotlib only when plotting

        try:
            for i, log in enumerate(logs):
                plot_episode(log, Path(plot_dir) / (f"episode_{i:03d}" if len(logs) > 1 else ""))
        except OSError as err:
            failed.append(f"--plot {plot_dir}: cannot write: {err.strerror or err}")
    if video is not None and recording is not None:  # both or neither
        try:
            write_video(recording.frames, video, recording.fps)
        except OSError as err:
            failed.append(str(err))  # names --video
    return failed


def report(
    head: dict[str, Any],
    run: Sequence[EpisodeLog] | EvaluationAborted,
    label: str,
    outputs: Outputs = Outputs(),
) -> tuple[str, list[str]]:
    """An evaluation CLI's end: the JSON text (``head``'s keys, then :func:`summarize`'s), written with the
    figures and the video ``outputs`` asks for (:func:`write_outputs`), and the summary table on stderr.
    Returns the text (the CLI prints it on stdout, so the results outlive a failed output) and what could
    not be written (:func:`write_outputs`).

    A run that an episode stopped (``run`` an :class:`EvaluationAborted`) is reported the same way over the
    episodes that finished, with ``"aborted": {"episode", "episodes", "error"}`` in the JSON (``episode`` the
    0-based index of the one that failed, ``episodes`` how many were asked for) and the table's label
    saying where it stopped; the CLI then prints the error and exits 2.
    """
    logs = run.logs if isinstance(run, EvaluationAborted) else run
    result = {**head, **summarize(logs)}
    if isinstance(run, EvaluationAborted):
        result["aborted"] = {"episode": run.episode, "episodes": run.episodes, "error": str(run.error)}
        label = f"{label} (stopped: episode {run.episode + 1} of {run.episodes} failed)"
    text = json.dumps(result, indent=2)
    failed = write_outputs(text, logs, outputs.json, outputs.plot, outputs.video, outputs.recording)
    print(summary_table(result, label), file=sys.stderr)
    return text, failed


@dataclass(frozen=True)
class Plan:
    """What an evaluation CLI runs once its inputs are read: ``episodes(outputs)`` (recording into the checked
    ``outputs``), reported under ``label`` with ``head``'s keys first in the JSON (:func:`report`)."""

    episodes: Callable[[Outputs], list[EpisodeLog]]
    label: str
    head: dict[str, Any] = field(default_factory=dict)


def run_cli(
    args: argparse.Namespace,
    prepare: Callable[[], Plan],
    errors: tuple[type[Exception], ...] = BAD_INPUT,
    reads: Mapping[str, Sequence[Path]] | None = None,
) -> int:
    """An evaluation CLI after its arguments are parsed: the outputs checked (:func:`checked_outputs`, with the
    files ``reads`` names as the run's inputs), then ``prepare()`` (its configs, policy and checks), the
    episodes, the report (:func:`report`, :func:`finish`). ``errors`` print ``error: ...`` and give exit
    status 2; Ctrl-C gives 130, SIGTERM 143 (:func:`interrupted`). Returns the exit status."""
    outputs: Outputs | None = None
    writing = False
    with sigterm_as_interrupt():
        try:
            outputs = checked = checked_outputs(args, reads)  # before anything runs
            plan = prepare()
            run = collect(lambda: plan.episodes(checked))
            writing = True
            text, failed = report(plan.head, run, plan.label, checked)
        except errors as err:
            print(f"error: {err}", file=sys.stderr)
            return 2
        except KeyboardInterrupt as stop:
            return interrupted(None if outputs is None else outputs.record, writing, stop)
        return finish(text, run, failed)


#: exit status of a run Ctrl-C stopped: 128 + SIGINT, as a shell reports it
INTERRUPTED_STATUS = 130


class Terminated(KeyboardInterrupt):
    """A SIGTERM taken as Ctrl-C by :func:`sigterm_as_interrupt`: it unwinds as a ``KeyboardInterrupt`` does
    (the env's ``close`` stops the robots, the bag closes); the run's exit status is :attr:`status`."""

    status = 128 + int(signal.SIGTERM)  #: 143, as a shell reports a process SIGTERM ended


#: a SIGTERM this soon (s) after the one that interrupted the run is its cleanup's to survive; a later one interrupts
#: again (the first one's exception was lost: a native library swallowed it)
SIGTERM_GRACE_S = 5.0


@contextlib.contextmanager
def sigterm_as_interrupt() -> Iterator[None]:
    """Inside it, SIGTERM (``kill PID``, ``timeout``, ``docker stop``, systemd) stops a run as Ctrl-C does: the
    env's ``close`` sends zero twists at once, the bag closes with an ABORTED event, exit 143
    (:class:`Terminated`). Python's default for SIGTERM ends the process on the spot, leaving the robots on
    their last command until their ``cmd_vel`` timeout and the episode's bag unwritten. A repeated SIGTERM within
    :data:`SIGTERM_GRACE_S` of the one that interrupted is ignored, while the stop and the bag's closing run (else
    it would cut them short; SIGKILL still ends the process); a later one interrupts again, in case the first
    one's exception was swallowed on its way (CasADi's solvers did so: ``baselines.mpc`` now relays it). The
    previous handler is back afterwards. Main thread only (where Python runs signal handlers); elsewhere it
    changes nothing."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    fired_at: list[float] = []

    def interrupt(signum: int, frame: Any) -> None:
        now = time.monotonic()
        if fired_at and now - fired_at[-1] < SIGTERM_GRACE_S:  # the first one's cleanup is under way: let it finish
            return
        fired_at.append(now)
        raise Terminated(f"signal {signum}")

    before = signal.signal(signal.SIGTERM, interrupt)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, before)


def collect(run_episodes: Callable[[], list[EpisodeLog]]) -> list[EpisodeLog] | EvaluationAborted:
    """The episodes ``run_episodes()`` returns, or the :class:`EvaluationAborted` an episode after the first
    raised (it keeps the episodes before it, which :func:`report` then reports)."""
    try:
        return run_episodes()
    except EvaluationAborted as stopped:
        return stopped


def finish(text: str, run: Sequence[EpisodeLog] | EvaluationAborted, failed: Sequence[str] = ()) -> int:
    """An evaluation CLI's last lines: :func:`report`'s JSON text on stdout, then, on stderr, each output
    that could not be written (``failed``) and the error of a run an episode stopped. Returns the exit
    code: 0, or 2 when an output failed or the run was stopped."""
    print(text)
    for message in failed:
        print(f"error: {message}", file=sys.stderr)
    if isinstance(run, EvaluationAborted):  # its episodes are in the JSON above
        print(f"error: {run}", file=sys.stderr)
    return 2 if failed or isinstance(run, EvaluationAborted) else 0


def interrupted(record: Path | None, writing: bool = False, stop: KeyboardInterrupt | None = None) -> int:
    """An evaluation CLI stopped by Ctrl-C or SIGTERM (``stop``; the env's ``close`` has stopped the robots):
    says what was kept, no traceback; returns the exit status (130 for Ctrl-C, 143 for SIGTERM:
    :class:`Terminated`). ``writing``: the stop came while the outputs were being written (each is written
    whole: those before the stop are there)."""
    started = record is not None and record.is_dir() and any(record.iterdir())  # the bag opens with the run
    kept = f"; the bag in {record} holds the run up to the stop" if started else ""
    what = ("while the outputs were written: those written before the stop are whole, the rest missing"
            if writing else "no results written")
    how, status = stop_signal(stop)
    print(f"\nstopped ({how}): {what}{kept}", file=sys.stderr)
    return status


def stop_signal(stop: KeyboardInterrupt | None) -> tuple[str, int]:
    """What stopped a run, as the CLIs name it, and the exit status it gives: ``("SIGTERM", 143)`` for a
    :class:`Terminated`, else ``("Ctrl-C", 130)``."""
    return ("SIGTERM", stop.status) if isinstance(stop, Terminated) else ("Ctrl-C", INTERRUPTED_STATUS)


def summary_table(summary: dict[str, Any], label: str) -> str:
    """A short Markdown table of :func:`~trolley_env.evaluation.metrics.summarize`'s result, for the terminal."""
    n, terms = summary["episodes"], summary["terminations"]
    dist, goal = summary["distance_error_cm"], summary["time_to_goal_s"]["mean"]
    shield = summary.get("shield_intervention_rate")
    cells = [
        label,
        str(n),
        f"{100 * summary['success_rate']:.0f}%",
        str(sum(terms.get(r, 0) for r in BREAKS)),
        str(terms.get("collision", 0)),
        str(terms.get("time_limit", 0)),
        f"{dist['mean']:.2f} / {dist['max']:.2f}",
        f"{max(summary['phi_max_deg']):.1f}",
        "-" if goal is None else f"{goal:.1f}",
        "-" if shield is None else f"{100 * shield:.0f}%",
        ", ".join(f"{count} {reason}" for reason, count in sorted(terms.items()) if reason not in COUNTED) or "-",
    ]
    head = ["policy", "episodes", "success", "breaks", "collisions", "time-outs", "mean / max abs(L - L_ref) (cm)",
            "max abs(phi) (deg)", "time to goal (s)", "shield changed", "other endings"]
    return "\n".join(["| " + " | ".join(head) + " |", "|" + "---|" * len(head), "| " + " | ".join(cells) + " |"])
