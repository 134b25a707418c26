"""``demo --vehicles N`` when a vehicle fails: the run fails, says why, per vehicle.

Two faults: a computer that cannot keep up (below), and a vehicle a failsafe holds (the last
test), whose run ends with its own row while the other vehicle flies on.

A real fleet (zenoh router, ``fplir-sitl`` children, services in one event loop) through
``cmd_fleet_demo``, whose event loop is stalled once, in a controlled way, when vehicle 1 reports
that it follows its path: what an overloaded computer does to all the services of a fleet at
once, since they share that loop. The SITLs are other processes and keep flying meanwhile, so
the services' guidance pauses in vehicle time, and the run must exit 1 with one line per
vehicle naming the gap it measured.

Why this is not a flaky timed test: the stall is the fault being provoked, not a wait for
something. 1 s of wall time at speed-up 4 is 4 s of vehicle time; the verdict needs more than
0.5 s, so the SITLs (sleeping-free processes while this one sleeps) would have to run at less
than an eighth of their pace for the gap to be missed. The test then asserts the figures the
run itself measured (vehicle time), not the stall's length. The first segment is long enough
(6 m at 0.5 m/s) that the vehicles, flying on at their last setpoint for up to ArduPilot's 3 s
GUIDED timeout, are still on it when guidance resumes: the path completes with no failsafe, so
the gap is the only reason the run fails.
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Callable
from dataclasses import replace
from typing import Any

import pytest

from fplir_companion.cli import fleet as cli_fleet
from fplir_companion.files.config import parse_config
from fplir_companion.guidance.path import WaypointPath
from fplir_companion.service.planning import service_params
from fplir_companion.sim import fleet as sim_fleet
from fplir_companion.sim.fleet import MAX_STEP_GAP_S

pytestmark = [pytest.mark.integration, pytest.mark.timeout(180)]

HEIGHT_M = 1.0
SPEEDUP = 4.0
#: The event loop's stall (s of wall time): 4 s of vehicle time at SPEEDUP.
STALL_S = 1.0
PATH = WaypointPath(
    "stall",
    ((0.0, 0.0, -HEIGHT_M), (6.0, 0.0, -HEIGHT_M), (6.0, 3.0, -HEIGHT_M)),
    speed_m_s=0.5,
    start_ned_m=(0.0, 0.0, -HEIGHT_M),
)


def test_a_fleet_whose_loop_stalls_exits_1_with_each_vehicle_s_gap(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    cfg = parse_config({"mission": {"takeoff_altitude_m": HEIGHT_M}}, source="test")
    params = service_params(cfg, None, PATH.speed_m_s)
    stalled_at: list[str] = []
    real_run_fleet = sim_fleet.run_fleet

    async def run_fleet_with_a_stall(
        *args: Any, progress: Callable[[str], None], **kwargs: Any
    ) -> list[dict[str, Any]]:
        def stall_once(line: str) -> None:
            progress(line)
            # Called from vehicle 1's control loop: blocking here blocks every service.
            if not stalled_at and line.startswith("fplir1 ") and "FOLLOW" in line:
                stalled_at.append(line)
                time.sleep(STALL_S)

        return await real_run_fleet(*args, progress=stall_once, **kwargs)

    monkeypatch.setattr(sim_fleet, "run_fleet", run_fleet_with_a_stall)
    args = argparse.Namespace(vehicles=2, speedup=SPEEDUP, json=True, router=None)
    rc = cli_fleet.cmd_fleet_demo(args, cfg, PATH, params)
    out = capsys.readouterr().out.splitlines()
    result = json.loads(out[-1])
    rows = result["vehicles"]
    for r in rows:
        print(
            f"{r['vehicle_id']}: longest gap {r['max_step_gap_s']:.3f} s, "
            f"{r['setpoint_rate_hz']:.1f} Hz, completed {r['completed']}, failsafes "
            f"{r['failsafes']}"
        )

    assert stalled_at and "segment=1/2" in stalled_at[0]
    assert rc == 1 and result["ok"] is False
    assert [r["vehicle_id"] for r in rows] == ["fplir1", "fplir2"]
    for r in rows:
        # Arrived, no failsafe: "done" alone would have said yes.
        assert r["completed"] and not r["failsafes"], r
        assert r["max_step_gap_s"] > MAX_STEP_GAP_S, r
        gap = f"longest gap {r['max_step_gap_s']:.2f} s above 0.5 s"
        assert gap in r["problems"], r["problems"]
        line = f"{r['vehicle_id']}: {'; '.join(r['problems'])}"
        assert line in out and line in result["failures"]
    assert "fleet FAILED: 2 of 2 vehicles" in out


def test_a_vehicle_held_by_a_failsafe_is_its_own_row_while_the_other_flies_on(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    # Vehicle 2 starts 4 m behind the path's start, beyond a 2 m max_join_distance_m: its join
    # is refused and it holds. Nobody takes a simulated vehicle over, so its run ends there
    # with its own row; vehicle 1 completes, and the fleet exits 1 naming vehicle 2 only.
    cfg = parse_config(
        {"mission": {"takeoff_altitude_m": HEIGHT_M}, "safety": {"max_join_distance_m": 2.0}},
        source="test",
    )
    params = service_params(cfg, None, PATH.speed_m_s)
    real_plan_fleet = sim_fleet.plan_fleet

    def plan_with_vehicle_2_behind(*args: Any, **kwargs: Any) -> list[sim_fleet.FleetVehicle]:
        first, second = real_plan_fleet(*args, **kwargs)
        n, e, d = second.start_ned_m
        return [first, replace(second, start_ned_m=(n - 4.0, e, d))]

    monkeypatch.setattr(sim_fleet, "plan_fleet", plan_with_vehicle_2_behind)
    args = argparse.Namespace(vehicles=2, speedup=SPEEDUP, json=True, router=None)
    rc = cli_fleet.cmd_fleet_demo(args, cfg, PATH, params)
    out = capsys.readouterr().out.splitlines()
    result = json.loads(out[-1])
    first, second = result["vehicles"]

    assert rc == 1 and result["ok"] is False
    assert first["vehicle_id"] == "fplir1" and first["completed"] and first["problems"] == []
    assert second["vehicle_id"] == "fplir2" and not second["completed"]
    assert second["failsafes"] == ["join_refused"]
    assert second["problems"] == ["path not completed", "failsafes join_refused"]
    assert result["failures"] == ["fplir2: path not completed; failsafes join_refused"]
