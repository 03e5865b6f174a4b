"""Committed results reproduce on this machine, whatever its CPU, within tolerances measured across CPUs.

What moves between processors and why (``docs/reproducibility.md``, ``benchmarks/bench_reproducibility.py``):
torch picks its kernels by CPU (AVX-512, AVX2, default), so the PPO policy's output moves in its last float32
bits, and the closed loop amplifies that. The reference stack (numpy, CasADi, PyBullet) agreed to 2.4e-15
relative on an Intel Xeon and an AMD EPYC (3000 episodes, the same steps and terminations), but another
architecture (aarch64: other SIMD kernels, fused multiply-adds in PyBullet's build) need not be. So every policy is held to the same rule:

* exact: termination, success (an episode's outcome is not a float);
* steps within :data:`STEP_SLACK` (a goal reached one or two control steps earlier or later);
* the float metrics within :data:`TOLERANCE`, in physical units or relative, whichever is wider.

The tolerances are 3-6x the largest spread measured between two CPUs (an Intel Xeon with AVX-512, an AMD EPYC
with AVX2) over the robustness sweep's 1000 + 1000 nominal PPO episodes, the same code on both (checked by
rerunning the Intel-era revision on the AMD machine: the same steps and termination as today's code there).
Across those CPUs two PPO episodes of 2000 changed their termination (a goal and a time-out swapped, both
at the CBF's boundary); a row of this test could flip likewise only if it sat at such a boundary, and none does:
the ten committed rows of seed 5000 all reach the goal, their largest max |phi| 56.2 deg of the 60 deg break
(the reference stack without its CBF, randomized; the PPO rows at most 49.9) and their largest max |L - L_ref|
3.45 of 5 cm, 4.7x and 33x the largest changes measured across the two CPUs (0.81 deg, 0.047 cm). Those spreads are
the direct-action PPO runs' (shipped until 2026-12-18). The residual runs shipped since (seed 0 of the
five-seed study since 2026-12-24) have not met a second processor; a stand-in was measured
(``benchmarks/bench_perturbation.py``, ``benchmarks/results/perturbation.json``, docs/reproducibility.md): every
entry of their PPO action times 1 + e, 1-4 float32 ulps, random sign, on 250 robustness-sweep halls per policy
and world. No outcome and no step count changed in 1000 episodes, and the largest changes were 0.0066 cm of
distance error (a measured maximum), 0.0040 deg of steering angle and 0.039 of the intervention rate: at most
4.4% of the distance tolerances below, 0.2% of the angle's and 26% of the intervention rate's (a residual
policy's command is mostly the tracker's, float64 numpy that torch does not touch, plus 0.3 of the network's
output). It perturbs the network's output only, not numpy's or PyBullet's kernels. ``.ci/run`` runs
these tests a second time with ``ATEN_CPU_CAPABILITY=default MKL_ENABLE_INSTRUCTIONS=SSE4_2
OPENBLAS_CORETYPE=Prescott NPY_DISABLE_CPU_FEATURES=X86_V3 GLIBC_TUNABLES=glibc.cpu.hwcaps=-AVX2,-FMA,-FMA4,-AVX``,
the kernels another processor would pick (with the whole suite), and a third
time with ``ATEN_CPU_CAPABILITY=avx2`` (on the AMD machine none of these settings, alone or all together,
moved any of 50 sweep episodes, 5 seeds per cell: ``benchmarks/results/reproducibility_kernels.json``).
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import ray

from baselines.evaluate import evaluate, summarize
from baselines.policy import load_controller_config
from trolley_env.evaluation.sweep.rows import EPISODES_FILE, cell_key, read_rows
from trolley_env.evaluation.sweep.run import run_sweep
from trolley_env.evaluation.metrics import METRICS
from trolley_env.evaluation.sweep.grid import load_sweep_config
from trolley_env.config import load_config

pytestmark = [pytest.mark.slow, pytest.mark.reproduce]

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"

#: Control steps an episode may end earlier or later on another CPU: +-1 measured (25 of 2000 PPO episodes),
#: 0.1 s each.
STEP_SLACK = 2
STEP_S = 1.0 / load_config(None).control_hz  #: s, one control period
#: metric -> (absolute tolerance in the metric's unit, relative tolerance); a value passes within either.
#: Largest difference measured between the two CPUs in one episode whose outcome held, in brackets
#: (docs/reproducibility.md).
TOLERANCE: dict[str, tuple[float, float]] = {
    # s: the step slack; time_s sums 0.1 s a step, so two steps apart can be 0.2 and some 1e-14 s (22.400000000000048
    # against 22.200000000000045): the slack's 0.2 s alone would pass one step only
    "time_s": (STEP_SLACK * STEP_S + 1e-9, 0.0),
    "distance_error_cm_mean": (0.05, 0.0),  # cm [0.0078]
    "distance_error_cm_max": (0.15, 0.0),  # cm [0.047]
    "distance_error_cm_max_measured": (0.15, 0.0),  # cm: as the true maximum (equal at nominal physics)
    "phi_max_deg": (2.5, 0.0),  # deg [0.81]
    "phi_max_deg_measured": (2.5, 0.0),  # deg: as the true maximum
    "phi_above_50_share": (0.15, 0.0),  # share of steps [0.049]
    "intervention_rate": (0.15, 0.0),  # share of steps [0.041]
    # not in the Intel rows; steps at which the shield's constraint was violated, counted like the step slack
    # plus the intervention spread (0.041 of ~250 steps = 10 steps), with the same margin
    "clf_violated_steps": (15.0, 0.0),  # steps
    "cbf_violated_steps": (15.0, 0.0),  # steps
}
EXACT = ("termination", "success")


def same_within(column: str, new: Any, old: Any) -> bool:
    """Whether ``new`` reproduces ``old`` (CSV strings or numbers) for ``column`` (module docstring)."""
    if column in EXACT or old in (None, "") or new in (None, ""):
        return str(new) == str(old)
    a, b = float(new), float(old)
    if column == "steps":
        return abs(a - b) <= STEP_SLACK
    absolute, relative = TOLERANCE[column]
    return math.isclose(a, b, rel_tol=relative, abs_tol=absolute)


@pytest.fixture(scope="module")
def local_ray() -> Iterator[None]:
    """Ray in this process, from the repository: the sweep file names its worlds' configs and its runs relative
    to it (as users run it), and Ray's workers start in the driver's working directory of ``ray.init``."""
    before = os.getcwd()
    os.chdir(ROOT)
    try:
        ray.init(address="local", num_cpus=2, include_dashboard=False, log_to_driver=False)  # never a cluster left
        yield
        ray.shutdown()
    finally:
        os.chdir(before)


def test_tolerances_cover_every_metric() -> None:
    assert set(METRICS) == set(TOLERANCE) | set(EXACT) | {"steps"}


def test_the_step_slack_is_the_same_in_steps_and_in_seconds() -> None:
    """Two steps apart pass and three fail, counted in steps or in the summed time (whose last bits once made
    two steps apart fail, where the steps passed)."""
    assert same_within("steps", "224", "222") and not same_within("steps", "225", "222")
    assert same_within("time_s", "22.40000000000005", "22.200000000000045")
    assert not same_within("time_s", "22.50000000000005", "22.200000000000045")


def test_the_robustness_rows_reproduce(local_ray: None, tmp_path: Path) -> None:
    """The robustness table's episodes: seed 5000 of every cell, rerun, give the committed rows."""
    config = dataclasses.replace(load_sweep_config(ROOT / "configs" / "sweeps" / "robustness.yaml"), episodes=1)
    run_sweep(config, tmp_path, progress=False)
    committed = {cell_key(r): r for r in read_rows(RESULTS / "sweep_robustness" / EPISODES_FILE)}
    rows = read_rows(tmp_path / EPISODES_FILE)
    assert len(rows) == 10
    for row in rows:
        old = committed[cell_key(row)]
        for column in METRICS:
            assert same_within(column, row[column], old[column]), (cell_key(row), column, old[column], row[column])


@pytest.mark.parametrize("scenario", ["straight", "right_angle", "u_turn"])
def test_the_reference_stacks_paper_rows_reproduce(scenario: str) -> None:
    """``benchmarks/results/closed_loop.json``: the full stack on a built-in, 5 trolleys, seed 0."""
    stored = {r["case"]: r for r in json.loads((RESULTS / "closed_loop.json").read_text())["rows"]}[f"{scenario} n=5"]
    logs = evaluate(scenario, load_controller_config(None), load_config(None), 5, 0, 1, progress=False)
    got = summarize(logs)
    assert (got["success"], got["termination"]) == (stored["success"], stored["termination"])
    assert abs(got["steps"] - stored["steps"]) <= STEP_SLACK
    for key, column in (("mean", "distance_error_cm_mean"), ("max", "distance_error_cm_max")):
        assert same_within(column, got["distance_error_cm"][key], stored["distance_error_cm"][key]), key
    for robot in range(2):
        assert same_within("phi_max_deg", got["phi_max_deg"][robot], stored["phi_max_deg"][robot]), robot
