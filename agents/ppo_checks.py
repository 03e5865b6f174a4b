"""The training config's ``ppo`` section checked as it loads: the keys stable-baselines3's PPO takes, their
ranges, and the policy network's layers (SB3 itself takes most bad values and fails in the middle of training).
"""

from __future__ import annotations

import inspect
import math
from typing import Any

from trolley_env.config import ConfigError, check_field

#: PPO arguments the training script sets itself.
RESERVED_PPO_KEYS = ("policy", "env", "seed", "tensorboard_log", "verbose", "device", "_init_setup_model")
#: ``policy_kwargs.activation_fn`` names and the torch modules they stand for.
ACTIVATIONS = ("tanh", "relu", "elu", "leaky_relu")

#: ``ppo`` numbers with a range (low, high, whether low itself is allowed, in words), checked when the config
#: loads (SB3 takes any of them and fails in the middle of training, a NaN in the policy's distribution, or
#: trains nothing); a type SB3 checks itself
PPO_RANGES = {
    "gamma": (0.0, 1.0, True, "a discount in [0, 1]"),
    "gae_lambda": (0.0, 1.0, True, "in [0, 1]"),
    "learning_rate": (0.0, 1.0, False, "a rate in (0, 1]"),
    "clip_range": (0.0, math.inf, False, "> 0"),
    "ent_coef": (0.0, math.inf, True, ">= 0"),
    "vf_coef": (0.0, math.inf, True, ">= 0"),
    "max_grad_norm": (0.0, math.inf, False, "> 0"),
    "target_kl": (0.0, math.inf, False, "> 0 (or absent: no early stop)"),
}
#: ``ppo`` keys that must be whole numbers >= 1 (SB3 takes 0 and fails mid-training, or divides by it)
PPO_COUNTS = ("n_epochs", "n_steps", "batch_size", "stats_window_size")
#: ``ppo`` keys that must be true or false
PPO_FLAGS = ("normalize_advantage", "use_sde")


def check_ppo_kwargs(ppo: dict[str, Any]) -> None:
    """Raise :class:`ConfigError` for a ``ppo`` key PPO does not take, or one the script sets itself, or a
    number out of its range (:data:`PPO_RANGES`), or layer sizes that are not positive integers."""
    from stable_baselines3 import PPO

    allowed = set(inspect.signature(PPO.__init__).parameters) - {"self", *RESERVED_PPO_KEYS}
    unknown = sorted(set(ppo) - allowed)
    if unknown:
        raise ConfigError(f"ppo: unknown or reserved key(s) {', '.join(unknown)}; "
                          f"allowed: {', '.join(sorted(allowed))}")
    for key, (low, high, low_ok, why) in PPO_RANGES.items():
        value = ppo.get(key)
        if value is not None and not isinstance(value, bool) and isinstance(value, (int, float)):
            inside = (low <= value if low_ok else low < value) and value <= high and math.isfinite(value)
            check_field(inside, f"ppo.{key}", f"must be {why}, got {value!r}")
    for key in (k for k in PPO_COUNTS if k in ppo):
        check_field(_layer_size(ppo[key]), f"ppo.{key}", f"must be an integer >= 1, got {ppo[key]!r}")
    for key in (k for k in PPO_FLAGS if k in ppo):
        check_field(isinstance(ppo[key], bool), f"ppo.{key}", f"must be true or false, got {ppo[key]!r}")
    kwargs = ppo.get("policy_kwargs", {})
    check_field(isinstance(kwargs, dict), "ppo.policy_kwargs", f"must be a mapping, got {kwargs!r}")
    act = kwargs.get("activation_fn")
    if act is not None:
        check_field(act in ACTIVATIONS, "ppo.policy_kwargs.activation_fn", f"must be one of {ACTIVATIONS}, got {act!r}")
    arch = kwargs.get("net_arch")
    if arch is not None:
        extra = sorted(map(str, set(arch) - {"pi", "vf"})) if isinstance(arch, dict) else []
        # SB3 reads only pi and vf (a "v" or "qf" would leave that network with no hidden layer, silently)
        check_field(not extra, "ppo.policy_kwargs.net_arch", f"unknown key(s) {', '.join(extra)}; only pi and vf")
        lists = [arch.get("pi", []), arch.get("vf", [])] if isinstance(arch, dict) else [arch]
        check_field(
            all(isinstance(layers, list) and all(_layer_size(n) for n in layers) for layers in lists),
            "ppo.policy_kwargs.net_arch",
            f"must be a list of layer sizes > 0 (or pi/vf lists of them), got {arch!r}",
        )


def _layer_size(n: Any) -> bool:
    """Whether ``n`` is a layer size: an integer > 0 (not a bool)."""
    return isinstance(n, int) and not isinstance(n, bool) and n > 0
