"""The JSON channels of an MCAP log: one vehicle's path, state, guidance and events as JSON
messages with a JSON schema, on the channels of a ``foxglove.Context``.

The onboard flight log (``telemetry.flightlog``) and ``watch --record FILE.mcap``
(``telemetry.recordings``) write the same topics, so one Foxglove layout opens both::

    /fplir/<vehicle_id>/path       the planned flights (once at the start of every file)
    /fplir/<vehicle_id>/state      the ``state`` payload
    /fplir/<vehicle_id>/guidance   the ``guidance`` payload (its setpoint included)
    /fplir/<vehicle_id>/events     the events
    /fplir/<vehicle_id>/setpoint   every setpoint sent, as sent (when the service hands them
                                   over: ``FlightLog.publish_setpoint``)
    /fplir/<vehicle_id>/alive      liveliness seen by ``watch`` ({"alive": bool})

Each message is the zenoh payload (``telemetry.ground`` lists the fields) with ``vehicle_id``,
encoded as the publisher encodes it (compact UTF-8 JSON, non-finite numbers as ``null``).
"""

from __future__ import annotations

from collections.abc import Collection, Mapping, Sequence
from typing import Any, Protocol

from fplir_companion.guidance.path import WaypointPath
from fplir_companion.telemetry.publisher import encode_payload

PATH = "path"
STATE = "state"
GUIDANCE = "guidance"
EVENTS = "events"
SETPOINT = "setpoint"
ALIVE = "alive"
#: The ``plan`` payload of the live view (``telemetry.plan``): the 3-D scene's path, conductors
#: and towers; no JSON channel of its own (the scene set draws it).
SCENE_PLAN = "scene_plan"

_VEC3: dict[str, Any] = {
    "type": ["array", "null"],
    "items": {"type": ["number", "null"]},
    "minItems": 3,
    "maxItems": 3,
}
_NUM: dict[str, Any] = {"type": ["number", "null"]}

#: JSON schemas of the channels (the ``title`` is the MCAP schema name).
SCHEMAS: dict[str, dict[str, Any]] = {
    PATH: {
        "title": "fplir.Plan",
        "type": "object",
        "description": "The flights the service flies: every waypoint, local NED (m).",
        "properties": {
            "vehicle_id": {"type": "string"},
            "name": {"type": "string"},
            "flights": {
                "type": "array",
                "items": {
                    "type": "object",
                    "properties": {
                        "label": {"type": "string"},
                        "name": {"type": "string"},
                        "waypoints_ned_m": {"type": "array", "items": _VEC3},
                        "hold_s": {"type": "array", "items": {"type": "number"}},
                        "speed_m_s": _NUM,
                    },
                },
            },
        },
    },
    STATE: {
        "title": "fplir.State",
        "type": "object",
        "description": "Position, velocity and attitude (local NED, SI), mode, arming, phase.",
        "properties": {
            "vehicle_id": {"type": "string"},
            "t_s": _NUM,
            "pos_ned_m": _VEC3,
            "vel_ned_m_s": _VEC3,
            "attitude_rad": _VEC3,
            "mode": {"type": "string"},
            "armed": {"type": "boolean"},
            "phase": {"type": "string"},
        },
    },
    GUIDANCE: {
        "title": "fplir.Guidance",
        "type": "object",
        "description": "Guidance's output and the setpoint it asks for (segments from 1).",
        "properties": {
            "vehicle_id": {"type": "string"},
            "t_s": _NUM,
            "segment": {"type": ["integer", "null"]},
            "proj_ned_m": _VEC3,
            "los_ned_m": _VEC3,
            "d_e_m": _NUM,
            "h_e_m": _NUM,
            "psi_e_rad": _NUM,
            "gamma_e_rad": _NUM,
            "acceptance_radius_m": _NUM,
            "dist_to_wp_m": _NUM,
            "vel_sp_ned_m_s": _VEC3,
            "accel_sp_ned_m_s2": _VEC3,
            "yaw_sp_rad": _NUM,
            "pos_sp_ned_m": _VEC3,
        },
    },
    EVENTS: {
        "title": "fplir.Event",
        "type": "object",
        "description": "A mode change, waypoint, join, failsafe or mission phase.",
        "properties": {
            "vehicle_id": {"type": "string"},
            "t_s": _NUM,
            "service_t_s": _NUM,
            "event": {"type": "string"},
            "detail": {"type": "string"},
        },
    },
    SETPOINT: {
        "title": "fplir.Setpoint",
        "type": "object",
        "description": "A SET_POSITION_TARGET_LOCAL_NED as sent: after the limits; brakes too.",
        "properties": {
            "vehicle_id": {"type": "string"},
            "t_s": _NUM,
            "vel_ned_m_s": _VEC3,
            "accel_ned_m_s2": _VEC3,
            "yaw_rad": _NUM,
            "brake": {"type": "boolean"},
        },
    },
    ALIVE: {
        "title": "fplir.Alive",
        "type": "object",
        "description": "The vehicle's liveliness token appeared (true) or went away.",
        "properties": {"vehicle_id": {"type": "string"}, "alive": {"type": "boolean"}},
    },
}


def topic(vehicle_id: str, kind: str) -> str:
    """The MCAP topic ``/fplir/<vehicle_id>/<kind>``."""
    return f"/fplir/{vehicle_id}/{kind}"


def plan_payload(name: str, flights: Sequence[tuple[str, WaypointPath]]) -> dict[str, Any]:
    """The ``path`` message: ``flights`` as (label, path), every waypoint in local NED (m)."""
    return {
        "name": name,
        "flights": [
            {
                "label": label,
                "name": p.name,
                "waypoints_ned_m": [list(w) for w in p.waypoints_ned_m],
                "hold_s": list(p.hold_s),
                "speed_m_s": p.speed_m_s,
            }
            for label, p in flights
        ],
    }


#: The method of a channel set that takes each kind of message.
_METHODS = {
    PATH: "on_plan",
    STATE: "on_state",
    GUIDANCE: "on_guidance",
    EVENTS: "on_event",
    SETPOINT: "on_setpoint",
    ALIVE: "on_alive",
    SCENE_PLAN: "on_scene_plan",
}


def log_to(sets: Sequence[LogChannels], kind: str, payload: Mapping[str, Any], t_ns: int) -> bool:
    """Hand one message of ``kind`` (``PATH``, ``STATE``, ...) to every set that takes it
    (``on_setpoint``, ``on_alive`` and ``on_scene_plan`` are optional); whether ``kind`` is
    one of them.

    Raises
    ------
    TypeError, ValueError
        For a payload JSON cannot represent.
    """
    name = _METHODS.get(kind)
    if name is None:
        return False
    for s in sets:
        method = getattr(s, name, None)
        if method is not None:
            method(payload, t_ns)
    return True


class LogChannels(Protocol):
    """What a log writes one vehicle's messages through: a set of channels on one
    ``foxglove.Context`` (``JsonChannels``; a 3-D scene set can sit beside it).

    Called from one thread at a time; ``log_time_ns`` is the UTC time the message was
    published (ns since the epoch), the MCAP log time.
    """

    def on_plan(self, plan: Mapping[str, Any], log_time_ns: int) -> None:
        """The planned flights (``plan_payload``)."""

    def on_state(self, payload: Mapping[str, Any], log_time_ns: int) -> None:
        """A ``state`` payload."""

    def on_guidance(self, payload: Mapping[str, Any], log_time_ns: int) -> None:
        """A ``guidance`` payload."""

    def on_event(self, payload: Mapping[str, Any], log_time_ns: int) -> None:
        """An event payload."""

    # A set may also have ``on_setpoint(payload, log_time_ns)`` (the setpoints as sent),
    # ``on_alive(payload, log_time_ns)`` (a ground station's view of the liveliness token) and
    # ``on_scene_plan(plan, log_time_ns)`` (the live view's ``plan`` payload).


class JsonChannels:
    """``LogChannels`` as JSON: the zenoh payloads, unchanged but for ``vehicle_id``, on the
    topics of the module doc.

    Parameters
    ----------
    context:
        The ``foxglove.Context`` the channels belong to (its sinks, e.g. an MCAP writer, get
        every message).
    vehicle_id:
        The ``<vehicle_id>`` of the topics, added to every message.
    kinds:
        The channels to create (keys of ``SCHEMAS``), all by default; a message of another
        kind is not logged by this set (another set has that topic).
    """

    def __init__(self, context: Any, vehicle_id: str, kinds: Collection[str] | None = None) -> None:
        import foxglove

        self.vehicle_id = vehicle_id
        self._channels = {
            kind: foxglove.Channel(topic(vehicle_id, kind), schema=schema, context=context)
            for kind, schema in SCHEMAS.items()
            if kinds is None or kind in kinds
        }

    def log(self, kind: str, payload: Mapping[str, Any], log_time_ns: int) -> None:
        """Log ``payload`` on the ``kind`` channel (a key of ``SCHEMAS``).

        Raises
        ------
        KeyError
            For an unknown ``kind`` (one not created by ``kinds`` is left out).
        TypeError, ValueError
            For a payload JSON cannot represent.
        """
        channel = self._channels.get(kind)
        if channel is None:
            if kind not in SCHEMAS:
                raise KeyError(kind)
            return
        data = encode_payload(payload, self.vehicle_id)
        channel.log(data, log_time=log_time_ns)

    def on_plan(self, plan: Mapping[str, Any], log_time_ns: int) -> None:
        """Log the plan on ``/path``."""
        self.log(PATH, plan, log_time_ns)

    def on_state(self, payload: Mapping[str, Any], log_time_ns: int) -> None:
        """Log a state on ``/state``."""
        self.log(STATE, payload, log_time_ns)

    def on_guidance(self, payload: Mapping[str, Any], log_time_ns: int) -> None:
        """Log a guidance sample on ``/guidance``."""
        self.log(GUIDANCE, payload, log_time_ns)

    def on_event(self, payload: Mapping[str, Any], log_time_ns: int) -> None:
        """Log an event on ``/events``."""
        self.log(EVENTS, payload, log_time_ns)

    def on_setpoint(self, payload: Mapping[str, Any], log_time_ns: int) -> None:
        """Log a setpoint as sent on ``/setpoint``."""
        self.log(SETPOINT, payload, log_time_ns)

    def on_alive(self, payload: Mapping[str, Any], log_time_ns: int) -> None:
        """Log a liveliness change seen by ``watch`` on ``/alive``."""
        self.log(ALIVE, payload, log_time_ns)
