"""What the service knows of its autopilot's messages: frozen dataclasses, SI, local NED.

The vocabulary between the MAVLink adapter (``codec`` decodes into these) and the pure layers
(``mission``): plain data, no pymavlink, so the state machine is tested without a link.
"""

from __future__ import annotations

from dataclasses import dataclass

from fplir_companion.guidance.vec import Vec3
from fplir_companion.mavlink import constants as c


@dataclass(frozen=True, slots=True)
class Heartbeat:
    """HEARTBEAT of a component.

    Attributes
    ----------
    mav_type, autopilot:
        MAV_TYPE and MAV_AUTOPILOT of the sender.
    flavour:
        ``ardupilot``, ``px4`` or ``None`` (neither, e.g. a ground station).
    armed:
        MAV_MODE_FLAG_SAFETY_ARMED is set in ``base_mode``.
    base_mode, custom_mode:
        Raw mode fields.
    mode:
        Name of ``custom_mode`` in the sender's flavour (``"MODE(n)"`` if unknown).
    system_status:
        MAV_STATE.
    """

    mav_type: int
    autopilot: int
    flavour: str | None
    armed: bool
    base_mode: int
    custom_mode: int
    mode: str
    system_status: int


@dataclass(frozen=True, slots=True)
class LocalPosition:
    """LOCAL_POSITION_NED: position and velocity about the autopilot's local origin.

    Attributes
    ----------
    time_boot_ms:
        Autopilot time since boot (ms); guidance takes its dt from this.
    pos_ned_m:
        Position (m, local NED).
    vel_ned_m_s:
        Velocity (m/s, local NED).
    """

    time_boot_ms: int
    pos_ned_m: Vec3
    vel_ned_m_s: Vec3


@dataclass(frozen=True, slots=True)
class Attitude:
    """ATTITUDE: Euler angles (rad) and body rates (rad/s); yaw from north, clockwise."""

    time_boot_ms: int
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    rates_frd_rad_s: Vec3


@dataclass(frozen=True, slots=True)
class GlobalPosition:
    """GLOBAL_POSITION_INT converted to degrees, metres and m/s.

    Attributes
    ----------
    lat_deg, lon_deg:
        WGS-84 position (deg).
    alt_msl_m:
        Altitude above mean sea level (m, up).
    relative_alt_m:
        Height above home (m, up).
    vel_ned_m_s:
        Ground velocity (m/s, NED).
    heading_rad:
        Heading (rad from north) or ``None`` when the autopilot does not know it.
    """

    time_boot_ms: int
    lat_deg: float
    lon_deg: float
    alt_msl_m: float
    relative_alt_m: float
    vel_ned_m_s: Vec3
    heading_rad: float | None


@dataclass(frozen=True, slots=True)
class HomePosition:
    """HOME_POSITION: the home's global position and its place in the local NED frame."""

    lat_deg: float
    lon_deg: float
    alt_msl_m: float
    pos_ned_m: Vec3


@dataclass(frozen=True, slots=True)
class ExtendedSysState:
    """EXTENDED_SYS_STATE: ``landed_state`` is MAV_LANDED_STATE (IN_AIR = 2)."""

    vtol_state: int
    landed_state: int

    @property
    def in_air(self) -> bool:
        """The autopilot reports the vehicle airborne (not taking off or landing)."""
        return self.landed_state == c.MAV_LANDED_STATE_IN_AIR


@dataclass(frozen=True, slots=True)
class CommandAck:
    """COMMAND_ACK: the answer to a COMMAND_LONG."""

    command: int
    result: int
    progress: int
    result_param2: int
    target_sysid: int
    target_compid: int

    @property
    def result_name(self) -> str:
        """MAV_RESULT name (``ACCEPTED``, ``DENIED``...)."""
        return c.MAV_RESULT_NAMES.get(self.result, f"RESULT({self.result})")


@dataclass(frozen=True, slots=True)
class StatusText:
    """STATUSTEXT: a human-readable message from the autopilot (MAV_SEVERITY 0 = emergency)."""

    severity: int
    text: str
    id: int
    chunk_seq: int


@dataclass(frozen=True, slots=True)
class ParamValue:
    """PARAM_VALUE: one of the autopilot's parameters, as it answers a read or a set.

    Attributes
    ----------
    name:
        The parameter's id (``SERVO9_FUNCTION``), at most 16 characters.
    value:
        Its value as sent: ArduPilot sends integers as the float of their value (PX4 packs
        their bytes into the float, which this service never reads).
    param_type:
        MAV_PARAM_TYPE.
    index, count:
        Its index, and how many parameters the autopilot has.
    """

    name: str
    value: float
    param_type: int
    index: int
    count: int


@dataclass(frozen=True, slots=True)
class AutopilotReboot:
    """The link saw the autopilot restart: not a MAVLink message, the link's own word.

    Delivered, like the messages, to the latest-value slot, waiters and every subscriber
    queue, just before the message that showed it, so a consumer restarts anything timed on
    the autopilot's clock (the vehicle time, dt) before it meets the new boot's times. The link
    has already asked again for every message interval it was asked for.

    Attributes
    ----------
    boot:
        How many reboots the link has seen, this one included (1 for the first).
    reason:
        What showed it, for the log (time_boot_ms going back, or a HEARTBEAT after a silence).
    time_boot_ms:
        The new boot's time of the message that showed it; None for a HEARTBEAT gap.
    """

    boot: int
    reason: str
    time_boot_ms: int | None


Message = (
    Heartbeat
    | LocalPosition
    | Attitude
    | GlobalPosition
    | HomePosition
    | ExtendedSysState
    | CommandAck
    | StatusText
    | ParamValue
    | AutopilotReboot
)


__all__ = [
    "Attitude",
    "AutopilotReboot",
    "CommandAck",
    "ExtendedSysState",
    "GlobalPosition",
    "Heartbeat",
    "HomePosition",
    "LocalPosition",
    "Message",
    "ParamValue",
    "StatusText",
]
