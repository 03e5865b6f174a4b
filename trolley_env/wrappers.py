"""``SafetyShield``: the paper's DT-CLF + CBF filter around any policy's actions; ``ScenarioMix``: one of
several scenarios per reset.

::

    env = SafetyShield(gym.make("TrolleyQueue-v0", scenario="random"), penalty=0.5)
    obs, info = env.reset(seed=0)
    obs, reward, terminated, truncated, info = env.step(policy(obs))
    info["shield"]["intervened"], info["shield"]["u_safe"]

Each step the shield scales the policy's normalised action to a physical command ``u_nominal``
(clipped to the limits, as the env would), filters it with :func:`trolley_env.safety.certify`, the same
filter as the reference stack, on the state of the last ``info["state"]`` (never the observation, so the
shield works under ``VecNormalize``, inside SB3 vector envs and around the real-robot env), and steps
the env with :class:`~trolley_env.actions.Command` ``(u_safe, certified=True)``: the certified float64 command reaches the
backend exactly. The policy keeps its own action (SB3 stores what it sampled); put ``Monitor`` *outside*
the shield so it logs the penalized reward.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
from collections.abc import Mapping, Sequence
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np
from numpy.typing import NDArray

from trolley_env import model
from trolley_env.actions import Command
from trolley_env.safety import CommandPipeline, SafetyConfig, SafetyReport, certify
from trolley_env.safety.env_step import ShieldConfigSource, shield_config_for
from trolley_env.scenarios import Scenario, reset_options, scenario_spec


def shield_config(source: ShieldConfigSource, env: gym.Env[Any, Any]) -> SafetyConfig:
    """The shield's :class:`SafetyConfig`: ``dt`` and the limits from ``env``'s config, the rest from ``source``.

    The one defaults rule: the packaged ``configs/shield.yaml`` (the paper's parameters with the centralized
    CBF and gamma 3, measured there) is the default, and a mapping or a YAML file of :class:`SafetyConfig`
    fields overrides its keys; None is the file itself; a :class:`SafetyConfig` is used with the env's ``dt``
    and limits. Strict: an unknown key is a :class:`ConfigError` naming it.
    ``dt``, ``v_max`` and ``w_max`` always follow the env, whatever the source: a filter on another period
    would certify the wrong step, and one with wider limits would certify commands the env then clips into
    commands nobody certified. A mapping or file may not set them; a :class:`SafetyConfig` whose values
    differ gets the env's, with a warning naming them.
    """
    env_config = getattr(env.unwrapped, "config", None)
    if env_config is None:
        raise TypeError(f"SafetyShield needs a TrolleyQueue env (with .config), got {env.unwrapped!r}")
    return shield_config_for(source, env_config)


def appended_space(box: gym.spaces.Box, bound: float) -> gym.spaces.Box:
    """``box`` with 4 entries in ``[-bound, bound]`` appended: a wrapper's extra observation entries."""
    return gym.spaces.Box(
        np.concatenate([box.low, np.full(4, -bound, np.float32)]),
        np.concatenate([box.high, np.full(4, bound, np.float32)]),
        dtype=np.float32,
    )


def flag_clipped(info: dict[str, Any], action: Any) -> None:
    """Set ``info["action_clipped"]`` when ``action`` (the policy's, finite) lies outside [-1, 1], keeping a flag
    the env below raised: a wrapper that clips the action itself hands the env an in-range one."""
    info["action_clipped"] = bool(info.get("action_clipped", False) or np.any(np.abs(np.asarray(action, float)) > 1.0))


def correction_space(box: gym.spaces.Box) -> gym.spaces.Box:
    """``box`` with the 4 entries of :class:`SafetyShield`'s ``observe_correction`` appended: the last
    step's ``(u_safe - u_nominal) / limits``, each in [-2, 2]."""
    return appended_space(box, 2.0)


class SafetyShield(
    gym.Wrapper[NDArray[np.float32], NDArray[np.float32], NDArray[np.float32], NDArray[np.float32]],
    gym.utils.RecordConstructorArgs,
):
    """Filters every action through the DT-CLF and the CBF before the env applies it (module docstring).

    Args:
        env: a ``TrolleyQueue-v0`` or ``TrolleyQueueReal-v0`` env (any wrappers around it must pass the
            :class:`~trolley_env.actions.Command` action through unchanged, e.g. ``gym.make``'s own).
        config: the filter's parameters (see :func:`shield_config`): DT-CLF and CBF on/off
            (``enable_clf``, ``enable_cbf``), ``mode`` centralized/decentralized, and ``split_fallback``,
            what the decentralized CBF does when one robot's share is infeasible while the constraints
            together are not (default: solve the centralized QP for that step).
        penalty: the reward loses ``penalty * correction^2`` (``info["reward_terms"]["shield"]``), with
            ``correction`` the L2 norm of ``u_safe - u_nominal`` in normalised action units.
        observe_correction: append the last step's ``(u_safe - u_nominal) / limits`` ``(4,)`` (zeros after
            reset, clipped to +-2) to the observation, so a policy can learn what the shield does to it.

    ``info["shield"]`` on every step:

    | key | meaning |
    |---|---|
    | ``intervened`` | the filter changed the (clipped) command |
    | ``u_nominal``, ``u_safe`` | ``(4,)`` physical commands before and after the filter (m/s, rad/s) |
    | ``correction`` | ``|u_safe - u_nominal|`` over the limits (normalised units) |
    | ``clf_active``, ``cbf_active`` | the DT-CLF changed the command; ``(2,)`` CBF rows binding |
    | ``cbf_changed`` | the CBF stage changed the command |
    | ``feasible`` | both stages could meet their constraints |
    | ``infeasible`` | ``[]`` or the reasons: ``clf``, ``cbf_split`` (a robot's share, resolved by the
      ``split_fallback``), ``cbf_constraint`` (the CBF rows cannot be met together: least violating) |
    | ``events`` | the same, as an episode's summary counts them: :attr:`~trolley_env.safety.SafetyReport.events` |
    | ``clf_satisfied``, ``cbf_satisfied`` | the conditions hold for ``u_safe`` on the model |

    At the episode's end it also has ``episode_intervention_rate`` (share of steps with an intervention),
    ``episode_cbf_rate`` (share of steps the CBF stage changed the command; the DT-CLF corrects by
    millimetres per second whenever ``e^2`` does not halve (``|e|`` shrinking by ``sqrt(1 - c)``), so it is active on most steps of
    a moving system) and ``episode_mean_correction``. Reset info has ``info["shield"]`` with the config used.
    """

    def __init__(
        self,
        env: gym.Env[Any, Any],
        config: ShieldConfigSource = None,
        penalty: float = 0.0,
        observe_correction: bool = False,
    ) -> None:
        gym.utils.RecordConstructorArgs.__init__(
            self, config=config, penalty=penalty, observe_correction=observe_correction
        )
        gym.Wrapper.__init__(self, env)
        if not (isinstance(penalty, (int, float)) and math.isfinite(penalty) and penalty >= 0):
            raise ValueError(f"penalty must be a finite number >= 0, got {penalty!r}")
        self.safety_config = shield_config(config, env)
        self.penalty = float(penalty)
        self.observe_correction = bool(observe_correction)
        if self.observe_correction:  # the last step's u_safe - u_nominal over the limits, appended
            self.observation_space = correction_space(env.observation_space)
        self._scale = np.array(env.unwrapped.config.limits.command_scale)
        self._state: NDArray[np.float64] | None = None
        self._l_ref = 0.0
        self._steps = 0
        self._interventions = 0
        self._cbf_interventions = 0
        self._correction_sum = 0.0
        #: The last step's :class:`~trolley_env.safety.SafetyReport` (None before the first step).
        self.last_report: SafetyReport | None = None
        self._pipeline = CommandPipeline(self.safety_config)  # the commands sent, for the robust filter

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[NDArray[np.float32], dict[str, Any]]:
        """Reset the env below and the shield's episode counters; ``info["shield"]`` holds its config."""
        obs, info = self.env.reset(seed=seed, options=options)
        self._take_state(info)
        self._l_ref = float(self.env.unwrapped.reference_distance)
        self._steps = self._interventions = self._cbf_interventions = 0
        self._correction_sum = 0.0
        self.last_report = None
        self._pipeline.clear()
        info["shield"] = {"config": dataclasses.asdict(self.safety_config), "penalty": self.penalty}
        return self._observation(obs, np.zeros(4)), info

    def certify(self, action: NDArray[np.float32]) -> tuple[NDArray[np.float64], NDArray[np.float64], SafetyReport]:
        """``(u_nominal, u_safe, report)`` for a normalised ``action`` (4,) at the current state, without stepping.

        Raises:
            RuntimeError: before :meth:`reset`.
            ValueError: ``action`` is not 4 finite numbers.
        """
        if self._state is None:
            raise RuntimeError("call reset() before step()")
        a = model.finite_vector(action, 4, "action [v0, w0, v1, w1]")
        u_nominal = np.clip(a, -1.0, 1.0) * self._scale
        u_safe, report = certify(self._state, u_nominal, self._l_ref, self.safety_config, self._pipeline.commands)
        return u_nominal, u_safe, report

    def step(
        self, action: NDArray[np.float32]
    ) -> tuple[NDArray[np.float32], SupportsFloat, bool, bool, dict[str, Any]]:
        """Certify ``action`` and step the env with the safe command; ``info["shield"]`` says what changed. An
        error but a refused action's ``ValueError`` (a Ctrl-C in the QP, say) stops the robots and latches the env."""
        with ends_on_error(self.env, passing=(ValueError,)):
            try:
                u_nominal, u_safe, report = self.certify(action)
            except ValueError:
                self.env.unwrapped.halt()  # type: ignore[attr-defined]  # a bad action stops the robots
                if self._state is not None:  # zeros are what the robots now hold: the robust prediction replays them
                    self._pipeline.push(np.zeros(4))
                raise
            # certified only when the CBF ran: with it off nothing enforced the formation's constraints
            certified = self.safety_config.enable_cbf
            stepped = self.env.step(Command(u_safe, certified=certified))
        with ends_on_error(self.env):  # the command went out: whatever fails now ends the episode
            return self._reported(action, u_nominal, u_safe, report, *stepped)

    def _reported(
        self,
        action: NDArray[np.float32],
        u_nominal: NDArray[np.float64],
        u_safe: NDArray[np.float64],
        report: SafetyReport,
        obs: NDArray[np.float32],
        reward: SupportsFloat,
        terminated: bool,
        truncated: bool,
        info: dict[str, Any],
    ) -> tuple[NDArray[np.float32], SupportsFloat, bool, bool, dict[str, Any]]:
        """:meth:`step`'s result once the env has stepped on ``u_safe``: the shield's info, penalty, observation."""
        flag_clipped(info, action)  # clipped to [-1, 1] here, before the filter (the env only sees u_safe)
        self._pipeline.push(info.get("command", u_safe))  # what the env applied (clamped to its limits)
        self._take_state(info)
        self.last_report = report
        correction = float(np.linalg.norm((u_safe - u_nominal) / self._scale))
        self._steps += 1
        self._interventions += int(report.intervened)
        cbf_changed = bool(np.any(report.u_safe != report.u_clf))
        self._cbf_interventions += int(cbf_changed)
        self._correction_sum += correction
        infeasible = [] if report.clf_feasible else ["clf"]
        if report.cbf_infeasibility:
            infeasible.append(f"cbf_{report.cbf_infeasibility}")
        shield: dict[str, Any] = {
            "intervened": report.intervened,
            "u_nominal": u_nominal,
            "u_safe": u_safe.copy(),
            "correction": correction,
            "clf_active": report.clf_active,
            "cbf_active": np.array(report.cbf_active),
            "cbf_changed": cbf_changed,
            "feasible": report.clf_feasible and report.cbf_feasible,
            "infeasible": infeasible,
            "events": report.events,
            "clf_satisfied": report.clf_satisfied,
            "cbf_satisfied": report.cbf_satisfied,
        }
        if terminated or truncated:  # a wrapper's end too (a TimeLimit below): the robots stop, the env latches
            end_env_episode(self.env, truncated)
            shield["episode_intervention_rate"] = self._interventions / self._steps
            shield["episode_cbf_rate"] = self._cbf_interventions / self._steps
            shield["episode_mean_correction"] = self._correction_sum / self._steps
        info["shield"] = shield
        penalty = -self.penalty * correction**2
        info["reward_terms"] = {**info.get("reward_terms", {}), "shield": penalty}
        obs = self._observation(obs, (u_safe - u_nominal) / self._scale)
        return obs, float(reward) + penalty, terminated, truncated, info

    def _observation(self, obs: NDArray[np.float32], correction: NDArray[np.float64]) -> NDArray[np.float32]:
        """``obs``, with the correction ``(4,)`` (normalised units) appended when the shield observes it."""
        if not self.observe_correction:
            return obs
        return np.concatenate([obs, np.clip(correction, -2.0, 2.0)]).astype(np.float32)

    def _take_state(self, info: Mapping[str, Any]) -> None:
        if "state" not in info:
            raise KeyError("SafetyShield needs info['state'] from the env it wraps")
        self._state = np.asarray(info["state"], dtype=float)


class EpisodeEnd(gym.Wrapper[Any, Any, Any, Any], gym.utils.RecordConstructorArgs):
    """Ends the env's episode (:meth:`~trolley_env.env.TrolleyQueueEnv.end_episode`: the robots stopped, ``step()``
    latched until ``reset()``) at every end passed up from below it, a wrapper's too.

    ``gym.make`` puts it outermost on both registered envs (``additional_wrappers``), outside gymnasium's
    ``TimeLimit`` of ``max_episode_steps=N``, whose truncation the env itself never sees: without it a further
    ``step()`` would drive the robots on. The env's own ends are already latched (their reason is kept).
    """

    def __init__(self, env: gym.Env[Any, Any]) -> None:
        gym.utils.RecordConstructorArgs.__init__(self)
        gym.Wrapper.__init__(self, env)

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        with ends_on_error(self.env, passing=(ValueError,)):
            obs, reward, terminated, truncated, info = self.env.step(action)
            if terminated or truncated:
                end_env_episode(self.env, truncated)
        return obs, reward, terminated, truncated, info


def end_env_episode(env: gym.Env[Any, Any], truncated: bool) -> None:
    """End the episode of the env under ``env`` (``end_episode``: the robots stopped, ``step()`` latched) for an
    end a wrapper passed up; an env without ``end_episode`` is left as it is."""
    _end_episode(env, f"ended by a wrapper: {'truncated' if truncated else 'terminated'}")


def _end_episode(env: gym.Env[Any, Any], reason: str) -> None:
    """``end_episode(reason)`` of the env under ``env``, if it has one."""
    end = getattr(env.unwrapped, "end_episode", None)
    if end is not None:
        end(reason)


def ends_on_error(
    env: gym.Env[Any, Any], passing: tuple[type[BaseException], ...] = (), reason: str | None = None
) -> _EndsOnError:
    """A wrapper's step or reset inside it: any exception but those ``passing`` (a step's ``ValueError``: an
    action refused before anything moved, the episode goes on) ends the episode of the env under ``env``
    (``end_episode``: the robots stopped, ``step()`` latched until ``reset()``, with ``reason``, by default
    ``interrupted by`` the exception's type) before it goes on up, as an error inside the env's own step does: a
    ``KeyboardInterrupt`` in a wrapper's bookkeeping must not leave the robots on their command with the
    episode steppable. An episode that has ended already is left as it is."""
    return _EndsOnError(env, passing, reason)


class _EndsOnError:
    """:func:`ends_on_error`'s context manager (a class: a few times cheaper per step than a generator's)."""

    __slots__ = ("env", "passing", "reason")

    def __init__(self, env: gym.Env[Any, Any], passing: tuple[type[BaseException], ...], reason: str | None) -> None:
        self.env, self.passing, self.reason = env, passing, reason

    def __enter__(self) -> None:
        return None

    def __exit__(self, kind: type[BaseException] | None, err: BaseException | None, tb: Any) -> bool:
        if err is not None and not isinstance(err, self.passing):
            with contextlib.suppress(Exception):  # err is what the caller must see
                _end_episode(self.env, self.reason or f"interrupted by {type(err).__name__}")
        return False  # the exception goes on up


#: the spawn key of :class:`ScenarioMix`'s stream of a reset seed (the env's ``np_random`` is the seed's root stream)
MIX_STREAM = 0x5CE


class ScenarioMix(gym.Wrapper[Any, Any, Any, Any], gym.utils.RecordConstructorArgs):
    """Draws one of ``scenarios`` uniformly at every reset, from its own RNG (seeded by ``reset(seed=...)``, on a
    stream independent of the env's ``np_random`` of the same seed: the same generator would tie the draw to the
    env's first draws, e.g. a random hall's trolley count to the scenario drawn).

    ``set_scenarios`` switches the set (a curriculum stage); a single scenario is set once and kept.
    ``seeded_resets`` records every reset that received a seed, as ``(seed, scenario drawn)`` (a training
    worker has one: its first reset, from ``TrainConfig.worker_seeds``; later ones continue its RNGs).

    With ``seed_step`` ``k >= 1`` a reset without a seed after one with seed ``s`` resets with ``s + k``, then
    ``s + 2 k``, ...: episode ``i`` after ``reset(seed=s)`` is the episode of seed ``s + i k`` whatever the
    episodes before it did (the held-out evaluation: under randomization the per-step noise draws from the
    env's RNG, so continuing the stream would make later halls depend on the policy). ``k`` envs seeded
    ``s, s + 1, ..., s + k - 1`` drive the episodes ``s, s + 1, ...`` by turns. ``seed_step = 0`` (the
    default): later resets continue the RNG streams.
    """

    def __init__(self, env: gym.Env[Any, Any], scenarios: Sequence[str], seed_step: int = 0) -> None:
        gym.utils.RecordConstructorArgs.__init__(self, scenarios=list(scenarios), seed_step=seed_step)
        gym.Wrapper.__init__(self, env)
        if seed_step < 0:
            raise ValueError(f"ScenarioMix seed_step must be >= 0, got {seed_step}")
        self._rng = np.random.default_rng()
        self.seeded_resets: list[tuple[int, Scenario | None]] = []
        self.seed_step = int(seed_step)
        self._next_seed: int | None = None
        self.set_scenarios(scenarios)

    def set_scenarios(self, scenarios: Sequence[str]) -> None:
        """Use ``scenarios`` (names as in :func:`scenario_spec`) from the next reset on."""
        if not scenarios:
            raise ValueError("ScenarioMix needs at least one scenario")
        self._specs = [scenario_spec(s) for s in scenarios]
        self.scenarios = tuple(scenarios)  #: the names drawn from, as given (the curriculum's current stage)
        self._switch = True

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, dict[str, Any]]:
        """Draw the episode's scenario and reset the env with it (class docstring). A reset that raises, here or
        in the env, leaves the env latched with its robots stopped, as the env's own failed reset does.

        Raises:
            ValueError: ``seed`` is not a non-negative integer or None, or ``options`` not a mapping or None.
        """
        with ends_on_error(self.env, reason="the last reset() failed"):  # the env's own failed reset's reason
            if seed is not None and not (isinstance(seed, (int, np.integer)) and not isinstance(seed, bool)
                                         and seed >= 0):
                raise ValueError(f"reset seed must be a non-negative integer or None, got {seed!r}")
            return self._reset(None if seed is None else int(seed), reset_options(options))

    def _reset(self, seed: int | None, options: dict[str, Any]) -> tuple[Any, dict[str, Any]]:
        if seed is None and self._next_seed is not None:
            seed = self._next_seed
        if seed is not None:  # a stream of its own: np.random.default_rng(seed) would replay the env's draws
            self._rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(MIX_STREAM,)))
            self._next_seed = seed + self.seed_step if self.seed_step else None
        if "scenario" not in options and (self._switch or len(self._specs) > 1):
            options["scenario"] = self._specs[int(self._rng.integers(len(self._specs)))]
            self._switch = False
        obs, info = self.env.reset(seed=seed, options=options)
        if seed is not None:
            self.seeded_resets.append((seed, info.get("scenario")))
        return obs, info
