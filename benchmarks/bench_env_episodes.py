"""The episodes ``bench_env.py`` times and its timers: the open-loop commands, ``env.step`` over whole episodes,
PyBullet's and the compiled physics loop's share of them, and bare ``stepSimulation`` of the same world (at
rest or gliding). Each function runs inside one tree's worker process; ``bench_env.py``'s docstring says what
each measure means."""

from __future__ import annotations

import hashlib
import time
from typing import Any

import numpy as np


def open_loop_actions(seed: int, steps: int) -> np.ndarray:
    """``(steps, 4)`` float32 actions: smoothed random commands with a forward bias, from ``seed`` alone."""
    rng = np.random.default_rng(seed)
    noise = rng.uniform(-1, 1, (steps, 4))
    action, out = np.array([0.6, 0.0, 0.6, 0.0]), np.empty((steps, 4), dtype=np.float32)
    for i in range(steps):
        action = np.clip(0.9 * action + 0.1 * noise[i] + [0.05, 0, 0.05, 0], -1, 1)
        out[i] = action
    return out


def run_episodes(env: Any, seeds: list[int], max_steps: int) -> dict[str, Any]:
    """Time ``env.step`` (and ``reset`` apart) over one episode per seed, each until its end or ``max_steps``."""
    step_s, cpu_s, reset_s, lengths, digest = 0.0, 0.0, [], [], hashlib.sha256()
    for seed in seeds:
        actions = open_loop_actions(seed, max_steps)
        t0 = time.perf_counter()
        env.reset(seed=seed)
        reset_s.append(time.perf_counter() - t0)
        n = 0
        for action in actions:
            t0, c0 = time.perf_counter(), time.process_time()
            _, _, terminated, truncated, _ = env.step(action)
            step_s += time.perf_counter() - t0
            cpu_s += time.process_time() - c0
            n += 1
            if terminated or truncated:
                break
        lengths.append(n)
        digest.update(actions[:n].tobytes())
    return {
        "steps": sum(lengths),
        "step_s": step_s,
        "step_cpu_s": cpu_s,
        "reset_s": reset_s,
        "episode_steps": lengths,
        "actions": digest.hexdigest()[:16],
    }


def physics_seconds(env: Any, seeds: list[int], max_steps: int) -> float:
    """Seconds spent inside ``pybullet.stepSimulation`` over :func:`run_episodes`' episodes, run again.

    A backend that steps through PyBullet's C API (``c_api``) makes the same calls through pybullet's Python
    functions for this pass (the same episodes bit for bit), so its steps can be timed one by one.
    """
    import pybullet

    step, spent = pybullet.stepSimulation, [0.0]
    clock = time.perf_counter
    backend = env.unwrapped.backend
    c_api = getattr(backend, "c_api", False)

    def timed(client_id: int) -> None:
        t0 = clock()
        step(client_id)
        spent[0] += clock() - t0

    pybullet.stepSimulation, backend.c_api = timed, False
    try:
        run_episodes(env, seeds, max_steps)
    finally:
        pybullet.stepSimulation, backend.c_api = step, c_api
    return spent[0]


def loop_seconds(env: Any, seeds: list[int], max_steps: int) -> float | None:
    """Seconds spent inside the backend's compiled physics loop (``CLoop.run``: PyBullet's calls, the forces,
    the measurement; none of the env's Python) over :func:`run_episodes`' episodes, run again; None when the
    backend does not step through the C API loop."""
    from trolley_env.backends.physics_loop import CLoop  # the new tree's (the old one has no such loop)

    if getattr(env.unwrapped.backend, "physics_path", None) != "c_api":
        return None
    run, spent, clock = CLoop.run, [0.0], time.perf_counter

    def timed(self: Any, *args: Any) -> Any:
        t0 = clock()
        out = run(self, *args)
        spent[0] += clock() - t0
        return out

    CLoop.run = timed  # type: ignore[method-assign]
    try:
        run_episodes(env, seeds, max_steps)
    finally:
        CLoop.run = run  # type: ignore[method-assign]
    return spent[0]


def bare_physics(env: Any, seed: int, steps: int, glide: float = 0.0) -> tuple[float, float, int]:
    """Wall and CPU seconds for ``steps`` bare ``stepSimulation`` calls on the env's world right after
    ``reset(seed)``, at rest or with its base joint (world x) gliding at ``glide`` m/s (the env's force model
    does not run here: it runs only in the env's own steps), and the env's physics steps per env step."""
    env.reset(seed=seed)
    backend = env.unwrapped.backend
    client = backend.client
    if glide:
        client.resetJointState(backend.body, 0, client.getJointState(backend.body, 0)[0], glide)
    step = client.stepSimulation
    t0, c0 = time.perf_counter(), time.process_time()
    for _ in range(steps):
        step()
    return time.perf_counter() - t0, time.process_time() - c0, int(env.unwrapped.config.substeps)
