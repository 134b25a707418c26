"""The work cycle's phases (mission/cycle.py): its pure pieces, and the cycle flown in closed
loop against the SITL's physics.

In closed loop the cycle's setpoints and commands go straight to ``sitl.sim``'s autopilot (no
MAVLink): on the two-spans mission from the hover point above A1 at 10 m, land, walk to 45 m,
lift off; and on the short mission (land on A1 at 20 m, walk 3 m, lift off) in 5 m/s of wind
across and along the line.
"""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import pytest

from fplir_companion.files.conductorfile import load_conductors
from fplir_companion.files.config import load_config
from fplir_companion.guidance.conductors import Conductor, Tower
from fplir_companion.mavlink.constants import (
    MAV_LANDED_STATE_IN_AIR,
    MAV_LANDED_STATE_ON_GROUND,
    MAV_LANDED_STATE_TAKEOFF,
)
from fplir_companion.mission.cycle import (
    GRAVITY_M_S2,
    CycleParams,
    CyclePhase,
    PositionGains,
    WindReference,
    WorkCycle,
    lean_angles_rad,
    measured_hover_accel_ne_m_s2,
    on_axis_ne_m,
    upwind_offset_ne_m,
    wheel_point_ned_m,
    wind_reference_step,
)
from fplir_companion.mission.plan import PlannedLanding, PlannedLiftOff
from fplir_companion.mission.wheels import WheelRefresh
from fplir_companion.service.planning import plan_mission_file
from sitl.autopilot import GuidedTarget, Mode
from sitl.dynamics import RigidBodyState, euler_from_quat, quat_from_yaw
from sitl.line import LineModel
from sitl.sim import SimConfig, Simulation
from sitl.wind import Wind

MISSION = "config/missions/two-spans.toml"
SHORT = str(Path(__file__).parents[1] / "integration" / "data" / "short-cycle.toml")


def _plan(mission_file: str = MISSION) -> tuple[WorkCycle, LineModel]:
    cfg = load_config("config/companion.toml")
    mission, steps = plan_mission_file(cfg, mission_file)
    conductors = {c.name: c for c in mission.obstacles.conductors}
    cycle = WorkCycle(steps, conductors)
    obstacles = load_conductors("config/conductors/two-spans.toml")
    line = LineModel(
        [o for o in obstacles if isinstance(o, Conductor)],
        [o for o in obstacles if isinstance(o, Tower)],
    )
    return cycle, line


def _hovering_at(sim: Simulation, pos: tuple[float, float, float], yaw_rad: float) -> None:
    """The end of a planned flight: hovering at its hold point in GUIDED."""
    rpm = sim.config.vehicle.hover_rpm
    sim.state = RigidBodyState(
        pos_ned_m=pos, quat_wxyz=quat_from_yaw(yaw_rad), rotor_rpm=(rpm,) * 6, on_ground=False
    )
    sim.step()  # the autopilot sees the state before it arms there
    ap = sim.autopilot
    assert ap.set_mode(int(Mode.GUIDED), sim.time_s).accepted
    assert ap.arm(sim.time_s, force=True).accepted
    sim.run_for(1.0)


def _fly(cycle: WorkCycle, sim: Simulation, until: CyclePhase, max_s: float) -> None:
    """Run the cycle at 20 Hz of vehicle time until ``until`` (bounded in vehicle time), the
    wheel command refreshed as the service refreshes it (the SITL's deadman brakes it else)."""
    ap = sim.autopilot
    end_s = sim.time_s + max_s
    wheels = WheelRefresh()
    while cycle.phase != until and sim.time_s < end_s:
        assert not sim.collision, sim.collision
        st = sim.state
        att = euler_from_quat(st.quat_wxyz)
        out = cycle.on_state(
            sim.time_s, st.pos_ned_m, st.vel_ned_m_s, att, int(ap.landed_state), ap.armed
        )
        for c in out.commands:
            if c.kind == "disarm":
                assert ap.disarm(sim.time_s).accepted
            elif c.kind == "arm":
                assert ap.arm(sim.time_s).accepted
            elif c.kind == "takeoff":
                # Measured from the home the autopilot moved to where it armed (on the wire).
                assert ap.takeoff(ap.home_ned_m[2] - c.value, sim.time_s).accepted
            elif c.kind == "home":
                pass  # the runner's report of home; nothing for the autopilot
            else:
                sim.command_walk(c.value)
                wheels.commanded(c.value, sim.time_s)
        again = wheels.due(sim.time_s)
        if again is not None:
            sim.command_walk(again)
        if out.setpoint is not None and out.setpoint.lean_rp_rad is not None:
            sp = out.setpoint
            roll, pitch = sp.lean_rp_rad
            ap.set_attitude_target(roll, pitch, sp.yaw_rad, -sp.vel_ned_m_s[2], sim.time_s)
        elif out.setpoint is not None:
            sp = out.setpoint
            target = GuidedTarget(
                "vel",
                vel_ned_m_s=sp.vel_ned_m_s,
                acc_ned_m_s2=sp.accel_ned_m_s2,
                yaw_rad=sp.yaw_rad,
            )
            ap.set_position_target(target, sim.time_s)
        sim.run_for(0.05)
    assert cycle.phase == until, f"{cycle.phase} after {max_s} s"


@pytest.mark.slow
@pytest.mark.parametrize(("east_error_m", "yaw_error_deg"), [(0.0, 0.0), (0.3, 8.0)])
def test_land_walk_lift_off_meet_their_goals(east_error_m: float, yaw_error_deg: float) -> None:
    cycle, line = _plan()
    sim = Simulation(SimConfig(line=line))
    assert cycle.phase == CyclePhase.FLY
    cycle.flight_done(0.0)
    landing = cycle.step
    assert isinstance(landing, PlannedLanding) and cycle.phase == CyclePhase.LAND
    h = landing.hover_ned_m
    _hovering_at(
        sim, (h[0], h[1] + east_error_m, h[2]), landing.heading_rad + math.radians(yaw_error_deg)
    )
    _fly(cycle, sim, CyclePhase.WALK, 60.0)
    _fly(cycle, sim, CyclePhase.LIFT_OFF, 120.0)
    _fly(cycle, sim, CyclePhase.FLY, 30.0)
    got = {r.name: r for r in cycle.results}
    assert set(got) == {"lateral_error_m", "yaw_error_deg", "walk_end_error_m", "lift_off_drift_m"}
    assert all(r.met for r in cycle.results), cycle.results
    assert got["lateral_error_m"].value < 0.05
    assert got["yaw_error_deg"].value < 3.0
    assert got["walk_end_error_m"].value < 0.05
    assert got["lift_off_drift_m"].value < 0.05
    assert not sim.collision
    phases = [e.detail.split(":")[0] for e in cycle.take_events() if e.event == "phase"]
    assert phases == ["FLY", "LAND", "ON_LINE", "WALK", "LIFT_OFF", "FLY"]


@pytest.mark.slow
def test_a_collision_fails_the_cycle() -> None:
    cycle, _ = _plan()
    cycle.fail(3.0, "collision with A1 at N10.00 E1.30 D-11.00")
    assert cycle.phase == CyclePhase.FAILED
    assert cycle.failure.startswith("collision with A1")
    assert (
        cycle.on_state(4.0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 1, False).setpoint
        is None
    )


# --- wind: the pure pieces ------------------------------------------------------------------

G = 9.80665  # standard gravity, m/s²
#: 5 m/s of wind on the SITL's airframe: drag (2.0 + 1.5 × 5) N·s/m × 5 m/s = 47.5 N on 38 kg.
PUSH_5_M_S = 47.5 / 38.0  # 1.25 m/s²


def test_gravity_is_standard() -> None:
    assert GRAVITY_M_S2 == G


def test_the_hover_acceleration_is_the_thrust_s_lean_less_the_vehicle_s_own() -> None:
    assert measured_hover_accel_ne_m_s2((0.0, 0.0, 0.0)) == pytest.approx((0.0, 0.0))
    tilt = math.radians(7.3)
    # Facing north and rolled right, the thrust leans east: g·tan(roll) to the east.
    assert measured_hover_accel_ne_m_s2((tilt, 0.0, 0.0)) == pytest.approx(
        (0.0, G * math.tan(tilt)), abs=1e-12
    )
    # Facing east with the nose down, it leans east as well.
    assert measured_hover_accel_ne_m_s2((0.0, -tilt, math.pi / 2)) == pytest.approx(
        (0.0, G * math.tan(tilt)), abs=1e-12
    )
    # Level but accelerating: that acceleration is not the wind's.
    assert measured_hover_accel_ne_m_s2((0.0, 0.0, 0.0), (0.5, -0.2, 0.0)) == pytest.approx(
        (-0.5, 0.2)
    )
    # Accelerating upward at 1 m/s², the thrust carries g + 1 per kilogram.
    assert measured_hover_accel_ne_m_s2((tilt, 0.0, 0.0), (0.0, 0.0, -1.0)) == pytest.approx(
        (0.0, (G + 1.0) * math.tan(tilt)), abs=1e-12
    )


def test_the_wheels_are_up_the_tilted_body_axis() -> None:
    assert wheel_point_ned_m((1.0, 2.0, -3.0), (0.0, 0.0, 0.0), 0.35) == pytest.approx(
        (1.0, 2.0, -3.35)
    )
    tilt = math.radians(7.3)
    assert wheel_point_ned_m((1.0, 2.0, -3.0), (tilt, 0.0, 0.0), 0.35) == pytest.approx(
        (1.0, 2.0 + 0.35 * math.sin(tilt), -3.0 - 0.35 * math.cos(tilt))
    )


def test_the_cg_on_the_axis_through_the_landing_point() -> None:
    wire = (10.0, 1.0, -11.0)
    across = (0.0, -PUSH_5_M_S)  # the air blowing east: the thrust holds it toward the west
    # 2 m above the wire the CG is upwind of it: its axis slants down toward the east.
    assert on_axis_ne_m(wire, -13.0, across) == pytest.approx((10.0, 1.0 - 2.0 * PUSH_5_M_S / G))
    # At touchdown, the wheels on the wire 0.35 m above the CG, the CG hangs downwind of it.
    assert on_axis_ne_m(wire, -10.65, across) == pytest.approx((10.0, 1.0 + 0.35 * PUSH_5_M_S / G))
    assert on_axis_ne_m(wire, -13.0, (0.0, 0.0)) == pytest.approx((10.0, 1.0))
    # The CG there, leaning as the hover needs, has its wheels on the wire.
    tilt = math.atan(PUSH_5_M_S / G)
    cg_down_m = -11.0 + 0.35 * math.cos(tilt)
    n, e = on_axis_ne_m(wire, cg_down_m, across)
    assert wheel_point_ned_m((n, e, cg_down_m), (-tilt, 0.0, 0.0), 0.35) == pytest.approx(wire)


def test_the_lift_off_holds_a_point_upwind_of_its_start_across_the_line() -> None:
    north = 0.0
    assert upwind_offset_ne_m((0.0, 0.0), north, 0.016, 0.02) == pytest.approx((0.0, 0.0))
    # Facing north: a push along the line moves nothing, one across it moves the point west.
    assert upwind_offset_ne_m((0.5, 0.0), north, 0.016, 0.02) == pytest.approx((0.0, 0.0))
    assert upwind_offset_ne_m((0.0, -0.5), north, 0.016, 0.02) == pytest.approx((0.0, -0.008))
    assert upwind_offset_ne_m((1.0, -PUSH_5_M_S), north, 0.016, 0.02) == pytest.approx((0.0, -0.02))
    # Facing east, the push from the south is across the line.
    assert upwind_offset_ne_m((0.5, 0.0), math.pi / 2, 0.016, 0.02) == pytest.approx((0.008, 0.0))


def _hover_in_calm(sim: Simulation) -> None:
    _hovering_at(sim, (0.0, 0.0, -10.0), 0.0)
    ap = sim.autopilot
    for _ in range(40):
        ap.set_position_target(GuidedTarget("vel", yaw_rad=0.0), sim.time_s)
        sim.run_for(0.05)


def _wind_step(use_reference: bool) -> float:
    """Hovering in calm air, 5 m/s of wind comes on at once, as the wire lets go at a lift-off
    (the autopilot holding none of it): the largest horizontal displacement in 10 s (m)."""
    sim = Simulation(SimConfig())
    _hover_in_calm(sim)
    ap = sim.autopilot
    start = sim.state.pos_ned_m
    sim.wind = Wind((0.0, 5.0, 0.0))
    push = (0.0, -PUSH_5_M_S)
    ref = WindReference()
    worst_m = 0.0
    for _ in range(200):
        vel = (ref.vel_s * push[0], ref.vel_s * push[1], 0.0) if use_reference else (0.0,) * 3
        acc = (ref.accel * push[0], ref.accel * push[1], 0.0) if use_reference else (0.0,) * 3
        target = GuidedTarget("vel", vel_ned_m_s=vel, acc_ned_m_s2=acc, yaw_rad=0.0)
        ap.set_position_target(target, sim.time_s)
        sim.run_for(0.05)
        ref = wind_reference_step(ref, 0.05, PositionGains(), PUSH_5_M_S)
        p = sim.state.pos_ned_m
        worst_m = max(worst_m, math.hypot(p[0] - start[0], p[1] - start[1]))
    return worst_m


@pytest.mark.slow
def test_the_wind_reference_makes_the_autopilot_take_a_wind_step_at_once() -> None:
    # Alone, the autopilot is blown away until its integrator charges.
    blown_m = _wind_step(use_reference=False)
    assert blown_m > 0.3
    # Moved by the reference, its target makes it lean into the wind at once: what is left is
    # the push before the lean has risen at the jerk limit (a step in free air; the wire lets
    # go of the robot more gently).
    held_m = _wind_step(use_reference=True)
    assert held_m < 0.15 and held_m < 0.4 * blown_m


def test_the_wind_reference_leans_at_the_jerk_limit_then_hands_the_push_to_the_integrator() -> None:
    gains = PositionGains()
    ref = WindReference()
    peak = 0.0
    for k in range(1, 601):
        ref = wind_reference_step(ref, 0.05, gains, PUSH_5_M_S)
        assert ref.t_s == pytest.approx(0.05 * k)
        # The target's acceleration rises no faster than the autopilot's jerk limit allows.
        assert abs(ref.accel) * PUSH_5_M_S <= gains.jerk_m_s3 * ref.t_s + 1e-9
        peak = max(peak, ref.offset_s2)
    # A repeated time advances nothing.
    assert wind_reference_step(ref, 0.0, gains, PUSH_5_M_S).t_s == ref.t_s
    # The target goes upwind and comes back; the integrator ends holding the whole push.
    assert 0.1 < peak < 0.5
    assert ref.offset_s2 == pytest.approx(0.0, abs=1e-3)
    assert ref.vel_s == pytest.approx(0.0, abs=1e-3)
    assert ref.integrator == pytest.approx(1.0, abs=1e-3)


# --- wind: the cycle's phases without physics ---------------------------------------------------


def _only(step_type: type) -> tuple[WorkCycle, PlannedLanding | PlannedLiftOff]:
    cycle, _ = _plan(SHORT)
    step = next(s for s in cycle.steps if isinstance(s, step_type))
    assert isinstance(step, PlannedLanding | PlannedLiftOff)
    return WorkCycle((step,), cycle.conductors), step


def test_a_touchdown_is_measured_at_the_wheels() -> None:
    cycle, landing = _only(PlannedLanding)
    assert isinstance(landing, PlannedLanding) and cycle.phase == CyclePhase.LAND
    wire = landing.landing_ned_m
    tilt = math.atan(PUSH_5_M_S / G)
    att = (-tilt, 0.0, landing.heading_rad)  # leaning west against a wind from the west
    above = (*on_axis_ne_m(wire, wire[2] - 1.0, (0.0, -PUSH_5_M_S)), wire[2] - 1.0)
    still = (0.0, 0.0, 0.0)
    out = cycle.on_state(10.0, above, still, att, MAV_LANDED_STATE_IN_AIR, True)
    assert cycle.hover_accel_ne_m_s2 == pytest.approx((0.0, -PUSH_5_M_S))
    assert out.setpoint is not None
    vn, ve, vd = out.setpoint.vel_ned_m_s
    # On the axis the CG descends along it: downwind at tan(lean) of the descent rate.
    assert (vn, ve, vd) == pytest.approx((0.0, 0.2 * PUSH_5_M_S / G, 0.2), abs=1e-9)
    cg_down_m = wire[2] + 0.35 * math.cos(tilt)
    at_wire = (*on_axis_ne_m(wire, cg_down_m, (0.0, -PUSH_5_M_S)), cg_down_m)
    cycle.on_state(10.05, at_wire, still, att, MAV_LANDED_STATE_IN_AIR, True)
    got = {r.name: r.value for r in cycle.results}
    assert got["lateral_error_m"] == pytest.approx(0.0, abs=1e-6)
    touchdown = next(e.detail for e in cycle.take_events() if e.event == "touchdown")
    assert "wheels lateral 0.0 cm" in touchdown and "CG 4.4 cm lateral" in touchdown


def test_the_lift_off_arms_only_once_the_hanging_body_stands_still() -> None:
    cycle, lift = _only(PlannedLiftOff)
    assert isinstance(lift, PlannedLiftOff)
    p = CycleParams()
    ground = MAV_LANDED_STATE_ON_GROUND
    level = (0.0, 0.0, 0.0)
    here = (lift.from_ned_m[0], lift.from_ned_m[1], lift.from_ned_m[2] + 0.35)
    # Swinging (10 cm/s, then through zero and back): no arm however long it swings.
    t = 50.0
    for vy in (0.1, 0.02, -0.1, 0.01, 0.1):
        out = cycle.on_state(t, here, (0.0, vy, 0.0), level, ground, False)
        assert out.commands == (), t
        t += 0.3
    # Still: the arm after lift_still_s of it, from where it stands then.
    there = (here[0], here[1] + 0.01, here[2])
    out = cycle.on_state(t, there, (0.0, 0.02, 0.0), level, ground, False)
    assert out.commands == ()
    out = cycle.on_state(t + p.lift_still_s - 0.01, there, (0.01, 0.0, 0.0), level, ground, False)
    assert out.commands == ()
    out = cycle.on_state(t + p.lift_still_s, there, (0.0, 0.0, 0.0), level, ground, False)
    assert [c.kind for c in out.commands] == ["arm", "takeoff"]
    assert cycle._lift_start == there


def test_the_lift_off_damps_the_velocity_less_what_it_read_standing_still() -> None:
    # An EKF that reads (2, -1.5) cm/s while the wire holds the robot still: that is its bias,
    # and the lift-off's damping must not push the robot against it (on ArduCopter it held a
    # 4.7 cm drift).
    cycle, lift = _only(PlannedLiftOff)
    assert isinstance(lift, PlannedLiftOff)
    p = CycleParams()
    bias = (0.02, -0.015, 0.0)
    level = (0.0, 0.0, 0.0)
    here = (lift.from_ned_m[0], lift.from_ned_m[1], lift.from_ned_m[2] + 0.35)
    t = 50.0
    out = cycle.on_state(t, here, bias, level, MAV_LANDED_STATE_ON_GROUND, False)
    while not out.commands:
        t += 0.05
        out = cycle.on_state(t, here, bias, level, MAV_LANDED_STATE_ON_GROUND, False)
    assert t == pytest.approx(50.0 + p.lift_still_s, abs=0.051)
    out = cycle.on_state(t + 0.1, here, bias, level, MAV_LANDED_STATE_TAKEOFF, True)
    assert out.setpoint is not None
    vn, ve, _ = out.setpoint.vel_ned_m_s
    assert (vn, ve) == (pytest.approx(0.0, abs=1e-9), pytest.approx(0.0, abs=1e-9))
    # A real motion on top of it is damped as before.
    moving = (bias[0] + 0.1, bias[1], 0.0)
    out = cycle.on_state(t + 0.15, here, moving, level, MAV_LANDED_STATE_TAKEOFF, True)
    assert out.setpoint is not None
    assert out.setpoint.vel_ned_m_s[0] == pytest.approx(-p.lift_damping * 0.1, abs=1e-6)


def test_the_lift_off_steers_once_the_take_off_is_under_way() -> None:
    cycle, lift = _only(PlannedLiftOff)
    assert isinstance(lift, PlannedLiftOff) and cycle.phase == CyclePhase.LIFT_OFF
    cycle.hover_accel_ne_m_s2 = (0.0, -PUSH_5_M_S)
    p = CycleParams()
    start = (lift.from_ned_m[0], lift.from_ned_m[1] + 0.044, lift.from_ned_m[2] + 0.35)
    att = (-math.atan(PUSH_5_M_S / G), 0.0, 0.0)
    still = (0.0, 0.0, 0.0)
    # Standing still on the wire: the arm waits until it has for lift_still_s.
    out = cycle.on_state(
        50.0 - p.lift_still_s, start, still, att, MAV_LANDED_STATE_ON_GROUND, False
    )
    assert out.commands == () and out.setpoint is None
    out = cycle.on_state(50.0, start, still, att, MAV_LANDED_STATE_ON_GROUND, False)
    assert [(c.kind, c.value) for c in out.commands] == [
        ("arm", 0.0),
        ("takeoff", pytest.approx(lift.to_ned_m[2])),
    ]
    assert out.setpoint is None
    # Armed (the heartbeat does not say so yet) but still on the wire: nothing to steer.
    out = cycle.on_state(50.05, start, still, att, MAV_LANDED_STATE_ON_GROUND, False)
    assert out.setpoint is None and out.commands == ()
    # The take-off under way: climb, hold 2 cm upwind (west) of the start, heading kept.
    out = cycle.on_state(50.10, start, still, att, MAV_LANDED_STATE_TAKEOFF, False)
    assert out.setpoint is not None
    assert out.setpoint.vel_ned_m_s == pytest.approx((0.0, -0.02 * p.lateral_gain_1_s, -0.3))
    assert out.setpoint.yaw_rad == 0.0
    assert out.setpoint.accel_ned_m_s2 == pytest.approx((0.0, 0.0, 0.0))
    # 50 ms later the target accelerates upwind, at most at the autopilot's jerk limit.
    out = cycle.on_state(50.15, start, still, att, MAV_LANDED_STATE_TAKEOFF, False)
    assert out.setpoint is not None
    an, ae, ad = out.setpoint.accel_ned_m_s2
    assert an == 0.0 and ad == 0.0 and -5.0 * 0.05 <= ae < 0.0
    # Clear of the line and at the hover height: stopped there, and the next step.
    top = (start[0], start[1], lift.to_ned_m[2] + 0.01)
    out = cycle.on_state(60.0, top, still, att, MAV_LANDED_STATE_IN_AIR, True)
    assert out.setpoint is not None and out.setpoint.vel_ned_m_s == (0.0, 0.0, 0.0)
    assert cycle.phase == CyclePhase.DONE
    assert [(r.name, r.value) for r in cycle.results] == [("lift_off_drift_m", 0.0)]


# --- wind: the cycle in closed loop ------------------------------------------------------------


def _hold(sim: Simulation, yaw_rad: float, duration_s: float) -> None:
    """The end of a flight: holding the hover point, the autopilot's integrator taking the wind."""
    ap = sim.autopilot
    for _ in range(round(duration_s / 0.05)):
        ap.set_position_target(GuidedTarget("vel", yaw_rad=yaw_rad), sim.time_s)
        sim.run_for(0.05)


@pytest.mark.slow
@pytest.mark.parametrize(
    "wind_ned_m_s", [(0.0, 5.0, 0.0), (5.0, 0.0, 0.0)], ids=["across", "along"]
)
@pytest.mark.parametrize("by_attitude", [False, True], ids=["takeoff", "attitude"])
def test_the_short_cycle_meets_its_goals_in_5_m_s_of_wind(
    wind_ned_m_s: tuple[float, float, float], by_attitude: bool
) -> None:
    cycle, line = _plan(SHORT)
    cycle.params = replace(cycle.params, lift_by_attitude=by_attitude)
    sim = Simulation(SimConfig(line=line, wind=Wind(wind_ned_m_s)))
    cycle.flight_done(0.0)
    landing = cycle.step
    assert isinstance(landing, PlannedLanding)
    _hovering_at(sim, landing.hover_ned_m, landing.heading_rad)
    _hold(sim, landing.heading_rad, 10.0)
    _fly(cycle, sim, CyclePhase.WALK, 60.0)
    _fly(cycle, sim, CyclePhase.LIFT_OFF, 60.0)
    _fly(cycle, sim, CyclePhase.DONE, 60.0)
    got = {r.name: r.value for r in cycle.results}
    assert set(got) == {"lateral_error_m", "yaw_error_deg", "walk_end_error_m", "lift_off_drift_m"}
    assert got["lateral_error_m"] <= 0.05
    assert got["yaw_error_deg"] <= 3.0
    assert got["walk_end_error_m"] <= 0.05
    assert got["lift_off_drift_m"] <= 0.05
    assert not sim.collision


# --- the lift-off by attitude (ArduPilot) ----------------------------------------------------


def test_the_lean_is_arducopter_s_conversion_of_the_acceleration() -> None:
    # Pushed 1.25 m/s² north, heading north: nose down by atan(1.25 / g), no roll.
    roll, pitch = lean_angles_rad((PUSH_5_M_S, 0.0), 0.0)
    assert (roll, pitch) == (pytest.approx(0.0), pytest.approx(-math.atan(PUSH_5_M_S / G)))
    # East, heading north: right side down; the roll's acceleration scaled by cos(pitch) = 1.
    roll, pitch = lean_angles_rad((0.0, PUSH_5_M_S), 0.0)
    assert (roll, pitch) == (pytest.approx(math.atan(PUSH_5_M_S / G)), pytest.approx(0.0))
    # North, heading east: north is the robot's left, so left side down.
    roll, pitch = lean_angles_rad((PUSH_5_M_S, 0.0), math.pi / 2)
    assert (roll, pitch) == (
        pytest.approx(-math.atan(PUSH_5_M_S / G)),
        pytest.approx(0.0, abs=1e-12),
    )
    # Both: pitch first, then the roll of the right-hand part at cos(pitch).
    roll, pitch = lean_angles_rad((1.0, 2.0), 0.0)
    assert pitch == pytest.approx(-math.atan(1.0 / G))
    assert roll == pytest.approx(math.atan(2.0 * math.cos(pitch) / G))


def test_the_attitude_lift_off_arms_then_climbs_leaning_into_the_measured_wind() -> None:
    cycle, lift = _only(PlannedLiftOff)
    assert isinstance(lift, PlannedLiftOff)
    cycle.params = replace(cycle.params, lift_by_attitude=True)
    p = cycle.params
    cycle.hover_accel_ne_m_s2 = (0.0, -PUSH_5_M_S)
    start = (lift.from_ned_m[0], lift.from_ned_m[1] + 0.044, lift.from_ned_m[2] + 0.35)
    att = (-math.atan(PUSH_5_M_S / G), 0.0, 0.0)
    still = (0.0, 0.0, 0.0)
    ground = MAV_LANDED_STATE_ON_GROUND
    cycle.on_state(50.0 - p.lift_still_s, start, still, att, ground, False)
    out = cycle.on_state(50.0, start, still, att, ground, False)
    # Arm, and home reported; no NAV_TAKEOFF (ArduCopter takes off on the climbing attitude).
    assert [(c.kind, c.value) for c in out.commands] == [
        ("arm", 0.0),
        ("home", pytest.approx(lift.to_ned_m[2])),
    ]
    assert out.setpoint is None
    # Not armed yet: nothing.
    out = cycle.on_state(50.05, start, still, att, ground, False)
    assert out.setpoint is None and out.commands == ()
    # Armed on the wire: the hover's lean (west: left side down) and the climb, heading kept.
    # The estimate's walk along the wire moves the start with it: no correction on the wire.
    walked = (start[0] + 0.01, start[1] - 0.01, start[2])
    out = cycle.on_state(50.10, walked, (0.02, -0.01, 0.0), att, ground, True)
    sp = out.setpoint
    assert sp is not None and sp.lean_rp_rad is not None
    assert sp.lean_rp_rad == pytest.approx((-math.atan(PUSH_5_M_S / G), 0.0))
    assert sp.vel_ned_m_s[2] == pytest.approx(-p.climb_m_s)
    assert sp.yaw_rad == 0.0
    assert cycle._lift_start == (walked[0], walked[1], start[2])
    # Off the wire (risen 5 cm), blown 2 cm east: leaning farther west than the hover. The held
    # point has moved upwind (west) along the leaning body's axis: 5 cm x tan(lean), flattened
    # into 3 cm (m tanh(x / m)); its velocity, the climb's times tan(lean) (x sech²), fed forward.
    off = (walked[0], walked[1] + 0.02, start[2] - 0.05)
    climbing = (0.0, 0.0, -0.3)
    out = cycle.on_state(50.15, off, climbing, att, MAV_LANDED_STATE_IN_AIR, True)
    sp = out.setpoint
    assert sp is not None and sp.lean_rp_rad is not None
    tan_lean = PUSH_5_M_S / G
    m = p.max_lean_upwind_m
    upwind_m = m * math.tanh(0.05 * tan_lean / m)
    assert 0.0 < upwind_m < 0.05 * tan_lean
    ff_m_s = 0.3 * tan_lean / math.cosh(0.05 * tan_lean / m) ** 2
    err_e = -upwind_m - 0.02
    integral_e = p.lean_int_gain_1_s3 * err_e * 0.05  # its first 50 ms off the wire
    want_e = -PUSH_5_M_S + p.lean_pos_gain_1_s2 * err_e - p.lean_vel_gain_1_s * ff_m_s + integral_e
    # The climb went from 0 to 0.3 m/s in 50 ms: 6 m/s² up, low-passed over 0.1 s, that the
    # thrust gives too, so the lean is taken against g + that.
    up_m_s2 = (1.0 - math.exp(-0.05 / p.lean_accel_filter_s)) * 0.3 / 0.05
    want_e *= G / (G + up_m_s2)
    assert sp.lean_rp_rad[0] == pytest.approx(math.atan(want_e / G), abs=1e-6)
    assert sp.lean_rp_rad[1] == pytest.approx(0.0, abs=1e-9)
    assert sp.vel_ned_m_s[2] == pytest.approx(-p.climb_m_s)
    # Clear of the conductor: velocity setpoints (ArduCopter's integrator holds the lean).
    conductor = cycle.conductors[lift.conductor]
    high = (off[0], off[1], start[2] - 2.0)
    assert conductor.distance_m(high) >= p.min_clearance_m
    out = cycle.on_state(52.0, high, (0.0, 0.0, -0.3), att, MAV_LANDED_STATE_IN_AIR, True)
    sp = out.setpoint
    assert sp is not None and sp.lean_rp_rad is None
    assert sp.accel_ned_m_s2 == pytest.approx((0.0, 0.0, 0.0))
    assert any(r.name == "lift_off_drift_m" for r in cycle.results)
