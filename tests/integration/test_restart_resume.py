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
- **A work cycle killed mid-walk** (``run --mission``) at the full 0.5 m/s, walking within
  1 cm/s of it while the service refreshes its wheel command (the SITL plays ArduCopter: an
  RC override of channel 9, 1900 µs, seen by a relay in front of the service): the SITL drops
  the override ``RC_OVERRIDE_TIME`` (``mission.wheels.WALK_DEADMAN_S``, 0.3 s) after the last
  one and its deadman brakes the wheels (the SITL's own STATUSTEXT says so), and from the
  SITL's own positions the robot has walked at most 0.25 m after the kill and is at rest
  within the deadman and the brake's 0.25 s of the last command. Started again, the service
  resumes the walk from the robot's measured position on the line, lifts off and completes:
  exit 0, one landing, one lift-off, one walk to its end, every goal met.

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
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

from fplir_companion.files.missionfile import load_mission
from fplir_companion.files.pathfile import load_path
from fplir_companion.guidance.path import closest_point
from fplir_companion.mavlink import constants as c
from fplir_companion.mavlink._dialect import mavlink2
from fplir_companion.mission.wheels import WALK_DEADMAN_S, walk_pwm_us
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
#: The walk's commanded speed in the short cycle (m/s), the maximum walking speed.
WALK_SPEED_M_S = 0.5
#: Vehicle time from the deadman's brake to the robot at rest, along-line speed under 1 cm/s:
#: the wheels stop in 0.05 s, the hanging body's swing settles in 0.21 s (tests/unit/
#: test_sitl_wheels.py).
BRAKE_S = 0.25
#: The SITL's --speedup in the walk test.
WALK_SPEEDUP = 2.0
#: The positions' rate the service asks for in the walk test (Hz): 20 ms of vehicle time per
#: position, the resolution of the times measured from them.
POSITIONS_HZ = 50.0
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


class _Record:
    """What the SITL sends on the pilot's TCP stream, in order: its positions, and each
    STATUSTEXT as ``(vehicle time, text, position)``, the time and position the latest
    position's (one position period before it at most)."""

    def __init__(self, pilot: Pilot) -> None:
        self.pilot = pilot
        self.positions: list[Any] = []
        self.marks: list[tuple[float, str, Any]] = []

    def drain(self) -> None:
        """Skip what the SITL sent while nobody read (the flight so far): what is read next is
        current."""
        deadline = time.monotonic() + 10.0
        while self.pilot.conn.recv_match(blocking=False) is not None:
            assert time.monotonic() < deadline, "the SITL's stream not drained in 10 s"

    def until(self, done: Callable[[Any], bool], timeout_s: float) -> Any:
        """Record until a position for which ``done`` is true (returned), within the bound."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            m = self.pilot.conn.recv_match(
                type=["LOCAL_POSITION_NED", "STATUSTEXT"], blocking=True, timeout=0.1
            )
            if m is None or m.get_srcSystem() != 1:
                continue
            kind = m.get_type()
            if kind == "LOCAL_POSITION_NED":
                self.positions.append(m)
                if done(m):
                    return m
            elif self.positions:
                last = self.positions[-1]
                self.marks.append((last.time_boot_ms / 1000.0, str(m.text), last))
        raise AssertionError(f"not as expected within {timeout_s:g} s: {self.positions[-3:]}")

    def still_for(self, settle_s: float, timeout_s: float) -> Any:
        """Record until the robot has stood still (speed under 1 cm/s) for ``settle_s`` of
        vehicle time; the last position."""
        since: list[int] = []

        def settled(m: Any) -> bool:
            if math.hypot(m.vx, m.vy) >= 0.01:
                since.clear()
                return False
            since.append(m.time_boot_ms)
            return m.time_boot_ms - since[0] >= settle_s * 1000.0

        return self.until(settled, timeout_s)


def _speed(a: Any, b: Any) -> float:
    """The mean along-line speed (north: A1 runs north) from position ``a`` to ``b`` (m/s)."""
    return float(b.x - a.x) / ((b.time_boot_ms - a.time_boot_ms) / 1000.0)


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
    port = free_udp_port()
    with UdpRelay(port) as relay:  # the service's wheel commands, as they were sent
        # 2x: a stall of the loaded machine counts twice in vehicle time, not five or ten
        # times: the wheels' deadman (0.3 s of vehicle time) is 0.15 s of wall time here, and a
        # service the machine does not schedule for longer than that brakes the wheels while
        # it is alive.
        sitl = start_line_sitl(
            speedup=WALK_SPEEDUP,
            start_ned_m=mission.start_ned_m,
            conductors=SHORT.parent / mission.conductors_file,
            serve_tcp=True,
            udp_ports=[relay.in_port],
        )
        first: subprocess.Popen[bytes] | None = None
        second: subprocess.Popen[bytes] | None = None
        pilot: Pilot | None = None
        try:
            pilot = Pilot(sitl.tcp_url)
            cfg = tmp_path / "companion.toml"
            cfg.write_text(
                f'[mavlink]\nconnection = "udpin:{LOOPBACK}:{port}"\n'
                f"stream_rate_hz = {POSITIONS_HZ:g}\n"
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
            # Walking: the robot moves along the line, disarmed, at the commanded speed while
            # the service refreshes the wheel command (the refresh does not disturb it).
            rec = _Record(pilot)
            rec.drain()
            walking = rec.until(lambda m: m.vx > WALK_SPEED_M_S - 0.02, 20.0)
            at_kill = rec.until(lambda m: m.time_boot_ms - walking.time_boot_ms >= 1000, 10.0)
            first.send_signal(signal.SIGKILL)
            first.wait(10.0)
            killed_w = time.monotonic()  # every wheel command sent before this is the first's
            final = rec.still_for(0.5, 20.0)
            saved = _progress(state)
            assert saved is not None and saved["phase"] == "WALK", saved
            assert len(saved["done"]) == 2 and saved["step"] == 2, saved
            assert first.poll() is not None
            second = _start(cmd, tmp_path / "second.log", state)
            # The resumed walk, killed by nobody, at the commanded speed too.
            rec.drain()
            resumed = rec.until(lambda m: m.vx > WALK_SPEED_M_S - 0.02, 60.0)
            resumed_end = rec.until(lambda m: m.time_boot_ms - resumed.time_boot_ms >= 1000, 10.0)
            rc = second.wait(150.0)
        finally:
            for p in (first, second):
                if p is not None:
                    _kill(p)
            if pilot is not None:
                pilot.close()
            sitl.stop()
    one, two = (tmp_path / "first.log").read_text(), (tmp_path / "second.log").read_text()
    # --- the walk stopped by itself: the SITL's deadman, seen from its own messages ---
    speed_m_s = _speed(walking, at_kill)
    resumed_m_s = _speed(resumed, resumed_end)
    print(f"walking at {speed_m_s:.3f} m/s before the kill, {resumed_m_s:.3f} m/s resumed")
    assert speed_m_s == pytest.approx(WALK_SPEED_M_S, abs=0.01)
    assert resumed_m_s == pytest.approx(WALK_SPEED_M_S, abs=0.01)
    # The deadman's brake after the kill: the first after the last position before it. (One
    # more could come before it: a loaded machine that stalls the service for the deadman's
    # 0.2 s of wall time at 2x; the refresh walks again after it.)
    marks = rec.marks
    t_kill_s = at_kill.time_boot_ms / 1000.0
    deadman = [
        (t, i)
        for i, (t, what, _) in enumerate(marks)
        if what.startswith("walk deadman") and t >= t_kill_s
    ]
    assert deadman, marks
    t_brake_s, _ = deadman[0]
    # The last wheel command: the first service's last RC override, at the vehicle time of its
    # sending (the SITL's latest position the relay forwarded before it, plus the wall time
    # since, times the speed-up). The service sent it before it died, so where the robot was
    # then (the position before it, one period earlier at most) is no farther along than at
    # the kill.
    overrides = [r for r in relay.to_sitl("RC_CHANNELS_OVERRIDE") if r.sent_s < killed_w]
    assert overrides
    for r in overrides:  # channel 9 alone, the walk's full speed (0.5 m/s) or neutral
        chans = [getattr(r.msg, f"chan{i}_raw") for i in range(1, 19)]
        assert chans[:8] == [65535] * 8 and chans[9:] == [0] * 9, chans
        assert chans[8] in (walk_pwm_us(0.0), walk_pwm_us(1.0)), chans
    last = overrides[-1]
    assert last.msg.chan9_raw == 1900
    before = [r for r in relay.to_service("LOCAL_POSITION_NED") if r.sent_s <= last.sent_s][-1]
    t_last_s = before.msg.time_boot_ms / 1000.0 + (last.sent_s - before.sent_s) * WALK_SPEEDUP
    at_last = [p for p in rec.positions if p.time_boot_ms / 1000.0 <= t_last_s][-1]
    period_s = 1.0 / POSITIONS_HZ
    assert t_brake_s - t_last_s == pytest.approx(WALK_DEADMAN_S, abs=2.0 * period_s)
    rest = next(p for p in rec.positions if p.time_boot_ms / 1e3 > t_brake_s and abs(p.vx) < 0.01)
    rest_s = rest.time_boot_ms / 1000.0
    walked_m = math.hypot(final.x - at_last.x, final.y - at_last.y)
    print(
        f"after the last wheel command: walked {walked_m:.3f} m, braked {t_brake_s - t_last_s:.2f} s "
        f"and at rest {rest_s - t_last_s:.2f} s after it (kill seen "
        f"{t_kill_s - t_last_s:+.2f} s from it)"
    )
    assert walked_m <= 0.25
    assert rest_s - t_last_s <= WALK_DEADMAN_S + BRAKE_S + period_s
    assert abs(final.vx) < 0.01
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
