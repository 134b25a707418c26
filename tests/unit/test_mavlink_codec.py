"""Codec, constants and flavours: pure, no sockets. Messages go through real MAVLink 2 bytes
(pymavlink's packer and parser) so what is tested is what travels on the wire."""

from __future__ import annotations

import math
from typing import Any

import pytest
from hypothesis import given
from hypothesis import strategies as st

from fplir_companion.mavlink import codec
from fplir_companion.mavlink import constants as c
from fplir_companion.mavlink._dialect import mavlink2
from fplir_companion.mavlink.flavour import ARDUPILOT, PX4, flavour_of_autopilot
from fplir_companion.mavlink.messages import (
    Attitude,
    CommandAck,
    ExtendedSysState,
    GlobalPosition,
    Heartbeat,
    HomePosition,
    LocalPosition,
    StatusText,
)


def wire(msg: Any, sysid: int = 1, compid: int = 1) -> Any:
    """Pack as (sysid, compid) into MAVLink 2 bytes and parse them back."""
    tx = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    buf = msg.pack(tx)
    assert buf[0] == 0xFD  # MAVLink 2 magic
    rx = mavlink2.MAVLink(None)
    out = rx.parse_buffer(buf)
    assert out is not None and len(out) == 1
    return out[0]


# --- constants agree with pymavlink ----------------------------------------------------------


@pytest.mark.parametrize(
    ("ours", "theirs"),
    [
        ("MAV_COMP_ID_ONBOARD_COMPUTER", "MAV_COMP_ID_ONBOARD_COMPUTER"),
        ("MAV_TYPE_ONBOARD_CONTROLLER", "MAV_TYPE_ONBOARD_CONTROLLER"),
        ("MAV_AUTOPILOT_INVALID", "MAV_AUTOPILOT_INVALID"),
        ("MAV_AUTOPILOT_ARDUPILOTMEGA", "MAV_AUTOPILOT_ARDUPILOTMEGA"),
        ("MAV_AUTOPILOT_PX4", "MAV_AUTOPILOT_PX4"),
        ("MAV_FRAME_LOCAL_NED", "MAV_FRAME_LOCAL_NED"),
        ("MAV_MODE_FLAG_SAFETY_ARMED", "MAV_MODE_FLAG_SAFETY_ARMED"),
        ("MAV_MODE_FLAG_CUSTOM_MODE_ENABLED", "MAV_MODE_FLAG_CUSTOM_MODE_ENABLED"),
        ("MAV_CMD_DO_SET_MODE", "MAV_CMD_DO_SET_MODE"),
        ("MAV_CMD_SET_MESSAGE_INTERVAL", "MAV_CMD_SET_MESSAGE_INTERVAL"),
        ("MAV_CMD_COMPONENT_ARM_DISARM", "MAV_CMD_COMPONENT_ARM_DISARM"),
        ("MAV_CMD_NAV_TAKEOFF", "MAV_CMD_NAV_TAKEOFF"),
        ("MAV_CMD_NAV_LAND", "MAV_CMD_NAV_LAND"),
        ("MAV_RESULT_ACCEPTED", "MAV_RESULT_ACCEPTED"),
        ("MAV_RESULT_DENIED", "MAV_RESULT_DENIED"),
        ("MAV_RESULT_IN_PROGRESS", "MAV_RESULT_IN_PROGRESS"),
        ("MAV_LANDED_STATE_IN_AIR", "MAV_LANDED_STATE_IN_AIR"),
        ("TYPEMASK_X_IGNORE", "POSITION_TARGET_TYPEMASK_X_IGNORE"),
        ("TYPEMASK_VX_IGNORE", "POSITION_TARGET_TYPEMASK_VX_IGNORE"),
        ("TYPEMASK_AX_IGNORE", "POSITION_TARGET_TYPEMASK_AX_IGNORE"),
        ("TYPEMASK_FORCE_SET", "POSITION_TARGET_TYPEMASK_FORCE_SET"),
        ("TYPEMASK_YAW_IGNORE", "POSITION_TARGET_TYPEMASK_YAW_IGNORE"),
        ("TYPEMASK_YAW_RATE_IGNORE", "POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE"),
        ("COPTER_MODE_GUIDED", "COPTER_MODE_GUIDED"),
        ("COPTER_MODE_LOITER", "COPTER_MODE_LOITER"),
        ("COPTER_MODE_BRAKE", "COPTER_MODE_BRAKE"),
        ("COPTER_MODE_LAND", "COPTER_MODE_LAND"),
        ("COPTER_MODE_RTL", "COPTER_MODE_RTL"),
        ("COPTER_MODE_STABILIZE", "COPTER_MODE_STABILIZE"),
        ("MAV_COMP_ID_MISSIONPLANNER", "MAV_COMP_ID_MISSIONPLANNER"),
        ("MSG_ID_AUTOPILOT_VERSION", "MAVLINK_MSG_ID_AUTOPILOT_VERSION"),
    ],
)
def test_constant_matches_pymavlink(ours: str, theirs: str) -> None:
    assert getattr(c, ours) == getattr(mavlink2, theirs)


def test_message_ids_match_pymavlink() -> None:
    assert c.MSG_ID_HEARTBEAT == mavlink2.MAVLINK_MSG_ID_HEARTBEAT
    assert c.MSG_ID_LOCAL_POSITION_NED == mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED
    assert c.MSG_ID_ATTITUDE == mavlink2.MAVLINK_MSG_ID_ATTITUDE
    assert c.MSG_ID_GLOBAL_POSITION_INT == mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT
    assert c.MSG_ID_HOME_POSITION == mavlink2.MAVLINK_MSG_ID_HOME_POSITION
    assert c.MSG_ID_EXTENDED_SYS_STATE == mavlink2.MAVLINK_MSG_ID_EXTENDED_SYS_STATE
    assert c.MSG_ID_COMMAND_ACK == mavlink2.MAVLINK_MSG_ID_COMMAND_ACK
    assert c.MSG_ID_STATUSTEXT == mavlink2.MAVLINK_MSG_ID_STATUSTEXT
    assert (
        c.MSG_ID_SET_POSITION_TARGET_LOCAL_NED
        == mavlink2.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED
    )


def test_type_mask_groups_are_hand_computed() -> None:
    assert c.TYPEMASK_POSITION_IGNORE == 0x007 == 7
    assert c.TYPEMASK_VELOCITY_IGNORE == 0x038 == 56
    assert c.TYPEMASK_ACCEL_IGNORE == 0x1C0 == 448
    assert c.TYPEMASK_FORCE_SET == 0x200 == 512
    assert c.TYPEMASK_YAW_IGNORE == 0x400 == 1024
    assert c.TYPEMASK_YAW_RATE_IGNORE == 0x800 == 2048
    # velocity + yaw: ignore position (7) + accel (448) + yaw rate (2048)
    assert codec.TYPEMASK_VELOCITY_YAW == 2503 == 0x9C7
    # velocity + accel + yaw: ignore position (7) + yaw rate (2048)
    assert codec.TYPEMASK_VELOCITY_ACCEL_YAW == 2055 == 0x807
    # position + velocity + yaw: ignore accel (448) + yaw rate (2048)
    assert codec.TYPEMASK_POSITION_VELOCITY_YAW == 2496 == 0x9C0
    # position + velocity + accel + yaw (a trajectory setpoint): ignore the yaw rate only
    assert codec.TYPEMASK_POSITION_VELOCITY_ACCEL_YAW == 2048 == 0x800


# --- setpoint encoding ------------------------------------------------------------------------


def test_velocity_setpoint_round_trip() -> None:
    sp = codec.setpoint((0.2, -0.1, 0.05), yaw_rad=1.0, time_boot_ms=1234)
    msg = wire(codec.setpoint_message(sp, target_sysid=1, target_compid=1), 1, 191)
    assert msg.get_type() == "SET_POSITION_TARGET_LOCAL_NED"
    assert (msg.get_srcSystem(), msg.get_srcComponent()) == (1, 191)
    assert (msg.target_system, msg.target_component) == (1, 1)
    assert msg.coordinate_frame == 1  # MAV_FRAME_LOCAL_NED
    assert msg.type_mask == 2503
    assert msg.type_mask & 0x038 == 0  # velocity used
    assert msg.type_mask & 0x400 == 0  # yaw used
    assert (msg.vx, msg.vy, msg.vz) == pytest.approx((0.2, -0.1, 0.05))
    assert msg.yaw == pytest.approx(1.0)
    assert msg.time_boot_ms == 1234
    back = codec.decode_setpoint(msg)
    assert back.type_mask == sp.type_mask
    assert back.vel_ned_m_s == pytest.approx(sp.vel_ned_m_s)


def test_velocity_accel_setpoint_round_trip() -> None:
    sp = codec.setpoint((0.5, 0.0, -0.2), 3.5, accel_ned_m_s2=(0.1, 0.2, -0.3))
    msg = wire(codec.setpoint_message(sp, 1, 1))
    assert msg.type_mask == 2055
    assert msg.type_mask & 0x1C0 == 0  # acceleration used
    assert msg.type_mask & 0x200 == 0  # as acceleration, not force
    assert (msg.afx, msg.afy, msg.afz) == pytest.approx((0.1, 0.2, -0.3))
    assert msg.yaw == pytest.approx(3.5 - 2 * math.pi)  # wrapped to [-π, π)
    assert (msg.x, msg.y, msg.z, msg.yaw_rate) == (0.0, 0.0, 0.0, 0.0)


def test_trajectory_setpoint_round_trip() -> None:
    sp = codec.setpoint(
        (0.5, 0.1, -0.2), 0.3, accel_ned_m_s2=(0.0, 0.25, 0.0), pos_ned_m=(6.0, 8.0, -1.5)
    )
    msg = wire(codec.setpoint_message(sp, 1, 1))
    assert msg.type_mask == 2048
    # Each group used, read as ArduCopter reads it (any bit of a group ignores it).
    assert msg.type_mask & 0x007 == 0  # position
    assert msg.type_mask & 0x038 == 0  # velocity
    assert msg.type_mask & 0x1C0 == 0  # acceleration
    assert msg.type_mask & 0x200 == 0  # acceleration, not force
    assert msg.type_mask & 0x400 == 0  # yaw
    assert (msg.x, msg.y, msg.z) == pytest.approx((6.0, 8.0, -1.5))
    assert (msg.vx, msg.vy, msg.vz) == pytest.approx((0.5, 0.1, -0.2))
    assert (msg.afx, msg.afy, msg.afz) == pytest.approx((0.0, 0.25, 0.0))
    back = codec.decode_setpoint(msg)
    assert back.pos_ned_m == pytest.approx(sp.pos_ned_m)
    without_accel = codec.setpoint((0.5, 0.0, 0.0), 0.0, pos_ned_m=(1.0, 2.0, -3.0))
    assert without_accel.type_mask == 2496
    with pytest.raises(ValueError, match="pos_ned_m must be finite"):
        codec.setpoint((0.0, 0.0, 0.0), 0.0, pos_ned_m=(math.nan, 0.0, 0.0))


def test_our_sitl_reads_a_trajectory_setpoint_as_position_velocity_acceleration() -> None:
    from sitl.autopilot import decode_position_target
    from sitl.dynamics import RigidBodyState

    sp = codec.setpoint((0.5, 0.0, 0.0), 0.0, (0.0, 0.25, 0.0), pos_ned_m=(6.0, 8.0, -1.5))
    target = decode_position_target(
        sp.coordinate_frame,
        sp.type_mask,
        sp.pos_ned_m,
        sp.vel_ned_m_s,
        sp.accel_ned_m_s2,
        sp.yaw_rad,
        0.0,
        RigidBodyState(),
    )
    assert target.kind == "posvel"
    assert target.pos_ned_m == (6.0, 8.0, -1.5)
    assert target.acc_ned_m_s2 == (0.0, 0.25, 0.0)
    assert target.yaw_rad == 0.0 and target.yaw_rate_rad_s is None


@pytest.mark.parametrize(
    ("vel", "yaw", "accel"),
    [
        ((math.nan, 0.0, 0.0), 0.0, None),
        ((0.0, math.inf, 0.0), 0.0, None),
        ((0.0, 0.0, 0.0), math.nan, None),
        ((0.0, 0.0, 0.0), -math.inf, None),
        ((0.0, 0.0, 0.0), 0.0, (0.0, math.nan, 0.0)),
        ((0.0, 0.0), 0.0, None),
        ((0.0, 0.0, 0.0), 0.0, (0.0, 0.0, 0.0, 0.0)),
    ],
)
def test_non_finite_setpoint_is_refused(
    vel: tuple[float, ...], yaw: float, accel: tuple[float, ...] | None
) -> None:
    with pytest.raises(ValueError, match=r"(must be finite|3 components)"):
        codec.setpoint(vel, yaw, accel)


@given(st.floats(min_value=-1e6, max_value=1e6))
def test_yaw_is_wrapped(yaw_rad: float) -> None:
    w = codec.setpoint((0.0, 0.0, 0.0), yaw_rad).yaw_rad
    assert -math.pi <= w < math.pi
    assert math.cos(w) == pytest.approx(math.cos(yaw_rad), abs=1e-6)
    assert math.sin(w) == pytest.approx(math.sin(yaw_rad), abs=1e-6)


def test_command_long_and_interval() -> None:
    m = wire(codec.command_long_message(1, 1, c.MAV_CMD_SET_MESSAGE_INTERVAL, (32, 50000.0), 2))
    assert m.get_type() == "COMMAND_LONG"
    assert (m.command, m.confirmation, m.param1, m.param2, m.param7) == (511, 2, 32, 50000, 0)
    assert codec.message_interval_us(20.0) == pytest.approx(50_000.0)
    assert codec.message_interval_us(0.0) == -1.0
    with pytest.raises(ValueError, match="finite"):
        codec.message_interval_us(math.nan)
    with pytest.raises(ValueError, match="finite"):
        codec.command_long_message(1, 1, 400, (math.inf,))
    assert math.isnan(codec.command_long_message(1, 1, 22, (0, 0, 0, math.nan)).param4)
    with pytest.raises(ValueError, match="at most 7"):
        codec.command_long_message(1, 1, 400, (0.0,) * 8)


def test_own_heartbeat() -> None:
    m = wire(codec.heartbeat_message(), 1, 191)
    assert m.type == 18  # MAV_TYPE_ONBOARD_CONTROLLER
    assert m.autopilot == 8  # MAV_AUTOPILOT_INVALID
    assert m.get_srcComponent() == 191


# --- decoding ---------------------------------------------------------------------------------


def test_decode_ardupilot_heartbeat() -> None:
    armed_guided = mavlink2.MAVLink_heartbeat_message(2, 3, 128 | 1 | 8, 4, 4, 3)
    hb = codec.decode(wire(armed_guided))
    assert hb == Heartbeat(
        mav_type=2,
        autopilot=3,
        flavour="ardupilot",
        armed=True,
        base_mode=137,
        custom_mode=4,
        mode="GUIDED",
        system_status=4,
    )
    disarmed = codec.decode(wire(mavlink2.MAVLink_heartbeat_message(2, 3, 1, 5, 3, 3)))
    assert isinstance(disarmed, Heartbeat)
    assert (disarmed.armed, disarmed.mode) == (False, "LOITER")


def test_decode_px4_heartbeat() -> None:
    offboard = 6 << 16
    hb = codec.decode(wire(mavlink2.MAVLink_heartbeat_message(2, 12, 129, offboard, 4, 3)))
    assert isinstance(hb, Heartbeat)
    assert (hb.flavour, hb.mode, hb.armed) == ("px4", "OFFBOARD", True)
    loiter = (4 << 16) | (3 << 24)
    hb2 = codec.decode(wire(mavlink2.MAVLink_heartbeat_message(2, 12, 129, loiter, 4, 3)))
    assert isinstance(hb2, Heartbeat)
    assert hb2.mode == "AUTO_LOITER"


def test_decode_gcs_heartbeat_has_no_flavour() -> None:
    hb = codec.decode(wire(mavlink2.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3)))
    assert isinstance(hb, Heartbeat)
    assert (hb.flavour, hb.mode) == (None, "MODE(0)")


def test_decode_local_position() -> None:
    m = mavlink2.MAVLink_local_position_ned_message(5000, 1.0, 2.0, -3.0, 0.1, 0.2, -0.3)
    pos = codec.decode(wire(m))
    assert isinstance(pos, LocalPosition)
    assert pos.time_boot_ms == 5000
    assert pos.pos_ned_m == pytest.approx((1.0, 2.0, -3.0))
    assert pos.vel_ned_m_s == pytest.approx((0.1, 0.2, -0.3))


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
@pytest.mark.parametrize("field", range(6))
def test_non_finite_local_position_is_ignored(bad: float, field: int) -> None:
    values = [1.0, 2.0, 3.0, 0.1, 0.2, 0.3]
    values[field] = bad
    m = mavlink2.MAVLink_local_position_ned_message(5000, *values)
    assert codec.decode(wire(m)) is None


def test_decode_attitude_and_nan_attitude() -> None:
    m = mavlink2.MAVLink_attitude_message(10, 0.1, -0.2, 3.0, 0.01, 0.02, 0.03)
    att = codec.decode(wire(m))
    assert isinstance(att, Attitude)
    assert (att.roll_rad, att.pitch_rad, att.yaw_rad) == pytest.approx((0.1, -0.2, 3.0))
    assert att.rates_frd_rad_s == pytest.approx((0.01, 0.02, 0.03))
    bad = mavlink2.MAVLink_attitude_message(10, 0.1, math.nan, 3.0, 0.0, 0.0, 0.0)
    assert codec.decode(wire(bad)) is None


def test_decode_global_position_units() -> None:
    m = mavlink2.MAVLink_global_position_int_message(
        7, 473977418, 85455939, 488_120, 10_500, 50, -25, 10, 9000
    )
    g = codec.decode(wire(m))
    assert isinstance(g, GlobalPosition)
    assert g.lat_deg == pytest.approx(47.3977418)
    assert g.lon_deg == pytest.approx(8.5455939)
    assert g.alt_msl_m == pytest.approx(488.12)
    assert g.relative_alt_m == pytest.approx(10.5)
    assert g.vel_ned_m_s == pytest.approx((0.5, -0.25, 0.1))
    assert g.heading_rad == pytest.approx(math.pi / 2)
    unknown = mavlink2.MAVLink_global_position_int_message(7, 0, 0, 0, 0, 0, 0, 0, 65535)
    g2 = codec.decode(wire(unknown))
    assert isinstance(g2, GlobalPosition)
    assert g2.heading_rad is None


def test_decode_home_position() -> None:
    q = [1.0, 0.0, 0.0, 0.0]
    m = mavlink2.MAVLink_home_position_message(
        473977418, 85455939, 488_120, 0.5, -0.5, 0.1, q, 0.0, 0.0, 0.0
    )
    h = codec.decode(wire(m))
    assert isinstance(h, HomePosition)
    assert (h.lat_deg, h.alt_msl_m) == pytest.approx((47.3977418, 488.12))
    assert h.pos_ned_m == pytest.approx((0.5, -0.5, 0.1))
    bad = mavlink2.MAVLink_home_position_message(0, 0, 0, math.nan, 0.0, 0.0, q, 0.0, 0.0, 0.0)
    assert codec.decode(wire(bad)) is None


def test_decode_extended_sys_state_ack_statustext() -> None:
    e = codec.decode(wire(mavlink2.MAVLink_extended_sys_state_message(0, 2)))
    assert e == ExtendedSysState(0, 2)
    assert isinstance(e, ExtendedSysState) and e.in_air
    a = codec.decode(wire(mavlink2.MAVLink_command_ack_message(176, 2, 0, 0, 1, 191)))
    assert a == CommandAck(176, 2, 0, 0, 1, 191)
    assert isinstance(a, CommandAck) and a.result_name == "DENIED"
    t = codec.decode(wire(mavlink2.MAVLink_statustext_message(4, b"PreArm: Gyros not healthy")))
    assert t == StatusText(4, "PreArm: Gyros not healthy", 0, 0)


def test_unused_messages_decode_to_none() -> None:
    m = mavlink2.MAVLink_system_time_message(0, 0)
    assert codec.decode(wire(m)) is None


def test_garbage_bytes_yield_no_messages() -> None:
    rx = mavlink2.MAVLink(None)
    rx.robust_parsing = True
    good = mavlink2.MAVLink_local_position_ned_message(1, 1.0, 2.0, 3.0, 0, 0, 0).pack(
        mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    )
    corrupted = bytearray(good)
    corrupted[12] ^= 0xFF  # breaks the CRC
    # A false header may swallow the frame after it (pymavlink skips what it claimed), so
    # several good frames follow; none of the corrupted values may come out.
    out = rx.parse_buffer(b"\x00\xfd\x13garbage" + bytes(corrupted) + good * 3) or []
    decoded = [d for d in (codec.decode(m) for m in out if m.get_type() != "BAD_DATA") if d]
    assert decoded, "the parser never resynchronised"
    assert all(d == LocalPosition(1, (1.0, 2.0, 3.0), (0, 0, 0)) for d in decoded)
    assert any(m.get_type() == "BAD_DATA" for m in out)


# --- flavours ---------------------------------------------------------------------------------


def test_flavour_of_autopilot() -> None:
    assert flavour_of_autopilot(3) is ARDUPILOT
    assert flavour_of_autopilot(12) is PX4
    assert flavour_of_autopilot(8) is None
    assert flavour_of_autopilot(0) is None


def test_ardupilot_rules() -> None:
    assert ARDUPILOT.custom_mode("guided") == 4
    assert ARDUPILOT.in_control(4)
    assert not ARDUPILOT.in_control(5)
    assert ARDUPILOT.hold_mode == "LOITER"
    assert ARDUPILOT.mode_name(17) == "BRAKE"
    assert ARDUPILOT.mode_name(99) == "MODE(99)"
    assert ARDUPILOT.set_mode_params("GUIDED") == (1.0, 4.0, 0.0)
    assert ARDUPILOT.set_mode_params("LOITER") == (1.0, 5.0, 0.0)
    assert ARDUPILOT.setpoint_lead_s == 0.0
    assert ARDUPILOT.takeoff_mode is None  # the take-off runs in GUIDED
    with pytest.raises(ValueError, match="no mode 'OFFBOARD'"):
        ARDUPILOT.custom_mode("OFFBOARD")


def test_px4_rules() -> None:
    assert PX4.custom_mode("OFFBOARD") == 6 << 16
    assert PX4.in_control(6 << 16)
    assert PX4.in_control((6 << 16) | (3 << 24))  # sub mode is meaningless outside AUTO
    assert not PX4.in_control((4 << 16) | (3 << 24))
    assert PX4.hold_mode == "AUTO_LOITER"
    assert PX4.set_mode_params("OFFBOARD") == (1.0, 6.0, 0.0)
    assert PX4.set_mode_params("AUTO_LOITER") == (1.0, 4.0, 3.0)
    assert PX4.setpoint_lead_s >= 1.0
    # NAV_TAKEOFF runs in PX4's Takeoff mode (main 4, sub 2), which ends in Hold.
    assert PX4.takeoff_mode == "AUTO_TAKEOFF"
    assert PX4.custom_mode("AUTO_TAKEOFF") == (4 << 16) | (2 << 24)


# --- SET_ATTITUDE_TARGET (the work cycle's lift-off on ArduPilot) ----------------------------


def test_attitude_target_type_mask_matches_pymavlink() -> None:
    assert (
        c.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE
        == mavlink2.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE
    )
    assert (
        c.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE
        == mavlink2.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE
    )
    # The three body rates ignored, the attitude and the thrust used: 0b111.
    assert codec.ATTITUDE_TYPEMASK_ANGLES == 7


def test_climb_thrust_is_arducopter_s_scale_of_wpnav_speeds() -> None:
    # 0.5 holds; WPNAV_SPEED_UP 2.5 m/s: 0.3 m/s up is 0.5 + 0.3 / 5 = 0.56; WPNAV_SPEED_DN
    # 1.5 m/s: 0.3 m/s down is 0.5 - 0.3 / 3 = 0.4; beyond the limits, clipped to [0, 1].
    assert codec.climb_thrust(0.0, 2.5, 1.5) == 0.5
    assert codec.climb_thrust(0.3, 2.5, 1.5) == pytest.approx(0.56)
    assert codec.climb_thrust(-0.3, 2.5, 1.5) == pytest.approx(0.4)
    assert codec.climb_thrust(9.0, 2.5, 1.5) == 1.0
    assert codec.climb_thrust(-9.0, 2.5, 1.5) == 0.0
    assert codec.climb_thrust(1.2, 2.5, 1.5) == pytest.approx(0.5 + 1.2 / 5.0)
    assert codec.climb_thrust(-1.2, 2.5, 1.5) == pytest.approx(0.5 - 1.2 / 3.0)


def test_attitude_target_round_trip_is_our_sitl_s_attitude() -> None:
    from sitl.dynamics import euler_from_quat, quat_from_euler

    roll, pitch, yaw = 0.12, -0.08, 2.0
    at = codec.attitude_target(roll, pitch, yaw, 0.3, 2.5, 1.5, time_boot_ms=1234)
    assert at.quat_wxyz == pytest.approx(quat_from_euler(roll, pitch, yaw))
    got = wire(codec.attitude_target_message(at, 1, 1))
    assert got.get_type() == "SET_ATTITUDE_TARGET"
    assert (got.time_boot_ms, got.type_mask) == (1234, 7)
    assert euler_from_quat(tuple(got.q)) == pytest.approx((roll, pitch, yaw), abs=1e-6)
    assert got.thrust == pytest.approx(0.56)


@pytest.mark.parametrize(
    "bad",
    [
        (math.nan, 0.0, 0.0, 0.3, 2.5, 1.5),
        (0.0, 0.0, math.inf, 0.3, 2.5, 1.5),
        (0.0, 0.0, 0.0, math.nan, 2.5, 1.5),
        (0.0, 0.0, 0.0, 0.3, 0.0, 1.5),
        (0.0, 0.0, 0.0, 0.3, 2.5, -1.0),
    ],
)
def test_non_finite_attitude_target_is_refused(bad: tuple[float, ...]) -> None:
    with pytest.raises(ValueError):
        codec.attitude_target(*bad)
