"""Bad input gets a clear error naming what is wrong, before anything runs, and nothing is lost (DESIGN.md 6):
YAML files that are not mappings or not text, keys and numbers YAML reads oddly, CLI numbers out of range,
outputs that could not be written at the end of a run, a run folder that already holds a trained run, PPO
settings SB3 refuses, a shield band past the break."""

from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import pytest
import yaml

import trolley_env  # noqa: F401  (registers the envs)
from agents import train_ppo
from baselines import evaluate as baselines_evaluate
from trolley_env.config import ConfigError, load_config
from trolley_env.evaluation.sweep.grid import load_sweep_config
from trolley_env.files import check_output_paths, write_json
from trolley_env.strict import non_negative_float, non_negative_int, positive_float, positive_int
from trolley_env.wrappers import SafetyShield

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize(
    ("content", "match"),
    [
        (b"[]\n", "must be a mapping of keys to values, got a list"),
        (b"false\n", "must be a mapping of keys to values, got a bool"),
        (b"\xff\xfe\x00", "not a UTF-8 text file"),
        (b"1: 2\nfoo: 3\n", r"unknown key\(s\) 1, foo"),
        (b"control_hz: " + b"9" * 400 + b"\n", "control_hz: must be an integer of at most 63 bits"),
        (b"robot: {mass: " + b"9" * 400 + b"}\n", "robot.mass: must be a number a float can hold"),
    ],
)
def test_yaml_files_that_are_no_config_name_the_file_and_the_problem(tmp_path: Path, content: bytes, match: str) -> None:
    path = tmp_path / "env.yaml"
    path.write_bytes(content)
    with pytest.raises(ConfigError, match=match) as err:
        load_config(path)
    assert str(path) in str(err.value)


def test_an_empty_file_sets_nothing() -> None:
    assert load_config({}) == load_config(None)


def test_cli_numbers_out_of_range_are_usage_errors(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exit_:
        baselines_evaluate.main(["--scenario", "straight", "--seed", "-1"])
    assert exit_.value.code == 2 and "--seed: must be an integer >= 0, got -1" in capsys.readouterr().err
    assert (non_negative_int("0"), positive_int("3"), non_negative_float("0.5")) == (0, 3, 0.5)
    for parse, text in ((positive_int, "0"), (non_negative_int, "x"), (non_negative_float, "nan"),
                        (non_negative_float, "-1")):
        with pytest.raises(argparse.ArgumentTypeError, match="must be"):
            parse(text)


def test_counts_past_64_bits_are_refused() -> None:
    """numpy's seeds and tqdm's totals are 64-bit: a larger --episodes failed with an OverflowError inside tqdm."""
    assert positive_int(str(2**63 - 1)) == 2**63 - 1
    too_big = r"must be an integer >= 1 and at most 9223372036854775807, got 9223372036854775808"
    with pytest.raises(argparse.ArgumentTypeError, match=too_big):
        positive_int(str(2**63))


def test_a_stopped_preflight_check_exits_130(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    from trolley_env.real import check

    def ctrl_c(*args: object) -> None:
        raise KeyboardInterrupt

    monkeypatch.setattr(check, "run_check", ctrl_c)
    report = tmp_path / "check.json"
    report.write_text("{}")
    assert check.main(["--link", str(ROOT / "configs" / "real_robot.yaml"), "--json", str(report)]) == 130
    assert "stopped: nothing reported" in capsys.readouterr().err and report.read_text() == "{}"


def test_positive_floats_refuse_zero_and_what_is_no_number() -> None:
    assert positive_float("2.5") == 2.5
    for text in ("0", "-1", "inf", "x"):
        with pytest.raises(argparse.ArgumentTypeError, match="> 0"):
            positive_float(text)


@pytest.mark.parametrize(
    ("script", "args", "match"),
    [
        ("bench_planner.py", ["--repeats", "0"], "argument --repeats: must be an integer >= 1, got 0"),
        ("bench_mpc.py", ["--radius", "-1"], "argument --radius: must be a finite number > 0"),
        # --ulps 0 0 (no perturbation, the control) parses; the zero episodes after it do not
        ("bench_perturbation.py", ["--ulps", "0", "0", "--episodes", "0"], "argument --episodes: must be an integer"),
        ("bench_ppo_seeds.py", ["run", "--json", "."], "argument --json: is a directory"),
        # the scripts whose workers run old trees check in the coordinator alone
        ("bench_env.py", ["--rounds", "0"], "argument --rounds: must be an integer >= 1, got 0"),
        ("bench_train.py", ["--seed", "-3"], "argument --seed: must be an integer >= 0, got -3"),
        ("bench_old_timeouts.py", ["--json", "."], "argument --json: is a directory"),
    ],
)
def test_benchmark_scripts_refuse_bad_arguments_before_they_run(script: str, args: list[str], match: str) -> None:
    """A zero count or an unwritable --json is a usage error at once (exit 2), not a crash at a run's end."""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    done = subprocess.run([sys.executable, str(ROOT / "benchmarks" / script), *args], capture_output=True,
                          text=True, timeout=120, cwd=ROOT / "benchmarks", env=env)
    assert done.returncode == 2 and match in done.stderr, done.stderr


def test_a_bench_worker_that_imports_another_tree_is_bad_input(tmp_path: Path) -> None:
    """A benchmark worker asked to measure a tree it does not import (here an empty folder; in use, a clone whose
    editable install points at another checkout) is an ``error:`` line naming both trees and exit 2, not the
    worker's traceback."""
    root, log = str(tmp_path), str(tmp_path / "w.log")
    code = ("from pathlib import Path; from common import Worker, run_cli; "
            f"run_cli(lambda: Worker('w', 'bench_env.py', Path({root!r}), log=Path({log!r})))")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                          cwd=ROOT / "benchmarks", env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert done.returncode == 2, done.stderr
    assert done.stderr.startswith(f"error: worker w: worker for {tmp_path} imported from elsewhere: "), done.stderr
    assert "Traceback" not in done.stderr


def test_a_failed_json_write_keeps_the_old_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """write_json replaces the file whole: an error half-way leaves the previous results and no temporary."""
    out = tmp_path / "r.json"
    write_json(out, '{"old": 1}')
    assert out.read_text() == '{"old": 1}\n'

    def fail(src: object, dst: object) -> None:
        raise OSError(28, "No space left on device")

    (tmp_path / "a_file").write_text("")
    with pytest.raises(OSError, match="--json .*r.json: cannot write: a file is in its folder's place"):
        write_json(tmp_path / "a_file" / "r.json", "{}")
    link = tmp_path / "link.json"
    link.symlink_to(out)
    write_json(link, '{"via": "link"}')  # the target replaced, the link kept
    assert link.is_symlink() and out.read_text() == '{"via": "link"}\n'
    monkeypatch.setattr(os, "replace", fail)
    with pytest.raises(OSError, match="--json .*r.json: cannot write: No space left on device"):
        write_json(out, '{"new": 2}')
    assert out.read_text() == '{"via": "link"}\n'
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a_file", "link.json", "r.json"]  # no temporary left


def test_a_sweep_refuses_negative_seeds() -> None:
    data = {"name": "g", "policies": [{"name": "a", "entry_point": "baselines.policy:load"}],
            "scenarios": ["straight"], "seed_start": -1}
    with pytest.raises(ConfigError, match="seed_start: must be >= 0"):
        load_sweep_config(data)


def test_outputs_that_cannot_be_written_fail_before_the_run(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    afile = tmp_path / "a_file"
    afile.write_text("x")
    for json_path, plot_dir, match in ((str(tmp_path), None, "--json .*: is a directory"),
                                       (None, str(afile), "--plot .*: is a file"),
                                       (str(afile / "r.json"), None, "is a file, not a folder")):
        with pytest.raises(ConfigError, match=match):
            check_output_paths(json_path, plot_dir)
    check_output_paths(str(tmp_path / "new" / "r.json"), str(tmp_path / "figures"))  # to be created: fine
    # the CLI says so before it drives an episode (a run of straight takes seconds; this returns at once)
    assert baselines_evaluate.main(["--scenario", "straight", "--json", str(tmp_path)]) == 2
    assert "is a directory" in capsys.readouterr().err


def test_training_refuses_a_trained_run_and_writes_nothing_on_bad_input(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """--out naming a folder with a trained run is refused, untouched; a config naming an unknown scenario,
    PPO settings SB3 refuses or an unknown env id fail before any run file is written."""
    previous = tmp_path / "previous"
    shutil.copytree(ROOT / "agents" / "pretrained" / "ppo_shielded", previous)
    before = {p.name: p.read_bytes() for p in previous.iterdir() if p.is_file()}
    bad = tmp_path / "bad.yaml"
    bad.write_text("scenarios: [nosuch]\n")
    assert train_ppo.main(["--config", str(bad), "--out", str(previous)]) == 2
    assert "holds a trained run (model.zip)" in capsys.readouterr().err
    assert {p.name: p.read_bytes() for p in previous.iterdir() if p.is_file()} == before
    for data, match in (({"scenarios": ["nosuch"]}, "unknown scenario 'nosuch'"),
                        ({"ppo": {"policy_kwargs": {"log_std_init": "x"}}}, "ppo: stable-baselines3 refused these settings"),
                        ({"ppo": {"n_steps": 0}}, "ppo.n_steps: must be an integer >= 1, got 0"),
                        ({"ppo": {"n_epochs": 0}}, "ppo.n_epochs: must be an integer >= 1, got 0"),  # SB3 failed mid-run
                        ({"ppo": {"target_kl": -1}}, "ppo.target_kl: must be > 0 (or absent: no early stop), got -1"),
                        ({"ppo": {"normalize_advantage": 3}}, "ppo.normalize_advantage: must be true or false, got 3"),
                        ({"env_id": "Nope-v0"}, "env_id: must be one of")):
        bad.write_text(yaml.safe_dump(data))
        out = tmp_path / "fresh"
        assert train_ppo.main(["--config", str(bad), "--out", str(out), "--n-envs", "1"]) == 2
        assert match in capsys.readouterr().err
        assert not out.exists() or not any(out.iterdir()), sorted(out.iterdir())


def test_a_shield_band_past_the_break_is_refused() -> None:
    env = gym.make("TrolleyQueue-v0", scenario="straight")
    with pytest.raises(ConfigError, match=r"phi_max_deg: must be below the env's termination.angle_limit_deg=60"):
        SafetyShield(env, config={"phi_max_deg": 75.0})
    SafetyShield(env, config={"phi_max_deg": 75.0, "enable_cbf": False})  # no CBF: no band to certify
    env.close()


@pytest.mark.parametrize(("missing", "match"), [("vecnormalize.pkl", "vecnormalize.pkl \\(their statistics\\) is missing"),
                                                ("config.yaml", "no config.yaml beside model.zip")])
def test_a_run_folder_without_its_files_is_refused(
    tmp_path: Path, missing: str, match: str, capsys: pytest.CaptureFixture[str]
) -> None:
    """Without its observation statistics the model would drive on unnormalised observations (silently worse);
    without its config on the dataclass defaults (another observation and action)."""
    from agents import evaluate as agents_evaluate

    run = tmp_path / "run"
    shutil.copytree(ROOT / "agents" / "pretrained" / "ppo_shielded", run)
    (run / missing).unlink()
    assert agents_evaluate.main(["--model", str(run), "--scenario", "straight", "--episodes", "1"]) == 2
    assert re.search(match, capsys.readouterr().err)


@pytest.mark.parametrize(("size", "match"), [(30000, r"not a whole SB3 model \(no data, policy.pth\)"),
                                             (0, r"not a whole zip archive")])
def test_a_damaged_model_is_refused_naming_it(
    tmp_path: Path, size: int, match: str, capsys: pytest.CaptureFixture[str]
) -> None:
    """A model.zip cut short (a copy or a save that stopped) opens, if at all, as the zip its policy.pth is:
    refused, named (PPO.load met an AssertionError or 'wasn't a zip-file' first)."""
    from agents import evaluate as agents_evaluate

    run = tmp_path / "run"
    shutil.copytree(ROOT / "agents" / "pretrained" / "ppo_shielded", run)
    (run / "model.zip").write_bytes((run / "model.zip").read_bytes()[:size])
    assert agents_evaluate.main(["--model", str(run), "--scenario", "straight", "--episodes", "1"]) == 2
    err = capsys.readouterr().err
    assert f"error: --model {run}: model.zip is not a model agents.train_ppo saved whole" in err
    assert re.search(match, err), err


def test_outputs_that_land_on_each_other_or_on_an_input_are_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The same path for two outputs, a file inside the bag's folder, an output over a file the run reads:
    refused before the run (each would be lost, or would destroy the input, at its end); nothing is written."""
    from agents import evaluate as agents_evaluate

    controller = tmp_path / "controller.yaml"
    controller.write_text((ROOT / "configs" / "controller.yaml").read_text())
    run = tmp_path / "run"
    shutil.copytree(ROOT / "agents" / "pretrained" / "ppo_shielded", run)
    before = {p.name: p.read_bytes() for p in run.iterdir() if p.is_file()}
    cases = [
        (baselines_evaluate.main, ["--json", str(tmp_path / "x"), "--plot", str(tmp_path / "x")], "--json .* and --plot .*: one"),
        (baselines_evaluate.main, ["--record", str(tmp_path / "bag"), "--video", str(tmp_path / "bag" / "a.gif")],
         "--video .* and --record .*: one would land on the other"),
        (baselines_evaluate.main, ["--controller", str(controller), "--json", str(controller)],
         "--json .*controller.yaml: it is --controller's controller.yaml, which the run reads"),
        (agents_evaluate.main, ["--model", str(run), "--json", str(run / "model.zip")],
         "--json .*model.zip: it is --model's model.zip, which the run reads"),
    ]
    for main, argv, match in cases:
        assert main(["--scenario", "straight", *argv]) == 2
        assert re.search(match, capsys.readouterr().err), argv
    assert controller.read_text() == (ROOT / "configs" / "controller.yaml").read_text()
    assert {p.name: p.read_bytes() for p in run.iterdir() if p.is_file()} == before
    assert not (tmp_path / "x").exists() and not (tmp_path / "bag").exists()


def test_a_controller_band_past_the_break_is_refused(tmp_path: Path) -> None:
    from baselines.policy import load_controller_config

    controller = load_controller_config({"safety": {"phi_max_deg": 85.0}})
    with pytest.raises(ConfigError, match="controller config: safety: phi_max_deg: must be below"):
        controller.for_env(load_config(None))


def test_yaml_numbers_read_as_text_and_directories_say_why(tmp_path: Path) -> None:
    path = tmp_path / "env.yaml"
    path.write_text("robot: {mass: 4e1}\n")  # YAML 1.1: a string
    with pytest.raises(ConfigError, match=r"robot.mass: must be a number, got '4e1' \(.*write it as 4.0e1"):
        load_config(path)
    path.write_text("robot: {mass: '40'}\n")  # quoted: text, and not for the exponent's reason
    with pytest.raises(ConfigError, match=r"robot.mass: must be a number, got '40' \(a number in quotes is text") as err:
        load_config(path)
    assert "exponent" not in str(err.value)
    with pytest.raises(ConfigError, match="is a directory, not a YAML file"):
        load_config(tmp_path)


def test_the_learning_curve_cli_checks_its_inputs(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from agents import plots

    run = tmp_path / "run"
    run.mkdir()
    (run / "eval_history.csv").write_text("timesteps,success_rate\n1,0.5\n")
    shipped = str(ROOT / "agents" / "pretrained" / "ppo_shielded")
    assert plots.main(["--out", str(tmp_path), shipped]) == 2  # a folder, not a PNG
    assert "give a .png file name" in capsys.readouterr().err
    assert plots.main(["--out", str(tmp_path / "c.png"), str(run)]) == 2
    assert "no column(s) break_rate" in capsys.readouterr().err
    assert not (tmp_path / "c.png").exists()
    assert plots.main(["--out", str(tmp_path / "c.png"), shipped]) == 0 and (tmp_path / "c.png").stat().st_size > 1000
    (tmp_path / "f.txt").write_text("")
    assert plots.main(["--out", str(tmp_path / "f.txt" / "c.png"), shipped]) == 2  # its folder is a file
    assert f"error: --out {tmp_path / 'f.txt' / 'c.png'}: {tmp_path / 'f.txt'} is a file" in capsys.readouterr().err
    (run / "eval_history.csv").write_bytes(bytes(range(128, 256)))
    assert plots.main(["--out", str(tmp_path / "d.png"), str(run)]) == 2
    assert f"{run / 'eval_history.csv'}: not a history of agents.train_ppo" in capsys.readouterr().err
    from agents.plots import run_labels  # two folders of one name: told apart, not one line for both

    assert list(run_labels([tmp_path / "a" / "run", tmp_path / "b" / "run"])) == ["a/run", "b/run"]
    assert list(run_labels([tmp_path / "run"])) == ["run"]


@pytest.mark.skipif(not Path("/proc/self").is_dir(), reason="needs Linux's /proc")
def test_an_output_folder_no_file_can_be_made_in_is_refused_before_anything_runs(tmp_path: Path) -> None:
    """The check makes a probe file (os.access says yes to root on /proc, where nothing can be made) and
    leaves nothing behind where it could."""
    with pytest.raises(ConfigError, match=r"--json /proc/x/r.json: the folder /proc cannot be written"):
        check_output_paths("/proc/x/r.json", None)
    with pytest.raises(ConfigError, match=r"--plot /proc/1/figs: the folder /proc/1 cannot be written"):
        check_output_paths(None, "/proc/1/figs")
    check_output_paths(str(tmp_path / "new" / "r.json"), str(tmp_path / "figs"))
    assert list(tmp_path.iterdir()) == []


def test_a_map_too_large_for_the_clearance_grid_is_refused_before_it_is_allocated() -> None:
    """A goal 10 km away would ask for a grid of GB, a thousand km away for tens of GB (a MemoryError traceback):
    refused, named."""
    from trolley_env.planning.occupancy import OccupancyMap
    from trolley_env.scenarios import load_scenario

    far = load_scenario({"name": "far", "trolleys": 5, "start": [0.0, 0.0, 0.0], "goal": [10_000.0, 0.0, 0.0]})
    with pytest.raises(ConfigError, match=r"scenario far: its map spans 10016 m x 16 m, 64M cells of 0.05 m; at most"):
        OccupancyMap.from_scenario(far)
    near = load_scenario({"name": "near", "trolleys": 5, "start": [0.0, 0.0, 0.0], "goal": [100.0, 0.0, 0.0]})
    assert OccupancyMap.from_scenario(near).shape == (320, 2320)  # 16 m x 116 m


def test_ctrl_c_before_the_first_checkpoint_says_to_start_over_and_after_it_to_resume(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """Ctrl-C before the first checkpoint leaves nothing to resume: the hint says so (not --resume, which
    would refuse); the same command starts over (the old history is removed). With a checkpoint: --resume."""
    out = tmp_path / "run"
    out.mkdir()

    def ctrl_c(*args: object, **kwargs: object) -> None:
        raise KeyboardInterrupt

    monkeypatch.setattr(train_ppo, "train", ctrl_c)
    assert train_ppo.main(["--config", str(ROOT / "configs" / "ppo_shielded.yaml"), "--out", str(out)]) == 130
    assert f"stopped (Ctrl-C): no checkpoint in {out} yet" in capsys.readouterr().err
    (out / "checkpoints").mkdir()
    (out / "checkpoints" / "ppo_50000_steps.zip").write_bytes(b"")
    assert train_ppo.main(["--config", str(ROOT / "configs" / "ppo_shielded.yaml"), "--out", str(out)]) == 130
    assert f"stopped (Ctrl-C): --resume {out} continues from its latest checkpoint" in capsys.readouterr().err


@pytest.mark.parametrize(("ppo", "match"), [
    ({"gamma": 1.5}, r"ppo.gamma: must be a discount in \[0, 1\], got 1.5"),
    ({"gae_lambda": -0.1}, r"ppo.gae_lambda: must be in \[0, 1\]"),
    ({"learning_rate": float("nan")}, r"ppo.learning_rate: must be a rate in \(0, 1\], got nan"),
    ({"learning_rate": 0.0}, r"ppo.learning_rate: must be a rate in \(0, 1\], got 0.0"),  # trains nothing
    ({"policy_kwargs": {"net_arch": {"pi": 64, "vf": [64]}}}, r"net_arch: must be a list of layer sizes > 0"),
    ({"policy_kwargs": {"net_arch": [-1]}}, r"ppo.policy_kwargs.net_arch: must be a list of layer sizes > 0"),
    ({"policy_kwargs": {"net_arch": {"pi": [64], "vf": [0]}}}, r"net_arch: must be a list of layer sizes > 0"),
])
def test_ppo_numbers_out_of_range_are_refused_when_the_config_loads(ppo: dict[str, object], match: str) -> None:
    """SB3 takes them and fails mid-training (a NaN in the action distribution, a negative tensor size)."""
    with pytest.raises(ConfigError, match=match):
        train_ppo.load_train_config({"ppo": ppo})


def test_a_sweep_policy_may_not_set_the_worlds_env_config_even_through_kwargs() -> None:
    """The world is the sweep's condition: refused for an entry point that takes ``**kwargs`` too (it would
    get ``env_config`` twice, a TypeError in the middle of the sweep)."""
    from trolley_env.evaluation.policy import check_kwargs

    for entry_point in ("baselines.policy:load", "tests.sweep_helpers:any_policy"):
        with pytest.raises(ConfigError, match=r"kwargs: env_config is the world's \(the sweep's condition\)"):
            check_kwargs(entry_point, {"env_config": "configs/randomized.yaml"})


def test_ctrl_c_before_the_run_starts_claims_no_bag(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from trolley_env.evaluation.outputs import interrupted

    bag = tmp_path / "bag"
    assert interrupted(bag) == 130 and "bag" not in capsys.readouterr().err  # not made: the run never began
    bag.mkdir()
    (bag / "metadata.yaml").write_text("")
    assert interrupted(bag) == 130 and f"the bag in {bag} holds the run up to the stop" in capsys.readouterr().err
