"""``fplir-companion run --mission``: the work cycle flown by the service as on the robot.

A SITL with the line (``start_sitl(conductors=...)``, the robot on the ground at the mission's
start) plays the robot; ``run --config C --mission M`` runs as a user starts it, its config
allowing the service to arm and take off (``mission.auto_start = true``), and must fly the
short cycle (take-off, land on A1, walk, lift off) to DONE with every goal met, then exit 0.
"""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

from fplir_companion.files.missionfile import load_mission
from fplir_companion.sim.sitl_process import start_sitl
from tests.integration.sitl_helpers import write_mission_config

pytestmark = pytest.mark.integration

#: 10x, as test_work_cycle.py says why: ``run --mission`` judges the cycle's setpoint gap (at
#: most 0.5 s of vehicle time), 20 ms of wall time at 25x, which a loaded two-core machine does
#: not always give a process (0.70 s measured here at 25x).
SPEEDUP = 10.0
SHORT = Path(__file__).parent / "data" / "short-cycle.toml"
#: ``  lateral_error 0.0 cm   goal <= 5 cm   ok`` (``yaw_error 0.00°``): name, value, unit, verdict.
GOAL_LINE = re.compile(r"^\s+(\w+) (-?[\d.]+) ?(cm|°)\s+goal <= .*\s(ok|FAILED)$")


@pytest.mark.timeout(240)
def test_run_mission_flies_the_short_cycle_to_done(tmp_path: Path) -> None:
    mission = load_mission(SHORT)
    sitl = start_sitl(
        speedup=SPEEDUP,
        start_ned_m=mission.start_ned_m,
        conductors=SHORT.parent / mission.conductors_file,
        # Lockstep: the goals (the cycle's setpoint gap among them) are judged in vehicle time,
        # whatever the host's load.
        extra_args=("--lockstep",),
    )
    try:
        cfg = write_mission_config(tmp_path, sitl.service_url)
        proc = subprocess.run(
            [
                *(sys.executable, "-m", "fplir_companion", "run"),
                *("--config", str(cfg), "--mission", str(SHORT)),
            ],
            capture_output=True,
            text=True,
            timeout=200,
        )
    finally:
        sitl.stop()
    out = proc.stdout
    # The verdict's lines first: an unmet goal is named there.
    verdict = [line for line in out.splitlines() if GOAL_LINE.match(line) or "goal" in line]
    assert proc.returncode == 0, (verdict, out[-1500:], proc.stderr[-1500:])
    assert "work cycle complete: every goal met" in out
    flight = re.search(
        r"^flight short-cycle-leg1-approach: completed True, ([\d.]+) s, rms ([\d.]+) m, "
        r"max ([\d.]+) m$",
        out,
        re.MULTILINE,
    )
    assert flight is not None, out
    duration_s, max_m = float(flight.group(1)), float(flight.group(3))
    # The approach was measured (its steps recorded), not left at zero.
    assert duration_s > 10.0 and 0.0 < max_m < 0.10, out
    goals = [GOAL_LINE.match(line) for line in out.splitlines()]
    measured = [(m.group(1), float(m.group(2)), m.group(4)) for m in goals if m]
    # The landing's lateral and yaw errors, the walk's end error, the lift-off's drift.
    assert [name for name, _, _ in measured] == [
        "lateral_error",
        "yaw_error",
        "walk_end_error",
        "lift_off_drift",
    ], out
    assert all(mark == "ok" for _, _, mark in measured), out
    values = {name: v for name, v, _ in measured}
    assert 0.0 <= values["lateral_error"] < 5.0  # cm
    assert 0.0 <= values["yaw_error"] < 3.0  # degrees
    assert 0.0 <= values["walk_end_error"] < 5.0  # cm
    assert 0.0 <= values["lift_off_drift"] < 5.0  # cm
