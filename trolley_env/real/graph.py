"""rmw_zenoh's ROS graph: the liveliness tokens of this side's entities, and reading the robots' ones.

ROS 2 nodes on ``rmw_zenoh`` discover each other through Zenoh liveliness tokens under the admin
space ``@ros2_lv`` (``rmw_zenoh_cpp/src/detail/liveliness_utils.cpp``): one token per node and one
per publisher or subscription, each alive while its session is. Their key is

``@ros2_lv/<domain>/<session zid>/<node id>/<entity id>/<kind>/<enclave>/<namespace>/<node name>``
``[/<topic>/<dds type>/<type hash>/<qos>]``

with ``kind`` ``NN`` (node), ``MP`` (publisher) or ``MS`` (subscription), every ``/`` inside a name
replaced by ``%`` (so ``/robot0/cmd_vel`` is ``%robot0%cmd_vel``, the root namespace ``%``), and the
QoS written by :func:`qos_string` as the differences from rmw_zenoh's default profile (reliable,
volatile, keep last 42; deadline, lifespan and liveliness lease infinite, liveliness automatic):
``::,:,:,:,,`` is that profile itself. The tokens carry the QoS each entity really uses (see the
profiles below). Each entity's GID is the XXH3-128 of its key (:func:`~trolley_env.real.wire.entity_gid`),
which is also the ``publisher_gid`` in its messages' attachments.

With the tokens, ``ros2 topic list`` and ``ros2 topic info -v`` on the robots show the env's
``cmd_vel`` publishers and ``pose`` subscriptions; reading the robots' tokens (:func:`read_graph`)
tells whether a robot subscribes to each ``cmd_vel`` topic with the type and type hash the env
publishes, and whether any node subscribes with another one (:func:`require_cmd_vel_subscribers`): with
another hash (another ROS distribution) the keys never match and no command arrives, silently. Under the
bridge (``zenoh-bridge-ros2dds``) there is no such graph: :class:`GraphTokens` declares nothing.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import zenoh

from trolley_env.backends.base import BackendError
from trolley_env.real.config import RMW_ZENOH_DISTROS, LinkConfig
from trolley_env.real.qos import Qos, parse_qos, qos_string
from trolley_env.real.wire import dds_type_name, distros_with_hash, entity_gid, type_hash

ADMIN_SPACE = "@ros2_lv"
NODE, PUBLISHER, SUBSCRIPTION = "NN", "MP", "MS"
#: the default security enclave
ROOT_ENCLAVE = "/"
#: the node names of the ROS 2 command line (ros2cli's ``_ros2cli_<pid>``, e.g. ``ros2 topic echo``): never a robot
CLI_NODE_PREFIX = "_ros2cli"

def mangle(name: str) -> str:
    """A ROS name as one key chunk: every ``/`` becomes ``%`` (``/robot0/cmd_vel`` -> ``%robot0%cmd_vel``)."""
    return name.replace("/", "%")


def token_key(
    link: LinkConfig,
    zid: str,
    node_name: str,
    entity_id: int,
    kind: str,
    topic: str | None = None,
    msgtype: str | None = None,
    qos: Qos | None = None,
) -> str:
    """The liveliness key of one entity of node ``node_name`` (node id 0) in session ``zid``.

    Args:
        link: the link (domain id, namespace, ROS distribution for the type hash).
        zid: the Zenoh session id (hex string, ``str(session.zid())``).
        node_name: the ROS node name, e.g. ``trolley_env``.
        entity_id: 0 for the node itself, then 1, 2, ... per publisher or subscription.
        kind: ``NN``, ``MP`` or ``MS``.
        topic: the topic without namespace (``robot0/cmd_vel``); required unless ``kind`` is ``NN``.
        msgtype: the message type (``geometry_msgs/msg/TwistStamped``); required unless ``kind`` is ``NN``.
        qos: the QoS the entity really uses; required unless ``kind`` is ``NN``.
    """
    if kind not in (NODE, PUBLISHER, SUBSCRIPTION):
        raise ValueError(f"entity kind must be {NODE}, {PUBLISHER} or {SUBSCRIPTION}, got {kind!r}")
    namespace = "/" + link.namespace.strip("/") if link.namespace.strip("/") else "/"
    parts = [ADMIN_SPACE, str(link.domain_id), zid, "0", str(entity_id), kind]
    parts += [mangle(ROOT_ENCLAVE), mangle(namespace), node_name]
    if kind != NODE:
        if topic is None or msgtype is None or qos is None:
            raise ValueError(f"a {kind} token needs its topic, message type and QoS")
        parts += [mangle("/" + link.topic(topic)), dds_type_name(msgtype), type_hash(msgtype, link.ros_distro)]
        parts.append(qos_string(qos))
    return "/".join(parts)


class GraphTokens:
    """The liveliness tokens of one ROS node on ``session`` (none unless ``link.mode`` is ``rmw_zenoh``).

    Declare the node at construction, then :meth:`publisher` and :meth:`subscription` per topic;
    :meth:`undeclare` (or closing the session) takes them all back out of the ROS graph.
    """

    def __init__(self, session: zenoh.Session, link: LinkConfig, node_name: str) -> None:
        self.link, self.node_name = link, node_name
        self.enabled = link.mode == "rmw_zenoh"
        self._session, self._zid = session, str(session.zid())
        self._tokens: list[zenoh.LivelinessToken] = []
        self.keys: list[str] = []  #: the declared keys, node first
        self._declare(NODE)

    def _declare(
        self, kind: str, topic: str | None = None, msgtype: str | None = None, qos: Qos | None = None
    ) -> bytes | None:
        if not self.enabled:
            return None
        key = token_key(self.link, self._zid, self.node_name, len(self.keys), kind, topic, msgtype, qos)
        self._tokens.append(self._session.liveliness().declare_token(key))
        self.keys.append(key)
        return entity_gid(key)

    def publisher(self, topic: str, msgtype: str, qos: Qos) -> bytes | None:
        """Announce a publisher of ``topic`` (without namespace); its GID (None under the bridge)."""
        return self._declare(PUBLISHER, topic, msgtype, qos)

    def subscription(self, topic: str, msgtype: str, qos: Qos) -> bytes | None:
        """Announce a subscription to ``topic`` (without namespace); its GID (None under the bridge)."""
        return self._declare(SUBSCRIPTION, topic, msgtype, qos)

    def undeclare(self) -> None:
        """Withdraw every token (idempotent)."""
        tokens, self._tokens = self._tokens, []
        for token in tokens:
            token.undeclare()


# ---------------------------------------------------------------------------- reading the graph
@dataclass(frozen=True)
class Entity:
    """One token of the ROS graph: a node, or a publisher or subscription of a node (names demangled)."""

    key: str
    zid: str
    node_id: str
    kind: str
    namespace: str
    node_name: str
    topic: str | None = None  #: e.g. ``/robot0/cmd_vel``
    dds_type: str | None = None  #: e.g. ``geometry_msgs::msg::dds_::TwistStamped_``
    type_hash: str | None = None  #: ``RIHS01_<64 hex>`` or ``TypeHashNotSupported``
    qos: Qos | None = None

    @property
    def node(self) -> str:
        """The node's fully qualified name, e.g. ``/robot0/diff_drive_controller``."""
        return self.namespace.rstrip("/") + "/" + self.node_name

    @property
    def msgtype(self) -> str | None:
        """The ROS message type, e.g. ``geometry_msgs/msg/TwistStamped``."""
        if self.dds_type is None:
            return None
        package, kind, _, name = self.dds_type.split("::", 3)
        return f"{package}/{kind}/{name.removesuffix('_')}"


def parse_token(key: str) -> Entity | None:
    """The :class:`Entity` of a liveliness key; None for keys rmw_zenoh would refuse (wrong shape).

    A token may go on after its mandatory chunks (9 for a node, 13 for a publisher or subscription): rmw_zenoh
    from Lyrical (0.10) and Rolling 0.12 on adds ``backends:<name>:<metadata>;...`` for message types with
    ``Buffer`` fields (``KeyexprIndex::Backends`` in its ``liveliness_utils.cpp``, whose ``Entity::make`` reads
    the mandatory chunks of any token and refuses only fewer, or an empty one); so does this, as nothing after
    them concerns the link.
    """
    parts = key.split("/")
    if len(parts) < 9 or parts[0] != ADMIN_SPACE or not all(parts):
        return None
    kind = parts[5]
    if kind not in (NODE, PUBLISHER, SUBSCRIPTION) or (kind != NODE and len(parts) < 13):
        return None
    names = [p.replace("%", "/") for p in parts[7:9]]
    if kind == NODE:
        return Entity(key, parts[2], parts[3], kind, *names)
    if parts[10].count("::") != 3:
        return None
    try:
        qos = parse_qos(parts[12])
    except ValueError:
        return None
    return Entity(key, parts[2], parts[3], kind, *names, parts[9].replace("%", "/"), parts[10], parts[11], qos)


def read_graph(session: zenoh.Session, domain_id: int, timeout_s: float = 2.0) -> list[Entity]:
    """The entities alive in domain ``domain_id`` as ``session`` sees them (what ``ros2 topic list`` reads)."""
    replies = session.liveliness().get(f"{ADMIN_SPACE}/{domain_id}/**", timeout=timeout_s)
    keys = sorted(str(reply.ok.key_expr) for reply in replies if reply.ok is not None)
    return [e for e in map(parse_token, keys) if e is not None]


def graph_keys(session: zenoh.Session, domain_id: int, timeout_s: float = 2.0) -> list[str]:
    """The liveliness keys alive in domain ``domain_id`` as seen from ``session``."""
    return [e.key for e in read_graph(session, domain_id, timeout_s)]


def describe_hash(msgtype: str, digest: str) -> str:
    """``digest`` and the rmw_zenoh distributions whose ``msgtype`` has it: ``TypeHashNotSupported (humble)``."""
    distros = distros_with_hash(msgtype, digest, RMW_ZENOH_DISTROS)
    return f"{digest} ({', '.join(distros) if distros else 'no known ROS 2 distribution'})"


@dataclass(frozen=True)
class CmdVelRoute:
    """Who subscribes to one of the env's ``cmd_vel`` topics, and whether the env's key reaches them."""

    topic: str  #: the full ROS name, e.g. ``/robot0/cmd_vel``
    msgtype: str  #: what the env publishes
    type_hash: str  #: the hash in the env's key
    subscriptions: tuple[Entity, ...]  #: every subscription to the topic but the env's own

    @property
    def matching(self) -> tuple[Entity, ...]:
        """The subscriptions with the env's type and hash: the ones that receive its commands."""
        dds = dds_type_name(self.msgtype)
        return tuple(s for s in self.subscriptions if s.dds_type == dds and s.type_hash == self.type_hash)

    @property
    def mismatching(self) -> tuple[Entity, ...]:
        """The subscriptions with another type or type hash: the env's commands never reach them."""
        return tuple(s for s in self.subscriptions if s not in self.matching)

    @property
    def robot_side(self) -> tuple[Entity, ...]:
        """The subscriptions that are not the ROS 2 command line's (``ros2 topic echo`` runs as
        ``_ros2cli_<pid>``): one of them is the robot's controller."""
        return tuple(s for s in self.subscriptions if not s.node_name.startswith(CLI_NODE_PREFIX))

    def problem(self, link: LinkConfig, waited_s: float) -> str | None:
        """What is wrong with this route after waiting ``waited_s`` (s); None when every subscription to the
        topic receives the env's commands and one of them is not the ROS 2 command line's (:attr:`robot_side`).

        A subscription with another type hash is a problem even beside one that matches: the graph cannot tell
        which node is the robot's controller (a ``ros2 topic echo`` of one distribution beside a controller of
        another one looks the same as the reverse), so the distributions disagree on the topic either way.
        """
        if not self.subscriptions:
            return (
                f"no robot subscribes to {self.topic} ({self.msgtype}) after {waited_s:.1f} s: nothing would "
                "receive the env's commands"
            )
        if not self.mismatching:
            if self.robot_side:
                return None
            return (
                f"only the ROS 2 command line subscribes to {self.topic} ({', '.join(s.node for s in self.matching)}) "
                f"after {waited_s:.1f} s: no robot's controller does, so no command would drive a robot"
            )
        theirs = "; ".join(
            f"{s.node} subscribes with {s.msgtype}, type hash {describe_hash(s.msgtype or '', s.type_hash or '')}"
            for s in self.mismatching
        )
        reached = ", ".join(s.node for s in self.matching)
        outcome = (
            f"only {reached} would receive its commands, not {', '.join(s.node for s in self.mismatching)}"
            if reached
            else "no command would reach the robot"
        )
        kind = "type" if any(s.msgtype != self.msgtype for s in self.mismatching) else "type hash"
        return (
            f"{kind} mismatch on {self.topic}: {theirs}; the env (ros_distro: {link.ros_distro}) publishes "
            f"{self.msgtype}, type hash {describe_hash(self.msgtype, self.type_hash)}: {outcome}"
        )

    def fix(self, link: LinkConfig) -> str:
        """What to do about :meth:`problem`."""
        if not self.mismatching and not self.robot_side:
            echo = " (a ros2 topic echo is not one)" if self.subscriptions else ""
            return (
                f"start the robot's controller{echo} on rmw_zenoh, ROS_DOMAIN_ID {link.domain_id}, with its cmd_vel "
                f"remapped to {self.topic} (or set cmd_vel_topics), and its router connected to this one"
            )
        types = sorted({s.msgtype for s in self.mismatching if s.msgtype} - {self.msgtype})
        if types:
            fix = f"set cmd_vel_type: {types[0]} in the link file (or make the robot subscribe to {self.msgtype})"
        else:
            fix = f"set ros_distro to the robots' distribution ({self._distros(self.mismatching)}) in the link file"
        if self.matching:  # which of them is the robot's controller, only the lab knows
            fix = (
                f"find which node on {self.topic} is the robot's controller; if it is one of "
                f"{', '.join(s.node for s in self.mismatching)}, {fix}; then stop the others (e.g. a ros2 topic "
                "echo of another distribution) or run them on the controller's distribution"
            )
        return fix

    def _distros(self, subscriptions: tuple[Entity, ...]) -> str:
        """The rmw_zenoh distributions whose ``msgtype`` has the type hash of any of ``subscriptions``."""
        hashes = {s.type_hash or "" for s in subscriptions}
        distros = sorted({d for h in hashes for d in distros_with_hash(self.msgtype, h, RMW_ZENOH_DISTROS)})
        return " or ".join(distros) or "unknown"


def cmd_vel_routes(entities: list[Entity], link: LinkConfig, own_zid: str) -> list[CmdVelRoute]:
    """One :class:`CmdVelRoute` per ``cmd_vel`` topic of ``link``, from the graph ``entities``."""
    digest = type_hash(link.cmd_vel_type, link.ros_distro)
    routes = []
    for topic in link.cmd_vel_topics:
        name = "/" + link.topic(topic)
        subs = tuple(e for e in entities if e.kind == SUBSCRIPTION and e.topic == name and e.zid != own_zid)
        routes.append(CmdVelRoute(name, link.cmd_vel_type, digest, subs))
    return routes


def wait_for_cmd_vel_subscribers(session: zenoh.Session, link: LinkConfig, timeout_s: float) -> list[CmdVelRoute]:
    """The ``cmd_vel`` routes once every topic has a subscription (of any hash) other than the ROS 2 command
    line's, or after ``timeout_s`` (s)."""
    began, own = time.monotonic(), str(session.zid())
    while True:
        routes = cmd_vel_routes(read_graph(session, link.domain_id, timeout_s=max(0.5, timeout_s)), link, own)
        if all(r.robot_side for r in routes) or time.monotonic() - began >= timeout_s:
            return routes
        time.sleep(0.05)


def require_cmd_vel_subscribers(session: zenoh.Session, link: LinkConfig, timeout_s: float) -> list[CmdVelRoute]:
    """The ``cmd_vel`` routes, each with a robot that receives the env's commands (rmw_zenoh only).

    Raises:
        BackendError: ``type_hash_mismatch`` (a node subscribes with another type or type hash, even beside
            one that matches: the node, both hashes and their distributions named) or ``no_subscriber`` (none
            within ``timeout_s``, or only the ROS 2 command line's: a ``ros2 topic echo`` is not a robot).
    """
    began = time.monotonic()
    routes = wait_for_cmd_vel_subscribers(session, link, timeout_s)
    problems = [f"{p}; {r.fix(link)}" for r in routes if (p := r.problem(link, time.monotonic() - began))]
    if problems:
        reason = "type_hash_mismatch" if any(r.mismatching for r in routes) else "no_subscriber"
        raise BackendError("; ".join(problems), reason)
    return routes
