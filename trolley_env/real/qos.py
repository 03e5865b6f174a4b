"""The QoS of rmw_zenoh's graph tokens: rmw's policy enums, the profiles this side really uses and the robots'
ones, and the token's QoS chunk written (:func:`qos_string`, rmw_zenoh's ``qos_to_keyexpr``) and read
(:func:`parse_qos`, its ``keyexpr_to_qos``). :mod:`trolley_env.real.graph` builds and reads the tokens.
"""

from __future__ import annotations

from dataclasses import dataclass

# rmw's QoS enums (ros2/rmw, rmw/include/rmw/types.h)
RELIABLE, BEST_EFFORT = 1, 2  #: rmw_qos_reliability_policy_e
TRANSIENT_LOCAL, VOLATILE = 1, 2  #: rmw_qos_durability_policy_e
KEEP_LAST, KEEP_ALL = 1, 2  #: rmw_qos_history_policy_e
_NAMES = {
    "reliability": {1: "reliable", 2: "best effort"},
    "durability": {1: "transient local", 2: "volatile"},
    "history": {1: "keep last", 2: "keep all"},
}


@dataclass(frozen=True)
class Qos:
    """The QoS of a publisher or subscription as a token carries it (rmw enum values, depth in samples).

    Deadline, lifespan, liveliness and its lease are always rmw_zenoh's defaults (infinite, automatic):
    nothing here sets them, and rmw_zenoh turns the unspecified ones of a ROS profile into these.
    """

    reliability: int = RELIABLE
    durability: int = VOLATILE
    history: int = KEEP_LAST
    depth: int = 42

    def __str__(self) -> str:
        n = _NAMES
        history = n["history"].get(self.history, str(self.history))
        depth = f" {self.depth}" if self.history == KEEP_LAST else ""
        return (
            f"{n['reliability'].get(self.reliability, self.reliability)}, "
            f"{n['durability'].get(self.durability, self.durability)}, {history}{depth}"
        )


#: rmw_zenoh's default profile (``rmw_zenoh_cpp/src/detail/qos.cpp``; durability volatile since rmw_zenoh
#: 0.1.2 on Humble, 0.2.3 on Jazzy and 0.5.0 on Rolling, transient local before): what a ROS profile's
#: system defaults become, e.g. the ``SystemDefaultsQoS`` subscription of ``diff_drive_controller`` to
#: ``~/cmd_vel``
RMW_ZENOH_DEFAULT = Qos(RELIABLE, VOLATILE, KEEP_LAST, 42)
#: the env's cmd_vel publishers: reliable, never kept or republished (an old command must not reach a robot)
CMD_VEL_PUBLISHER = Qos(RELIABLE, VOLATILE, KEEP_LAST, 1)
#: the env's pose subscriptions: best effort as the mocap publishes, a ring of 64 samples between two reads
POSE_SUBSCRIPTION = Qos(BEST_EFFORT, VOLATILE, KEEP_LAST, 64)
#: ``rclcpp::SensorDataQoS`` (``rmw_qos_profile_sensor_data``), what ``vrpn_mocap`` publishes poses with
SENSOR_DATA = Qos(BEST_EFFORT, VOLATILE, KEEP_LAST, 5)
#: the policy values rmw_zenoh's ``str_to_qos_*`` maps read, per field (rmw's enums: system default, the kinds,
#: unknown; best available, 4, for reliability and durability in its later releases; liveliness has no 2, the
#: removed manual-by-node); a token with another one is refused as it refuses it
QOS_POLICY_VALUES = {
    "reliability": ("0", "1", "2", "3", "4"),
    "durability": ("0", "1", "2", "3", "4"),
    "history": ("0", "1", "2", "3"),
    "liveliness": ("0", "1", "3", "4", "5"),
}


def qos_string(qos: Qos) -> str:
    """The token's QoS chunk: each field empty where it equals :data:`RMW_ZENOH_DEFAULT` (``qos_to_keyexpr``).

    ``reliability:durability:history,depth:deadline_s,deadline_ns:lifespan_s,lifespan_ns:``
    ``liveliness,lease_s,lease_ns``; e.g. :data:`SENSOR_DATA` is ``2::,5:,:,:,,``.
    """
    d = RMW_ZENOH_DEFAULT
    fields = [
        "" if qos.reliability == d.reliability else str(qos.reliability),
        "" if qos.durability == d.durability else str(qos.durability),
        ("" if qos.history == d.history else str(qos.history)) + "," + ("" if qos.depth == d.depth else str(qos.depth)),
    ]
    return ":".join([*fields, ",", ",", ",,"])


def parse_qos(text: str) -> Qos:
    """The :class:`Qos` of a token's QoS chunk (empty fields: rmw_zenoh's defaults); ValueError if malformed.

    As rmw_zenoh's ``keyexpr_to_qos`` reads it: at least 6 fields, of at least 2, 2, 2 and 3 components from the
    history on (more are ignored, so a later format's additions still parse), each policy one of the values
    rmw_zenoh maps (:data:`QOS_POLICY_VALUES`), each number a whole number.
    """
    parts = text.split(":")
    fields = [p.split(",") for p in parts[2:6]]
    if len(parts) < 6 or any(len(f) < n for f, n in zip(fields, (2, 2, 2, 3))):
        raise ValueError(f"not an rmw_zenoh QoS: {text!r}")
    history = fields[0]
    kinds = ("reliability", "durability", "history", "liveliness")
    policies = zip(kinds, (parts[0], parts[1], history[0], fields[3][0]))
    numbers = (history[1], *fields[1][:2], *fields[2][:2], *fields[3][1:3])
    whole = all(n.isascii() and n.isdigit() for n in numbers if n)
    if any(value and value not in QOS_POLICY_VALUES[name] for name, value in policies) or not whole:
        raise ValueError(f"not an rmw_zenoh QoS: {text!r}")
    d = RMW_ZENOH_DEFAULT
    return Qos(
        int(parts[0]) if parts[0] else d.reliability,
        int(parts[1]) if parts[1] else d.durability,
        int(history[0]) if history[0] else d.history,
        int(history[1]) if history[1] else d.depth,
    )
