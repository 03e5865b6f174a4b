"""rmw_zenoh's ROS graph: liveliness tokens that make this side's topics show in ``ros2 topic list``.

ROS 2 nodes on ``rmw_zenoh`` discover each other through Zenoh liveliness tokens under the admin
space ``@ros2_lv`` (``rmw_zenoh_cpp``'s ``liveliness_utils``, Jazzy and later): one token per node
and one per publisher or subscription, each alive while its session is. Their key is

``@ros2_lv/<domain>/<session zid>/<node id>/<entity id>/<kind>/<enclave>/<namespace>/<node name>``
``[/<topic>/<dds type>/<type hash>/<qos>]``

with ``kind`` ``NN`` (node), ``MP`` (publisher) or ``MS`` (subscription), every ``/`` inside a name
replaced by ``%`` (so ``/robot0/cmd_vel`` is ``%robot0%cmd_vel``, the root namespace ``%``), and the
QoS written as the differences from ROS's default profile (``::,:,:,:,,``: reliable, volatile, keep
last 10, no deadline, lifespan or liveliness lease). Without the tokens the samples still flow (the
data keys do not depend on them); with them, ``ros2 topic list`` and ``ros2 topic info`` on the robots
show the env's ``cmd_vel`` publishers and ``pose`` subscriptions, which is the first check of a link.

Under the bridge (``zenoh-bridge-ros2dds``) there is nothing to declare: the bridge announces the
topics to DDS itself. :class:`GraphTokens` is then empty.
"""

from __future__ import annotations

import zenoh

from trolley_env.real.config import LinkConfig
from trolley_env.real.wire import dds_type_name, type_hash

ADMIN_SPACE = "@ros2_lv"
NODE, PUBLISHER, SUBSCRIPTION = "NN", "MP", "MS"
#: ROS's default QoS profile as rmw_zenoh writes it in a token (every field at its default)
DEFAULT_QOS = "::,:,:,:,,"
#: the default security enclave
ROOT_ENCLAVE = "/"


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
    """
    if kind not in (NODE, PUBLISHER, SUBSCRIPTION):
        raise ValueError(f"entity kind must be {NODE}, {PUBLISHER} or {SUBSCRIPTION}, got {kind!r}")
    namespace = "/" + link.namespace.strip("/") if link.namespace.strip("/") else "/"
    parts = [ADMIN_SPACE, str(link.domain_id), zid, "0", str(entity_id), kind]
    parts += [mangle(ROOT_ENCLAVE), mangle(namespace), node_name]
    if kind != NODE:
        if topic is None or msgtype is None:
            raise ValueError(f"a {kind} token needs its topic and message type")
        parts += [mangle("/" + link.topic(topic)), dds_type_name(msgtype), type_hash(msgtype, link.ros_distro)]
        parts.append(DEFAULT_QOS)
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

    def _declare(self, kind: str, topic: str | None = None, msgtype: str | None = None) -> None:
        if not self.enabled:
            return
        key = token_key(self.link, self._zid, self.node_name, len(self.keys), kind, topic, msgtype)
        self._tokens.append(self._session.liveliness().declare_token(key))
        self.keys.append(key)

    def publisher(self, topic: str, msgtype: str) -> None:
        """Announce a publisher of ``topic`` (without namespace) carrying ``msgtype``."""
        self._declare(PUBLISHER, topic, msgtype)

    def subscription(self, topic: str, msgtype: str) -> None:
        """Announce a subscription to ``topic`` (without namespace) of ``msgtype``."""
        self._declare(SUBSCRIPTION, topic, msgtype)

    def undeclare(self) -> None:
        """Withdraw every token (idempotent)."""
        tokens, self._tokens = self._tokens, []
        for token in tokens:
            token.undeclare()


def graph_keys(session: zenoh.Session, domain_id: int, timeout_s: float = 2.0) -> list[str]:
    """The liveliness keys alive in domain ``domain_id`` as seen from ``session`` (what ``ros2 topic list`` reads)."""
    replies = session.liveliness().get(f"{ADMIN_SPACE}/{domain_id}/**", timeout=timeout_s)
    return sorted(str(reply.ok.key_expr) for reply in replies if reply.ok is not None)
