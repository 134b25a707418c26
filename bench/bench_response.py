"""GUIDED velocity response of ArduCopter SITL and of fplir-sitl, side by side (printed, not asserted).

Both autopilots take off to 3 m in GUIDED and are then flown by SET_POSITION_TARGET_LOCAL_NED
(frame LOCAL_NED, velocity + yaw; type_mask 0x09C7, or 0x0807 with the acceleration field),
streamed at 20 Hz of *vehicle* time: the sender sends on the LOCAL_POSITION_NED (100 Hz) whose
time_boot_ms reaches the next 50 ms mark, so the result does not depend on how fast the machine
is (both SITLs are lock-stepped in vehicle time). Everything is measured from LOCAL_POSITION_NED,
in vehicle time, from the vehicle time of the message that triggered the first setpoint of a test:

* ``step``: a 0.5 and a 0.2 m/s north velocity step: dead time (to 5 %), 10-90 % rise time,
  overshoot, settling time to +-5 %. ``step + af=0``: the same with the acceleration field
  present (zero), as the companion sends on straight legs.
* ``ramp``: 0 -> 0.5 m/s at 0.5 m/s² (1 s), without and with the acceleration feed-forward
  (0.5 m/s² along the ramp): how far the velocity lags the ramp (s), overshoot.
* ``turn``: at 0.5 m/s, the velocity direction turned by 90° at once, and along a 2 s arc
  (45°/s) without and with the centripetal acceleration as feed-forward: time to 45° and to 90 %
  of the turn, the speed dip, and the direction lag along the arc (s).
* ``timeout``: setpoints stop while flying at 0.5 m/s: when the brake starts after the last
  setpoint (GUID_TIMEOUT = 3 s), its peak deceleration, the stopping distance, and the drift
  after the stop. ``brake zero`` / ``brake NaN``: the same after a zero velocity setpoint
  (streamed) or one setpoint with a NaN velocity, from 0.5 and 1.0 m/s.

ArduCopter runs its built-in hexarotor (``--model hexa``, ArduPilot's own default parameters);
fplir-sitl flies the 38 kg FPLIR. The airframes differ, so only the autopilot's behaviour
(command shaping, use of the feed-forward, timeouts, brake) is comparable one to one. A third
column flies our autopilot in-process (``sitl.sim``, no sockets) on the FPLIR body with
ArduCopter's hexa's fast motors and drag per unit mass, to tell the airframe's share from the
autopilot's; see docs/sitl.md, "Compared with ArduCopter".

Run: ``ARDUCOPTER_BIN=/path/to/arducopter .venv/bin/python bench/bench_response.py
[--speedup N] [--only arducopter|fplir|hexa-like]``. ``--speedup`` (default 2) is where neither
SITL's result depends on machine load. Without ARDUCOPTER_BIN the ArduCopter column is
skipped with one line.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from fplir_companion.mavlink.groundstation import GroundStation
from fplir_companion.sim.ardupilot_binary import arducopter_from_env
from fplir_companion.sim.ardupilot_process import start_arducopter
from fplir_companion.sim.sitl_process import start_sitl
from sitl.autopilot import FRAME_LOCAL_NED as AP_FRAME_LOCAL_NED
from sitl.autopilot import Mode, decode_position_target
from sitl.dynamics import VehicleParams
from sitl.sim import SimConfig, Simulation

Vec3 = tuple[float, float, float]
#: A setpoint: velocity and acceleration feed-forward (None: the acceleration group is masked).
Command = tuple[Vec3, Vec3 | None]
#: Segment time (s) -> the setpoint to send then, or None to send nothing.
Profile = Callable[[float], Command | None]

GUIDED = 4
LOCAL_POSITION_NED_ID = 32
ATTITUDE_ID = 30
SETPOINT_PERIOD_S = 0.05  # 20 Hz of vehicle time
POSITION_RATE_HZ = 100.0
MASK_VEL_YAW = 0x09C7  # ignore position, acceleration, yaw rate
MASK_VEL_ACC_YAW = 0x0807  # ignore position, yaw rate
FRAME_LOCAL_NED = 1
ZERO: Vec3 = (0.0, 0.0, 0.0)
NAN3: Vec3 = (math.nan, math.nan, math.nan)
SETTLE_S = 4.0  # zero-velocity hover before every test
CRUISE_S = 6.0  # straight flight before a turn, a brake or a timeout
GUID_TIMEOUT_S = 3.0  # both autopilots' default


@dataclass(frozen=True)
class Sample:
    """One LOCAL_POSITION_NED: segment time (s), position (m) and velocity (m/s), NED."""

    t: float
    pos: Vec3
    vel: Vec3


@dataclass
class Trace:
    """The samples of one segment, and the segment time of the last setpoint sent."""

    samples: list[Sample]
    last_send_s: float


# --------------------------------------------------------------------------- flying


class Flight:
    """One GUIDED vehicle flown by setpoints paced by its own LOCAL_POSITION_NED time."""

    def __init__(self, gs: GroundStation) -> None:
        self.gs = gs
        self.yaw_rad = 0.0

    def _sample(self, timeout_s: float = 10.0) -> Any:
        m = self.gs.recv("LOCAL_POSITION_NED", timeout_s)
        if m is None:
            raise TimeoutError("no LOCAL_POSITION_NED")
        return m

    def send(self, cmd: Command) -> None:
        vel, acc = cmd
        mask = MASK_VEL_YAW if acc is None else MASK_VEL_ACC_YAW
        a = ZERO if acc is None else acc
        self.gs.conn.mav.set_position_target_local_ned_send(
            0,
            self.gs.target_sysid,
            self.gs.target_compid,
            FRAME_LOCAL_NED,
            mask,
            0.0,
            0.0,
            0.0,
            *vel,
            *a,
            self.yaw_rad,
            0.0,
        )

    def take_off(self, alt_m: float = 3.0, wait_ekf: bool = True) -> None:
        gs = self.gs
        if wait_ekf:
            gs.wait_ready_to_arm(180.0)
        gs.request_streams({LOCAL_POSITION_NED_ID: POSITION_RATE_HZ, ATTITUDE_ID: 10.0})
        gs.set_mode(GUIDED)
        for attempt in range(10):
            try:
                gs.arm()
                break
            except Exception:
                if attempt == 9:
                    raise
                time.sleep(1.0)
        gs.takeoff(alt_m)
        deadline = time.monotonic() + 120.0
        while time.monotonic() < deadline:
            m = self._sample()
            if -m.z > alt_m - 0.1 and abs(m.vz) < 0.1:
                break
        else:
            raise TimeoutError("take-off did not reach its altitude")
        att = gs.recv("ATTITUDE", 10.0)
        if att is None:
            raise TimeoutError("no ATTITUDE")
        self.yaw_rad = float(att.yaw)

    def segment(self, duration_s: float, profile: Profile) -> Trace:
        """Fly ``profile`` for ``duration_s`` of vehicle time; the samples from its start."""
        t0: float | None = None
        next_send = 0
        last_send = -math.inf
        out: list[Sample] = []
        while True:
            m = self._sample()
            t_abs = m.time_boot_ms / 1000.0
            if t0 is None:
                t0 = t_abs
            t = t_abs - t0
            if t > duration_s:
                return Trace(out, last_send)
            out.append(Sample(t, (m.x, m.y, m.z), (m.vx, m.vy, m.vz)))
            if t + 1e-6 >= next_send * SETPOINT_PERIOD_S:
                cmd = profile(t)
                if cmd is not None:
                    self.send(cmd)
                    last_send = t
                next_send = math.floor(t / SETPOINT_PERIOD_S + 1e-6) + 1


class SimFlight:
    """The same flying, in this process on ``sitl.sim`` (no sockets): 400 Hz physics, samples
    at 100 Hz and setpoints at 20 Hz exactly as over MAVLink, with zero transport delay."""

    def __init__(self, vehicle: VehicleParams) -> None:
        self.sim = Simulation(SimConfig(vehicle=vehicle))
        self.yaw_rad = 0.0
        ap = self.sim.autopilot
        ap.set_mode(Mode.GUIDED, 0.0)
        ap.arm(0.0)
        ap.takeoff(3.0, 0.0)
        for _ in range(round(60.0 / self.sim.dt_s)):
            self.sim.step()
            st = self.sim.state
            if -st.pos_ned_m[2] > 2.9 and abs(st.vel_ned_m_s[2]) < 0.1:
                return
        raise TimeoutError("take-off did not reach its altitude")

    def segment(self, duration_s: float, profile: Profile) -> Trace:
        sim = self.sim
        per_sample = round(1.0 / (POSITION_RATE_HZ * sim.dt_s))
        k0 = sim.steps
        next_send = 0
        last_send = -math.inf
        out: list[Sample] = []
        while True:
            k = sim.steps - k0
            t = k * sim.dt_s
            if t > duration_s + 1e-9:
                return Trace(out, last_send)
            if k % per_sample == 0:
                st = sim.state
                out.append(Sample(t, st.pos_ned_m, st.vel_ned_m_s))
                if t + 1e-6 >= next_send * SETPOINT_PERIOD_S:
                    cmd = profile(t)
                    if cmd is not None:
                        vel, acc = cmd
                        mask = MASK_VEL_YAW if acc is None else MASK_VEL_ACC_YAW
                        target = decode_position_target(
                            AP_FRAME_LOCAL_NED, mask, ZERO, vel, acc or ZERO, self.yaw_rad, 0.0, st
                        )
                        sim.autopilot.set_position_target(target, sim.time_s)
                        last_send = t
                    next_send = math.floor(t / SETPOINT_PERIOD_S + 1e-6) + 1
            sim.step()


class Flyer(Protocol):
    """What the programme needs: fly a profile for a while, get the samples."""

    def segment(self, duration_s: float, profile: Profile) -> Trace: ...


#: The FPLIR body with the two airframe properties in which ArduCopter's SITL hexa differs most
#: for this comparison: fast motors (10 ms instead of 50 ms) and the drag per unit mass that
#: ArduCopter's hexa shows (0.12 m/s² of acceleration demand at 0.5 m/s, i.e. 0.24 /s: 9 N·s/m
#: on 38 kg). Flown in-process by our autopilot, it separates airframe from autopilot.
HEXA_LIKE = VehicleParams(motor_tau_s=0.01, drag_linear_n_s_m=9.0)


def hover() -> Profile:
    return lambda t: (ZERO, None)


def constant(vel: Vec3, acc: Vec3 | None = None) -> Profile:
    return lambda t: (vel, acc)


def then(first: Profile, switch_s: float, second: Profile) -> Profile:
    """``first`` until ``switch_s``, then ``second`` (given the time since the switch)."""
    return lambda t: first(t) if t < switch_s else second(t - switch_s)


def ramp(speed: float, accel: float, with_ff: bool) -> Profile:
    def f(t: float) -> Command:
        v = min(accel * t, speed)
        ff: Vec3 | None = None
        if with_ff:
            ff = (accel if accel * t < speed else 0.0, 0.0, 0.0)
        return ((v, 0.0, 0.0), ff)

    return f


def arc(speed: float, turn_s: float, with_ff: bool) -> Profile:
    """North -> east along an arc: the direction turns by 90° in ``turn_s`` at constant speed."""
    w = (math.pi / 2.0) / turn_s

    def f(t: float) -> Command:
        psi = min(w * max(t, 0.0), math.pi / 2.0)
        v = (speed * math.cos(psi), speed * math.sin(psi), 0.0)
        ff: Vec3 | None = None
        if with_ff:
            a = speed * w if 0.0 <= t < turn_s else 0.0
            ff = (-a * math.sin(psi), a * math.cos(psi), 0.0)
        return (v, ff)

    return f


def once(cmd: Command) -> Profile:
    sent = [False]

    def f(t: float) -> Command | None:
        if sent[0]:
            return None
        sent[0] = True
        return cmd

    return f


# --------------------------------------------------------------------------- metrics


def _cross(ts: Sequence[float], ys: Sequence[float], level: float, start: int = 0) -> float:
    """First time (interpolated) at or after index ``start`` where ``ys`` reaches ``level``."""
    for i in range(max(start, 1), len(ys)):
        if ys[i - 1] < level <= ys[i]:
            f = (level - ys[i - 1]) / (ys[i] - ys[i - 1])
            return ts[i - 1] + f * (ts[i] - ts[i - 1])
    if ys and ys[0] >= level and start == 0:
        return ts[0]
    return math.nan


def _settle(ts: Sequence[float], ys: Sequence[float], band: float) -> float:
    """Time after which ``|y - 1|`` stays within ``band`` (interpolated at the last exit)."""
    last = -1
    for i, y in enumerate(ys):
        if abs(y - 1.0) > band:
            last = i
    if last < 0:
        return ts[0]
    if last + 1 >= len(ys):
        return math.nan
    e0, e1 = abs(ys[last] - 1.0) - band, abs(ys[last + 1] - 1.0) - band
    f = e0 / (e0 - e1) if e0 != e1 else 1.0
    return ts[last] + f * (ts[last + 1] - ts[last])


def _index_at(samples: Sequence[Sample], t: float) -> int:
    for i, s in enumerate(samples):
        if s.t >= t:
            return i
    return len(samples) - 1


def step_metrics(trace: Trace, step: float, t_step: float = 0.0) -> dict[str, float]:
    """Dead time, rise, overshoot and settling of the north velocity after a step at ``t_step``."""
    s = trace.samples[_index_at(trace.samples, t_step) :]
    v0 = s[0].vel[0]
    ts = [x.t - t_step for x in s]
    ys = [(x.vel[0] - v0) / step for x in s]
    return {
        "dead": _cross(ts, ys, 0.05),
        "rise": _cross(ts, ys, 0.9) - _cross(ts, ys, 0.1),
        "overshoot": 100.0 * max(0.0, max(ys) - 1.0),
        "settle": _settle(ts, ys, 0.05),
    }


def ramp_metrics(trace: Trace, speed: float, accel: float) -> dict[str, float]:
    """Lag of the velocity behind the ramp (mean over its second half, s), overshoot, settle."""
    ramp_s = speed / accel
    lags = [
        (accel * x.t - x.vel[0]) / accel for x in trace.samples if 0.5 * ramp_s <= x.t <= ramp_s
    ]
    ts = [x.t for x in trace.samples]
    ys = [x.vel[0] / speed for x in trace.samples]
    return {
        "lag": sum(lags) / len(lags),
        "overshoot": 100.0 * max(0.0, max(ys) - 1.0),
        "settle": _settle(ts, ys, 0.05) - ramp_s,
    }


def _direction_deg(v: Vec3) -> float:
    return math.degrees(math.atan2(v[1], v[0]))


def turn_metrics(trace: Trace, t_turn: float, speed: float, turn_s: float) -> dict[str, float]:
    """How the velocity direction follows a 90° turn (north -> east) starting at ``t_turn``."""
    s = [x for x in trace.samples if x.t >= t_turn]
    ts = [x.t - t_turn for x in s]
    th = [_direction_deg(x.vel) for x in s]
    sp = [math.hypot(x.vel[0], x.vel[1]) for x in s if x.t - t_turn <= turn_s + 3.0]
    out = {
        "t45": _cross(ts, th, 45.0) - 0.5 * turn_s,
        "t90pct": _cross(ts, th, 81.0) - 0.9 * turn_s,
        "overshoot_deg": max(0.0, max(th) - 90.0),
        "speed_dip": 100.0 * (1.0 - min(sp) / speed),
    }
    if turn_s > 0.0:
        w = 90.0 / turn_s
        lags = [(w * t - a) / w for t, a in zip(ts, th, strict=True) if 0.5 * turn_s <= t <= turn_s]
        out["lag"] = sum(lags) / len(lags)
    return out


def brake_metrics(trace: Trace, t_brake: float) -> dict[str, float]:
    """Brake along the initial direction of travel from ``t_brake`` (the command, s)."""
    s = trace.samples
    i0 = _index_at(s, t_brake)
    v_start = s[i0].vel
    speed0 = math.hypot(v_start[0], v_start[1])
    ux, uy = v_start[0] / speed0, v_start[1] / speed0
    ts = [x.t - t_brake for x in s[i0:]]
    u = [(x.vel[0] * ux + x.vel[1] * uy) / speed0 for x in s[i0:]]
    along = [(x.pos[0] - s[i0].pos[0]) * ux + (x.pos[1] - s[i0].pos[1]) * uy for x in s[i0:]]
    neg = [-y for y in u]
    start = _cross(ts, neg, -0.95)
    decel = [
        -(u[i + 2] - u[i - 2]) * speed0 / (ts[i + 2] - ts[i - 2]) for i in range(2, len(u) - 2)
    ]
    stop_i = next((i for i, y in enumerate(u) if y < 0.02), len(u) - 1)
    return {
        "start": start,
        "t10": _cross(ts, neg, -0.10),
        "decel_peak": max(decel),
        "distance": along[stop_i],
        "reverse": 100.0 * max(0.0, -min(u)),
        "drift": along[-1] - along[stop_i],
    }


# --------------------------------------------------------------------------- the programme


Results = dict[str, dict[str, float]]


def programme(f: Flyer) -> Results:
    """Every test, in order, each after a zero-velocity hover; the metrics by test name."""
    r: Results = {}

    def settle() -> None:
        f.segment(SETTLE_S, hover())

    for speed in (0.5, 0.2):
        settle()
        r[f"step {speed:g}"] = step_metrics(f.segment(10.0, constant((speed, 0, 0))), speed)
        r[f"brake zero {speed:g}"] = brake_metrics(f.segment(6.0, hover()), 0.0)
    settle()
    tr = f.segment(10.0, constant((0.5, 0, 0), ZERO))
    r["step 0.5 af=0"] = step_metrics(tr, 0.5)
    f.segment(6.0, hover())
    for ff in (False, True):
        settle()
        r[f"ramp ff={int(ff)}"] = ramp_metrics(f.segment(8.0, ramp(0.5, 0.5, ff)), 0.5, 0.5)
        f.segment(6.0, hover())
    settle()
    tr = f.segment(CRUISE_S + 6.0, then(constant((0.5, 0, 0)), CRUISE_S, constant((0, 0.5, 0))))
    r["turn 90 step"] = turn_metrics(tr, CRUISE_S, 0.5, 0.0)
    f.segment(6.0, hover())
    for ff in (False, True):
        settle()
        prof = then(constant((0.5, 0, 0)), CRUISE_S, arc(0.5, 2.0, ff))
        r[f"turn 90 arc ff={int(ff)}"] = turn_metrics(
            f.segment(CRUISE_S + 6.0, prof), CRUISE_S, 0.5, 2.0
        )
        f.segment(6.0, hover())
    settle()
    tr = f.segment(CRUISE_S + 10.0, then(constant((0.5, 0, 0)), CRUISE_S, lambda t: None))
    # Distances from the moment GUID_TIMEOUT (3 s) has passed; the start from the last setpoint.
    m = brake_metrics(tr, tr.last_send_s + GUID_TIMEOUT_S)
    m["start"] += GUID_TIMEOUT_S
    r["timeout 0.5"] = m
    for speed in (1.0,):
        settle()
        tr = f.segment(CRUISE_S + 6.0, then(constant((speed, 0, 0)), CRUISE_S, hover()))
        r[f"brake zero {speed:g}"] = brake_metrics(tr, CRUISE_S)
    for speed in (0.5, 1.0):
        settle()
        tr = f.segment(CRUISE_S + 8.0, then(constant((speed, 0, 0)), CRUISE_S, once((NAN3, None))))
        r[f"brake NaN {speed:g}"] = brake_metrics(tr, CRUISE_S)
    settle()
    return r


def run_arducopter(speedup: float) -> Results | None:
    found = arducopter_from_env()
    if found is None:
        print("ArduCopter: skipped (ARDUCOPTER_BIN is not set)")
        return None
    binary, defaults = found
    ac = start_arducopter(binary=binary, defaults=defaults, speedup=speedup, model="hexa")
    try:
        with GroundStation(ac.gcs_url, heartbeat_timeout_s=60.0) as gs:
            f = Flight(gs)
            f.take_off(3.0, wait_ekf=True)
            return programme(f)
    finally:
        ac.stop()


def run_fplir(speedup: float) -> Results:
    sitl = start_sitl(speedup=speedup, serve_tcp=True, start_ned_m=(0.0, 0.0, 0.0))
    try:
        with GroundStation(sitl.tcp_url, heartbeat_timeout_s=15.0) as gs:
            f = Flight(gs)
            f.take_off(3.0, wait_ekf=False)
            return programme(f)
    finally:
        sitl.stop()


def run_in_process(vehicle: VehicleParams) -> Results:
    return programme(SimFlight(vehicle))


# --------------------------------------------------------------------------- report

ROWS: list[tuple[str, str, str, str]] = [
    # test, metric, label, unit
    ("step 0.5", "dead", "0.5 m/s step: dead time (5 %)", "s"),
    ("step 0.5", "rise", "0.5 m/s step: rise 10-90 %", "s"),
    ("step 0.5", "overshoot", "0.5 m/s step: overshoot", "%"),
    ("step 0.5", "settle", "0.5 m/s step: settling +-5 %", "s"),
    ("step 0.2", "dead", "0.2 m/s step: dead time (5 %)", "s"),
    ("step 0.2", "rise", "0.2 m/s step: rise 10-90 %", "s"),
    ("step 0.2", "overshoot", "0.2 m/s step: overshoot", "%"),
    ("step 0.2", "settle", "0.2 m/s step: settling +-5 %", "s"),
    ("step 0.5 af=0", "dead", "0.5 m/s step, af=0 sent: dead time", "s"),
    ("step 0.5 af=0", "rise", "0.5 m/s step, af=0 sent: rise", "s"),
    ("step 0.5 af=0", "overshoot", "0.5 m/s step, af=0 sent: overshoot", "%"),
    ("ramp ff=0", "lag", "ramp 0.5 m/s² no ff: lag", "s"),
    ("ramp ff=0", "overshoot", "ramp 0.5 m/s² no ff: overshoot", "%"),
    ("ramp ff=1", "lag", "ramp 0.5 m/s² with ff: lag", "s"),
    ("ramp ff=1", "overshoot", "ramp 0.5 m/s² with ff: overshoot", "%"),
    ("turn 90 step", "t45", "90° turn at once: time to 45°", "s"),
    ("turn 90 step", "t90pct", "90° turn at once: time to 81°", "s"),
    ("turn 90 step", "overshoot_deg", "90° turn at once: direction overshoot", "°"),
    ("turn 90 step", "speed_dip", "90° turn at once: speed dip", "%"),
    ("turn 90 arc ff=0", "lag", "90° arc 2 s no ff: direction lag", "s"),
    ("turn 90 arc ff=0", "overshoot_deg", "90° arc 2 s no ff: overshoot", "°"),
    ("turn 90 arc ff=1", "lag", "90° arc 2 s with ff: direction lag", "s"),
    ("turn 90 arc ff=1", "overshoot_deg", "90° arc 2 s with ff: overshoot", "°"),
    ("timeout 0.5", "start", "timeout at 0.5 m/s: brake starts after last setpoint", "s"),
    ("timeout 0.5", "decel_peak", "timeout at 0.5 m/s: peak deceleration", "m/s²"),
    ("timeout 0.5", "distance", "timeout at 0.5 m/s: stopping distance (after 3 s)", "m"),
    ("timeout 0.5", "drift", "timeout at 0.5 m/s: drift after the stop", "m"),
    ("brake zero 0.5", "start", "zero setpoint at 0.5 m/s: dead time", "s"),
    ("brake zero 0.5", "t10", "zero setpoint at 0.5 m/s: time to 10 %", "s"),
    ("brake zero 0.5", "decel_peak", "zero setpoint at 0.5 m/s: peak deceleration", "m/s²"),
    ("brake zero 0.5", "distance", "zero setpoint at 0.5 m/s: stopping distance", "m"),
    ("brake zero 1", "t10", "zero setpoint at 1 m/s: time to 10 %", "s"),
    ("brake zero 1", "decel_peak", "zero setpoint at 1 m/s: peak deceleration", "m/s²"),
    ("brake zero 1", "distance", "zero setpoint at 1 m/s: stopping distance", "m"),
    ("brake NaN 0.5", "t10", "NaN setpoint at 0.5 m/s: time to 10 %", "s"),
    ("brake NaN 0.5", "decel_peak", "NaN setpoint at 0.5 m/s: peak deceleration", "m/s²"),
    ("brake NaN 0.5", "distance", "NaN setpoint at 0.5 m/s: stopping distance", "m"),
    ("brake NaN 1", "t10", "NaN setpoint at 1 m/s: time to 10 %", "s"),
    ("brake NaN 1", "decel_peak", "NaN setpoint at 1 m/s: peak deceleration", "m/s²"),
    ("brake NaN 1", "distance", "NaN setpoint at 1 m/s: stopping distance", "m"),
    ("brake NaN 1", "reverse", "NaN setpoint at 1 m/s: reverse speed", "%"),
    ("brake NaN 1", "drift", "NaN setpoint at 1 m/s: drift after the stop", "m"),
]


def _fmt(x: float | None) -> str:
    if x is None:
        return "-"
    if math.isnan(x):
        return "n/a"
    return f"{x:.2f}" if abs(x) < 100 else f"{x:.0f}"


def print_table(columns: list[tuple[str, Results | None]]) -> None:
    head = "| measure | unit | " + " | ".join(name for name, _ in columns) + " |"
    print(head)
    print("|---|---|" + "---|" * len(columns))
    for test, metric, label, unit in ROWS:
        cells = []
        for _, res in columns:
            cells.append(_fmt(None if res is None else res.get(test, {}).get(metric)))
        print(f"| {label} | {unit} | " + " | ".join(cells) + " |")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--speedup", type=float, default=2.0, help="both SITLs (default 2)")
    ap.add_argument("--only", choices=("arducopter", "fplir", "hexa-like"), default=None)
    args = ap.parse_args(argv)
    columns: list[tuple[str, Results | None]] = []
    if args.only in (None, "arducopter"):
        t = time.monotonic()
        res = run_arducopter(args.speedup)
        if res is not None:
            print(f"ArduCopter hexa: {time.monotonic() - t:.0f} s wall", file=sys.stderr)
            columns.append((f"ArduCopter hexa (x{args.speedup:g})", res))
    if args.only in (None, "fplir"):
        t = time.monotonic()
        columns.append((f"fplir-sitl (x{args.speedup:g})", run_fplir(args.speedup)))
        print(f"fplir-sitl: {time.monotonic() - t:.0f} s wall", file=sys.stderr)
    if args.only in (None, "hexa-like"):
        columns.append(
            ("our autopilot, hexa-like airframe (in-process)", run_in_process(HEXA_LIKE))
        )
    if columns:
        print_table(columns)
    return 0


if __name__ == "__main__":
    os.environ.setdefault("MAVLINK20", "1")
    raise SystemExit(main())
