"""The safety filter's config for an env: the one defaults rule (the packaged ``configs/shield.yaml`` under a
mapping's or a file's keys) with the env's control period and command limits, checked before any env is built.

The shield (:class:`~trolley_env.wrappers.SafetyShield`) takes it for its env; a training config checks its
shield section with it as it loads.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from pathlib import Path as FilePath
from typing import Any

import gymnasium as gym

from trolley_env.config import ConfigError, EnvConfig, default_config_file, from_dict, layered_data
from trolley_env.safety.config import SafetyConfig, check_band

ShieldConfigSource = SafetyConfig | Mapping[str, Any] | str | FilePath | None
#: SafetyConfig fields that follow the env (its control period and command limits), never a shield config
ENV_STEP_FIELDS = ("dt", "v_max", "w_max")


def default_shield_path() -> FilePath:
    """The packaged ``configs/shield.yaml``."""
    return FilePath(default_config_file("shield.yaml"))


def shield_config_for(source: ShieldConfigSource, env_config: EnvConfig) -> SafetyConfig:
    """The shield's :class:`SafetyConfig` for an env of ``env_config``
    (:func:`trolley_env.wrappers.shield_config`, which takes the env), before any env is built."""
    if isinstance(source, SafetyConfig):
        limit = env_config.termination.angle_limit_deg
        return check_band(_with_env_step(source, env_config), limit, "the SafetyConfig")
    data, where = layered_data(source, default_shield_path(), "shield config", ENV_STEP_FIELDS,
                               "they follow the env: its control period and command limits")
    env_step = {k: getattr(SafetyConfig.from_env(env_config), k) for k in ENV_STEP_FIELDS}
    try:
        config = from_dict(SafetyConfig, {**data, **env_step}, unlisted=ENV_STEP_FIELDS)
    except ConfigError as err:
        raise ConfigError(f"{where}: {err}") from None
    return check_band(config, env_config.termination.angle_limit_deg, where)


def _with_env_step(config: SafetyConfig, env_config: Any) -> SafetyConfig:
    """``config`` with the env's ``dt`` (s) and command limits (m/s, rad/s); warns about each one it changes."""
    env_values = {k: getattr(SafetyConfig.from_env(env_config), k) for k in ENV_STEP_FIELDS}
    changed = {k: v for k, v in env_values.items() if getattr(config, k) != v}
    if not changed:
        return config
    gym.logger.warn(
        "SafetyShield: the SafetyConfig's "
        + ", ".join(f"{k}={getattr(config, k)!r}" for k in changed)
        + " differ from the env's; the shield uses the env's "
        + ", ".join(f"{k}={v!r}" for k, v in changed.items())
    )
    return dataclasses.replace(config, **changed)
