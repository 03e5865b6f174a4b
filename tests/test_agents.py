"""agents: strict training configs, the env stack, torch threads, a short PPO run through both CLIs and the
seed curves (the seeds: ``tests/test_training_seeds.py``; evaluation during training: ``tests/test_training_evals.py``;
the shipped runs: ``tests/test_pretrained.py``)."""

from __future__ import annotations

import dataclasses
import json
import pickle
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
import yaml
from matplotlib.image import imread
from stable_baselines3.common.callbacks import BaseCallback

from agents import evaluate as agents_evaluate
from agents import train_ppo
from agents.config import TrainConfig, load_run_config, load_train_config, ppo_kwargs
from agents.envs import make_env
from agents.policy import LoadedPolicy
from agents.plots import plot_seed_curves, read_history
from trolley_env.config import ConfigError, load_config
from trolley_env.factory import make_env as make_any_env
from trolley_env.wrappers import SafetyShield, ScenarioMix

from tests.agents_helpers import tiny_config

ROOT = Path(__file__).resolve().parents[1]
EVAL_KEYS = {
    "episodes",
    "success_rate",
    "break_rate",
    "collision_rate",
    "terminations",
    "shield_intervention_rate",
    "mean_return",
    "distance_error_cm",
    "phi_max_deg",
    "time_to_goal_s",
}


@pytest.mark.parametrize("name", ["ppo.yaml", "ppo_shielded.yaml", "ppo_shielded_randomized.yaml"])
def test_shipped_training_configs_load(name: str) -> None:
    config = load_train_config(ROOT / "configs" / name)
    assert config.shield.enabled == (name != "ppo.yaml")
    assert config.scenarios == ("random",)
    kwargs = ppo_kwargs(config)
    assert kwargs["policy_kwargs"]["activation_fn"].__name__ == "Tanh"


@pytest.mark.parametrize(
    ("data", "field"),
    [
        ({"timestep": 10}, "timestep"),
        ({"shield": {"penalty": -1.0}}, "shield.penalty"),
        ({"shield": {"enable": True}}, "shield.enable"),
        ({"ppo": {"n_step": 128}}, "n_step"),
        ({"ppo": {"seed": 3}}, "seed"),
        ({"ppo": {"policy_kwargs": {"activation_fn": "sigmoid"}}}, "activation_fn"),
        ({"ppo": {"policy_kwargs": {"net_arch": {"pi": [8], "v": [8]}}}}, r"net_arch: unknown key\(s\) v"),
        ({"n_envs": 0}, "n_envs"),
        ({"seed": 20000}, "seed"),
        ({"seed": 1000}, "seed"),  # worker seeds 1,000,000.. are agents.evaluate's held-out episodes
        ({"seed": 9, "eval": {"seed": 9003}}, "seed"),  # worker 3 would reset with eval.seed
        ({"n_envs": 1001}, "n_envs"),  # worker 1000 of seed k would be worker 0 of seed k + 1
        ({"curriculum": [{"scenarios": ["straight"]}, {"scenarios": ["random"]}]}, "until_steps"),
        ({"scenarios": []}, "scenarios"),
        ({"torch_threads": 0}, "torch_threads"),
    ],
)
def test_bad_training_configs_name_the_field(data: dict[str, Any], field: str) -> None:
    with pytest.raises(ConfigError, match=field):
        load_train_config(data)


def test_curriculum_stages() -> None:
    config = load_train_config(
        {"curriculum": [{"scenarios": ["straight"], "until_steps": 1000}, {"scenarios": ["random", "u_turn"]}]}
    )
    assert config.stage_scenarios(0) == ("straight",)
    assert config.stage_scenarios(1000) == ("random", "u_turn")
    assert config.all_scenarios == ("straight", "random", "u_turn")


def test_env_stack_order_and_scenario_mix() -> None:
    config = TrainConfig(scenarios=("straight", "u_turn"))
    env = make_env(config, config.scenarios, shield=True)
    assert type(env).__name__ == "Monitor" and isinstance(env.env, SafetyShield)  # Monitor outside the shield
    names = [env.reset(seed=s)[1]["scenario"].name for s in range(12)]
    assert set(names) == {"straight", "u_turn"}
    assert names == [env.reset(seed=s)[1]["scenario"].name for s in range(12)]  # follows the seed
    mix = env.env.env
    assert isinstance(mix, ScenarioMix)
    mix.set_scenarios(["right_angle"])
    assert env.reset()[1]["scenario"].name == "right_angle"
    env.close()


def test_a_run_without_the_shield_observes_no_correction_whatever_it_inherits() -> None:
    """``shield: {enabled: false}`` over configs/ppo_shielded.yaml inherits ``observe_correction: true``; the
    run trains without a correction to observe, and evaluating it, with or without the shield, gives the
    policy the observation it trained on (not 4 entries more)."""
    config = load_train_config({"shield": {"enabled": False}})
    assert config.shield.observe_correction and not config.shield.correction_observed
    trained = make_env(config, ("straight",), shield=config.shield.enabled)
    shape = trained.observation_space.shape
    assert trained.reset(seed=0)[0].shape == shape
    for shield in (False, True):
        policy = LoadedPolicy(None, None, config, ROOT, load_config(None), shield=shield)  # type: ignore[arg-type]
        driven = policy.wrap_env(make_any_env("TrolleyQueue-v0", "straight", load_config(None)))
        assert driven.observation_space.shape == shape and driven.reset(seed=0)[0].shape == shape, shield
        driven.close()
    shielded = load_train_config({})
    assert shielded.shield.correction_observed  # as shipped: in the shield, the correction is observed
    assert make_env(shielded, ("straight",), shield=True).observation_space.shape[0] == shape[0] + 4
    trained.close()


class _ThreadSpy(BaseCallback):
    """torch's thread count while the model trains."""

    def __init__(self) -> None:
        super().__init__()
        self.seen: set[int] = set()

    def _on_step(self) -> bool:
        self.seen.add(torch.get_num_threads())
        return True


@pytest.mark.parametrize("threads", [1, 2])
def test_training_runs_torch_on_the_configs_threads_and_restores_them(tmp_path: Path, threads: int) -> None:
    data = {
        "scenarios": ["straight"],
        "eval": {"every_steps": 10**6, "episodes": 1},
        "timesteps": 64,
        "n_envs": 1,
        "checkpoint_every": 10**6,
        "torch_threads": threads,
        "ppo": {"n_steps": 64, "batch_size": 64, "n_epochs": 1, "policy_kwargs": {"net_arch": [8]}},
    }
    before = torch.get_num_threads()
    spy = _ThreadSpy()
    train_ppo.train(load_train_config(data), tmp_path / "run", callbacks=[spy])
    assert spy.seen == {threads}
    assert torch.get_num_threads() == before


class _SaveAt(BaseCallback):
    """Saves the model and its statistics at step ``step`` into ``folder`` (after the evaluation there)."""

    def __init__(self, step: int, folder: Path) -> None:
        super().__init__()
        self.step, self.folder = step, folder

    def _on_step(self) -> bool:
        if self.num_timesteps == self.step:
            self.folder.mkdir(parents=True, exist_ok=True)
            self.model.save(self.folder / "model.zip")
            self.model.get_vec_normalize_env().save(str(self.folder / "vecnormalize.pkl"))
        return True


@pytest.mark.slow
def test_short_run_trains_saves_reloads_and_evaluates(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out, at_last = tmp_path / "run", tmp_path / "at_last_evaluation"
    config = load_train_config({**yaml.safe_load(tiny_config(tmp_path, True).read_text()), "seed": 3})
    train_ppo.train(config, out, "python -m agents.train_ppo ...", callbacks=[_SaveAt(1024, at_last)])
    for name in ("model.zip", "vecnormalize.pkl", "config.yaml", "env_config.yaml", "command.txt", "eval_history.csv"):
        assert (out / name).is_file(), name
    assert not (out / "learning_curve.png").exists()  # training returns data; the CLI draws it
    assert list((out / "checkpoints").glob("*.zip")) and list((out / "tb").rglob("events.*"))
    history = read_history(out / "eval_history.csv")
    assert list(history["timesteps"]) == [512.0, 1024.0] and np.all(history["episodes"] == 2)
    assert np.all((history["intervention_rate"] >= 0) & (history["intervention_rate"] <= 1))
    assert load_train_config(out / "config.yaml").seed == 3
    assert json.loads((out / "worker_seeds.json").read_text()) == [3000, 3001]
    capsys.readouterr()

    results = {}
    eval_seed = load_train_config(out / "config.yaml").eval.seed
    for flag in ("--shield", "--no-shield"):
        json_path = tmp_path / f"{flag}.json"
        argv = ["--model", str(out), flag, "--episodes", "2", "--seed", str(eval_seed), "--json", str(json_path),
                "--plot", str(tmp_path / flag)]
        assert agents_evaluate.main(argv) == 0
        printed = json.loads(capsys.readouterr().out)
        results[flag] = json.loads(json_path.read_text())
        assert printed == results[flag]
        assert EVAL_KEYS <= set(printed) and printed["episodes"] == 2
        assert sum(printed["terminations"].values()) == 2
        assert (tmp_path / flag / "episode_000" / "overview.png").is_file()
    assert results["--shield"]["shield"] and 0 <= results["--shield"]["shield_intervention_rate"] <= 1
    assert results["--no-shield"]["shield_intervention_rate"] is None
    # the last training-time evaluation drove the model and statistics of its step (saved right after it,
    # before the last update) on the episodes agents.evaluate --seed eval.seed drives: each rate has one definition
    for name in ("config.yaml", "env_config.yaml"):
        shutil.copy(out / name, at_last / name)
    json_path = tmp_path / "at_last.json"
    argv = ["--model", str(at_last), "--episodes", "2", "--seed", str(eval_seed), "--json", str(json_path)]
    assert agents_evaluate.main(argv) == 0
    capsys.readouterr()
    summary, last = json.loads(json_path.read_text()), {k: float(v[-1]) for k, v in history.items()}
    for key in ("success_rate", "break_rate", "collision_rate"):
        assert last[key] == summary[key], key
    # pooled over the steps in both; the same flags, summed in another order: 1e-12 absorbs the rounding
    assert last["intervention_rate"] == pytest.approx(summary["shield_intervention_rate"], rel=1e-12)

    # the same policy from its .zip; the run folder's normalisation is found beside it
    policy = agents_evaluate.load_policy(out / "model.zip")
    assert policy.normalizer is not None and policy.config.shield.enabled
    assert policy.config.action.mode == "residual" and policy.config.shield.observe_correction  # as shipped


def test_evaluate_bad_input(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert agents_evaluate.main(["--model", str(tmp_path / "missing")]) == 2
    assert "no such file" in capsys.readouterr().err
    assert agents_evaluate.main(["--model", str(tmp_path)]) == 2
    assert "no model.zip" in capsys.readouterr().err
    assert train_ppo.main(["--config", str(tmp_path / "nope.yaml")]) == 2
    assert "no such file" in capsys.readouterr().err


def test_action_settings_load_strictly() -> None:
    config = load_train_config({"action": {"mode": "residual", "residual_scale": 0.3}})
    assert config.action.mode == "residual" and config.action.residual_scale == 0.3
    assert TrainConfig().action.mode == "direct"  # the dataclass default; the shipped configs choose residual
    with pytest.raises(ConfigError, match="action.mode: must be one of"):
        load_train_config({"action": {"mode": "offset"}})
    with pytest.raises(ConfigError, match=r"unknown key\(s\) action.gain"):
        load_train_config({"action": {"gain": 1.0}})



def test_a_training_file_overrides_the_shipped_config_and_a_run_record_is_read_as_it_is(tmp_path: Path) -> None:
    """The one defaults rule: a partial training file or mapping lays its keys over configs/ppo_shielded.yaml
    (nested sections key by key); a run folder's config.yaml is a record, read as written, so a run of the
    direct action (before ``action`` existed) still loads as one."""
    shipped = load_train_config(ROOT / "configs" / "ppo_shielded.yaml")
    (tmp_path / "mine.yaml").write_text("seed: 3\neval: {episodes: 10}\n")
    mine = load_train_config(tmp_path / "mine.yaml")
    assert mine == dataclasses.replace(shipped, seed=3, eval=dataclasses.replace(shipped.eval, episodes=10))
    assert load_train_config({"seed": 3}) == dataclasses.replace(shipped, seed=3)
    for name in ("ppo.yaml", "ppo_shielded.yaml", "ppo_shielded_randomized.yaml"):  # whole files: nothing inherited
        assert load_train_config(ROOT / "configs" / name) == load_run_config(ROOT / "configs" / name), name
    old = ROOT / "benchmarks" / "results" / "ppo_runs" / "ppo_shielded_seed0" / "config.yaml"
    assert "action" not in yaml.safe_load(old.read_text()) and load_run_config(old).action.mode == "direct"
    with pytest.raises(ConfigError, match="mine.yaml: .*unknown key"):
        (tmp_path / "mine.yaml").write_text("sed: 3\n")
        load_train_config(tmp_path / "mine.yaml")

def test_seed_curves_draw_each_seed_and_the_intervention_rate_when_logged(tmp_path: Path) -> None:
    header = "timesteps,episodes,success_rate,break_rate,collision_rate,timeout_rate,intervention_rate\n"
    for seed, rate in ((0, 0.9), (1, 0.8)):
        (tmp_path / f"s{seed}.csv").write_text(header + f"25000,30,1.0,0.0,0.0,0.0,{rate}\n50000,30,1.0,0.0,0.0,0.0,0.7\n")
    (tmp_path / "old.csv").write_text("timesteps,episodes,success_rate,break_rate\n100000,30,0.5,0.0\n")
    three = plot_seed_curves({f"seed{k}": tmp_path / f"s{k}.csv" for k in (0, 1)}, tmp_path / "a.png", "cfg")
    two = plot_seed_curves({"seed0": tmp_path / "s0.csv", "old": tmp_path / "old.csv"}, tmp_path / "b.png", "cfg")
    (tmp_path / "bare.csv").write_text(header + "25000,30,1.0,0.0,0.0,0.0,nan\n")  # trained without the shield
    empty = plot_seed_curves({"seed0": tmp_path / "s0.csv", "bare": tmp_path / "bare.csv"}, tmp_path / "c.png", "cfg")
    width3, width2 = imread(three).shape[1], imread(two).shape[1]
    assert width3 == pytest.approx(1.5 * width2, rel=0.02)  # a third panel, only where every history has the rate
    assert imread(empty).shape[1] == pytest.approx(width2, rel=0.02)  # and not an empty one for a column of NaN


@pytest.mark.slow
def test_training_in_process_and_in_worker_processes_gives_the_same_bits(tmp_path: Path) -> None:
    """vec_env "dummy" against "subproc": the same model parameters and normalisation, exactly.

    Exact, not within a tolerance: both run the same env code under the same kernels on this machine and
    feed PPO the same arrays; only where the envs run differs (four PyBullet worlds in one process or one
    each). Time-outs every 3 s (30 steps) make PPO bootstrap truncated episodes from their last
    observation, which the two pass on differently (a worker's info dict, pickled)."""
    env_yaml = tmp_path / "env.yaml"
    env_yaml.write_text(yaml.safe_dump({"termination": {"time_limit_s": 3.0}}))
    data = {
        "scenarios": ["straight", "right_angle"],
        "env_config": str(env_yaml),
        "eval": {"every_steps": 10**6, "episodes": 1},
        "timesteps": 256,
        "n_envs": 2,
        "checkpoint_every": 10**6,
        "ppo": {"n_steps": 64, "batch_size": 64, "n_epochs": 2, "policy_kwargs": {"net_arch": [8]}},
    }
    trained = {}
    for kind in ("dummy", "subproc"):
        out = tmp_path / kind
        model = train_ppo.train(load_train_config({**data, "vec_env": kind}), out)
        with (out / "vecnormalize.pkl").open("rb") as f:
            norm = pickle.load(f)
        trained[kind] = (
            {k: v.clone() for k, v in model.policy.state_dict().items()},
            norm.obs_rms.mean.copy(),
            norm.obs_rms.var.copy(),
            model.rollout_buffer.rewards.copy(),
        )
    (params_d, mean_d, var_d, rew_d), (params_s, mean_s, var_s, rew_s) = trained["dummy"], trained["subproc"]
    assert params_d.keys() == params_s.keys()
    for name in params_d:
        assert torch.equal(params_d[name], params_s[name]), name
    assert np.array_equal(mean_d, mean_s) and np.array_equal(var_d, var_s)
    assert np.array_equal(rew_d, rew_s)


def test_vec_env_names_what_it_takes() -> None:
    with pytest.raises(ConfigError, match=r"vec_env.*dummy, subproc.*'threads'"):
        load_train_config({"vec_env": "threads"})
    assert TrainConfig().vec_env == "dummy"


def test_the_progress_bar_counts_the_steps_training_really_takes() -> None:
    """SB3 collects whole rollouts, so 25,000 steps of 4 envs x 512 train 26,624: the bar's total says so."""
    from types import SimpleNamespace

    from agents.callbacks import ProgressCallback

    model = SimpleNamespace(n_steps=512, get_env=lambda: SimpleNamespace(num_envs=4), logger=None)
    for asked, runs in ((25_000, 26_624), (2048, 2048), (2049, 4096)):
        callback = ProgressCallback(asked)
        callback.init_callback(model)  # type: ignore[arg-type]
        assert callback.steps_to_run() == runs


class _ScenarioSpy(BaseCallback):
    """The training workers' scenarios when training ends."""

    def __init__(self) -> None:
        super().__init__()
        self.at_end: list[Any] = []

    def _on_step(self) -> bool:
        return True

    def _on_training_end(self) -> None:
        self.at_end = self.training_env.get_attr("scenarios")


def test_a_stage_bound_inside_the_first_vec_step_still_switches_the_curriculum(tmp_path: Path) -> None:
    """2 workers: the first callback step is at step 2, past a bound at 1; the workers once kept the first stage."""
    data = {
        "curriculum": [{"scenarios": ["straight"], "until_steps": 1}, {"scenarios": ["right_angle"]}],
        "eval": {"every_steps": 10**6, "episodes": 1},
        "timesteps": 32,
        "n_envs": 2,
        "checkpoint_every": 10**6,
        "ppo": {"n_steps": 16, "batch_size": 32, "n_epochs": 1, "policy_kwargs": {"net_arch": [8]}},
    }
    spy = _ScenarioSpy()
    train_ppo.train(load_train_config(data), tmp_path / "run", callbacks=[spy])
    assert spy.at_end == [("right_angle",)] * 2


def test_an_action_setting_the_env_refuses_names_the_field() -> None:
    """tracker_speed above the env's v_max: a ConfigError naming action.tracker_speed (train_ppo exits 2),
    not TrackerResidual's ValueError about "speed": as the config loads, and from the env of a config made
    in code (which no load checked)."""
    with pytest.raises(ConfigError, match=r"action\.tracker_speed: must lie in \(0, v_max="):
        load_train_config({"action": {"tracker_speed": 99.0}})
    loaded = load_train_config({})
    config = dataclasses.replace(loaded, action=dataclasses.replace(loaded.action, tracker_speed=99.0))
    with pytest.raises(ConfigError, match=r"action\.tracker_speed: must lie in \(0, v_max="):
        make_env(config, ("straight",), shield=False)


def test_evaluating_a_zip_protects_its_run_folders_files(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """--model RUN/model.zip reads RUN/config.yaml (and the statistics): no output may overwrite them."""
    run = tmp_path / "run"
    shutil.copytree(ROOT / "agents" / "pretrained" / "ppo_shielded", run)
    before = (run / "config.yaml").read_bytes()
    assert agents_evaluate.main(["--model", str(run / "model.zip"), "--json", str(run / "config.yaml")]) == 2
    assert "which the run reads" in capsys.readouterr().err
    assert (run / "config.yaml").read_bytes() == before


def test_a_bad_config_in_worker_processes_names_its_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """vec_env subproc: the workers die building their envs; the error is theirs (once "[Errno 104] Connection
    reset by peer", the pipe's)."""
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump({"scenarios": ["nosuch"], "vec_env": "subproc", "n_envs": 2}))
    assert train_ppo.main(["--config", str(bad), "--out", str(tmp_path / "run")]) == 2
    assert "error: unknown scenario 'nosuch'" in capsys.readouterr().err
