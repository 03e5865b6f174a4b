"""The metrics of evaluated episodes, one definition for every policy, CLI and sweep.

* :data:`BREAKS`: the terminations that are a formation break;
* :func:`episode_metrics`: one episode's row (:data:`METRICS`): what a sweep writes per episode and what
  every CLI lists per episode;
* :func:`termination_rates` and :func:`pooled_share`: the rates over episodes, as :func:`summarize` and the
  training's evaluation callback (``agents.callbacks``, from each episode's end info alone) compute them;
* :func:`summarize`: several episodes pooled, the JSON object of ``baselines.evaluate`` and
  ``agents.evaluate`` (DESIGN.md 5): rates, terminations, the pooled distance error, the largest steering
  angles, time to goal, return, the shield's intervention rate, and what the policy recorded about itself
  (stage timings ``*_ms``, filter residuals, fallback counts) when it did.

Every metric is the plant's (the true state, on which the env judges breaks); ``*_measured`` are the same
maxima from what the policy measured (equal to them without randomization; on the real robots the measured
state is all there is).
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from trolley_env.evaluation.episode import EpisodeLog
from trolley_env.safety.report import INFEASIBILITY_EVENTS

#: Terminations that count as a formation break.
BREAKS = ("distance_break", "angle_break")
#: The steering band (deg) whose share of steps :func:`episode_metrics` reports: the paper's CBF bound
#: ``phi_max``, fixed (a column name of the sweeps' CSV), whatever a run's shield or ``cost`` config sets.
BAND_DEG = 50.0
#: Keys of :func:`episode_metrics`, in the order of a sweep's CSV columns.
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
#: Event counts that the summary reports under ``fallbacks`` (0 when it never had one): the reference policy's
#: solver fallbacks and stops, and the safety filter's infeasibilities (the policy's own filter, or the shield's)
FALLBACKS = ("mpc_fallback", "mpc_solver_rescue", *INFEASIBILITY_EVENTS, "stop_fallback")


def episode_metrics(log: EpisodeLog) -> dict[str, Any]:
    """One episode's metrics (:data:`METRICS`): outcome, distance error (cm), max ``|phi|`` (deg), shares.

    Distance errors are over the measurements after each step (the reset's is left out); ``phi_max_deg``
    is the largest ``|phi_i|`` of either robot, the reset included; ``*_violated_steps`` count the steps
    whose command broke the DT-CLF / CBF condition on the model (None when the policy does not record it);
    ``intervention_rate`` is the share of steps a shield changed the command (None without a shield).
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
        "phi_above_50_share": float(np.mean(phi_deg[1:] > BAND_DEG)) if log.steps else 0.0,
        "distance_error_cm_max_measured": float(np.max(measured_cm)),
        "phi_max_deg_measured": float(np.degrees(np.max(np.abs(log.measured_phi)))),
        "clf_violated_steps": violated("clf_satisfied"),
        "cbf_violated_steps": violated("cbf_satisfied"),
        "intervention_rate": float(np.mean(records["intervened"])) if "intervened" in records else None,
    }


def distance_phi_stats(logs: Sequence[EpisodeLog]) -> tuple[dict[str, float], list[float]]:
    """Pooled ``|L - L_ref|`` statistics (cm: mean, std, max) and the largest ``|phi_i|`` per robot (deg).

    As in :func:`episode_metrics`: the distance errors over the states after every control step (the reset's
    is left out), the steering angles with the reset's included.
    """
    err_cm = 100.0 * np.abs(np.concatenate([log.l_error[1:] for log in logs]))
    phi_deg = np.degrees(np.abs(np.concatenate([log.phi for log in logs]).reshape(-1, 2)))
    distance = {
        "mean": float(np.mean(err_cm)) if err_cm.size else 0.0,
        "std": float(np.std(err_cm)) if err_cm.size else 0.0,
        "max": float(np.max(err_cm)) if err_cm.size else 0.0,
    }
    return distance, (np.max(phi_deg, axis=0).tolist() if phi_deg.size else [0.0, 0.0])


def termination_rates(reasons: Sequence[str]) -> dict[str, float]:
    """``success_rate``, ``break_rate`` (:data:`BREAKS`), ``collision_rate`` and ``timeout_rate`` of episodes
    that ended for ``reasons`` (terminations, ``time_limit`` for a truncation).

    Raises:
        ValueError: no episodes.
    """
    if not reasons:
        raise ValueError("no episodes to rate")
    n = len(reasons)
    return {
        "success_rate": reasons.count("goal_reached") / n,
        "break_rate": sum(r in BREAKS for r in reasons) / n,
        "collision_rate": reasons.count("collision") / n,
        "timeout_rate": reasons.count("time_limit") / n,
    }


def pooled_share(shares: Sequence[float], steps: Sequence[int]) -> float:
    """The share of all steps of several episodes, from each episode's own share and step count: the pooled
    rate :func:`summarize` reports (``shield_intervention_rate``), not the mean of the episodes' rates.
    Episodes whose share is None or NaN (no shield) are left out; NaN when none is left."""
    pairs = [(share, n) for share, n in zip(shares, steps, strict=True) if share is not None and np.isfinite(share)]
    total = sum(n for _, n in pairs)
    return float(sum(share * n for share, n in pairs) / total) if total else float("nan")


def summarize(logs: Sequence[EpisodeLog]) -> dict[str, Any]:
    """The JSON object of one episode or several pooled (module docstring; DESIGN.md 5's keys).

    Raises:
        ValueError: no episodes.
    """
    if not logs:
        raise ValueError("no episodes to summarize")
    first, n = logs[0], len(logs)
    reasons = [log.termination for log in logs]
    failures = [r for r, log in zip(reasons, logs) if not log.success]
    distance, phi_max = distance_phi_stats(logs)
    goal_times = [float(log.times[-1]) for log in logs if log.success]
    interventions = _pooled(logs, "intervened")
    names = sorted({log.scenario.name for log in logs})
    safety = first.safety
    out: dict[str, Any] = {
        "episodes": n,
        "success": not failures,
        "termination": failures[0] if failures else "goal_reached",
        **{k: v for k, v in termination_rates(reasons).items() if k != "timeout_rate"},
        "terminations": dict(Counter(reasons)),
        "steps": int(sum(log.steps for log in logs)),
        "sim_time_s": round(float(sum(log.times[-1] for log in logs)), 6),
        "distance_error_cm": distance,
        "phi_max_deg": phi_max,
        "within_safe_band": bool(max(phi_max) <= safety.phi_max_deg),
        "time_to_goal_s": {
            "mean": float(np.mean(goal_times)) if goal_times else None,
            "max": float(np.max(goal_times)) if goal_times else None,
        },
        "mean_return": float(np.mean([np.sum(log.rewards) for log in logs])),
        "shield": interventions is not None,
        "shield_intervention_rate": _share(interventions),
        "shield_cbf_rate": _share(_pooled(logs, "cbf_changed")),  # steps on which the CBF stage changed it
        **_policy_records(logs),
        "scenario": names[0] if len(names) == 1 else names,
        "trolleys": first.scenario.trolleys,
        "l_ref_m": first.l_ref,
        "modules": {  # the CBF's mode and variant: null with the CBF off
            "clf": safety.enable_clf,
            "cbf": safety.enable_cbf,
            "cbf_mode": safety.mode if safety.enable_cbf else None,
            "cbf_variant": safety.cbf if safety.enable_cbf else None,
        },
        "seed": first.seed,
    }
    if n > 1:
        out["per_episode"] = [episode_row(log) for log in logs]
    return out


def episode_row(log: EpisodeLog) -> dict[str, Any]:
    """One episode as the CLIs list it: its seed, scenario and queue, :func:`episode_metrics`, its return."""
    return {
        "seed": log.seed,
        "scenario": log.scenario.name,
        "trolleys": log.scenario.trolleys,
        **episode_metrics(log),
        "return": float(np.sum(log.rewards)),
    }


def _pooled(logs: Sequence[EpisodeLog], name: str) -> NDArray[Any] | None:
    """Record ``name`` of every episode stacked ``(sum T, ...)``, None when no episode has it."""
    if not any(name in log.records for log in logs):
        return None
    return np.concatenate([np.asarray(log.records[name], dtype=float).reshape(log.steps, -1) for log in logs
                           if name in log.records])


def _share(flags: NDArray[Any] | None) -> float | None:
    """The share of true per-step flags; None when no episode records them."""
    return None if flags is None or not flags.size else float(np.mean(flags))


def _stats(values: NDArray[Any] | None) -> dict[str, float] | None:
    """Median, 99th percentile and max of the finite ``values``; None when there are none."""
    if values is None:
        return None
    arr = values[np.isfinite(values)]
    if arr.size == 0:
        return None
    return {"median": float(np.median(arr)), "p99": float(np.percentile(arr, 99)), "max": float(np.max(arr))}


def _policy_records(logs: Sequence[EpisodeLog]) -> dict[str, Any]:
    """What the policy recorded about itself, pooled: ``timing_ms``, ``filter_residuals``, ``fallbacks``."""
    out: dict[str, Any] = {}
    stages = sorted({k[: -len("_ms")] for log in logs for k in log.records if k.endswith("_ms")})
    planner = [log.planner_ms for log in logs if log.planner_ms is not None]
    out["timing_ms"] = {"planner": float(np.median(planner)) if planner else None,
                        **{stage: _stats(_pooled(logs, f"{stage}_ms")) for stage in stages}}
    clf, cbf = _pooled(logs, "clf_residual"), _pooled(logs, "cbf_residuals")
    clf_ok, cbf_ok = _pooled(logs, "clf_satisfied"), _pooled(logs, "cbf_satisfied")
    out["filter_residuals"] = {  # None where the policy does not record them
        "clf_max": float(np.nanmax(clf)) if clf is not None and np.isfinite(clf).any() else None,
        "cbf_max": float(np.nanmax(cbf)) if cbf is not None and np.isfinite(cbf).any() else None,
        "clf_violated_steps": None if clf_ok is None else int(np.sum(~clf_ok.astype(bool))),
        "cbf_violated_steps": None if cbf_ok is None else int(np.sum(~cbf_ok.astype(bool))),
    }
    counts: Counter[str] = Counter()
    for log in logs:
        counts.update(log.counts)
    out["fallbacks"] = {key: int(counts[key]) for key in FALLBACKS}
    out["counts"] = dict(sorted(counts.items()))
    return out
