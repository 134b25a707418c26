"""The work cycle on PX4's rules, against the PX4 double with the line (``tests.px4_double``).

No PX4 SITL runs here: the double plays PX4's modes on a point vehicle, with the conductors of
the short cycle to land on, walk and lift off (its wheels at rest on a wire, its walking motor
driven by MAV_CMD_DO_SET_ACTUATOR and braked by its deadman). The whole cycle as the service
flies it (``run_cycle`` over loopback UDP): take-off in Takeoff mode and OFFBOARD, the landing
in OFFBOARD, the disarm on the wire, the walk, and the lift-off as PX4 takes off: armed in Hold
(OFFBOARD would refuse the arm without a stream), NAV_TAKEOFF (AMSL, from the home PX4 moved to
the wire at that arm) in Takeoff mode, ending in Hold at the hover height (a next flight asks for
OFFBOARD after a stream, as after the first take-off).
Real time (the double keeps the wall clock); every wait bounded.
"""

from __future__ import annotations

import asyncio
from pathlib import Path

import pytest

from fplir_companion.files.config import parse_config
from fplir_companion.guidance.conductors import Conductor
from fplir_companion.mavlink import constants as c
from fplir_companion.mission.plan import PlannedLiftOff
from fplir_companion.service.contracts import ServiceOptions
from fplir_companion.service.cycle_runner import run_cycle
from fplir_companion.service.planning import plan_mission_file
from tests.integration.px4_autopilot import Px4Autopilot
from tests.integration.relay import LOOPBACK
from tests.integration.sitl_helpers import free_udp_port
from tests.px4_double import WHEEL_OFFSET_M, Px4Double

pytestmark = pytest.mark.integration

SHORT = Path(__file__).parent / "data" / "short-cycle.toml"
HOME_MSL_M = 488.0


@pytest.mark.timeout(240)
async def test_the_short_cycle_on_px4_s_rules_lands_walks_and_lifts_off() -> None:
    port = free_udp_port()
    cfg = parse_config(
        {
            "mavlink": {"connection": f"udpin:{LOOPBACK}:{port}"},
            "zenoh": {"enabled": False},
        },
        source="test",
    )
    mission, plan = plan_mission_file(cfg, SHORT)
    wires = tuple(o for o in mission.obstacles.conductors if isinstance(o, Conductor))
    double = Px4Double(
        home_alt_msl_m=HOME_MSL_M,
        mis_takeoff_alt_m=1.0,
        pos_ned_m=mission.start_ned_m,
        conductors=wires,
    )
    ap = Px4Autopilot(port, double)
    ap.start()
    try:
        report = await asyncio.wait_for(
            run_cycle(
                cfg,
                plan,
                (*mission.obstacles.conductors, *mission.obstacles.towers),
                stop=asyncio.Event(),
                connection=f"udpin:{LOOPBACK}:{port}",
                options=ServiceOptions(mission_timeout_s=120.0, heartbeat_timeout_s=10.0),
            ),
            timeout=220.0,
        )
    finally:
        ap.close()
    with ap.lock:
        log = [text for _, text in double.log]
        commands = [(m, a) for _, m, a in ap.commands]
        final = double.mode, double.armed, double.pos_ned_m

    assert report.completed and report.phase == "DONE", (report.failure, report.events[-6:])
    phases = [e["detail"].split(":")[0] for e in report.events if e["event"] == "phase"]
    assert phases == ["FLY", "LAND", "ON_LINE", "WALK", "LIFT_OFF", "DONE"], phases
    r = {x.name: x.value for x in report.results}
    assert 0.0 <= r["lateral_error_m"] < 0.05
    assert 0.0 <= r["walk_end_error_m"] < 0.05
    assert 0.0 <= r["lift_off_drift_m"] < 0.05
    # The walk: DO_SET_ACTUATOR accepted, the robot 3 m farther along A1 when it lifted off.
    walks = [m for m, a in commands if m.command == c.MAV_CMD_DO_SET_ACTUATOR]
    assert walks and all(a.result == c.MAV_RESULT_ACCEPTED for m, a in commands if m in walks)
    assert any(m.param1 > 0.0 for m in walks) and walks[-1].param1 == 0.0
    # The lift-off: disarmed on the wire, armed again in Hold (not in OFFBOARD, which refuses
    # an arm without a stream: never asked), home moved to the wire there, NAV_TAKEOFF to the
    # planned hover height AMSL, Takeoff ending in Hold.
    assert "disarmed" in log
    i_disarm = log.index("disarmed")
    after = log[i_disarm:]
    assert "armed in AUTO_LOITER" in after, after
    assert not any(t.startswith("arming refused") for t in log), log
    lift = next(s for s in plan if isinstance(s, PlannedLiftOff))
    takeoffs = [m for m, _ in commands if m.command == c.MAV_CMD_NAV_TAKEOFF]
    assert len(takeoffs) == 2  # from the ground, then from the wire
    wire_cg_d_m = lift.from_ned_m[2] + WHEEL_OFFSET_M
    assert takeoffs[1].param7 == pytest.approx(HOME_MSL_M - lift.to_ned_m[2], abs=0.02)
    assert double.home_ned_m[2] == pytest.approx(wire_cg_d_m, abs=0.05)
    assert double.home_ned_m[0] == pytest.approx(lift.from_ned_m[0], abs=0.05)
    i_arm = i_disarm + after.index("armed in AUTO_LOITER")
    rest = log[i_arm:]
    assert "mode AUTO_LOITER -> AUTO_TAKEOFF" in rest
    assert "mode AUTO_TAKEOFF -> AUTO_LOITER" in rest
    # The lift-off is the short cycle's last step: the robot stays in Hold at the hover height.
    assert not any(t.endswith("-> OFFBOARD") for t in rest), rest
    mode, armed, pos = final
    assert armed and mode == "AUTO_LOITER"
    assert pos[2] == pytest.approx(lift.to_ned_m[2], abs=0.1)  # held at the hover height
