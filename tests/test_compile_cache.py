"""The compiled kernels on any CPU, from a fresh process: silent, the same bits, no fused multiply-adds.

Two fresh processes with empty numba caches, side by side (the host CPU and ``NUMBA_CPU_NAME=generic``):
make, reset, step and close print nothing on stdout; the generic compile's forces, clearances, path
geometry and observations equal the host compile's bit for bit (and this process's, maybe cached, code); the compiled code
has no fused multiply-adds or fast-math flags. (The episodes and forces against the reference:
``tests/test_compiled_forces.py``.)
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from tests.backend_helpers import bits, random_state
from trolley_env.backends import compiled_forces as cf
from trolley_env.backends import link_states
from trolley_env.backends import pybullet_scene as scene
from trolley_env.backends.physics_loop import CONTACT_SLACK, CompiledQueueDynamics
from trolley_env.backends.queue_dynamics import ChainGeometry
from trolley_env.config import EnvConfig
from trolley_env.observation import ObservationBuilder, fill
from trolley_env.planning import path_kernels
from trolley_env.planning.planner import plan
from trolley_env.scenarios import load_scenario

REPO = Path(__file__).resolve().parents[1]

FRESH_PROCESS = """
import json, sys, warnings
import numpy as np
import gymnasium as gym
import trolley_env
from tests.test_compile_cache import step_kernel_signatures
env = gym.make("TrolleyQueue-v0", scenario="u_turn")
made = step_kernel_signatures()
env.reset(seed=0)
for _ in range(3):
    env.step(np.full(4, 0.3, np.float32))
json.dump({"made": made, "stepped": step_kernel_signatures()}, open(sys.argv[1] + ".signatures.json", "w"))
env.close()
from tests.test_compile_cache import kernel_outputs, code_report
np.save(sys.argv[1] + ".npy", kernel_outputs())
with warnings.catch_warnings():
    warnings.simplefilter("ignore")
    json.dump(code_report(), open(sys.argv[1] + ".json", "w"))
"""


def step_kernel_signatures() -> dict[str, list[str]]:
    """The compiled (or cache-loaded) signatures of the kernels every reset and step calls."""
    kernels = {name: getattr(path_kernels, name) for name in ("track", "lookahead", "pose_at", "project")}
    return {name: [str(sig) for sig in f.signatures] for name, f in {**kernels, "fill": fill}.items()}


def kernel_outputs() -> np.ndarray:
    """The kernels' results on seeded random states: forces (every N), then clearances on u_turn's map."""
    out = []
    config = EnvConfig()
    rng = np.random.default_rng(2024)
    for n in (1, 3, 5, 8):
        dynamics = CompiledQueueDynamics(config, ChainGeometry.build(n, config.trolley.length))
        dynamics.reset(np.zeros(n + 4))
        dynamics.set_command(np.array([0.5, -0.7, 0.4, 0.9]))
        footprints = scene.footprints(load_scenario("u_turn").map)
        for _ in range(300):
            q, qd = random_state(rng, n)
            joint = np.empty(2 * (n + 4))
            joint[0::2], joint[1::2] = q, qd
            near = cf.substep(joint, dynamics.params, dynamics.state, dynamics.tau, footprints, CONTACT_SLACK)
            bound = cf.clearance(q, dynamics.params, footprints, -math.inf)
            out.append(np.concatenate([dynamics.tau, dynamics.state, [near, bound]]))
    path = plan(load_scenario("u_turn"), config)  # and the env's compiled path geometry
    lookahead = np.empty((5, 4))
    for pose in path.pose_at(rng.uniform(-1.0, path.length + 1.0, 300)) + rng.normal(size=(300, 3)) * 0.3:
        start = int(rng.integers(0, len(path.poses)))
        tracked = path_kernels.track(path.table, path.segments, pose, start, min(start + 70, len(path.poses) - 1))
        path_kernels.lookahead(lookahead, path.table, pose, tracked[1], 0.5)
        out.append(np.concatenate([tracked, lookahead.ravel()]))
    builder = ObservationBuilder(config)  # and the env's compiled observation
    low, high, obs = builder.space.low.astype(float), builder.space.high.astype(float), np.empty(builder.space.shape)
    for pose in path.pose_at(rng.uniform(0.0, path.length, 100)) + rng.normal(size=(100, 3)) * 0.3:
        fill(obs, low, high, pose, rng.normal(size=2), rng.normal(size=4), builder._scale, rng.uniform(-1, 1, 4),
             *rng.uniform(-10, 10, 2), *rng.normal(size=4), path.table, float(rng.uniform(0, path.length)), 0.5,
             np.zeros(0))
        out.append(obs.copy())
    return np.concatenate(out)


def code_report() -> dict[str, int]:
    """Counts in the host compile's assembly and LLVM IR of the per-step kernel, the C API loop that inlines
    it, the robots' measurement, the env's path kernels and its observation (a fresh compile: numba cannot inspect code it loaded from its cache)."""
    import re

    counts = {"multiplies": 0, "fused": 0, "fast_flags": 0, "fma_intrinsics": 0}
    for function in (cf.substep, cf.control_period, link_states.measure, path_kernels.track, path_kernels.lookahead,
                     fill):
        signature = function.signatures[0]
        asm, ir = function.inspect_asm(signature), function.inspect_llvm(signature)
        # x86-64: (v)mulsd/(v)mulpd and the vfmadd/vfnmsub families; aarch64: fmul and fmadd/fmsub/fnmadd/
        # fnmsub (scalar), fmla/fmls (vector)
        counts["multiplies"] += len(re.findall(r"\b(?:v?mul[sp]d|fmul)\b", asm))
        counts["fused"] += len(re.findall(r"\b(?:v?f(?:n)?m(?:add|sub)\w*|fml[as])\b", asm))
        counts["fast_flags"] += len(
            re.findall(r"= f(?:add|sub|mul|div|neg) (?:fast|contract|reassoc|nnan|ninf|nsz|arcp|afn)\b", ir)
        )
        counts["fma_intrinsics"] += len(re.findall(r"llvm\.(?:fma|fmuladd)\.", ir))
    return counts


@pytest.fixture(scope="module")
def fresh_runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, dict[str, Any]]:
    """Two fresh processes with empty compile caches, side by side: the host CPU and NUMBA_CPU_NAME=generic."""
    root = tmp_path_factory.mktemp("fresh")
    started = {}
    for target in ("host", "generic"):
        env = {k: v for k, v in os.environ.items() if not k.startswith("NUMBA_")}
        env["NUMBA_CACHE_DIR"] = str(root / f"cache_{target}")
        if target == "generic":
            env["NUMBA_CPU_NAME"] = "generic"
        command = [sys.executable, "-c", FRESH_PROCESS, str(root / target)]
        started[target] = subprocess.Popen(command, cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    runs = {}
    for target, process in started.items():
        stdout, stderr = process.communicate(timeout=600)
        assert process.returncode == 0, stderr.decode()[-3000:]
        runs[target] = {"stdout": stdout, "values": np.load(root / f"{target}.npy"),
                        "code": json.loads((root / f"{target}.json").read_text()),
                        "signatures": json.loads((root / f"{target}.signatures.json").read_text())}
    return runs


def test_fresh_process_without_a_cache_compiles_silently(fresh_runs: dict[str, dict[str, Any]]) -> None:
    """make, reset, step, close in a process whose NUMBA_CACHE_DIR is empty: nothing on stdout."""
    for target, run in fresh_runs.items():
        assert run["stdout"] == b"", (target, run["stdout"][:500])


def test_making_the_env_loads_the_kernels_its_episodes_call(fresh_runs: dict[str, dict[str, Any]]) -> None:
    """gym.make compiles (or loads) the path and observation kernels with the argument types an episode passes,
    so the first reset and steps load nothing more: on the real robots the first period is not spent there."""
    for target, run in fresh_runs.items():
        made, stepped = run["signatures"]["made"], run["signatures"]["stepped"]
        assert all(len(sigs) == 1 for sigs in made.values()) and stepped == made, (target, made, stepped)


def test_generic_cpu_compile_equals_the_host_compile_bit_for_bit(fresh_runs: dict[str, dict[str, Any]]) -> None:
    host, generic = fresh_runs["host"]["values"], fresh_runs["generic"]["values"]
    np.testing.assert_array_equal(bits(generic), bits(host))
    np.testing.assert_array_equal(bits(kernel_outputs()), bits(host))  # and this process's (maybe cached) code


def test_compiled_code_has_no_fused_multiply_adds_or_fast_math(fresh_runs: dict[str, dict[str, Any]]) -> None:
    """No contraction or reassociation: what makes results depend on the CPU (the host here has FMA if
    ``/proc/cpuinfo`` says so; the generic target has none, and gives the same bits anyway)."""
    for target, run in fresh_runs.items():
        code = run["code"]
        assert code["multiplies"] > 50, (target, code)  # the inspection saw the kernel
        assert code["fused"] == code["fast_flags"] == code["fma_intrinsics"] == 0, (target, code)


def test_without_a_cache_location_the_kernels_compile_and_say_so_once() -> None:
    """Where numba finds no cache location (here: functions without a source file, as when every cache
    directory is read-only) the kernels still compile and run, and one RuntimeWarning (stderr, never stdout)
    says that each process will compile again and how to give it a cache."""
    import warnings

    from trolley_env import compiled

    namespace: dict[str, Any] = {}
    exec("def f(x):\n    return x + 1.0\n\ndef g(x):\n    return x * 2.0\n", namespace)
    compiled._warn_uncached.cache_clear()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        f, g = compiled.jit(namespace["f"]), compiled.jit(namespace["g"])
    assert (f(1.0), g(2.0)) == (2.0, 4.0)
    messages = [str(w.message) for w in caught if issubclass(w.category, RuntimeWarning)]
    assert len(messages) == 1 and "NUMBA_CACHE_DIR" in messages[0], messages
