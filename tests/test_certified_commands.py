"""The robots move only on certified commands: ``TrolleyQueueReal-v0`` (link ``require_certified``, default
true) refuses a raw action with zero velocity and a ValueError; the shield's and the reference stack's commands
are certified and go through."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import pytest

import trolley_env  # noqa: F401  (registers the envs)
from baselines.policy import ReferencePolicy, load_controller_config
from trolley_env.actions import Command, is_certified
from trolley_env.config import ConfigError, EnvConfig
from trolley_env.real.config import LinkConfig, load_link_config
from trolley_env.wrappers import SafetyShield
from tests.conftest import KinematicBackend
from tests.real_helpers import FakeRobots, free_endpoint, link_for, wait_for_twists

FORWARD = np.array([0.5, 0.0, 0.5, 0.0], np.float32)


def test_the_link_requires_certified_commands_by_default() -> None:
    assert LinkConfig().require_certified is True
    assert load_link_config(None).require_certified is True  # configs/real_robot.yaml, the default
    assert load_link_config({"require_certified": False}).require_certified is False


def test_the_robots_refuse_raw_actions_with_zeros_and_move_on_certified_ones() -> None:
    fake = FakeRobots(link_for(free_endpoint(), require_certified=True))
    env = gym.make("TrolleyQueueReal-v0", scenario="straight", link=fake.link)
    try:
        env.reset(seed=0)
        assert env.unwrapped.requires_certified
        scale = np.array(env.unwrapped.config.limits.command_scale)
        for raw in (FORWARD, Command(FORWARD * scale)):  # normalised, and physical but not certified
            n = len(fake.twists)
            with pytest.raises(ValueError, match=f"only on certified commands.*uncertified {type(raw).__name__}"):
                env.step(raw)
            wait_for_twists(fake, n + 2)
            assert [(t.linear, t.angular) for t in fake.twists[n:]] == [(0.0, 0.0)] * 2  # a stop, nothing else
        n = len(fake.twists)
        _, _, terminated, truncated, info = env.step(Command(FORWARD * scale, certified=True))  # the episode goes on
        assert not (terminated or truncated) and np.array_equal(info["command"], FORWARD * scale)
        wait_for_twists(fake, n + 2)
        assert {t.robot: abs(t.linear) for t in fake.twists[n:]} == {0: pytest.approx(0.3), 1: pytest.approx(0.3)}
        shielded = SafetyShield(env)  # the shield certifies a normalised action
        shielded.reset(seed=0)
        n = len(fake.twists)
        shielded.step(FORWARD)
        wait_for_twists(fake, n + 2)
        moved = {t.robot: abs(t.linear) for t in fake.twists[n:]}
        assert sorted(moved) == [0, 1] and min(moved.values()) > 0.1, moved  # both robots, moving
    finally:
        env.close()
        fake.close()


def test_link_require_certified_false_lets_raw_actions_through() -> None:
    fake = FakeRobots(link_for(free_endpoint(), require_certified=False))
    env = gym.make("TrolleyQueueReal-v0", scenario="straight", link=fake.link)
    try:
        env.reset(seed=0)
        assert not env.unwrapped.requires_certified
        n = len(fake.twists)
        env.step(FORWARD)
        wait_for_twists(fake, n + 2)
        assert {t.robot: abs(t.linear) for t in fake.twists[n:]} == {0: pytest.approx(0.3), 1: pytest.approx(0.3)}
    finally:
        env.close()
        fake.close()


class GatedBackend(KinematicBackend):
    """The kinematic backend, requiring certified commands as the real robots do."""

    requires_certified = True


def test_the_gate_is_the_backends_and_the_reference_stack_passes_it() -> None:
    """The simulation takes raw actions; a backend that requires certification makes the same env refuse them,
    and the reference stack then returns its certified command itself, exactly (no float32 round trip)."""
    plain = gym.make("TrolleyQueue-v0", scenario="straight")
    assert not plain.unwrapped.requires_certified
    plain.close()
    built: list[Any] = []

    def factory(config: EnvConfig, render_mode: str | None) -> GatedBackend:
        built.append(GatedBackend(config, render_mode))
        return built[-1]

    env = gym.make("TrolleyQueue-v0", scenario="straight", backend=factory)
    obs, info = env.reset(seed=0)
    reset_info = info
    with pytest.raises(ValueError, match="GatedBackend moves the robots only on certified commands"):
        env.step(FORWARD)
    assert built[0].commands == []  # nothing applied
    policy = ReferencePolicy.for_env(env)
    policy.reset(info, env)
    for _ in range(5):
        action = policy.act(obs, info)
        assert is_certified(action)
        np.testing.assert_array_equal(action.u, policy.records[-1].u_safe)
        obs, _, terminated, truncated, info = env.step(action)
        assert not (terminated or truncated)
        np.testing.assert_array_equal(built[0].commands[-1], policy.records[-1].u_safe)
    env.close()
    ungated = ReferencePolicy()  # without an env, or on one that takes raw actions: the normalised float32 action
    ungated.reset(reset_info)
    assert ungated.act(obs, info).dtype == np.float32


def _gated_env() -> tuple[gym.Env, list[Any]]:  # type: ignore[type-arg]
    built: list[Any] = []

    def factory(config: EnvConfig, render_mode: str | None) -> GatedBackend:
        built.append(GatedBackend(config, render_mode))
        return built[-1]

    return gym.make("TrolleyQueue-v0", scenario="straight", backend=factory), built


def test_a_filter_without_its_cbf_certifies_nothing() -> None:
    """With the CBF stage off nothing enforces the formation's constraints: the shield's commands are not
    certified (refused: a full-speed split is never applied), and the reference stack refuses such an env."""
    env, built = _gated_env()
    shielded = SafetyShield(env, config={"enable_clf": False, "enable_cbf": False})
    shielded.reset(seed=0)
    with pytest.raises(ValueError, match="only on certified commands.*uncertified Command"):
        shielded.step(np.array([1.0, 0.0, -1.0, 0.0], np.float32))  # the robots driven apart at full speed
    assert built[0].commands == []
    env.close()
    env, _ = _gated_env()
    obs, info = env.reset(seed=0)
    policy = ReferencePolicy.for_env(env, load_controller_config(None).with_modules(cbf=False))
    with pytest.raises(ConfigError, match="without its CBF stage"):
        policy.reset(info, env)
    env.close()


def test_a_certified_command_cannot_be_changed_after_it_was_made() -> None:
    u = np.array([0.1, 0.0, 0.1, 0.0])
    command = Command(u, certified=True)
    u[:] = [0.6, 1.0, -0.6, 1.0]  # the caller's array is not the command's
    np.testing.assert_array_equal(command.u, [0.1, 0.0, 0.1, 0.0])
    with pytest.raises(ValueError, match="read-only"):
        command.u[0] = 0.6
