"""Starting the emulator as a separate process, for the tests and ``benchmarks/bench_real.py`` (not installed).

The benchmark loads this file by its path (``benchmarks/common.py``: ``emulator_process()``).
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

#: the repository: the child runs there, with it on its PYTHONPATH (an uninstalled checkout works too)
REPO_ROOT = Path(__file__).resolve().parents[1]


def free_endpoint(host: str = "127.0.0.1") -> str:
    """A TCP endpoint on ``host`` with a port nobody listens on now (``tcp/127.0.0.1:PORT``)."""
    with socket.socket() as s:
        s.bind((host, 0))
        return f"tcp/{host}:{s.getsockname()[1]}"


class EmulatorProcess:
    """``python -m trolley_env.real.emulator --endpoint E ARGS`` on a free loopback endpoint.

    Waits (up to ``timeout`` s) for its ``emulator ready`` line; its stderr lines are kept in
    :attr:`lines`. Stop it with :meth:`terminate` (SIGTERM, clean) or :meth:`kill` (SIGKILL).

    Raises:
        RuntimeError: it exited or did not get ready in time (its output is in the message).
    """

    def __init__(self, *args: str, endpoint: str | None = None, timeout: float = 60.0) -> None:
        self.endpoint = endpoint or free_endpoint()
        path = os.pathsep.join(p for p in (str(REPO_ROOT), os.environ.get("PYTHONPATH", "")) if p)
        cmd = [sys.executable, "-m", "trolley_env.real.emulator", "--endpoint", self.endpoint, *args]
        self.proc = subprocess.Popen(
            cmd, env={**os.environ, "PYTHONPATH": path}, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True
        )
        self.lines: list[str] = []
        self._ready = threading.Event()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()
        deadline = time.monotonic() + timeout
        while not self._ready.wait(0.05):
            if self.proc.poll() is not None or time.monotonic() > deadline:
                self.kill()
                raise RuntimeError(f"the emulator did not get ready: {''.join(self.lines)}")

    @property
    def pid(self) -> int:
        return self.proc.pid

    def _read(self) -> None:
        assert self.proc.stderr is not None
        for line in self.proc.stderr:
            self.lines.append(line)
            if line.startswith("emulator ready"):
                self._ready.set()

    def terminate(self, timeout: float = 10.0) -> int:
        """SIGTERM, wait, and return its exit status."""
        if self.proc.poll() is None:
            self.proc.terminate()
        status = self.proc.wait(timeout)
        self._close_stderr(timeout)  # its last lines (the shutdown summary) are in self.lines
        return status

    def kill(self) -> None:
        """SIGKILL (no clean shutdown) if it still runs, and reap it."""
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait(10)
        self._close_stderr(10.0)

    def _close_stderr(self, timeout: float) -> None:
        """Let the reader reach the end of the dead process's stderr, then close the pipe (left open, the
        garbage collector would close it later with a ResourceWarning in whatever test runs then)."""
        self._reader.join(timeout)
        if self.proc.stderr is not None and not self._reader.is_alive():
            self.proc.stderr.close()

    def __enter__(self) -> EmulatorProcess:
        return self

    def __exit__(self, *_: object) -> None:
        self.kill()
