"""``TrolleyQueue-v0``: two robots carry a queue of nested trolleys along a planned path."""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable
from pathlib import Path as FilePath
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from numpy.typing import NDArray

from trolley_env import model, outcome
from trolley_env.actions import Command, command_from
from trolley_env.backends.base import Backend, BackendError, Measurement
from trolley_env.backends.imperfect import with_imperfections
from trolley_env.config import EnvConfig, load_config
from trolley_env.observation import ObservationBuilder, Snapshot, snapshot
from trolley_env.planning import Path, build_map
from trolley_env.planning.starts import EpisodePlans, perturbed_start, plan_from
from trolley_env.planning.occupancy import Footprint
from trolley_env.scenarios import RandomHalls, Scenario, scenario_option, scenario_spec
from trolley_env.tracking import PathProgress

BackendFactory = Callable[[EnvConfig, "str | None"], Backend]


def _default_backend(config: EnvConfig, render_mode: str | None) -> Backend:
    from trolley_env.backends.pybullet_sim import PyBulletBackend

    return PyBulletBackend(config, gui=render_mode == "human")


class TrolleyQueueEnv(gym.Env[NDArray[np.float32], NDArray[np.float32]]):
    """Two differential-drive robots carry a queue of nested luggage trolleys to a goal.

    ## Description
    Robot 0 (the leader) clamps the front of the queue, robot 1 (the follower) the back. The
    queue is a chain of trolley bodies in PyBullet with compliant nested couplings and a yaw hinge
    at each robot (DESIGN.md 2). A Hybrid A* path for the system pose (the robots' midpoint and
    the queue direction) is planned at reset; the task is to follow it to the goal without
    breaking the formation: the queue splits when the robots' distance ``L`` drifts more than
    5 cm from ``L_ref(N)``, and a grasp device breaks when a robot turns more than 60 deg against
    the queue. Both robots are commanded in the *travel frame* (the leader physically faces
    backward, which the backend hides).

    ## Action Space
    ``Box(-1, 1, (4,), float32)``, scaled by the limits in ``config.limits``:

    | index | action | unit after scaling | default limit |
    |-------|--------|--------------------|---------------|
    | 0 | leader speed ``v0`` | m/s | 0.6 |
    | 1 | leader yaw rate ``w0`` | rad/s | 1.0 |
    | 2 | follower speed ``v1`` | m/s | 0.6 |
    | 3 | follower yaw rate ``w1`` | rad/s | 1.0 |

    Out-of-range actions are clipped (``info["action_clipped"]``); non-finite or wrong-shaped
    actions raise ``ValueError`` after commanding zero velocity (:meth:`halt`: the robots brake, the
    episode goes on). ``step(Command(u))`` takes a physical float64 command instead
    (:class:`~trolley_env.actions.Command`), applied exactly: the safety shield uses it, marked
    ``certified``. A backend with ``requires_certified`` (the real robots', by default) moves only on
    certified commands: any other action is refused as a non-finite one is (:attr:`requires_certified`).

    ## Observation Space
    ``Box((16 + 4 K [+ 11],), float32)`` with ``K = config.observation.lookahead_points`` (5 by default: 36
    entries; 47 with ``observation.clearance``, :mod:`trolley_env.observation`);
    all positions in the system frame (x along the queue toward the leader, y to its left):

    | index | observation | unit |
    |-------|-------------|------|
    | 0 | lateral offset of the midpoint from the path (left +) | m |
    | 1 | heading error ``psi - path_yaw`` | rad |
    | 2 | distance error ``(L - L_ref) / distance_tolerance`` (+-1 breaks) | - |
    | 3 | leader steering angle ``phi_0`` | rad |
    | 4 | follower steering angle ``phi_1`` | rad |
    | 5-8 | measured ``v0, w0, v1, w1`` over their limits | - |
    | 9-12 | previous (clipped) action | - |
    | 13-14 | goal position relative to the midpoint, clipped to +-100 | m |
    | 15 | path progress, arc length done over path length | - |
    | 16.. | K lookahead path points, ``[x, y, sin dyaw, cos dyaw]`` each, spaced ``lookahead_spacing`` m | m, - |
    | last 11 | with ``observation.clearance``: the map's clearance at probes around the footprint (both long | m |
    |  | sides at their ends and thirds: front-left, front-right, ..., then three ahead of the leader), capped at 2 m | |

    ## Rewards
    The sum of these terms, each reported in ``info["reward_terms"]`` (weights in ``config.reward``):
    ``progress`` (arc length gained per step over ``v_max dt``), ``tracking`` (minus squared
    lateral error), ``heading`` (minus squared heading error), ``formation`` (minus squared
    normalised distance error and steering angles over the break limit), ``effort`` (minus mean
    squared action), ``success`` (once, at the goal), ``failure`` (once, at any end but the goal: a break, a collision
    or a fault such as ``stale_pose``, ``rejected_pose``, ``link_lost``, ``backend_error``).

    ## Starting State
    The system pose at the scenario's start, perturbed uniformly by ``config.start`` (position
    +-5 cm, yaw +-2 deg by default), with the robots exactly ``L_ref`` apart and the queue straight.
    A backend that cannot place the robots (``backend.can_place`` False: real robots) reports where
    they are; the env then plans from that measured system pose to the scenario's goal.

    ## Episode End
    Terminated with ``info["termination"]`` one of ``goal_reached`` (midpoint within the goal
    radius), ``distance_break`` (``|L - L_ref| > 0.05 m``), ``angle_break`` (``|phi_i| > 60 deg``)
    or ``collision`` (any part touches an obstacle or wall), or the reason of a
    :class:`~trolley_env.backends.base.BackendError` raised inside ``step`` (on hardware
    ``stale_pose``, ``rejected_pose``, ``link_lost``, ...). Truncated at the time limit
    (``config.termination.time_limit_s``; by default 3 x path length / v_max + 20 s). At every
    episode end the env calls the backend's ``stop()``. The episode is then latched: ``step()``
    before the next ``reset()`` stops the robots again (zero velocity) and raises ``RuntimeError``. An exception
    other than ``ValueError`` that escapes ``step`` (a ``KeyboardInterrupt`` among them, in the env or in the
    package's wrappers) stops the robots and latches the same way; a ``reset()`` that raises during an episode
    stops its robots.
    A wrapper's end (gymnasium's ``TimeLimit`` of ``gym.make(..., max_episode_steps=N)``) the env never
    sees: :meth:`end_episode` ends it so, which :class:`~trolley_env.wrappers.EpisodeEnd` (outermost on every
    ``gym.make`` of the registered ids) and :class:`~trolley_env.wrappers.SafetyShield` call on every end they
    pass up.

    ## The plant and the sensor
    The break and goal checks, the reward, ``cost``, ``L_error`` and ``phi`` are the *plant's*, the true state of
    the simulated system (a queue splits by its true geometry, not by what the motion capture says); the
    observation and ``info["state"]``, which the policy and the safety shield use, are what a robot *measures*.
    They differ only with ``config.randomization`` on (noisy, late poses, :mod:`trolley_env.backends.imperfect`).
    On ``TrolleyQueueReal-v0`` the measured state is all there is, and everything is judged on it.

    ## Info
    ``state`` (6,) the *measured* state, and with ``config.randomization`` on ``true_state`` (6,) the plant's;
    ``L_error`` (m) and ``phi`` (2,) rad of the *plant*, ``L_error_measured``, ``phi_measured`` the same measured
    (equal without randomization); ``termination`` (when terminated), ``is_success``, ``cost`` (1.0 outside the
    soft safe set of ``config.cost`` and on a step that terminates other than at the goal: a break, a collision,
    a fault; else 0.0; the plant's), ``reward_terms``, ``action_clipped``, ``command`` (the applied
    ``[v0, w0, v1, w1]``), ``progress`` (m; the plant's arc length along the path) and ``progress_measured``
    (m; the measured pose's, what the observation uses), ``time`` (s), ``fault`` (the backend's message, when a
    fault ended the episode), plus the backend's per-step ``Measurement.info`` (on hardware ``step_duration_s``,
    ``overrun_s``, ...); at reset also ``path`` (a :class:`~trolley_env.planning.Path`), ``scenario`` (a
    :class:`~trolley_env.scenarios.Scenario`), ``planner_ms`` (this reset's planning time, ms; None when a fixed
    scenario's plan was reused) and with randomization ``physics`` (the episode's draws).

    ## Arguments
    ``gym.make("TrolleyQueue-v0", scenario="u_turn", render_mode=None, config=None)``:

    * ``scenario``: a built-in name (``straight``, ``right_angle``, ``u_turn``, each also with
      ``_mirror``), a YAML path, a :class:`Scenario`, ``"random"`` for a new seeded airport hall
      at every reset, or ``"random:N"`` (``RandomHalls(trolleys=N)``) for halls of N trolleys.
      ``reset(options={"scenario": ...})`` switches scenario, for the later resets too, once that reset
      succeeds (one that raises keeps the env's scenario). A scenario whose start lies within its goal's
      radius is refused at reset (``PlanningError``).
    * ``render_mode``: ``None``, ``"rgb_array"`` (H x W x 3 uint8 frames) or ``"human"`` (PyBullet GUI).
    * ``config``: an :class:`~trolley_env.config.EnvConfig`, a mapping, or a YAML path.
    * ``backend``: a factory ``(config, render_mode) -> Backend``; PyBullet by default.
    """

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 10}

    def __init__(
        self,
        scenario: str | FilePath | Scenario | RandomHalls = "straight",
        render_mode: str | None = None,
        config: EnvConfig | dict[str, Any] | str | FilePath | None = None,
        backend: BackendFactory | None = None,
    ) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']} or None, got {render_mode!r}")
        self.config = load_config(config)
        self.render_mode = render_mode
        self.metadata = {**self.metadata, "render_fps": self.config.control_hz}
        self._scenario: Scenario | RandomHalls = scenario_spec(scenario)
        self._plans = EpisodePlans(self.config)  # a fixed scenario plans once
        self._scale = np.array(self.config.limits.command_scale)
        self.action_space = spaces.Box(-1.0, 1.0, (4,), np.float32)
        self._observe = ObservationBuilder(self.config)
        self._observe.load_kernels()  # here, not inside the first episode's clock
        self.observation_space = self._observe.space
        inner = (backend or _default_backend)(self.config, render_mode)  # randomized: draws from np_random,
        self._backend = with_imperfections(inner, self.config, lambda: self.np_random)  # as reset(seed) seeds it
        self._path: Path | None = None
        self._progress: PathProgress | None = None  # the measured pose's projection (the observation)
        self._plant_progress: PathProgress | None = None  # the true pose's (reward, goal), when they differ
        self._measurement: Measurement | None = None
        self._snapshot: Snapshot | None = None  # what the robots measure
        self._plant: Snapshot | None = None  # the plant's true state (the same object without randomization)
        self._ended: str | None = None  # why the episode ended; step() refuses until reset()
        self._closed = False  # after close(): step() refuses (reset() and render() fail in the backend)
        self._prev_action = np.zeros(4)
        self._current: Scenario | None = None  # the episode's scenario, set at reset
        self._l_ref = 0.0
        self._steps = 0
        self._max_steps = 0

    # ------------------------------------------------------------------ gym API
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[NDArray[np.float32], dict[str, Any]]:
        """Plan and start an episode (Starting State above); ``options``: ``{"scenario": ...}`` for another
        scenario from now on. ``(observation, info)``; raises on bad options or no plan, latched until a reset
        succeeds."""
        running = self._ended is None and self._snapshot is not None  # an episode under way: its robots may move
        # a reset that raises (a bad seed or options, no plan, a broken formation, a dead link) leaves no episode
        # to step: latched, as after a termination, until a reset succeeds
        self._ended = "the last reset() failed"
        try:
            super().reset(seed=seed)
            return self._reset(options)
        except BaseException:
            if running:  # the episode's last command must not stay in force: the robots stop
                with contextlib.suppress(Exception):  # what reset raised is what the caller must see
                    self.halt()
            raise

    def _reset(self, options: dict[str, Any] | None) -> tuple[NDArray[np.float32], dict[str, Any]]:
        """:meth:`reset` after the seeding and the latch."""
        spec = scenario_option(options, self._scenario)  # the env's own until this reset succeeds
        start = time.perf_counter()
        can_place = getattr(self._backend, "can_place", True)
        if can_place or not isinstance(spec, Scenario):
            scenario, path, planned = self._plans.plan(spec, self.np_random)
        else:  # planned below, from where the robots are
            scenario, planned = spec, False
        planner_ms = (time.perf_counter() - start) * 1e3 if planned else None
        self._l_ref = model.reference_distance(scenario.trolleys)
        start_state = perturbed_start(scenario, self._l_ref, self.config.start, self.np_random)
        self._measurement = self._backend.reset(scenario, start_state)
        if not can_place:  # the robots are where they are: plan from there
            start = time.perf_counter()
            pose = model.system_pose(self._measurement.state)
            scenario, path = plan_from(scenario, (float(pose[0]), float(pose[1]), float(pose[2])), self.config)
            planner_ms = (time.perf_counter() - start) * 1e3
        self._current = scenario
        self._path = path
        show_plan = getattr(self._backend, "show_plan", None)  # draws it (the sim) or publishes it (the robots)
        if show_plan is not None:
            show_plan(path.poses, scenario.goal, scenario.goal_radius)
        self._progress, self._plant_progress = PathProgress(path), PathProgress(path)
        footprint = Footprint.for_system(scenario.trolleys, self.config)
        occupancy = build_map(scenario, self.config)[0] if self.config.observation.clearance else None
        self._observe.start_episode(occupancy, footprint.length, footprint.width)
        self._snapshot, self._plant = self._digest(self._measurement)
        self._prev_action = np.zeros(4)
        self._steps = 0
        self._ended = None
        self._scenario = spec  # an option's scenario stays for the next resets
        self._max_steps = outcome.max_steps(self.config, path.length)
        info = self._info(None)
        info.update(path=path, scenario=scenario, planner_ms=planner_ms)
        return self._observation(), info

    def step(
        self, action: NDArray[np.float32] | Command
    ) -> tuple[NDArray[np.float32], SupportsFloat, bool, bool, dict[str, Any]]:
        """Apply ``action`` (normalised, or a physical :class:`~trolley_env.actions.Command`) for one control period:
        ``(observation, reward, terminated, truncated, info)``, as the class docstring describes."""
        if self._closed:
            raise RuntimeError("the env is closed: make a new one (gym.make) to step again")
        if self._snapshot is None:
            raise RuntimeError("call reset() before step()")
        if self._ended is not None:  # latched: nothing but zero velocity until reset()
            with contextlib.suppress(BackendError):
                self._backend.stop()
            raise RuntimeError(f"the episode has ended ({self._ended}); call reset() before step()")
        try:
            gate = type(self._backend).__name__ if self.requires_certified else None
            command, clipped, action_clipped = command_from(action, self._scale, gate)
        except ValueError:
            self.halt()  # a policy that emits NaN must not leave the robots on their last command
            raise
        assert self._plant is not None
        s_before = self._plant.errors.s
        fault = fault_message = None
        try:
            self._measurement = self._backend.step(command)
        except BackendError as err:  # the backend has stopped the robots; the last measurement stands
            fault, fault_message = err.reason, str(err)
        except ValueError:  # a command the backend refused before applying it (its own finite check): nothing
            raise  # moved, the episode goes on
        except BaseException as err:  # a Ctrl-C inside the step, an unexpected error: stopped and latched
            self._abort(err)
            raise
        try:
            return self._finish_step(command, clipped, action_clipped, s_before, fault, fault_message)
        except BaseException as err:  # the command went out and the step cannot report it: stop, latch
            self._abort(err)
            raise

    def _abort(self, err: BaseException) -> None:
        """:meth:`end_episode` on ``err`` raised inside a step (a ``KeyboardInterrupt`` among them); on an episode
        the step had already ended, the robots stopped again (``err`` may have cut that end's own stop short)."""
        with contextlib.suppress(Exception):  # err is what the caller must see
            if self._ended is None:
                self.end_episode(f"interrupted by {type(err).__name__}")
            else:
                self.halt()

    def _finish_step(
        self,
        command: NDArray[np.float64],
        clipped: NDArray[np.float64],
        action_clipped: bool,
        s_before: float,
        fault: str | None,
        fault_message: str | None,
    ) -> tuple[NDArray[np.float32], SupportsFloat, bool, bool, dict[str, Any]]:
        """The rest of :meth:`step` once the backend has stepped (or failed with ``fault``)."""
        self._steps += 1
        self._snapshot, self._plant = self._digest(self._measurement)
        assert self._measurement is not None and self._current is not None
        termination = fault or outcome.termination(self.config, self._plant, self._measurement.collision, self._current)
        terms = outcome.reward_terms(self.config, self._plant, self._plant.errors.s - s_before, clipped, termination)
        self._prev_action = clipped
        terminated = termination is not None
        truncated = not terminated and self._steps >= self._max_steps
        if terminated or truncated:
            self._ended = termination or "time_limit"
            with contextlib.suppress(BackendError):  # a backend that is gone has nothing left to stop
                self._backend.stop()
        info = self._info(termination)
        info.update(reward_terms=terms, action_clipped=action_clipped, command=command.copy())
        if fault_message is not None:
            info["fault"] = fault_message  # what the backend said (which robot, how stale, poses rejected and why)
        if self.render_mode == "human":
            self.render()
        return self._observation(), float(sum(terms.values())), terminated, truncated, info

    def halt(self) -> None:
        """Command zero velocity at once: the robots brake under their limits; the episode is not ended.

        ``step`` (and :class:`~trolley_env.wrappers.SafetyShield`) calls it before raising on an action that is
        not 4 finite numbers, so the robots do not stay on their last command until their controllers' timeouts.
        A backend that is gone has nothing left to stop.
        """
        with contextlib.suppress(BackendError):
            self._backend.stop()

    def end_episode(self, reason: str) -> None:
        """End the episode as the env's own ends do, for a wrapper that ended it or whose step or reset failed
        (``reason``): the robots stopped, ``step()`` latched until ``reset()``. An episode already ended keeps
        its reason (no new stop: its end stopped the robots, and a latched step stops them again)."""
        if self._ended is None:
            self._ended = reason
            self.halt()

    def render(self) -> NDArray[np.uint8] | None:
        """The ``rgb_array`` frame ``(height, width, 3)`` uint8, or None (``human`` draws in the GUI)."""
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; pass render_mode='rgb_array' to gym.make")
            return None
        frame = self._backend.render()
        return frame if self.render_mode == "rgb_array" else None

    def close(self) -> None:
        """Stop the robots and release the backend; idempotent (``step`` raises after it, even when the close
        itself was cut short)."""
        self._closed = True
        backend = getattr(self, "_backend", None)
        if backend is not None:
            backend.close()
        super().close()

    def __getstate__(self) -> dict[str, Any]:
        """Refused: the env owns a simulation (or the robots' link); a copy would drive the same one."""
        raise TypeError(
            f"{type(self).__name__} cannot be copied or pickled: it owns its backend (a PyBullet simulation or "
            "the link to the robots), which a copy would share; make another with gym.make(env.spec)"
        )

    # ------------------------------------------------------------------ helpers
    @property
    def path(self) -> Path | None:
        """The reference path of the current episode."""
        return self._path

    @property
    def backend(self) -> Backend:
        """The backend that moves the robots."""
        return self._backend

    @property
    def requires_certified(self) -> bool:
        """True: :meth:`step` moves the robots only on a ``certified`` :class:`~trolley_env.actions.Command` (the
        backend's ``requires_certified``: the real robots' by default), refusing others as a non-finite action."""
        return bool(getattr(self._backend, "requires_certified", False))

    @property
    def reference_distance(self) -> float:
        """``L_ref`` (m) of the current episode's queue."""
        return self._l_ref

    def _digest(self, m: Measurement) -> tuple[Snapshot, Snapshot]:
        """The measured and the plant's snapshot of one measurement (one object when there is no true state)."""
        assert self._progress is not None and self._plant_progress is not None
        sensed = snapshot(m.state, self._l_ref, self._progress)
        true_state = m.info.get("true_state")
        return sensed, sensed if true_state is None else snapshot(true_state, self._l_ref, self._plant_progress)

    def _info(self, ending: str | None) -> dict[str, Any]:
        assert self._plant is not None and self._snapshot is not None and self._measurement is not None
        return outcome.step_info(self.config, self._plant, self._snapshot, self._measurement, ending)

    def _observation(self) -> NDArray[np.float32]:
        snap, m, progress = self._snapshot, self._measurement, self._progress
        assert snap is not None and m is not None and progress is not None and self._current is not None
        return self._observe(snap, m.velocity, self._prev_action, self._current.goal, progress)
