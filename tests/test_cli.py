"""Every documented command runs as documented, as its own process from the repository root."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import pytest

from trolley_env.evaluation.sweep.summary import summarize_cell

ROOT = Path(__file__).resolve().parents[1]
#: ``python -m MODULE``: every CLI the README and the docs name
COMMANDS = (
    "baselines.evaluate",
    "agents.evaluate",
    "agents.train_ppo",
    "agents.plots",
    "trolley_env.evaluation.sweep",
    "baselines.sweep",
    "trolley_env.real.emulator",
    "trolley_env.real.check",
    "trolley_env.real.bag_recover",
)


def run(*args: str, timeout: float = 300) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, *args], capture_output=True, text=True, timeout=timeout, cwd=ROOT)


@pytest.mark.parametrize("module", COMMANDS)
def test_every_cli_answers_help(module: str) -> None:
    done = run("-m", module, "--help")
    assert done.returncode == 0, done.stderr
    # the old sweep command forwards to the new one, whose usage line it prints
    prog = "trolley_env.evaluation.sweep" if module == "baselines.sweep" else module
    assert done.stdout.startswith(f"usage: python -m {prog}"), done.stdout[:200]
    assert "``" not in done.stdout and ":mod:" not in done.stdout, done.stdout  # no raw reStructuredText


def test_the_old_sweep_command_says_where_it_went(tmp_path: Path) -> None:
    done = run("-m", "baselines.sweep", "--config", "configs/sweeps/nope.yaml", "--out", str(tmp_path))
    assert "moved to python -m trolley_env.evaluation.sweep" in done.stderr
    assert done.returncode == 2 and "no such file" in done.stderr


@pytest.mark.slow
def test_both_evaluation_clis_write_the_same_metrics(tmp_path: Path) -> None:
    """The reference stack and the shipped PPO run: one JSON schema (one metrics function) for both."""
    reference = run("-m", "baselines.evaluate", "--scenario", "straight", "--episodes", "2")
    ppo = run("-m", "agents.evaluate", "--model", "agents/pretrained/ppo_shielded", "--scenario", "straight",
              "--episodes", "2")
    assert reference.returncode == 0 and ppo.returncode == 0, reference.stderr + ppo.stderr
    a, b = json.loads(reference.stdout), json.loads(ppo.stdout)
    assert set(a) | {"model"} == set(b)
    assert [set(e) for e in a["per_episode"]] == [set(e) for e in b["per_episode"]]
    for data in (a, b):  # and one definition with the sweep's: its cell statistics of these rows pool the same
        cell = summarize_cell([{**row, "status": "ok"} for row in data["per_episode"]])
        assert cell["distance_error_cm_mean"] == pytest.approx(data["distance_error_cm"]["mean"], rel=1e-12)
        assert cell["distance_error_cm_max"] == pytest.approx(data["distance_error_cm"]["max"], rel=1e-12)
        assert cell["phi_max_deg"]["max"] == pytest.approx(max(data["phi_max_deg"]), rel=1e-12)
    for done in (reference, ppo):  # the summary table at the end, on stderr
        assert "| policy | episodes | success |" in done.stderr


@pytest.mark.slow
def test_the_seed_study_trains_evaluates_and_tabulates(tmp_path: Path) -> None:
    """The README's five-seed commands at a smoke budget: run_seed_study.py trains a seed and evaluates it, then
    bench_ppo_seeds.py makes the table with the reference stack and the tracker alone; a second call reads the
    evaluations back, and a model retrained in place is evaluated again (its cache is keyed on the model)."""
    bench = ROOT / "benchmarks"
    study = run(str(bench / "run_seed_study.py"), "--configs", "ppo_shielded", "--seeds", "3", "--out", str(tmp_path),
                "--timesteps", "2048", "--halls", "1", "--builtin-episodes", "1", "--parallel", "1", timeout=900)
    assert study.returncode == 0, study.stderr + (tmp_path / "ppo_shielded_seed3" / "study.log").read_text()
    assert "ppo_shielded_seed3: trained and evaluated" in study.stdout
    run_dir = tmp_path / "ppo_shielded_seed3"
    assert json.loads((run_dir / "worker_seeds.json").read_text()) == [3000, 3001, 3002, 3003]
    cache = run_dir / "heldout_own_seed3000000.json"
    first = cache.read_text()
    table = [str(bench / "bench_ppo_seeds.py"), str(run_dir), "--label", "smoke", "--halls", "1",
             "--builtin-episodes", "1", "--seed", "3000000", "--json", str(tmp_path / "table.json")]
    done = subprocess.run([sys.executable, *table], capture_output=True, text=True, timeout=900, cwd=bench)
    assert done.returncode == 0, done.stderr
    world = json.loads((tmp_path / "table.json").read_text())["worlds"]["own"]
    assert [row["run"] for row in world["seeds"]] == [str(run_dir.resolve())]  # outside the repository: absolute
    assert world["seeds"][0]["built-ins"]["episodes"] == 6 and world["seeds"][0]["random halls"]["episodes"] == 1
    assert {"reference", "tracker", "iqm"} <= set(world)
    assert cache.read_text() == first  # read back, not rerun
    (run_dir / "model.zip").write_bytes((run_dir / "model.zip").read_bytes() + b"\0")  # "retrained"
    again = subprocess.run([sys.executable, *table, "--runs-only"], capture_output=True, text=True, timeout=900,
                           cwd=bench)
    assert again.returncode == 0, again.stderr
    assert json.loads(cache.read_text())["episodes"]["model_sha256"] != json.loads(first)["episodes"]["model_sha256"]


def test_sigterm_stops_an_evaluation_cli_as_ctrl_c_does() -> None:
    """``kill PID`` raises KeyboardInterrupt inside the CLIs' run (run_cli), so the env's close stops the robots at
    once and the bag closes, instead of the process ending with the robots on their last command; the previous
    handler is back afterwards."""
    import os
    import signal

    from trolley_env.evaluation.outputs import sigterm_as_interrupt

    before = signal.getsignal(signal.SIGTERM)
    with pytest.raises(KeyboardInterrupt, match="signal 15"):
        with sigterm_as_interrupt():
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(1.0)  # the handler runs at the next bytecode
    assert signal.getsignal(signal.SIGTERM) is before


def test_a_second_sigterm_does_not_cut_the_first_ones_cleanup_short() -> None:
    """``kill PID`` twice (an impatient operator, a supervisor's retry): the second SIGTERM, while the first one's
    KeyboardInterrupt closes the env and the bag, is ignored, so the cleanup finishes."""
    import os
    import signal

    from trolley_env.evaluation.outputs import sigterm_as_interrupt

    cleaned = []
    with pytest.raises(KeyboardInterrupt, match="signal 15"):
        with sigterm_as_interrupt():
            try:
                os.kill(os.getpid(), signal.SIGTERM)
                time.sleep(1.0)
            finally:  # env.close(), recorder.close()
                os.kill(os.getpid(), signal.SIGTERM)
                time.sleep(0.1)
                cleaned.append(True)
    assert cleaned == [True]


def test_a_sigterm_after_the_grace_interrupts_again(monkeypatch: pytest.MonkeyPatch) -> None:
    """A first SIGTERM whose exception was lost (swallowed by a native library, as CasADi's solvers did) must not
    make the run deaf to SIGTERM: one after :data:`SIGTERM_GRACE_S` interrupts again."""
    import os
    import signal

    from trolley_env.evaluation import outputs

    monkeypatch.setattr(outputs, "SIGTERM_GRACE_S", 0.2)
    with pytest.raises(KeyboardInterrupt, match="signal 15"):
        with outputs.sigterm_as_interrupt():
            try:
                os.kill(os.getpid(), signal.SIGTERM)
                time.sleep(1.0)
            except KeyboardInterrupt:
                pass  # lost on its way: the run goes on
            time.sleep(0.5)  # past the grace (the first SIGTERM cut the sleep above short)
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(1.0)
            pytest.fail("the second SIGTERM did not interrupt")
