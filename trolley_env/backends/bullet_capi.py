"""PyBullet's C client API, called from compiled code: a physics step without a Python call per PyBullet call.

pybullet's Python functions are thin wrappers around Bullet's C client API (the ``b3...`` functions, which the
pybullet extension module exports): ``getJointStates`` is ``b3RequestActualStateCommandInit``,
``b3SubmitClientCommandAndWaitStatus`` and one ``b3GetJointState`` per joint; ``setJointMotorControlArray``
with ``TORQUE_CONTROL`` is ``b3JointControlCommandInit2``, one ``b3JointControlSetDesiredForceTorque`` per joint
(at the joint's velocity index) and a submit; ``stepSimulation`` submits ``b3InitStepSimulationCommand``
(pybullet 3.2.7's ``pybullet.c``). Around those calls the Python functions parse arguments and build tuples,
which costs more than the calls themselves. :func:`~trolley_env.backends.compiled_forces.control_period` makes
the same requests in the same order from numba-compiled code, so the physics is the same, bit for bit
(``tests/test_compiled_forces.py`` runs whole episodes both ways). One call differs: ``b3GetJointState`` copies
the joint's whole ``b3JointInfo`` (two 1 kB names among it) to find where its position and rate lie in the
status's state arrays, ``actualStateQ[qIndex]`` and ``actualStateQdot[uIndex]`` (``PhysicsClientC_API.cpp``);
the loop takes the two arrays once per request from ``b3GetStatusActualState`` and reads the same entries,
with the indices ``getJointInfo`` reports (checked against ``getJointStates`` at :func:`connect`). The robots'
measurement after a control period is ``getLinkStates(body, links, computeLinkVelocity=1,
computeForwardKinematics=1)``: the same state request with both flags set, a submit and one ``b3GetLinkState``
per link (:func:`~trolley_env.backends.link_states.measure`, checked against ``getLinkStates`` at :func:`connect`).

The one thing pybullet does not export is the table from its Python client ids to the C client handles (a
static array, ``sPhysicsClients1`` in ``pybullet.c``). Its address comes from the extension's ELF symbol table
(the PyPI wheels keep it), read with pyelftools, at the load address of an exported function. Before any of it
is used, :func:`connect` checks it against the Python API on the live connection: the handle behind the client
id must report the body's joint count and the very joint states ``getJointStates`` reports. When anything is
missing or differs (another platform, a stripped build, another pybullet), :func:`load` or :func:`connect`
returns the reason and the backend keeps the Python calls, with the same results
(``PyBulletBackend.physics_path`` says which runs).

The numba call helpers (``call_*``) take a function's address as their first argument, so compiled code that
uses them holds no address and numba can cache it; the addresses differ from process to process.
"""

from __future__ import annotations

import ctypes
import dataclasses
import functools
from typing import Any

import numpy as np
from elftools.common.exceptions import ELFError
from elftools.elf.elffile import ELFFile
from llvmlite import ir
from numba import types
from numba.extending import intrinsic
from numpy.typing import NDArray

from trolley_env.backends.quiet import pybullet

#: The C functions the compiled loop calls, in the order of :attr:`CApi.functions`.
FUNCTIONS = (
    "b3CanSubmitCommand",
    "b3RequestActualStateCommandInit",
    "b3SubmitClientCommandAndWaitStatus",
    "b3GetStatusType",
    "b3GetStatusActualState",
    "b3JointControlCommandInit2",
    "b3JointControlSetDesiredForceTorque",
    "b3InitStepSimulationCommand",
    "b3GetNumJoints",
    "b3RequestActualStateCommandComputeLinkVelocity",
    "b3RequestActualStateCommandComputeForwardKinematics",
    "b3GetLinkState",
)
F_CAN_SUBMIT, F_STATE_INIT, F_SUBMIT, F_STATUS_TYPE, F_ACTUAL_STATE, F_CONTROL_INIT, F_SET_TORQUE, F_STEP_INIT, \
    F_NUM_JOINTS, F_LINK_VELOCITY, F_FORWARD_KINEMATICS, F_LINK_STATE = range(len(FUNCTIONS))
L_BODY, L_STATE_OK, L_TORQUE_MODE, L_DOFS = range(4)
L_LEADER, L_FOLLOWER = -2, -1  # the measured links: the last two entries
#: doubles in a ``struct b3LinkState`` (``SharedMemoryPublic.h``): world position (3) and orientation (4) of the
#: centre of mass, local inertial position (3) and orientation (4), world link frame position (3) and orientation
#: (4), world linear (3) and angular (3) velocity, world AABB min (3) and max (3).
LINK_STATE_SIZE = 33
#: Offsets in a ``b3LinkState``: the link frame's position and orientation ``(x, y, z, w)``, its linear and
#: angular velocity (the entries 4 to 7 of a ``pybullet.getLinkState`` tuple).
LS_FRAME_POSITION, LS_FRAME_ORIENTATION, LS_LINEAR_VELOCITY, LS_ANGULAR_VELOCITY = 14, 17, 21, 24
#: pybullet's client table (``static b3PhysicsClientHandle sPhysicsClients1[MAX_PHYSICS_CLIENTS]``).
CLIENT_TABLE = "sPhysicsClients1"
#: int64 entries of the loop's scratch buffer: the two array pointers ``b3GetStatusActualState`` writes
#: (``actualStateQ``, ``actualStateQdot``).
POINTERS_SIZE = 2

_ELF_SYMBOL = [("name", "u4"), ("info", "u1"), ("other", "u1"), ("shndx", "u2"), ("value", "u8"), ("size", "u8")]
_STT_OBJECT = 1  # an ELF symbol of a data object


class CApiUnavailable(Exception):
    """PyBullet's C API cannot be reached from compiled code here (the message says why)."""


@dataclasses.dataclass(frozen=True)
class CApi:
    """Where PyBullet's C API lies in this process."""

    functions: NDArray[np.int64]  #: the addresses of :data:`FUNCTIONS`, in that order
    clients: NDArray[np.uint64]  #: a read-only view of pybullet's client table (handles by client id)


@dataclasses.dataclass(frozen=True)
class Connection:
    """One checked PyBullet connection and body, as :func:`~compiled_forces.control_period` takes them."""

    api: CApi
    client_id: int
    #: ``[body, status of a completed joint-state request, TORQUE_CONTROL, velocity index of joint 0, of 1, ...,
    #: position index of joint 0, of 1, ..., the leader's measured link, the follower's]`` (indexed by
    #: :data:`L_BODY`, :data:`L_STATE_OK`, :data:`L_TORQUE_MODE`, :data:`L_DOFS`, :data:`L_LEADER`,
    #: :data:`L_FOLLOWER`; joint ``j``'s position index at ``L_DOFS + n_joints + j``)
    link: NDArray[np.int64]

    def handle(self) -> int:
        """The C client handle behind the client id now (0 once pybullet has disconnected it)."""
        return int(self.api.clients[self.client_id])


def _symbols(path: str, names: tuple[str, ...]) -> dict[str, tuple[int, int, int]]:
    """``name -> (value, size, type)`` of each of ``names`` in the ELF file ``path``'s symbol table."""
    try:
        with open(path, "rb") as fh:
            elf = ELFFile(fh)
            table = elf.get_section_by_name(".symtab")
            if table is None:
                raise CApiUnavailable(f"{path} has no symbol table (a stripped build)")
            strings = elf.get_section(table["sh_link"]).data()
            order = "<" if elf.little_endian else ">"
            rows = np.frombuffer(table.data(), dtype=np.dtype([(k, order + t) for k, t in _ELF_SYMBOL]))
    except (OSError, ELFError) as err:
        raise CApiUnavailable(f"cannot read {path} as ELF: {err}") from None
    found = {}
    for name in names:
        key, offsets = b"\0" + name.encode() + b"\0", []
        at = strings.find(key)
        while at >= 0:
            offsets.append(at + 1)
            at = strings.find(key, at + 1)
        hits = rows[np.isin(rows["name"], offsets) & (rows["value"] != 0)]
        if len(hits) != 1:
            raise CApiUnavailable(f"{path}: {len(hits)} definitions of {name} in its symbol table, not 1")
        found[name] = (int(hits["value"][0]), int(hits["size"][0]), int(hits["info"][0]) & 0xF)
    return found


@functools.cache
def load() -> CApi | str:
    """PyBullet's C API in this process, or why it cannot be reached (looked up once per process, ~10 ms)."""
    path = pybullet.__file__
    if path is None:
        return "pybullet has no file to read its symbols from"
    try:
        library = ctypes.CDLL(path)  # the module already loaded: dlopen returns it
        addresses = [ctypes.cast(getattr(library, name), ctypes.c_void_p).value or 0 for name in FUNCTIONS]
        symbols = _symbols(path, FUNCTIONS + (CLIENT_TABLE,))
    except (OSError, AttributeError) as err:
        return f"pybullet's C API is not exported here: {err}"
    except CApiUnavailable as err:
        return str(err)
    bases = {address - symbols[name][0] for name, address in zip(FUNCTIONS, addresses)}
    value, size, kind = symbols[CLIENT_TABLE]
    if len(bases) != 1 or kind != _STT_OBJECT or size == 0 or size % 8:
        return f"{path}'s symbol table does not match the loaded module ({CLIENT_TABLE}: {size} bytes)"
    table = (ctypes.c_uint64 * (size // 8)).from_address(bases.pop() + value)
    clients = np.ctypeslib.as_array(table)
    clients.flags.writeable = False
    return CApi(np.array(addresses, dtype=np.int64), clients)


def connect(client_id: int, body: int, n_joints: int, links: tuple[int, int]) -> Connection | str:
    """The checked C connection for ``body`` (joints ``0 .. n_joints - 1``, the robots measured at ``links``,
    leader's and follower's) on pybullet client ``client_id``, or why there is none: the handle must report
    ``body``'s joint count, the joint states that ``pybullet.getJointStates`` reports now and the link states
    of ``pybullet.getLinkStates(body, links, 1, 1)``, bit for bit. Reads the state, changes nothing."""
    api = load()
    if isinstance(api, str):
        return api
    if not 0 <= client_id < len(api.clients) or api.clients[client_id] == 0:
        return f"client id {client_id} is not in pybullet's client table"
    handle, f = int(api.clients[client_id]), api.functions
    if pybullet.getNumJoints(body, physicsClientId=client_id) != n_joints or (
        ctypes.CFUNCTYPE(ctypes.c_int, ctypes.c_void_p, ctypes.c_int)(int(f[F_NUM_JOINTS]))(handle, body) != n_joints
    ):
        return f"the C client handle of client {client_id} does not report body {body}'s {n_joints} joints"
    infos = [pybullet.getJointInfo(body, j, physicsClientId=client_id) for j in range(n_joints)]
    qs, dofs = [info[3] for info in infos], [info[4] for info in infos]
    if min(qs + dofs) < 0:
        return f"body {body} has a joint without a position or velocity index (a fixed joint)"
    status, states = _c_joint_states(api, handle, body, qs, dofs)
    if not states:
        return f"the C API's joint-state request for body {body} got no state reply (status type {status})"
    expected = [s[:2] for s in pybullet.getJointStates(body, list(range(n_joints)), physicsClientId=client_id)]
    if states != expected:
        return "joint states read through the C API differ from pybullet.getJointStates"
    python_links = pybullet.getLinkStates(body, list(links), 1, 1, physicsClientId=client_id)
    if _c_link_states(api, handle, body, links) != [[v for part in s[4:8] for v in part] for s in python_links]:
        return "link states read through the C API differ from pybullet.getLinkStates"
    link = np.array([body, status, pybullet.TORQUE_CONTROL, *dofs, *qs, *links], dtype=np.int64)
    return Connection(api, client_id, link)


def _c_link_states(api: CApi, handle: int, body: int, links: tuple[int, int]) -> list[list[float]]:
    """Per link of ``links``: its frame's position (3) and orientation (4) and its linear (3) and angular (3)
    velocity, through the C API's state request with link velocities and forward kinematics, as
    :func:`~trolley_env.backends.link_states.measure` makes it ([] when a call fails)."""
    f, void = api.functions, ctypes.c_void_p
    init = ctypes.CFUNCTYPE(void, void, ctypes.c_int)(int(f[F_STATE_INIT]))
    flag = ctypes.CFUNCTYPE(ctypes.c_int, void, ctypes.c_int)
    submit = ctypes.CFUNCTYPE(void, void, void)(int(f[F_SUBMIT]))
    get_link = ctypes.CFUNCTYPE(ctypes.c_int, void, void, ctypes.c_int, void)(int(f[F_LINK_STATE]))
    command = init(handle, body)
    flag(int(f[F_LINK_VELOCITY]))(command, 1)
    flag(int(f[F_FORWARD_KINEMATICS]))(command, 1)
    status = submit(handle, command)
    rows, buffer = [], (ctypes.c_double * LINK_STATE_SIZE)()
    for index in links:
        if not get_link(handle, status, index, ctypes.addressof(buffer)):
            return []
        rows.append(list(buffer[LS_FRAME_POSITION : LS_ANGULAR_VELOCITY + 3]))
    return rows


def _c_joint_states(
    api: CApi, handle: int, body: int, qs: list[int], dofs: list[int]
) -> tuple[int, list[tuple[float, float]]]:
    """The status type of a joint-state request through the C API and the ``(position, rate)`` of each joint,
    read from the status's state arrays at position indices ``qs`` and velocity indices ``dofs``, as the
    compiled loop reads them."""
    f, void = api.functions, ctypes.c_void_p
    init = ctypes.CFUNCTYPE(void, void, ctypes.c_int)(int(f[F_STATE_INIT]))
    submit = ctypes.CFUNCTYPE(void, void, void)(int(f[F_SUBMIT]))
    status_type = ctypes.CFUNCTYPE(ctypes.c_int, void)(int(f[F_STATUS_TYPE]))
    arrays = ctypes.CFUNCTYPE(ctypes.c_int, *[void] * 8)(int(f[F_ACTUAL_STATE]))
    status = submit(handle, init(handle, body))
    kind = int(status_type(status))
    q, qd = ctypes.POINTER(ctypes.c_double)(), ctypes.POINTER(ctypes.c_double)()
    if not arrays(status, None, None, None, None, ctypes.byref(q), ctypes.byref(qd), None):  # not a state reply
        return kind, []
    return kind, [(float(q[i]), float(qd[u])) for i, u in zip(qs, dofs)]


# --- numba: call a C function at an address ------------------------------------------------------------------
_VOID_P = ir.IntType(8).as_pointer()
_LLVM = {"p": _VOID_P, "i": ir.IntType(32), "d": ir.DoubleType()}
_NUMBA = {"p": types.intp, "i": types.int32, "d": types.float64}


def _codegen(result: str, arguments: str) -> Any:
    """The codegen of a call to a C function ``result f(arguments)`` (``p`` pointer, ``i`` int, ``d`` double)."""

    def codegen(context: Any, builder: Any, signature: Any, values: Any) -> Any:
        c_type = ir.FunctionType(_LLVM[result], [_LLVM[a] for a in arguments])
        function = builder.inttoptr(values[0], c_type.as_pointer())
        args = [builder.inttoptr(v, _VOID_P) if a == "p" else v for a, v in zip(arguments, values[1:])]
        out = builder.call(function, args)
        return builder.ptrtoint(out, ir.IntType(64)) if result == "p" else out

    return codegen


def _signature(result: str, arguments: str) -> Any:
    return _NUMBA[result](types.intp, *[_NUMBA[a] for a in arguments]), _codegen(result, arguments)


@intrinsic
def call_i_p(typingctx: Any, address: Any, a: Any) -> Any:
    """``int f(void*)`` at ``address``."""
    return _signature("i", "p")


@intrinsic
def call_p_p(typingctx: Any, address: Any, a: Any) -> Any:
    """``void* f(void*)`` at ``address``."""
    return _signature("p", "p")


@intrinsic
def call_p_pi(typingctx: Any, address: Any, a: Any, b: Any) -> Any:
    """``void* f(void*, int)`` at ``address``."""
    return _signature("p", "pi")


@intrinsic
def call_p_pp(typingctx: Any, address: Any, a: Any, b: Any) -> Any:
    """``void* f(void*, void*)`` at ``address``."""
    return _signature("p", "pp")


@intrinsic
def call_p_pii(typingctx: Any, address: Any, a: Any, b: Any, c: Any) -> Any:
    """``void* f(void*, int, int)`` at ``address``."""
    return _signature("p", "pii")


@intrinsic
def call_i_pid(typingctx: Any, address: Any, a: Any, b: Any, c: Any) -> Any:
    """``int f(void*, int, double)`` at ``address``."""
    return _signature("i", "pid")


@intrinsic
def call_i_pi(typingctx: Any, address: Any, a: Any, b: Any) -> Any:
    """``int f(void*, int)`` at ``address``."""
    return _signature("i", "pi")


@intrinsic
def call_i_ppip(typingctx: Any, address: Any, a: Any, b: Any, c: Any, d: Any) -> Any:
    """``int f(void*, void*, int, void*)`` at ``address``."""
    return _signature("i", "ppip")


@intrinsic
def call_i_pppppppp(
    typingctx: Any, address: Any, a: Any, b: Any, c: Any, d: Any, e: Any, f: Any, g: Any, h: Any
) -> Any:
    """``int f(void*, void*, void*, void*, void*, void*, void*, void*)`` at ``address``."""
    return _signature("i", "pppppppp")


@intrinsic
def load_f64(typingctx: Any, address: Any, index: Any) -> Any:
    """``((const double*) address)[index]``."""

    def codegen(context: Any, builder: Any, signature: Any, values: Any) -> Any:
        pointer = builder.inttoptr(values[0], ir.DoubleType().as_pointer())
        return builder.load(builder.gep(pointer, [values[1]]))

    return types.float64(types.intp, types.intp), codegen
