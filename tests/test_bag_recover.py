"""A run killed outright (``kill -9``) leaves its finished episodes in the file, and ``bag_recover`` makes them a
whole bag both readers open: the same messages, byte for byte, as a run that recorded only those episodes."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import pytest
import yaml
from rosbags.highlevel import AnyReader

import baselines.evaluate
from tests.bag_helpers import events_of, read_bag
from tests.emulator_process import EmulatorProcess
from trolley_env.config import ConfigError
from trolley_env.real import bag_recover
from trolley_env.real.bag import EVENT_START, EVENT_TERMINATION, BagWriter
from trolley_env.real.bag_shift import shift_bag
from trolley_env.real.bag_storage import UNFINISHED_FILE
from trolley_env.real.config import LinkConfig

REPO = Path(__file__).resolve().parents[1]
#: ``baselines.evaluate`` that kills its own process (SIGKILL: no handler, no clean-up) at the first step of
#: the second episode, the first episode ended and recorded
KILLED_IN_EPISODE_2 = """
import os, signal, sys
import baselines.policy as policy
from baselines import evaluate
resets = 0
reset, act = policy.ReferencePolicy.reset, policy.ReferencePolicy.act
def counting_reset(self, *args, **kwargs):
    global resets
    resets += 1
    return reset(self, *args, **kwargs)
def killing_act(self, *args, **kwargs):
    if resets == 2:
        os.kill(os.getpid(), signal.SIGKILL)
    return act(self, *args, **kwargs)
policy.ReferencePolicy.reset, policy.ReferencePolicy.act = counting_reset, killing_act
sys.exit(evaluate.main(sys.argv[1:]))
"""


def test_a_killed_evaluation_keeps_its_finished_episodes(tmp_path: Path, short_scenario: Path) -> None:
    """Killed in episode 2 of 3: no metadata.yaml, no summary, rosbags refuses the folder; recovered, it is
    episode 1 as a 1-episode run records it (every message's topic, type, log time and CDR bytes; the sim is
    deterministic; its times moved by the runs' different starts), START and TERMINATION included; episode 2
    was in memory and is gone."""
    killed, recovered, whole = tmp_path / "killed", tmp_path / "recovered", tmp_path / "whole"
    args = ["--scenario", str(short_scenario), "--record"]
    proc = subprocess.run([sys.executable, "-c", KILLED_IN_EPISODE_2, *args, str(killed), "--episodes", "3"],
                          cwd=REPO, capture_output=True, text=True, timeout=300, check=False)
    assert proc.returncode == -9, proc.stderr
    assert sorted(p.name for p in killed.iterdir()) == ["killed.mcap", UNFINISHED_FILE]
    assert "python -m trolley_env.real.bag_recover" in (killed / UNFINISHED_FILE).read_text()  # says what to do
    with pytest.raises(Exception), AnyReader([killed]):  # noqa: B017 - rosbags' own error, whichever it raises
        pass
    assert bag_recover.main([str(killed), str(recovered)]) == 0
    assert baselines.evaluate.main([*args, str(whole), "--episodes", "1"]) == 0
    got, want = read_bag(recovered)[0], read_bag(whole)[0]  # read_bag: both readers agree, the QoS as rosbag2's
    # each run's times count from its own start on the wall clock: the whole run moved onto the killed one's
    want = read_bag(shift_bag(whole, tmp_path / "shifted", got[0].log_ns - want[0].log_ns))[0]
    assert [(m.topic, m.msgtype, m.log_ns, m.raw) for m in got] == [(m.topic, m.msgtype, m.log_ns, m.raw) for m in want]
    assert [(e.data.kind, e.data.episode) for e in events_of(got)] == [(EVENT_START, 0), (EVENT_TERMINATION, 0)]
    meta = yaml.safe_load((recovered / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["custom_data"]["trolley_env.recovered_from"] == str(killed / "killed.mcap")
    assert bag_recover.main([str(killed), str(tmp_path / "again")]) == 0  # the killed folder is left as it was
    assert sorted(p.name for p in killed.iterdir()) == ["killed.mcap", UNFINISHED_FILE]


def test_a_killed_emulator_keeps_its_recording_up_to_its_last_second(tmp_path: Path) -> None:
    """The emulator's side checkpoints every second: killed after ~3 s of mocap poses at 100 Hz, the recovered
    bag holds the poses of all but at most its last second, on both robots' topics, in time order."""
    killed, recovered = tmp_path / "killed", tmp_path / "recovered"
    emulator = EmulatorProcess("--scenario", "straight", "--record", str(killed))
    try:
        time.sleep(3.0)
    finally:
        emulator.kill()
    assert not (killed / "metadata.yaml").exists()
    counts = bag_recover.recover_bag(killed, recovered)
    poses = {t: n for t, n in counts.items() if t.endswith("/pose")}
    assert sorted(poses) == ["/vrpn_mocap/robot0/pose", "/vrpn_mocap/robot1/pose"]
    assert all(n >= 100 for n in poses.values()), poses  # >= 2 s of the ~3 s at 100 Hz
    with AnyReader([recovered]) as reader:
        times = [t for _, t, _ in reader.messages()]
        assert Counter(c.topic for c, _, _ in reader.messages()) == Counter(counts)
    assert times == sorted(times)


def test_recovery_refuses_what_it_cannot_recover(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A complete bag, a folder without one MCAP file, one this project was not writing, a damaged sidecar, an OUT
    in use: refused (exit 2), named, nothing made."""
    complete = tmp_path / "complete"
    writer = BagWriter(complete, LinkConfig())
    writer.close()
    assert bag_recover.main([str(complete), str(tmp_path / "a")]) == 2
    assert "is a complete bag (it has metadata.yaml): nothing to recover" in capsys.readouterr().err
    empty = tmp_path / "empty"  # the sidecar, no MCAP file
    empty.mkdir()
    (empty / UNFINISHED_FILE).write_text("version: 9\nros_distro: jazzy\ncustom_data: {}\n")
    assert bag_recover.main([str(empty), str(tmp_path / "b")]) == 2
    assert "expected one .mcap file in the bag directory, found 0" in capsys.readouterr().err
    foreign = tmp_path / "foreign"  # an MCAP file this project was not writing
    foreign.mkdir()
    (foreign / "foreign.mcap").write_bytes((complete / "complete.mcap").read_bytes())
    (complete / "metadata.yaml").rename(tmp_path / "metadata.yaml")
    for folder in (foreign, complete):  # a closed bag's metadata.yaml lost: the sidecar went when it closed
        with pytest.raises(ConfigError, match=f"no {UNFINISHED_FILE}: not a bag directory trolley_env was writing"):
            bag_recover.recover_bag(folder, tmp_path / "c")
    assert not (tmp_path / "c").exists()  # nothing made in its place
    (complete / UNFINISHED_FILE).write_text("version: 9\n")
    with pytest.raises(ConfigError, match="expected version, ros_distro and custom_data"):
        bag_recover.recover_bag(complete, tmp_path / "c")
    (complete / UNFINISHED_FILE).write_text("version: 9\nros_distro: jazzy\ncustom_data: {}\n")
    target = tmp_path / "full"
    target.mkdir()
    (target / "x").write_text("")
    with pytest.raises(ConfigError, match=f"OUT {target}: exists and is not empty"):
        bag_recover.recover_bag(complete, target)
    assert os.listdir(target) == ["x"]
