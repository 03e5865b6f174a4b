"""Whether PyBullet's GUI can open a window here, asked before it tries (on Linux it exits the process when
it cannot reach an X server)."""

from __future__ import annotations

import logging
import os
import socket
import sys

_LOG = logging.getLogger(__name__)


def display_available() -> bool:
    """False on Linux without a reachable X display (PyBullet's GUI needs X11 there, and exits the process
    when it cannot connect): ``DISPLAY`` unset, or naming a server whose socket is not there (a local
    ``:N``: ``/tmp/.X11-unix/XN``; ``host:N``, as SSH's forwarding sets it: TCP port ``6000 + N``)."""
    if not sys.platform.startswith("linux"):
        return True
    host, _, rest = os.environ.get("DISPLAY", "").rpartition(":")
    number = rest.split(".")[0]
    if not number.isdigit():
        return False
    if host in ("", "unix"):
        return os.path.exists(f"/tmp/.X11-unix/X{number}")
    try:
        with socket.create_connection((host, 6000 + int(number)), timeout=0.5):
            return True
    except OSError:
        return False


def gui_can_open(requested: bool) -> bool:
    """Whether a requested GUI window can open (:func:`display_available`); when it cannot, a warning says why
    (the backend then simulates headless)."""
    if not requested or display_available():
        return requested
    display = os.environ.get("DISPLAY")
    why = "DISPLAY is not set" if not display else f"no X server answers at DISPLAY={display!r}"
    _LOG.warning("no display (%s): the PyBullet GUI is off, simulating headless", why)
    return False
