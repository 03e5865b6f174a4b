"""PyBullet's C API from compiled code: found in this process, checked against the Python API before use,
and when it cannot be reached, the backend says why and keeps pybullet's Python calls (the same physics:
``tests/test_compiled_forces.py`` compares whole episodes both ways, bit for bit)."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pybullet
import pytest

from trolley_env import model
from trolley_env.backends import bullet_capi
from trolley_env.backends.base import BackendError
from trolley_env.backends.pybullet_sim import PyBulletBackend
from trolley_env.backends.queue_dynamics import JOINT_YAW0
from trolley_env.config import EnvConfig
from trolley_env.scenarios import load_scenario


def reset(backend: PyBulletBackend, name: str = "straight") -> None:
    scenario = load_scenario(name)
    backend.reset(scenario, model.state_from_pose(scenario.start, model.reference_distance(scenario.trolleys)))


def measured_links(backend: PyBulletBackend) -> tuple[int, int]:
    """The links the backend measures the robots at (leader's, follower's)."""
    assert backend._geometry is not None
    return JOINT_YAW0, backend._geometry.hinge1


def test_the_c_api_is_found_in_this_process() -> None:
    api = bullet_capi.load()
    assert isinstance(api, bullet_capi.CApi), api
    assert len(api.functions) == len(bullet_capi.FUNCTIONS) and np.all(api.functions != 0)
    assert len(api.clients) == 1024  # pybullet.c's MAX_PHYSICS_CLIENTS
    assert not api.clients.flags.writeable


def test_the_client_table_follows_pybullets_connections() -> None:
    api = bullet_capi.load()
    assert isinstance(api, bullet_capi.CApi)
    client = pybullet.connect(pybullet.DIRECT)
    assert api.clients[client] != 0
    pybullet.disconnect(client)
    assert api.clients[client] == 0


def test_connect_checks_the_body_against_the_python_api() -> None:
    backend = PyBulletBackend(EnvConfig())
    try:
        reset(backend)
        n = pybullet.getNumJoints(backend.body, physicsClientId=backend._cid)
        links = measured_links(backend)
        connection = bullet_capi.connect(backend._cid, backend.body, n, links)
        assert isinstance(connection, bullet_capi.Connection), connection
        assert connection.link[bullet_capi.L_TORQUE_MODE] == pybullet.TORQUE_CONTROL
        assert (connection.link[bullet_capi.L_LEADER], connection.link[bullet_capi.L_FOLLOWER]) == links
        infos = [pybullet.getJointInfo(backend.body, j, physicsClientId=backend._cid) for j in range(n)]
        # the velocity indices (torques, rates), then the position indices: where b3GetJointState reads
        assert connection.link[bullet_capi.L_DOFS : -2].tolist() == [i[4] for i in infos] + [i[3] for i in infos]
        assert "joints" in bullet_capi.connect(backend._cid, backend.body, n + 1, links)
        assert "not in pybullet's client table" in bullet_capi.connect(1023, backend.body, n, links)
    finally:
        backend.close()


def test_connect_checks_the_link_states_against_the_python_api(monkeypatch: pytest.MonkeyPatch) -> None:
    """The C API's link states are pybullet.getLinkStates' own; a reader that differs is refused, naming it."""
    backend = PyBulletBackend(EnvConfig())
    try:
        reset(backend)
        for _ in range(5):  # moving: velocities and a turned frame, not the zeros of a world at rest
            backend.step(np.array([0.4, 0.5, 0.4, 0.3]))
        n, links = pybullet.getNumJoints(backend.body, physicsClientId=backend._cid), measured_links(backend)
        api = bullet_capi.load()
        assert isinstance(api, bullet_capi.CApi)
        rows = bullet_capi._c_link_states(api, int(api.clients[backend._cid]), backend.body, links)
        python = pybullet.getLinkStates(backend.body, list(links), 1, 1, physicsClientId=backend._cid)
        assert rows == [[v for part in state[4:8] for v in part] for state in python]
        assert all(any(v != 0.0 for v in row[7:]) for row in rows)  # both robots move
        monkeypatch.setattr(bullet_capi, "_c_link_states", lambda *args: [])
        reason = bullet_capi.connect(backend._cid, backend.body, n, links)
        assert reason == "link states read through the C API differ from pybullet.getLinkStates"
    finally:
        backend.close()


def test_connect_names_a_joint_state_request_without_a_state_reply(monkeypatch: pytest.MonkeyPatch) -> None:
    """A server that answers the C API's joint-state request with anything but a state reply is refused with
    its own reason, not as states that differ from the Python API's."""
    backend = PyBulletBackend(EnvConfig())
    try:
        reset(backend)
        n = pybullet.getNumJoints(backend.body, physicsClientId=backend._cid)
        monkeypatch.setattr(bullet_capi, "_c_joint_states", lambda *args: (17, []))
        reason = bullet_capi.connect(backend._cid, backend.body, n, measured_links(backend))
        assert reason == f"the C API's joint-state request for body {backend.body} got no state reply (status type 17)"
    finally:
        backend.close()


def test_a_file_without_elf_symbols_names_itself(tmp_path: Path) -> None:
    fake = tmp_path / "pybullet.so"
    fake.write_bytes(b"not an ELF file")
    with pytest.raises(bullet_capi.CApiUnavailable, match="pybullet.so"):
        bullet_capi._symbols(str(fake), ("b3CanSubmitCommand",))


def test_without_the_c_api_the_backend_says_why_and_keeps_the_python_calls(
    monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    monkeypatch.setattr(bullet_capi, "connect", lambda *args: "no symbols here")
    backend = PyBulletBackend(EnvConfig())
    try:
        with caplog.at_level(logging.INFO, logger="trolley_env.backends.pybullet_sim"):
            reset(backend)
        assert backend.physics_path == "python_calls"
        assert backend.c_api_unavailable == "no symbols here"
        assert "no symbols here" in caplog.text
        backend.step(np.array([0.3, 0.0, 0.3, 0.0]))
    finally:
        backend.close()


def test_a_connection_pybullet_dropped_fails_as_pybullet_would() -> None:
    backend = PyBulletBackend(EnvConfig())
    try:
        reset(backend)
        assert backend.physics_path == "c_api"
        pybullet.disconnect(backend._cid)  # behind the backend's back
        with pytest.raises(BackendError, match="Not connected to physics server"):
            backend.step(np.array([0.3, 0.0, 0.3, 0.0]))
    finally:
        backend.close()
