"""The line in the SITL: hanging, walking, lift-off and collisions (sitl/line.py, sitl/sim.py)."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest

from fplir_companion.files.conductorfile import load_conductors
from fplir_companion.guidance.conductors import point_along
from fplir_companion.guidance.vec import Vec3
from fplir_companion.mission.wheels import WALK_REFRESH_S
from sitl.autopilot import GuidedTarget, LandedState, Mode
from sitl.dynamics import RigidBodyState, quat_from_yaw
from sitl.line import LineModel, hanging_state
from sitl.sim import SEVERITY_CRITICAL, SimConfig, Simulation

CONDUCTORS = "config/conductors/two-spans.toml"


@pytest.fixture(scope="module")
def line() -> LineModel:
    return LineModel.of(load_conductors(CONDUCTORS))


def _on_line(line: LineModel, at_m: float = 10.0) -> Simulation:
    sim = Simulation(SimConfig(line=line))
    sim.state = hanging_state(line, "A1", at_m)
    return sim


def _walk(sim: Simulation, cmd: float, duration_s: float) -> None:
    """Walk at ``cmd`` for ``duration_s``, the command refreshed every ``WALK_REFRESH_S`` as
    the service does (the wheels' deadman brakes a command that is not)."""
    for _ in range(round(duration_s / WALK_REFRESH_S)):
        sim.command_walk(cmd)
        sim.run_for(WALK_REFRESH_S)


def _taking_off(line: LineModel) -> tuple[Simulation, Vec3]:
    """Hanging on A1 for 1 s, then GUIDED, armed and a 2 m take-off accepted; and where it hung."""
    sim = _on_line(line)
    sim.run_for(1.0)
    before = sim.state.pos_ned_m
    ap = sim.autopilot
    assert ap.set_mode(int(Mode.GUIDED), sim.time_s).accepted
    assert ap.arm(sim.time_s).accepted
    # Home moved to where it armed, on the wire (as ArduCopter's): 2 m above it.
    assert ap.home_ned_m == pytest.approx(sim.state.pos_ned_m)
    assert ap.takeoff(2.0, sim.time_s).accepted
    return sim, before


@pytest.mark.slow
def test_hangs_on_the_line_with_millimetre_penetration(line: LineModel) -> None:
    sim = _on_line(line)
    start = sim.state.pos_ned_m
    sim.run_for(5.0)
    c = sim.contact
    assert c.on_line and c.supported and c.conductor == "A1"
    assert not sim.collision
    assert 0.0 < c.penetration_m < 0.003  # 38 kg on 2e5 N/m: 1.9 mm
    assert math.dist(sim.state.pos_ned_m, start) < 0.02  # the brake holds it on the slope
    assert math.hypot(*sim.state.vel_ned_m_s) < 0.005
    assert sim.autopilot.landed_state == LandedState.ON_GROUND


@pytest.mark.slow
def test_walks_at_the_commanded_speed_along_the_slope(line: LineModel) -> None:
    sim = _on_line(line)
    sim.run_for(1.0)
    at0 = sim.contact.at_m
    _walk(sim, 1.0, 10.0)
    walked_m = sim.contact.at_m - at0
    assert walked_m == pytest.approx(5.0, abs=0.05)  # 0.5 m/s for 10 s
    conductor = line.conductors[0]
    wire, _ = point_along(conductor, sim.contact.at_m)
    # The CG stays 0.35 m (plus the spring's 2 mm) below the wire: walking follows the sag.
    assert sim.state.pos_ned_m[2] - wire[2] == pytest.approx(0.352, abs=0.01)
    _walk(sim, -0.5, 4.0)
    assert sim.contact.at_m - at0 == pytest.approx(4.0, abs=0.08)
    assert not sim.collision


@pytest.mark.slow
def test_lifts_off_straight_up_when_thrust_exceeds_weight(line: LineModel) -> None:
    sim, before = _taking_off(line)
    sim.run_for(6.0)
    after = sim.state.pos_ned_m
    assert not sim.contact.on_line
    assert before[2] - after[2] == pytest.approx(2.0, abs=0.05)
    assert math.hypot(after[0] - before[0], after[1] - before[1]) < 0.05
    assert not sim.collision


def _dropped(line: LineModel, east_offset_m: float, height_m: float) -> Simulation:
    """Disarmed, level, facing along A1, ``height_m`` above its resting height on the line."""
    sim = _on_line(line)
    p = sim.state.pos_ned_m
    sim.state = RigidBodyState(
        pos_ned_m=(p[0], p[1] + east_offset_m, p[2] - height_m),
        quat_wxyz=quat_from_yaw(0.0),
        on_ground=False,
    )
    return sim


def test_a_gentle_drop_in_the_groove_is_a_touchdown(line: LineModel) -> None:
    sim = _dropped(line, 0.03, 0.002)
    sim.run_for(2.0)
    assert not sim.collision
    assert sim.contact.on_line
    assert abs(sim.state.pos_ned_m[1] - 1.0) < 0.01  # the groove centres the wire


@pytest.mark.parametrize(
    ("east_offset_m", "detail"),
    [(0.09, "wheel flange"), (0.4, "outside the slot")],
)
def test_touching_the_conductor_elsewhere_is_a_collision(
    line: LineModel, east_offset_m: float, detail: str
) -> None:
    sim = _dropped(line, east_offset_m, 0.3)
    sim.run_for(2.0)
    assert sim.collision.startswith("collision with A1 at N")
    lines = sim.pop_statustexts()
    assert (SEVERITY_CRITICAL, sim.collision) in lines
    assert any(detail in text for _, text in lines)
    assert all(len(text) <= 50 for _, text in lines)
    # The vehicle is stopped: disarmed and frozen where it hit.
    frozen = sim.state.pos_ned_m
    sim.run_for(1.0)
    assert sim.state.pos_ned_m == frozen
    assert not sim.autopilot.armed


def test_wheels_pushed_through_the_groove_bottom_out(line: LineModel) -> None:
    sim = _dropped(line, 0.0, -0.06)  # the wheels 6 cm into the wire: past the groove's depth
    sim.state = replace(sim.state, vel_ned_m_s=(0.0, 0.0, 1.0))
    sim.step()
    assert sim.collision.startswith("collision with A1")
    assert any("bottomed out" in t for _, t in sim.pop_statustexts())


def test_a_tower_inside_the_body_box_is_a_collision(line: LineModel) -> None:
    sim = Simulation(SimConfig(line=line))
    sim.state = RigidBodyState(pos_ned_m=(60.0, 1.5, -6.0), on_ground=False)
    sim.step()
    assert sim.collision.startswith("collision with T1 at N60.00 E1.50")


def test_no_line_no_contact() -> None:
    sim = Simulation(SimConfig())
    sim.run_for(0.5)
    assert not sim.contact.on_line and not sim.collision


#: 38 kg resting on the 2e5 N/m support spring (m).
STATIC_PEN_M = 38.0 * 9.80665 / 2.0e5


def _unloaded(line: LineModel, east_m: float) -> RigidBodyState:
    """Resting at the lowest point of A1 (30 m, the tangent level), 1 mm of its static
    penetration taken off (the thrust carrying part of the weight), ``east_m`` off the groove."""
    st = hanging_state(line, "A1", 30.0)
    p = st.pos_ned_m
    return replace(st, pos_ned_m=(p[0], p[1] + east_m, p[2] - 0.001))


def test_the_groove_holds_sideways_only_as_hard_as_the_wheels_are_pressed_on(
    line: LineModel,
) -> None:
    c = line.contact(_unloaded(line, 0.03), 0.0, 0.0)
    assert c.on_line and not c.collision
    f_up = -c.force_ned_n[2]
    assert f_up == pytest.approx(2.0e5 * (STATIC_PEN_M - 0.001), rel=0.05)  # 173 N
    # The spring would pull 2e4 N/m × 3 cm = 600 N; the flanks (10 cm over 6 cm) give 5/3 f_up.
    assert c.force_ned_n[1] == pytest.approx(-f_up * 0.10 / 0.06, rel=1e-9)
    # Fully loaded (373 N), the spring's own 600 N is within what the flanks can give.
    loaded = hanging_state(line, "A1", 30.0)
    p = loaded.pos_ned_m
    c = line.contact(replace(loaded, pos_ned_m=(p[0], p[1] + 0.03, p[2])), 0.0, 0.0)
    assert c.force_ned_n[1] == pytest.approx(-600.0, rel=1e-9)


def test_the_wheels_pull_along_the_wire_only_as_hard_as_their_friction(line: LineModel) -> None:
    c = line.contact(_unloaded(line, 0.0), 0.0, 1.0)
    # The drive asks for 1.5e4 N·s/m × 0.5 m/s; the motor gives 300 N, the friction 0.8 f_up.
    assert c.force_ned_n[0] == pytest.approx(0.8 * -c.force_ned_n[2], rel=1e-9)
    assert c.force_ned_n[0] < 300.0


@pytest.mark.slow
def test_a_climb_commanded_during_the_take_off_is_not_a_landing(line: LineModel) -> None:
    sim, before = _taking_off(line)
    ap = sim.autopilot
    # The work cycle's lift-off takes over at once, while the wheels still carry the robot.
    climb = GuidedTarget("vel", vel_ned_m_s=(0.0, 0.0, -0.3), yaw_rad=0.0)
    for _ in range(40):
        assert ap.set_position_target(climb, sim.time_s)
        sim.run_for(0.05)
    assert ap.landed_state == LandedState.IN_AIR
    assert before[2] - sim.state.pos_ned_m[2] > 0.3
    assert not sim.contact.on_line and not sim.collision
