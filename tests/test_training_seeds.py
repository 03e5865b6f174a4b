"""agents: the training workers' seeds (recorded, independent, kept after SB3 reseeds) and the held-out
evaluation seeds (episode i of an evaluation is the episode of seed + i, whatever the env count)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import DummyVecEnv

from agents import evaluate as agents_evaluate
from agents import train_ppo
from agents.config import HELD_OUT_SEED, EvalSettings, TrainConfig, load_run_config, load_train_config
from agents.envs import make_env
from trolley_env.config import ConfigError
from trolley_env.scenarios import Scenario, scenario_spec
from trolley_env.wrappers import ScenarioMix

ROOT = Path(__file__).resolve().parents[1]


def test_worker_seeds_follow_the_documented_scheme() -> None:
    assert TrainConfig(seed=7, n_envs=4).worker_seeds == (7000, 7001, 7002, 7003)
    assert TrainConfig(seed=0, n_envs=2).worker_seeds == (0, 1)
    top = TrainConfig(seed=999, n_envs=1000).worker_seeds
    assert top[-1] == 999_999 < HELD_OUT_SEED == agents_evaluate.DEFAULT_SEED


def test_workers_keep_their_seeds_after_ppo_seeds_the_env() -> None:
    """SB3's ``PPO(seed=K)`` reseeds the env with K + i; ``seed_workers`` afterwards wins at the first reset."""
    config = TrainConfig(scenarios=("straight",), n_envs=2, seed=1)
    venv = DummyVecEnv([lambda: make_env(config, config.scenarios, shield=False) for _ in range(2)])
    try:
        train_ppo.seed_workers(venv, config.worker_seeds)  # where the old script seeded them: before PPO(...)
        PPO("MlpPolicy", venv, seed=config.seed, n_steps=8, batch_size=8, device="cpu")
        venv.reset()  # so they reset with PPO's seed + i
        train_ppo.seed_workers(venv, config.worker_seeds)  # what the script does now, after PPO(...)
        venv.reset()
        venv.reset()  # unseeded: continues each env's RNGs
        assert [[seed for seed, _ in r] for r in venv.get_attr("seeded_resets")] == [[1, 1000], [2, 1001]]
        with pytest.raises(ValueError, match="consecutive"):
            train_ppo.seed_workers(venv, [5, 7])
    finally:
        venv.close()


class _SeededResetSpy(BaseCallback):
    """Each training worker's seeded resets (``ScenarioMix.seeded_resets``) at training start and end."""

    def __init__(self) -> None:
        super().__init__()
        self.at_start: list[list[tuple[int, Any]]] = []
        self.at_end: list[list[tuple[int, Any]]] = []
        self.stages: list[list[tuple[str, ...]]] = []  # the workers' scenarios, at the start and at each change
        self.switched_at = -1

    def _on_training_start(self) -> None:
        self.at_start = self.training_env.get_attr("seeded_resets")
        self.stages = [self.training_env.get_attr("scenarios")]

    def _on_step(self) -> bool:
        stage = self.training_env.get_attr("scenarios")
        if stage != self.stages[-1]:
            self.stages.append(stage)
            self.switched_at = self.num_timesteps
        return True

    def _on_training_end(self) -> None:
        self.at_end = self.training_env.get_attr("seeded_resets")


def _hall(seed: int) -> Any:
    env = gym.make("TrolleyQueue-v0", scenario="random")
    try:
        return env.reset(seed=seed)[1]["scenario"]
    finally:
        env.close()


@pytest.mark.slow
def test_training_workers_reset_from_their_recorded_seeds(tmp_path: Path) -> None:
    """Runs with seeds 0 and 1 (2 workers each, a curriculum switch): disjoint seeds, the halls they name."""
    data = {
        "curriculum": [{"scenarios": ["random"], "until_steps": 128}, {"scenarios": ["random", "straight"]}],
        "eval": {"every_steps": 10**6, "episodes": 1},  # no evaluation in a run this short
        "timesteps": 256,
        "n_envs": 2,
        "checkpoint_every": 10**6,
        "ppo": {"n_steps": 64, "batch_size": 64, "n_epochs": 1, "policy_kwargs": {"net_arch": [8]}},
    }
    seeds: dict[int, list[int]] = {}
    halls: dict[int, list[Any]] = {}
    for seed in (0, 1):
        out, spy = tmp_path / f"seed{seed}", _SeededResetSpy()
        train_ppo.train(load_train_config({**data, "seed": seed}), out, callbacks=[spy])
        seeds[seed] = json.loads((out / "worker_seeds.json").read_text())
        assert seeds[seed] == [seed * 1000, seed * 1000 + 1]
        assert list(load_train_config(out / "config.yaml").worker_seeds) == seeds[seed]
        # one seeded reset per worker, from its recorded seed, and no reseeding later (curriculum included)
        assert [[s for s, _ in r] for r in spy.at_start] == [[s] for s in seeds[seed]]
        assert spy.at_end == spy.at_start
        # the curriculum switched every worker's scenarios once, at its stage bound (the callbacks run in order:
        # the spy sees the switch in the step the curriculum made it)
        assert spy.stages == [[("random",)] * 2, [("random", "straight")] * 2] and spy.switched_at == 128
        halls[seed] = [r[0][1] for r in spy.at_start]
        assert halls[seed] == [_hall(s) for s in seeds[seed]]  # the hall each worker first trained on
    assert not set(seeds[0]) & set(seeds[1])
    assert not {h.name for h in halls[0]} & {h.name for h in halls[1]}


def test_held_out_episode_i_is_the_episode_of_seed_plus_i() -> None:
    """Training-time evaluation: episode i after reset(seed=s) is reset(seed=s + i), whatever came before."""
    config = TrainConfig(scenarios=("random",), env_config=str(ROOT / "configs" / "randomized.yaml"))
    env = make_env(config, ["random"], shield=False, seed_step=1)
    halls = []
    env.reset(seed=500)
    for steps in (3, 7, 1):  # episodes of different lengths consume different amounts of per-step noise
        for _ in range(steps):
            env.step(np.array([0.3, 0.0, 0.3, 0.0], dtype=np.float32))
        halls.append(env.reset()[1]["scenario"])
    for i, hall in enumerate(halls, start=1):
        alone = make_env(config, ["random"], shield=False)
        assert alone.reset(seed=500 + i)[1]["scenario"] == hall
        alone.close()
    env.close()


def test_two_eval_envs_drive_the_held_out_episodes_by_turns() -> None:
    """seed_step 2: envs seeded s and s + 1 drive s, s + 2, ... and s + 1, s + 3, ...: the episodes of one env."""
    config = TrainConfig(scenarios=("random",))
    envs = [make_env(config, ["random"], shield=False, seed_step=2) for _ in range(2)]
    halls: dict[int, Any] = {}
    for j, env in enumerate(envs):
        halls[40 + j] = env.reset(seed=40 + j)[1]["scenario"]
        for k in (1, 2):
            env.step(np.array([0.3, 0.0, 0.3, 0.0], dtype=np.float32))
            halls[40 + j + 2 * k] = env.reset()[1]["scenario"]
        env.close()
    alone = make_env(config, ["random"], shield=False)
    for seed, hall in halls.items():
        assert alone.reset(seed=seed)[1]["scenario"] == hall, seed
    alone.close()
    with pytest.raises(ValueError, match="seed_step"):
        ScenarioMix(gym.make("TrolleyQueue-v0"), ["straight"], seed_step=-1)


def test_wrapped_envs_are_remade_from_their_spec() -> None:
    """``gym.make(env.spec)`` (what the env's copy error tells users) rebuilds the wrappers with their arguments."""
    from trolley_env.wrappers import SafetyShield

    env = SafetyShield(ScenarioMix(gym.make("TrolleyQueue-v0"), ["u_turn", "straight"], seed_step=2), penalty=0.5)
    again = gym.make(env.spec)
    assert isinstance(again, SafetyShield) and again.penalty == 0.5
    assert isinstance(again.env, ScenarioMix) and again.env.seed_step == 2
    assert [s.name for s in again.env._specs] == ["u_turn", "straight"]
    first = env.reset(seed=3)[1]["scenario"], again.reset(seed=3)[1]["scenario"]
    assert first[0] == first[1]
    env.close()
    again.close()


def test_the_mix_draws_on_a_stream_of_its_own() -> None:
    """ScenarioMix's draw and the env's np_random of one reset seed are independent streams: on one generator
    per seed the mix's choice of "random" fixed the hall's first draw, its trolley count (only 6-8 of 3-8)."""
    env = ScenarioMix(gym.make("TrolleyQueue-v0"), ["straight", "random"], seed_step=1)
    env.reset(seed=0)
    counts = set()
    for _ in range(40):
        scenario = env.reset()[1]["scenario"]
        if scenario.name.startswith("random_hall"):
            counts.add(scenario.trolleys)
    env.close()
    assert min(counts) <= 5 and max(counts) >= 6, counts


def test_a_resume_never_gives_the_workers_the_held_out_seeds() -> None:
    """eval.seed inside the run's block of 1000: the start is below it, and so must every resume be."""
    config = TrainConfig(seed=0, n_envs=4, eval=EvalSettings(seed=100))
    assert config.resumed_worker_seeds(24) == (96, 97, 98, 99)
    with pytest.raises(ConfigError, match=r"resume 25: the workers' seeds 100\.\.103 would reach the held-out"):
        config.resumed_worker_seeds(25)


def test_a_run_folder_keeps_its_scenario_files_and_loads_from_anywhere(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, short_scenario: Path
) -> None:
    """A run trained on scenario files names its copies in ``config.yaml`` (``scenarios/<i>_<name>``), and
    ``load_run_config`` reads them from the run folder, whatever the working directory; built-ins and random
    are left as they are, and a file named twice is copied once."""
    monkeypatch.chdir(short_scenario.parent)
    config = load_train_config({
        "scenarios": [short_scenario.name, "random"],
        "curriculum": [{"scenarios": ["straight", short_scenario.name], "until_steps": 1000},
                       {"scenarios": [short_scenario.name, "random"]}],
    })
    out = tmp_path / "run"
    train_ppo._write_run_files(config, out, "")
    assert sorted(p.name for p in (out / "scenarios").iterdir()) == ["0_short.yaml"]
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    short_scenario.unlink()  # the original is gone: only the run's copy can be read
    loaded = load_run_config(out / train_ppo.CONFIG_FILE)
    copy = str((out / "scenarios" / "0_short.yaml").resolve())
    assert loaded.scenarios == (copy, "random")
    assert loaded.curriculum[0].scenarios == ("straight", copy)
    scenario = scenario_spec(loaded.scenarios[0])
    assert isinstance(scenario, Scenario) and scenario.name == "short"
