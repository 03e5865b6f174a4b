"""Tests of the eq. 7 MPC tracker (baselines/mpc.py) on the kinematic model."""

from __future__ import annotations

import os
from typing import Any
import subprocess
import sys
from dataclasses import replace
from pathlib import Path as FilePath

import casadi as ca
import numpy as np
import pytest

from baselines.mpc import MpcConfig, MpcTracker, track_kinematic
from baselines.mpc_problem import symbolic_step
from trolley_env import model
from trolley_env.config import ConfigError
from trolley_env.planning.path import Path

L_REF = model.reference_distance(5)


def straight(length: float = 6.0, yaw: float = 0.0, spacing: float = 0.1) -> Path:
    """A straight path from the origin with heading ``yaw`` (rad)."""
    d = np.arange(0.0, length + 1e-9, spacing)
    return Path.from_poses(np.c_[d * np.cos(yaw), d * np.sin(yaw), np.full(len(d), model.wrap_angle(yaw))])


def arc(radius: float, angle: float, yaw0: float = 0.0, spacing: float = 0.1) -> Path:
    """A left turn of ``radius`` (m) through ``angle`` (rad), starting at the origin with heading ``yaw0``."""
    t = np.linspace(0.0, angle, int(radius * angle / spacing) + 1)
    x, y = radius * np.sin(t), radius * (1.0 - np.cos(t))
    c, s = np.cos(yaw0), np.sin(yaw0)
    return Path.from_poses(np.c_[c * x - s * y, s * x + c * y, model.wrap_angle(t + yaw0)])


def lateral_errors(path: Path, states: np.ndarray) -> np.ndarray:
    """Signed cross-track error (m) of the midpoints of ``states`` ``(T, 6)`` from the path."""
    out = []
    for pose in model.system_pose(states):
        ref = path.poses[path.nearest_index(pose[:2])]
        out.append(-np.sin(ref[2]) * (pose[0] - ref[0]) + np.cos(ref[2]) * (pose[1] - ref[1]))
    return np.array(out)


def goal_distance(path: Path, state: np.ndarray) -> float:
    return float(np.hypot(*(model.system_pose(state)[:2] - path.poses[-1, :2])))


@pytest.fixture(scope="module")
def tracker() -> MpcTracker:
    return MpcTracker(MpcConfig(), L_REF)


@pytest.fixture()
def fresh(tracker: MpcTracker) -> MpcTracker:
    tracker.reset()
    return tracker


def test_symbolic_model_matches_numpy_step() -> None:
    x, u = ca.SX.sym("x", 6), ca.SX.sym("u", 4)
    step = ca.Function("step", [x, u], [symbolic_step(x, u, 0.1)])
    rng = np.random.default_rng(0)
    for _ in range(50):
        x0 = rng.uniform([-5, -5, -np.pi, -5, -5, -np.pi], [5, 5, np.pi, 5, 5, np.pi])
        u0 = rng.uniform(-1.0, 1.0, 4)
        got = np.asarray(step(x0, u0)).ravel()
        want = model.step(x0, u0, 0.1)
        # CasADi's and numpy's sin/cos of the same Euler step: measured 0 m and 4.4e-16 rad apart (AMD EPYC,
        # 2026-12-24); 1e-12 leaves room for another CPU's trig loops (a few ulps of the 5 m, pi range)
        np.testing.assert_allclose(got[[0, 1, 3, 4]], want[[0, 1, 3, 4]], atol=1e-12)
        np.testing.assert_allclose(model.wrap_angle(got[[2, 5]] - want[[2, 5]]), 0.0, atol=1e-12)


def test_prediction_is_the_numpy_rollout_and_keeps_terminal_distance(fresh: MpcTracker) -> None:
    state = model.state_from_pose([0.0, 0.3, 0.2], L_REF + 0.02, phi=(0.1, -0.1))
    result = fresh.solve(state, straight(), None)
    assert result.success and result.solver == "sqpmethod" and result.fallback == ""
    assert result.states.shape == (11, 6) and result.controls.shape == (10, 4) and result.u0.shape == (4,)
    x = state
    for k, u in enumerate(result.controls):
        x = model.step(x, u, fresh.config.dt)
        # the solver's states are the numpy rollout of its controls: 1.1e-16 m measured; 1e-9 m for ten steps of
        # another CPU's trig
        np.testing.assert_allclose(result.states[k + 1, [0, 1, 3, 4]], x[[0, 1, 3, 4]], atol=1e-9)
    assert model.distance(result.states[-1]) == pytest.approx(L_REF, abs=1e-4)  # (7d) to the solver's tol, as below
    np.testing.assert_allclose(result.target, [0.6, 0.0, 0.0], atol=1e-9)  # the path's pose: exact here


def test_straight_path_converges_from_lateral_offset(fresh: MpcTracker) -> None:
    path = straight(6.0)
    states, results = track_kinematic(fresh, path, model.state_from_pose([0.0, 0.4, 0.0], L_REF), 300)
    assert goal_distance(path, states[-1]) <= 0.3
    lateral = lateral_errors(path, states)
    assert abs(lateral[0]) == pytest.approx(0.4, abs=0.01)  # the start: 0.4 m off, measured on the waypoints
    assert np.abs(lateral[len(lateral) // 2 :]).max() < 0.01  # converged: a bound on the behaviour
    assert all(r.success for r in results) and fresh.fallback_count == 0  # solve times: bench_mpc.py, not a test


def test_bounds_hold_on_every_step() -> None:
    cfg = MpcConfig(v_max=0.5, w_max=0.6)
    trk = MpcTracker(cfg, L_REF)
    path = arc(2.5, np.radians(150))
    _, results = track_kinematic(trk, path, model.state_from_pose([0.0, -0.3, 0.3], L_REF), 300)
    controls = np.array([r.controls for r in results])
    assert np.all(controls[..., [0, 2]] >= cfg.v_min) and np.all(controls[..., [0, 2]] <= cfg.v_max)
    assert np.all(np.abs(controls[..., [1, 3]]) <= cfg.w_max)
    terminal = np.array([model.distance(r.states[-1]) for r in results])
    # (7d) holds to sqpmethod's tol: |L^2 - L_ref^2| <= 1e-4 m^2, i.e. |L - L_ref| <= 2.5e-5 m; 1e-4 m is 4x that
    np.testing.assert_allclose(terminal, L_REF, atol=1e-4)


def test_arc_is_tracked_with_small_lateral_error(fresh: MpcTracker) -> None:
    path = arc(4.0, np.pi / 2)
    states, results = track_kinematic(fresh, path, model.state_from_pose(path.poses[0], L_REF), 300)
    assert goal_distance(path, states[-1]) <= 0.3
    # bounds on the behaviour, not a reproduction (mpc.py: ~3 mm cross-track at 4 m radius): a 2 cm error or
    # 30 deg of steering would be a tracker that no longer holds the arc, whatever the CPU
    assert np.abs(lateral_errors(path, states)).max() < 0.02
    assert np.degrees(np.abs(model.steering_angles(states)).max()) < 30.0


def test_tightest_planner_turn_is_tracked(fresh: MpcTracker) -> None:
    """The planner's minimum radius (L_ref / 2) / tan(40 deg), ~1.18 m for 5 trolleys: reached, within 15 cm."""
    from trolley_env.config import EnvConfig

    radius = (L_REF / 2) / np.tan(np.radians(EnvConfig().planner.steer_deg))
    assert radius == pytest.approx(1.18, abs=0.01)
    path = arc(radius, np.pi / 2)
    states, _ = track_kinematic(fresh, path, model.state_from_pose(path.poses[0], L_REF), 300)
    assert goal_distance(path, states[-1]) <= 0.3
    assert np.abs(lateral_errors(path, states)).max() < 0.15  # ~11 cm here (mpc.py); a bound, not a reproduction
    assert np.degrees(np.abs(model.steering_angles(states)).max()) < 60.0  # unfiltered; the CBF holds 50 deg


def test_wrapped_yaw_tracking_across_pi(tracker: MpcTracker) -> None:
    """An arc whose heading crosses +-pi is tracked exactly like the same arc turned to heading 0."""
    errors = []
    for yaw0 in (0.0, 0.8 * np.pi):
        tracker.reset()
        path = arc(4.0, np.pi / 2, yaw0=yaw0)
        states, _ = track_kinematic(tracker, path, model.state_from_pose(path.poses[0], L_REF), 300)
        assert goal_distance(path, states[-1]) <= 0.3
        errors.append(lateral_errors(path, states))
    assert len(errors[0]) == len(errors[1])
    # rotating the arc by 0.8 pi only rounds its poses differently: measured 9.2e-16 m at most over the 112 steps
    # (1.1e-15 m under CI's other kernels), so 1e-9 m leaves six orders for the closed loop's amplification
    np.testing.assert_allclose(errors[0], errors[1], rtol=0.0, atol=1e-9)
    # A straight path heading at -pi + 0.01, starting with the queue yaw at +pi - 0.05 (0.06 rad apart).
    tracker.reset()
    path = straight(4.0, yaw=-np.pi + 0.01)
    states, _ = track_kinematic(tracker, path, model.state_from_pose([0.0, 0.2, np.pi - 0.05], L_REF), 200)
    assert goal_distance(path, states[-1]) <= 0.3
    lateral = lateral_errors(path, states)
    # converged: 0.00062 m measured at the end (AMD EPYC, 2026-12-24); 0.003 m, a closed loop's room
    assert abs(lateral[0]) == pytest.approx(0.2, abs=0.01) and np.abs(lateral[-10:]).max() < 0.003


def test_slows_down_and_stops_at_the_path_end(fresh: MpcTracker) -> None:
    path = straight(3.0)
    states, results = track_kinematic(fresh, path, model.state_from_pose(path.poses[0], L_REF), 150, 0.0)
    assert goal_distance(path, states[-1]) < 0.01
    assert np.abs(results[-1].u0).max() < 1e-3
    speeds = np.array([r.u0[0] for r in results])
    assert speeds.max() > 0.5 and np.all(np.diff(speeds[60:]) <= 1e-6)  # non-increasing: rises of 2e-19 measured


def test_warm_start_reduces_iterations() -> None:
    path = arc(3.0, np.pi / 2)
    start = model.state_from_pose([0.0, 0.2, 0.0], L_REF)
    totals = {}
    for warm in (True, False):
        _, results = track_kinematic(MpcTracker(MpcConfig(warm_start=warm), L_REF), path, start, 60)
        assert all(r.success for r in results)
        totals[warm] = sum(r.iterations for r in results)
    assert totals[True] < 0.85 * totals[False]


class FailingSolver:
    """Stands in for a CasADi nlpsol that fails."""

    def call(self, inputs: dict[str, ca.DM]) -> dict[str, ca.DM]:
        return {"x": ca.DM.nan(40, 1), "lam_x": ca.DM.nan(40, 1), "lam_g": ca.DM.nan(1, 1)}

    def stats(self) -> dict[str, object]:
        return {"success": False, "return_status": "forced_failure", "iter_count": 0}


def test_primary_failure_is_rescued_by_ipopt(monkeypatch: pytest.MonkeyPatch) -> None:
    trk = MpcTracker(MpcConfig(), L_REF)
    monkeypatch.setitem(trk._solvers, "sqpmethod", FailingSolver())
    result = trk.solve(model.state_from_pose([0.0, 0.2, 0.0], L_REF), straight(), None)
    assert result.success and result.solver == "ipopt" and result.fallback == ""
    assert trk.solver_fallback_count == 1 and trk.fallback_count == 0
    assert model.distance(result.states[-1]) == pytest.approx(L_REF, abs=1e-5)


def test_infeasible_problem_falls_back_to_the_shifted_plan_then_stops() -> None:
    trk = MpcTracker(MpcConfig(), L_REF)
    path = straight()
    state = model.state_from_pose([0.0, 0.0, 0.0], L_REF)
    first = trk.solve(state, path, None)
    assert first.success
    trk.l_ref = 10.0  # impossible: L cannot grow by 8 m within N dt = 1 s
    result = trk.solve(model.step(state, first.u0, 0.1), path, first.nearest_index)
    assert not result.success and result.fallback == "shifted" and result.solver == ""
    assert np.array_equal(result.u0, first.controls[1])  # the shifted plan is the last one's next control, a copy
    assert trk.fallback_count == 1
    for _ in range(trk.config.horizon):
        result = trk.solve(state, path, None)
    assert result.fallback == "stop" and np.all(result.u0 == 0.0)
    assert trk.fallback_count == 1 + trk.config.horizon
    assert np.all(np.isfinite(result.states)) and result.states.shape == (11, 6)


def test_fallback_without_a_previous_plan_stops() -> None:
    trk = MpcTracker(MpcConfig(fallback_solver=None), l_ref=10.0)
    result = trk.solve(model.state_from_pose([0.0, 0.0, 0.0], L_REF), straight(), None)
    assert result.fallback == "stop" and np.all(result.u0 == 0.0) and trk.fallback_count == 1
    assert trk.solver_fallback_count == 0


@pytest.mark.parametrize(
    "state, message",
    [(np.array([0.0, 0.0, np.nan, 2.0, 0.0, 0.0]), "finite"), (np.zeros(5), "shape"), (np.zeros((1, 6)), "shape")],
)
def test_bad_state_raises_value_error(tracker: MpcTracker, state: np.ndarray, message: str) -> None:
    with pytest.raises(ValueError, match=f"state must .*{message}"):
        tracker.solve(state, straight(), None)


def test_progress_hint_keeps_the_search_on_its_own_leg(fresh: MpcTracker) -> None:
    out = np.c_[np.arange(0.0, 5.01, 0.1), np.zeros(51), np.zeros(51)]
    back = np.c_[out[::-1, 0], np.full(51, 0.2), np.full(51, np.pi)]
    path = Path.from_poses(np.vstack([out, back]))
    state = model.state_from_pose([1.0, 0.15, 0.0], L_REF)
    assert fresh.solve(state, path, None).nearest_index > 51
    fresh.reset()
    assert fresh.solve(state, path, 8).nearest_index == 10


@pytest.mark.parametrize(
    "field, value",
    [
        ("horizon", 0),
        ("dt", -0.1),
        ("q_mpc", (1.0, 0.0, 1.0)),
        ("v_min", 0.7),
        ("solver", "osqp"),
        ("qpsol", "ipopt"),
        ("qpsol", ["daqp"]),  # unhashable: a ConfigError too, not the TypeError of a dict lookup
        ("lookahead", float("nan")),
    ],
)
def test_bad_config_names_the_field(field: str, value: object) -> None:
    with pytest.raises(ConfigError, match=field):
        MpcConfig(**{field: value})


def test_a_qp_solver_the_installed_casadi_lacks_is_named(monkeypatch: pytest.MonkeyPatch) -> None:
    """CasADi's wheels before 3.6.6 have no daqp plugin: the config says so instead of failing in the first solve."""
    monkeypatch.setattr(ca, "has_conic", lambda name: name != "daqp")
    with pytest.raises(ConfigError, match=r"qpsol: 'daqp' is not in the CasADi installed .*upgrade casadi"):
        MpcConfig(qpsol="daqp")
    assert MpcConfig(qpsol="qrqp").qpsol == "qrqp"


def test_qp_solvers_and_ipopt_agree_on_random_problems() -> None:
    """sqpmethod with daqp, with qrqp, and IPOPT find the same plan from cold starts."""
    cfg = MpcConfig(tol=1e-8)
    trackers = [
        MpcTracker(replace(cfg, **changes), L_REF)
        for changes in ({}, {"qpsol": "qrqp"}, {"solver": "ipopt", "fallback_solver": None})
    ]
    path = arc(3.0, np.pi / 2)
    rng = np.random.default_rng(3)
    for _ in range(20):
        pose = path.pose_at(rng.uniform(0.0, 3.0)) + rng.uniform([-0.2, -0.2, -0.2], [0.2, 0.2, 0.2])
        state = model.state_from_pose(pose, L_REF + rng.uniform(-0.03, 0.03), rng.uniform(-0.4, 0.4, 2))
        results = []
        for trk in trackers:
            trk.reset()
            results.append(trk.solve(state, path, None))
        assert [r.solver for r in results] == ["sqpmethod", "sqpmethod", "ipopt"]
        for r in results[:2]:
            # not rounding but each solver's own stopping point (sqpmethod's tol 1e-8, IPOPT's interior point):
            # daqp and qrqp agree with each other, and with IPOPT within 8.3e-5 (m/s, rad/s) at most over
            # these 20 states, the same under CI's other kernels; 2.5e-4 is 3x that
            np.testing.assert_allclose(r.controls, results[2].controls, rtol=0.0, atol=2.5e-4)


def test_the_tracker_loads_the_path_kernels_its_solves_call() -> None:
    """Built, the tracker has loaded the compiled path geometry its solves call (from numba's cache or compiled):
    its first solve does not (~0.4 s in a fresh process, an overrun of the first control period on the robots)."""
    root = FilePath(__file__).resolve().parents[1]
    code = ("from trolley_env.planning import path_kernels as k\n"
            "from baselines.mpc import MpcTracker\n"
            "counts = lambda: [len(k.pose_at.signatures), len(k.project.signatures)]\n"
            "before = counts()\nMpcTracker()\nprint(before, counts())\n")
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, cwd=root,
                         env={**os.environ, "PYTHONPATH": str(root)})
    assert run.returncode == 0, run.stderr[-2000:]
    assert run.stdout.strip() == "[0, 0] [1, 1]"


CTRL_C_IN_SOLVES = """
import collections, contextlib, os, signal, sys, threading, time
import numpy as np
from baselines.mpc import MpcConfig, MpcTracker
from trolley_env import model
from trolley_env.evaluation.outputs import Terminated, sigterm_as_interrupt
from trolley_env.planning.path import Path
t = np.linspace(0.0, np.pi, 95)
path = Path.from_poses(np.c_[3 * np.sin(t), 3 * (1 - np.cos(t)), model.wrap_angle(t)])
tracker = MpcTracker(MpcConfig(solver=sys.argv[1], fallback_solver=None))
signum = getattr(signal, sys.argv[2])
# Python raises KeyboardInterrupt on SIGINT only if SIGINT was not ignored when it started, and a process started
# in the background by a non-interactive shell (nohup, `cmd &` in a script, some CI runners) inherits it ignored
signal.signal(signal.SIGINT, signal.default_int_handler)
x = model.state_from_pose([0.0, 0.2, 0.0], tracker.l_ref)
seen = collections.Counter()
for delay in np.linspace(0.0002, 0.003, 40):
    # SIGTERM as the evaluation CLIs take it (each trial its own, as each run has its one first SIGTERM)
    with sigterm_as_interrupt() if signum == signal.SIGTERM else contextlib.nullcontext():
        try:
            timer = threading.Timer(delay, os.kill, (os.getpid(), signum))
            timer.start()
            result = tracker.solve(x, path)
            seen["solved" if result.success else "failed: " + result.status] += 1
            timer.join()
            time.sleep(0.005)
        except KeyboardInterrupt as err:
            seen["interrupted" if isinstance(err, Terminated) == (signum == signal.SIGTERM) else "wrong type"] += 1
            timer.join()
print(dict(seen))
"""


@pytest.mark.parametrize("signame", ["SIGINT", "SIGTERM"])
@pytest.mark.parametrize("solver", ["sqpmethod", "ipopt"])
def test_ctrl_c_inside_a_solve_stops_the_run(solver: str, signame: str) -> None:
    """A Ctrl-C that lands inside a solve raises KeyboardInterrupt, and a SIGTERM under the evaluation CLIs'
    handler its Terminated (exit 143): CasADi's own signal check caught them, and the solve read as failed
    (IPOPT's NonIpopt_Exception_Thrown, sqpmethod's RuntimeError), so the fallback 'rescued' it and the run went
    on (a SIGTERM then lost for good: the handler takes only the first, so `kill PID` left the run going). Forty
    signals at spread times: none leaves a failed solve behind, each raises its own exception."""
    root = FilePath(__file__).resolve().parents[1]
    run = subprocess.run([sys.executable, "-c", CTRL_C_IN_SOLVES, solver, signame], capture_output=True, text=True,
                         timeout=300, cwd=root, env={**os.environ, "PYTHONPATH": str(root)})
    assert run.returncode == 0, run.stderr[-2000:]
    seen = eval(run.stdout.strip())  # a dict literal printed by the script
    assert not any(k.startswith("failed") for k in seen), seen
    assert seen.get("interrupted", 0) >= 20, seen


def test_a_sigterm_while_the_guard_puts_the_handlers_back_is_raised_as_the_clis_handler_would(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """A SIGTERM in the moment the solve's signal guard restores the handlers (SIGINT's back, SIGTERM's not yet)
    raised a plain KeyboardInterrupt from inside the restore and left the guard's handler installed: exit 130 for
    a SIGTERM, and the CLI's grace for a repeated SIGTERM bypassed (found by a signal audit). It is noted, the
    handlers all go back, and then the CLI's handler raises its Terminated."""
    import signal

    real, armed = signal.signal, [True]
    # the guard relays Ctrl-C only under Python's default handler, which a process started with SIGINT ignored
    # (nohup, `cmd &` in a script, some CI runners) does not have: put it in place for this test
    previous_int = real(signal.SIGINT, signal.default_int_handler)
    try:
        _guard_restore_race(monkeypatch, real, armed)
    finally:
        real(signal.SIGINT, previous_int)


def _guard_restore_race(monkeypatch: pytest.MonkeyPatch, real: Any, armed: list[bool]) -> None:
    """The body of the test above, under Python's default Ctrl-C handler."""
    import signal

    from baselines import mpc
    from trolley_env.evaluation.outputs import Terminated, sigterm_as_interrupt

    def spy(signum: int, handler: object) -> object:
        if armed[0] and signum == signal.SIGINT and handler is signal.default_int_handler:  # SIGINT restored
            armed[0] = False
            os.kill(os.getpid(), signal.SIGTERM)  # lands before the SIGTERM handler is back
        return real(signum, handler)

    with sigterm_as_interrupt():
        cli_handler = signal.getsignal(signal.SIGTERM)
        monkeypatch.setattr(signal, "signal", spy)
        raised: BaseException | None = None
        try:  # caught here, whatever it is: a bare KeyboardInterrupt would stop pytest itself
            with mpc._interrupts_raised():
                pass  # a solve that finished
        except BaseException as err:
            raised = err
        monkeypatch.undo()
        assert type(raised) is Terminated, repr(raised)
        assert not armed[0]  # the SIGTERM was sent inside the restore
        assert signal.getsignal(signal.SIGTERM) is cli_handler
        assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
        os.kill(os.getpid(), signal.SIGTERM)  # a repeated kill PID, within the grace: ignored
        for _ in range(1000):
            pass

