"""The service's take-off and OFFBOARD hand-over by PX4's rules, against the PX4 double.

No PX4 SITL runs here: ``tests.integration.px4_autopilot`` serves ``tests.px4_double`` (PX4's
mode rules on a point vehicle) over loopback on free ports, and the service (``run_service``,
zenoh off) flies against it as it would against PX4:

- on the ground, disarmed: arm, NAV_TAKEOFF (param7 AMSL) in Takeoff mode, Hold, a setpoint
  stream, OFFBOARD, the path to its end, Hold;
- OFFBOARD refused (no stream reaches PX4): the run ends with one clear line (``run``: exit
  code 2), the vehicle in Hold;
- the stream lost in OFFBOARD: PX4's failsafe (Hold after COM_OF_LOSS_T) and the service
  standing down: no setpoint and no OFFBOARD request after it saw Hold.

Every wait is on the double's state or vehicle time, bounded.
"""

from __future__ import annotations

import asyncio
import contextlib
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from fplir_companion.errors import MissionError
from fplir_companion.files.config import CompanionConfig, parse_config
from fplir_companion.files.pathfile import load_path
from fplir_companion.guidance.path import WaypointPath
from fplir_companion.mavlink import constants as c
from fplir_companion.service.contracts import ServiceOptions, ServiceReport
from tests.integration import sitl_helpers
from tests.integration.px4_autopilot import Px4Autopilot
from tests.integration.relay import LOOPBACK
from tests.integration.sitl_helpers import free_udp_port
from tests.integration.test_service_safety import service_task
from tests.integration.waits import wait_until
from tests.px4_double import Px4Double

pytestmark = pytest.mark.integration

HEIGHT_M = 2.0
HOME_MSL_M = 488.0
SPEED_M_S = 0.5


def config(port: int) -> CompanionConfig:
    return parse_config(
        {
            "mavlink": {"connection": f"udpin:{LOOPBACK}:{port}"},
            "mission": {"auto_start": True, "takeoff_altitude_m": HEIGHT_M},
            "zenoh": {"enabled": False},
        },
        source="test",
    )


def a_path(tmp_path: Path, length_m: float) -> WaypointPath:
    waypoints = [(0.0, 0.0, -HEIGHT_M), (length_m, 0.0, -HEIGHT_M)]
    return load_path(sitl_helpers.write_path(tmp_path, waypoints, SPEED_M_S, "px4-takeoff"))


@contextlib.contextmanager
def px4(port: int) -> Iterator[Px4Autopilot]:
    # MIS_TAKEOFF_ALT below the take-off height, as the FPLIR's PX4 parameters set it.
    ap = Px4Autopilot(port, Px4Double(home_alt_msl_m=HOME_MSL_M, mis_takeoff_alt_m=1.0))
    ap.start()
    try:
        yield ap
    finally:
        ap.close()


def service(
    cfg: CompanionConfig, path: WaypointPath, options: ServiceOptions
) -> contextlib.AbstractAsyncContextManager[tuple[asyncio.Task[ServiceReport], asyncio.Event]]:
    """The path service as a task (``service_task``); a MissionError it ends with is the
    test's to read from the task."""
    return service_task(cfg, path, options, expected=(MissionError,))


def command_names(ap: Px4Autopilot) -> list[tuple[int, int]]:
    """(MAV_CMD, result) of every command but the stream and message requests."""
    skip = (c.MAV_CMD_SET_MESSAGE_INTERVAL, c.MAV_CMD_REQUEST_MESSAGE)
    with ap.lock:
        return [(m.command, a.result) for _, m, a in ap.commands if m.command not in skip]


async def test_takes_off_in_takeoff_mode_holds_then_flies_the_path_in_offboard(
    tmp_path: Path,
) -> None:
    port = free_udp_port()
    path = a_path(tmp_path, 2.0)
    opts = ServiceOptions(exit_when_done=True, mission_timeout_s=60.0)
    with px4(port) as ap:
        assert ap.double.landed_state == c.MAV_LANDED_STATE_ON_GROUND
        async with service(config(port), path, opts) as (task, _stop):
            report = await asyncio.wait_for(asyncio.shield(task), timeout=60.0)
        with ap.lock:
            log = list(ap.double.log)
            final = ap.double.mode, ap.double.pos_ned_m, ap.double.armed

    assert report.completed, report.failsafes
    # Arm (in POSCTL, on the ground), take off, OFFBOARD; at the end, Hold.
    assert command_names(ap) == [
        (c.MAV_CMD_COMPONENT_ARM_DISARM, c.MAV_RESULT_ACCEPTED),
        (c.MAV_CMD_NAV_TAKEOFF, c.MAV_RESULT_ACCEPTED),
        (c.MAV_CMD_DO_SET_MODE, c.MAV_RESULT_ACCEPTED),
        (c.MAV_CMD_DO_SET_MODE, c.MAV_RESULT_ACCEPTED),
    ]
    assert ap.mode_requests() == ["OFFBOARD", "AUTO_LOITER"]
    takeoff = next(m for _, m, _ in ap.commands if m.command == c.MAV_CMD_NAV_TAKEOFF)
    assert takeoff.param7 == pytest.approx(HOME_MSL_M + HEIGHT_M)  # AMSL, as PX4 reads it
    texts = [text for _, text in log]
    assert texts[:2] == ["armed in POSCTL", "mode POSCTL -> AUTO_TAKEOFF"]
    assert texts[2].startswith("take-off done at")
    assert texts[3] == "mode AUTO_TAKEOFF -> AUTO_LOITER"
    assert "mode AUTO_LOITER -> OFFBOARD" in texts
    t_done = next(t for t, text in log if text.startswith("take-off done"))
    t_offboard = next(t for t, text in log if text == "mode AUTO_LOITER -> OFFBOARD")
    # No setpoint during the take-off; a stream of >= 1 s in Hold before OFFBOARD.
    times = [t for t, _ in ap.setpoints]
    assert times and times[0] > t_done
    assert t_offboard - times[0] >= 1.0
    mode, pos, armed = final
    assert mode == "AUTO_LOITER" and armed
    assert pos[0] == pytest.approx(2.0, abs=0.5)
    assert -pos[2] == pytest.approx(HEIGHT_M, abs=0.2)


async def test_offboard_refused_ends_the_run_with_one_line_and_the_vehicle_in_hold(
    tmp_path: Path,
) -> None:
    port = free_udp_port()
    path = a_path(tmp_path, 2.0)
    with px4(port) as ap:
        ap.drop_setpoints = True  # no stream reaches PX4
        async with service(config(port), path, ServiceOptions()) as (task, _stop):
            with pytest.raises(MissionError) as err:
                await asyncio.wait_for(asyncio.shield(task), timeout=30.0)
        mode, armed, height_m = ap.double.mode, ap.double.armed, ap.double.height_m

    text = str(err.value)
    assert "\n" not in text
    assert text.startswith(
        "set mode OFFBOARD (px4) refused by the autopilot: TEMPORARILY_REJECTED"
    ), text
    assert "setpoint stream of at least 2 Hz" in text
    assert ap.dropped > 0
    assert ap.mode_requests() == ["OFFBOARD"]  # asked once, not again
    assert (mode, armed) == ("AUTO_LOITER", True)
    assert height_m == pytest.approx(HEIGHT_M, abs=0.1)


async def test_stream_lost_in_offboard_px4_holds_and_the_service_stands_down(
    tmp_path: Path,
) -> None:
    port = free_udp_port()
    path = a_path(tmp_path, 8.0)
    with px4(port) as ap:
        async with service(config(port), path, ServiceOptions(record=True)) as (task, stop):
            await wait_until(
                lambda: ap.double.mode == "OFFBOARD" and ap.double.pos_ned_m[0] > 0.5,
                40.0,
                "the path flown in OFFBOARD",
                task,
            )
            ap.drop_setpoints = True
            await wait_until(
                lambda: ap.double.mode == "AUTO_LOITER", 10.0, "PX4's offboard-loss failsafe", task
            )
            t_hold = ap.now_s()
            # Two heartbeats in Hold have gone out: the service has seen it.
            await wait_until(
                lambda: (
                    len([t for t, m in ap.heartbeats if t >= t_hold and m == "AUTO_LOITER"]) >= 2
                ),
                10.0,
                "two heartbeats in Hold",
                task,
            )
            with ap.lock:
                ap.drop_setpoints = False
                heard = len(ap.setpoints)
            t_back = ap.now_s()
            await wait_until(lambda: ap.now_s() > t_back + 1.5, 10.0, "1.5 s of vehicle time")
            with ap.lock:
                after = ap.setpoints[heard:]
            mode = ap.double.mode
            stop.set()
            report = await asyncio.wait_for(asyncio.shield(task), timeout=10.0)

    failsafes = [text for _, text in ap.double.log if text.startswith("offboard lost")]
    assert failsafes == ["offboard lost: failsafe to AUTO_LOITER"]
    # The service does not fight the failsafe: no setpoint, no OFFBOARD request after it.
    assert after == []
    assert mode == "AUTO_LOITER"
    assert ap.mode_requests() == ["OFFBOARD"]
    lost = [e for e in report.events if e["event"] == "handover_lost"]
    assert [e["detail"] for e in lost] == [
        "mode AUTO_LOITER: streaming stopped, not switching back"
    ]
    assert not report.completed


def test_run_refused_offboard_exits_2_with_one_line_naming_it(tmp_path: Path) -> None:
    port = free_udp_port()
    path_file = sitl_helpers.write_path(
        tmp_path, [(0.0, 0.0, -HEIGHT_M), (2.0, 0.0, -HEIGHT_M)], SPEED_M_S, "px4-takeoff"
    )
    cfg_file = tmp_path / "companion.toml"
    cfg_file.write_text(
        f'[mavlink]\nconnection = "udpin:{LOOPBACK}:{port}"\n'
        f"[mission]\nauto_start = true\ntakeoff_altitude_m = {HEIGHT_M}\n"
        f'path = "{path_file.name}"\n[zenoh]\nenabled = false\n',
        encoding="utf-8",
    )
    with px4(port) as ap:
        ap.drop_setpoints = True
        proc = subprocess.run(
            [sys.executable, "-m", "fplir_companion", "run", "--config", str(cfg_file)],
            capture_output=True,
            text=True,
            timeout=60.0,
            check=False,
        )
        mode, armed = ap.double.mode, ap.double.armed
    assert proc.returncode == 2, proc.stderr[-2000:]
    assert "Traceback" not in proc.stderr
    last = proc.stderr.strip().splitlines()[-1]
    assert last.startswith(
        "fplir-companion: set mode OFFBOARD (px4) refused by the autopilot: TEMPORARILY_REJECTED"
    ), last
    assert (mode, armed) == ("AUTO_LOITER", True)
