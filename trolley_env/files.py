"""The files a run writes: each written whole (a temporary renamed over it, so a stop leaves the old file or the
new one), and the places they go checked before anything runs, so a run's results are not lost at its end.

* :func:`write_whole`, :func:`write_text_whole`, :func:`write_json`: a file at once;
* :func:`check_folder`, :func:`make_folder`, :func:`check_output_paths`, :func:`output_file` (an argparse
  ``type``): ``--out``, ``--json``, ``--plot`` and ``--video`` refused with a :class:`ConfigError` naming the
  flag; :func:`cannot_write_in`: whether a folder takes a file, tried.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import tempfile
from collections.abc import Callable
from pathlib import Path

from trolley_env.strict import ConfigError


def cannot_write_in(folder: Path) -> str | None:
    """Why no file can be made in ``folder`` (the OS's reason, in words), or None when one can: tried with a
    probe file, made and removed (``os.access`` says yes to root on a folder no one can write, as in
    ``/proc``, or on a read-only mount)."""
    try:
        handle, name = tempfile.mkstemp(prefix=".write_test", dir=folder)
    except OSError as err:
        return str(err.strerror or err)
    os.close(handle)
    with contextlib.suppress(OSError):
        os.unlink(name)
    return None


def output_file(text: str) -> Path:
    """An argparse ``type`` for ``--json FILE``: checked when the arguments are parsed, before anything runs,
    so a run's results are not lost at its end (see :func:`check_output_paths`)."""
    try:
        check_output_paths(text, None)
    except ConfigError as err:
        raise argparse.ArgumentTypeError(str(err).removeprefix(f"--json {text}: ")) from None
    return Path(text)


def write_whole(path: Path, write: Callable[[Path], object]) -> None:
    """``write(tmp)`` into a temporary file beside ``path`` (a hidden name with the same suffix), then renamed
    over it, so an interrupted write leaves the old file or the new one, never half of one; a symlinked
    ``path`` keeps its link, its target replaced. The temporary is removed when anything fails, and the error
    raised again."""
    target = Path(os.path.realpath(path))
    tmp = target.with_name(f".{target.stem}.tmp{os.getpid()}{target.suffix}")
    try:
        write(tmp)
        os.replace(tmp, target)
    except BaseException:
        with contextlib.suppress(OSError):  # the temporary may not exist, or its folder not be one
            tmp.unlink()
        raise


def write_text_whole(path: Path, text: str) -> None:
    """``text`` (ending in a newline, one added if it lacks it) as the file ``path``, all at once
    (:func:`write_whole`)."""
    write_whole(path, lambda tmp: tmp.write_text(text if text.endswith("\n") else text + "\n"))


def write_json(out: Path, text: str) -> None:
    """Write ``text`` to ``out`` (parent folders created) all at once (:func:`write_text_whole`).

    Raises:
        OSError: naming ``--json`` and the file.
    """
    out = Path(out)
    try:
        Path(os.path.realpath(out)).parent.mkdir(parents=True, exist_ok=True)
        write_text_whole(out, text)
    except OSError as err:
        raise OSError(f"--json {out}: cannot write: {_why(err)}") from None


def _why(err: OSError) -> str:
    """What an ``OSError`` of making or writing a path says, in words."""
    if isinstance(err, (FileExistsError, NotADirectoryError)):
        return "a file is in its folder's place"
    return str(err.strerror or err)


def check_folder(path: Path, flag: str) -> Path:
    """``path`` for the option ``flag`` (``--out``), refused with a :class:`ConfigError` naming the flag when
    a file is in its place; nothing is made (:func:`make_folder` makes it)."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise ConfigError(f"{flag} {path}: is a file, not a folder")
    return path


def make_folder(path: Path, flag: str) -> Path:
    """``path`` created as a folder (with its parents) for the option ``flag`` (``--out``), or a
    :class:`ConfigError` naming the flag: a file in its place (:func:`check_folder`), or a folder that cannot
    be made."""
    path = check_folder(path, flag)
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise ConfigError(f"{flag} {path}: cannot make the folder: {_why(err)}") from None
    return path


def check_output_paths(json_path: str | None, plot_dir: str | None, video_path: str | None = None) -> None:
    """``--json FILE``, ``--plot DIR`` and ``--video FILE`` checked before anything runs, so a run's results
    are not lost at its end: a file is no directory and its nearest existing parent a directory this process
    may write in; the plot folder no file, and one that exists writable. (What the file system refuses only
    when written, a full disk, fails then.)

    Raises:
        ConfigError: naming the flag and what is wrong.
    """
    outputs = (("--json", json_path, False), ("--plot", plot_dir, True), ("--video", video_path, False))
    for flag, value, want_dir in outputs:
        if not value:
            continue
        path = Path(value)
        if path.exists() and path.is_dir() != want_dir:
            raise ConfigError(f"{flag} {value}: is {'a file' if want_dir else 'a directory'}; give a "
                              f"{'folder' if want_dir else 'file name'}")
        if path.is_dir():  # an existing folder: written in, whatever its parent allows
            if cannot_write_in(path) is not None:
                raise ConfigError(f"{flag} {value}: the folder cannot be written")
            continue
        parent = path.parent
        while not parent.exists():
            parent = parent.parent
        if not parent.is_dir():
            raise ConfigError(f"{flag} {value}: {parent} is a file, not a folder")
        if cannot_write_in(parent) is not None:
            raise ConfigError(f"{flag} {value}: the folder {parent} cannot be written")
