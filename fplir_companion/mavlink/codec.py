"""MAVLink messages <-> the frozen dataclasses the service consumes.

``decode`` turns a parsed pymavlink message into one of the dataclasses below, or ``None`` for
messages the service does not use and for messages carrying a non-finite value (a NaN position
must never reach guidance). The ``*_message`` functions build the messages the service sends;
``setpoint`` refuses non-finite input, so a NaN can never reach the autopilot either (ArduPilot
reads a NaN velocity as "stop", which must be asked for explicitly, never by accident).

Units: MAVLink's degE7, millimetres and cm/s are converted here; everything returned is SI,
local NED, radians.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from fplir_companion.guidance.vec import Vec3, quat_from_euler, wrap_pi
from fplir_companion.mavlink import constants as c
from fplir_companion.mavlink._dialect import mavlink2
from fplir_companion.mavlink.flavour import flavour_of_autopilot
from fplir_companion.mavlink.messages import (
    Attitude,
    CommandAck,
    ExtendedSysState,
    GlobalPosition,
    Heartbeat,
    HomePosition,
    LocalPosition,
    Message,
    ParamValue,
    StatusText,
)


def _finite(*values: float) -> bool:
    return all(math.isfinite(v) for v in values)


def _heartbeat(m: Any) -> Heartbeat:
    fl = flavour_of_autopilot(m.autopilot)
    return Heartbeat(
        mav_type=m.type,
        autopilot=m.autopilot,
        flavour=fl.name if fl else None,
        armed=bool(m.base_mode & c.MAV_MODE_FLAG_SAFETY_ARMED),
        base_mode=m.base_mode,
        custom_mode=m.custom_mode,
        mode=fl.mode_name(m.custom_mode) if fl else f"MODE({m.custom_mode})",
        system_status=m.system_status,
    )


def _local_position(m: Any) -> LocalPosition | None:
    if not _finite(m.x, m.y, m.z, m.vx, m.vy, m.vz):
        return None
    return LocalPosition(m.time_boot_ms, (m.x, m.y, m.z), (m.vx, m.vy, m.vz))


def _attitude(m: Any) -> Attitude | None:
    if not _finite(m.roll, m.pitch, m.yaw, m.rollspeed, m.pitchspeed, m.yawspeed):
        return None
    return Attitude(m.time_boot_ms, m.roll, m.pitch, m.yaw, (m.rollspeed, m.pitchspeed, m.yawspeed))


def _global_position(m: Any) -> GlobalPosition:
    return GlobalPosition(
        time_boot_ms=m.time_boot_ms,
        lat_deg=m.lat * 1e-7,
        lon_deg=m.lon * 1e-7,
        alt_msl_m=m.alt * 1e-3,
        relative_alt_m=m.relative_alt * 1e-3,
        vel_ned_m_s=(m.vx * 0.01, m.vy * 0.01, m.vz * 0.01),
        heading_rad=None if m.hdg == c.HDG_UNKNOWN else math.radians(m.hdg * 0.01),
    )


def _home_position(m: Any) -> HomePosition | None:
    if not _finite(m.x, m.y, m.z):
        return None
    return HomePosition(m.latitude * 1e-7, m.longitude * 1e-7, m.altitude * 1e-3, (m.x, m.y, m.z))


def _statustext(m: Any) -> StatusText:
    text = m.text
    if isinstance(text, bytes | bytearray):
        text = bytes(text).split(b"\0", 1)[0].decode("utf-8", errors="replace")
    return StatusText(m.severity, str(text).rstrip("\0"), m.id, m.chunk_seq)


def _command_ack(m: Any) -> CommandAck:
    return CommandAck(
        m.command, m.result, m.progress, m.result_param2, m.target_system, m.target_component
    )


def _param_id(raw: Any) -> str:
    """A PARAM_* message's 16-character id as text (NUL-padded, or not when all 16 are used)."""
    if isinstance(raw, bytes | bytearray):
        raw = bytes(raw).decode("ascii", errors="replace")
    return str(raw).split("\0", 1)[0]


def _param_value(m: Any) -> ParamValue | None:
    if not _finite(m.param_value):
        return None
    return ParamValue(
        _param_id(m.param_id), float(m.param_value), m.param_type, m.param_index, m.param_count
    )


def _extended_sys_state(m: Any) -> ExtendedSysState:
    return ExtendedSysState(m.vtol_state, m.landed_state)


_DECODERS: dict[int, Any] = {
    c.MSG_ID_HEARTBEAT: _heartbeat,
    c.MSG_ID_LOCAL_POSITION_NED: _local_position,
    c.MSG_ID_ATTITUDE: _attitude,
    c.MSG_ID_GLOBAL_POSITION_INT: _global_position,
    c.MSG_ID_HOME_POSITION: _home_position,
    c.MSG_ID_EXTENDED_SYS_STATE: _extended_sys_state,
    c.MSG_ID_COMMAND_ACK: _command_ack,
    c.MSG_ID_STATUSTEXT: _statustext,
    c.MSG_ID_PARAM_VALUE: _param_value,
}


def decode(msg: Any) -> Message | None:
    """The dataclass of a parsed pymavlink message.

    Parameters
    ----------
    msg:
        A ``MAVLink_message`` from pymavlink's parser.

    Returns
    -------
    Message | None
        ``None`` for messages the service does not consume, bad data, and messages with a
        non-finite field (they are dropped, never repaired).
    """
    decoder = _DECODERS.get(msg.get_msgId())
    if decoder is None:
        return None
    out: Message | None = decoder(msg)
    return out


# --------------------------------------------------------------------------------------------
# encoding

#: Velocity + yaw: position, acceleration and yaw rate ignored (0x9C7 = 2503).
TYPEMASK_VELOCITY_YAW: int = (
    c.TYPEMASK_POSITION_IGNORE | c.TYPEMASK_ACCEL_IGNORE | c.TYPEMASK_YAW_RATE_IGNORE
)
#: Velocity + acceleration feed-forward + yaw: position and yaw rate ignored (0x807 = 2055).
TYPEMASK_VELOCITY_ACCEL_YAW: int = c.TYPEMASK_POSITION_IGNORE | c.TYPEMASK_YAW_RATE_IGNORE
#: Position + velocity + yaw (a trajectory setpoint without acceleration): acceleration and yaw
#: rate ignored (0x9C0 = 2496).
TYPEMASK_POSITION_VELOCITY_YAW: int = c.TYPEMASK_ACCEL_IGNORE | c.TYPEMASK_YAW_RATE_IGNORE
#: Position + velocity + acceleration + yaw (a trajectory setpoint): only the yaw rate ignored
#: (0x800 = 2048). ArduCopter's GUIDED takes it as set_destination_posvelaccel, PX4's
#: OFFBOARD as a position setpoint with velocity and acceleration feed-forward.
TYPEMASK_POSITION_VELOCITY_ACCEL_YAW: int = c.TYPEMASK_YAW_RATE_IGNORE


@dataclass(frozen=True, slots=True)
class PositionTarget:
    """The fields of one SET_POSITION_TARGET_LOCAL_NED, already validated.

    Attributes
    ----------
    time_boot_ms:
        Sender time (ms); the autopilot does not use it for GUIDED but logs it.
    type_mask:
        POSITION_TARGET_TYPEMASK built from the named constants.
    pos_ned_m:
        Position target (m, local NED); zeros when ignored.
    vel_ned_m_s:
        Velocity target (m/s, local NED).
    accel_ned_m_s2:
        Acceleration feed-forward (m/s², local NED); zeros when ignored.
    yaw_rad:
        Yaw target (rad from north, wrapped to [-π, π)); set in every message because ArduPilot
        falls back to auto-yaw (facing the velocity) when yaw is ignored.
    """

    time_boot_ms: int
    type_mask: int
    vel_ned_m_s: Vec3
    accel_ned_m_s2: Vec3
    yaw_rad: float
    coordinate_frame: int = c.MAV_FRAME_LOCAL_NED
    pos_ned_m: Vec3 = (0.0, 0.0, 0.0)


def _vec3(name: str, v: Sequence[float]) -> Vec3:
    if len(v) != 3:
        raise ValueError(f"{name} must have 3 components (north, east, down), got {len(v)}")
    x, y, z = (float(a) for a in v)
    if not _finite(x, y, z):
        raise ValueError(f"{name} must be finite, got {tuple(v)!r}")
    return (x, y, z)


def setpoint(
    vel_ned_m_s: Sequence[float],
    yaw_rad: float,
    accel_ned_m_s2: Sequence[float] | None = None,
    time_boot_ms: int = 0,
    pos_ned_m: Sequence[float] | None = None,
) -> PositionTarget:
    """A velocity (+ acceleration feed-forward) + yaw setpoint in local NED, with a position
    target when ``pos_ned_m`` is given (a trajectory setpoint).

    Parameters
    ----------
    vel_ned_m_s:
        Velocity target (m/s, local NED).
    yaw_rad:
        Yaw target (rad from north, clockwise).
    accel_ned_m_s2:
        Acceleration feed-forward (m/s², local NED), or ``None`` to send velocity only.
    time_boot_ms:
        Sender time (ms), wrapped to uint32.
    pos_ned_m:
        Position target (m, local NED), or ``None``: position ignored.

    Raises
    ------
    ValueError
        If any value is non-finite or a vector does not have 3 components.
    """
    vel = _vec3("vel_ned_m_s", vel_ned_m_s)
    if not math.isfinite(yaw_rad):
        raise ValueError(f"yaw_rad must be finite, got {yaw_rad!r}")
    pos: Vec3 = (0.0, 0.0, 0.0) if pos_ned_m is None else _vec3("pos_ned_m", pos_ned_m)
    if accel_ned_m_s2 is None:
        accel: Vec3 = (0.0, 0.0, 0.0)
        mask = TYPEMASK_VELOCITY_YAW if pos_ned_m is None else TYPEMASK_POSITION_VELOCITY_YAW
    else:
        accel = _vec3("accel_ned_m_s2", accel_ned_m_s2)
        mask = (
            TYPEMASK_VELOCITY_ACCEL_YAW
            if pos_ned_m is None
            else TYPEMASK_POSITION_VELOCITY_ACCEL_YAW
        )
    return PositionTarget(
        int(time_boot_ms) & 0xFFFFFFFF,
        mask,
        vel,
        accel,
        wrap_pi(float(yaw_rad)),
        pos_ned_m=pos,
    )


def setpoint_message(sp: PositionTarget, target_sysid: int, target_compid: int) -> Any:
    """The pymavlink SET_POSITION_TARGET_LOCAL_NED message of a setpoint."""
    x, y, z = sp.pos_ned_m
    vx, vy, vz = sp.vel_ned_m_s
    ax, ay, az = sp.accel_ned_m_s2
    return mavlink2.MAVLink_set_position_target_local_ned_message(
        sp.time_boot_ms,
        target_sysid,
        target_compid,
        sp.coordinate_frame,
        sp.type_mask,
        x,
        y,
        z,
        vx,
        vy,
        vz,
        ax,
        ay,
        az,
        sp.yaw_rad,
        0.0,
    )


def decode_setpoint(msg: Any) -> PositionTarget:
    """The PositionTarget of a received SET_POSITION_TARGET_LOCAL_NED (for tests and tools)."""
    return PositionTarget(
        time_boot_ms=msg.time_boot_ms,
        type_mask=msg.type_mask,
        vel_ned_m_s=(msg.vx, msg.vy, msg.vz),
        accel_ned_m_s2=(msg.afx, msg.afy, msg.afz),
        yaw_rad=msg.yaw,
        coordinate_frame=msg.coordinate_frame,
        pos_ned_m=(msg.x, msg.y, msg.z),
    )


#: An attitude with its thrust: the three body rates ignored (ArduCopter then holds the
#: quaternion's yaw, not a yaw rate).
ATTITUDE_TYPEMASK_ANGLES: int = (
    c.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
    | c.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
    | c.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE
)


@dataclass(frozen=True, slots=True)
class AttitudeTarget:
    """The fields of one SET_ATTITUDE_TARGET, already validated.

    ``quat_wxyz`` is the attitude (body to local NED, ZYX Euler roll, pitch, yaw); ``thrust``
    is ArduCopter GUIDED's climb-rate reading of the field (``climb_thrust``): 0.5 holds the
    height, 1 climbs at WPNAV_SPEED_UP, 0 descends at WPNAV_SPEED_DN.
    """

    time_boot_ms: int
    quat_wxyz: tuple[float, float, float, float]
    thrust: float
    type_mask: int = ATTITUDE_TYPEMASK_ANGLES


def climb_thrust(climb_m_s: float, speed_up_m_s: float, speed_down_m_s: float) -> float:
    """SET_ATTITUDE_TARGET's thrust that ArduCopter GUIDED reads as the climb rate
    ``climb_m_s`` (up positive): 0.5 + climb / (2 WPNAV_SPEED_UP) up, 0.5 - descent /
    (2 WPNAV_SPEED_DN) down, clipped to [0, 1] (the autopilot's own limits)."""
    if climb_m_s >= 0.0:
        t = 0.5 + climb_m_s / (2.0 * speed_up_m_s)
    else:
        t = 0.5 + climb_m_s / (2.0 * speed_down_m_s)
    return min(max(t, 0.0), 1.0)


def attitude_target(
    roll_rad: float,
    pitch_rad: float,
    yaw_rad: float,
    climb_m_s: float,
    speed_up_m_s: float,
    speed_down_m_s: float,
    time_boot_ms: int = 0,
) -> AttitudeTarget:
    """An attitude + climb-rate setpoint (ArduCopter GUIDED's angle control).

    Raises
    ------
    ValueError
        If a value is non-finite, or a climb speed limit is not positive.
    """
    if not _finite(roll_rad, pitch_rad, yaw_rad, climb_m_s):
        raise ValueError(
            f"attitude target must be finite, got roll {roll_rad!r} pitch {pitch_rad!r} "
            f"yaw {yaw_rad!r} climb {climb_m_s!r}"
        )
    if not (_finite(speed_up_m_s, speed_down_m_s) and speed_up_m_s > 0 and speed_down_m_s > 0):
        raise ValueError(
            f"climb speed limits must be positive, got up {speed_up_m_s!r} down {speed_down_m_s!r}"
        )
    q = quat_from_euler(roll_rad, pitch_rad, wrap_pi(yaw_rad))
    return AttitudeTarget(
        int(time_boot_ms) & 0xFFFFFFFF, q, climb_thrust(climb_m_s, speed_up_m_s, speed_down_m_s)
    )


def attitude_target_message(at: AttitudeTarget, target_sysid: int, target_compid: int) -> Any:
    """The pymavlink SET_ATTITUDE_TARGET message of an attitude target."""
    return mavlink2.MAVLink_set_attitude_target_message(
        at.time_boot_ms,
        target_sysid,
        target_compid,
        at.type_mask,
        list(at.quat_wxyz),
        0.0,
        0.0,
        0.0,
        at.thrust,
    )


def heartbeat_message() -> Any:
    """The service's own HEARTBEAT: an onboard controller, not an autopilot."""
    return mavlink2.MAVLink_heartbeat_message(
        c.MAV_TYPE_ONBOARD_CONTROLLER,
        c.MAV_AUTOPILOT_INVALID,
        0,
        0,
        c.MAV_STATE_ACTIVE,
        c.MAVLINK_VERSION,
    )


def command_long_message(
    target_sysid: int,
    target_compid: int,
    command: int,
    params: Sequence[float] = (),
    confirmation: int = 0,
) -> Any:
    """A COMMAND_LONG with up to 7 params (missing ones are 0).

    NaN is allowed: MAVLink uses it for "keep the current value" (e.g. NAV_TAKEOFF yaw);
    infinities are refused.
    """
    if len(params) > 7:
        raise ValueError(f"COMMAND_LONG takes at most 7 params, got {len(params)}")
    p = [float(x) for x in params] + [0.0] * (7 - len(params))
    if any(math.isinf(x) for x in p):
        raise ValueError(f"COMMAND_LONG {command} params must be finite or NaN, got {p!r}")
    return mavlink2.MAVLink_command_long_message(
        target_sysid, target_compid, command, confirmation & 0xFF, *p
    )


def rc_override_message(target_sysid: int, target_compid: int, channel: int, pwm_us: int) -> Any:
    """An RC_CHANNELS_OVERRIDE (MAVLink 2, 18 channels) of one channel, every other one left
    as it is: chan1..8 UINT16_MAX (ArduPilot's flight inputs untouched), chan9..18 0.

    ``pwm_us`` may be ``c.RC_OVERRIDE_RELEASE`` (the channel back to the radio).

    Raises
    ------
    ValueError
        ``channel`` not in 1..18, or ``pwm_us`` not a pulse (1..65533) nor the release.
    """
    if not 1 <= channel <= c.RC_OVERRIDE_CHANNELS:
        raise ValueError(f"RC_CHANNELS_OVERRIDE has channels 1..18, got {channel!r}")
    if not (0 < pwm_us < c.RC_OVERRIDE_RELEASE or pwm_us == c.RC_OVERRIDE_RELEASE):
        raise ValueError(f"an RC override is a pulse of 1..65533 µs or the release: {pwm_us!r}")
    chans = [c.RC_OVERRIDE_IGNORE] * 8 + [c.RC_OVERRIDE_IGNORE_HIGH] * 10
    chans[channel - 1] = int(pwm_us)
    return mavlink2.MAVLink_rc_channels_override_message(target_sysid, target_compid, *chans)


def param_request_read_message(target_sysid: int, target_compid: int, name: str) -> Any:
    """A PARAM_REQUEST_READ of the parameter ``name`` (by id: param_index -1).

    Raises
    ------
    ValueError
        ``name`` empty, longer than 16 characters or not ASCII.
    """
    if not name or len(name) > 16 or not name.isascii():
        raise ValueError(f"a parameter id has 1-16 ASCII characters, got {name!r}")
    return mavlink2.MAVLink_param_request_read_message(
        target_sysid, target_compid, name.encode("ascii"), -1
    )


def message_interval_us(rate_hz: float) -> float:
    """MAV_CMD_SET_MESSAGE_INTERVAL param2 for a rate: µs between messages, -1 to stop."""
    if not math.isfinite(rate_hz) or rate_hz < 0.0:
        raise ValueError(f"rate_hz must be finite and >= 0, got {rate_hz!r}")
    return -1.0 if rate_hz == 0.0 else 1e6 / rate_hz


def setup_signing_message(
    target_sysid: int, target_compid: int, key: bytes, initial_timestamp_10us: int
) -> Any:
    """A SETUP_SIGNING giving the autopilot ``key`` and the timestamp to sign from (10 µs units
    since 2015-01-01); a key of zeros with a zero timestamp turns its signing off."""
    if len(key) != 32:
        raise ValueError(f"a signing key has 32 bytes, got {len(key)}")
    return mavlink2.MAVLink_setup_signing_message(
        target_sysid, target_compid, list(key), int(initial_timestamp_10us)
    )
