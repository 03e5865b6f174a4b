"""Resets and make/close cycles leak neither PyBullet connections nor memory."""

from __future__ import annotations

import gc

import gymnasium as gym
import numpy as np
import psutil
import pybullet

import trolley_env  # noqa: F401


def open_connections(upto: int = 64) -> int:
    return sum(pybullet.getConnectionInfo(physicsClientId=i)["isConnected"] for i in range(upto))


def test_make_close_leaks_no_connections() -> None:
    before = open_connections()
    for _ in range(20):
        env = gym.make("TrolleyQueue-v0", scenario="straight")
        env.reset(seed=0)
        assert open_connections() == before + 1
        env.close()
    gc.collect()
    assert open_connections() == before
    env.close()  # closing twice is harmless


def test_thousand_resets_do_not_leak_memory() -> None:
    env = gym.make("TrolleyQueue-v0", scenario="u_turn")
    process = psutil.Process()
    env.reset(seed=0)
    for k in range(50):  # warm up allocator and caches
        env.reset(seed=k)
        env.step(np.zeros(4, np.float32))
    rss_before = process.memory_info().rss
    for k in range(1000):
        env.reset(seed=k)
        env.step(np.zeros(4, np.float32))
    growth_mb = (process.memory_info().rss - rss_before) / 2**20
    env.close()
    assert growth_mb < 20.0, f"RSS grew {growth_mb:.1f} MB over 1000 resets"
