"""The compiled observation (:func:`trolley_env.observation.fill`) gives the numpy code it replaced, bit for bit.

The reference is that numpy code, kept here as :func:`reference_observation`. Compared on every step of
episodes on the built-ins and random halls, with and without the clearance entries and under
randomization, and on random inputs with entries beyond the bounds and NaNs. Measured tolerance: 0 (the
same IEEE operations in the same order, without fused multiply-adds; ``sin``/``cos`` are the libm calls
numpy's float64 loops make, as ``tests/test_path_kernels.py`` checks).
"""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import numpy as np
import pytest

import trolley_env  # noqa: F401  (registers the envs)
from trolley_env.observation import HEAD, ObservationBuilder, Snapshot, fill
from tests.test_path_kernels import assert_trig_outputs_equal
from trolley_env.tracking import PathProgress, to_frame


def reference_observation(
    builder: ObservationBuilder, snap: Snapshot, velocity: np.ndarray, prev_action: np.ndarray,
    goal: tuple[float, ...], progress: PathProgress,
) -> np.ndarray:
    """``ObservationBuilder.__call__`` before the kernel, without its final cast to float32: numpy into a
    float64 buffer, clipped. The lookahead block is the path kernel's (:meth:`PathProgress.lookahead`, the
    one :func:`fill` reads too), so this reference checks ``fill``'s placing and clipping bit for bit;
    :func:`lookahead_block_is_numpys` checks that block against numpy's frames."""
    cfg, pose, errors, out = builder.config, snap.pose, snap.errors, np.empty(builder.space.shape)
    c, s = math.cos(pose[2]), math.sin(pose[2])
    gx, gy = goal[0] - pose[0], goal[1] - pose[1]
    out[0] = errors.lateral
    out[1] = errors.heading
    out[2] = snap.l_error / cfg.termination.distance_tolerance
    out[3:5] = snap.phi
    out[5:9] = velocity / np.array(cfg.limits.command_scale)
    out[9:13] = prev_action
    out[13] = c * gx + s * gy
    out[14] = -s * gx + c * gy
    out[15] = errors.s / max(progress.path.length, 1e-9)
    k = cfg.observation.lookahead_points
    out[HEAD : HEAD + 4 * k] = progress.lookahead(pose, k, cfg.observation.lookahead_spacing).ravel()
    if cfg.observation.clearance:
        out[HEAD + 4 * k :] = builder.clearance(pose)
    np.maximum(out, builder.space.low.astype(float), out=out)
    np.minimum(out, builder.space.high.astype(float), out=out)
    return out


def lookahead_block_is_numpys(builder: ObservationBuilder, out: np.ndarray, pose: np.ndarray, progress: PathProgress
                              ) -> None:
    """The observation's lookahead entries against numpy's ``to_frame(pose, path.pose_at(s + spacing k))``
    (the path kernels' own reference, test_path_kernels.py), bit for bit where numpy's trig is libm's, else
    within its TRIG_TOL; then clipped as the observation clips them."""
    k, spacing = builder.config.observation.lookahead_points, builder.config.observation.lookahead_spacing
    frames = to_frame(pose, progress.path.pose_at(progress.s + spacing * np.arange(1, k + 1))).ravel()
    low, high = builder.space.low[HEAD : HEAD + 4 * k], builder.space.high[HEAD : HEAD + 4 * k]
    assert_trig_outputs_equal(out[HEAD : HEAD + 4 * k], np.minimum(np.maximum(frames, low), high))


def checked_episode(env: Any, seed: int, steps: int) -> int:
    """Run one episode of smoothed random actions with every observation checked against the reference;
    the number of observations checked."""
    builder = env.unwrapped._observe
    checked = [0]

    class Both:
        """The env's builder, each observation compared with the reference's."""

        def __getattr__(self, name: str) -> Any:
            return getattr(builder, name)

        def __call__(self, *args: Any) -> np.ndarray:
            new, old = builder(*args), reference_observation(builder, *args)
            assert builder._out.tobytes() == old.tobytes(), (builder._out, old)  # float64, before the cast
            assert new.dtype == np.float32 and new.tobytes() == old.astype(np.float32).tobytes()
            lookahead_block_is_numpys(builder, builder._out, args[0].pose, args[4])
            checked[0] += 1
            return new

    env.unwrapped._observe = Both()
    try:
        rng = np.random.default_rng(seed)
        env.reset(seed=seed)
        action = np.array([0.6, 0.0, 0.6, 0.0])
        for _ in range(steps):
            action = np.clip(0.9 * action + 0.1 * rng.uniform(-1.2, 1.2, 4) + [0.04, 0, 0.04, 0], -1.5, 1.5)
            _, _, terminated, truncated, _ = env.step(action.astype(np.float32))
            if terminated or truncated:
                break
    finally:
        env.unwrapped._observe = builder
    return checked[0]


@pytest.mark.parametrize(
    ("scenario", "config"),
    [
        ("u_turn", {}),
        ("right_angle_mirror", {"observation": {"clearance": True}}),
        ("random", {"observation": {"clearance": True}}),
        ("random", {"randomization": {"enabled": True}}),
    ],
)
def test_the_compiled_observation_is_the_numpy_one_on_every_step(scenario: str, config: dict[str, Any]) -> None:
    env = gym.make("TrolleyQueue-v0", scenario=scenario, config=config)
    try:
        checked = sum(checked_episode(env, seed, 150) for seed in range(3))
    finally:
        env.close()
    assert checked >= 3 * 20  # the resets and the steps of three episodes


def test_fill_clips_like_numpy_keeps_nans_and_returns_the_bound_of_a_tie() -> None:
    """Entries beyond the bounds (the velocities, the goal's distance, the path fraction) are clipped as
    np.maximum/np.minimum clip them, a NaN stays a NaN, and an entry equal to a bound becomes the bound (so a
    -0.0 at the lower bound 0.0 of the path fraction reads 0.0, as numpy gives on x86-64)."""
    builder = ObservationBuilder(trolley_env.config.EnvConfig())
    low, high = builder.space.low.astype(float), builder.space.high.astype(float)
    table = np.array([[0.0, 5.0, 10.0], [0.0, 5.0, 10.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.3]])
    rng = np.random.default_rng(5)
    for trial in range(200):
        pose = rng.uniform(-30, 30, 3)
        phi, velocity, prev = rng.uniform(-4, 4, 2), rng.uniform(-20, 20, 4), rng.uniform(-2, 2, 4)
        head = rng.uniform(-30, 30, 4)
        if trial % 10 == 0:
            head[trial % 4] = np.nan
        out = np.empty(builder.space.shape)
        fill(out, low, high, pose, phi, velocity, builder._scale, prev, *rng.uniform(-200, 200, 2), *head,
             table, float(rng.uniform(-1, 12)), 0.5, np.zeros(0))
        raw = np.array([head[0], head[1], head[2], *phi, *(velocity / builder._scale), *prev])
        want = np.minimum(np.maximum(raw, low[:13]), high[:13])
        assert np.array_equal(out[:13], want, equal_nan=True)
        assert out[15] == min(max(head[3], 0.0), 1.0) or (math.isnan(head[3]) and math.isnan(out[15]))
        finite = out[~np.isnan(out)]
        assert np.all(finite >= low[~np.isnan(out)]) and np.all(finite <= high[~np.isnan(out)])
    out = np.empty(builder.space.shape)
    fill(out, low, high, np.zeros(3), np.zeros(2), np.zeros(4), builder._scale, np.zeros(4), 1.0, 0.0,
         0.0, 0.0, 0.0, -0.0, table, 0.0, 0.5, np.zeros(0))
    assert math.copysign(1.0, out[15]) == 1.0  # the tie -0.0 vs the bound 0.0 gives the bound
