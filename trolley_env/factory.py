"""Building the envs by id: ``make_env`` for the CLIs, ``make_real_env`` behind ``TrolleyQueueReal-v0``.

``TrolleyQueue-v0`` and ``TrolleyQueueReal-v0`` are the same :class:`~trolley_env.env.TrolleyQueueEnv`;
they differ only in the backend (PyBullet, or :class:`~trolley_env.real.backend.RealBackend`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import gymnasium as gym

from trolley_env.config import EnvConfig, load_config
from trolley_env.env import TrolleyQueueEnv
from trolley_env.randomization import refuse_physics
from trolley_env.real.config import LinkConfig, load_link_config
from trolley_env.scenarios import RandomHalls, Scenario, scenario_spec

SIM_ID = "TrolleyQueue-v0"
REAL_ID = "TrolleyQueueReal-v0"
ENV_IDS = (SIM_ID, REAL_ID)

LinkSource = str | Path | dict[str, Any] | LinkConfig | None


def make_real_env(
    scenario: str | Path | Scenario | RandomHalls = "straight",
    render_mode: str | None = None,
    config: EnvConfig | dict[str, Any] | str | Path | None = None,
    link: LinkSource = None,
) -> TrolleyQueueEnv:
    """``TrolleyQueueReal-v0``: the env on the real robots (or the emulator) over the Zenoh link.

    ``link`` is a YAML path, a mapping overriding ``configs/real_robot.yaml``, a :class:`LinkConfig`
    or None (the file's defaults). The real robots do not render: ``render_mode`` must be None.
    """
    if render_mode is not None:
        raise ValueError(f"{REAL_ID} does not render (render_mode must be None, got {render_mode!r})")
    link_config = load_link_config(link)  # a bad link config fails before connecting
    env_config = load_config(config)  # and so does an env config the robots cannot run
    refuse_physics(env_config, "RealBackend")

    def backend(env_config: EnvConfig, _render_mode: str | None) -> Any:
        from trolley_env.real.backend import RealBackend

        return RealBackend(env_config, link_config)

    env = TrolleyQueueEnv(scenario=scenario, config=env_config, backend=backend)
    env.metadata = {**env.metadata, "render_modes": []}
    return env


#: what gym.make checks a render mode against
make_real_env.metadata = {"render_modes": []}  # type: ignore[attr-defined]


def make_env(
    env_id: str,
    scenario: str | Path | Scenario | RandomHalls,
    config: EnvConfig | dict[str, Any] | str | Path | None = None,
    link: LinkSource = None,
    render_mode: str | None = None,
    trolleys: int | None = None,
) -> gym.Env[Any, Any]:
    """``gym.make(env_id, ...)`` for a scenario name, file, ``random`` or object, with ``trolleys``
    overriding the scenario's queue length (None: the scenario's). ``link`` only for ``TrolleyQueueReal-v0``.

    Raises:
        ValueError: an unknown ``env_id``, or ``link`` given for the simulation.
    """
    if env_id not in ENV_IDS:
        raise ValueError(f"unknown env id {env_id!r}; one of {list(ENV_IDS)}")
    spec = scenario_spec(scenario, trolleys)
    if env_id == SIM_ID:
        if link is not None:
            raise ValueError(f"link is for {REAL_ID} only, not {SIM_ID}")
        return gym.make(SIM_ID, scenario=spec, config=config, render_mode=render_mode)
    return gym.make(REAL_ID, scenario=spec, config=config, link=link, render_mode=render_mode)
