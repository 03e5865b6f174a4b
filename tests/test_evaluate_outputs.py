"""The evaluation CLIs' outputs and stops: the GIF, outputs that fail when written, Ctrl-C and SIGTERM."""

from __future__ import annotations

import json
from pathlib import Path as FilePath
from typing import Any

import numpy as np
import pytest
from PIL import Image, ImageSequence

import baselines.evaluate
import trolley_env.evaluation.outputs
import trolley_env.evaluation.runner
from baselines.evaluate import evaluate, main
from baselines.policy import load_controller_config
from trolley_env.config import EnvConfig
from trolley_env.evaluation.video import Recording

from tests.evaluate_helpers import run_cli


def test_video_records_the_episode_as_a_gif(tmp_path: FilePath, short_scenario: FilePath) -> None:
    out = tmp_path / "sub" / "short.gif"
    proc = run_cli("--scenario", str(short_scenario), "--video", str(out))
    assert proc.returncode == 0, proc.stderr
    steps = json.loads(proc.stdout)["steps"]
    render = EnvConfig().render
    with Image.open(out) as gif:
        assert gif.format == "GIF" and gif.size == (render.width, render.height)
        assert gif.n_frames > 5
        frames = [np.asarray(frame.convert("RGB")) for frame in ImageSequence.Iterator(gif)]
        durations = [frame.info["duration"] for frame in ImageSequence.Iterator(gif)]
    assert all(frame.shape == (render.height, render.width, 3) for frame in frames)
    assert not np.array_equal(frames[0], frames[-1])  # the robots moved
    # one frame at reset and one per step, at render_fps = 10 (identical neighbours are merged by the GIF)
    assert sum(durations) == 100 * (steps + 1)


def test_without_video_the_env_does_not_render(short_scenario: FilePath, monkeypatch: pytest.MonkeyPatch) -> None:
    modes: list[str | None] = []
    make_env = trolley_env.evaluation.runner.make_env

    def spy(*args: Any, **kwargs: Any) -> Any:
        env = make_env(*args, **kwargs)
        modes.append(env.render_mode)
        return env

    monkeypatch.setattr(trolley_env.evaluation.runner, "make_env", spy)
    assert main(["--scenario", str(short_scenario)]) == 0
    recording = Recording()
    evaluate(str(short_scenario), load_controller_config(), EnvConfig(), episodes=2, recording=recording)
    assert modes == [None, "rgb_array"]
    assert recording.fps == 10.0 and 5 < len(recording.frames) < 100  # the first episode only


def test_bad_video_file_exits_with_a_message(
    tmp_path: FilePath, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    def fake_evaluate(*args: Any, recording: Recording | None = None, **kwargs: Any) -> list[Any]:
        assert recording is not None
        recording.frames.append(np.zeros((4, 6, 3), np.uint8))
        return []

    monkeypatch.setattr(baselines.evaluate, "evaluate", fake_evaluate)
    monkeypatch.setattr(trolley_env.evaluation.outputs, "summarize", lambda logs: {"success": True})
    monkeypatch.setattr(trolley_env.evaluation.outputs, "summary_table", lambda summary, label: "table")
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    cases = {  # refused before the run: nothing on stdout; failing when written: the results still printed
        tmp_path / "out.mp4": ("unsupported format '.mp4'", ""),
        blocker / "out.gif": (f"{blocker} is a file, not a folder", ""),  # a path through a file
        tmp_path: ("unsupported format", ""),  # a folder
    }
    for target, (message, out) in cases.items():
        assert main(["--scenario", "straight", "--video", str(target)]) == 2
        captured = capsys.readouterr()
        assert f"error: --video {target}: {message}" in captured.err, captured.err
        assert "Traceback" not in captured.err and captured.out == out


def test_sigterm_stops_an_evaluation_cli_with_exit_143(
    tmp_path: FilePath, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """``kill PID`` during the episodes: the run unwinds as on Ctrl-C (nothing written, no traceback) but exits
    with 143, as a shell reports a process SIGTERM ended, and says which signal stopped it."""
    import os
    import signal
    import time

    def sigterm(*args: Any, **kwargs: Any) -> Any:
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(5.0)  # the handler raises at the next bytecode
        raise AssertionError("SIGTERM did not stop the run")

    monkeypatch.setattr(baselines.evaluate, "evaluate", sigterm)
    out = tmp_path / "r.json"
    assert baselines.evaluate.main(["--scenario", "straight", "--json", str(out)]) == 143
    captured = capsys.readouterr()
    assert captured.out == "" and "stopped (SIGTERM): no results written\n" in captured.err
    assert not out.exists()


def test_ctrl_c_stops_either_cli_with_exit_130_and_no_traceback(
    tmp_path: FilePath, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """Ctrl-C during the episodes (the usual way to stop a run on the robots): exit 130, one line saying
    what was kept, nothing on stdout; the JSON is not written."""
    import agents.evaluate

    def ctrl_c(*args: Any, **kwargs: Any) -> Any:
        raise KeyboardInterrupt

    monkeypatch.setattr(baselines.evaluate, "evaluate", ctrl_c)
    monkeypatch.setattr(agents.evaluate, "evaluate", ctrl_c)
    out = tmp_path / "r.json"
    model = FilePath(__file__).resolve().parents[1] / "agents" / "pretrained" / "ppo_shielded"
    assert baselines.evaluate.main(["--scenario", "straight", "--json", str(out)]) == 130
    assert agents.evaluate.main(["--model", str(model), "--json", str(out)]) == 130
    captured = capsys.readouterr()
    assert captured.out == "" and captured.err.count("stopped (Ctrl-C): no results written\n") == 2
    assert not out.exists()
    monkeypatch.undo()  # now a stop while the figures are drawn, after the JSON is written
    import trolley_env.evaluation.plots

    monkeypatch.setattr(trolley_env.evaluation.plots, "plot_episode", ctrl_c)
    assert baselines.evaluate.main(["--scenario", "straight", "--json", str(out), "--plot", str(tmp_path / "f")]) == 130
    err = capsys.readouterr().err
    assert "stopped (Ctrl-C): while the outputs were written: those written before the stop are whole" in err
    assert json.loads(out.read_text())["episodes"] == 1


def test_an_output_that_fails_at_the_end_keeps_the_results_and_names_its_flag(
    tmp_path: FilePath, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """The figures fail only when written (a full disk, a folder made read-only during the run): the JSON
    still goes to stdout and its file, the error names --plot, and the exit code is 2."""
    import trolley_env.evaluation.plots

    def full_disk(*args: Any, **kwargs: Any) -> None:
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(trolley_env.evaluation.plots, "plot_episode", full_disk)
    out, figs = tmp_path / "r.json", tmp_path / "figs"
    assert main(["--scenario", "straight", "--json", str(out), "--plot", str(figs)]) == 2
    captured = capsys.readouterr()
    assert json.loads(captured.out) == json.loads(out.read_text())
    assert f"error: --plot {figs}: cannot write: No space left on device" in captured.err
    same = tmp_path / "same.gif"
    assert main(["--scenario", "straight", "--json", str(same), "--video", str(same)]) == 2
    assert f"--json {same} and --video {same}: one would land on the other" in capsys.readouterr().err
    assert not same.exists()
