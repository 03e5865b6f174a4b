"""The compiled path geometry (:mod:`trolley_env.planning.path_kernels`) gives the numpy code it replaced, bit for bit.

The reference is that numpy code: :func:`reference_project` here (``Path.project`` as it was), and the
package's own numpy paths, ``Path.pose_at`` of an array with ``tracking.to_frame`` and ``PathProgress.errors``.
Paths: the planner's, on the built-ins and random halls, and random polylines (sharp turns, yaw wraps,
repeated poses); poses near the path, far from it and beyond its ends. Measured tolerance: 0 (the kernels
repeat the same IEEE operations in the same order, without fused multiply-adds).

The one exception is ``sin`` and ``cos``: the kernels call libm's, as numpy's float64 loops do on AVX2 and
baseline x86-64 (checked here, :func:`numpy_trig_is_libm`); an AVX-512 CPU has numpy loops of its own
(``numpy.lib.introspect.opt_func_info``: ``X86_V4``) that may round differently in the last bit. Where
numpy's ``sin``/``cos`` are not libm's on this CPU, the outputs computed from them (the lateral and heading
errors, the lookahead frames) are compared within :data:`TRIG_TOL` instead: a few ulps of ``sin``
(2.2e-16 each) times lever arms of at most ~100 m, with a margin.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from tests.backend_helpers import bits
from trolley_env import model
from trolley_env.config import EnvConfig
from trolley_env.planning import path_kernels as kernels
from trolley_env.planning.path import Path
from trolley_env.planning.planner import plan
from trolley_env.halls import random_hall
from trolley_env.scenarios import load_scenario
from trolley_env.tracking import PathProgress, to_frame


#: m or rad: how far outputs computed from ``sin``/``cos`` may move when numpy's loops are not libm's
TRIG_TOL = 1e-12


def numpy_trig_is_libm() -> bool:
    """Whether numpy's float64 ``sin`` and ``cos`` give libm's bits here (``math.sin`` calls libm), on the
    array lengths the numpy reference passes (scalars and 1-16 entries) and angles up to a few turns."""
    rng = np.random.default_rng(0)
    for n in range(1, 17):
        x = rng.uniform(-4.0 * math.pi, 4.0 * math.pi, (200, n))
        for f, g in ((np.sin, math.sin), (np.cos, math.cos)):
            if bits(f(x)).tolist() != bits(np.vectorize(g)(x)).tolist() or bits(f(x[0, 0])) != bits(g(x[0, 0])):
                return False
    return True


EXACT_TRIG = numpy_trig_is_libm()


def assert_trig_outputs_equal(got: np.ndarray, expected: np.ndarray) -> None:
    """Bit for bit where numpy's trig is libm's (the kernels' own), else within :data:`TRIG_TOL`."""
    if EXACT_TRIG:
        np.testing.assert_array_equal(bits(got), bits(expected))
    else:
        np.testing.assert_allclose(got, expected, rtol=0.0, atol=TRIG_TOL)


def reference_project(path: Path, xy: np.ndarray, start: int, window: int | None) -> tuple[int, float]:
    """``Path.project`` before the kernel: numpy over the window, ``np.argmin``."""
    last = len(path.poses) - 1
    stop = last if window is None else min(last, start + window)
    start = min(max(start, 0), last - 1)
    stop = max(stop, start + 1)
    ax, ay = path.poses[start:stop, 0], path.poses[start:stop, 1]
    sx, sy = np.diff(path.poses[:, 0])[start:stop], np.diff(path.poses[:, 1])[start:stop]
    seg_sq = np.maximum(sx * sx + sy * sy, 1e-18)
    point = np.asarray(xy, dtype=float)
    rx, ry = point[0] - ax, point[1] - ay
    t = np.minimum(np.maximum((rx * sx + ry * sy) / seg_sq, 0.0), 1.0)
    gx, gy = rx - t * sx, ry - t * sy
    k = int(np.argmin(gx * gx + gy * gy))
    i = start + k
    return i, float(path.s[i] + t[k] * (path.s[i + 1] - path.s[i]))


def random_polyline(rng: np.random.Generator) -> Path:
    """A wandering polyline with sharp turns, yaws across +-pi and a few repeated poses."""
    n = int(rng.integers(2, 200))
    steps = rng.uniform(0.0, 0.3, n - 1) * (rng.uniform(size=n - 1) > 0.05)  # some zero-length segments
    heading = np.cumsum(rng.normal(0.0, 0.4, n - 1)) + rng.uniform(-math.pi, math.pi)
    xy = np.vstack([[0.0, 0.0], np.cumsum(np.column_stack([steps * np.cos(heading), steps * np.sin(heading)]), 0)])
    yaw = (np.concatenate([[heading[0]], heading]) + math.pi) % (2 * math.pi) - math.pi
    return Path.from_poses(np.column_stack([xy, yaw]) + rng.uniform(-20.0, 20.0, 3) * [1, 1, 0])


@pytest.fixture(scope="module")
def paths() -> list[Path]:
    rng = np.random.default_rng(17)
    config = EnvConfig()
    planned = [plan(load_scenario(name), config) for name in ("straight", "right_angle", "u_turn", "u_turn_mirror")]
    planned += [plan(random_hall(rng, 5), config) for _ in range(3)]
    return planned + [random_polyline(rng) for _ in range(40)]


def probe_poses(rng: np.random.Generator, path: Path, count: int) -> np.ndarray:
    """Poses near the path (most), far from it, and beyond both ends."""
    s = rng.uniform(-2.0, path.length + 2.0, count)
    base = path.pose_at(s)
    spread = rng.choice([0.05, 0.5, 5.0], (count, 1))
    return base + rng.normal(size=(count, 3)) * spread * [1.0, 1.0, 1.0]


def test_project_is_the_numpy_projection(paths: list[Path]) -> None:
    rng = np.random.default_rng(1)
    checked = 0
    for path in paths:
        for pose in probe_poses(rng, path, 60):
            start, window = int(rng.integers(-5, len(path.poses) + 5)), [None, 1, 70, 1000][int(rng.integers(4))]
            expected = reference_project(path, pose[:2], start, window)
            index, s = path.project(pose[:2], start, window)
            assert index == expected[0]
            assert bits(s) == bits(expected[1])
            checked += 1
    assert checked == 60 * len(paths)


def test_pose_at_is_np_interp(paths: list[Path]) -> None:
    rng = np.random.default_rng(2)
    for path in paths:
        s = np.concatenate([rng.uniform(-1.0, path.length + 1.0, 50), path.s[:: max(1, len(path.s) // 10)], [0.0,
                            path.length]])
        expected = path.pose_at(s)  # numpy: np.interp and wrap_angle of arrays
        got = np.array([kernels.pose_at(path.table, float(v)) for v in s])
        np.testing.assert_array_equal(bits(got), bits(expected))
        one_at_a_time = np.array([path.pose_at(float(v)) for v in s])  # Path.pose_at of one float: the kernel
        np.testing.assert_array_equal(bits(one_at_a_time), bits(expected))


def test_progress_update_and_lookahead_are_the_numpy_errors_and_frames(paths: list[Path]) -> None:
    rng = np.random.default_rng(3)
    for path in paths:
        progress = PathProgress(path)
        for pose in probe_poses(rng, path, 40):
            errors = progress.update(pose)
            assert (errors.index, bits(errors.s)) == (progress.index, bits(progress.s))
            expected = progress.errors(pose)  # Path.pose_at of one s (checked above), np.sin, np.cos, wrap_angle
            assert_trig_outputs_equal(np.array([errors.lateral, errors.heading]),
                                      np.array([expected.lateral, expected.heading]))
            count, spacing = int(rng.integers(1, 8)), float(rng.uniform(0.1, 1.0))
            reference = to_frame(pose, path.pose_at(progress.s + spacing * np.arange(1, count + 1)))
            assert_trig_outputs_equal(progress.lookahead(pose, count, spacing), reference)


def test_follow_is_the_models_geometry_and_update_bit_for_bit(paths: list[Path]) -> None:
    """``PathProgress.follow(state)`` (one compiled call) against its reference, :func:`model.pose_angles_distance`
    then :meth:`PathProgress.update`: exact on any CPU (the geometry's atan2 and hypot are libm's in both, the
    errors the same :func:`path_kernels.track`), on states near the path, far, beyond its ends, at any yaw."""
    rng = np.random.default_rng(4)
    checked = 0
    for path in paths:
        followed, updated = PathProgress(path), PathProgress(path)
        for pose in probe_poses(rng, path, 40):
            length = float(rng.choice([1e-6, 0.5, 1.98, 2.4, 40.0]))
            state = model.state_from_pose(pose, length) + rng.normal(0.0, [0.02, 0.02, 2.0] * 2)  # yaws beyond pi
            geometry, errors = followed.follow(state)
            pose_ref, phi_ref, length_ref = model.pose_angles_distance(state)
            expected = updated.update(pose_ref)
            assert bits(geometry[:6]).tolist() == bits(np.concatenate([pose_ref, phi_ref, [length_ref]])).tolist()
            assert (errors.index, bits(errors.s), bits(errors.lateral), bits(errors.heading)) == (
                expected.index, bits(expected.s), bits(expected.lateral), bits(expected.heading))
            assert (followed.index, bits(followed.s)) == (updated.index, bits(updated.s))
            assert bits(geometry[6:]).tolist() == bits(np.array([errors.s, errors.lateral, errors.heading])).tolist()
            checked += 1
    assert checked == 40 * len(paths)
    with pytest.raises(ValueError, match="shape \\(6,\\)"):
        PathProgress(paths[0]).follow(np.zeros(5))


def test_numpys_trig_is_libms_on_avx2_and_baseline_cpus() -> None:
    """What the bit-for-bit comparisons rest on: on a CPU whose numpy float64 sin/cos loop is AVX2 or the
    baseline (the project's AMD EPYC, and CI's second run with NPY_DISABLE_CPU_FEATURES=X86_V3), numpy's
    sin and cos are libm's. On AVX-512 numpy has its own loops and the comparisons above use TRIG_TOL."""
    from numpy.lib.introspect import opt_func_info

    loops = {info["current"] for f in opt_func_info(func_name="^(sin|cos)$", signature="^d").values()
             for info in f.values()}
    if all(loop == "X86_V3" or loop.startswith("baseline(X86") for loop in loops):
        assert EXACT_TRIG, loops


def test_the_kernels_keep_numpys_nan() -> None:
    path = Path.from_poses(np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [2.0, 0.0, 0.0]]))
    for xy in ([np.nan, 0.0], [0.5, np.nan]):
        assert path.project(np.array(xy), 0, None)[0] == reference_project(path, np.array(xy), 0, None)[0]
