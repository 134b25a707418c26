"""Issue 5 "Must show": the service seen over zenoh, a dead endpoint, systemd notify, a fleet.

All on 127.0.0.1 with ports chosen free at run time; the vehicle is the real ``fplir-sitl``
(``sitl_process.start_sitl``). Every wait polls a condition against a deadline, and every
process and session is closed in ``finally``.

a. An outside zenoh client (client mode, multicast scouting off) connected to the service's
   ``listen`` endpoint receives state (≥ 10 Hz of vehicle time), guidance and events with the
   documented fields, sees the liveliness token and gets an answer from the status queryable.
b. With zenoh pointed at a dead endpoint the same flight completes with no failsafe and corner
   errors within 0.02 m of the flight with zenoh disabled.
c. ``fplir-companion run`` under a fake systemd (a unix datagram socket as NOTIFY_SOCKET):
   READY=1 once the link is up, WATCHDOG=1 while it runs, STATUS= with the phase, STOPPING=1 and
   exit 0 on SIGTERM.
d. Five SITLs and five services through a zenoh router on this 2-core machine: all complete,
   each keeps ≥ 10 Hz of setpoints in vehicle time, and ``watch --once --json`` on the router
   sees all five.
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import json
import os
import queue
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import pytest
import zenoh

from fplir_companion.files.config import CompanionConfig, ZenohConfig, parse_config
from fplir_companion.files.pathfile import load_path
from fplir_companion.guidance.path import WaypointPath
from fplir_companion.service.contracts import ServiceOptions, ServiceReport
from fplir_companion.service.path_service import run_service
from fplir_companion.service.planning import service_params
from fplir_companion.sim.fleet import MAX_STEP_GAP_S, MIN_SETPOINT_RATE_HZ, run_fleet
from fplir_companion.sim.sitl_process import free_tcp_port, free_udp_port, start_sitl
from fplir_companion.telemetry.publisher import NullTelemetry, Telemetry, ZenohTelemetry
from tests.integration import sitl_helpers
from tests.integration.waits import wait_until

pytestmark = pytest.mark.integration

HEIGHT_M = 1.0
SPEED_M_S = 0.5
#: Two 3 m level segments and one right-angle corner.
SHORT_PATH: tuple[tuple[float, float, float], ...] = (
    (0.0, 0.0, -HEIGHT_M),
    (3.0, 0.0, -HEIGHT_M),
    (3.0, 3.0, -HEIGHT_M),
)
#: The fleet's path: two 4 m segments, long enough for a ground station to look at it.
FLEET_PATH: tuple[tuple[float, float, float], ...] = (
    (0.0, 0.0, -HEIGHT_M),
    (4.0, 0.0, -HEIGHT_M),
    (4.0, 4.0, -HEIGHT_M),
)
SPEEDUP = 5.0
FLEET_SPEEDUP = 4.0
#: Five SITLs and five services share two cores with the ``watch`` the test starts meanwhile: at
#: 2x a 0.5 s gap of vehicle time is 250 ms of wall time without a step, which that load never
#: comes near (at 4x, 125 ms, the start of ``watch`` alone once made one).
FIVE_SPEEDUP = 2.0
#: Fields of each payload (telemetry.ground).
STATE_FIELDS = {"t_s", "vehicle_id", "pos_ned_m", "vel_ned_m_s", "attitude_rad", "mode", "armed"}
GUIDANCE_FIELDS = {
    "t_s",
    "vehicle_id",
    "segment",
    "proj_ned_m",
    "los_ned_m",
    "d_e_m",
    "h_e_m",
    "acceptance_radius_m",
    "vel_sp_ned_m_s",
}
EVENT_FIELDS = {"t_s", "vehicle_id", "event", "detail"}
STATUS_FIELDS = {"t_s", "vehicle_id", "phase", "segment", "d_e_m", "h_e_m", "link_age_s"}


# --- helpers ---------------------------------------------------------------------------------


def write_path(tmp_path: Path, waypoints: Sequence[Sequence[float]]) -> Path:
    return sitl_helpers.write_path(tmp_path, waypoints, SPEED_M_S, "zenoh-test")


def service_config(port: int, vehicle_id: str, zenoh_cfg: ZenohConfig) -> CompanionConfig:
    cfg = parse_config(
        {
            "vehicle_id": vehicle_id,
            "mavlink": {"connection": f"udpin:127.0.0.1:{port}"},
            "mission": {"auto_start": True, "takeoff_altitude_m": HEIGHT_M},
        },
        source="test",
    )
    return replace(cfg, zenoh=zenoh_cfg)


#: A zenoh client in its own process: one get, each reply's payload on a line.
QUERY_SCRIPT = """
import json, sys, zenoh
conf = zenoh.Config()
conf.insert_json5("mode", '"client"')
conf.insert_json5("connect/endpoints", json.dumps([sys.argv[1]]))
conf.insert_json5("scouting/multicast/enabled", "false")
with zenoh.open(conf) as s:
    for reply in s.get(sys.argv[2], timeout=5.0):
        if reply.ok is None:
            sys.exit(f"error reply: {reply.err}")
        print(reply.ok.payload.to_bytes().decode("utf-8"))
"""


def client_session(endpoint: str) -> Any:
    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    return zenoh.open(conf)


async def fly(
    cfg: CompanionConfig,
    path: WaypointPath,
    tel: Telemetry,
    on_task: Callable[..., Any] | None = None,
) -> ServiceReport:
    """Fly ``path`` once in a fresh SITL (in lockstep: flights compared by their figures);
    ``on_task(task)`` runs while it flies."""
    sitl = start_sitl(
        speedup=SPEEDUP,
        start_ned_m=path.waypoints_ned_m[0],
        udp_port=int(cfg.mavlink.connection.rsplit(":", 1)[1]),
        extra_args=("--lockstep",),
    )
    stop = asyncio.Event()
    params = service_params(cfg, None, path.speed_m_s)
    task = asyncio.create_task(
        run_service(
            cfg,
            path,
            params,
            stop=stop,
            telemetry=tel,
            options=ServiceOptions(exit_when_done=True, mission_timeout_s=60.0),
        )
    )
    try:
        if on_task is not None:
            await on_task(task)
        return await asyncio.wait_for(asyncio.shield(task), timeout=60.0)
    finally:
        stop.set()
        if not task.done():
            try:
                await asyncio.wait_for(asyncio.shield(task), timeout=10.0)
            except BaseException:
                task.cancel()
                with contextlib.suppress(BaseException):
                    await task
        sitl.stop()


class Inbox:
    """What the outside client received: samples by key, liveliness changes."""

    def __init__(self) -> None:
        self.samples: dict[str, list[dict[str, Any]]] = {}
        self.alive: queue.Queue[tuple[str, bool]] = queue.Queue()
        self.lock = threading.Lock()

    def on_sample(self, sample: Any) -> None:
        payload = json.loads(sample.payload.to_bytes().decode("utf-8"))
        with self.lock:
            self.samples.setdefault(str(sample.key_expr), []).append(payload)

    def on_alive(self, sample: Any) -> None:
        self.alive.put((str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT))

    def get(self, key: str) -> list[dict[str, Any]]:
        with self.lock:
            return list(self.samples.get(key, []))


def rate_hz(t_s: Sequence[float]) -> float:
    """Samples per second over their own span (the figure the service's setpoints use too)."""
    return len(t_s) / (t_s[-1] - t_s[0])


def corner_errors(report: ServiceReport) -> list[float]:
    return [c["max_error_m"] for c in report.summary["corners"]]


# --- a. outside client -----------------------------------------------------------------------


async def test_outside_client_sees_state_guidance_events_alive_status(
    tmp_path: Path,
) -> None:
    vid = "fplir7"
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    zcfg = ZenohConfig(mode="peer", listen=(endpoint,), connect=(), multicast_scouting=False)
    cfg = service_config(free_udp_port(), vid, zcfg)
    path = load_path(write_path(tmp_path, SHORT_PATH))
    inbox = Inbox()
    statuses: list[dict[str, Any]] = []
    tel = ZenohTelemetry.open(cfg.zenoh, vid)
    session = client_session(endpoint)
    try:
        subs = [
            session.declare_subscriber(f"fplir/{vid}/{kind}", inbox.on_sample)
            for kind in ("state", "guidance", "events")
        ]
        alive_sub = session.liveliness().declare_subscriber(
            f"fplir/{vid}/alive", inbox.on_alive, history=True
        )
        alive = await asyncio.to_thread(inbox.alive.get, True, 10.0)
        assert alive == (f"fplir/{vid}/alive", True)

        async def query_status() -> list[dict[str, Any]]:
            # From another process, as a ground station asks: a get in this process holds
            # the interpreter while it waits for the reply and stalls the service's loop.
            proc = await asyncio.create_subprocess_exec(
                sys.executable,
                "-c",
                QUERY_SCRIPT,
                endpoint,
                f"fplir/{vid}/status",
                stdout=asyncio.subprocess.PIPE,
                stderr=asyncio.subprocess.PIPE,
            )
            out, err = await asyncio.wait_for(proc.communicate(), 30.0)
            assert proc.returncode == 0, err.decode()
            return [json.loads(line) for line in out.decode().splitlines() if line]

        async def while_flying(task: asyncio.Task[Any]) -> None:
            await wait_until(
                lambda: inbox.get(f"fplir/{vid}/guidance"), 30.0, "guidance samples", task
            )
            # The status queryable answers mid-flight, from the zenoh side of the service.
            await wait_until(lambda: len(inbox.get(f"fplir/{vid}/guidance")) > 5, 10.0, "follow")
            statuses.extend(await query_status())

        report = await fly(cfg, path, tel, while_flying)
        # Everything published during the flight has arrived before the session goes.
        await wait_until(
            lambda: any("-> DONE" in e["detail"] for e in inbox.get(f"fplir/{vid}/events")),
            5.0,
            "the DONE phase event",
        )
        del subs, alive_sub
    finally:
        tel.close()
        session.close()

    assert report.completed and not report.failsafes

    states = inbox.get(f"fplir/{vid}/state")
    assert states and all(s.keys() >= STATE_FIELDS and s["vehicle_id"] == vid for s in states)
    follow = [s["t_s"] for s in states if s.get("phase") == "FOLLOW"]
    t_state = [s["t_s"] for s in states]
    assert t_state == sorted(t_state)
    print(
        f"state: {len(states)} samples, {rate_hz(t_state):.2f} Hz of vehicle time over the run, "
        f"{rate_hz(follow):.2f} Hz while following"
    )
    # 10 Hz of vehicle time: a state at the first position past each due time. A longer gap is
    # one the positions had themselves (a loaded machine delays a sped-up SITL's stream), never
    # one the service made: no position it stepped on lies inside such a gap.
    stepped = [x.t_s for x in report.samples]
    for a, b in itertools.pairwise(t_state):
        missed = [t for t in stepped if a + 0.101 < t < b - 0.001]
        assert not missed, f"state gap {a:.3f}..{b:.3f} s over positions at {missed[:3]}"
    on_path = [t for t in t_state if stepped[0] <= t <= stepped[-1]]
    assert len(on_path) >= 0.45 * len(stepped)  # positions come at 20 Hz, states at 10 Hz
    assert follow

    guidance = inbox.get(f"fplir/{vid}/guidance")
    assert all(g.keys() >= GUIDANCE_FIELDS and g["vehicle_id"] == vid for g in guidance)
    # Published from 1: segment k joins waypoints k and k + 1 (two segments here).
    assert {g["segment"] for g in guidance} == {1, 2}
    # With the state, at 10 Hz of vehicle time, while guidance flies (not braking).
    t_guidance = [g["t_s"] for g in guidance]
    assert set(t_guidance) <= set(t_state)
    assert len(guidance) >= 0.9 * len([t for t in t_state if t >= t_guidance[0]]) - 2

    events = inbox.get(f"fplir/{vid}/events")
    assert all(e.keys() >= EVENT_FIELDS and e["vehicle_id"] == vid for e in events)
    phases = [e["detail"] for e in events if e["event"] == "phase"]
    assert any("-> FOLLOW" in p for p in phases) and any("-> DONE" in p for p in phases)
    assert any(e["event"] == "waypoint" for e in events)

    assert len(statuses) == 1
    status = statuses[0]
    assert status.keys() >= STATUS_FIELDS and status["vehicle_id"] == vid
    assert status["phase"] == "FOLLOW" and status["segment"] in (1, 2)
    assert isinstance(status["d_e_m"], float) and abs(status["d_e_m"]) < 0.5
    assert 0.0 <= status["link_age_s"] < 1.0
    assert status["telemetry"]["connected"] == 1


# --- b. dead endpoint ------------------------------------------------------------------------


async def test_dead_endpoint_flies_like_zenoh_disabled(tmp_path: Path) -> None:
    path = load_path(write_path(tmp_path, SHORT_PATH))
    off = ZenohConfig(enabled=False)
    base = await fly(service_config(free_udp_port(), "fplir1", off), path, NullTelemetry())

    dead = f"tcp/127.0.0.1:{free_tcp_port()}"  # nothing listens there
    zcfg = ZenohConfig(mode="client", listen=(), connect=(dead,), multicast_scouting=False)
    cfg = service_config(free_udp_port(), "fplir1", zcfg)
    t0 = time.monotonic()
    tel = ZenohTelemetry.open(cfg.zenoh, cfg.vehicle_id)
    open_s = time.monotonic() - t0
    try:
        report = await fly(cfg, path, tel)
        queued = tel.stats()["queued"]
    finally:
        tel.close()
    stats = tel.stats()

    print(f"corners zenoh off {corner_errors(base)}, dead endpoint {corner_errors(report)}")
    print(f"dead endpoint: open {open_s:.2f} s, telemetry {stats}")
    assert base.completed and not base.failsafes
    assert report.completed and not report.failsafes
    # Nothing went anywhere, and everything queued while flying was counted as dropped.
    assert stats["connected"] == 0 and stats["published"] == 0
    assert queued > 0 and stats["dropped"] >= queued
    assert corner_errors(report) == pytest.approx(corner_errors(base), abs=0.02)
    assert report.summary["max_error_m"] == pytest.approx(base.summary["max_error_m"], abs=0.02)


# --- c. systemd notify -----------------------------------------------------------------------


@contextlib.contextmanager
def notify_socket(tmp_path: Path) -> Iterator[tuple[socket.socket, str]]:
    """A bound unix datagram socket in ``tmp_path`` (in a short temp dir if that path is too
    long for AF_UNIX)."""
    path = tmp_path / "notify.sock"
    short_dir: str | None = None
    if len(str(path)) > 100:
        short_dir = tempfile.mkdtemp(prefix="fplir-notify-")
        path = Path(short_dir) / "notify.sock"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    try:
        sock.bind(str(path))
        yield sock, str(path)
    finally:
        sock.close()
        path.unlink(missing_ok=True)
        if short_dir is not None:
            os.rmdir(short_dir)


def receive(
    sock: socket.socket, until: Callable[[], bool], timeout_s: float, out: list[Any]
) -> bool:
    """Append ``(t, message)`` datagrams to ``out`` until ``until()`` or the deadline."""
    deadline = time.monotonic() + timeout_s
    while not until():
        left = deadline - time.monotonic()
        if left <= 0:
            return False
        sock.settimeout(min(left, 0.2))
        try:
            data = sock.recv(4096)
        except TimeoutError:
            continue
        out.append((time.monotonic(), data.decode("utf-8")))
    return True


def test_notify_socket_ready_watchdog_status_stopping(tmp_path: Path) -> None:
    path_file = write_path(tmp_path, SHORT_PATH)
    port = free_udp_port()
    cfg_file = tmp_path / "companion.toml"
    cfg_file.write_text(
        "\n".join(
            [
                'vehicle_id = "fplir1"',
                "[mavlink]",
                f'connection = "udpin:127.0.0.1:{port}"',
                "[mission]",
                "auto_start = true",
                f"takeoff_altitude_m = {HEIGHT_M}",
                'on_done = "hold"',
                f'path = "{path_file.name}"',
                "[zenoh]",
                'mode = "peer"',
                f'listen = ["tcp/127.0.0.1:{free_tcp_port()}"]',
                "multicast_scouting = false",
                "",
            ]
        ),
        encoding="utf-8",
    )
    msgs: list[tuple[float, str]] = []

    def texts() -> list[str]:
        return [m for _, m in msgs]

    sitl = start_sitl(speedup=SPEEDUP, start_ned_m=SHORT_PATH[0], udp_port=port)
    log_path = tmp_path / "service.log"
    proc: subprocess.Popen[bytes] | None = None
    try:
        with notify_socket(tmp_path) as (sock, sock_path):
            env = dict(os.environ, NOTIFY_SOCKET=sock_path, WATCHDOG_USEC="2000000")
            env.pop("WATCHDOG_PID", None)
            with open(log_path, "wb") as log:
                proc = subprocess.Popen(
                    [sys.executable, "-m", "fplir_companion", "run", "--config", str(cfg_file)],
                    stdout=log,
                    stderr=subprocess.STDOUT,
                    env=env,
                )
            assert receive(sock, lambda: "READY=1" in texts(), 20.0, msgs), log_path.read_text()
            assert receive(sock, lambda: any("FOLLOW" in m for m in texts()), 30.0, msgs), (
                log_path.read_text()
            )
            n_ready = len(msgs)
            # A few seconds of running: the pings keep coming from the control loop.
            t_end = time.monotonic() + 2.0
            receive(sock, lambda: time.monotonic() > t_end, 5.0, msgs)
            assert proc.poll() is None, log_path.read_text()
            assert len(msgs) > n_ready
            proc.send_signal(signal.SIGTERM)
            rc = proc.wait(timeout=15.0)
            receive(sock, lambda: "STOPPING=1" in texts(), 2.0, msgs)
    finally:
        if proc is not None and proc.poll() is None:
            proc.kill()
            proc.wait(10.0)
        sitl.stop()

    text = log_path.read_text()
    assert rc == 0, text[-2000:]
    assert "Traceback" not in text
    all_texts = texts()
    assert all_texts.count("READY=1") == 1
    ready_at = all_texts.index("READY=1")
    # READY only once the link is up; before it, only the wait for the autopilot (watchdog
    # pings, each with the start timeout's extension, and its status line); after it, the
    # control loop pings.
    before = set(all_texts[:ready_at])
    assert before <= {
        "WATCHDOG=1",
        "EXTEND_TIMEOUT_USEC=5000000",
        f"STATUS=waiting for the autopilot heartbeat on udpin:127.0.0.1:{port}",
    }
    pings = [t for t, m in msgs if m == "WATCHDOG=1"]
    assert len(pings) >= 6
    gaps = [b - a for a, b in itertools.pairwise(pings)]
    print(f"notify: {len(msgs)} datagrams, {len(pings)} pings, longest gap {max(gaps):.2f} s")
    assert max(gaps) < 1.0  # half of WATCHDOG_USEC
    statuses = [m for m in all_texts if m.startswith("STATUS=")]
    assert any(m.startswith("STATUS=FOLLOW") for m in statuses)
    assert any("mode=GUIDED" in m for m in statuses)
    # STOPPING once, from ``run`` as the process exits (the flight's own stop sends none).
    assert all_texts[-1] == "STOPPING=1" and all_texts.count("STOPPING=1") == 1


# --- d. fleet --------------------------------------------------------------------------------


async def test_five_vehicles_through_a_router_keep_10_hz(tmp_path: Path) -> None:
    path = load_path(write_path(tmp_path, FLEET_PATH))
    cfg = parse_config({"mission": {"takeoff_altitude_m": HEIGHT_M}}, source="test")
    params = service_params(cfg, None, path.speed_m_s)
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    lines: list[str] = []
    t0 = time.monotonic()
    task = asyncio.create_task(
        run_fleet(
            cfg,
            path,
            params,
            vehicles=5,
            speedup=FIVE_SPEEDUP,
            router_endpoint=endpoint,
            progress=lines.append,
        )
    )
    watch_out = b""
    try:
        # The router and all five telemetry sessions are up once the first line is out.
        await wait_until(lambda: lines, 30.0, "the fleet to start", task)
        proc = await asyncio.create_subprocess_exec(
            sys.executable,
            "-m",
            "fplir_companion",
            "watch",
            "--connect",
            endpoint,
            "--once",
            "--json",
            "--timeout",
            "20",
            stdout=asyncio.subprocess.PIPE,
            stderr=asyncio.subprocess.PIPE,
        )
        try:
            watch_out, watch_err = await asyncio.wait_for(proc.communicate(), timeout=30.0)
        finally:
            if proc.returncode is None:
                proc.kill()
                await proc.wait()
        assert proc.returncode == 0, watch_err.decode()
        rows = await asyncio.wait_for(asyncio.shield(task), timeout=60.0)
    finally:
        if not task.done():
            task.cancel()
            with contextlib.suppress(BaseException):
                await task
    wall_s = time.monotonic() - t0

    snapshot = json.loads(watch_out.decode().strip().splitlines()[-1])
    ids = [f"fplir{k}" for k in range(1, 6)]
    assert sorted(snapshot["vehicles"]) == ids
    assert all(v["alive"] and v["samples"]["state"] > 0 for v in snapshot["vehicles"].values())

    print(f"fleet of 5 at speed-up {FIVE_SPEEDUP:g}: {wall_s:.1f} s wall")
    for r in rows:
        print(
            f"  {r['vehicle_id']}: {r['setpoint_rate_hz']:.1f} Hz of vehicle time "
            f"({r['setpoints_sent']} setpoints / {r['duration_s']:.1f} s), longest step gap "
            f"{r['max_step_gap_s']:.3f} s, max error {r['max_error_m']:.3f} m, "
            f"dropped {r['telemetry']['dropped']}"
        )
    assert [r["vehicle_id"] for r in rows] == ids
    assert [r["sysid"] for r in rows] == [1, 2, 3, 4, 5]
    assert [r["east_offset_m"] for r in rows] == [0.0, 5.0, 10.0, 15.0, 20.0]
    for r in rows:
        assert r["completed"] and not r["failsafes"], r
        assert r["setpoint_rate_hz"] >= MIN_SETPOINT_RATE_HZ, r
        # The fleet's own verdict (sim.fleet.MAX_STEP_GAP_S): ArduPilot GUIDED needs the stream
        # kept up; five services and SITLs on two shared cores stay inside it.
        assert r["max_step_gap_s"] <= MAX_STEP_GAP_S, r
        assert r["max_error_m"] < 0.3, r
        assert r["telemetry"]["connected"] == 1 and r["telemetry"]["published"] > 0


# --- e. fleet clean-up -----------------------------------------------------------------------


def sitl_children() -> list[int]:
    """Pids of this process's ``fplir-sitl`` children (``fplir_companion.sim.sitl_main``) (Linux /proc)."""
    pids = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            stat = Path(f"/proc/{entry}/stat").read_text()
            cmdline = Path(f"/proc/{entry}/cmdline").read_bytes()
        except OSError:
            continue
        # ppid is the 2nd field after the parenthesised command name.
        ppid = int(stat.rsplit(")", 1)[1].split()[1])
        if ppid == os.getpid() and b"fplir_companion.sim.sitl_main" in cmdline:
            pids.append(int(entry))
    return pids


@pytest.mark.parametrize("how", ["stop", "cancel"])
async def test_fleet_leaves_nothing_running_when_stopped_or_cancelled(
    tmp_path: Path, how: str
) -> None:
    path = load_path(write_path(tmp_path, FLEET_PATH))
    cfg = parse_config({"mission": {"takeoff_altitude_m": HEIGHT_M}}, source="test")
    params = service_params(cfg, None, path.speed_m_s)
    port = free_tcp_port()
    lines: list[str] = []
    stop = asyncio.Event()
    assert sitl_children() == []
    task = asyncio.create_task(
        run_fleet(
            cfg,
            path,
            params,
            vehicles=2,
            speedup=FLEET_SPEEDUP,
            router_endpoint=f"tcp/127.0.0.1:{port}",
            progress=lines.append,
            stop=stop,
        )
    )
    try:
        await wait_until(
            lambda: sum("FOLLOW" in line for line in lines) >= 2, 30.0, "both following", task
        )
        assert len(sitl_children()) == 2
        if how == "stop":
            stop.set()
            rows = await asyncio.wait_for(asyncio.shield(task), timeout=20.0)
            # Stopped mid-path: braked and handed over, not completed.
            assert [r["completed"] for r in rows] == [False, False]
        else:
            task.cancel()
            with pytest.raises(asyncio.CancelledError):
                await asyncio.wait_for(asyncio.shield(task), timeout=20.0)
    finally:
        if not task.done():
            task.cancel()
            with contextlib.suppress(BaseException):
                await task
    assert sitl_children() == []
    # The router is closed: its port can be bound again.
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        s.bind(("127.0.0.1", port))
