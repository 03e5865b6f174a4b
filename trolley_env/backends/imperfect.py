"""An imperfect world around any backend: drawn physics, noisy and late poses, dead time and jitter.

:class:`ImperfectBackend` wraps the backend of ``TrolleyQueue-v0`` when ``config.randomization.enabled``
(the env does the wrapping, :func:`with_imperfections`; with the section off the env is exactly today's). It
is one focused layer between the controller and the world, written once for every backend, because the
imperfections are properties of the *link* (sensing, timing, actuation), not of a simulator:

* at ``reset``: draws the episode (:func:`trolley_env.randomization.draw`) from the env's seeded
  ``np_random``, hands the drawn physics to the inner backend (``set_physics``, the
  :class:`~trolley_env.backends.base.PhysicsConfigurable` protocol: PyBullet rebuilds masses and forces;
  a backend without it, such as real robots, cannot take physical factors, which is a config error) and
  reports the draws as ``Measurement.info["physics"]`` (the env's reset ``info["physics"]``);
* every step, at the drawn levels:

  - **jitter**: control instant ``k`` really happens at ``t_k + j_k``, ``j_k ~ U(-J, J)``, while the
    controller believes in the nominal ``t_k = k dt``; it shifts that step's sample and actuation;
  - **latency** ``l``: the measurement used at instant ``k`` is the true state at ``t_k + j_k - l``
    (linear interpolation of the true states at the control instants, headings along the short arc;
    clamped to ``[0, t_k]``);
  - **pose noise**: independent Gaussian noise on each robot's x, y (std ``pose_noise``, m) and heading
    (std ``yaw_noise_deg``), added to that delayed state;
  - **velocities**: the delayed true velocities, or with ``velocity_from_poses`` the
    :class:`~trolley_env.velocity.PoseVelocityEstimator` on the noisy delayed poses, differenced over the
    nominal control times (the real backend differences over the poses' stamps instead; here the jitter
    is part of the error the estimate carries);
  - **dead time** ``d``: command ``u_k`` acts from ``t_k + j_k + d`` until the next command acts (activation
    times kept non-decreasing). The inner backend holds one command per control period, so it receives the
    time average of that piecewise-constant signal over ``[t_k, t_{k+1}]``: exact for dead times that are
    whole periods, and inside a period a first-order approximation whose error the wheel loop (time
    constant ~0.15 s, longer than a period) low-passes away.

``Measurement.info["true_state"]`` (6,) carries the simulator's truth every step: the env judges breaks,
the goal, the reward and the cost on it (a queue splits by its true geometry, not by what the mocap says),
while the policy and the shield see the measured state. Collision flags are the inner backend's.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import NDArray

from trolley_env import model, randomization
from trolley_env.backends.base import Backend, Measurement, PhysicsConfigurable
from trolley_env.config import EnvConfig
from trolley_env.scenarios import Scenario
from trolley_env.velocity import PoseVelocityEstimator

FloatArray = NDArray[np.float64]


class ImperfectBackend:
    """``inner`` seen through the imperfect link of ``config.randomization`` (module docstring).

    Args:
        inner: the backend that moves the robots (PyBullet, a test backend, ...).
        config: the env's nominal config; its ``randomization`` section says what to draw.
        rng: returns the generator to draw from (the env's ``np_random``, so ``reset(seed=...)`` repeats
            every draw and every noise sample).

    Raises:
        ConfigError: physical factors are randomized but ``inner`` cannot change its physics.
    """

    def __init__(self, inner: Backend, config: EnvConfig, rng: Callable[[], np.random.Generator]) -> None:
        if not isinstance(inner, PhysicsConfigurable):
            randomization.refuse_physics(config, type(inner).__name__)
        self.inner = inner
        self.config = config
        self._rng = rng
        self.can_place = inner.can_place
        self.draws: dict[str, float] = {}  #: the current episode's draws (``info["physics"]``)
        self._levels = randomization.sensing_levels({})
        self._dt = config.dt
        self._estimator: PoseVelocityEstimator | None = None
        self._history: deque[tuple[float, FloatArray, FloatArray]] = deque()
        self._commands: list[tuple[float, FloatArray]] = []
        self._jitter = 0.0
        self._time = 0.0

    # ------------------------------------------------------------------ Backend protocol
    def reset(self, scenario: Scenario, start_state: FloatArray) -> Measurement:
        """Draw the episode, reset ``inner`` with its physics and return the first (noisy) measurement."""
        rng = self._rng()
        physics, self.draws = randomization.draw(self.config, rng)
        if isinstance(self.inner, PhysicsConfigurable) and randomization.randomizes_physics(self.config):
            self.inner.set_physics(physics)
        self._levels = randomization.sensing_levels(self.draws)
        truth = self.inner.reset(scenario, start_state)
        self._time = 0.0
        horizon = self._levels["latency_s"] + self._levels["jitter_s"]
        self._history = deque([(0.0, truth.state.copy(), truth.velocity.copy())], maxlen=int(horizon / self._dt) + 3)
        self._commands = [(0.0, np.zeros(4))]
        self._jitter = self._draw_jitter(rng)
        state, velocity = self._sense(rng)
        if self.config.randomization.velocity_from_poses:
            self._estimator = PoseVelocityEstimator(self.config.observation.velocity_filter_tau_s)
            velocity = self._estimator.reset(state, 0.0)
        info = {**truth.info, "physics": dict(self.draws), "true_state": truth.state.copy()}
        return Measurement(state, velocity, truth.time, truth.collision, info)

    def step(self, command: FloatArray) -> Measurement:
        """Apply ``command`` after the dead time, step ``inner`` one period, measure late and noisily."""
        rng = self._rng()
        u = model.finite_vector(command, 4, "command")
        start, end = self._time, self._time + self._dt
        active_from = max(start + self._jitter + self._levels["dead_time_s"], start, self._commands[-1][0])
        self._commands.append((active_from, u))
        truth = self.inner.step(self._average_command(start, end))
        try:
            self._time = end
            self._history.append((end, truth.state.copy(), truth.velocity.copy()))
            self._jitter = self._draw_jitter(rng)
            state, velocity = self._sense(rng)
            if self._estimator is not None:
                velocity = self._estimator.update(state, end)
        except ValueError as err:  # the plant has moved: not a refused command (the env's ValueError), the env latches
            raise RuntimeError(f"the imperfect world's measurement failed after the step: {err}") from err
        info = {**truth.info, "true_state": truth.state.copy()}
        return Measurement(state, velocity, truth.time, truth.collision, info)

    def render(self) -> NDArray[np.uint8] | None:
        return self.inner.render()

    def stop(self) -> None:
        """Stop ``inner`` at once (a stop bypasses the dead time) and forget pending commands."""
        self._commands = [(self._time, np.zeros(4))]
        self.inner.stop()

    def close(self) -> None:
        self.inner.close()

    # ------------------------------------------------------------------ helpers
    def _draw_jitter(self, rng: np.random.Generator) -> float:
        half = self._levels["jitter_s"]
        return float(rng.uniform(-half, half)) if half > 0 else 0.0

    def _average_command(self, start: float, end: float) -> FloatArray:
        """Time average over ``[start, end]`` (s) of the piecewise-constant active command; drops spent ones."""
        total = np.zeros(4)
        commands = self._commands
        for i, (t_on, u) in enumerate(commands):
            t_off = commands[i + 1][0] if i + 1 < len(commands) else math.inf
            overlap = min(t_off, end) - max(t_on, start)
            if overlap > 0:
                total += overlap * u
        # keep the command active at `end` and everything after it
        last = max(i for i, (t_on, _) in enumerate(commands) if t_on <= end)
        self._commands = commands[last:]
        return total / (end - start)

    def _sense(self, rng: np.random.Generator) -> tuple[FloatArray, FloatArray]:
        """The state (6,) and velocity (4,) sampled at ``now + jitter - latency``, with pose noise."""
        when = min(max(self._time + self._jitter - self._levels["latency_s"], 0.0), self._time)
        state, velocity = self._interpolate(when)
        noise, yaw_noise = self._levels["pose_noise"], math.radians(self._levels["yaw_noise_deg"])
        if noise > 0:
            state[[0, 1, 3, 4]] += rng.normal(0.0, noise, 4)
        if yaw_noise > 0:
            state[[2, 5]] = model.wrap_angle(state[[2, 5]] + rng.normal(0.0, yaw_noise, 2))
        return state, velocity

    def _interpolate(self, when: float) -> tuple[FloatArray, FloatArray]:
        """True state and velocity at time ``when`` (s), linear between the stored control instants."""
        history = self._history
        if when <= history[0][0]:
            return history[0][1].copy(), history[0][2].copy()
        for (t_a, x_a, v_a), (t_b, x_b, v_b) in zip(history, list(history)[1:]):
            if t_a <= when <= t_b:
                f = (when - t_a) / (t_b - t_a)
                state = x_a + f * (x_b - x_a)
                for j in (2, 5):
                    state[j] = float(model.wrap_angle(x_a[j] + f * model.wrap_angle(x_b[j] - x_a[j])))
                return state, v_a + f * (v_b - v_a)
        return history[-1][1].copy(), history[-1][2].copy()

    def __getattr__(self, name: str) -> Any:
        """Everything else (``diagnostics``, ``client``, ...) is the inner backend's."""
        if name == "inner":  # not set yet (a failed __init__): no recursion
            raise AttributeError(name)
        return getattr(self.inner, name)


def with_imperfections(inner: Backend, config: EnvConfig, rng: Callable[[], np.random.Generator]) -> Backend:
    """``inner`` inside an :class:`ImperfectBackend` when ``config.randomization`` is on (its draws from ``rng()``),
    else ``inner`` itself. A config that ``inner`` cannot run closes it (its connection or world is not left
    open) and raises."""
    if not config.randomization.enabled:
        return inner
    try:
        return ImperfectBackend(inner, config, rng)
    except BaseException:
        inner.close()
        raise
