"""A ``run`` SIGKILLed mid-flight and started again resumes where it was.

The service runs as on the robot: ``fplir-companion run`` processes against the real
``fplir-sitl`` over loopback, ``$STATE_DIRECTORY`` set as systemd sets it. Between the kill
and the restart the SITL keeps flying: GUIDED and armed, it flies the last velocity setpoint
until GUID_TIMEOUT, then brakes to a hover.

- **A path that passes near itself**: its fourth segment runs south toward the first and
  ends 0.6 m from it. The service is killed on that segment; the vehicle drifts on past the
  segment's end, to where the *nearest* segment is the first one (asserted: a restart joining
  the nearest segment would fly the whole path again). Started again, the service resumes at
  segment 4 (event ``resumed``), joins the rest of the path there and completes it: no
  waypoint of the first four segments reached again, no position back on them, and resumed
  within 5 s of vehicle time of the restarted service's first message on the wire.
- **A work cycle killed mid-walk** (``run --mission``): started again, it resumes the walk
  from the robot's measured position on the line (the wheels kept turning meanwhile), lifts
  off and completes: exit 0, one landing, one lift-off, one walk to its end, every goal met.

Waits are on what the SITL sends (positions, modes) and on the service's log, all bounded.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import re
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from fplir_companion.files.missionfile import load_mission
from fplir_companion.files.pathfile import load_path
from fplir_companion.guidance.path import closest_point
from fplir_companion.mavlink import constants as c
from fplir_companion.mavlink._dialect import mavlink2
from tests.integration.relay import LOOPBACK, UdpRelay
from tests.integration.sitl_helpers import free_udp_port, start_sitl, write_path
from tests.integration.test_service_safety import Pilot
from tests.integration.waits import wait_until_blocking

pytestmark = pytest.mark.integration

HEIGHT_M = 2.0
SPEED_M_S = 0.5
#: Out along north, round, and back south toward the first segment, ending 0.6 m from it.
NEAR_ITSELF: tuple[tuple[float, float, float], ...] = (
    (0.0, 0.0, -HEIGHT_M),
    (6.0, 0.0, -HEIGHT_M),
    (6.0, 4.0, -HEIGHT_M),
    (3.0, 4.0, -HEIGHT_M),
    (3.0, 0.6, -HEIGHT_M),
    (0.0, 0.6, -HEIGHT_M),
)
#: GUID_TIMEOUT for the path test (s of vehicle time): long enough for the killed service's last
#: setpoint to carry the vehicle past its segment's end, toward the first segment.
GUID_TIMEOUT_S = 5.0
SHORT = Path(__file__).parent / "data" / "short-cycle.toml"
RESUMED = re.compile(r"resumed: at segment (\d+) .* at t = ([\d.]+) s \(vehicle time\)")


def _progress(state: Path) -> dict[str, Any] | None:
    try:
        doc = json.loads((state / "progress.json").read_text(encoding="utf-8"))
    except (FileNotFoundError, json.JSONDecodeError):
        return None
    return doc if isinstance(doc, dict) else None


def _start(cmd: list[str], log_path: Path, state: Path) -> subprocess.Popen[bytes]:
    # As systemd sets it: possibly several paths, the first one the service's.
    env = {**os.environ, "STATE_DIRECTORY": f"{state}:{state.parent / 'unused'}"}
    with open(log_path, "wb") as log:
        return subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=env)


def _kill(proc: subprocess.Popen[bytes]) -> None:
    if proc.poll() is None:
        proc.kill()
        proc.wait(10.0)


def _set_param(pilot: Pilot, name: str, value: float) -> None:
    """PARAM_SET, confirmed by the autopilot's PARAM_VALUE."""
    for _ in range(3):
        pilot.conn.mav.param_set_send(1, 1, name.encode(), value, mavlink2.MAV_PARAM_TYPE_REAL32)
        with contextlib.suppress(TimeoutError):
            pilot.wait("PARAM_VALUE", lambda m: m.param_id == name and m.param_value == value, 2.0)
            return
    raise AssertionError(f"{name} not set")


@contextlib.contextmanager
def _path_rig(tmp_path: Path) -> Iterator[tuple[UdpRelay, Pilot, Path, Path]]:
    """A relay in front of the service's port, the SITL behind it, a pilot watching, a config."""
    port = free_udp_port()
    path_file = write_path(tmp_path, NEAR_ITSELF, SPEED_M_S, "near-itself")
    cfg_file = tmp_path / "companion.toml"
    cfg_file.write_text(
        f'[mavlink]\nconnection = "udpin:{LOOPBACK}:{port}"\n'
        f"[mission]\nauto_start = true\ntakeoff_altitude_m = {HEIGHT_M}\n"
        f'path = "{path_file.name}"\n[zenoh]\nenabled = false\n',
        encoding="utf-8",
    )
    with UdpRelay(port) as relay:
        sitl = start_sitl(tmp_path, speedup=2.0, udp_ports=[relay.in_port])
        pilot: Pilot | None = None
        try:
            pilot = Pilot(sitl.tcp_url)
            yield relay, pilot, cfg_file, path_file
        finally:
            if pilot is not None:
                pilot.close()
            sitl.stop()


@pytest.mark.timeout(240)
def test_sigkill_mid_path_resumes_at_the_segment_it_was_flying(tmp_path: Path) -> None:
    state = tmp_path / "state"
    with _path_rig(tmp_path) as (relay, pilot, cfg_file, path_file):
        path = load_path(path_file)
        _set_param(pilot, "GUID_TIMEOUT", GUID_TIMEOUT_S)
        cmd = [sys.executable, "-m", "fplir_companion", "run", "--config", str(cfg_file)]
        first = _start(cmd, tmp_path / "first.log", state)
        second: subprocess.Popen[bytes] | None = None
        try:
            # Segment 4 (from 0: 3), running south: saved, then the service is killed.
            wait_until_blocking(
                lambda: (_progress(state) or {}).get("segment") == 3, 90.0, "segment 4 saved"
            )
            pilot.wait("LOCAL_POSITION_NED", lambda m: m.y < 2.8 and m.vy < -0.3, 20.0)
            assert first.poll() is None, (tmp_path / "first.log").read_text()
            first.send_signal(signal.SIGKILL)
            first.wait(10.0)
            saved = _progress(state)
            assert saved is not None and saved["segment"] == 3 and saved["kind"] == "path"
            # Flying on, then braked to a hover, still GUIDED and armed.
            pilot.wait(
                "LOCAL_POSITION_NED",
                lambda m: math.hypot(m.vx, m.vy) < 0.05 and m.y < 0.5,
                30.0,
            )
            hb = pilot.wait("HEARTBEAT", lambda m: m.get_srcComponent() == 1, 5.0)
            assert hb.custom_mode == c.COPTER_MODE_GUIDED
            assert hb.base_mode & c.MAV_MODE_FLAG_SAFETY_ARMED
            lp = pilot.wait("LOCAL_POSITION_NED", lambda m: True, 5.0)
            here = (lp.x, lp.y, lp.z)
            # The premise: the nearest segment is now the first one, not the one flown.
            assert closest_point(path, here).segment == 0, here

            restarted_at = time.monotonic()
            second = _start(cmd, tmp_path / "second.log", state)

            def complete() -> bool:
                return "path complete" in (tmp_path / "second.log").read_text()

            wait_until_blocking(complete, 90.0, "the restarted service to complete the path")
            second.send_signal(signal.SIGTERM)
            assert second.wait(15.0) == 0
        finally:
            _kill(first)
            if second is not None:
                _kill(second)
        text = (tmp_path / "second.log").read_text()
        assert "Traceback" not in text, text[-3000:]
        m = RESUMED.search(text)
        assert m is not None, text[-3000:]
        assert m.group(1) == "4", text[-3000:]
        # Resumed within 5 s of vehicle time of the restarted service's first message.
        first_tx = next(r for r in relay.to_sitl() if r.t_s > restarted_at)
        t0_ms = next(
            r.msg.time_boot_ms
            for r in relay.to_service("LOCAL_POSITION_NED")
            if r.t_s >= first_tx.t_s
        )
        resumed_s = float(m.group(2))
        print(f"resumed {resumed_s - t0_ms / 1000.0:.2f} s (vehicle time) after its first message")
        assert 0.0 <= resumed_s - t0_ms / 1000.0 < 5.0
        # Nothing of the first four segments flown again: none of their waypoints reached, no
        # position back on them (they lie at x > 3.3 or y > 1.2; the rest of the path does not).
        reached = [int(k) for k in re.findall(r"reached waypoint (\d+)", text)]
        assert all(k > 5 for k in reached), reached
        after = [r.msg for r in relay.to_service("LOCAL_POSITION_NED") if r.t_s > restarted_at]
        assert max(p.x for p in after) < 3.3 and max(p.y for p in after) < 1.2
        end = after[-1]
        assert math.hypot(end.x - 0.0, end.y - 0.6) < 0.3, (end.x, end.y)
        # Complete: the progress is gone.
        assert not (state / "progress.json").exists()


@pytest.mark.timeout(300)
def test_sigkill_mid_walk_resumes_the_walk_and_completes_the_cycle(tmp_path: Path) -> None:
    from fplir_companion.sim.sitl_process import start_sitl as start_line_sitl

    state = tmp_path / "state"
    mission = load_mission(SHORT)
    # 2x: the restart takes a second or so of wall time, in which the wheels carry the robot
    # on, and a stall of the loaded machine counts twice in vehicle time, not five times.
    sitl = start_line_sitl(
        speedup=2.0,
        start_ned_m=mission.start_ned_m,
        conductors=SHORT.parent / mission.conductors_file,
        serve_tcp=True,
    )
    first: subprocess.Popen[bytes] | None = None
    second: subprocess.Popen[bytes] | None = None
    pilot: Pilot | None = None
    try:
        pilot = Pilot(sitl.tcp_url)
        cfg = tmp_path / "companion.toml"
        cfg.write_text(
            f'[mavlink]\nconnection = "{sitl.service_url}"\n'
            "[mission]\nauto_start = true\n"
            "[zenoh]\nenabled = false\n",
            encoding="utf-8",
        )
        cmd = [
            *(sys.executable, "-m", "fplir_companion", "run"),
            *("--config", str(cfg), "--mission", str(SHORT)),
        ]
        first = _start(cmd, tmp_path / "first.log", state)
        wait_until_blocking(
            lambda: (_progress(state) or {}).get("phase") == "WALK", 150.0, "the walk saved"
        )
        # Walking: the robot moves along the line, disarmed.
        pilot.wait("LOCAL_POSITION_NED", lambda m: math.hypot(m.vx, m.vy) > 0.2, 20.0)
        first.send_signal(signal.SIGKILL)
        first.wait(10.0)
        saved = _progress(state)
        assert saved is not None and saved["phase"] == "WALK", saved
        assert len(saved["done"]) == 2 and saved["step"] == 2, saved
        second = _start(cmd, tmp_path / "second.log", state)
        rc = second.wait(150.0)
    finally:
        for p in (first, second):
            if p is not None:
                _kill(p)
        if pilot is not None:
            pilot.close()
        sitl.stop()
    one, two = (tmp_path / "first.log").read_text(), (tmp_path / "second.log").read_text()
    assert rc == 0, two[-4000:]
    assert "Traceback" not in one + two
    assert "resumed: at step 3" in two, two[-4000:]
    assert "work cycle complete: every goal met" in two, two[-4000:]
    # One landing, one walk to its end, one lift-off, over both runs; nothing of the first
    # steps flown again after the restart.
    both = one + two
    assert both.count("touchdown: ") == 1 and "touchdown: " in one
    assert both.count("lift_off: clear of") == 1 and "lift_off: clear of" in two
    assert two.count("walk: stopped at") == 1 and "walk: stopped at" not in one
    assert "auto_start" not in two and "join_started" not in two and "LAND: " not in two
    # Complete: the progress is gone.
    assert not (state / "progress.json").exists()
