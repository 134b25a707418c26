"""The line under ArduCopter: the JSON physics with the conductors and the walking motor's pulse
(sitl/ardupilot_json.py with sitl/line.py), frame by frame, without ArduCopter."""

from __future__ import annotations

import math

import pytest

from fplir_companion.files.conductorfile import load_conductors
from sitl.ardupilot_json import WALK_CHANNEL, JsonPhysics
from sitl.dynamics import RigidBodyState, quat_from_yaw
from sitl.line import LineModel, hanging_state

CONDUCTORS = "config/conductors/two-spans.toml"
#: ArduCopter's frame: 400 Hz, 16 channels; motors stopped (disarmed: 1000 µs).
FRAME_S = 1.0 / 400.0
STOPPED = [1000] * 6


@pytest.fixture(scope="module")
def line() -> LineModel:
    return LineModel.of(load_conductors(CONDUCTORS))


def _pwm(walk_us: int) -> list[int]:
    pwm = [*STOPPED, *([0] * 10)]
    pwm[WALK_CHANNEL] = walk_us
    return pwm


def _run(physics: JsonPhysics, walk_us: int, duration_s: float) -> None:
    for _ in range(round(duration_s / FRAME_S)):
        physics.step(_pwm(walk_us), FRAME_S)


def _speed_along_north(physics: JsonPhysics) -> float:
    # A1 runs north from T0 (two-spans.toml): its tangent is +north.
    return physics.state.vel_ned_m_s[0]


def test_hangs_on_the_wire_disarmed_and_reads_level_and_still(line: LineModel) -> None:
    start = hanging_state(line, "A1", 20.0)
    physics = JsonPhysics(start=start, line=line)
    _run(physics, 0, 3.0)
    c = physics.contact
    assert c.on_line and c.supported and c.conductor == "A1"
    assert 0.0 < c.penetration_m < 0.003  # 38 kg on 2e5 N/m: 1.9 mm
    assert physics.collision == ""
    assert math.dist(physics.state.pos_ned_m, start.pos_ned_m) < 0.01
    # What ArduCopter's accelerometer reads hanging still: 1 g up, nothing else.
    ax, ay, az = physics.specific_force_body_m_s2()
    assert (ax, ay) == (pytest.approx(0.0, abs=0.05), pytest.approx(0.0, abs=0.05))
    assert az == pytest.approx(-9.81, abs=0.05)


def test_walks_at_the_speed_of_the_walk_channels_pulse(line: LineModel) -> None:
    physics = JsonPhysics(start=hanging_state(line, "A1", 20.0), line=line)
    _run(physics, 1700, 3.0)  # +200 µs of the 400 µs span: half the 0.5 m/s
    assert physics.walk_cmd == pytest.approx(0.5)
    assert _speed_along_north(physics) == pytest.approx(0.25, abs=0.01)
    assert physics.contact.at_m > 20.0 + 0.5
    _run(physics, 1300, 3.0)  # -200 µs: backwards at the same speed
    assert _speed_along_north(physics) == pytest.approx(-0.25, abs=0.01)


def test_no_pulse_brakes_the_wheels_and_says_so(line: LineModel) -> None:
    physics = JsonPhysics(start=hanging_state(line, "A1", 20.0), line=line)
    _run(physics, 1900, 3.0)
    assert _speed_along_north(physics) == pytest.approx(0.5, abs=0.01)
    physics.warnings.clear()
    # ArduCopter's override timed out: SERVO9 sends no pulse.
    _run(physics, 0, 0.5)
    assert physics.walk_cmd == 0.0
    assert abs(_speed_along_north(physics)) < 0.01
    assert physics.warnings == ["walk motor: 0 us on SERVO9, wheels braked"]
    at = physics.contact.at_m
    _run(physics, 0, 1.0)
    assert physics.contact.at_m == pytest.approx(at, abs=0.01)


def test_neutral_pulse_stands(line: LineModel) -> None:
    physics = JsonPhysics(start=hanging_state(line, "A1", 20.0), line=line)
    _run(physics, 1505, 2.0)  # inside the deadband
    assert physics.walk_cmd == 0.0
    assert abs(physics.contact.at_m - 20.0) < 0.01


def test_the_wire_across_the_body_is_a_collision_that_freezes_the_wreck(
    line: LineModel,
) -> None:
    hanging = hanging_state(line, "A1", 20.0)
    across = RigidBodyState(
        pos_ned_m=hanging.pos_ned_m, quat_wxyz=quat_from_yaw(math.pi / 2), on_ground=False
    )
    physics = JsonPhysics(start=across, line=line)
    _run(physics, 0, 0.1)
    assert physics.collision.startswith("collision with A1 at ")
    assert physics.warnings[0] == (
        f"{physics.collision}: conductor inside the body outside the slot"
    )
    where, t = physics.state.pos_ned_m, physics.time_s
    _run(physics, 0, 0.5)
    assert physics.state.pos_ned_m == where
    assert physics.time_s == pytest.approx(t + 0.5)  # ArduPilot's clock still runs
    assert len(physics.warnings) == 1


def test_without_a_line_the_walk_channel_is_not_read() -> None:
    physics = JsonPhysics()
    physics.step(_pwm(1900), FRAME_S)
    assert physics.walk_cmd == 0.0 and physics.warnings == []
