"""The grid of an evaluation sweep: its config (strict YAML) and one episode of one grid cell.

A sweep file (``configs/sweeps/*.yaml``, loaded by :func:`load_sweep_config`)::

    name: smoke
    policies:                        # what drives
      - {name: paper, kind: reference}                        # the reference stack, the paper's CBF
      - {name: robust, kind: reference, cbf: robust}          # ... the robust CBF; cbf: none switches it off
      - {name: ppo, kind: ppo, run: agents/pretrained/ppo_shielded, shield: true}
    scenarios: [straight, u_turn_mirror, configs/scenarios/u_turn.yaml, "random:5", random]
    conditions:                      # what world: an env config each (null: the defaults)
      - {name: nominal}
      - {name: randomized, env_config: configs/randomized.yaml}
    seed_start: 0                    # episode seeds seed_start .. seed_start + episodes - 1, per cell
    episodes: 2
    timeout_s: 600                   # one episode's wall-time limit (s); then it is retried once

``random`` draws a new hall (3-8 trolleys) per seed, ``random:N`` one with N trolleys. :func:`run_episode`
runs one ``(policy, scenario, condition, seed)`` and returns its row (:data:`METRICS`, the physics draws);
it builds the env and the policy once per worker process and cell, and keeps them as long as the worker
lives, every cell it has run (one env and one policy each; the robustness grid has 10 cells). A PPO run
folder is loaded there, lazily, so only workers that need it import torch.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from trolley_env.config import RANDOMIZATION_BOUNDS, ConfigError, EnvConfig, check_field, load_config, load_yaml_config
from trolley_env.scenarios import scenario_spec

POLICY_KINDS = ("reference", "ppo")
CBF_CHOICES = ("paper", "robust", "none")
BREAKS = ("distance_break", "angle_break")
#: Columns of a row, in order: the grid cell, the outcome, the metrics, the physics draws.
CELL = ("policy", "scenario", "condition", "seed")
STATUS = ("status", "error", "attempts", "wall_s")
METRICS = (
    "termination",
    "success",
    "steps",
    "time_s",
    "distance_error_cm_mean",
    "distance_error_cm_max",
    "phi_max_deg",
    "phi_above_50_share",
    "distance_error_cm_max_measured",
    "phi_max_deg_measured",
    "clf_violated_steps",
    "cbf_violated_steps",
    "intervention_rate",
)
PHYSICS = tuple(f"physics.{name}" for name in RANDOMIZATION_BOUNDS)
COLUMNS = CELL + STATUS + METRICS + PHYSICS


@dataclass(frozen=True)
class PolicySpec:
    """One policy of the grid."""

    name: str  #: its name in rows and plots
    kind: str = "reference"  #: 'reference' (MPC -> DT-CLF -> CBF) or 'ppo' (a run folder)
    #: 'paper', 'robust' or 'none' (ppo: the shield's CBF, whatever the run trained with; 'none': no shield)
    cbf: str = "paper"
    clf: bool = True  #: reference: run the DT-CLF stage
    centralized: bool = False  #: reference: the centralized CBF-QP (eq. 27)
    controller: str | None = None  #: reference: controller YAML (None: configs/controller.yaml)
    run: str | None = None  #: ppo: the run folder (or .zip) of agents.train_ppo
    shield: bool = True  #: ppo: inside the SafetyShield

    def __post_init__(self) -> None:
        check_field(bool(self.name), "name", "must not be empty")
        check_field(self.kind in POLICY_KINDS, "kind", f"must be one of {', '.join(POLICY_KINDS)}, got {self.kind!r}")
        check_field(self.cbf in CBF_CHOICES, "cbf", f"must be one of {', '.join(CBF_CHOICES)}, got {self.cbf!r}")
        check_field(self.kind != "ppo" or self.run is not None, "run", "a ppo policy needs its run folder")


@dataclass(frozen=True)
class ConditionSpec:
    """One world of the grid: an env config."""

    name: str  #: its name in rows and plots
    env_config: str | None = None  #: env YAML (None: the defaults); e.g. configs/randomized.yaml

    def load(self) -> EnvConfig:
        """The env config (strict)."""
        return load_config(self.env_config)


@dataclass(frozen=True)
class SweepConfig:
    """A sweep file (module docstring)."""

    name: str = "sweep"  #: the sweep's name
    policies: tuple[PolicySpec, ...] = ()
    scenarios: tuple[str, ...] = ()
    conditions: tuple[ConditionSpec, ...] = (ConditionSpec("nominal"),)
    seed_start: int = 0  #: first reset seed of every cell
    episodes: int = 1  #: seeds per cell
    timeout_s: float = 600.0  #: wall-time limit of one episode (s)

    def __post_init__(self) -> None:
        for what in ("policies", "scenarios", "conditions"):
            items = getattr(self, what)
            check_field(len(items) > 0, what, "must list at least one")
            names = [getattr(item, "name", item) for item in items]
            check_field(len(set(names)) == len(names), what, f"names must be unique, got {names}")
        check_field(self.episodes >= 1, "episodes", f"must be >= 1, got {self.episodes}")
        check_field(math.isfinite(self.timeout_s) and self.timeout_s > 0, "timeout_s", "must be > 0")

    def cells(self) -> list[dict[str, Any]]:
        """Every episode of the grid: ``{policy, scenario, condition, seed}`` names and seed."""
        return [
            {"policy": p.name, "scenario": s, "condition": c.name, "seed": self.seed_start + i}
            for p in self.policies
            for s in self.scenarios
            for c in self.conditions
            for i in range(self.episodes)
        ]

    def policy(self, name: str) -> PolicySpec:
        return next(p for p in self.policies if p.name == name)

    def condition(self, name: str) -> ConditionSpec:
        return next(c for c in self.conditions if c.name == name)


def load_sweep_config(source: str | Path | dict[str, Any] | SweepConfig) -> SweepConfig:
    """A :class:`SweepConfig` from a YAML file or mapping, strictly; every scenario and env config is checked.

    Raises:
        ConfigError: unknown key, bad value, an unknown scenario or a bad env config, named.
    """
    config = load_yaml_config(SweepConfig, source)
    for i, name in enumerate(config.scenarios):
        try:
            scenario_spec(name)
        except ConfigError as err:
            raise ConfigError(f"scenarios[{i}]: {err}") from None
    for i, condition in enumerate(config.conditions):
        try:
            condition.load()
        except ConfigError as err:
            raise ConfigError(f"conditions[{i}].env_config: {err}") from None
    return config


class _Runner:
    """An env and a policy for one grid cell, built once per worker process."""

    def __init__(self, policy: PolicySpec, scenario: str, condition: ConditionSpec) -> None:
        import gymnasium as gym

        import trolley_env  # noqa: F401  (registers the envs)

        self.spec, self.env_config = policy, condition.load()
        if policy.kind == "reference":
            from baselines.policy import ReferencePolicy, load_controller_config

            controller = load_controller_config(policy.controller).with_modules(
                clf=policy.clf, cbf=policy.cbf != "none", centralized=policy.centralized,
                robust=policy.cbf == "robust",
            )
            self.env = gym.make("TrolleyQueue-v0", scenario=scenario_spec(scenario), config=self.env_config)
            self.policy: Any = ReferencePolicy(controller, self.env_config)
        else:
            from agents.envs import make_env
            from agents.evaluate import load_policy, with_shield_cbf

            loaded = load_policy(policy.run)  # type: ignore[arg-type]
            if policy.cbf != "none":  # the shield's CBF as the grid says, whatever the run was trained with
                loaded = dataclasses.replace(loaded, config=with_shield_cbf(loaded.config, policy.cbf))
            self.env = make_env(loaded.config, [scenario], policy.shield and policy.cbf != "none", self.env_config)
            self.policy = loaded

    def episode(self, seed: int) -> dict[str, Any]:
        if self.spec.kind == "reference":
            from baselines.evaluate import run_episode

            log = run_episode(self.env, self.policy, seed)
        else:
            from agents.evaluate import run_episode as run_ppo_episode

            log = run_ppo_episode(self.env, self.policy, seed, self.env_config)
        row = episode_metrics(log, self.env_config)
        draws = getattr(self.env.unwrapped.backend, "draws", {})
        row.update({f"physics.{k}": v for k, v in draws.items()})
        return row


@functools.lru_cache(maxsize=None)
def _runner(policy: PolicySpec, scenario: str, condition: ConditionSpec) -> _Runner:
    """The worker's :class:`_Runner` of a grid cell, built on its first episode there and kept (unbounded).

    Unbounded on purpose: a worker comes back to cells it has run (a warm pool running a grid again, as
    ``benchmarks/bench_sweep.py`` does round after round; the grid's next cell starting before the last
    seeds of this one), and a cache smaller than the grid rebuilt an env and a policy whenever more cells
    than it holds took turns (the robustness grid has 10). The cost is one env and one policy per cell
    the worker has run: about 30 MB each (resident, measured 2026-12-18), 0.3 GB per worker for the
    robustness grid.
    """
    return _Runner(policy, scenario, condition)


def run_episode(policy: PolicySpec, scenario: str, condition: ConditionSpec, seed: int) -> dict[str, Any]:
    """One episode of the grid; its row without the cell keys (:data:`METRICS`, ``physics.*``, ``wall_s``).

    Raises whatever the episode raises (a planning error, a bad run folder): the sweep records it.
    """
    start = time.perf_counter()
    row = _runner(policy, scenario, condition).episode(seed)
    row["wall_s"] = time.perf_counter() - start
    return row


def episode_metrics(log: Any, env_config: EnvConfig, band_deg: float = 50.0) -> dict[str, Any]:
    """The row metrics of one :class:`~baselines.episode.EpisodeLog` (:data:`METRICS`).

    Every metric is the plant's (the true state, as the env judges breaks); ``*_measured`` are the same
    maxima from what the policy measured (equal to them without randomization).
    """
    err_cm = 100.0 * np.abs(log.l_error[1:]) if log.steps else np.zeros(1)
    phi_deg = np.degrees(np.max(np.abs(log.phi), axis=1))
    measured_cm = 100.0 * np.abs(log.measured_l_error[1:]) if log.steps else np.zeros(1)
    records = log.records

    def violated(name: str) -> int | None:
        return int(np.sum(~np.asarray(records[name], dtype=bool))) if name in records else None

    return {
        "termination": log.termination,
        "success": bool(log.success),
        "steps": int(log.steps),
        "time_s": float(log.times[-1]),
        "distance_error_cm_mean": float(np.mean(err_cm)),
        "distance_error_cm_max": float(np.max(err_cm)),
        "phi_max_deg": float(np.max(phi_deg)),
        "phi_above_50_share": float(np.mean(phi_deg[1:] > band_deg)) if log.steps else 0.0,
        "distance_error_cm_max_measured": float(np.max(measured_cm)),
        "phi_max_deg_measured": float(np.degrees(np.max(np.abs(log.measured_phi)))),
        "clf_violated_steps": violated("clf_satisfied"),
        "cbf_violated_steps": violated("cbf_satisfied"),
        "intervention_rate": float(np.mean(records["intervened"])) if "intervened" in records else None,
    }


def empty_row(cell: dict[str, Any]) -> dict[str, Any]:
    """A row of :data:`COLUMNS` with ``cell`` filled in and everything else empty."""
    return {**dict.fromkeys(COLUMNS), **cell}


__all__ = [
    "COLUMNS",
    "ConditionSpec",
    "PolicySpec",
    "SweepConfig",
    "empty_row",
    "episode_metrics",
    "load_sweep_config",
    "run_episode",
    "scenario_spec",
]
