"""The work cycle's phases (mission/cycle.py) flown in closed loop against the SITL's physics.

The cycle's setpoints and commands go straight to ``sitl.sim``'s autopilot (no MAVLink), on
the two-spans mission: from the hover point above A1 at 10 m, land, walk to 45 m, lift off.
"""

from __future__ import annotations

import math

import pytest

from fplir_companion.files.conductorfile import load_conductors
from fplir_companion.files.config import load_config
from fplir_companion.files.missionfile import load_mission
from fplir_companion.guidance.conductors import Conductor, Tower
from fplir_companion.mission.cycle import CyclePhase, WorkCycle
from fplir_companion.mission.plan import PlannedLanding, plan_mission
from fplir_companion.service.runner import plan_limits
from sitl.autopilot import GuidedTarget, Mode
from sitl.dynamics import RigidBodyState, euler_from_quat, quat_from_yaw
from sitl.line import LineModel
from sitl.sim import SimConfig, Simulation

MISSION = "config/missions/two-spans.toml"


def _plan() -> tuple[WorkCycle, LineModel]:
    cfg = load_config("config/companion.toml")
    s = cfg.safety
    mission = load_mission(MISSION, tower_stop_m=s.min_clearance_m)
    limits = plan_limits(cfg)
    steps = plan_mission(mission, limits)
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
    """Run the cycle at 20 Hz of vehicle time until ``until`` (bounded in vehicle time)."""
    ap = sim.autopilot
    end_s = sim.time_s + max_s
    while cycle.phase != until and sim.time_s < end_s:
        assert not sim.collision, sim.collision
        st = sim.state
        yaw = euler_from_quat(st.quat_wxyz)[2]
        out = cycle.on_state(sim.time_s, st.pos_ned_m, yaw, int(ap.landed_state), ap.armed)
        for c in out.commands:
            if c.kind == "disarm":
                assert ap.disarm(sim.time_s).accepted
            elif c.kind == "arm":
                assert ap.arm(sim.time_s).accepted
            elif c.kind == "takeoff":
                assert ap.takeoff(c.value, sim.time_s).accepted
            else:
                sim.walk_cmd = c.value
        if out.setpoint is not None:
            vel, yaw_sp = out.setpoint
            ap.set_position_target(GuidedTarget("vel", vel_ned_m_s=vel, yaw_rad=yaw_sp), sim.time_s)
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
    assert cycle.on_state(4.0, (0.0, 0.0, 0.0), 0.0, 1, False).setpoint is None
