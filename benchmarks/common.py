"""What the benchmark scripts share: the ``machine`` entry of their JSON output, and the machinery that runs
two revisions side by side in paired rounds (:class:`Worker`, :func:`serve`, :func:`bootstrap_median`).

The scripts run as ``python benchmarks/bench_x.py``, which puts this folder on ``sys.path``, so they
import this module as ``common``.
"""

from __future__ import annotations

import argparse
import datetime
import hashlib
import importlib.util
import json
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
import traceback
from collections.abc import Callable, Sequence
from pathlib import Path
from types import ModuleType
from typing import Any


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


# --- two revisions side by side (bench_env.py --baseline, bench_train.py) ---------------------------------
#
# Each implementation runs in its own persistent worker process: the benchmark script itself, started with
# ``--worker ROOT``, ``cwd=ROOT`` and ``PYTHONPATH=ROOT`` (ROOT: /work/main for the working tree, or a
# revision extracted with ``git archive``). PYTHONPATH wins over the editable install's finder (which sits
# at the end of ``sys.meta_path``) for ``trolley_env``, ``agents`` and ``baselines``; ``trolley_env.configs``
# (``configs/`` mapped by setup.py's package_dir) is found in an extracted tree through the symlink
# ``trolley_env/configs -> ../configs`` added on extraction. :func:`tree_check` proves every import.

REPO = Path(__file__).resolve().parents[1]
TREE_PACKAGES = ("trolley_env", "agents", "baselines")
BENCH_TMP = Path(os.environ.get("TMPDIR", "/tmp")) / "trolley_bench"


def git(*args: str, repo: Path = REPO) -> str:
    """``git -C repo ARGS`` (read-only commands only), stripped stdout."""
    return subprocess.run(["git", "-C", str(repo), *args], check=True, capture_output=True, text=True).stdout.strip()


#: The revision before the speed work, the default baseline of the side-by-side benchmarks.
DEFAULT_BASELINE = "8664a5b"


def add_revision_args(parser: argparse.ArgumentParser) -> None:
    """``--baseline REV`` (the old implementation) and ``--new WORKTREE|REV`` (the new one), as
    :func:`revision_tree` takes them."""
    parser.add_argument(
        "--baseline", metavar="REV", default=DEFAULT_BASELINE, help="the old implementation (a git revision)"
    )
    parser.add_argument(
        "--new", metavar="REV", default="WORKTREE", help="the new one: WORKTREE (default: this checkout) or a revision"
    )


class TreeError(RuntimeError):
    """A process imported the project from another tree than the one it was to measure (bad input: an
    editable install of another checkout, a revision that was not extracted): an ``error: ...``, not a bug."""


def run_cli(main: Callable[[], object]) -> None:
    """A benchmark script's entry point: ``main()``, with bad input (a config or scenario error, a missing
    file or run folder, a failed subprocess, a lost robot link) printed as ``error: ...`` and exit status 2
    instead of a traceback, and Ctrl-C as exit status 130 (a SIGTERM taken as Ctrl-C: 143); a bug keeps its
    traceback."""
    try:
        status = main()
    except KeyboardInterrupt as stop:  # Ctrl-C, or SIGTERM where the script takes it so (sigterm_as_interrupt)
        print("\nstopped", file=sys.stderr)
        raise SystemExit(getattr(stop, "status", 130)) from None  # trolley_env's Terminated: 143
    except (OSError, subprocess.CalledProcessError, ValueError, RuntimeError) as err:
        if not _bad_input(err):
            raise
        print(f"error: {err}", file=sys.stderr)
        raise SystemExit(2) from None
    raise SystemExit(status if isinstance(status, int) else 0)


def _bad_input(err: BaseException) -> bool:
    """Whether ``err`` is what bad input raises (the project's errors are imported from the ``trolley_env``
    on the path, only now: a worker of an old tree has its own, or none of them)."""
    if isinstance(err, (OSError, subprocess.CalledProcessError, TreeError)):
        return True
    try:
        from trolley_env.backends.base import BackendError
        from trolley_env.config import ConfigError
        from trolley_env.planning import PlanningError
    except ImportError:
        return False
    return isinstance(err, (ConfigError, PlanningError, BackendError))


def write_coordinator_json(path: str | Path, result: dict[str, Any]) -> None:
    """``--json``'s file of a script whose workers run old trees, written whole by this checkout's
    :func:`trolley_env.files.write_json` (imported here, in the coordinator, as in
    :func:`check_coordinator_args`)."""
    from trolley_env.files import write_json

    write_json(Path(path), json.dumps(result, indent=1))


def check_coordinator_args(
    parser: argparse.ArgumentParser,
    args: argparse.Namespace,
    positive: Sequence[str] = (),
    non_negative: Sequence[str] = (),
) -> None:
    """The arguments of a script whose workers run old trees, checked in the coordinator alone: the counts
    named in ``positive`` (>= 1) and ``non_negative`` (>= 0), and ``--json``, as
    :mod:`trolley_env.strict`'s and :mod:`trolley_env.files`' argparse types check every other script's; ``parser.error`` naming the flag
    otherwise. The script declares them ``type=int`` because its workers parse the same arguments with the
    old tree's ``trolley_env`` first on their path (which may not have those types): both modules
    are imported here, in the coordinator, from this checkout."""
    import trolley_env.files as files
    import trolley_env.strict as strict

    checks = [(name, strict.positive_int) for name in positive] + [(n, strict.non_negative_int) for n in non_negative]
    for name, check in checks:
        try:
            check(str(getattr(args, name)))
        except argparse.ArgumentTypeError as err:
            parser.error(f"argument --{name.replace('_', '-')}: {err}")
    if getattr(args, "json", None):
        try:
            files.output_file(str(args.json))
        except argparse.ArgumentTypeError as err:
            parser.error(f"argument --json: {err}")


def revision_tree(rev: str, repo: Path = REPO) -> tuple[Path, dict[str, object]]:
    """A source tree for ``rev`` and what it is: ``"WORKTREE"`` is ``repo`` itself (uncommitted edits included),
    anything else is extracted once (``git archive``, cached by commit) under ``$TMPDIR/trolley_bench/`` (``/tmp``
    without ``TMPDIR``), and kept there for the next run."""
    if rev == "WORKTREE":
        sha, root = git("rev-parse", "HEAD", repo=repo), repo
        modified = len(git("status", "--porcelain", "--untracked-files=no", repo=repo).splitlines())
    else:
        sha, modified = git("rev-parse", "--verify", f"{rev}^{{commit}}", repo=repo), 0
        root = BENCH_TMP / sha[:12]
        if not (root / ".extracted").exists():
            _extract(sha, root, repo)
    subject = git("log", "-1", "--format=%s", sha, repo=repo)[:100]
    return root, {"rev": rev, "commit": sha, "root": str(root), "modified_files": modified, "subject": subject}


def _extract(sha: str, root: Path, repo: Path) -> None:
    """``git archive sha`` into ``root`` (atomically), plus the ``trolley_env/configs`` symlink."""
    BENCH_TMP.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f"{sha[:12]}.", dir=BENCH_TMP))
    archive = subprocess.run(["git", "-C", str(repo), "archive", sha], check=True, capture_output=True).stdout
    subprocess.run(["tar", "-x", "-C", str(staging)], input=archive, check=True)
    link = staging / "trolley_env" / "configs"
    if (staging / "configs" / "__init__.py").exists() and not link.exists():
        link.symlink_to(Path("..") / "configs", target_is_directory=True)
    (staging / ".extracted").write_text(sha + "\n")
    shutil.rmtree(root, ignore_errors=True)
    staging.rename(root)


def tree_check(root: str | Path) -> dict[str, str]:
    """Where this process imported the project from; raises :class:`TreeError` unless every package, every
    loaded submodule and ``trolley_env.configs`` come from ``root``."""
    from importlib import import_module, resources

    root = Path(root).resolve()
    found = {name: str(Path(import_module(name).__file__ or "").resolve()) for name in TREE_PACKAGES}
    found["trolley_env.configs"] = str(Path(str(resources.files("trolley_env.configs"))).resolve())
    for name, module in list(sys.modules.items()):
        if name.split(".")[0] in TREE_PACKAGES and getattr(module, "__file__", None):
            found.setdefault(name, str(Path(module.__file__).resolve()))
    wrong = {name: where for name, where in found.items() if not Path(where).is_relative_to(root)}
    if wrong or not Path(found["trolley_env.configs"]) == root / "configs":
        hint = ""
        if set(wrong) <= {"trolley_env.configs"}:  # the editable install maps the packaged configs elsewhere
            hint = (f" (the editable install's trolley_env.configs is {found['trolley_env.configs']}: run "
                    f"'pip install --no-deps -e {root}' to benchmark this checkout, or pass a revision, --new HEAD)")
        raise TreeError(f"worker for {root} imported from elsewhere: {wrong or found['trolley_env.configs']}{hint}")
    return {name: found[name] for name in (*TREE_PACKAGES, "trolley_env.configs")}


def tree_digest(root: str | Path) -> str:
    """sha256 (first 12 hex digits) over the package sources and configs of ``root``, as read now."""
    digest = hashlib.sha256()
    root = Path(root)
    for folder in ("trolley_env", "agents", "configs"):
        for path in sorted((root / folder).rglob("*")):
            if path.suffix in (".py", ".yaml") and path.is_file():
                digest.update(str(path.relative_to(root)).encode() + b"\0" + path.read_bytes())
    return digest.hexdigest()[:12]


class Worker:
    """A benchmark script running as ``SCRIPT --worker ROOT [ARGS]`` on one source tree; JSON lines both ways.

    The worker's stderr (and PyBullet's C-level stdout, see :func:`serve`) goes to ``log``.
    """

    def __init__(
        self, name: str, script: str | Path, root: Path, args: Sequence[str] = (), log: Path | None = None
    ) -> None:
        self.name, self.root = name, root
        self._own_log = log is None  # a temporary log of ours: removed when the worker exits cleanly
        if log is None:
            fd, path = tempfile.mkstemp(prefix=f"{name}.", suffix=".log")
            os.close(fd)
            log = Path(path)
        self.log = log
        env = {**os.environ, "PYTHONPATH": str(root), "PYTHONDONTWRITEBYTECODE": "1"}
        with open(self.log, "w") as err:
            self.process = subprocess.Popen(
                [sys.executable, str(Path(script).resolve()), "--worker", str(root), *args],
                cwd=root,
                env=env,
                stdin=subprocess.PIPE,
                stdout=subprocess.PIPE,
                stderr=err,
                text=True,
                bufsize=1,
            )
        self.hello = self._receive()

    def _receive(self) -> dict[str, Any]:
        assert self.process.stdout is not None
        line = self.process.stdout.readline()
        if not line:
            raise RuntimeError(f"worker {self.name} ({self.root}) died:\n{self.log_tail()}")
        reply = json.loads(line)
        if reply.get("tree_error"):  # bad input, said once: the tree the worker found
            raise TreeError(f"worker {self.name}: {reply['error']}")
        if "error" in reply:
            raise RuntimeError(f"worker {self.name} ({self.root}) failed:\n{reply['error']}")
        return reply

    def request(self, **message: Any) -> dict[str, Any]:
        """Send one command, wait for its reply (a worker's exception is raised here with its traceback)."""
        assert self.process.stdin is not None
        self.process.stdin.write(json.dumps(message) + "\n")
        self.process.stdin.flush()
        return self._receive()

    def log_tail(self, lines: int = 30) -> str:
        return "\n".join(self.log.read_text(errors="replace").splitlines()[-lines:])

    def close(self) -> None:
        """Ask the worker to exit; kill it (only this process) if it does not within 60 s. A temporary log
        of ours is removed once the worker has exited cleanly (kept, to be read, when it did not)."""
        if self.process.poll() is None:
            try:
                self.request(cmd="exit")
                self.process.wait(timeout=60)
            except (OSError, RuntimeError, subprocess.TimeoutExpired, ValueError):
                self.process.kill()
                self.process.wait()
        if self._own_log and self.process.returncode == 0:
            self.log.unlink(missing_ok=True)


def serve(root: str, handle: Callable[[dict[str, Any]], dict[str, Any]], hello: Callable[[], dict[str, Any]]) -> None:
    """A worker's loop: the replies go to the original stdout, everything else written to fd 1 (PyBullet's C
    banner included) goes to stderr. ``hello()`` is the first reply (with :func:`tree_check` merged in); then
    one ``handle(message)`` reply per line of stdin until ``{"cmd": "exit"}``; ``{"cmd": "check"}`` repeats the
    check over every module loaded so far and the sources' digest as read now."""
    out = os.fdopen(os.dup(1), "w", buffering=1)
    os.dup2(2, 1)

    def reply(fn: Callable[[], dict[str, Any]]) -> None:
        try:
            out.write(json.dumps(fn()) + "\n")
        except TreeError as err:
            out.write(json.dumps({"error": str(err), "tree_error": True}) + "\n")
        except Exception:  # noqa: BLE001  (the driver raises it)
            out.write(json.dumps({"error": traceback.format_exc()}) + "\n")

    reply(lambda: {"pid": os.getpid(), "digest": tree_digest(root), **hello(), "imports": tree_check(root)})
    for line in sys.stdin:
        message: dict[str, Any] = json.loads(line)
        if message.get("cmd") in ("check", "exit"):  # again at the end: lazy imports are checked too
            reply(lambda: {"digest": tree_digest(root), "imports": tree_check(root)})
            if message["cmd"] == "exit":
                break
            continue
        reply(lambda m=message: handle(m))


def bootstrap_median(values: Sequence[float], resamples: int = 10000, seed: int = 0) -> tuple[float, float, float]:
    """``(median, low, high)``: the median of ``values`` and its bootstrap 95% interval (percentiles)."""
    import numpy as np

    v = np.asarray(values, dtype=float)
    if v.size == 0:
        return (float("nan"),) * 3
    medians = np.median(v[np.random.default_rng(seed).integers(0, v.size, (resamples, v.size))], axis=1)
    return float(np.median(v)), float(np.percentile(medians, 2.5)), float(np.percentile(medians, 97.5))


def fmt_ci(stat: tuple[float, float, float], digits: int = 2) -> str:
    """``1.23 [1.10, 1.40]``."""
    return f"{stat[0]:.{digits}f} [{stat[1]:.{digits}f}, {stat[2]:.{digits}f}]"


def run_stamp() -> dict[str, object]:
    """The ``machine`` and the ``date`` (UTC, ISO 8601) of a run."""
    return {"machine": machine_info(), "date": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds")}


def rows_result(args: argparse.Namespace, rows: list[dict[str, Any]]) -> dict[str, Any]:
    """A run's result: :func:`run_stamp`, its settings (the parsed arguments, ``--json`` left out) and its
    ``rows``."""
    return {**run_stamp(), "settings": vars(args) | {"json": None}, "rows": rows}


class Clock:
    """Accumulated seconds of the calls made through :meth:`wrap`."""

    def __init__(self) -> None:
        self.seconds = 0.0

    def wrap(self, fn: Any) -> Any:
        """``fn``, its time added to :attr:`seconds` on every call."""

        def timed(*args: Any, **kwargs: Any) -> Any:
            t0 = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                self.seconds += time.perf_counter() - t0

        return timed


def rss_mb() -> float:
    """This process's resident set size (MB); its peak where psutil (the ``test`` extra) is missing."""
    try:
        import psutil
    except ImportError:
        import resource

        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return psutil.Process().memory_info().rss / 2**20
