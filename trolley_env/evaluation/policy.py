"""What the evaluation layer drives: the :class:`Policy` protocol, and policies named by an import path.

A policy is any object with ``reset(info, env)`` (called after every ``env.reset``, with the reset info and
the env) and ``act(obs, info) -> action`` (the env's action: a normalised ``(4,)`` array, or a
:class:`~trolley_env.actions.Command`). Nothing here knows any particular policy. Optional members, read when
present:

* ``name`` (str): the policy's label in figures (default: its class name);
* ``wrap_env(env) -> env``: the env stack the policy drives (e.g. the PPO policy inside its
  :class:`~trolley_env.wrappers.SafetyShield`); default: the env as it is;
* ``safety_config``: the :class:`~trolley_env.safety.SafetyConfig` of a filter inside the policy itself
  (the reference stack's); a shield in the env stack is found on its own;
* ``episode_records() -> dict[str, ndarray]``: per-step records of the episode just run, ``(T, ...)``
  (``u_nominal``, the policy's command before any filter; stage timings ``*_ms``; residuals);
* ``episode_counts() -> dict[str, int]``: event counts of that episode (fallbacks, infeasibilities).

A sweep file names each policy by an *entry point*, as Gymnasium's registry names envs: ``"module:attr"``
(``attr`` may be dotted), a callable that takes the policy's keyword arguments and returns a policy, e.g.
``baselines.policy:load`` (the reference stack) or ``agents.policy:load`` (a PPO run folder). An entry point
that takes an ``env_config`` argument gets the world's :class:`~trolley_env.config.EnvConfig`. An entry point
may carry a ``definition_files(folder) -> list[Path]`` attribute: the files of a folder it is given that define
the policy (a PPO run folder's model, normalisation and configs, not the evaluations written beside them);
a sweep fingerprints those (:func:`definition_files`). The evaluation layer imports the entry point's module
by its name, only when it checks a sweep file's arguments against it, builds or fingerprints the policy, so it
depends on no policy package.
"""

from __future__ import annotations

import importlib
import inspect
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import gymnasium as gym

from trolley_env.config import ConfigError, EnvConfig


@runtime_checkable
class Policy(Protocol):
    """Anything the evaluation layer can drive (module docstring)."""

    def reset(self, info: Mapping[str, Any], env: gym.Env[Any, Any]) -> None:
        """Start an episode: called after every ``env.reset``, with its ``info`` (the path, the scenario) and
        the env (the stack its ``wrap_env`` made, when the policy has one)."""
        ...

    def act(self, obs: Any, info: Mapping[str, Any]) -> Any:
        """The action for ``obs`` and the last ``info``: a normalised ``(4,)`` array or a
        :class:`~trolley_env.actions.Command`."""
        ...


def policy_name(policy: Any) -> str:
    """The policy's ``name``, else its class name."""
    return str(getattr(policy, "name", type(policy).__name__))


def wrap_env(policy: Any, env: gym.Env[Any, Any]) -> gym.Env[Any, Any]:
    """The env stack ``policy`` drives: ``policy.wrap_env(env)`` when it has one, else ``env``."""
    wrap = getattr(policy, "wrap_env", None)
    return env if wrap is None else wrap(env)


def load_entry_point(path: str) -> Callable[..., Any]:
    """The callable named by ``"module:attr"`` (``attr`` may be dotted).

    Raises:
        ConfigError: a malformed path, a module that does not import, or no such attribute, named.
    """
    module_name, sep, attr = path.partition(":")
    if not sep or not module_name or not attr:
        raise ConfigError(f"entry_point: {path!r} is not 'module:attr' (e.g. 'baselines.policy:load')")
    try:
        target: Any = importlib.import_module(module_name)
    except ImportError as err:
        raise ConfigError(f"entry_point {path!r}: cannot import {module_name!r}: {err}") from None
    for part in attr.split("."):
        if not hasattr(target, part):
            raise ConfigError(f"entry_point {path!r}: {module_name!r} has no {attr!r}")
        target = getattr(target, part)
    if not callable(target):
        raise ConfigError(f"entry_point {path!r}: {attr!r} is not callable")
    return target  # type: ignore[no-any-return]


def definition_files(path: str, folder: Path) -> list[Path]:
    """The files of ``folder`` (a keyword argument's value) that define the policy of the entry point ``path``,
    sorted: what the entry point's ``definition_files`` attribute names, if it has one, else every file
    directly in ``folder``.

    Raises:
        ConfigError: a bad entry point (:func:`load_entry_point`).
    """
    named = getattr(load_entry_point(path), "definition_files", None)
    files = named(folder) if callable(named) else [p for p in folder.iterdir() if p.is_file()]
    return sorted(files)


def check_kwargs(path: str, kwargs: Mapping[str, Any]) -> None:
    """Raise :class:`ConfigError` if the entry point ``path`` does not take one of ``kwargs``' keys (strict;
    an entry point with ``**kwargs`` takes any), or if ``kwargs`` sets ``env_config`` (the sweep's condition)."""
    if "env_config" in kwargs:
        raise ConfigError("kwargs: env_config is the world's (the sweep's condition) and cannot be set here")
    params = inspect.signature(load_entry_point(path)).parameters
    if any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params.values()):
        return
    unknown = sorted(set(kwargs) - set(params))
    if unknown:
        allowed = sorted(set(params) - {"env_config"})
        raise ConfigError(f"kwargs: {path} takes no {', '.join(unknown)} (it takes {', '.join(allowed) or 'nothing'})")


def build_policy(path: str, kwargs: Mapping[str, Any], env_config: EnvConfig | None = None) -> Any:
    """The policy of the entry point ``path`` called with ``kwargs`` (and ``env_config`` if it takes one).

    Raises:
        ConfigError: a bad entry point or keyword argument; whatever the entry point raises.
        TypeError: the result has no ``reset``/``act`` (not a :class:`Policy`).
    """
    check_kwargs(path, kwargs)
    entry = load_entry_point(path)
    extra = {"env_config": env_config} if "env_config" in inspect.signature(entry).parameters else {}
    policy = entry(**kwargs, **extra)
    if not isinstance(policy, Policy):
        raise TypeError(f"entry_point {path!r} returned {type(policy).__name__}, which has no reset(info, env)/act(obs, info)")
    return policy
