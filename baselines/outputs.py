"""What both evaluation CLIs write after a run: the JSON file, the figure panels, the video."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from baselines.episode import EpisodeLog
from baselines.video import Recording, write_video


def write_json(out: Path, text: str) -> None:
    """Write ``text`` to ``out`` (parent folders created); ``OSError`` naming ``--json`` otherwise."""
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(text + "\n")
    except OSError as err:
        raise OSError(f"--json {out}: cannot write: {err.strerror or err}") from None


def write_outputs(
    text: str,
    logs: Sequence[EpisodeLog],
    json_path: str | None = None,
    plot_dir: str | None = None,
    video: Path | None = None,
    recording: Recording | None = None,
) -> None:
    """``--json FILE`` (``text``), ``--plot DIR`` (one folder per episode when there are several) and
    ``--video FILE`` (the ``recording``'s frames), each only when asked for."""
    if json_path:
        write_json(Path(json_path), text)
    if plot_dir:
        from baselines.plots import plot_episode  # matplotlib only when plotting

        for i, log in enumerate(logs):
            plot_episode(log, Path(plot_dir) / (f"episode_{i:03d}" if len(logs) > 1 else ""))
    if video is not None and recording is not None:  # both or neither
        write_video(recording.frames, video, recording.fps)
