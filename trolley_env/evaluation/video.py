"""Write an episode's rendered frames as an animated GIF (Pillow), for the evaluation CLIs' ``--video``.

The frames are the env's ``render_mode="rgb_array"`` images (``(H, W, 3)`` uint8), collected by
:func:`trolley_env.evaluation.episode.run_episode` when it is given a frame list. Pillow (a matplotlib dependency)
writes the GIF; no video codec is needed. Only ``.gif`` is written: no installed writer does MP4
without a download (imageio has no ffmpeg or PyAV backend here).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path as FilePath

import numpy as np
from numpy.typing import NDArray
from PIL import Image

#: The file suffixes :func:`write_video` writes.
SUFFIXES = (".gif",)


@dataclass
class Recording:
    """Frames of one episode and the rate to play them at (the env's ``metadata["render_fps"]``)."""

    frames: list[NDArray[np.uint8]] = field(default_factory=list)
    fps: float = 10.0


def check_video_path(path: str | FilePath) -> FilePath:
    """``path`` as a :class:`~pathlib.Path`; ``OSError`` naming ``--video`` if its suffix is not written."""
    out = FilePath(path)
    if out.suffix.lower() not in SUFFIXES:
        raise OSError(f"--video {out}: unsupported format {out.suffix or '(no suffix)'!r}; use {', '.join(SUFFIXES)}")
    return out


def write_video(frames: Sequence[NDArray[np.uint8]], path: str | FilePath, fps: float) -> FilePath:
    """Write ``frames`` (``(H, W, 3)`` uint8) to ``path`` (parent folders created) at ``fps``, looping.

    Raises:
        OSError: naming ``--video``: a bad suffix, no frames, or the file cannot be written.
    """
    out = check_video_path(path)
    if not frames:
        raise OSError(f"--video {out}: no frames to write")
    if fps <= 0:
        raise OSError(f"--video {out}: frame rate must be > 0, got {fps}")
    images = (Image.fromarray(np.asarray(frame, dtype=np.uint8)) for frame in frames)  # one at a time
    first = next(images)
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        first.save(out, save_all=True, append_images=images, duration=round(1000.0 / fps), loop=0)
    except OSError as err:
        raise OSError(f"--video {out}: cannot write: {err.strerror or err}") from None
    return out
