"""``run --mission`` on an autopilot whose parameters forbid the walk's RC override ends before
anything moves.

The SITL plays ArduCopter with the line; a ground station (sysid 255) sets one parameter wrong
by PARAM_SET (confirmed by the SITL's PARAM_VALUE): ``SERVO9_FUNCTION`` 0 (no output passes
the walk's channel through), ``RC_OVERRIDE_TIME`` 3 (an override outlives the wheels' 0.3 s
deadman), ``MAV_GCS_SYSID`` 255 (overrides from the service ignored), ``GUID_OPTIONS`` 8 (the
lift-off's climb rate would be read as a thrust). ``run --config C
--mission M`` (the short cycle, which walks) must then exit 2 with one line naming the
parameter, its value and what it must be, no traceback, and the vehicle never armed: the
ground station watches every HEARTBEAT from the service's start to its end.
"""

from __future__ import annotations

import contextlib
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest

from fplir_companion.files.missionfile import load_mission
from fplir_companion.mavlink import constants as c
from fplir_companion.mavlink._dialect import mavlink2
from fplir_companion.sim.sitl_process import start_sitl
from tests.integration.sitl_helpers import write_mission_config
from tests.integration.test_service_safety import Pilot

pytestmark = pytest.mark.integration

SHORT = Path(__file__).parent / "data" / "short-cycle.toml"


def _set_param(pilot: Pilot, name: str, value: float) -> None:
    """PARAM_SET, confirmed by the autopilot's PARAM_VALUE (bounded)."""
    for _ in range(3):
        pilot.conn.mav.param_set_send(1, 1, name.encode(), value, mavlink2.MAV_PARAM_TYPE_REAL32)
        deadline = time.monotonic() + 2.0
        while time.monotonic() < deadline:
            m: Any = pilot.conn.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.2)
            if m is not None and m.param_id == name and m.param_value == value:
                return
    raise AssertionError(f"{name} not set to {value:g}")


@pytest.mark.timeout(120)
@pytest.mark.parametrize(
    ("name", "value", "line"),
    [
        (
            "SERVO9_FUNCTION",
            0.0,
            "fplir-companion: ArduCopter SERVO9_FUNCTION is 0: the walking motor's output "
            "(walk_rc_channel 9) needs 1 (RC pass-through) or 59 (RCIN9)",
        ),
        (
            "RC_OVERRIDE_TIME",
            3.0,
            "fplir-companion: ArduCopter RC_OVERRIDE_TIME is 3: the walk's RC override must "
            "end by itself within the wheels' deadman, so it needs > 0 and <= 0.3 s (-1 never "
            "ends it, 0 ignores it)",
        ),
        (
            "MAV_GCS_SYSID",
            255.0,
            "fplir-companion: ArduCopter MAV_GCS_SYSID is 255: ArduCopter takes RC overrides "
            "only from that system, so it needs 1 (the service's mavlink.sysid)",
        ),
        (
            "GUID_OPTIONS",
            8.0,
            "fplir-companion: ArduCopter GUID_OPTIONS is 8: its bit 3 (8) reads "
            "SET_ATTITUDE_TARGET's thrust as a thrust, and the lift-off sends a climb rate; it "
            "needs bit 3 clear",
        ),
    ],
)
def test_a_parameter_that_forbids_the_walk_ends_the_run_before_anything_moves(
    tmp_path: Path, name: str, value: float, line: str
) -> None:
    mission = load_mission(SHORT)
    sitl = start_sitl(
        speedup=1.0,
        start_ned_m=mission.start_ned_m,
        conductors=SHORT.parent / mission.conductors_file,
        serve_tcp=True,
    )
    pilot: Pilot | None = None
    proc: subprocess.Popen[str] | None = None
    armed: list[int] = []
    beats = 0
    try:
        pilot = Pilot(sitl.tcp_url)
        _set_param(pilot, name, value)
        cfg = write_mission_config(tmp_path, sitl.service_url)
        proc = subprocess.Popen(
            [
                *(sys.executable, "-m", "fplir_companion", "run"),
                *("--config", str(cfg), "--mission", str(SHORT)),
            ],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        deadline = time.monotonic() + 60.0
        while proc.poll() is None:
            assert time.monotonic() < deadline, "run --mission did not end within 60 s"
            hb: Any = pilot.conn.recv_match(type="HEARTBEAT", blocking=True, timeout=0.2)
            if hb is not None and hb.get_srcSystem() == 1 and hb.get_srcComponent() == 1:
                beats += 1
                if hb.base_mode & c.MAV_MODE_FLAG_SAFETY_ARMED:
                    armed.append(hb.base_mode)
        out, err = proc.communicate(timeout=10.0)
        # The vehicle as it was: on the ground, disarmed, whatever it sent after the end.
        hb = pilot.conn.recv_match(type="HEARTBEAT", blocking=True, timeout=3.0)
        assert hb is not None and not hb.base_mode & c.MAV_MODE_FLAG_SAFETY_ARMED
    finally:
        if proc is not None and proc.poll() is None:
            proc.kill()
            with contextlib.suppress(subprocess.TimeoutExpired):
                proc.wait(10.0)
        if pilot is not None:
            pilot.close()
        sitl.stop()
    print(err.strip().splitlines()[-1])
    assert proc.returncode == 2, (out[-2000:], err[-2000:])
    assert "Traceback" not in err
    assert err.strip().splitlines()[-1] == line
    assert err.count(f"ArduCopter {name} is") == 1  # one line, said once
    assert armed == [] and beats >= 1
    assert "touchdown" not in out and "auto_start" not in err
