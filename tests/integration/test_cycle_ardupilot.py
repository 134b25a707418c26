"""The work cycle on the real ArduCopter: land on the conductor, walk, lift off, with ArduCopter
SITL flying the FPLIR physics and line (``fplir-sitl --autopilot ardupilot --conductors``).

ArduCopter's own land detector, disarm, arming on the wire, home moved where it arms, its RC
override timeout as the walk's deadman: none of them ours. Skipped unless ``ARDUCOPTER_BIN``
names an ArduCopter SITL binary (``.ci/run`` sets it when ``../shared/ardupilot`` is there).
"""

from __future__ import annotations

import asyncio
import os
import re
import subprocess
import sys
from dataclasses import replace
from pathlib import Path
from typing import Any

import pytest

from fplir_companion.files.config import load_config
from fplir_companion.files.pathfile import config_dir
from fplir_companion.mission.plan import PlannedLiftOff, PlannedStep
from fplir_companion.service.contracts import CycleReport
from fplir_companion.service.planning import plan_mission_file
from fplir_companion.sim.ardupilot_binary import ARDUCOPTER_BIN_ENV, arducopter_from_env
from fplir_companion.sim.flights import fly_cycle_in_sitl
from tests.integration.test_work_cycle import two_spans_met

FOUND = arducopter_from_env()
pytestmark = pytest.mark.integration
needs_arducopter = pytest.mark.skipif(
    FOUND is None,
    reason=f"{ARDUCOPTER_BIN_ENV} is not set (point it at an ArduCopter SITL binary)",
)

SPEEDUP = 10.0
SHORT = Path(__file__).parent / "data" / "short-cycle.toml"
TWO_SPANS = config_dir() / "missions" / "two-spans.toml"


def _plan(mission_file: Path) -> tuple[Any, Any, tuple[PlannedStep, ...]]:
    cfg = load_config(config_dir() / "companion.toml")
    cfg = replace(cfg, zenoh=replace(cfg.zenoh, enabled=False))
    mission, plan = plan_mission_file(cfg, mission_file)
    return cfg, mission, plan


def _results(report: CycleReport) -> dict[tuple[str, str], float]:
    return {(r.key, r.name): r.value for r in report.results}


def _events(report: CycleReport, name: str) -> list[str]:
    return [str(e["detail"]) for e in report.events if e["event"] == name]


@needs_arducopter
@pytest.mark.timeout(300)
def test_short_cycle_on_arducopter_lands_walks_and_lifts_off() -> None:
    cfg, mission, plan = _plan(SHORT)
    report = asyncio.run(
        fly_cycle_in_sitl(
            cfg,
            plan,
            (*mission.obstacles.conductors, *mission.obstacles.towers),
            SHORT.parent / mission.conductors_file,
            mission.start_ned_m,
            speedup=SPEEDUP,
            lockstep=True,
            autopilot="ardupilot",
        )
    )
    assert report.completed and report.phase == "DONE", (report.failure, report.events[-8:])
    assert (report.failure, report.collision, report.failsafes) == ("", "", [])
    r = _results(report)
    assert 0.0 <= r["leg[1]", "lateral_error_m"] < 0.05
    assert 0.0 <= r["leg[1]", "yaw_error_deg"] < 3.0
    assert 0.0 <= r["leg[2]", "walk_end_error_m"] < 0.05
    assert 0.0 <= r["leg[3]", "lift_off_drift_m"] < 0.05
    # ON_LINE only once ArduCopter's land detector said ON_GROUND and it took the disarm; the
    # lift-off only after it armed again on the wire.
    phases = [t.split(":")[0] for t in _events(report, "phase")]
    assert phases == ["FLY", "LAND", "ON_LINE", "WALK", "LIFT_OFF", "DONE"], phases
    print({k: round(v, 4) for k, v in r.items()})
    # Home locked on the ground where the cycle first armed (ArduCopter would otherwise move
    # it to the wire at the arming there): an RTL would go back there, not down onto the
    # conductor. The lift-off is ArduCopter's angle control taking off on a climbing attitude
    # (no NAV_TAKEOFF), and reaches the planned hover height.
    lift = next(s for s in plan if isinstance(s, PlannedLiftOff))
    (takeoff,) = _events(report, "takeoff")
    m = re.fullmatch(r"by attitude to (?P<up>[\d.]+) m up: home (?P<home>-?[\d.]+) m up", takeoff)
    assert m is not None, takeoff
    assert float(m["up"]) == pytest.approx(-lift.to_ned_m[2], abs=0.01)
    assert float(m["home"]) == pytest.approx(0.0, abs=0.1)
    # The walk: its wheels driven by ArduCopter's SERVO9 (RC pass-through of the override).
    walks = _events(report, "walk")
    assert any("stopped at 23." in t for t in walks), walks


@needs_arducopter
@pytest.mark.timeout(420)
def test_demo_two_spans_on_arducopter_meets_every_goal() -> None:
    # As a user runs it: two landings, two walks, two lift-offs and the crossing over tower
    # T1, on the real ArduCopter (lockstep: judged on the flight, not on the host's load).
    proc = subprocess.run(
        [
            *(sys.executable, "-m", "fplir_companion", "demo", "--mission", str(TWO_SPANS)),
            *("--autopilot", "ardupilot", "--speedup", f"{SPEEDUP:g}", "--lockstep", "--json"),
        ],
        capture_output=True,
        text=True,
        timeout=400,
    )
    two_spans_met(proc)
    assert "on ArduCopter" in proc.stdout


def test_demo_mission_on_arducopter_without_the_binary_is_one_line() -> None:
    env = {k: v for k, v in os.environ.items() if k != ARDUCOPTER_BIN_ENV}
    proc = subprocess.run(
        [
            *(sys.executable, "-m", "fplir_companion", "demo"),
            *("--mission", str(TWO_SPANS), "--autopilot", "ardupilot"),
        ],
        capture_output=True,
        text=True,
        timeout=60,
        env=env,
    )
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == [
        f"fplir-companion: --autopilot: ardupilot: {ARDUCOPTER_BIN_ENV} is not set: point it "
        "at an ArduCopter SITL binary"
    ]
    assert "Traceback" not in proc.stderr
