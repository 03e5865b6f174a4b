"""What a step's action means: a normalised ``(4,)`` array over the limits, or a physical :class:`Command`.

Both become the command the backend applies, ``[v0, w0, v1, w1]`` (m/s, rad/s) in the travel frame, clipped
to the limits, with the flag the env reports as ``info["action_clipped"]``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from trolley_env import model

__all__ = ["Command", "command_from", "is_certified"]


@dataclass(frozen=True, eq=False)
class Command:
    """A physical travel-frame command ``[v0, w0, v1, w1]`` (m/s, rad/s), shape ``(4,)``, float64.

    ``env.step(Command(u))`` applies ``u`` exactly, with no round trip through the float32 normalised
    action: what a safety filter certified is what the backend receives. Entries outside the limits
    are clipped (and flagged, as for normalised actions); non-finite or wrong-shaped ``u`` raise
    ``ValueError``. :class:`~trolley_env.wrappers.SafetyShield` steps its env this way; wrappers between
    the shield and the env must pass the action through unchanged.

    ``certified`` says that a safety filter (:func:`trolley_env.safety.certify`) with its CBF stage on produced
    ``u``: the shield and the reference stack mark their commands so (not with ``enable_cbf: false``, where
    nothing enforces the formation's constraints). A backend that moves real robots (``TrolleyQueueReal-v0``,
    link key ``require_certified``) refuses every other action. ``u`` is a read-only copy: a certified command
    cannot be changed after the filter made it.
    """

    u: NDArray[np.float64]
    certified: bool = False  #: ``u`` came out of a safety filter

    def __post_init__(self) -> None:
        u = model.finite_vector(self.u, 4, "Command.u [v0, w0, v1, w1]").copy()  # not the caller's array
        u.setflags(write=False)
        object.__setattr__(self, "u", u)


def command_from(
    action: Any, scale: NDArray[np.float64], certified_only: str | None = None
) -> tuple[NDArray[np.float64], NDArray[np.float64], bool]:
    """``(command, clipped, action_clipped)`` of a step's ``action``.

    Args:
        action: a normalised action (4 finite numbers; entries outside ``[-1, 1]`` are clipped) or a
            :class:`Command` (entries outside the limits are clipped).
        scale: the limits ``[v_max, w_max, v_max, w_max]`` (m/s, rad/s), ``(4,)``.
        certified_only: the name of a backend that moves its robots only on certified commands (the env's
            ``requires_certified``), or None: any action.

    Returns:
        The command to apply ``(4,)`` (m/s, rad/s), the clipped action normalised by ``scale`` ``(4,)``
        (what the reward's effort term and the observation see), and whether any entry was clipped.

    Raises:
        ValueError: a normalised action that is not 4 finite numbers, or, with ``certified_only``, an action
            that is not a certified :class:`Command`; named.
    """
    if certified_only is not None and not is_certified(action):
        raise ValueError(
            f"{certified_only} moves the robots only on certified commands (the link's require_certified): "
            "step the env through SafetyShield, or act with a policy that certifies its commands (the reference "
            f"stack), with its CBF stage on; got an uncertified {type(action).__name__}"
        )
    if isinstance(action, Command):  # physical, applied exactly (inside the limits)
        command = np.clip(action.u, -scale, scale)
        a, clipped = action.u / scale, command / scale
        return command, clipped, bool((clipped != a).any())
    values = model.finite_floats(action, 4, "action [v0, w0, v1, w1]")
    clipped_values = [min(max(v, -1.0), 1.0) for v in values]  # np.clip(a, -1, 1): the same floats
    clipped = np.array(clipped_values)
    return clipped * scale, clipped, clipped_values != values


def is_certified(action: Any) -> bool:
    """Whether ``action`` is a :class:`Command` a safety filter marked ``certified``."""
    return isinstance(action, Command) and action.certified is True
