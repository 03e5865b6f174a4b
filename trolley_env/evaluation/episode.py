"""One closed-loop episode as data: :class:`EpisodeLog`, collected by :func:`run_episode` from any policy.

:func:`run_episode` drives any :class:`~trolley_env.evaluation.policy.Policy` (the reference stack, a PPO
policy, a random one) through one episode and logs it: the plant's and the measured states, the commands,
what the policy recorded about itself, and what a :class:`~trolley_env.wrappers.SafetyShield` in the env
stack did. The metrics (:mod:`trolley_env.evaluation.metrics`), the figures
(:mod:`trolley_env.evaluation.plots`) and the sweeps all read episodes this way.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, Protocol

import gymnasium as gym
import numpy as np
from numpy.typing import NDArray

from trolley_env.backends.base import BackendError
from trolley_env.config import EnvConfig
from trolley_env.evaluation.policy import policy_name
from trolley_env.planning import Path
from trolley_env.safety import SafetyConfig
from trolley_env.scenarios import Scenario
from trolley_env.wrappers import SafetyShield

FloatArray = NDArray[np.float64]
#: ``act(obs, info) -> action``: the policy, given the observation and the last info.
Act = Callable[[Any, Mapping[str, Any]], Any]


@dataclass(frozen=True, eq=False)
class EpisodeLog:
    """One closed-loop episode. ``T`` control steps; measurements at ``T + 1`` times (reset included).

    Attributes:
        scenario: the scenario driven.
        seed: the reset seed.
        l_ref: reference distance (m).
        dt: control period (s).
        path: the reference path.
        times: ``(T + 1,)`` simulation time (s).
        states: ``(T + 1, 6)`` the plant's states (``info["true_state"]`` under randomization, else the
            state; on real robots the measured state is all there is).
        l_error: ``(T + 1,)`` the plant's ``L - L_ref`` (m).
        phi: ``(T + 1, 2)`` the plant's steering angles (rad).
        measured_states: ``(T + 1, 6)`` what the policy and the shield saw (``info["state"]``).
        measured_l_error: ``(T + 1,)`` measured ``L - L_ref`` (m).
        measured_phi: ``(T + 1, 2)`` measured steering angles (rad).
        commands: ``(T, 4)`` commands the env applied (m/s, rad/s).
        nominal: ``(T, 4)`` the policy's own commands before any safety filter (m/s, rad/s).
        rewards: ``(T,)`` rewards.
        records: per-step records of the policy and the shield, stacked: ``(T, ...)`` arrays.
        counts: the episode's event counts (the policy's, the shield's infeasibilities).
        termination: the env's termination reason, or ``time_limit`` when truncated.
        success: the goal was reached.
        planner_ms: wall time of planning the path at this reset (ms), None when a cached plan was reused.
        safety: the safety filter between the policy and the env (both stages off: none).
        policy: the nominal policy's name for figures (``"MPC"``, ``"PPO"``).
        env_config: the environment config used (geometry, limits, termination thresholds).
    """

    scenario: Scenario
    seed: int
    l_ref: float
    dt: float
    path: Path
    times: FloatArray
    states: FloatArray
    l_error: FloatArray
    phi: FloatArray
    measured_states: FloatArray
    measured_l_error: FloatArray
    measured_phi: FloatArray
    commands: FloatArray
    nominal: FloatArray
    rewards: FloatArray
    records: dict[str, NDArray[Any]]
    counts: dict[str, int]
    termination: str
    success: bool
    planner_ms: float | None
    safety: SafetyConfig
    policy: str
    env_config: EnvConfig

    @property
    def steps(self) -> int:
        """Number of control steps ``T``."""
        return len(self.commands)


class EpisodeRecorder(Protocol):
    """What :func:`run_episode` reports to a recorder (e.g. :class:`~trolley_env.evaluation.recording.BagRecorder`)."""

    def begin(self, env: gym.Env[Any, Any], info: Mapping[str, Any], seed: int, policy: Any = None) -> None:
        """After ``env.reset(seed=seed)`` (before the policy's reset), with the reset info and the policy (whose
        own records a recorder may read when the episode is cut short, before there is a log)."""

    def step(self, env: gym.Env[Any, Any], info: Mapping[str, Any]) -> None:
        """After every ``env.step``, with its info."""

    def end(self, log: EpisodeLog) -> None:
        """After the episode's last step, with its log."""


@dataclass
class Rollout:
    """What :func:`rollout` saw: the reset info, every step's info and reward."""

    reset_info: dict[str, Any]
    infos: list[dict[str, Any]]
    rewards: list[float]
    truncated: bool


def rollout(
    env: gym.Env[Any, Any],
    act: Act,
    seed: int,
    frames: list[NDArray[np.uint8]] | None = None,
    on_reset: Callable[[dict[str, Any]], None] | None = None,
    on_step: Callable[[dict[str, Any]], None] | None = None,
) -> Rollout:
    """Reset ``env`` with ``seed`` (then call ``on_reset(info)``) and step ``act(obs, info)`` until the end
    (calling ``on_step(info)`` after every step).

    With ``frames``, ``env.render()`` (an ``rgb_array`` env) is appended after reset and every step.
    """
    obs, info = env.reset(seed=seed)
    if on_reset is not None:
        on_reset(info)
    reset_info, infos, rewards = info, [], []
    if frames is not None:
        frames.append(_frame(env))
    terminated = truncated = False
    while not (terminated or truncated):
        obs, reward, terminated, truncated, info = env.step(act(obs, info))
        infos.append(info)
        rewards.append(float(reward))
        if on_step is not None:
            on_step(info)
        if frames is not None:
            frames.append(_frame(env))
    return Rollout(reset_info, infos, rewards, bool(truncated and not terminated))


def run_episode(
    env: gym.Env[Any, Any],
    policy: Any,
    seed: int,
    frames: list[NDArray[np.uint8]] | None = None,
    recorder: EpisodeRecorder | None = None,
) -> EpisodeLog:
    """Reset ``env`` with ``seed``, run ``policy`` until the episode ends, and log it.

    ``env`` is the stack the policy drives (:func:`~trolley_env.evaluation.policy.wrap_env`). With ``frames``,
    ``env.render()`` (an ``rgb_array`` env) is appended after reset and after every step (``T + 1`` frames).
    A ``recorder`` is told the reset info, every step's info and the log (:class:`EpisodeRecorder`).

    Raises:
        PlanningError: the scenario cannot be planned.
    """
    def on_reset(info: dict[str, Any]) -> None:
        if recorder is not None:  # first: the reset's time is now
            recorder.begin(env, info, seed, policy)
        policy.reset(info, env)

    on_step = None if recorder is None else (lambda info: recorder.step(env, info))
    run = rollout(env, policy.act, seed, frames, on_reset=on_reset, on_step=on_step)
    shield = find_shield(env)
    records, counts, nominal = _shield_records(run.infos) if shield is not None else ({}, Counter(), None)
    own = dict(getattr(policy, "episode_records", dict)())
    records.update(own)
    counts.update(getattr(policy, "episode_counts", dict)())  # a policy with its own filter inside a shield: summed
    if "u_nominal" in own:
        nominal = own["u_nominal"]
    elif nominal is None:  # no filter: the policy's command is what the env applied (clipped)
        nominal = [i["command"] for i in run.infos]
    config: EnvConfig = env.unwrapped.config  # type: ignore[attr-defined]
    safety = getattr(policy, "safety_config", None) or (shield.safety_config if shield is not None else None)
    if safety is None:
        safety = SafetyConfig(enable_clf=False, enable_cbf=False, v_max=config.limits.v_max, w_max=config.limits.w_max)
    l_ref = float(env.unwrapped.reference_distance)  # type: ignore[attr-defined]
    log = _episode_log(run, seed, config, l_ref, nominal, records, counts, safety, policy_name(policy))
    if recorder is not None:
        recorder.end(log)
    return log


def find_shield(env: gym.Env[Any, Any]) -> SafetyShield | None:
    """The :class:`~trolley_env.wrappers.SafetyShield` in ``env``'s wrapper stack, if any."""
    while env is not None:
        if isinstance(env, SafetyShield):
            return env
        env = getattr(env, "env", None)  # type: ignore[assignment]
    return None


def _shield_records(infos: list[dict[str, Any]]) -> tuple[dict[str, NDArray[Any]], Counter[str], list[Any]]:
    """The shield's per-step records, its infeasibility counts and the policy's commands before it."""
    shielded = [i["shield"] for i in infos]
    records = {
        "intervened": np.array([s["intervened"] for s in shielded]),
        "correction": np.array([s["correction"] for s in shielded]),
        "cbf_changed": np.array([s["cbf_changed"] for s in shielded]),
    }
    counts = Counter(event for s in shielded for event in s["events"])  # the names the reference policy counts
    return records, counts, [s["u_nominal"] for s in shielded]


def _episode_log(
    run: Rollout,
    seed: int,
    env_config: EnvConfig,
    l_ref: float,
    nominal: Any,
    records: dict[str, NDArray[Any]],
    counts: Mapping[str, int],
    safety: SafetyConfig,
    policy: str,
) -> EpisodeLog:
    """The :class:`EpisodeLog` of a :class:`Rollout`."""
    every = [run.reset_info, *run.infos]
    last = every[-1]
    termination = last.get("termination", "time_limit" if run.truncated else "none")
    return EpisodeLog(
        scenario=run.reset_info["scenario"],
        seed=seed,
        l_ref=l_ref,
        dt=env_config.dt,
        path=run.reset_info["path"],
        times=np.array([i["time"] for i in every]),
        states=np.array([i.get("true_state", i["state"]) for i in every]),
        l_error=np.array([i["L_error"] for i in every]),
        phi=np.array([i["phi"] for i in every]),
        measured_states=np.array([i["state"] for i in every]),
        measured_l_error=np.array([i["L_error_measured"] for i in every]),
        measured_phi=np.array([i["phi_measured"] for i in every]),
        commands=np.array([i["command"] for i in run.infos]).reshape(-1, 4),
        nominal=np.asarray(nominal, dtype=float).reshape(-1, 4),
        rewards=np.array(run.rewards),
        records=records,
        counts=dict(counts),
        termination=str(termination),
        success=bool(last["is_success"]),
        planner_ms=run.reset_info.get("planner_ms"),
        safety=safety,
        policy=policy,
        env_config=env_config,
    )


def _frame(env: gym.Env[Any, Any]) -> NDArray[np.uint8]:
    """``env.render()`` of an ``rgb_array`` env."""
    frame = env.render()
    if frame is None:
        raise BackendError(f"render() returned no frame (render_mode={env.render_mode!r}, expected 'rgb_array')")
    return np.asarray(frame, dtype=np.uint8)
