"""The whole work cycle over loopback MAVLink against the real SITL with the line.

``demo --mission`` as a user runs it (two-spans: two flights, two landings, two walks, two
lift-offs; its last-line JSON), a short mission in 5 m/s of wind along the line and (through
``demo --mission --wind``) across it, and ``run_cycle`` on the short mission with its landing
point moved 10 cm off the conductor: the wheels meet the wire off their groove, the SITL
reports the collision, and nothing after it flies.
"""

from __future__ import annotations

import asyncio
import json
import re
import subprocess
import sys
from dataclasses import replace
from pathlib import Path
from typing import Any

import pytest

from fplir_companion.cli.mission_demo import verdict
from fplir_companion.files.config import load_config
from fplir_companion.files.pathfile import config_dir
from fplir_companion.mission.plan import PlannedLanding, PlannedStep
from fplir_companion.service.contracts import CycleReport
from fplir_companion.service.planning import plan_mission_file
from fplir_companion.sim.flights import fly_cycle_in_sitl

pytestmark = pytest.mark.integration

#: 10x, as test_service_paths.py flies: these tests check the cycle's setpoint gap (at most
#: 0.5 s of vehicle time), a bound on the service's rate, not on the machine. At 25x that was
#: 20 ms of wall time, and on two loaded cores the service's process is not scheduled for
#: 100-115 ms at times (measured: wake-ups of the loop that come that late, in every phase,
#: none of it spent in the loop's own work, 0.2 ms at most per position): 0.55-0.75 s of
#: vehicle time. At 10x 0.5 s is 50 ms of wall time, the SITL and the service keep half their
#: time spare, and the longest gap measured was 0.25 s.
SPEEDUP = 10.0
SHORT = Path(__file__).parent / "data" / "short-cycle.toml"
TWO_SPANS = config_dir() / "missions" / "two-spans.toml"


def _demo_mission(mission: Path, *extra: str, timeout_s: float) -> subprocess.CompletedProcess[str]:
    """``fplir-companion demo --mission MISSION --speedup SPEEDUP --lockstep --json`` as a user
    runs it (in lockstep: the goals are judged on the flight, not on the host's load)."""
    return subprocess.run(
        [
            *(sys.executable, "-m", "fplir_companion", "demo", "--mission", str(mission)),
            *("--speedup", f"{SPEEDUP:g}", "--lockstep", *extra, "--json"),
        ],
        capture_output=True,
        text=True,
        timeout=timeout_s,
    )


@pytest.mark.timeout(300)
def test_demo_mission_two_spans_meets_every_goal() -> None:
    proc = _demo_mission(TWO_SPANS, timeout_s=290.0)
    r = two_spans_met(proc)
    legs = {(x["key"], x["name"]): x["value"] for x in r["legs"]}
    assert set(legs) == {
        ("leg[1]", "lateral_error_m"),
        ("leg[1]", "yaw_error_deg"),
        ("leg[2]", "walk_end_error_m"),
        ("leg[3]", "lift_off_drift_m"),
        ("leg[4]", "lateral_error_m"),
        ("leg[4]", "yaw_error_deg"),
        ("leg[5]", "walk_end_error_m"),
        ("leg[6]", "lift_off_drift_m"),
    }
    for f in r["flights"]:
        assert f["max_error_m"] < 0.1
        assert f["setpoints"] >= 10.0 * f["duration_s"]
    assert r["setpoint_rate_hz"] >= 10.0
    assert r["longest_gap_s"] <= 0.5


def two_spans_met(proc: subprocess.CompletedProcess[str]) -> dict[str, Any]:
    """The JSON report of ``demo --mission two-spans.toml --json`` that exited 0, checked for
    what every autopilot must meet: DONE, no collision or failsafe, every landing, walk and
    lift-off within its goal, both flights completed."""
    assert proc.returncode == 0, (proc.stdout[-3000:], proc.stderr[-2000:])
    r: dict[str, Any] = json.loads(proc.stdout.strip().splitlines()[-1])
    assert (r["mission"], r["ok"], r["completed"], r["phase"]) == ("two-spans", True, True, "DONE")
    assert (r["failure"], r["collision"], r["failsafes"], r["failed"]) == ("", "", [], [])
    legs = {(x["key"], x["name"]): x["value"] for x in r["legs"]}
    for key in ("leg[1]", "leg[4]"):
        assert 0.0 <= legs[key, "lateral_error_m"] < 0.05
        assert 0.0 <= legs[key, "yaw_error_deg"] < 3.0
    for key in ("leg[2]", "leg[5]"):
        assert 0.0 <= legs[key, "walk_end_error_m"] < 0.05
    for key in ("leg[3]", "leg[6]"):
        assert 0.0 <= legs[key, "lift_off_drift_m"] < 0.05
    assert all(x["met"] for x in r["legs"])
    flights = r["flights"]
    assert [f["path"] for f in flights] == ["two-spans-leg1-approach", "two-spans-leg4-crossing"]
    assert all(f["completed"] for f in flights)
    assert "work cycle complete: every goal met" in proc.stdout
    return r


def _plan(mission_file: Path) -> tuple[Any, Any, tuple[PlannedStep, ...]]:
    cfg = load_config(config_dir() / "companion.toml")
    cfg = replace(cfg, zenoh=replace(cfg.zenoh, enabled=False))
    mission, plan = plan_mission_file(cfg, mission_file)
    return cfg, mission, plan


def _fly(
    cfg: Any,
    mission: Any,
    plan: tuple[PlannedStep, ...],
    wind_ned_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0),
) -> CycleReport:
    obstacles = (*mission.obstacles.conductors, *mission.obstacles.towers)
    conductors_file = SHORT.parent / mission.conductors_file
    return asyncio.run(
        fly_cycle_in_sitl(
            cfg,
            plan,
            obstacles,
            conductors_file,
            mission.start_ned_m,
            speedup=SPEEDUP,
            wind_ned_m_s=wind_ned_m_s,
            lockstep=True,
        )
    )


@pytest.mark.timeout(180)
def test_short_cycle_over_run_cycle_meets_every_goal() -> None:
    cfg, mission, plan = _plan(SHORT)
    report = _fly(cfg, mission, plan)
    assert report.completed and report.phase == "DONE", report.failure
    assert (report.failure, report.collision, report.failsafes) == ("", "", [])
    got = {r.name: r.value for r in report.results}
    assert set(got) == {"lateral_error_m", "yaw_error_deg", "walk_end_error_m", "lift_off_drift_m"}
    assert got["lateral_error_m"] < 0.05
    assert got["yaw_error_deg"] < 3.0
    assert got["walk_end_error_m"] < 0.05
    assert got["lift_off_drift_m"] < 0.05
    phases = [e["detail"].split(":")[0] for e in report.events if e["event"] == "phase"]
    assert phases == ["FLY", "LAND", "ON_LINE", "WALK", "LIFT_OFF", "DONE"]
    assert report.setpoint_rate_hz >= 10.0 and report.longest_gap_s <= 0.5


@pytest.mark.timeout(180)
def test_short_cycle_meets_every_goal_in_5_m_s_along_the_line() -> None:
    # A1 runs north: a wind from the south blows along it.
    cfg, mission, plan = _plan(SHORT)
    report = _fly(cfg, mission, plan, wind_ned_m_s=(5.0, 0.0, 0.0))
    assert report.completed and report.phase == "DONE", report.failure
    assert (report.failure, report.collision, report.failsafes) == ("", "", [])
    got = {r.name: r.value for r in report.results}
    assert set(got) == {"lateral_error_m", "yaw_error_deg", "walk_end_error_m", "lift_off_drift_m"}
    assert got["lateral_error_m"] <= 0.05
    assert got["yaw_error_deg"] <= 3.0
    assert got["lift_off_drift_m"] <= 0.05
    assert report.setpoint_rate_hz >= 10.0 and report.longest_gap_s <= 0.5


@pytest.mark.timeout(180)
def test_demo_mission_meets_every_goal_in_5_m_s_across_the_line() -> None:
    # A wind from the west blows across A1: ``demo --mission --wind`` as a user runs it.
    proc = _demo_mission(SHORT, "--wind", "0,5,0", timeout_s=170.0)
    assert proc.returncode == 0, (proc.stdout[-3000:], proc.stderr[-2000:])
    assert "wind N 0 E 5 D 0 m/s" in proc.stdout
    r = json.loads(proc.stdout.strip().splitlines()[-1])
    assert (r["ok"], r["completed"], r["phase"]) == (True, True, "DONE")
    assert (r["failure"], r["collision"], r["failsafes"], r["failed"]) == ("", "", [], [])
    legs = {x["name"]: x["value"] for x in r["legs"]}
    assert set(legs) == {"lateral_error_m", "yaw_error_deg", "walk_end_error_m", "lift_off_drift_m"}
    assert legs["lateral_error_m"] <= 0.05
    assert legs["yaw_error_deg"] <= 3.0
    assert legs["lift_off_drift_m"] <= 0.05


@pytest.mark.timeout(180)
def test_a_landing_off_the_groove_is_a_collision_and_nothing_flies_after_it() -> None:
    cfg, mission, plan = _plan(SHORT)
    # The descent steers 10 cm east of the conductor: inside the body's slot (12 cm) but off
    # the wheels' groove (6 cm), so the wire meets a wheel flange.
    moved = tuple(
        replace(
            s, landing_ned_m=(s.landing_ned_m[0], s.landing_ned_m[1] + 0.10, s.landing_ned_m[2])
        )
        if isinstance(s, PlannedLanding)
        else s
        for s in plan
    )
    report = _fly(cfg, mission, moved)
    assert not report.completed
    assert report.phase == "FAILED"
    assert report.collision.startswith("collision with A1"), report
    assert report.failure == report.collision
    assert verdict(report, moved) == [f"collision: {report.collision}"]  # demo exits 1
    # One flight (the approach), then the landing that hit: no walk, no lift-off, no re-arm.
    assert len(report.flights) == 1 and report.flights[0].completed
    phases = [e["detail"].split(":")[0] for e in report.events if e["event"] == "phase"]
    assert phases == ["FLY", "LAND", "FAILED"]
    # At most the touchdown was measured (the flange meets the wire as the groove's bottom
    # does, in the same few millimetres). The hit is on A1 (along north at east 1.00) at the
    # landing point, 20 m along it.
    assert {r.name for r in report.results} <= {"lateral_error_m", "yaw_error_deg"}
    hit = re.search(r" N(-?[\d.]+) E(-?[\d.]+) ", report.collision)
    assert hit is not None, report.collision
    landing = next(s for s in moved if isinstance(s, PlannedLanding))
    assert float(hit.group(1)) == pytest.approx(landing.landing_ned_m[0], abs=0.3)
    assert float(hit.group(2)) == pytest.approx(1.00, abs=0.02)
