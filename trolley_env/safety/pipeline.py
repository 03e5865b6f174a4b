"""The robust variants' prediction: the state where a new command starts to act, and the commands it replays.

Why (the robust CBF, ``cbf='robust'``)
--------------------------------------
The paper's condition holds on the kinematic model, where the commanded velocity is the velocity. On the
plant it is not: the wheels follow a command through a lag (measured on the PyBullet robots: the yaw rate
rises with a time constant of ~0.11 s, the loaded speed ~0.2 s, then a PI overshoot), a real link adds a
dead time ``d`` (and the pose arrives ``l`` late), and the command is held for a period ``dt``. The angle
``phi_i`` integrates the velocities, ``phi_i_dot = C_i(x) nu`` (``A_i = phi_i C_i``), so what matters is
the *integral* of the actuators' response. For a first-order lag ``tau`` after a dead time ``d``, a command
``u`` applied from ``t = 0`` onto velocities ``nu_0`` that were following the previous command
``u_prev`` gives (frozen ``C_i``, for ``t`` past a few ``tau``)::

    integral_0^t nu = u_prev d + tau (nu_0 - u_prev)(1 - e^{-d/tau}) + tau nu_d + u (t - d - tau)

With ``nu_0 = u_prev`` (the velocities had caught up; the filter has no velocity measurement) this is
``u_prev T + u (t - T)`` with ``T = d + tau``: for the angles, lag and dead time act as a pure delay
``T``, plus ``dt / 2`` for the zero-order hold of a sampled command. The robust filter therefore applies the
paper's condition where the new command really starts to act: at the state predicted ``T`` ahead with the
command still in the pipeline,

    x_hat = x advanced T under the commands in the pipeline,   T = actuator_tau_s + dead_time_s + dt / 2,
    A(x_hat) u <= gamma h(x_hat; phi_max - robust_margin_deg),

the same linear rows, so the same centralized or decentralized QPs solve it (:mod:`trolley_env.safety.cbf`).
``T = 0`` is the paper's filter. ``dead_time_s`` should hold the link's dead time plus its measurement
latency (both delay the loop). The robust DT-CLF (:mod:`trolley_env.safety.clf`) uses the same prediction.

How (this module)
-----------------
Under the pure delay ``T`` the velocities over the next ``T`` are the commands sent over the last ``T``: the
newest for the last ``dt`` of it, the one before for the ``dt`` before, the oldest known for the rest
(:func:`predict_pipeline`; ``certify``'s ``u_previous``, the last commands sent, oldest first, kept by a
:class:`CommandPipeline`; a single command fills all of ``T``; None: at rest). For ``T > dt`` the older
commands matter: a prediction with the newest alone mistakes a bang-bang sequence's next ``T`` and drives the
robust DT-CLF into a 3 cm oscillation (tested). Each piece is an Euler step (frozen geometry);
``robust_margin_deg`` absorbs what is left (pose noise, the PI overshoot).
"""

from __future__ import annotations

from collections import deque

import numpy as np
from numpy.typing import ArrayLike

from trolley_env import model
from trolley_env.model import FloatArray
from trolley_env.safety.config import SafetyConfig


def predict_pipeline(state: FloatArray, pending: FloatArray, horizon: float, dt: float) -> FloatArray:
    """The state ``horizon`` (s) ahead when the velocities replay ``pending`` (m, 4), oldest first, each for
    ``dt`` (s), the newest last and the oldest also for whatever of ``horizon`` is left (module docstring)."""
    spans: list[tuple[FloatArray, float]] = []
    remaining = horizon
    for i in range(len(pending) - 1, -1, -1):
        if remaining <= 0.0:
            break
        span = remaining if i == 0 else min(dt, remaining)
        spans.append((pending[i], span))
        remaining -= span
    x = state
    for u, span in reversed(spans):
        x = model.step(x, u, span)
    return x


def predicted_state(state: FloatArray, pending: FloatArray, horizon: float, dt: float) -> FloatArray:
    """The state ``horizon`` (s) ahead under the commands in the pipeline; ``state`` itself for ``horizon = 0``
    (the paper's stages)."""
    return predict_pipeline(state, pending, horizon, dt) if horizon > 0 else state


class CommandPipeline:
    """The last commands sent, oldest first: what the robust filter's prediction replays (``certify``'s
    ``u_previous``). :meth:`push` every command sent, :meth:`clear` at every reset."""

    def __init__(self, config: SafetyConfig) -> None:
        self._commands: deque[FloatArray] = deque(maxlen=max(config.pipeline_length, 1))

    def push(self, u: ArrayLike) -> None:
        """Record the command ``[v0, w0, v1, w1]`` (4,) sent this step."""
        self._commands.append(np.array(u, dtype=float))

    def clear(self) -> None:
        """Forget every command (the system is at rest)."""
        self._commands.clear()

    @property
    def commands(self) -> FloatArray | None:
        """``(m, 4)``, oldest first, or None before the first command."""
        return np.array(self._commands) if self._commands else None


def pending_commands(u_previous: ArrayLike | None, config: SafetyConfig) -> FloatArray:
    """The commands the prediction replays, ``(m, 4)`` (m/s, rad/s), oldest first, clipped to the bounds.

    Only a robust stage reads them: with both stages the paper's, ``u_previous`` is not even checked and one
    zero command comes back. Raises ``ValueError`` on a wrong-shaped or non-finite ``u_previous``.
    """
    if config.clf_horizon > 0 or config.prediction_horizon > 0:
        return np.clip(_as_commands(u_previous), config.lower, config.upper)
    return np.zeros((1, 4))


def _as_commands(u_previous: ArrayLike | None) -> FloatArray:
    """``u_previous`` as ``(m, 4)`` finite commands (None: one zero command, at rest)."""
    if u_previous is None:
        return np.zeros((1, 4))
    pending = np.asarray(u_previous, dtype=float)
    if pending.ndim == 1:
        return model.finite_vector(pending, 4, "u_previous")[None, :]
    if pending.ndim != 2 or pending.shape[1] != 4 or len(pending) == 0 or not np.all(np.isfinite(pending)):
        raise ValueError(f"u_previous must be (4,) or (m, 4) finite commands, got shape {pending.shape}")
    return pending
