"""PyBullet without its chatter: no build-time banner at import, no ``argv[0]=`` at each connect.

PyBullet's C code prints its build time on stderr when it is imported and ``argv[0]=`` on stdout at every
connect; a tool that prints JSON on stdout, a sweep of thousands of episodes and a test log all get them.
Import ``pybullet`` and ``BulletClient`` from here, and connect inside :func:`silenced` (file descriptor 1).
"""

from __future__ import annotations

import contextlib
import os
import sys
from collections.abc import Iterator


@contextlib.contextmanager
def silenced(*fds: int) -> Iterator[None]:
    """Send what C code writes on the file descriptors ``fds`` (1: stdout, 2: stderr) to ``os.devnull``."""
    sys.stdout.flush()
    sys.stderr.flush()
    saved = [os.dup(fd) for fd in fds]
    null = os.open(os.devnull, os.O_WRONLY)
    try:
        for fd in fds:
            os.dup2(null, fd)
        yield
    finally:
        sys.stdout.flush()
        sys.stderr.flush()
        for fd, copy in zip(fds, saved):
            os.dup2(copy, fd)
            os.close(copy)
        os.close(null)


with silenced(1, 2):  # the build-time banner, printed once at import
    import pybullet
    from pybullet_utils.bullet_client import BulletClient

__all__ = ["BulletClient", "pybullet", "silenced"]
