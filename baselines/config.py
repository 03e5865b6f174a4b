"""The reference controller stack's settings: ``configs/controller.yaml`` as a :class:`ControllerConfig`,
loaded strictly by the one defaults rule, and fitted to an env (:meth:`ControllerConfig.for_env`)."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from baselines.mpc_problem import MpcConfig
from trolley_env.config import EnvConfig, default_config_file, load_layered
from trolley_env.safety import SafetyConfig, check_band


@dataclass(frozen=True)
class ControllerConfig:
    """Settings of the whole stack: the MPC tracker and the safety filter (``configs/controller.yaml``).

    ``dt`` and the command limits of both parts come from the environment (:meth:`for_env`).
    """

    mpc: MpcConfig = field(default_factory=MpcConfig)
    safety: SafetyConfig = field(default_factory=SafetyConfig)

    def for_env(self, env_config: EnvConfig) -> ControllerConfig:
        """This config fitted to an env: its ``dt``; the MPC's limits capped, the filter's set to the env's."""
        lim = env_config.limits
        mpc = dataclasses.replace(
            self.mpc, dt=env_config.dt, v_max=min(self.mpc.v_max, lim.v_max), w_max=min(self.mpc.w_max, lim.w_max)
        )
        safety = dataclasses.replace(self.safety, dt=env_config.dt, v_max=lim.v_max, w_max=lim.w_max)
        check_band(safety, env_config.termination.angle_limit_deg, "controller config: safety")
        return ControllerConfig(mpc=mpc, safety=safety)

    def with_modules(
        self,
        clf: bool | None = None,
        cbf: bool | None = None,
        centralized: bool | None = None,
        robust: bool | None = None,
    ) -> ControllerConfig:
        """A copy with the DT-CLF / CBF stages switched on or off, or the CBF mode or variant changed
        (``robust``: the robust CBF of :mod:`trolley_env.safety`, False: the paper's; None: keep)."""
        changes: dict[str, Any] = {}
        if robust is not None:
            changes["cbf"] = "robust" if robust else "paper"
        if clf is not None:
            changes["enable_clf"] = bool(clf)
        if cbf is not None:
            changes["enable_cbf"] = bool(cbf)
        if centralized is not None:
            changes["mode"] = "centralized" if centralized else "decentralized"
        return dataclasses.replace(self, safety=dataclasses.replace(self.safety, **changes))


def default_controller_path() -> Path:
    """The packaged ``configs/controller.yaml``."""
    return Path(default_config_file("controller.yaml"))


#: Keys a controller mapping or file may not set: :meth:`ControllerConfig.for_env` takes them from the env
#: (a lower ``mpc.v_max`` or ``mpc.w_max`` is a tuning choice, capped there, and allowed).
ENV_FIXED = ("mpc.dt", "safety.dt", "safety.v_max", "safety.w_max")


def load_controller_config(
    source: str | Path | Mapping[str, Any] | ControllerConfig | None = None,
) -> ControllerConfig:
    """A :class:`ControllerConfig`: ``configs/controller.yaml`` (the defaults) with a mapping's or a YAML
    file's keys over it (nested sections key by key), or a config as it is.

    Raises:
        ConfigError: unknown key, wrong type or invalid value, named by its dotted path; a key the env sets
            (:data:`ENV_FIXED`).
    """
    return load_layered(ControllerConfig, source, default_controller_path(), "controller config", ENV_FIXED,
                        "the env's control period and command limits are the stack's: ControllerConfig.for_env")
