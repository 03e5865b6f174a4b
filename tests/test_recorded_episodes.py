"""Whole episodes on the built-ins replayed against episodes recorded at 8664a5b, before the speed work.

Issue 15 asks the compiled physics to give "the same terminations and metrics within a stated tolerance" as
the code it replaced, on recorded episodes. The other tests compare today's compiled forces with the Python
reference model kept in the tree; this one compares with what the old tree itself produced:
``tests/data/episodes_8664a5b.json`` holds, for every built-in scenario and its mirror, an open-loop action
sequence (:func:`open_loop_actions`, stored so that the replay never depends on numpy's random streams), the
step count, ``terminated``/``truncated``/``termination``, every step's reward and cost, and every
:data:`SAMPLE_EVERY`-th step's (and the last step's) measured state, observation, progress, ``L_error`` and
``phi``, rounded to 12 significant digits. Its header says how it was produced (revision, command, date,
versions, and the recording script itself): :func:`run_episode` of this file, run with ``PYTHONPATH`` on an
archive of 8664a5b.

Exact: the step count, ``terminated``, ``truncated`` and ``termination`` (an outcome is not a float).
Within :data:`ATOL`: every float (its comment says how the tolerances were measured).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest

import trolley_env  # noqa: F401  (registers the envs)

FIXTURE = Path(__file__).with_name("data") / "episodes_8664a5b.json"
MAX_STEPS = 150  #: the episodes' cap (``max_episode_steps``): 15 s at 10 Hz
SAMPLE_EVERY = 10  #: states and observations are kept at every 10th step and at the last one
SAMPLED = ("state", "obs", "progress", "L_error", "phi")  #: the sampled fields
PER_STEP = ("reward", "cost")  #: the fields kept at every step

#: Each field's absolute tolerance (m, rad, or the field's unit). Measured on an AMD EPYC (2026-12-23), HEAD
#: 2f1074d against 8664a5b: every field of every step the same bit for bit, at both revisions also with
#: ``ATEN_CPU_CAPABILITY=default MKL_ENABLE_INSTRUCTIONS=SSE4_2 OPENBLAS_CORETYPE=Prescott
#: NPY_DISABLE_CPU_FEATURES=X86_V3`` (numpy without its AVX2/FMA kernels). What another CPU's rounding could
#: do was measured by perturbing HEAD's episodes. PyBullet's joint states are float32 (a start pose moved by
#: 1e-8 m reads back in steps of one float32 ulp), so a float64 ulp in the start state, in every command or in
#: the physics time step moved nothing at all; a difference shows only where it flips a float32 rounding.
#: Perturbations that do (1e-9, 3e-9 and 1e-8 relative, random signs, on the start state, on every command
#: or on the time step; 72 perturbed replays of all six episodes) changed no step count or termination and
#: moved at most: reward 6e-6, state 4.8e-7 m (one float32 ulp of a 4-8 m coordinate), obs 9.4e-6,
#: progress 2.1e-7 m, L_error 4.7e-7 m, phi 1.5e-7 rad. The tolerances are ~3x those. A 1e-6 relative
#: change of the physics time step fails every episode (state 4.3e-6 m, obs 6.9e-5, progress 4.3e-6 m, phi
#: 1.5e-6 rad at most), a 1e-9 one passes them all. The fixture's 12 significant digits (at most 5e-12
#: relative) are far inside them; ``cost`` (0 or 1) is exact.
ATOL = {"reward": 2e-5, "cost": 0.0, "state": 1.5e-6, "obs": 3e-5, "progress": 1e-6, "L_error": 1.5e-6,
        "phi": 5e-7}


def open_loop_actions(seed: int, steps: int = MAX_STEPS) -> np.ndarray:
    """Gentle forward driving with small random turns: normalized ``[v0, w0, v1, w1]``, rounded to 4 decimals.

    Both robots at about half speed (each with its own 5% jitter, so the distance between them wanders) and a
    common yaw rate that drifts as an AR(1) process (a few degrees per second), each robot with its own small
    turn jitter: the queue bends, and some episodes break or hit a wall before the cap, others do not.
    """
    rng = np.random.default_rng(seed)
    turn = np.zeros(steps)
    w = 0.0
    for k in range(steps):
        w = 0.9 * w + 0.08 * rng.normal()
        turn[k] = w
    speed = 0.5 + 0.05 * rng.normal(size=(steps, 2))
    jitter = 0.05 * rng.normal(size=(steps, 2))
    actions = np.column_stack([speed[:, 0], turn + jitter[:, 0], speed[:, 1], turn + jitter[:, 1]])
    return np.round(np.clip(actions, -1.0, 1.0), 4)


def _sample(step: int, obs: np.ndarray, info: dict[str, Any]) -> dict[str, Any]:
    """The sampled fields of one step (plain floats)."""
    return {"step": step, "state": np.asarray(info["state"], dtype=float).tolist(),
            "obs": np.asarray(obs, dtype=float).tolist(), "progress": float(info["progress"]),
            "L_error": float(info["L_error"]), "phi": np.asarray(info["phi"], dtype=float).tolist()}


def run_episode(scenario: str, seed: int, actions: Sequence[Sequence[float]]) -> dict[str, Any]:
    """One episode of the bare env under the open-loop ``actions`` (at most ``len(actions)`` steps).

    Runs at any revision that registers ``TrolleyQueue-v0`` with ``info["state"]``, ``info["cost"]`` and the
    rest of :data:`SAMPLED` (8664a5b and after): the recording was made with this function.
    """
    env = gym.make("TrolleyQueue-v0", scenario=scenario, max_episode_steps=len(actions))
    try:
        obs, info = env.reset(seed=seed)
        samples, rewards, costs = [_sample(0, obs, info)], [], []
        terminated = truncated = False
        step = 0
        for step, action in enumerate(actions, start=1):
            obs, reward, terminated, truncated, info = env.step(np.asarray(action, dtype=np.float32))
            rewards.append(float(reward))
            costs.append(float(info["cost"]))
            if step % SAMPLE_EVERY == 0 or terminated or truncated:
                samples.append(_sample(step, obs, info))
            if terminated or truncated:
                break
    finally:
        env.close()
    return {"scenario": scenario, "seed": seed, "steps": step, "terminated": bool(terminated),
            "truncated": bool(truncated), "termination": info.get("termination"),
            "reward": rewards, "cost": costs, "samples": samples}


def _load() -> dict[str, Any]:
    """The fixture: ``{"header": ..., "episodes": [...]}``."""
    with open(FIXTURE) as f:
        return json.load(f)


EPISODES = _load()["episodes"]  # a missing fixture fails collection: it must not turn into an empty, skipped test


def max_deviation(recorded: dict[str, Any], replayed: dict[str, Any]) -> dict[str, float]:
    """The largest ``|replayed - recorded|`` of every float field (for measuring the tolerance)."""
    out = {key: float(np.max(np.abs(np.subtract(replayed[key], recorded[key])), initial=0.0)) for key in PER_STEP}
    for key in SAMPLED:
        got = [s[key] for s in replayed["samples"]]
        want = [s[key] for s in recorded["samples"]]
        out[key] = float(np.max(np.abs(np.subtract(got, want)), initial=0.0))
    return out


@pytest.mark.reproduce
@pytest.mark.parametrize("recorded", EPISODES, ids=[e["scenario"] for e in EPISODES])
def test_episode_replays_the_8664a5b_recording(recorded: dict[str, Any]) -> None:
    """The same steps and outcome exactly, every float within :data:`ATOL` of the recording."""
    replayed = run_episode(recorded["scenario"], recorded["seed"], recorded["actions"])
    for key in ("steps", "terminated", "truncated", "termination"):
        assert replayed[key] == recorded[key], key
    assert [s["step"] for s in replayed["samples"]] == [s["step"] for s in recorded["samples"]]
    for key in PER_STEP:
        np.testing.assert_allclose(replayed[key], recorded[key], rtol=0.0, atol=ATOL[key], err_msg=key)
    for got, want in zip(replayed["samples"], recorded["samples"]):
        for key in SAMPLED:
            np.testing.assert_allclose(got[key], want[key], rtol=0.0, atol=ATOL[key],
                                       err_msg=f"{key} at step {got['step']}")


def test_the_recording_covers_the_builtins_and_both_outcomes() -> None:
    """Every built-in of 8664a5b and its mirror is recorded (and still a built-in); the episodes drive a while,
    and some end terminated, others truncated, so that the comparison covers both kinds of ending."""
    from trolley_env.scenarios import builtin_names

    header = _load()["header"]
    names = [e["scenario"] for e in EPISODES]
    assert sorted(names) == sorted(header["builtins"]) and header["revision"] == "8664a5b"
    assert set(names) <= {n + m for n in builtin_names() for m in ("", "_mirror")}
    assert all(e["steps"] >= 20 for e in EPISODES)  # none ends at once
    assert {e["terminated"] for e in EPISODES} == {True, False}
    assert any(e["truncated"] and e["steps"] == MAX_STEPS for e in EPISODES)
