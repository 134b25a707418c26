"""ArduPilot JSON physics backend for the FPLIR: servo packets in, sensor state out (pure).

ArduCopter SITL started with ``--model JSON:127.0.0.1`` sends one binary servo packet per
physics frame to UDP 9002 and waits for one JSON line with the vehicle state before it runs
on (lock-step). :class:`JsonPhysics` is that backend without the socket: it parses a packet,
maps the PWM outputs to rotor speed commands, advances the 6-DOF model of
:mod:`sitl.dynamics` by ``1 / frame_rate`` and encodes the reply. It reads no clock and does
no I/O; ``fplir-sitl --autopilot ardupilot`` owns the socket.

Servo packet (ArduPilot ``libraries/SITL/examples/JSON/readme.md``, little-endian)::

    uint16 magic (18458: 16 channels, 29569: 32 channels), uint16 frame_rate (Hz),
    uint32 frame_count, uint16 pwm[16 or 32] (µs)

Frame counting. A packet whose ``frame_count`` equals the last one is ArduPilot re-sending a
frame it got no answer to: the last reply is sent again and the physics does not advance. A
count lower than the last one means ArduCopter was restarted: the vehicle is put back at its
start (time 0) and the frame is stepped. A count more than one ahead means frames were lost:
it is recorded as a warning and the frame is stepped once (ArduPilot's clock advances only by
the reply's timestamp, so stepping once keeps both clocks equal).

Motor order. ArduCopter's hexa X (``AP_MotorsMatrix`` / ``AP_MotorsHexa``, FRAME_CLASS 2,
FRAME_TYPE 1) puts motor 1 at 90° (CW), 2 at -90° (CCW), 3 at -30° (CW), 4 at 150° (CCW),
5 at 30° (CCW) and 6 at -150° (CW), angles clockwise from the nose seen from above; SERVO1..6
drive motors 1..6 (SERVOn_FUNCTION 33..38, the hexa defaults). :mod:`sitl.dynamics` numbers
its rotors at 30°, 90°, 150°, 210°, 270°, 330° with spins CCW, CW, CCW, CW, CCW, CW, so
servo channel k drives rotor ``SERVO_TO_ROTOR[k]`` = (1, 4, 5, 2, 0, 3): same angle, same
spin for every motor (a CCW rotor pushes the body clockwise, positive yaw, in both).

PWM to rotor command (a speed-controlled ESC)::

    rpm_cmd = rotor_max_rpm · clamp((pwm - pwm_min_us) / (pwm_max_us - pwm_min_us), 0, 1)

with ``pwm_min_us = 1000`` and ``pwm_max_us = 2000`` (MOT_PWM_MIN / MOT_PWM_MAX of
``sitl/ardupilot/fplir-hexa.parm``) and ``rotor_max_rpm = 8500`` (:class:`VehicleParams`).
The model then applies its own first-order motor lag (``motor_tau_s`` = 50 ms) and Table 1's
coefficients per rpm² as the built-in SITL does: thrust ``k_f · rpm²`` (k_f = 1.6865e-6
N/rpm², 121.8 N per rotor at 8500 rpm) and yaw reaction torque ``k_c · rpm²`` (k_c =
2.9250e-8 N·m/rpm²). Hover (62.1 N per rotor for 38 kg) is 6069 rpm, PWM 1714 µs.

Reply (one line, compact JSON, fields ArduPilot's parser looks for)::

    timestamp   physics time, s
    imu.gyro    body rates p, q, r (FRD), rad/s
    imu.accel_body  specific force in the body frame, m/s² (what an accelerometer reads: at
                rest (0, 0, -9.81))
    position    NED, m, from the local origin (ArduCopter's --home)
    velocity    NED, m/s
    quaternion  body FRD -> NED, (w, x, y, z)
    windvane    apparent wind: direction (rad, clockwise from the nose, 0 = head-on) and
                speed (m/s), from the model's wind

Ground: the plane ``down = 0`` of :func:`sitl.dynamics.step` (the robot stands level on its
landing gear until the thrust carries its weight), so ArduCopter boots on the ground.

The line (``line``, ``fplir-sitl --autopilot ardupilot --conductors FILE``): the same
:class:`sitl.line.LineModel` as the built-in SITL's, evaluated at every sub-step: the wheels on
the catenary, the groove's centring, support and friction, and any other contact a collision.
Its forces go into the step as the built-in SITL's do, so ArduCopter's land detector sees the
robot resting on the wire as it would on the ground. A collision freezes the wreck where it hit
(rotors stopped; time still advances, so ArduCopter keeps running) and is reported once in
``warnings``.

The walking motor is an ArduCopter output: servo channel ``walk_channel`` (0-based; SERVO9 in
``sitl/ardupilot/fplir-hexa.parm``, passing RC input 9 through, which the service drives with
RC_CHANNELS_OVERRIDE), read from the packet's PWM by the robot's motor controller
(:func:`fplir_companion.mission.wheels.walk_cmd_from_pwm`): 1500 µs stands, 1100..1900 µs is
full speed backwards..forwards along the conductor, and no pulse (0, which ArduCopter outputs
when its override times out after RC_OVERRIDE_TIME) brakes the wheels: the deadman of a walk
nobody refreshes.
"""

from __future__ import annotations

import json
import math
import struct
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

from fplir_companion.mission.wheels import walk_cmd_from_pwm
from sitl.dynamics import (
    GRAVITY_M_S2,
    ZERO3,
    ZERO_ROTORS,
    Quat,
    RigidBodyState,
    Rotors,
    Vec3,
    VehicleParams,
    resting_state,
    step,
    total_thrust_n,
)
from sitl.line import NO_CONTACT, Contact, LineModel
from sitl.wind import Wind

MAGIC_16 = 18458
MAGIC_32 = 29569
#: ArduCopter hexa-X servo channel (0-based: SERVO1 = 0) -> rotor index of ``sitl.dynamics``.
SERVO_TO_ROTOR: tuple[int, int, int, int, int, int] = (1, 4, 5, 2, 0, 3)
_SERVO_OF_ROTOR = tuple(SERVO_TO_ROTOR.index(i) for i in range(6))
#: The reply line of :meth:`JsonPhysics.reply` (the fields of :meth:`JsonPhysics.state_dict`).
_REPLY_FORMAT = (
    b'\n{"timestamp":%.9f,"imu":{"gyro":[%.9g,%.9g,%.9g],"accel_body":[%.9g,%.9g,%.9g]},'
    b'"position":[%.9g,%.9g,%.9g],"velocity":[%.9g,%.9g,%.9g],'
    b'"quaternion":[%.9g,%.9g,%.9g,%.9g],"windvane":{"direction":%.9g,"speed":%.9g}}\n'
)
#: The UDP port ArduCopter's JSON backend sends its servo packets to.
JSON_PORT = 9002
#: The walking motor's servo channel, 0-based (SERVO9 of ``sitl/ardupilot/fplir-hexa.parm``).
WALK_CHANNEL = 8

_HEADER = struct.Struct("<HHI")
#: Header plus the six motor channels: the hot path reads nothing else.
_HEADER_MOTORS = struct.Struct("<HHI6H")
_SIZES = {MAGIC_16: _HEADER.size + 2 * 16, MAGIC_32: _HEADER.size + 2 * 32}
_CHANNELS = {MAGIC_16: 16, MAGIC_32: 32}
_PWM = {n: struct.Struct(f"<{n}H") for n in _CHANNELS.values()}


class PacketError(ValueError):
    """A datagram that is not an ArduPilot servo packet."""


@dataclass(frozen=True, slots=True)
class ServoPacket:
    """One decoded servo packet.

    Attributes
    ----------
    magic : 18458 (16 channels) or 29569 (32 channels).
    frame_rate_hz : the physics rate ArduPilot asks for; the step is ``1 / frame_rate_hz``.
    frame_count : frame number (increments per answered frame; repeats on a re-send).
    pwm_us : servo outputs, µs, channel 1 first.
    """

    magic: int
    frame_rate_hz: int
    frame_count: int
    pwm_us: tuple[int, ...]


def parse_servo_packet(data: bytes) -> ServoPacket:
    """Decode a servo packet; :class:`PacketError` for a wrong magic or length."""
    if len(data) < _HEADER.size:
        raise PacketError(f"servo packet too short: {len(data)} bytes")
    magic, rate, count = _HEADER.unpack_from(data)
    n = _CHANNELS.get(magic)
    if n is None:
        raise PacketError(f"bad servo packet magic {magic}")
    pwm = _PWM[n]
    if len(data) != _HEADER.size + pwm.size:
        raise PacketError(f"servo packet of {n} channels must be {_HEADER.size + pwm.size} bytes")
    return ServoPacket(magic, rate, count, pwm.unpack_from(data, _HEADER.size))


def pack_servo_packet(packet: ServoPacket) -> bytes:
    """Encode a servo packet as ArduPilot does (for tests and tools)."""
    n = _CHANNELS.get(packet.magic)
    if n is None or len(packet.pwm_us) != n:
        raise PacketError(f"magic {packet.magic} with {len(packet.pwm_us)} channels")
    return _HEADER.pack(packet.magic, packet.frame_rate_hz, packet.frame_count) + _PWM[n].pack(
        *packet.pwm_us
    )


@dataclass(frozen=True, slots=True)
class EscParams:
    """The speed-controlled ESCs: PWM pulse width to rotor speed command.

    Parameters
    ----------
    pwm_min_us : float
        Pulse width at (and below) which the rotor is commanded to stop (MOT_PWM_MIN).
    pwm_max_us : float
        Pulse width that commands ``rotor_max_rpm`` (MOT_PWM_MAX).
    """

    pwm_min_us: float = 1000.0
    pwm_max_us: float = 2000.0


def rotor_cmd_from_pwm(
    pwm_us: Sequence[float], vehicle: VehicleParams, esc: EscParams | None = None
) -> Rotors:
    """Rotor speed commands (rpm, ``sitl.dynamics`` order) from servo channels 1..6 (µs)."""
    esc = esc or EscParams()
    if len(pwm_us) < 6:
        raise PacketError(f"need 6 motor channels, got {len(pwm_us)}")
    lo = esc.pwm_min_us
    rpm_max = vehicle.rotor_max_rpm
    k = rpm_max / (esc.pwm_max_us - lo)
    c = [(pwm_us[ch] - lo) * k for ch in _SERVO_OF_ROTOR]
    return (
        0.0 if c[0] < 0.0 else rpm_max if c[0] > rpm_max else c[0],
        0.0 if c[1] < 0.0 else rpm_max if c[1] > rpm_max else c[1],
        0.0 if c[2] < 0.0 else rpm_max if c[2] > rpm_max else c[2],
        0.0 if c[3] < 0.0 else rpm_max if c[3] > rpm_max else c[3],
        0.0 if c[4] < 0.0 else rpm_max if c[4] > rpm_max else c[4],
        0.0 if c[5] < 0.0 else rpm_max if c[5] > rpm_max else c[5],
    )


def pwm_for_rpm(rpm: float, vehicle: VehicleParams, esc: EscParams | None = None) -> float:
    """The pulse width (µs) that commands ``rpm`` (inverse of the ESC map)."""
    esc = esc or EscParams()
    return esc.pwm_min_us + (esc.pwm_max_us - esc.pwm_min_us) * rpm / vehicle.rotor_max_rpm


def _rotate_ned_to_body(q: Quat, v: Vec3) -> Vec3:
    """``v`` (NED) expressed in the body frame of attitude ``q`` (body -> NED): Rᵀ v."""
    w, x, y, z = q
    r00 = 1.0 - 2.0 * (y * y + z * z)
    r01 = 2.0 * (x * y - w * z)
    r02 = 2.0 * (x * z + w * y)
    r10 = 2.0 * (x * y + w * z)
    r11 = 1.0 - 2.0 * (x * x + z * z)
    r12 = 2.0 * (y * z - w * x)
    r20 = 2.0 * (x * z - w * y)
    r21 = 2.0 * (y * z + w * x)
    r22 = 1.0 - 2.0 * (x * x + y * y)
    a, b, c = v
    return (
        r00 * a + r10 * b + r20 * c,
        r01 * a + r11 * b + r21 * c,
        r02 * a + r12 * b + r22 * c,
    )


@dataclass
class FrameStats:
    """What the backend has seen of ArduPilot's frame counter."""

    stepped: int = 0
    resent: int = 0
    resets: int = 0
    lost: int = 0
    bad_packets: int = 0


@dataclass
class JsonPhysics:
    """The FPLIR airframe stepped frame by frame for ArduPilot's JSON interface.

    Parameters
    ----------
    vehicle : VehicleParams
        The airframe (Table 1).
    wind : Wind
        Steady wind and Dryden gusts (``sitl.wind``), a function of physics time: the same
        air as ``fplir-sitl``'s for the same ``--wind``, ``--gust`` and ``--seed``.
    start : RigidBodyState or None
        State at time 0; None: standing on the ground at ``start_ned_m``, facing
        ``start_yaw_rad``.
    start_ned_m, start_yaw_rad :
        Where the robot stands when ``start`` is None (down is ignored: it stands on the
        ground).
    esc : EscParams
        The PWM to rotor speed map.
    max_step_s : float
        Longest integration step; a longer frame is split into equal sub-steps.
    line : LineModel or None
        The conductors and towers (module docstring): landing, hanging and walking on the
        conductors, any other contact a collision.
    walk_channel : int
        The walking motor's servo channel (0-based), read only with a ``line``.

    Attributes
    ----------
    time_s : physics time, s (the sum of the frame steps since the start or last reset).
    contact : the line's contact at the last sub-step (``NO_CONTACT`` off the line).
    walk_cmd : the wheel command the motor controller drives, in [-1, 1] of the line's
        maximum walking speed (0: standing or braked).
    collision : the first collision (``collision with A1 at ...``: what and where), or "".
    state : the airframe state at ``time_s``.
    accel_ned_m_s2 : mean acceleration over the last frame, NED, m/s².
    stats : frame counter bookkeeping; ``warnings`` collects one line per lost-frame or
        reset event (the caller drains it).
    """

    vehicle: VehicleParams = field(default_factory=VehicleParams)
    wind: Wind = field(default_factory=Wind)
    start: RigidBodyState | None = None
    start_ned_m: Vec3 = (0.0, 0.0, 0.0)
    start_yaw_rad: float = 0.0
    esc: EscParams = field(default_factory=EscParams)
    max_step_s: float = 0.005
    line: LineModel | None = None
    walk_channel: int = WALK_CHANNEL
    time_s: float = field(default=0.0, init=False)
    contact: Contact = field(default=NO_CONTACT, init=False)
    walk_cmd: float = field(default=0.0, init=False)
    collision: str = field(default="", init=False)
    state: RigidBodyState = field(init=False)
    accel_ned_m_s2: Vec3 = field(default=(0.0, 0.0, 0.0), init=False)
    stats: FrameStats = field(default_factory=FrameStats, init=False)
    warnings: list[str] = field(default_factory=list, init=False)
    _last_frame: int | None = field(default=None, init=False, repr=False)
    _last_reply: bytes = field(default=b"", init=False, repr=False)
    # Per-frame caches (the hot path): the sub-steps of the last frame length and the wind at
    # the last time it was evaluated (the end of a frame is the start of the next one). Each
    # is recomputed when what it depends on changes: the results are the plain computation's.
    _steps_for: tuple[float, float, int, float] = field(
        default=(math.nan, math.nan, 0, 0.0), init=False, repr=False
    )
    _wind_for: tuple[Any, float, Vec3] = field(
        default=(None, math.nan, (0.0, 0.0, 0.0)), init=False, repr=False
    )

    def __post_init__(self) -> None:
        if not self.max_step_s > 0.0:
            raise ValueError(f"max_step_s must be positive, got {self.max_step_s}")
        if not 6 <= self.walk_channel < 32:
            raise ValueError(f"walk_channel must be 6..31 (0-based), got {self.walk_channel}")
        self.reset()

    def reset(self) -> None:
        """Back to the start state at time 0."""
        if self.start is not None:
            self.state = self.start
        else:
            n, e, _ = self.start_ned_m
            self.state = resting_state(n, e, self.start_yaw_rad)
        self.time_s = 0.0
        self.accel_ned_m_s2 = (0.0, 0.0, 0.0)
        self.contact = NO_CONTACT
        self.walk_cmd = 0.0
        self.collision = ""
        self._last_frame = None
        self._last_reply = b""

    # --- the physics step ---

    def step(self, pwm_us: Sequence[float], dt_s: float) -> dict[str, Any]:
        """Advance by ``dt_s`` with servo outputs ``pwm_us`` (µs, channel 1 first); the state.

        The frame is split into ``ceil(dt_s / max_step_s)`` equal sub-steps, each with the wind
        at its start time. Returns :meth:`state_dict` after the step.
        """
        self._advance(pwm_us, dt_s)
        return self.state_dict()

    def _advance(self, pwm_us: Sequence[float], dt_s: float) -> None:
        """:meth:`step` without building the state dict."""
        steps_dt, steps_max, n, h = self._steps_for
        if dt_s != steps_dt or self.max_step_s != steps_max:
            if not (dt_s > 0.0 and math.isfinite(dt_s)):
                raise ValueError(f"step must be positive and finite, got {dt_s}")
            n = max(1, math.ceil(dt_s / self.max_step_s - 1e-9))
            h = dt_s / n
            self._steps_for = (dt_s, self.max_step_s, n, h)
        if self.collision:
            # The wreck stays where it hit; ArduPilot's clock still advances with the replies.
            self.accel_ned_m_s2 = ZERO3
            self.time_s += dt_s
            return
        cmd = rotor_cmd_from_pwm(pwm_us, self.vehicle, self.esc)
        vehicle = self.vehicle
        st = self.state
        v0 = st.vel_ned_m_s
        t = self.time_s
        line = self.line
        if line is None:
            for _ in range(n):
                st = step(vehicle, st, cmd, self._wind_at(t), h)
                t += h
        else:
            ch = self.walk_channel
            walk = walk_cmd_from_pwm(pwm_us[ch]) if ch < len(pwm_us) else 0.0
            if walk == 0.0 and self.walk_cmd != 0.0 and ch < len(pwm_us):
                self.warnings.append(f"walk motor: {pwm_us[ch]} us on SERVO{ch + 1}, wheels braked")
            self.walk_cmd = walk
            for _ in range(n):
                c = line.contact(st, total_thrust_n(vehicle, st.rotor_rpm), walk)
                self.contact = c
                if c.collision:
                    self._crash(st, c)
                    self.time_s += dt_s
                    return
                external = (c.force_ned_n, c.torque_frd_nm, c.supported) if c.on_line else None
                st = step(vehicle, st, cmd, self._wind_at(t), h, external)
                t += h
        v1 = st.vel_ned_m_s
        self.accel_ned_m_s2 = (
            (v1[0] - v0[0]) / dt_s,
            (v1[1] - v0[1]) / dt_s,
            (v1[2] - v0[2]) / dt_s,
        )
        self.state = st
        self.time_s = t

    def _crash(self, st: RigidBodyState, c: Contact) -> None:
        """A collision: reported once, the wreck frozen where it hit, its rotors stopped."""
        self.collision = c.collision
        detail = f": {c.collision_detail}" if c.collision_detail else ""
        self.warnings.append(f"{c.collision}{detail}")
        self.accel_ned_m_s2 = ZERO3
        self.walk_cmd = 0.0
        self.state = RigidBodyState(
            pos_ned_m=st.pos_ned_m,
            vel_ned_m_s=ZERO3,
            quat_wxyz=st.quat_wxyz,
            rate_frd_rad_s=ZERO3,
            rotor_rpm=ZERO_ROTORS,
            on_ground=False,
        )

    def _wind_at(self, t_s: float) -> Vec3:
        """``self.wind.at(t_s)``, remembered for the next call at the same time."""
        wind, t_last, w = self._wind_for
        if t_s == t_last and wind is self.wind:
            return w
        w = self.wind.at(t_s)
        self._wind_for = (self.wind, t_s, w)
        return w

    def specific_force_body_m_s2(self) -> Vec3:
        """What an accelerometer reads, body FRD, m/s²: Rᵀ (a − g) with g = (0, 0, 9.81) NED."""
        an, ae, ad = self.accel_ned_m_s2
        return _rotate_ned_to_body(self.state.quat_wxyz, (an, ae, ad - GRAVITY_M_S2))

    def apparent_wind(self) -> tuple[float, float]:
        """Apparent wind (direction rad clockwise from the nose, 0 = head-on; speed m/s)."""
        st = self.state
        w = self._wind_at(self.time_s)
        vn, ve, _ = st.vel_ned_m_s
        # The air moves at (w - v) relative to the vehicle; it comes from the opposite way.
        from_n, from_e = vn - w[0], ve - w[1]
        speed = math.hypot(from_n, from_e)
        if speed < 1e-9:
            return (0.0, 0.0)
        qw, qx, qy, qz = st.quat_wxyz
        yaw = math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
        d = math.atan2(from_e, from_n) - yaw
        return (math.atan2(math.sin(d), math.cos(d)), speed)

    def state_dict(self) -> dict[str, Any]:
        """The JSON reply's fields for the current state (ArduPilot's names and units)."""
        st = self.state
        direction, speed = self.apparent_wind()
        return {
            "timestamp": self.time_s,
            "imu": {
                "gyro": list(st.rate_frd_rad_s),
                "accel_body": list(self.specific_force_body_m_s2()),
            },
            "position": list(st.pos_ned_m),
            "velocity": list(st.vel_ned_m_s),
            "quaternion": list(st.quat_wxyz),
            "windvane": {"direction": direction, "speed": speed},
        }

    # --- the lock-step protocol ---

    def handle_packet(self, packet: ServoPacket) -> bytes:
        """The reply to one servo packet (frame counting as in the module docstring)."""
        return self._frame(packet.frame_rate_hz, packet.frame_count, packet.pwm_us)

    def _frame(self, rate: int, count: int, pwm_us: Sequence[int]) -> bytes:
        last = self._last_frame
        if last is not None and count == last and self._last_reply:
            self.stats.resent += 1
            return self._last_reply
        if last is not None and count < last:
            self.stats.resets += 1
            self.warnings.append(
                f"frame count went back from {last} to {count}: ArduPilot restarted, "
                "vehicle reset to its start"
            )
            self.reset()
        elif last is not None and count > last + 1:
            self.stats.lost += count - last - 1
            self.warnings.append(f"frame count jumped from {last} to {count}: frames lost")
        if rate <= 0:
            raise PacketError(f"frame_rate must be positive, got {rate}")
        self._advance(pwm_us, 1.0 / rate)
        self.stats.stepped += 1
        self._last_frame = count
        self._last_reply = self.reply()
        return self._last_reply

    def reply(self) -> bytes:
        """:meth:`state_dict` as the JSON line ArduPilot reads (see :func:`encode_reply`).

        Numbers have 9 significant digits (ArduPilot reads them as 32-bit floats, position as
        double: 9 digits are 10 µm at 1 km), the timestamp 9 decimals (1 ns).

        """
        st = self.state
        a = self.specific_force_body_m_s2()
        wd, ws = self.apparent_wind()
        return _REPLY_FORMAT % (
            self.time_s,
            *st.rate_frd_rad_s,
            *a,
            *st.pos_ned_m,
            *st.vel_ned_m_s,
            *st.quat_wxyz,
            wd,
            ws,
        )

    def handle_datagram(self, data: bytes) -> bytes | None:
        """The reply to a datagram, or None for one that is not a servo packet (counted)."""
        try:
            if len(data) < _HEADER_MOTORS.size:
                raise PacketError(f"servo packet too short: {len(data)} bytes")
            fields = _HEADER_MOTORS.unpack_from(data)
            if _SIZES.get(fields[0]) != len(data):
                raise PacketError(f"bad servo packet: magic {fields[0]}, {len(data)} bytes")
            if self.line is not None:
                # The walking motor's channel too: the whole packet.
                return self._frame(
                    fields[1], fields[2], _PWM[_CHANNELS[fields[0]]].unpack_from(data, _HEADER.size)
                )
            return self._frame(fields[1], fields[2], fields[3:])
        except PacketError:
            self.stats.bad_packets += 1
            return None


def encode_reply(state: dict[str, Any]) -> bytes:
    """One JSON line as ArduPilot's parser needs it: compact, ``\\n`` before and after.

    ArduPilot's parser is not a JSON parser: it finds each key with ``strstr``, skips the two
    characters ``":`` and reads the value with ``sscanf``, so there must be no space after a
    colon, and every number must be finite.
    """
    return b"\n" + json.dumps(state, separators=(",", ":"), allow_nan=False).encode() + b"\n"
