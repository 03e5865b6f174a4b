"""The grid of an evaluation sweep: its config (strict YAML) and one episode of one grid cell.

A sweep file (``configs/sweeps/*.yaml``, loaded by :func:`load_sweep_config`)::

    name: smoke
    policies:                        # what drives: an entry point "module:attr" and its keyword arguments
      - {name: paper, entry_point: "baselines.policy:load"}                  # the reference stack
      - {name: robust, entry_point: "baselines.policy:load", kwargs: {cbf: robust}}
      - {name: ppo, entry_point: "agents.policy:load", kwargs: {run: agents/pretrained/ppo_shielded}}
    scenarios: [straight, u_turn_mirror, configs/scenarios/u_turn.yaml, "random:5", random]
    conditions:                      # what world: an env config each (null: the defaults)
      - {name: nominal}
      - {name: randomized, env_config: configs/randomized.yaml}
    seed_start: 0                    # episode seeds seed_start .. seed_start + episodes - 1, per cell
    episodes: 2
    timeout_s: 600                   # one episode's wall-time limit (s); then it is retried once

A policy's entry point is a callable that returns a :class:`~trolley_env.evaluation.policy.Policy`
(:mod:`trolley_env.evaluation.policy`); its ``kwargs`` are checked against its signature when the file
loads. ``random`` draws a new hall (3-8 trolleys) per seed, ``random:N`` one with N trolleys.
:func:`episode_row` runs one ``(policy, scenario, condition, seed)`` and returns its row (:data:`METRICS`,
the physics draws); it builds the env and the policy once per worker process and cell, and keeps them as
long as the worker lives, every cell it has run (one env and one policy each; the robustness grid has 10
cells). The entry point's module is imported there, in the worker, and once in the sweep's own process when
the file loads (:func:`load_sweep_config` checks the keyword arguments against its signature;
:func:`check_policies` builds each policy once), so a PPO entry point imports torch there too.
"""

from __future__ import annotations

import functools
import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from trolley_env.config import RANDOMIZATION_BOUNDS, ConfigError, EnvConfig, check_field, load_config, load_yaml_config
from trolley_env.evaluation.episode import run_episode
from trolley_env.evaluation.metrics import METRICS, episode_metrics
from trolley_env.evaluation.policy import build_policy, check_kwargs
from trolley_env.evaluation.runner import make_eval_env
from trolley_env.scenarios import scenario_spec
from trolley_env.strict import read_yaml

#: Columns of a row, in order: the grid cell, the outcome, the metrics, the physics draws.
CELL = ("policy", "scenario", "condition", "seed")
STATUS = ("status", "error", "attempts", "wall_s")
PHYSICS = tuple(f"physics.{name}" for name in RANDOMIZATION_BOUNDS)
COLUMNS = CELL + STATUS + METRICS + PHYSICS


@dataclass(frozen=True)
class PolicySpec:
    """One policy of the grid: what builds it (an entry point and its keyword arguments)."""

    name: str  #: its name in rows and plots
    entry_point: str = ""  #: "module:attr", a callable returning the policy (e.g. "baselines.policy:load")
    kwargs: dict[str, Any] = field(default_factory=dict)  #: the entry point's keyword arguments

    def __post_init__(self) -> None:
        check_field(bool(self.name), "name", "must not be empty")
        check_field(bool(self.entry_point), "entry_point", "must name a 'module:attr' that builds the policy")

    def __hash__(self) -> int:  # a value hash (kwargs is a dict): workers cache their cells by it
        return hash((self.name, self.entry_point, json.dumps(self.kwargs, sort_keys=True, default=str)))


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
        check_field(self.seed_start >= 0, "seed_start", f"must be >= 0 (reset seeds), got {self.seed_start}")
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
        """The policy named ``name``."""
        return next(p for p in self.policies if p.name == name)

    def condition(self, name: str) -> ConditionSpec:
        """The condition named ``name``."""
        return next(c for c in self.conditions if c.name == name)


def load_sweep_config(source: str | Path | dict[str, Any] | SweepConfig) -> SweepConfig:
    """A :class:`SweepConfig` from a YAML file or mapping, strictly; every scenario and env config is checked.

    Raises:
        ConfigError: unknown key, bad value, an unknown scenario or a bad env config, named.
    """
    try:
        config = load_yaml_config(SweepConfig, source)
    except ConfigError:
        _refuse_the_old_policy_format(source)  # if that is why it failed, say how to write it now
        raise
    for i, policy in enumerate(config.policies):
        try:
            check_kwargs(policy.entry_point, policy.kwargs)
        except ConfigError as err:
            raise ConfigError(f"policies[{i}] ({policy.name}): {err}") from None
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


#: The entry points that replaced the policy ``kind`` of the sweep files before 2026-12-19.
_OLD_KINDS = {"reference": "baselines.policy:load", "ppo": "agents.policy:load"}


def _refuse_the_old_policy_format(source: Any) -> None:
    """A :class:`ConfigError` that rewrites a policy of the old format (``kind: reference|ppo`` and its
    arguments beside it) into the entry point and ``kwargs`` that replaced it, for the user to paste; nothing
    for a source without one. Called only once strict loading has refused ``source``."""
    if isinstance(source, (str, Path)) and Path(source).is_file():
        source = read_yaml(source)
    policies = source.get("policies") if isinstance(source, dict) else None
    for i, spec in enumerate(policies if isinstance(policies, list) else []):
        if isinstance(spec, dict) and spec.get("kind") in _OLD_KINDS:
            kwargs = {k: v for k, v in spec.items() if k not in ("name", "kind")}
            new = {"name": spec.get("name"), "entry_point": _OLD_KINDS[spec["kind"]], "kwargs": kwargs}
            raise ConfigError(
                f"policies[{i}] ({spec.get('name')}): 'kind: {spec['kind']}' is the sweep format before 2026-12-19; "
                f"a policy is now named by its entry point: {json.dumps(new)}"
            )


def check_policies(config: SweepConfig) -> None:
    """Build every policy of the grid once (with the first condition's env config), so a bad argument value
    fails before any episode runs, named; the entry points' own checks decide what is bad.

    Raises:
        ConfigError: an entry point rejected its arguments (or could not load what they name).
    """
    env_config = config.conditions[0].load()
    for policy in config.policies:
        try:
            build_policy(policy.entry_point, policy.kwargs, env_config)
        except (ConfigError, OSError, TypeError, ValueError) as err:
            raise ConfigError(f"policy {policy.name!r}: {err}") from None


class _Runner:
    """An env and a policy for one grid cell, built once per worker process."""

    def __init__(self, policy: PolicySpec, scenario: str, condition: ConditionSpec) -> None:
        self.env_config = condition.load()
        self.policy = build_policy(policy.entry_point, policy.kwargs, self.env_config)
        self.env = make_eval_env(self.policy, [scenario], self.env_config)

    def episode(self, seed: int) -> dict[str, Any]:
        row = episode_metrics(run_episode(self.env, self.policy, seed))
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


def episode_row(policy: PolicySpec, scenario: str, condition: ConditionSpec, seed: int) -> dict[str, Any]:
    """One episode of the grid; its row without the cell keys (:data:`METRICS`, ``physics.*``, ``wall_s``).

    Raises whatever the episode raises (a planning error, a bad run folder): the sweep records it.
    """
    start = time.perf_counter()
    row = _runner(policy, scenario, condition).episode(seed)
    row["wall_s"] = time.perf_counter() - start
    return row


def empty_row(cell: dict[str, Any]) -> dict[str, Any]:
    """A row of :data:`COLUMNS` with ``cell`` filled in and everything else empty."""
    return {**dict.fromkeys(COLUMNS), **cell}


__all__ = [
    "COLUMNS",
    "ConditionSpec",
    "PolicySpec",
    "SweepConfig",
    "check_policies",
    "empty_row",
    "load_sweep_config",
    "episode_row",
    "scenario_spec",
]
