"""The paper's controller stack as one Gymnasium policy: planner path -> MPC -> DT-CLF -> CBF.

Use it in a plain Gymnasium loop::

    env = gym.make("TrolleyQueue-v0", scenario="u_turn")
    policy = ReferencePolicy.for_env(env)                # configs/controller.yaml by default
    obs, info = env.reset(seed=0)
    policy.reset(info, env)                              # the path, the scenario and L_ref
    while True:
        obs, reward, terminated, truncated, info = env.step(policy.act(obs, info))
        if terminated or truncated:
            break
    records = policy.records                             # one StepRecord per act() call

Each control step :meth:`ReferencePolicy.act` reads the measured state ``info["state"]``, asks the eq. 7
MPC (:class:`baselines.mpc.MpcTracker`) for ``u_mpc``, and filters it through the DT-CLF and the CBF
(:func:`trolley_env.safety.certify`, centralized or decentralized, each stage switchable) into ``u_safe``,
which it returns scaled to the env's normalised action ``[-1, 1]^4``. The policy only computes and records:
the evaluation layer (:mod:`trolley_env.evaluation`, which drives it as any other
:class:`~trolley_env.evaluation.policy.Policy`) turns the records into metrics and figures. :func:`load`
is its entry point for sweep files (``entry_point: "baselines.policy:load"``).

Faults never crash an episode (DESIGN.md 6): an MPC solve that fails falls back inside the tracker (an IPOPT
retry, then the previous plan shifted, or a stop), a non-finite state or a filter error gives a stop command,
and every such event is counted in :attr:`ReferencePolicy.counts` and flagged in its step record.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections import Counter
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path as FilePath
from typing import Any

import gymnasium as gym
import numpy as np
from numpy.typing import NDArray

from baselines.config import ControllerConfig, load_controller_config
from baselines.mpc import MpcResult, MpcTracker
from trolley_env import model
from trolley_env.config import ConfigError, EnvConfig, check_field
from trolley_env.planning import Path, plan_with_stats
from trolley_env.actions import Command
from trolley_env.safety import CommandPipeline, SafetyConfig, SafetyReport, certify

FloatArray = NDArray[np.float64]

#: ``ControllerConfig`` and ``load_controller_config`` live in :mod:`baselines.config`, importable here too.
__all__ = ["CBF_CHOICES", "ControllerConfig", "ReferencePolicy", "StepRecord", "load", "load_controller_config"]


@dataclass(frozen=True, eq=False)
class StepRecord:
    """What one :meth:`ReferencePolicy.act` call did. Commands are ``[v0, w0, v1, w1]`` (m/s, rad/s), ``(4,)``.

    Residuals are those of the final command ``u_safe`` (a constraint holds when its residual is <= 0), also
    for a stage that is switched off. Times are wall times (ms); a stage that is off has time ``nan``.
    """

    state: FloatArray  #: (6,) the measured state the step acted on
    u_mpc: FloatArray  #: the MPC's first command (after its own fallback, if any)
    u_clf: FloatArray  #: after the DT-CLF stage
    u_safe: FloatArray  #: after the CBF stage: the command sent
    target: FloatArray  #: (3,) the MPC's look-ahead pose g_m (m, m, rad)
    clf_residual: float  #: V(e_{k+1}) - (1 - c) V(e_k) for u_safe (m^4)
    cbf_residuals: tuple[float, float]  #: A_i u_safe - gamma h_i (rad^2/s)
    clf_active: bool  #: the DT-CLF changed the command
    cbf_active: tuple[bool, bool]  #: CBF row i (or a robot's share of it) binds
    clf_feasible: bool  #: False: the DT-CLF took its least-violating command
    cbf_feasible: bool  #: False: the CBF took its least-violating command
    clf_satisfied: bool  #: the DT-CLF condition holds for u_safe (up to the filter's tolerance)
    cbf_satisfied: bool  #: both CBF conditions hold for u_safe (up to the filter's tolerance)
    mpc_fallback: str  #: "" when an NLP solver succeeded, else "shifted" / "stop" / "error"
    mpc_solver: str  #: the NLP solver whose solution is used ("sqpmethod", "ipopt") or ""
    fallback: str  #: "" normally; "state" (non-finite state) or "filter" (filter error): a stop was sent
    mpc_ms: float  #: MPC solve (ms)
    clf_ms: float  #: DT-CLF stage (ms)
    cbf_ms: float  #: CBF stage (ms)
    step_ms: float  #: the whole act() call (ms)


def _stop_result(state: FloatArray, horizon: int, status: str) -> MpcResult:
    """A stand-in MPC result that commands a stop (used when the tracker itself raised)."""
    return MpcResult(
        u0=np.zeros(4),
        controls=np.zeros((horizon, 4)),
        states=np.tile(state, (horizon + 1, 1)),
        target=model.system_pose(state),
        nearest_index=0,
        solve_time_ms=0.0,
        success=False,
        status=status,
        solver="",
        fallback="error",
        iterations=0,
    )


#: ``cbf`` choices of :func:`load`: the paper's CBF, the robust variant, or no CBF stage.
CBF_CHOICES = ("paper", "robust", "none")


def load(
    env_config: EnvConfig | None = None,
    cbf: str = "paper",
    clf: bool = True,
    centralized: bool = False,
    controller: str | None = None,
) -> ReferencePolicy:
    """The reference stack as a sweep's policy (``entry_point: "baselines.policy:load"``).

    Args:
        env_config: the world's env config (the sweep's condition).
        cbf: ``paper``, ``robust`` (the robust CBF of :mod:`trolley_env.safety`) or ``none`` (no CBF stage).
        clf: run the DT-CLF stage.
        centralized: the centralized CBF-QP (eq. 27) instead of the paper's decentralized split.
        controller: a controller YAML (None: ``configs/controller.yaml``).

    Raises:
        ConfigError: an unknown ``cbf``, a ``clf`` or ``centralized`` that is not true or false (a sweep
            file's ``clf: none`` would otherwise read as true), or a bad controller file, named.
    """
    if cbf not in CBF_CHOICES:
        raise ConfigError(f"cbf: must be one of {', '.join(CBF_CHOICES)}, got {cbf!r}")
    for name, value in (("clf", clf), ("centralized", centralized)):
        check_field(isinstance(value, bool), name, f"must be true or false, got {value!r}")
    config = load_controller_config(controller).with_modules(
        clf=clf, cbf=cbf != "none", centralized=centralized, robust=cbf == "robust"
    )
    return ReferencePolicy(config, env_config)


class ReferencePolicy:
    """Planner path -> MPC -> DT-CLF -> CBF, one command per control step (module docstring).

    Args:
        config: the stack's settings; a :class:`ControllerConfig`, a YAML path, a mapping, or None for
            ``configs/controller.yaml``. It is fitted to ``env_config`` (:meth:`ControllerConfig.for_env`).
        env_config: the environment's config (control period, command limits, planner); defaults to
            ``EnvConfig()``. :meth:`for_env` takes it from an env.

    Attributes:
        name: ``"MPC"``, the policy's label in figures.
        config: the fitted :class:`ControllerConfig` in use.
        tracker: the :class:`~baselines.mpc.MpcTracker` (built once; ~50 ms).
        records: the current episode's :class:`StepRecord` s, one per :meth:`act`.
        counts: event counters of the episode (``mpc_fallback``, ``mpc_solver_rescue``, ``clf_infeasible``,
            ``cbf_infeasible``, ``cbf_split_fallback``, ``stop_fallback``), reset by :meth:`reset`.
        path, l_ref: the reference path and distance (m) of the current episode.
        planner_ms: wall time (ms) of this policy's own planning call at :meth:`reset` (``plan=True``), else None.
    """

    name = "MPC"

    def __init__(
        self,
        config: ControllerConfig | str | FilePath | Mapping[str, Any] | None = None,
        env_config: EnvConfig | None = None,
    ) -> None:
        self.env_config = env_config or EnvConfig()
        self.config = load_controller_config(config).for_env(self.env_config)
        self._scale = np.array(self.env_config.limits.command_scale)
        self.tracker = MpcTracker(self.config.mpc, model.reference_distance(5))
        self.records: list[StepRecord] = []
        self.counts: Counter[str] = Counter()
        self.path: Path | None = None
        self.l_ref = self.tracker.l_ref
        self.planner_ms: float | None = None
        self._hint: int | None = None
        self._exact = False  # act returns Command(u_safe, certified=True), set at reset

    @classmethod
    def for_env(
        cls, env: gym.Env[Any, Any], config: ControllerConfig | str | FilePath | Mapping[str, Any] | None = None
    ) -> ReferencePolicy:
        """A policy fitted to ``env``'s config (``env.unwrapped.config``)."""
        return cls(config, getattr(env.unwrapped, "config", None))

    def reset(self, info: Mapping[str, Any], env: gym.Env[Any, Any] | None = None, *, plan: bool = False) -> None:
        """Start an episode from the reset ``info`` (its ``path``, ``scenario``) and, if given, ``env``.

        ``L_ref`` is ``env.unwrapped.reference_distance`` when ``env`` is given, else it follows from
        ``info["scenario"].trolleys``. With ``plan=True`` (or when ``info`` has no path) the policy plans the
        path itself with :func:`trolley_env.planning.plan_with_stats` and times it (:attr:`planner_ms`); the
        env's own path (the same one: planning is deterministic) is still the one tracked when present.

        Raises:
            ValueError: neither ``info`` nor ``env`` says what the scenario or the path is.
            ConfigError: ``env`` has another control period or other command limits than the env config the
                policy was fitted to (its certified commands would be applied clipped, at another rate).
            trolley_env.planning.PlanningError: ``plan=True`` and the scenario cannot be planned.
        """
        self._check_env(env)
        scenario = info.get("scenario")
        l_ref = getattr(env.unwrapped, "reference_distance", None) if env is not None else None
        if l_ref is None:
            if scenario is None:
                raise ValueError("reset info has no 'scenario' and no env was given: L_ref is unknown")
            l_ref = model.reference_distance(scenario.trolleys)
        path = info.get("path")
        self.planner_ms = None
        if plan or path is None:
            if scenario is None:
                raise ValueError("reset info has neither a 'path' nor a 'scenario' to plan one from")
            own, stats = plan_with_stats(scenario, self.env_config)
            self.planner_ms = stats.seconds * 1e3
            path = own if path is None else path
        self.path = path if isinstance(path, Path) else Path.from_poses(np.asarray(path, dtype=float))
        self.l_ref = float(l_ref)
        self.tracker.l_ref = self.l_ref
        self.tracker.reset()
        self.records = []
        self.counts = Counter()
        self._hint = None
        self._pipeline = CommandPipeline(self.config.safety)  # the commands sent: the robust filter's prediction
        # on robots that move only on certified commands, the certified command itself (the simulation's
        # results were made with the normalised action, float32)
        self._exact = bool(getattr(env.unwrapped, "requires_certified", False)) if env is not None else False
        if self._exact and not self.config.safety.enable_cbf:
            raise ConfigError(
                "ReferencePolicy: this env moves its robots only on certified commands (the link's require_certified), "
                "and the stack without its CBF stage (--no-cbf, safety.enable_cbf: false) certifies none; switch the "
                "CBF on, or use a link with require_certified: false (wheels off the ground)"
            )

    def _check_env(self, env: gym.Env[Any, Any] | None) -> None:
        """Refuse an env whose control period or limits are not the ones this policy was fitted to."""
        theirs = getattr(env.unwrapped, "config", None) if env is not None else None
        ours = self.env_config
        if isinstance(theirs, EnvConfig) and (theirs.dt, theirs.limits) != (ours.dt, ours.limits):
            raise ConfigError(
                f"ReferencePolicy: fitted to dt {ours.dt} s, v_max {ours.limits.v_max} m/s, w_max "
                f"{ours.limits.w_max} rad/s; this env has dt {theirs.dt} s, v_max {theirs.limits.v_max} m/s, "
                f"w_max {theirs.limits.w_max} rad/s: make it with ReferencePolicy.for_env(env)"
            )

    def act(self, obs: Any, info: Mapping[str, Any]) -> NDArray[np.float32] | Command:
        """The normalised action ``(4,)`` float32 in ``[-1, 1]`` for the measured ``info["state"]``; on an env
        that moves its robots only on certified commands (``env.unwrapped.requires_certified``, the real
        robots'), the certified command itself, ``Command(u_safe, certified=True)``.

        ``obs`` is not used (the stack works on the state). Never raises on solver failures or a bad state;
        see the class docstring for the fallbacks.

        Raises:
            RuntimeError: :meth:`reset` was not called.
            KeyError: ``info`` has no ``"state"``.
        """
        start = time.perf_counter()
        if self.path is None:
            raise RuntimeError("call reset(info) before act()")
        state = np.asarray(info["state"], dtype=float)
        if state.shape != (6,) or not np.all(np.isfinite(state)):
            return self._stop(start, np.full(6, np.nan), "state")
        result = self._solve_mpc(state)
        try:
            u_safe, report = certify(state, result.u0, self.l_ref, self.config.safety, self._pipeline.commands)
        except ValueError:
            return self._stop(start, state, "filter", result)
        self._pipeline.push(u_safe)
        self._count(result, report)
        self._record(start, state, result, report)
        return self._action(u_safe)

    def _solve_mpc(self, state: FloatArray) -> MpcResult:
        """The tracker's solve; any exception becomes a counted stop (the tracker itself never raises)."""
        try:
            result = self.tracker.solve(state, self.path, self._hint)
        except (ValueError, RuntimeError) as err:
            return _stop_result(state, self.config.mpc.horizon, f"error: {err}")
        self._hint = result.nearest_index
        return result

    def _count(self, result: MpcResult, report: SafetyReport) -> None:
        if result.fallback:
            self.counts["mpc_fallback"] += 1
        elif result.solver != self.config.mpc.solver:
            self.counts["mpc_solver_rescue"] += 1
        self.counts.update(report.events)  # a disabled stage is feasible: it counts nothing

    def _stop(
        self, start: float, state: FloatArray, reason: str, result: MpcResult | None = None
    ) -> NDArray[np.float32] | Command:
        """Record and return a stop command (a fault other than a solver failure)."""
        self.counts["stop_fallback"] += 1
        zeros = np.zeros(4)
        self._pipeline.push(zeros)
        nan = math.nan
        self.records.append(
            StepRecord(
                state=state,
                u_mpc=zeros if result is None else result.u0,
                u_clf=zeros,
                u_safe=zeros,
                target=np.full(3, nan) if result is None else result.target,
                clf_residual=nan,
                cbf_residuals=(nan, nan),
                clf_active=False,
                cbf_active=(False, False),
                clf_feasible=False,
                cbf_feasible=False,
                clf_satisfied=False,
                cbf_satisfied=False,
                mpc_fallback="" if result is None else result.fallback,
                mpc_solver="" if result is None else result.solver,
                fallback=reason,
                mpc_ms=nan if result is None else result.solve_time_ms,
                clf_ms=nan,
                cbf_ms=nan,
                step_ms=(time.perf_counter() - start) * 1e3,
            )
        )
        return self._action(zeros)

    def _record(self, start: float, state: FloatArray, result: MpcResult, report: SafetyReport) -> None:
        cfg = self.config.safety
        self.records.append(
            StepRecord(
                state=state,
                u_mpc=result.u0,
                u_clf=report.u_clf,
                u_safe=report.u_safe,
                target=result.target,
                clf_residual=report.clf_residual,
                cbf_residuals=report.cbf_residuals,
                clf_active=report.clf_active,
                cbf_active=report.cbf_active,
                clf_feasible=report.clf_feasible,
                cbf_feasible=report.cbf_feasible,
                clf_satisfied=report.clf_satisfied,
                cbf_satisfied=report.cbf_satisfied,
                mpc_fallback=result.fallback,
                mpc_solver=result.solver,
                fallback="",
                mpc_ms=result.solve_time_ms,
                clf_ms=report.clf_time_ms if cfg.enable_clf else math.nan,
                cbf_ms=report.cbf_time_ms if cfg.enable_cbf else math.nan,
                step_ms=(time.perf_counter() - start) * 1e3,
            )
        )

    def _action(self, command: FloatArray) -> NDArray[np.float32] | Command:
        """What :meth:`act` returns for ``command`` (m/s, rad/s): certified and exact, or normalised float32."""
        if self._exact:
            return Command(command, certified=self.config.safety.enable_cbf)
        return np.clip(command / self._scale, -1.0, 1.0).astype(np.float32)

    @property
    def safety_config(self) -> SafetyConfig:
        """The filter inside the stack (the evaluation layer's ``safety_config``)."""
        return self.config.safety

    def episode_records(self) -> dict[str, NDArray[Any]]:
        """:meth:`record_arrays`, with the MPC's commands as ``u_nominal`` (the command before the filter)."""
        arrays = self.record_arrays()
        arrays["u_nominal"] = arrays["u_mpc"] if self.records else np.empty((0, 4))
        return arrays

    def episode_counts(self) -> dict[str, int]:
        """The episode's event counts (:attr:`counts`)."""
        return dict(self.counts)

    def record_arrays(self) -> dict[str, NDArray[Any]]:
        """The episode's records stacked per field: ``(T, ...)`` arrays, e.g. ``u_safe`` ``(T, 4)``."""
        names = [f.name for f in dataclasses.fields(StepRecord)]
        if not self.records:
            return {name: np.empty((0,)) for name in names}
        return {name: np.array([getattr(r, name) for r in self.records]) for name in names}
