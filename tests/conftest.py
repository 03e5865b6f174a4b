"""Shared test fixtures: a kinematic backend (the unicycle model, no physics), a short scenario file and a fake
robot side for the real-robot link under both link modes."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from numpy.typing import NDArray

from trolley_env import model
from trolley_env.backends.base import Measurement
from trolley_env.config import EnvConfig
from trolley_env.scenarios import Scenario
from tests.real_helpers import FakeRobots, free_endpoint, link_for, subscribe_in_graph


class KinematicBackend:
    """Moves the robots exactly along the Euler model ``x_{k+1} = x + B(x) u dt`` (paper eq. 4).

    For tests of the safety filter on the model it was written for; never a substitute for PyBullet.
    ``commands`` records every command the env sent.
    """

    can_place = True

    def __init__(self, config: EnvConfig, render_mode: str | None = None) -> None:
        self.dt = config.dt
        self.state = np.zeros(6)
        self.time = 0.0
        self.commands: list[NDArray[np.float64]] = []

    def reset(self, scenario: Scenario, start_state: NDArray[np.float64]) -> Measurement:
        self.state = np.array(start_state, dtype=float)
        self.time = 0.0
        self.commands = []
        return Measurement(self.state.copy(), np.zeros(4), 0.0)

    def step(self, command: NDArray[np.float64]) -> Measurement:
        self.commands.append(np.array(command, dtype=float))
        self.state = model.step(self.state, command, self.dt)
        self.time += self.dt
        return Measurement(self.state.copy(), np.array(command, dtype=float), self.time)

    def render(self) -> None:
        return None

    def stop(self) -> None:
        pass

    def close(self) -> None:
        pass


@pytest.fixture
def kinematic_backend() -> Any:
    """A factory for ``gym.make(..., backend=...)`` that keeps the backends it built in ``.built``."""

    class Factory:
        def __init__(self) -> None:
            self.built: list[KinematicBackend] = []

        def __call__(self, config: EnvConfig, render_mode: str | None) -> KinematicBackend:
            backend = KinematicBackend(config, render_mode)
            self.built.append(backend)
            return backend

    return Factory()


@pytest.fixture
def short_scenario(tmp_path: Path) -> Path:
    """A scenario file: a 2 m straight run with one trolley, a few dozen control steps."""
    scenario = tmp_path / "short.yaml"
    scenario.write_text(
        "name: short\ntrolleys: 1\nstart: [0.0, 0.0, 0.0]\ngoal: [2.0, 0.0, 0.0]\n"
        "map:\n  bounds: [-2.0, -2.0, 4.5, 2.0]\n  obstacles: []\n"
    )
    return scenario


@pytest.fixture(params=["bridge", "rmw_zenoh"])
def robots(request: pytest.FixtureRequest) -> Iterator[FakeRobots]:
    """A fake robot side on a free loopback endpoint, once per link mode (under rmw_zenoh with its cmd_vel
    subscriptions in the graph, as the robots' controllers declare them)."""
    fake = FakeRobots(link_for(free_endpoint(), mode=request.param))
    if request.param == "rmw_zenoh":
        subscribe_in_graph(fake)
    yield fake
    fake.close()


_EXIT_STATUS: list[int] = []


def pytest_sessionfinish(session: pytest.Session, exitstatus: int) -> None:
    _EXIT_STATUS.append(int(exitstatus))


@pytest.hookimpl(trylast=True)
def pytest_unconfigure(config: pytest.Config) -> None:
    """End the test process here, after pytest's report, with pytest's exit status, skipping the interpreter's
    finalization: a failed test may leave a Zenoh session open, whose callback threads are not daemons, and the
    interpreter would wait for them for ever after the summary (seen when a change broke the real-robot tests:
    the run hung instead of failing); and native libraries' threads (Zenoh's runtime, torch's, PyBullet's, Ray's)
    can crash the finalization itself: on 2026-12-24 one CI run ended in a segmentation fault after all 1211
    tests had passed, with no traceback (four more runs of the suite that day did not), which failed CI.
    Names the non-daemon threads it leaves behind."""
    import os
    import sys
    import threading

    if not _EXIT_STATUS:  # pytest stopped before the session ran (a usage error): its own exit path
        return
    alive = [t for t in threading.enumerate() if t is not threading.main_thread() and not t.daemon and t.is_alive()]
    if alive:
        names = ", ".join(sorted({t.name for t in alive}))
        print(f"\nconftest: {len(alive)} non-daemon thread(s) still running ({names}): exiting", file=sys.stderr)
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(_EXIT_STATUS[-1])
