"""The walk under our SITL as under ArduCopter: an RC override of the pass-through channel
(sitl/wheels.py ``RcOverrides``, sitl/commands.py), its parameters (SERVOn_FUNCTION,
RC_OVERRIDE_TIME, MAV_GCS_SYSID) readable and settable, and the override dropped after
RC_OVERRIDE_TIME of simulated time: the wheels braked by the deadman.

Messages go through real MAVLink 2 bytes, from a sender's sysid, into the SITL's ``Commands``;
its answers are parsed back.
"""

from __future__ import annotations

import math
from typing import Any

import pytest

from fplir_companion.files.conductorfile import load_conductors
from fplir_companion.mavlink import codec
from fplir_companion.mavlink._dialect import mavlink2
from fplir_companion.mission.wheels import (
    WALK_DEADMAN_S,
    WALK_REFRESH_S,
    deadman_text,
    walk_cmd_from_pwm,
    walk_pwm_us,
)
from sitl.commands import Commands
from sitl.line import LineModel, hanging_state
from sitl.sim import SEVERITY_WARNING, SimConfig, Simulation
from sitl.streams import Streams
from sitl.wheels import RcOverrides

CONDUCTORS = "config/conductors/two-spans.toml"
SYSID = 1


class _Wire:
    """What the SITL's encoder writes, parsed back."""

    def __init__(self) -> None:
        self.parser = mavlink2.MAVLink(None)
        self.msgs: list[Any] = []

    def write(self, data: bytes) -> None:
        self.msgs += self.parser.parse_buffer(bytes(data)) or []

    def params(self, name: str) -> list[float]:
        return [
            m.param_value for m in self.msgs if m.get_type() == "PARAM_VALUE" and m.param_id == name
        ]


class _Vehicle:
    """A hanging robot, the SITL's message handling in front of it."""

    def __init__(self, line: LineModel, sysid: int = SYSID, deadman_s: float = WALK_DEADMAN_S):
        self.sysid = sysid
        self.sim = Simulation(SimConfig(line=line, walk_deadman_s=deadman_s))
        self.sim.state = hanging_state(line, "A1", 10.0)
        self.wire = _Wire()
        mav = mavlink2.MAVLink(self.wire, srcSystem=sysid, srcComponent=1)
        streams = Streams(self.sim, mav, sysid, (0.0, 0.0, 0.0))
        self.commands = Commands(self.sim, mav, sysid, streams, lambda key: None)

    def send(self, msg: Any, sysid: int = SYSID, compid: int = 191) -> None:
        tx = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        (parsed,) = mavlink2.MAVLink(None).parse_buffer(msg.pack(tx))
        self.commands.handle(parsed)

    def walk(self, cmd: float, sysid: int = SYSID, channel: int = 9) -> None:
        self.send(codec.rc_override_message(SYSID, 1, channel, walk_pwm_us(cmd)), sysid)

    def param(self, name: str) -> float:
        self.wire.msgs.clear()
        self.send(codec.param_request_read_message(self.sysid, 1, name))
        (value,) = self.wire.params(name)
        return value

    def set_param(self, name: str, value: float) -> float:
        self.wire.msgs.clear()
        self.send(
            mavlink2.MAVLink_param_set_message(
                self.sysid, 1, name.encode(), value, mavlink2.MAV_PARAM_TYPE_REAL32
            )
        )
        (answer,) = self.wire.params(name)
        return answer


@pytest.fixture(scope="module")
def line() -> LineModel:
    return LineModel.of(load_conductors(CONDUCTORS))


# --- the pulse (pure, both sides) ---------------------------------------------------------------


def test_the_pulse_of_a_wheel_command_and_back() -> None:
    assert [walk_pwm_us(x) for x in (-1.0, -0.5, 0.0, 0.6, 1.0)] == [1100, 1300, 1500, 1740, 1900]
    assert walk_pwm_us(0.0012) == 1500  # round(1500.48)
    for cmd in (-1.0, -0.3, 0.05, 0.6, 1.0):
        assert walk_cmd_from_pwm(walk_pwm_us(cmd)) == pytest.approx(cmd, abs=1.25e-3)
    for bad in (math.nan, math.inf, 1.01, -1.5):
        with pytest.raises(ValueError, match=r"in \[-1, 1\]"):
            walk_pwm_us(bad)


@pytest.mark.parametrize(
    ("pwm_us", "cmd"),
    [
        (0, 0.0),  # no pulse: the override dropped, no RC input
        (899, 0.0),
        (2101, 0.0),
        (65535, 0.0),
        (1490, 0.0),  # the deadband
        (1510, 0.0),
        (1511, 11 / 400),
        (1489, -11 / 400),
        (1700, 0.5),
        (2000, 1.0),  # clamped
        (900, -1.0),
        (2100, 1.0),
    ],
)
def test_what_a_motor_controller_reads_from_a_pulse(pwm_us: int, cmd: float) -> None:
    assert walk_cmd_from_pwm(pwm_us) == pytest.approx(cmd)


# --- the override rule (pure) -------------------------------------------------------------------


def _chans(channel: int, value: int) -> list[int]:
    chans = [65535] * 8 + [0] * 10
    chans[channel - 1] = value
    return chans


def test_only_the_gcs_s_override_of_the_pass_through_channel_reaches_the_wheels() -> None:
    rc = RcOverrides(gcs_sysid=1)
    assert rc.motor_channel() == 9 and rc.functions[9] == 1
    assert rc.wheel_command(1, _chans(9, 1700)) == 0.5
    assert rc.wheel_command(255, _chans(9, 1700)) is None  # not MAV_GCS_SYSID
    assert rc.wheel_command(1, _chans(10, 1700)) is None  # not the motor's channel
    assert rc.wheel_command(1, _chans(9, 0)) is None  # left as it is
    assert rc.wheel_command(1, _chans(9, 65535)) is None
    assert rc.wheel_command(1, _chans(9, 65534)) == 0.0  # released: no RC input, no pulse
    rc.functions[9] = 0
    assert rc.motor_channel() is None and rc.wheel_command(1, _chans(9, 1700)) is None
    rc.functions[12] = 62  # RCIN12
    assert rc.motor_channel() == 12 and rc.wheel_command(1, _chans(12, 1300)) == -0.5
    rc.enabled = False  # RC_OVERRIDE_TIME 0
    assert rc.wheel_command(1, _chans(12, 1300)) is None


# --- in the SITL: parameters, overrides, the timeout --------------------------------------------


def test_the_parameters_read_as_the_fplir_s_parameter_file_sets_them(line: LineModel) -> None:
    v = _Vehicle(line, sysid=7)
    assert v.param("SERVO9_FUNCTION") == 1.0
    assert [v.param(f"SERVO{n}_FUNCTION") for n in range(10, 17)] == [0.0] * 7
    assert v.param("RC_OVERRIDE_TIME") == pytest.approx(WALK_DEADMAN_S)
    assert v.param("MAV_GCS_SYSID") == 7.0  # the SITL's --sysid
    assert _Vehicle(line, deadman_s=math.inf).param("RC_OVERRIDE_TIME") == -1.0


def test_the_parameters_are_set_by_param_set_and_refused_out_of_range(line: LineModel) -> None:
    v = _Vehicle(line)
    assert v.set_param("SERVO9_FUNCTION", 0.0) == 0.0
    assert v.set_param("SERVO9_FUNCTION", 1.5) == 0.0  # an integer parameter: unchanged
    assert v.set_param("MAV_GCS_SYSID", 255.0) == 255.0
    assert v.set_param("MAV_GCS_SYSID", 0.0) == 255.0
    assert v.set_param("RC_OVERRIDE_TIME", 3.0) == 3.0
    assert v.sim.wheels.deadman_s == 3.0
    assert v.set_param("RC_OVERRIDE_TIME", -0.5) == 3.0
    assert v.set_param("RC_OVERRIDE_TIME", -1.0) == -1.0 and math.isinf(v.sim.wheels.deadman_s)
    assert v.set_param("RC_OVERRIDE_TIME", 0.0) == 0.0 and not v.commands.rc.enabled


def test_an_override_walks_and_without_a_refresh_is_dropped_after_rc_override_time(
    line: LineModel,
) -> None:
    v = _Vehicle(line)
    sim = v.sim
    sim.run_for(0.5)
    for _ in range(round(1.0 / WALK_REFRESH_S)):
        v.walk(1.0)  # 1900 µs on channel 9, refreshed as the service does
        sim.run_for(WALK_REFRESH_S)
    assert sim.walk_cmd == 1.0
    assert sim.state.vel_ned_m_s[0] == pytest.approx(0.5, abs=0.01)  # A1 runs north
    v.walk(1.0)
    sim.pop_statustexts()
    t_last = sim.time_s
    p0 = sim.state.pos_ned_m
    while sim.walk_cmd != 0.0:
        sim.step()
        assert sim.time_s - t_last < 1.0
    # Dropped RC_OVERRIDE_TIME after the last override (to one step): the wheels braked.
    assert sim.time_s - sim.dt_s - t_last == pytest.approx(WALK_DEADMAN_S, abs=sim.dt_s)
    assert sim.pop_statustexts() == [(SEVERITY_WARNING, deadman_text(WALK_DEADMAN_S))]
    sim.run_for(1.0)
    assert abs(sim.state.vel_ned_m_s[0]) < 0.01
    assert math.dist(p0[:2], sim.state.pos_ned_m[:2]) <= 0.25


def test_a_longer_rc_override_time_holds_the_override_longer(line: LineModel) -> None:
    v = _Vehicle(line)
    v.set_param("RC_OVERRIDE_TIME", 1.0)
    v.walk(0.5)
    v.sim.run_for(0.9)
    assert v.sim.walk_cmd == pytest.approx(0.5)
    v.sim.run_for(0.2)
    assert v.sim.walk_cmd == 0.0


@pytest.mark.parametrize(
    ("param", "value", "sender", "channel"),
    [
        ("MAV_GCS_SYSID", 255.0, SYSID, 9),  # from a system that is not MAV_GCS_SYSID
        ("SERVO9_FUNCTION", 0.0, SYSID, 9),  # no output passes channel 9 through
        ("RC_OVERRIDE_TIME", 0.0, SYSID, 9),  # overrides off
        (None, None, 42, 9),  # another sender, MAV_GCS_SYSID as it is
        (None, None, SYSID, 10),  # channel 10 passes nothing to the motor
    ],
)
def test_an_override_that_does_not_reach_the_motor_moves_nothing(
    line: LineModel, param: str | None, value: float | None, sender: int, channel: int
) -> None:
    v = _Vehicle(line)
    if param is not None and value is not None:
        v.set_param(param, value)
    v.walk(1.0, sysid=sender, channel=channel)
    v.sim.run_for(0.2)
    assert v.sim.walk_cmd == 0.0


def test_another_pass_through_channel_drives_the_motor_once_set_up(line: LineModel) -> None:
    v = _Vehicle(line)
    v.set_param("SERVO9_FUNCTION", 0.0)
    v.set_param("SERVO11_FUNCTION", 61.0)  # RCIN11
    v.walk(-0.5, channel=11)
    v.sim.run_for(0.1)
    assert v.sim.walk_cmd == pytest.approx(-0.5)
    v.send(codec.rc_override_message(SYSID, 1, 11, 65534))  # released to the radio: none
    v.sim.run_for(0.01)
    assert v.sim.walk_cmd == 0.0


def test_do_set_actuator_still_walks_px4_s_way(line: LineModel) -> None:
    v = _Vehicle(line)
    v.send(codec.command_long_message(SYSID, 1, 187, (0.6,)))
    acks = [m for m in v.wire.msgs if m.get_type() == "COMMAND_ACK"]
    assert [(a.command, a.result) for a in acks] == [(187, 0)]
    v.sim.run_for(0.1)
    assert v.sim.walk_cmd == pytest.approx(0.6)  # a REAL32 param1
