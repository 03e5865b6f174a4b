"""The MPC path tracker of the paper's eq. 7, in CasADi.

Each control step the tracker picks the look-ahead pose ``g_m`` on the planned path and solves

    min_U   ||p_N - g_m||_Q^2 + sum_k ||u_k||_R^2                       (7a)
    s.t.    u_min <= u_k <= u_max,  k = 0..N-1                           (7b, 7c)
            L_N^2 = L_ref^2                                              (7d)

over the controls ``U = [u_0 .. u_{N-1}]`` of the Euler unicycle model (eq. 6), where
``p = [alpha, beta, psi]`` is the system pose (the robots' midpoint and the queue yaw) and ``L`` the
inter-robot distance. Only ``u_0`` is applied. The NLP, its solvers and the settings (:class:`MpcConfig`) are
built in :mod:`baselines.mpc_problem`; this module solves it every control step.

Choices made here, where eq. 7 leaves room or where this code differs from it:

* **Single shooting**: the predicted states are expressions of ``U`` and the initial state, so the
  NLP has ``4 N`` variables and one constraint.
* **Wrapped yaw error**: the yaw part of the pose error is ``|d_N / L_N - (cos g_psi, sin g_psi)|^2
  = 2 (1 - cos(psi_N - g_psi))``, with ``d_N`` the follower-to-leader vector. It equals the squared
  yaw error for small errors, has no branch cut at ``+-pi`` and needs no ``atan2``.
* **Terminal equality in squared form**: ``L_N^2 - L_ref^2 = 0``, smooth everywhere.
* **Forward motion** (deviation from eq. 7b): the default lower speed bound is ``v_min = 0``, not
  ``-v_max``; the paper's robots drive forward along the path. Set ``v_min = -v_max`` for eq. 7b.
* **Look-ahead in metres**: ``g_m`` lies ``lookahead`` metres of arc length past the projection of
  the midpoint on the path (the paper's ``s`` waypoints times the waypoint spacing). Since eq. 7 has
  only a terminal pose cost, ``lookahead ~ v_max N dt`` keeps the target reachable within the horizon.
  Near the path end the target stops at the end pose, so the plan slows down and stops there.
* **Solver**: ``sqpmethod`` with a Gauss-Newton Hessian (the cost is a sum of squares; the exact
  Lagrangian Hessian is indefinite, and ``qrqp`` then fails and takes hundreds of ms doing so),
  warm-started from the previous solution (primal and dual) shifted by one step. Its QP solver is
  ``daqp`` by default rather than the ``qrqp`` that DESIGN.md 3.2 measured: on this dense 40-variable
  QP ``daqp`` takes ~0.03 ms per QP against ~0.2-0.25 ms, with the same solutions (tests and
  ``benchmarks/bench_mpc.py`` compare both; ``qpsol="qrqp"`` selects it). When it fails, IPOPT (exact Hessian)
  retries; when both fail the tracker falls back to the previous plan shifted (zero-padded, so it
  ends in a stop) or to a stop, and counts it (DESIGN.md 6). The control loop never sees an exception
  from the solver; only bad input (a non-finite or wrong-shaped state) raises ``ValueError``.
* No stage cost is added: eq. 7 tracks well enough on the kinematic model (quarter-circle arcs at up to
  0.6 m/s, 5 trolleys: cross-track error ~3 mm at 4 m radius, ~3.7 cm at 1.75 m, ~11 cm at 1.18 m, the
  planner's tightest turn ``(L_ref / 2) / tan(40 deg)``, where the unfiltered command steers up to
  ~54 deg and the CBF has to hold the robots at 50 deg; ``tests/test_mpc.py``). Between
  the first and the last step ``L`` is free, as in the paper; the DT-CLF filter holds it.
"""

from __future__ import annotations

import math
import signal
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike, NDArray

from baselines.mpc_problem import MpcConfig, build_problem, make_solver
from trolley_env import model
from trolley_env.planning.path import Path
from trolley_env.planning.path import load_kernels as load_path_kernels

FloatArray = NDArray[np.float64]


@dataclass(frozen=True, eq=False)
class MpcResult:
    """One solve of :meth:`MpcTracker.solve`.

    Attributes:
        u0: ``(4,)`` command ``[v0, w0, v1, w1]`` (m/s, rad/s) to apply now, within the bounds.
        controls: ``(N, 4)`` the whole planned control sequence.
        states: ``(N + 1, 6)`` predicted states under ``controls``, ``states[0]`` the input state.
        target: ``(3,)`` the look-ahead pose ``g_m`` (m, m, rad).
        nearest_index: index of the path pose nearest to the midpoint (pass it back as the hint).
        solve_time_ms: wall time of the whole :meth:`MpcTracker.solve` call (ms).
        success: True when an NLP solver converged; False means a plan fallback was applied.
        status: return status of the last solver tried.
        solver: the solver whose solution is used ("sqpmethod", "ipopt"), or "" for a plan fallback.
        fallback: "" when a solver succeeded, else "shifted" (previous plan shifted) or "stop"; the reference
            policy's stand-in for a tracker that raised has "error".
        iterations: iterations of the last solver tried.
    """

    u0: FloatArray
    controls: FloatArray
    states: FloatArray
    target: FloatArray
    nearest_index: int
    solve_time_ms: float
    success: bool
    status: str
    solver: str
    fallback: str
    iterations: int


class MpcTracker:
    """Eq. 7 MPC path tracker with warm starts and a counted fallback.

    Args:
        config: tracker settings (defaults: N = 10, dt = 0.1 s, v_max = 0.6 m/s, w_max = 1 rad/s).
        l_ref: reference inter-robot distance (m), e.g. ``model.reference_distance(n_trolleys)``.

    The solvers are built once here (~50 ms); :meth:`solve` then takes about half a millisecond.
    ``l_ref`` stays a public attribute: it is a parameter of each solve, not of the built solver.
    Paths are driven forward (``Path.direction`` is not used): with the default ``v_min = 0`` the
    tracker cannot reverse.
    """

    def __init__(self, config: MpcConfig | None = None, l_ref: float = model.reference_distance(5)) -> None:
        if not (math.isfinite(l_ref) and l_ref > 0):
            raise ValueError(f"l_ref must be a finite distance > 0 (m), got {l_ref!r}")
        self.config = config or MpcConfig()
        self.l_ref = float(l_ref)
        cfg = self.config
        nlp, hessian, self._rollout, self._shift = build_problem(cfg)
        names = [cfg.solver] + ([cfg.fallback_solver] if cfg.fallback_solver not in (None, cfg.solver) else [])
        self._solvers = {name: make_solver(name, nlp, hessian, cfg) for name in names}
        self._lbx = np.tile([cfg.v_min, -cfg.w_max, cfg.v_min, -cfg.w_max], cfg.horizon)
        self._ubx = np.tile([cfg.v_max, cfg.w_max, cfg.v_max, cfg.w_max], cfg.horizon)
        self._bounds = {"lbx": ca.DM(self._lbx), "ubx": ca.DM(self._ubx), "lbg": ca.DM(0.0), "ubg": ca.DM(0.0)}
        self.solve_count = 0  #: calls of :meth:`solve`
        self.solver_fallback_count = 0  #: solves rescued by the fallback solver
        self.fallback_count = 0  #: solves where no solver succeeded (shifted plan or stop applied)
        load_path_kernels()  # here, not inside the first solve (~0.4 s in a fresh process without an env)
        self.reset()

    def reset(self) -> None:
        """Forget the previous plan (the warm start and the fallback plan), e.g. at an episode start."""
        self._plan: FloatArray | None = None  # (N, 4), the controls of the last step
        self._warm: dict[str, ca.DM] | None = None  # the last solution: x, lam_x, lam_g

    def solve(self, state: ArrayLike, path: Path, progress_hint: int | None = None) -> MpcResult:
        """Plan from ``state`` ``(6,)`` along ``path``; returns the command and the prediction.

        ``progress_hint`` is the previous result's ``nearest_index``: the nearest pose is then sought
        from ``search_back`` behind to ``search_ahead`` ahead of it, which keeps the tracker on its own
        leg where the path passes near itself. Without it the whole path is searched.

        Raises:
            ValueError: ``state`` is not a finite array of shape ``(6,)``.
            KeyboardInterrupt: a Ctrl-C (or, under a Python SIGTERM handler, a SIGTERM: what that handler
                raises) landed inside the solve (never read as a failed solve).
        """
        start = time.perf_counter()
        with _interrupts_raised() as interrupted:
            return self._solve(start, state, path, progress_hint, interrupted)

    def _solve(
        self, start: float, state: ArrayLike, path: Path, progress_hint: int | None, interrupted: Callable[[], bool]
    ) -> MpcResult:
        """:meth:`solve`'s body, under its signal guard (``interrupted``: a signal came; stop trying solvers)."""
        x0 = model.finite_vector(state, 6, "state")
        if not isinstance(path, Path):
            path = Path.from_poses(np.asarray(path, dtype=float))
        pose = model.system_pose(x0)
        index, target = self._target(path, pose, progress_hint)
        self.solve_count += 1
        params = ca.DM(np.concatenate([x0, target, [self.l_ref]]))
        inputs = {"p": params, **self._bounds, **self._initial_guess(pose, target)}
        solver_name, status, iterations, controls = "", "", 0, None
        for name, solver in self._solvers.items():
            try:
                out = solver.call(inputs)
                stats = solver.stats()
            except RuntimeError as err:  # a solver plugin's error is a failed solve, not a crash
                if interrupted():
                    raise KeyboardInterrupt from None
                status, iterations = f"error: {err}".splitlines()[0], 0
                continue
            if interrupted():
                raise KeyboardInterrupt
            status, iterations = str(stats.get("return_status", "")), int(stats.get("iter_count", 0))
            w = np.array(out["x"].nonzeros())
            if stats.get("success", False) and np.all(np.isfinite(w)):
                solver_name, controls = name, np.clip(w, self._lbx, self._ubx).reshape(-1, 4)
                self._warm = {"x": out["x"], "lam_x": out["lam_x"], "lam_g": out["lam_g"]}
                break
        if solver_name and solver_name != self.config.solver:
            self.solver_fallback_count += 1
        fallback = ""
        if controls is None:
            fallback, controls = self._fallback_plan()
        self._plan = controls
        exact = solver_name and np.array_equal(controls.ravel(), w)  # the solver's x: no conversion needed
        states = self._rollout(params, self._warm["x"] if exact else ca.DM(controls.ravel())).full().T
        return MpcResult(
            u0=controls[0].copy(),
            controls=controls,
            states=states,
            target=target,
            nearest_index=index,
            solve_time_ms=(time.perf_counter() - start) * 1e3,
            success=bool(solver_name),
            status=status,
            solver=solver_name,
            fallback=fallback,
            iterations=iterations,
        )

    def _target(self, path: Path, pose: FloatArray, hint: int | None) -> tuple[int, FloatArray]:
        """Nearest path index to system ``pose`` (3,) and the look-ahead pose ``g_m`` (3,)."""
        if hint is None:
            index = path.nearest_index(pose[:2])
        else:
            hint = min(max(int(hint), 0), len(path.s) - 1)
            lo = int(np.searchsorted(path.s, path.s[hint] - self.config.search_back))
            hi = int(np.searchsorted(path.s, path.s[hint] + self.config.search_ahead, side="right"))
            index = path.nearest_index(pose[:2], start=lo, window=max(hi - lo, 1))
        # Arc length of the midpoint's projection on the segment at the nearest pose: a smooth s.
        last = len(path.s) - 1
        i = min(index, last - 1)
        step = path.poses[i + 1, :2] - path.poses[i, :2]
        seg_len = float(np.hypot(*step))
        along = float(np.dot(pose[:2] - path.poses[i, :2], step)) / seg_len if seg_len > 0 else 0.0
        s_now = min(max(path.s[i] + along, path.s[max(index - 1, 0)]), path.s[min(index + 1, last)])
        return index, np.asarray(path.pose_at(s_now + self.config.lookahead), dtype=float)

    def _initial_guess(self, pose: FloatArray, target: FloatArray) -> dict[str, ca.DM]:
        """Warm start (the previous solution shifted one step) or a cold guess (straight at the target)."""
        cfg = self.config
        if cfg.warm_start and self._warm is not None:
            guess, lam_x = self._shift(self._warm["x"], self._warm["lam_x"])
            return {"x0": guess, "lam_x0": lam_x, "lam_g0": self._warm["lam_g"]}
        reach = float(np.hypot(*(target[:2] - pose[:2])))
        v = min(max(reach / (cfg.horizon * cfg.dt), cfg.v_min), cfg.v_max)
        return {
            "x0": ca.DM(np.tile([v, 0.0, v, 0.0], cfg.horizon)),
            "lam_x0": ca.DM.zeros(4 * cfg.horizon),
            "lam_g0": ca.DM(0.0),
        }

    def _fallback_plan(self) -> tuple[str, FloatArray]:
        """The previous plan shifted one step and padded with a stop, or a stop; counted."""
        self.fallback_count += 1
        self._warm = None  # the next solve starts cold
        if self._plan is None:
            return "stop", np.zeros((self.config.horizon, 4))
        shifted = np.vstack([self._plan[1:], np.zeros((1, 4))])
        return ("shifted" if np.any(shifted[0] != 0.0) else "stop"), shifted


@contextmanager
def _interrupts_raised() -> Iterator[Callable[[], bool]]:
    """Raise a Ctrl-C or a SIGTERM that lands inside the block as its handler would, whatever CasADi made of it.

    CasADi's own signal check catches the exception a Python signal handler raises: sqpmethod turns it into a
    ``RuntimeError``, IPOPT into a failed solve's ``NonIpopt_Exception_Thrown``, a function call or a conversion
    into a ``None`` result, which would otherwise read as a failed solve and let the run go on (a SIGTERM then
    even lost for good: the evaluation CLIs' handler, :func:`~trolley_env.evaluation.outputs.sigterm_as_interrupt`,
    takes only the first). Inside the block each signal is only noted (and a ``KeyboardInterrupt`` raised to cut
    the solve short); the block gets a callable that says whether one came (to stop trying solvers); on leaving,
    a noted Ctrl-C raises ``KeyboardInterrupt`` and a noted SIGTERM calls the handler that was in place, each in
    place of any exception it caused. Ctrl-C only where Python's default handler is in place, SIGTERM only where
    a Python handler is; in the main thread (elsewhere nothing changes).
    """
    if threading.current_thread() is not threading.main_thread():
        yield lambda: False
        return
    guarded = {signal.SIGINT: signal.getsignal(signal.SIGINT), signal.SIGTERM: signal.getsignal(signal.SIGTERM)}
    if guarded[signal.SIGINT] is not signal.default_int_handler:
        del guarded[signal.SIGINT]
    if not callable(guarded[signal.SIGTERM]):  # the default (end the process) or ignored: nothing to relay
        del guarded[signal.SIGTERM]
    noted: list[tuple[int, object]] = []
    restoring: list[bool] = []

    def note(signum: int, frame: object) -> None:
        noted.append((signum, frame))
        if not restoring:  # while the handlers are put back it only notes: raised once they are
            raise KeyboardInterrupt

    try:
        for signum in guarded:  # inside the try: a signal between the two still gets its handler back
            signal.signal(signum, note)
        yield lambda: bool(noted)
    except BaseException:
        if not noted:
            raise
    finally:
        restoring.append(True)
        for signum, handler in guarded.items():
            signal.signal(signum, handler)
    if noted:
        _raise_noted(noted[0], guarded)


def _raise_noted(first: tuple[int, object], handlers: dict[int, object]) -> None:
    """Raise what the first noted signal's own handler raises (``KeyboardInterrupt`` for a Ctrl-C)."""
    signum, frame = first
    handler = handlers[signum]
    if signum == signal.SIGINT:
        raise KeyboardInterrupt from None
    assert callable(handler)
    handler(signum, frame)  # sigterm_as_interrupt's raises Terminated
    raise KeyboardInterrupt from None  # a handler that returned: stop the run all the same


def track_kinematic(
    tracker: MpcTracker, path: Path, state: ArrayLike, max_steps: int = 1000, goal_radius: float = 0.3
) -> tuple[FloatArray, list[MpcResult]]:
    """Run ``tracker`` in closed loop on the kinematic model :func:`trolley_env.model.step`.

    Stops when the midpoint is within ``goal_radius`` (m) of the path end or after ``max_steps``.
    Returns the visited states ``(T + 1, 6)`` and the ``T`` solve results.
    """
    x = model.finite_vector(state, 6, "state")
    states, results, hint = [x], [], None
    for _ in range(max_steps):
        result = tracker.solve(x, path, hint)
        hint = result.nearest_index
        x = model.step(x, result.u0, tracker.config.dt)
        states.append(x)
        results.append(result)
        if np.hypot(*(model.system_pose(x)[:2] - path.poses[-1, :2])) <= goal_radius:
            break
    return np.array(states), results
