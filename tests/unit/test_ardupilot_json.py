"""Unit tests of the ArduPilot JSON physics backend (sitl/ardupilot_json.py), without sockets."""

from __future__ import annotations

import ast
import json
import math
from pathlib import Path

import pytest

from sitl.ardupilot_json import (
    _REPLY_FORMAT,
    MAGIC_16,
    MAGIC_32,
    SERVO_TO_ROTOR,
    JsonPhysics,
    PacketError,
    ServoPacket,
    encode_reply,
    pack_servo_packet,
    parse_servo_packet,
    pwm_for_rpm,
    rotor_cmd_from_pwm,
)
from sitl.dynamics import (
    GRAVITY_M_S2,
    ROTOR_SPIN,
    RigidBodyState,
    VehicleParams,
    euler_from_quat,
    quat_from_euler,
    step,
)
from sitl.wind import Wind

VEHICLE = VehicleParams()
RATE_HZ = 400
DT_S = 1.0 / RATE_HZ
IDLE_PWM = (1000,) * 16
HOVER_PWM_US = pwm_for_rpm(VEHICLE.hover_rpm, VEHICLE)

#: ArduCopter's hexa X (AP_MotorsMatrix): motor 1..6 -> (angle deg clockwise from the nose,
#: yaw factor: +1 CCW, -1 CW).
AP_HEXA_X = ((90, -1), (-90, 1), (-30, -1), (150, 1), (30, 1), (-150, -1))


def _packet(count: int, pwm: tuple[int, ...] = IDLE_PWM, rate_hz: int = RATE_HZ) -> bytes:
    return pack_servo_packet(ServoPacket(MAGIC_16, rate_hz, count, pwm))


def _hovering(**kw: object) -> RigidBodyState:
    h = VEHICLE.hover_rpm
    base: dict[str, object] = {
        "pos_ned_m": (0.0, 0.0, -10.0),
        "rotor_rpm": (h, h, h, h, h, h),
        "on_ground": False,
    }
    base.update(kw)
    return RigidBodyState(**base)  # type: ignore[arg-type]


# --- servo packets ---


def test_servo_packet_16_channels_is_parsed() -> None:
    pwm = tuple(1000 + 10 * i for i in range(16))
    data = pack_servo_packet(ServoPacket(MAGIC_16, 400, 123456, pwm))
    assert len(data) == 40
    assert data[:2] == (18458).to_bytes(2, "little")
    pkt = parse_servo_packet(data)
    assert pkt == ServoPacket(18458, 400, 123456, pwm)


def test_servo_packet_32_channels_is_parsed() -> None:
    pwm = tuple(1100 + i for i in range(32))
    data = pack_servo_packet(ServoPacket(MAGIC_32, 1200, 7, pwm))
    assert len(data) == 72
    pkt = parse_servo_packet(data)
    assert (pkt.magic, pkt.frame_rate_hz, pkt.frame_count, pkt.pwm_us) == (29569, 1200, 7, pwm)


@pytest.mark.parametrize(
    "data",
    [
        b"",
        b"\x1aH\x90\x01",
        (12345).to_bytes(2, "little") + bytes(38),
        _packet(1)[:-2],
        _packet(1) + b"\x00\x00",
    ],
)
def test_bad_servo_packets_are_refused(data: bytes) -> None:
    with pytest.raises(PacketError):
        parse_servo_packet(data)
    physics = JsonPhysics()
    assert physics.handle_datagram(data) is None
    assert physics.stats.bad_packets == 1
    assert physics.time_s == 0.0


# --- PWM mapping and motor order ---


def test_pwm_maps_linearly_to_rotor_speed_and_saturates() -> None:
    rpm_max = VEHICLE.rotor_max_rpm
    for pwm, rpm in ((900, 0.0), (1000, 0.0), (1250, 0.25 * rpm_max), (1500, 0.5 * rpm_max)):
        assert rotor_cmd_from_pwm((pwm,) * 6, VEHICLE) == pytest.approx((rpm,) * 6)
    assert rotor_cmd_from_pwm((2000,) * 6, VEHICLE) == pytest.approx((rpm_max,) * 6)
    assert rotor_cmd_from_pwm((2200,) * 6, VEHICLE) == pytest.approx((rpm_max,) * 6)
    assert pwm_for_rpm(VEHICLE.hover_rpm, VEHICLE) == pytest.approx(1713.9, abs=0.1)
    hover = rotor_cmd_from_pwm((round(HOVER_PWM_US),) * 6, VEHICLE)
    assert 6.0 * VEHICLE.k_thrust_n_per_rpm2 * hover[0] ** 2 == pytest.approx(
        VEHICLE.mass_kg * GRAVITY_M_S2, rel=1e-3
    )


def test_each_servo_channel_drives_the_rotor_at_arducopters_angle_and_spin() -> None:
    positions = VEHICLE.rotor_pos_frd_m
    for channel, (angle_deg, yaw_factor) in enumerate(AP_HEXA_X):
        pwm = [1000] * 6
        pwm[channel] = 1600
        cmd = rotor_cmd_from_pwm(pwm, VEHICLE)
        driven = [i for i, c in enumerate(cmd) if c > 0.0]
        assert driven == [SERVO_TO_ROTOR[channel]]
        x, y = positions[driven[0]]
        assert math.degrees(math.atan2(y, x)) == pytest.approx(angle_deg, abs=1e-9)
        assert ROTOR_SPIN[driven[0]] == yaw_factor


@pytest.mark.parametrize("channel", range(6))
def test_more_thrust_on_one_motor_turns_the_body_as_arducopters_mixer_expects(
    channel: int,
) -> None:
    angle = math.radians(AP_HEXA_X[channel][0])
    pwm = [round(HOVER_PWM_US)] * 6
    pwm[channel] += 100
    physics = JsonPhysics(start=_hovering())
    for _ in range(40):
        physics.step(pwm, DT_S)
    p, q, r = physics.state.rate_frd_rad_s
    # ArduPilot's roll factor cos(angle + 90°), pitch factor cos(angle): more thrust on the
    # right (sin > 0) rolls left, more thrust at the nose (cos > 0) pitches up.
    if abs(math.sin(angle)) > 0.1:
        assert math.copysign(1.0, p) == -math.copysign(1.0, math.sin(angle))
    if abs(math.cos(angle)) > 0.1:
        assert math.copysign(1.0, q) == math.copysign(1.0, math.cos(angle))
    # Yaw factor +1 (CCW): speeding the motor up yaws the body clockwise (r > 0).
    assert math.copysign(1.0, r) == AP_HEXA_X[channel][1]


# --- the state ArduPilot reads ---


def test_at_rest_the_accelerometer_reads_minus_g_on_body_z() -> None:
    physics = JsonPhysics(start_ned_m=(3.0, -2.0, 0.0), start_yaw_rad=1.0)
    for pwm in (1000, 1100, 1500):  # stopped, idle, and thrust below the weight
        state = physics.step((pwm,) * 16, DT_S)
        assert state["imu"]["accel_body"] == pytest.approx([0.0, 0.0, -GRAVITY_M_S2], abs=1e-9)
        assert state["imu"]["gyro"] == pytest.approx([0.0, 0.0, 0.0], abs=1e-12)
        assert state["position"] == pytest.approx([3.0, -2.0, 0.0], abs=1e-12)
        assert state["velocity"] == pytest.approx([0.0, 0.0, 0.0], abs=1e-12)
        assert euler_from_quat(tuple(state["quaternion"])) == pytest.approx((0.0, 0.0, 1.0))
    assert physics.state.on_ground


def test_hover_pwm_gives_no_vertical_acceleration() -> None:
    physics = JsonPhysics(start=_hovering())
    pwm = (HOVER_PWM_US,) * 6
    for _ in range(RATE_HZ):
        state = physics.step(pwm, DT_S)
        assert abs(physics.accel_ned_m_s2[2]) < 1e-6
    assert state["imu"]["accel_body"] == pytest.approx([0.0, 0.0, -GRAVITY_M_S2], abs=1e-5)
    assert state["position"][2] == pytest.approx(-10.0, abs=1e-6)
    assert physics.time_s == pytest.approx(1.0)


def test_more_than_hover_pwm_climbs_with_the_thrust_the_model_gives() -> None:
    physics = JsonPhysics(start=_hovering())
    for _ in range(RATE_HZ):
        physics.step((1800,) * 6, DT_S)
    thrust = 6.0 * VEHICLE.k_thrust_n_per_rpm2 * (0.8 * VEHICLE.rotor_max_rpm) ** 2
    accel_up = physics.accel_ned_m_s2[2]
    drag = (
        VEHICLE.drag_linear_n_s_m
        + VEHICLE.drag_quadratic_n_s2_m2 * abs(physics.state.vel_ned_m_s[2])
    ) * physics.state.vel_ned_m_s[2]
    assert accel_up == pytest.approx(
        (-thrust - drag) / VEHICLE.mass_kg + GRAVITY_M_S2, rel=1e-2, abs=1e-3
    )
    # Specific force: thrust (and drag) only, along body -z when level.
    fx, fy, fz = physics.specific_force_body_m_s2()
    assert fz == pytest.approx(accel_up - GRAVITY_M_S2, abs=1e-9)
    assert (fx, fy) == pytest.approx((0.0, 0.0), abs=1e-9)


def test_quaternion_and_accelerometer_follow_the_attitude() -> None:
    quat = quat_from_euler(0.2, -0.1, 2.5)
    physics = JsonPhysics(start=_hovering(quat_wxyz=quat))
    state = physics.step((HOVER_PWM_US,) * 6, DT_S)
    assert state["quaternion"] == list(physics.state.quat_wxyz)
    assert euler_from_quat(tuple(state["quaternion"])) == pytest.approx((0.2, -0.1, 2.5), abs=1e-3)
    # Thrust along body -z: the accelerometer reads only a z component in the body frame
    # (plus what drag adds), while the world sees the thrust tilted.
    fx, fy, fz = state["imu"]["accel_body"]
    thrust_n = 6.0 * VEHICLE.k_thrust_n_per_rpm2 * VEHICLE.hover_rpm**2
    assert fz == pytest.approx(-thrust_n / VEHICLE.mass_kg, rel=1e-3)
    assert math.hypot(fx, fy) < 1e-3


def test_free_fall_reads_zero_specific_force() -> None:
    physics = JsonPhysics(start=_hovering(rotor_rpm=(0.0,) * 6))
    state = physics.step(IDLE_PWM, DT_S)
    assert state["imu"]["accel_body"] == pytest.approx([0.0, 0.0, 0.0], abs=1e-9)
    assert physics.accel_ned_m_s2[2] == pytest.approx(GRAVITY_M_S2)


def test_a_long_frame_is_split_into_equal_substeps() -> None:
    start = _hovering(rate_frd_rad_s=(0.1, -0.2, 0.05))
    physics = JsonPhysics(start=start, max_step_s=0.005)
    physics.step((1750,) * 6, 0.01)
    cmd = rotor_cmd_from_pwm((1750,) * 6, VEHICLE)
    expected = step(
        VEHICLE, step(VEHICLE, start, cmd, (0.0, 0.0, 0.0), 0.005), cmd, (0, 0, 0), 0.005
    )
    assert physics.state == expected
    assert physics.time_s == pytest.approx(0.01)


def test_wind_blows_the_vehicle_and_shows_as_apparent_wind() -> None:
    physics = JsonPhysics(start=_hovering(), wind=Wind((0.0, 4.0, 0.0)))
    for _ in range(RATE_HZ):
        physics.step((HOVER_PWM_US,) * 6, DT_S)
    assert physics.state.vel_ned_m_s[1] > 0.5
    direction_rad, speed_m_s = physics.apparent_wind()
    # Wind from the west (blowing east) on a north-facing robot: from its left (-90°).
    assert math.degrees(direction_rad) == pytest.approx(-90.0, abs=1.0)
    assert speed_m_s == pytest.approx(4.0 - physics.state.vel_ned_m_s[1], abs=1e-6)


# --- the reply ---


def test_reply_is_the_state_in_arducopters_json_format() -> None:
    physics = JsonPhysics(start=_hovering(vel_ned_m_s=(0.3, -0.2, 0.1)), wind=Wind((1.0, 0, 0)))
    reply = physics.handle_datagram(_packet(0, (1700, 1720, 1710, 1705, 1715, 1700) + (0,) * 10))
    assert reply is not None
    assert reply.startswith(b"\n") and reply.endswith(b"\n")
    text = reply.decode().strip()
    assert ": " not in text and ", " not in text  # ArduPilot's parser skips exactly '":'
    got = json.loads(text)
    want = physics.state_dict()
    assert set(got) == {"timestamp", "imu", "position", "velocity", "quaternion", "windvane"}
    assert set(got["imu"]) == {"gyro", "accel_body"}
    assert got["timestamp"] == pytest.approx(DT_S, abs=1e-9)
    for key in ("position", "velocity", "quaternion"):
        assert got[key] == pytest.approx(want[key], rel=1e-8, abs=1e-9)
    for key in ("gyro", "accel_body"):
        assert got["imu"][key] == pytest.approx(want["imu"][key], rel=1e-8, abs=1e-9)
    assert json.loads(encode_reply(want)) == want


def test_the_per_frame_path_is_the_plain_computation_bit_for_bit() -> None:
    """The cached sub-steps and wind change no bit: the state equals ``dynamics.step`` driven
    directly, the reply the public methods' values."""
    wind = Wind((2.0, -1.0, 0.3), 0.8, 3)
    physics = JsonPhysics(start=_hovering(), wind=wind)
    st, t = _hovering(), 0.0
    for count in range(600):
        rate = RATE_HZ if count < 400 else 150  # 150 Hz: two sub-steps of 3.33 ms
        pwm = tuple(1700 + (count * 7 + 13 * ch) % 60 for ch in range(6)) + (0,) * 10
        reply = physics.handle_datagram(_packet(count, pwm, rate))
        dt = 1.0 / rate
        n = max(1, math.ceil(dt / physics.max_step_s - 1e-9))
        cmd = rotor_cmd_from_pwm(pwm, VEHICLE)
        for _ in range(n):
            st = step(VEHICLE, st, cmd, wind.at(t), dt / n)
            t += dt / n
        assert physics.state == st and physics.time_s == t
        a = physics.specific_force_body_m_s2()
        wd, ws = physics.apparent_wind()
        want = _REPLY_FORMAT % (
            t,
            *st.rate_frd_rad_s,
            *a,
            *st.pos_ned_m,
            *st.vel_ned_m_s,
            *st.quat_wxyz,
            wd,
            ws,
        )
        assert reply == want


def test_encode_reply_is_compact_and_refuses_nan() -> None:
    line = encode_reply({"timestamp": 1.5, "imu": {"gyro": [0.0, 1.0, 2.0]}})
    assert line == b'\n{"timestamp":1.5,"imu":{"gyro":[0.0,1.0,2.0]}}\n'
    with pytest.raises(ValueError):
        encode_reply({"timestamp": math.nan})


# --- frame counting (lock-step) ---


def test_consecutive_frames_each_step_once() -> None:
    physics = JsonPhysics()
    for count in range(10):
        assert physics.handle_datagram(_packet(count)) is not None
    assert physics.time_s == pytest.approx(10 * DT_S)
    assert physics.stats.stepped == 10
    assert physics.warnings == []


def test_a_repeated_frame_is_answered_again_without_stepping() -> None:
    physics = JsonPhysics(start=_hovering())
    first = physics.handle_datagram(_packet(5, (1800,) * 16))
    state = physics.state
    again = physics.handle_datagram(_packet(5, (1800,) * 16))
    assert again == first
    assert physics.state is state
    assert physics.time_s == pytest.approx(DT_S)
    assert physics.stats.resent == 1
    assert physics.stats.stepped == 1
    nxt = physics.handle_datagram(_packet(6, (1800,) * 16))
    assert nxt != first
    assert physics.time_s == pytest.approx(2 * DT_S)


def test_a_jump_in_frame_count_is_a_warning_and_one_step() -> None:
    physics = JsonPhysics()
    physics.handle_datagram(_packet(0))
    physics.handle_datagram(_packet(4))
    assert physics.time_s == pytest.approx(2 * DT_S)
    assert physics.stats.lost == 3
    assert len(physics.warnings) == 1 and "jumped from 0 to 4" in physics.warnings[0]


def test_a_frame_count_going_back_resets_the_vehicle() -> None:
    physics = JsonPhysics(start_ned_m=(1.0, 2.0, 0.0))
    for count in range(400):
        physics.handle_datagram(_packet(count, (1900,) * 16))
    assert physics.state.pos_ned_m[2] < -0.5  # it took off
    reply = physics.handle_datagram(_packet(0))
    assert reply is not None
    assert physics.stats.resets == 1
    assert "restarted" in physics.warnings[-1]
    assert physics.time_s == pytest.approx(DT_S)
    assert physics.state.pos_ned_m == (1.0, 2.0, 0.0)
    assert json.loads(reply)["timestamp"] == pytest.approx(DT_S)


def test_the_frame_rate_sets_the_step() -> None:
    physics = JsonPhysics()
    physics.handle_datagram(_packet(0, rate_hz=1200))
    physics.handle_datagram(_packet(1, rate_hz=800))
    assert physics.time_s == pytest.approx(1 / 1200 + 1 / 800)
    assert physics.handle_datagram(_packet(2, rate_hz=0)) is None
    assert physics.stats.bad_packets == 1


def test_the_backend_is_pure() -> None:
    src = (Path(__file__).parents[2] / "sitl" / "ardupilot_json.py").read_text()
    imported: set[str] = set()
    for node in ast.walk(ast.parse(src)):
        if isinstance(node, ast.Import):
            imported |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module:
            imported.add(node.module)
    tops = {name.split(".")[0] for name in imported}
    forbidden = {"asyncio", "socket", "selectors", "threading", "time", "datetime", "pymavlink"}
    assert not tops & (forbidden | {"zenoh", "mavsdk", "subprocess"})
    # Of the package above, only its pure core (the wheels' rule both sides share).
    above = {name for name in imported if name.split(".")[0] == "fplir_companion"}
    assert above <= {"fplir_companion.mission.wheels"}
    for clock in ("time.time", "monotonic", "perf_counter"):
        assert clock not in src
