"""The service's safety behaviour against the real SITL over loopback.

Each test starts ``fplir-sitl`` on free 127.0.0.1 ports and the service either in-process
(``run_service``, zenoh off) or as a real ``fplir-companion run`` process (SIGTERM). A
``UdpRelay`` between the two records every MAVLink message with the wall time of its delivery,
so the assertions are about what really crossed the wire and when:

- a pilot (a pymavlink GCS over the SITL's TCP port) hands over and takes back control;
- SITL -> service traffic cut for 2 s;
- SIGTERM mid-path, and a stop during a link loss (no ACK for the hand-over);
- garbage, NaN and foreign positions on the service's port;
- a fake PX4 autopilot: the setpoint stream before the OFFBOARD request.

Every wait polls a condition against a deadline; processes are stopped in ``finally``.
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import math
import random
import signal
import socket
import struct
import subprocess
import sys
import threading
import time
from collections.abc import AsyncIterator, Callable, Iterator, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import pytest

from fplir_companion.files.config import CompanionConfig, parse_config
from fplir_companion.files.pathfile import load_path
from fplir_companion.guidance.path import WaypointPath
from fplir_companion.mavlink import constants as c
from fplir_companion.mavlink._dialect import mavlink2, mavutil
from fplir_companion.service.contracts import ServiceOptions, ServiceReport
from fplir_companion.service.path_service import run_service
from fplir_companion.service.planning import service_params
from tests.integration import sitl_helpers
from tests.integration.relay import LOOPBACK, Record, UdpRelay
from tests.integration.sitl_helpers import SitlHandle, free_udp_port, start_sitl
from tests.integration.waits import wait_until

pytestmark = pytest.mark.integration

GUIDED = c.COPTER_MODE_GUIDED
LOITER = c.COPTER_MODE_LOITER
HEIGHT_M = 2.0
SPEED_M_S = 0.5
#: Three 3 m level segments with two right-angle corners.
Z_PATH: tuple[tuple[float, float, float], ...] = (
    (0.0, 0.0, -HEIGHT_M),
    (3.0, 0.0, -HEIGHT_M),
    (3.0, 3.0, -HEIGHT_M),
    (6.0, 3.0, -HEIGHT_M),
)
#: A long first leg (room for a link loss without leaving the segment), then one corner.
L_PATH: tuple[tuple[float, float, float], ...] = (
    (0.0, 0.0, -HEIGHT_M),
    (5.0, 0.0, -HEIGHT_M),
    (5.0, 2.0, -HEIGHT_M),
)
SETPOINT = "SET_POSITION_TARGET_LOCAL_NED"


# --- helpers ---------------------------------------------------------------------------------


def write_path(tmp_path: Path, waypoints: Sequence[Sequence[float]]) -> Path:
    return sitl_helpers.write_path(tmp_path, waypoints, SPEED_M_S, "safety-test")


def service_config(port: int, *, auto_start: bool) -> CompanionConfig:
    return parse_config(
        {
            "mavlink": {"connection": f"udpin:{LOOPBACK}:{port}"},
            "mission": {"auto_start": auto_start, "takeoff_altitude_m": HEIGHT_M},
            "zenoh": {"enabled": False},
        },
        source="test",
    )


@contextlib.asynccontextmanager
async def service_task(
    cfg: CompanionConfig,
    path: WaypointPath,
    options: ServiceOptions | None = None,
    expected: tuple[type[BaseException], ...] = (),
) -> AsyncIterator[tuple[asyncio.Task[ServiceReport], asyncio.Event]]:
    """``run_service`` as a task; stopped (bounded) and awaited on exit (an ``expected``
    error it ended with is the test's to read from the task, not raised again here)."""
    stop = asyncio.Event()
    params = service_params(cfg, None, path.speed_m_s)
    task = asyncio.create_task(run_service(cfg, path, params, stop=stop, options=options))
    try:
        yield task, stop
    finally:
        stop.set()
        try:
            await asyncio.wait_for(asyncio.shield(task), timeout=10.0)
        except TimeoutError:
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task
            raise
        except expected:
            pass


def is_zero(r: Record) -> bool:
    return (r.msg.vx, r.msg.vy, r.msg.vz) == (0.0, 0.0, 0.0)


def last_position(relay: UdpRelay) -> Any:
    recs = relay.to_service("LOCAL_POSITION_NED")
    return recs[-1].msg if recs else None


class Pilot:
    """A ground station (sysid 255) on the SITL's TCP port: blocking pymavlink calls."""

    def __init__(self, url: str) -> None:
        self.conn: Any = mavutil.mavlink_connection(
            url, source_system=255, source_component=190, retries=0, autoreconnect=False
        )
        if self.conn.wait_heartbeat(timeout=10) is None:
            self.conn.close()
            raise RuntimeError(f"no SITL heartbeat on {url}")

    def close(self) -> None:
        self.conn.close()

    def command(self, command: int, *params: float) -> None:
        """COMMAND_LONG to the autopilot; fails unless ACCEPTED within the bound."""
        p = [*params, *([0.0] * (7 - len(params)))]
        for _ in range(3):
            self.conn.mav.command_long_send(1, 1, command, 0, *p)
            deadline = time.monotonic() + 1.5
            while time.monotonic() < deadline:
                ack = self.conn.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.2)
                if ack is None or ack.command != command or ack.target_system != 255:
                    continue
                if ack.result != c.MAV_RESULT_ACCEPTED:
                    raise RuntimeError(f"command {command} refused: result {ack.result}")
                return
        raise RuntimeError(f"no COMMAND_ACK for command {command}")

    def set_mode(self, custom_mode: int) -> None:
        self.command(
            c.MAV_CMD_DO_SET_MODE, float(c.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(custom_mode)
        )

    def arm(self) -> None:
        self.command(c.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)

    def takeoff(self, height_m: float) -> None:
        self.command(c.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, height_m)

    def heartbeat_modes(self, duration_s: float) -> list[int]:
        """custom_mode of every autopilot HEARTBEAT for ``duration_s`` of wall time."""
        modes = []
        deadline = time.monotonic() + duration_s
        while time.monotonic() < deadline:
            m = self.conn.recv_match(type="HEARTBEAT", blocking=True, timeout=0.1)
            if m is not None and m.get_srcSystem() == 1 and m.get_srcComponent() == 1:
                modes.append(int(m.custom_mode))
        return modes

    def wait(self, msg_type: str, pred: Callable[[Any], bool], timeout_s: float) -> Any:
        """The first ``msg_type`` from the autopilot that satisfies ``pred``, within the bound."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            m = self.conn.recv_match(type=msg_type, blocking=True, timeout=0.1)
            if m is not None and m.get_srcSystem() == 1 and pred(m):
                return m
        raise TimeoutError(f"no {msg_type} as expected within {timeout_s:g} s")


@contextlib.contextmanager
def sitl_via_relay(tmp_path: Path, speedup: float) -> Iterator[tuple[UdpRelay, SitlHandle, int]]:
    """A relay in front of a free service port, and a SITL sending to the relay."""
    svc_port = free_udp_port()
    with UdpRelay(svc_port) as relay:
        sitl = start_sitl(tmp_path, speedup=speedup, udp_ports=[relay.in_port])
        try:
            yield relay, sitl, svc_port
        finally:
            sitl.stop()


# --- a. pilot hand-over ----------------------------------------------------------------------


async def test_pilot_hands_over_and_takes_back_with_loiter(tmp_path: Path) -> None:
    path = load_path(write_path(tmp_path, Z_PATH))
    with sitl_via_relay(tmp_path, speedup=5) as (relay, sitl, port):
        cfg = service_config(port, auto_start=False)
        async with service_task(cfg, path) as (task, _stop):
            pilot = await asyncio.to_thread(Pilot, sitl.tcp_url)
            try:
                await wait_until(
                    lambda: relay.to_sitl("HEARTBEAT"), 10.0, "the service's heartbeat", task
                )
                await asyncio.to_thread(pilot.set_mode, GUIDED)
                await asyncio.to_thread(pilot.arm)
                await asyncio.to_thread(pilot.takeoff, HEIGHT_M)
                first = await wait_until(relay.setpoints, 20.0, "the service to take over", task)
                in_air = [
                    r
                    for r in relay.to_service("EXTENDED_SYS_STATE")
                    if r.msg.landed_state == c.MAV_LANDED_STATE_IN_AIR
                ]
                # It waited for the take-off: nothing before IN_AIR reached it, and the climb
                # was not aborted (the vehicle is at the path's height).
                assert in_air and first[0].t_s > in_air[0].t_s
                pos = last_position(relay)
                assert -pos.z == pytest.approx(HEIGHT_M, abs=0.15)
                # The service never commands a mode while it is handed control by the pilot.
                assert not [
                    r
                    for r in relay.to_sitl("COMMAND_LONG")
                    if r.msg.command == c.MAV_CMD_DO_SET_MODE
                ]

                def on_segment_2() -> bool:
                    p = last_position(relay)
                    return p is not None and p.x > 2.8 and p.y > 1.0

                await wait_until(on_segment_2, 30.0, "the vehicle on segment 2", task)
                assert not any(is_zero(r) for r in relay.setpoints()[-10:])  # still flying
                await asyncio.to_thread(pilot.set_mode, LOITER)

                def loiter_seen() -> list[Record]:
                    return [
                        r
                        for r in relay.to_service("HEARTBEAT")
                        if r.msg.get_srcComponent() == 1 and r.msg.custom_mode == LOITER
                    ]

                t_loiter = (await wait_until(loiter_seen, 5.0, "a LOITER heartbeat", task))[0].t_s
                modes = await asyncio.to_thread(pilot.heartbeat_modes, 3.0)
            finally:
                pilot.close()
            assert not task.done()  # still serving, just not flying
        report = task.result()

    # At 5 x, 3 s of wall time are 15 heartbeats: all LOITER, nobody switched back.
    assert len(modes) >= 10
    assert set(modes) == {LOITER}
    late = [r for r in relay.setpoints() if r.t_s > t_loiter + 0.3]
    assert late == [], f"{len(late)} setpoints after the LOITER heartbeat reached the service"
    assert not [r for r in relay.to_sitl("COMMAND_LONG") if r.msg.command == c.MAV_CMD_DO_SET_MODE]
    events = [e["event"] for e in report.events]
    assert "handover_lost" in events
    assert not report.completed
    # (A loaded machine may starve the stream for 0.5 s, a stale_telemetry brake; no more.)
    assert "following_error" not in report.failsafes


# --- b. traffic cut --------------------------------------------------------------------------


async def test_traffic_cut_brakes_after_the_timeout_and_resumes(tmp_path: Path) -> None:
    path = load_path(write_path(tmp_path, L_PATH))
    with sitl_via_relay(tmp_path, speedup=5) as (relay, _sitl, port):
        cfg = service_config(port, auto_start=True)
        # A heartbeat timeout inside the 2 s cut, so its loss and return are seen too.
        cfg = replace(cfg, mavlink=replace(cfg.mavlink, heartbeat_timeout_s=1.0))
        timeout_s = cfg.safety.telemetry_timeout_s
        opts = ServiceOptions(exit_when_done=True, mission_timeout_s=60.0)
        async with service_task(cfg, path, opts) as (task, _stop):

            def mid_leg() -> bool:
                p = last_position(relay)
                sps = relay.setpoints()
                return p is not None and p.x > 1.2 and bool(sps) and not is_zero(sps[-1])

            await wait_until(mid_leg, 30.0, "the vehicle along the first leg", task)
            t_cut = time.monotonic()
            relay.cut_to_service.set()
            try:
                await wait_until(
                    lambda: [r for r in relay.setpoints() if r.t_s > t_cut and is_zero(r)],
                    2.0,
                    "zero-velocity setpoints",
                    task,
                )
                # The cut itself lasts 2 s of wall time: the stimulus, not an assertion.
                await asyncio.sleep(max(0.0, t_cut + 2.0 - time.monotonic()))
            finally:
                relay.cut_to_service.clear()
            t_back = time.monotonic()
            report = await asyncio.wait_for(asyncio.shield(task), timeout=60.0)

    sps = relay.setpoints()
    assert relay.dropped_to_service > 50
    during = [r for r in sps if t_cut < r.t_s <= t_back]
    zeros = [r for r in during if is_zero(r)]
    assert zeros, "no brake during the cut"
    # Not before the timeout (counted from the last position the service was given), and
    # promptly after it.
    t_last_pos = max(r.t_s for r in relay.to_service("LOCAL_POSITION_NED") if r.t_s <= t_cut)
    assert zeros[0].t_s - t_last_pos >= timeout_s - 0.005
    assert zeros[0].t_s - t_last_pos <= timeout_s + 0.3
    # Once braking, only brakes until the traffic returns, at the setpoint rate (>= 10 Hz).
    assert all(is_zero(r) for r in during if r.t_s >= zeros[0].t_s)
    brake_window_s = t_back - zeros[0].t_s
    assert len(zeros) >= 10 * brake_window_s * 0.8
    gaps = [b.t_s - a.t_s for a, b in itertools.pairwise(zeros)]
    assert max(gaps) < 0.2
    for r in zeros:
        assert all(math.isfinite(x) for x in (r.msg.yaw, r.msg.afx, r.msg.afy, r.msg.afz))
    # Guidance resumes after the traffic returns.
    resumed = [r for r in sps if r.t_s > t_back and not is_zero(r)]
    assert resumed and resumed[0].t_s - t_back < 0.5
    assert report.completed
    assert "stale_telemetry" in report.failsafes
    events = [e["event"] for e in report.events]
    assert "telemetry_stale" in events and "telemetry_fresh" in events
    assert events.count("heartbeat_lost") == 1 and events.count("heartbeat_back") == 1
    assert events.index("heartbeat_lost") < events.index("heartbeat_back")


# --- c. SIGTERM ------------------------------------------------------------------------------


@contextlib.contextmanager
def service_process(
    tmp_path: Path, path_file: Path, speedup: float
) -> Iterator[tuple[subprocess.Popen[bytes], Pilot, Path]]:
    """``fplir-companion run`` as a real process (auto_start) against a SITL, and a watcher.

    The watcher connects before the service starts, so no part of its flight can be missed;
    everything is stopped on exit (the service killed if it is still running).
    """
    port = free_udp_port()
    cfg_file = tmp_path / "companion.toml"
    cfg_file.write_text(
        f'[mavlink]\nconnection = "udpin:{LOOPBACK}:{port}"\n'
        f"[mission]\nauto_start = true\ntakeoff_altitude_m = {HEIGHT_M}\n"
        f'path = "{path_file.name}"\n[zenoh]\nenabled = false\n',
        encoding="utf-8",
    )
    sitl = start_sitl(tmp_path, speedup=speedup, udp_ports=[port])
    log_path = tmp_path / "service.log"
    proc: subprocess.Popen[bytes] | None = None
    pilot: Pilot | None = None
    try:
        pilot = Pilot(sitl.tcp_url)
        with open(log_path, "wb") as log:
            proc = subprocess.Popen(
                [sys.executable, "-m", "fplir_companion", "run", "--config", str(cfg_file)],
                stdout=log,
                stderr=subprocess.STDOUT,
            )
        yield proc, pilot, log_path
    finally:
        if proc is not None and proc.poll() is None:
            proc.kill()
            proc.wait(10.0)
        if pilot is not None:
            pilot.close()
        sitl.stop()


def test_sigterm_mid_path_brakes_loiters_and_exits_0(tmp_path: Path) -> None:
    path_file = write_path(tmp_path, L_PATH)
    with service_process(tmp_path, path_file, speedup=5) as (proc, pilot, log_path):
        pilot.wait("HEARTBEAT", lambda m: m.custom_mode == GUIDED, 20.0)
        moving = pilot.wait(
            "LOCAL_POSITION_NED", lambda m: m.x > 1.2 and math.hypot(m.vx, m.vy) > 0.2, 30.0
        )
        assert moving.x < 4.0  # mid-path, flying
        assert proc.poll() is None, log_path.read_text()
        proc.send_signal(signal.SIGTERM)
        rc = proc.wait(timeout=10.0)
        assert rc == 0, log_path.read_text()[-2000:]
        # The service handed over: LOITER, and the vehicle comes to a stop where it is.
        pilot.wait("HEARTBEAT", lambda m: m.custom_mode == LOITER, 5.0)
        stopped = pilot.wait(
            "LOCAL_POSITION_NED", lambda m: math.sqrt(m.vx**2 + m.vy**2 + m.vz**2) < 0.05, 15.0
        )
        assert stopped.x < 5.5 and abs(stopped.y) < 0.5 and -stopped.z > 1.5
        assert pilot.heartbeat_modes(1.0).count(LOITER) >= 3
        text = log_path.read_text()
        assert "Traceback" not in text
        assert "LOITER" in text


async def test_stop_during_a_link_loss_still_brakes_hands_over_and_returns(
    tmp_path: Path,
) -> None:
    """SIGTERM while no ACK can come back: brake, ask for LOITER anyway, end cleanly."""
    path = load_path(write_path(tmp_path, L_PATH))
    with sitl_via_relay(tmp_path, speedup=5) as (relay, sitl, port):
        cfg = service_config(port, auto_start=True)
        async with service_task(cfg, path) as (task, stop):

            def mid_leg() -> bool:
                p = last_position(relay)
                return p is not None and p.x > 1.2

            await wait_until(mid_leg, 30.0, "the vehicle along the first leg", task)
            relay.cut_to_service.set()
            t_cut = time.monotonic()
            await wait_until(
                lambda: [r for r in relay.setpoints() if r.t_s > t_cut and is_zero(r)],
                2.0,
                "zero-velocity setpoints",
                task,
            )
            t_stop = time.monotonic()
            stop.set()
            # Bounded: the hand-over is not acknowledged, and must not hang or crash the exit.
            report = await asyncio.wait_for(asyncio.shield(task), timeout=8.0)
            t_end = time.monotonic()
        pilot = await asyncio.to_thread(Pilot, sitl.tcp_url)
        try:
            loiter = await asyncio.to_thread(
                pilot.wait, "HEARTBEAT", lambda m: m.custom_mode == LOITER, 5.0
            )
        finally:
            pilot.close()
    assert loiter.custom_mode == LOITER
    assert t_end - t_stop < 5.0
    asks = [
        r
        for r in relay.to_sitl("COMMAND_LONG")
        if r.t_s >= t_stop and r.msg.command == c.MAV_CMD_DO_SET_MODE
    ]
    assert asks and all(int(r.msg.param2) == LOITER for r in asks)
    after = [r for r in relay.setpoints() if r.t_s >= t_stop]
    assert after and all(is_zero(r) for r in after)
    assert "stale_telemetry" in report.failsafes


# --- d. garbage ------------------------------------------------------------------------------


def _frame(msg: Any, sysid: int, compid: int, seq: int) -> bytes:
    mav = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    mav.seq = seq & 0xFF
    return bytes(msg.pack(mav))


def _bad_crc_frame(rng: random.Random) -> bytes:
    """A MAVLink 2 frame with a plausible header and a wrong checksum."""
    msgid = rng.choice((0, 30, 32, 33, 77, 245, 253, rng.randrange(1 << 24)))
    payload = rng.randbytes(rng.randrange(1, 60))
    header = struct.pack(
        "<BBBBBBBHB",
        0xFD,
        len(payload),
        0,
        0,
        rng.randrange(256),
        rng.choice((1, 2, rng.randrange(256))),
        rng.choice((1, rng.randrange(256))),
        msgid & 0xFFFF,
        msgid >> 16,
    )
    crc = mavutil.x25crc(header[1:] + payload)
    entry = mavlink2.mavlink_map.get(msgid)
    if entry is not None:
        crc.accumulate(struct.pack("B", entry.crc_extra))
    return header + payload + struct.pack("<H", crc.crc ^ 0x5A5A)


class GarbageSender:
    """A third socket flooding the service's port while the service flies (one thread)."""

    def __init__(self, port: int, rate_hz: float = 400.0) -> None:
        self.addr = (LOOPBACK, port)
        self.period_s = 1.0 / rate_hz
        self.sent: dict[str, int] = {}
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((LOOPBACK, 0))
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._main, name="garbage", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self.sock.close()

    def _datagrams(self, rng: random.Random, seq: int) -> list[tuple[str, bytes]]:
        nan = math.nan
        t_ms = seq * 10
        far = mavlink2.MAVLink_local_position_ned_message(t_ms, 50.0, 50.0, -2.0, 1.0, 1.0, 0.0)
        nan_pos = mavlink2.MAVLink_local_position_ned_message(t_ms, nan, nan, nan, nan, 0.0, 0.0)
        half_nan = mavlink2.MAVLink_local_position_ned_message(t_ms, 1.0, nan, -2.0, 0.0, 0, 0)
        loiter_disarmed = mavlink2.MAVLink_heartbeat_message(
            c.MAV_TYPE_HEXAROTOR, c.MAV_AUTOPILOT_ARDUPILOTMEGA, 1, LOITER, 3, 3
        )
        on_ground = mavlink2.MAVLink_extended_sys_state_message(0, c.MAV_LANDED_STATE_ON_GROUND)
        return [
            ("bytes", rng.randbytes(rng.randrange(1, 280))),
            ("bad_crc", b"".join(_bad_crc_frame(rng) for _ in range(rng.randrange(1, 4)))),
            ("nan_position", _frame(nan_pos, 1, 1, seq) + _frame(half_nan, 1, 1, seq + 1)),
            ("foreign_sysid", _frame(far, 2, 1, seq) + _frame(loiter_disarmed, 2, 1, seq + 1)),
            ("foreign_compid", _frame(far, 1, 2, seq) + _frame(loiter_disarmed, 1, 2, seq + 1)),
            ("foreign_state", _frame(on_ground, 2, 1, seq) + _frame(on_ground, 1, 2, seq)),
        ]

    def _main(self) -> None:
        rng = random.Random(4)
        seq = 0
        next_t = time.monotonic()
        while not self._stop.is_set():
            for kind, data in self._datagrams(rng, seq):
                with contextlib.suppress(ConnectionRefusedError):
                    self.sock.sendto(data, self.addr)
                self.sent[kind] = self.sent.get(kind, 0) + 1
            seq += 2
            next_t += self.period_s * 6
            self._stop.wait(max(0.0, next_t - time.monotonic()))


async def test_garbage_on_the_service_port_changes_nothing(tmp_path: Path) -> None:
    path = load_path(write_path(tmp_path, Z_PATH))
    with sitl_via_relay(tmp_path, speedup=5) as (relay, _sitl, port):
        cfg = service_config(port, auto_start=True)
        opts = ServiceOptions(exit_when_done=True, mission_timeout_s=60.0)
        garbage = GarbageSender(port)
        try:
            async with service_task(cfg, path, opts) as (task, _stop):
                await wait_until(
                    lambda: [r for r in relay.setpoints() if not is_zero(r)],
                    30.0,
                    "the service flying",
                    task,
                )
                garbage.start()
                report = await asyncio.wait_for(asyncio.shield(task), timeout=60.0)
        finally:
            garbage.close()

    assert min(garbage.sent.values()) > 100, garbage.sent
    assert report.completed, report.failsafes
    lps = relay.to_service("LOCAL_POSITION_NED")
    worst_gap_s = max(b.t_s - a.t_s for a, b in itertools.pairwise(lps))
    # A stale brake is only acceptable where the relay itself saw the stream stall that long
    # (a loaded machine), never because of the garbage.
    assert set(report.failsafes) <= {"stale_telemetry"}
    if report.failsafes:
        assert worst_gap_s > cfg.safety.telemetry_timeout_s * 0.8, (worst_gap_s, garbage.sent)
    assert "handover_lost" not in [e["event"] for e in report.events]
    sps = relay.setpoints()
    assert len(sps) > 200
    for r in sps:
        m = r.msg
        vals = (m.vx, m.vy, m.vz, m.afx, m.afy, m.afz, m.yaw)
        assert all(math.isfinite(v) for v in vals), vals
        assert math.sqrt(m.vx**2 + m.vy**2 + m.vz**2) <= cfg.safety.max_speed_m_s + 1e-6
    corners = report.summary["corners"]
    assert len(corners) == 2
    assert max(cn["max_error_m"] for cn in corners) < 0.1, corners
    # Guidance never saw the 50 m-away positions: every sample is near the path.
    assert max(s.error_m for s in report.samples) < 0.5


# --- e. PX4 flavour --------------------------------------------------------------------------


class FakePx4:
    """A PX4 autopilot that hovers at the path start heading ``YAW_RAD``: heartbeat, IN_AIR,
    position and attitude at 20 Hz, and an ACCEPTED for every command. It switches to OFFBOARD
    when asked."""

    YAW_RAD = 1.0

    def __init__(self, service_port: int, pos_ned_m: tuple[float, float, float]) -> None:
        self.addr = (LOOPBACK, service_port)
        self.pos = pos_ned_m
        self.custom_mode = c.PX4_MAIN_MODE_POSCTL << 16
        self.set_mode_requests: list[tuple[float, Any]] = []
        self.setpoints: list[tuple[float, Any]] = []
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((LOOPBACK, 0))
        self.sock.settimeout(0.01)
        self._mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._threads = [
            threading.Thread(target=self._tx_main, name="px4-tx", daemon=True),
            threading.Thread(target=self._rx_main, name="px4-rx", daemon=True),
        ]
        self._t0 = time.monotonic()

    def start(self) -> None:
        for t in self._threads:
            t.start()

    def close(self) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(timeout=2.0)
        self.sock.close()

    def _send(self, msg: Any) -> None:
        with self._lock:
            data = msg.pack(self._mav)
        with contextlib.suppress(ConnectionRefusedError):
            self.sock.sendto(data, self.addr)

    def _tx_main(self) -> None:
        k = 0
        next_t = time.monotonic()
        while not self._stop.is_set():
            t_ms = int((time.monotonic() - self._t0) * 1000.0)
            n, e, d = self.pos
            self._send(mavlink2.MAVLink_local_position_ned_message(t_ms, n, e, d, 0.0, 0.0, 0.0))
            self._send(
                mavlink2.MAVLink_attitude_message(t_ms, 0.0, 0.0, self.YAW_RAD, 0.0, 0.0, 0.0)
            )
            if k % 10 == 0:
                base = c.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | c.MAV_MODE_FLAG_SAFETY_ARMED
                self._send(
                    mavlink2.MAVLink_heartbeat_message(
                        c.MAV_TYPE_HEXAROTOR, c.MAV_AUTOPILOT_PX4, base, self.custom_mode, 4, 3
                    )
                )
                self._send(
                    mavlink2.MAVLink_extended_sys_state_message(0, c.MAV_LANDED_STATE_IN_AIR)
                )
            k += 1
            next_t += 0.05
            self._stop.wait(max(0.0, next_t - time.monotonic()))

    def _rx_main(self) -> None:
        parser = mavlink2.MAVLink(None)
        parser.robust_parsing = True
        while not self._stop.is_set():
            try:
                data = self.sock.recv(65536)
            except (TimeoutError, ConnectionRefusedError):
                continue
            t = time.monotonic()
            for m in parser.parse_buffer(data) or []:
                if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED":
                    self.setpoints.append((t, m))
                elif m.get_type() == "COMMAND_LONG":
                    if m.command == c.MAV_CMD_DO_SET_MODE:
                        self.set_mode_requests.append((t, m))
                        if int(m.param2) == c.PX4_MAIN_MODE_OFFBOARD:
                            self.custom_mode = c.PX4_MAIN_MODE_OFFBOARD << 16
                    self._send(
                        mavlink2.MAVLink_command_ack_message(
                            m.command,
                            c.MAV_RESULT_ACCEPTED,
                            0,
                            0,
                            m.get_srcSystem(),
                            m.get_srcComponent(),
                        )
                    )


async def test_px4_streams_setpoints_before_asking_for_offboard(tmp_path: Path) -> None:
    path = load_path(write_path(tmp_path, Z_PATH))
    port = free_udp_port()
    cfg = service_config(port, auto_start=True)
    fake = FakePx4(port, Z_PATH[0])
    fake.start()
    try:
        async with service_task(cfg, path) as (task, _stop):
            await wait_until(lambda: fake.set_mode_requests, 15.0, "DO_SET_MODE", task)
            t_mode = fake.set_mode_requests[0][0]
            # After OFFBOARD the service flies: setpoints that move it along the path.
            await wait_until(
                lambda: [m for t, m in fake.setpoints if t > t_mode and m.vx > 0.05],
                5.0,
                "guidance setpoints in OFFBOARD",
                task,
            )
    finally:
        fake.close()

    req = fake.set_mode_requests[0][1]
    assert req.param1 == float(c.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)
    assert req.param2 == float(c.PX4_MAIN_MODE_OFFBOARD)
    assert req.param3 == 0.0
    # One OFFBOARD request; the only other one is the hand-over to AUTO_LOITER on stop.
    asked = [(int(m.param2), int(m.param3)) for _, m in fake.set_mode_requests]
    assert asked == [
        (c.PX4_MAIN_MODE_OFFBOARD, 0),
        (c.PX4_MAIN_MODE_AUTO, c.PX4_AUTO_SUB_MODE_LOITER),
    ]
    before = [t for t, _ in fake.setpoints if t < t_mode]
    assert before, "no setpoint before the OFFBOARD request"
    assert t_mode - before[0] >= 1.0
    # A stream, not one message: >= 10 Hz from the first setpoint up to the request.
    gaps = [b - a for a, b in itertools.pairwise(before)]
    assert max(gaps) < 0.15
    assert (t_mode - before[-1]) < 0.15
    # Guidance has no heading yet: the pre-stream keeps the vehicle's own (ATTITUDE), not north.
    pre = [m for t, m in fake.setpoints if t < t_mode]
    assert all(m.yaw == pytest.approx(FakePx4.YAW_RAD) for m in pre), [m.yaw for m in pre[:5]]
    for _, m in fake.setpoints:
        assert m.coordinate_frame == c.MAV_FRAME_LOCAL_NED
        assert all(math.isfinite(v) for v in (m.vx, m.vy, m.vz, m.yaw))


def test_sigterm_during_its_own_take_off_hands_over_to_loiter(tmp_path: Path) -> None:
    path_file = write_path(tmp_path, [(0.0, 0.0, -4.0), (3.0, 0.0, -4.0)])
    with service_process(tmp_path, path_file, speedup=2) as (proc, pilot, log_path):
        # Climbing to the path's 4 m in its own take-off: not yet following the path.
        climbing = pilot.wait("LOCAL_POSITION_NED", lambda m: -m.z > 1.0 and m.vz < -0.2, 30.0)
        assert -climbing.z < 3.5
        proc.send_signal(signal.SIGTERM)
        rc = proc.wait(timeout=10.0)
        assert rc == 0, log_path.read_text()[-2000:]
        pilot.wait("HEARTBEAT", lambda m: m.custom_mode == LOITER, 5.0)
        modes = pilot.heartbeat_modes(1.5)  # 2 heartbeats a wall second at speed-up 2
        assert len(modes) >= 2 and set(modes) == {LOITER}
        assert "Traceback" not in log_path.read_text()
