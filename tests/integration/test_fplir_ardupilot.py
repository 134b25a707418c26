"""``fplir-sitl --autopilot ardupilot``: the real ArduCopter flying the FPLIR physics over JSON.

Skipped unless ``ARDUCOPTER_BIN`` names an ArduCopter SITL binary (``ARDUPILOT_DEFAULTS`` or the
``params/`` folder beside its ``bin/`` gives the defaults). The SITL runs as a child process in
its own session, sending MAVLink to free loopback ports; a pymavlink ground station flies it.
Every wait is on vehicle state or vehicle time with a wall-clock bound, and every test checks
that no process of that session and no namespace of that process is left behind.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import os
import re
import select
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import pytest

from fplir_companion.errors import ConfigError
from fplir_companion.files.config import CompanionConfig
from fplir_companion.files.pathfile import config_dir, load_path
from fplir_companion.guidance.params import for_vehicle
from fplir_companion.mavlink import constants as c
from fplir_companion.mavlink._dialect import mavlink2, mavutil
from fplir_companion.mavlink.groundstation import GroundStation
from fplir_companion.sim import flights
from fplir_companion.sim.ardupilot_binary import ARDUCOPTER_BIN_ENV, arducopter_from_env
from fplir_companion.sim.ardupilot_bridges import has_autopilot_heartbeat
from fplir_companion.sim.ardupilot_params import ardupilot_run_params, with_sysid
from fplir_companion.sim.flights import (
    ArduPilotSitl,
    FplirArduCopter,
    ardupilot_path,
    fly_in_ardupilot,
    start_fplir_arducopter,
)
from fplir_companion.sim.netns import NETNS_PREFIX
from fplir_companion.sim.sitl_process import free_udp_port

FOUND = arducopter_from_env()

pytestmark = [
    pytest.mark.integration,
    pytest.mark.timeout(180),
    pytest.mark.skipif(
        FOUND is None,
        reason=f"{ARDUCOPTER_BIN_ENV} is not set (point it at an ArduCopter SITL binary)",
    ),
]

ROOT = Path(__file__).resolve().parents[2]
SPEEDUP = 50.0
TAKEOFF_M = 3.0
#: Wall-clock bounds; the lock-stepped pair runs at about 15-20 x real time here.
READY_LINE_S = 60.0
READY_TO_ARM_S = 120.0
FLIGHT_WALL_S = 60.0
#: Vehicle time: settling after reaching the take-off height, then the measured hover.
SETTLE_S = 5.0
HOVER_S = 5.0


@dataclass
class Sitl:
    """A running ``fplir-sitl --autopilot ardupilot`` and what it printed when ready."""

    process: subprocess.Popen[str]
    ports: tuple[int, int]
    ready_line: str

    @property
    def netns(self) -> str:
        """The namespace named in the ready line."""
        return self.ready_line.split("netns=", 1)[1].split()[0]


def _command(*args: str) -> list[str]:
    """``fplir-sitl --autopilot ardupilot ARGS``, serving no TCP unless ARGS say where: its
    default, 127.0.0.1:5760 as for the built-in autopilot, is no port chosen free."""
    return [
        sys.executable,
        "-m",
        "fplir_companion.sim.sitl_main",
        "--autopilot",
        "ardupilot",
        "--serve",
        "none",
        *args,
    ]


def _popen(cmd: list[str]) -> subprocess.Popen[str]:
    return subprocess.Popen(
        cmd,
        cwd=ROOT,
        stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )


def _read_line(proc: subprocess.Popen[str], timeout_s: float) -> str:
    """The next stdout line of ``proc`` ("" if it ends or ``timeout_s`` passes first)."""
    assert proc.stdout is not None
    ready, _, _ = select.select([proc.stdout], [], [], timeout_s)
    return proc.stdout.readline() if ready else ""


def _session_processes(sid: int) -> list[str]:
    """Live processes (not zombies) of session ``sid``: ``"pid command"``."""
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
            cmdline = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode()
        except OSError:
            continue
        fields = stat.rsplit(")", 1)[1].split()
        if int(fields[3]) == sid and fields[0] != "Z":
            found.append(f"{entry.name} {cmdline.strip()}")
    return found


def _netns_of(pid: int) -> list[str]:
    """The namespaces that process ``pid``'s ArduCopter launcher made and that still exist."""
    out = subprocess.run(
        ["ip", "netns", "list"], capture_output=True, text=True, timeout=5, check=False
    ).stdout
    prefix = f"{NETNS_PREFIX}-{pid}-"
    return [ln.split()[0] for ln in out.splitlines() if ln.startswith(prefix)]


def _children(pid: int) -> list[int]:
    kids = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        kids += [int(k) for k in (task / "children").read_text().split()]
    return kids


def _assert_nothing_left(pid: int) -> None:
    assert _session_processes(pid) == [], "processes of the SITL's session are left"
    assert _netns_of(pid) == [], "the SITL's network namespace is left"


@contextlib.contextmanager
def _running(*args: str) -> Iterator[Sitl]:
    """``fplir-sitl --autopilot ardupilot ARGS`` on two free ports, until it is ready; at the
    end SIGTERM (bounded), and nothing of it may be left."""
    ports = (free_udp_port(), free_udp_port())
    proc = _popen(
        _command(
            "--speedup",
            f"{SPEEDUP:g}",
            "--out",
            f"udpout:127.0.0.1:{ports[0]}",
            "--out",
            f"udpout:127.0.0.1:{ports[1]}",
            *args,
        )
    )
    try:
        line = _read_line(proc, READY_LINE_S)
        if not line.startswith("fplir-sitl ready"):
            # SIGTERM first: it stops a half-started ArduCopter and deletes the namespace,
            # which a SIGKILL would leave behind.
            _, err = _terminate(proc)
            pytest.fail(f"fplir-sitl --autopilot ardupilot did not start: {line!r} {err!r}")
        yield Sitl(proc, ports, line.strip())
    finally:
        if proc.poll() is None:
            _terminate(proc)
    _assert_nothing_left(proc.pid)


def _terminate(proc: subprocess.Popen[str]) -> tuple[str, str]:
    """SIGTERM and a bounded wait (SIGKILL to its session as a last resort); its output."""
    proc.send_signal(signal.SIGTERM)
    try:
        return proc.communicate(timeout=15)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        return proc.communicate(timeout=5)


@pytest.fixture
def sitl() -> Iterator[Sitl]:
    with _running() as running:
        yield running


def _wait_vehicle_ms(gs: GroundStation, msg_type: str, until_ms: int, timeout_s: float) -> Any:
    """The first ``msg_type`` stamped at or after ``until_ms`` of vehicle time (bounded)."""
    return gs.wait(msg_type, lambda m: m.time_boot_ms >= until_ms, timeout_s)


def test_arducopter_takes_off_and_hovers_the_fplir_still(sitl: Sitl) -> None:
    assert "autopilot=ardupilot" in sitl.ready_line
    arducopter = _children(sitl.process.pid)
    assert len(arducopter) == 1
    with GroundStation(f"udpin:127.0.0.1:{sitl.ports[0]}", heartbeat_timeout_s=30.0) as gs:
        hb = gs.wait("HEARTBEAT", lambda m: True, 5.0)
        assert hb.type == mavlink2.MAV_TYPE_HEXAROTOR
        gs.request_streams({30: 20.0, 32: 20.0})  # ATTITUDE, LOCAL_POSITION_NED
        gs.wait_ready_to_arm(READY_TO_ARM_S)
        for name, value in (("FRAME_CLASS", 2.0), ("FRAME_TYPE", 1.0), ("MOT_PWM_MIN", 1000.0)):
            gs.conn.mav.param_request_read_send(1, 1, name.encode(), -1)
            msg = gs.recv_param(name, 5.0)
            assert msg is not None and msg.param_value == value, name

        on_ground = gs.wait("LOCAL_POSITION_NED", lambda m: True, 5.0)
        assert abs(on_ground.z) < 0.2 and math.hypot(on_ground.vx, on_ground.vy) < 0.05

        gs.set_mode(c.COPTER_MODE_GUIDED)
        gs.arm()
        gs.takeoff(TAKEOFF_M)
        # Heights above where it stood when it armed (its home): its local frame's origin is
        # the physics' (--home), so the EKF's few centimetres of height error at rest are in
        # the local z, not hidden in an origin of its own.
        ground_z = on_ground.z
        up = gs.wait(
            "LOCAL_POSITION_NED", lambda m: ground_z - m.z > TAKEOFF_M - 0.1, FLIGHT_WALL_S
        )
        start_ms = up.time_boot_ms + round(SETTLE_S * 1000)
        end_ms = start_ms + round(HOVER_S * 1000)
        _wait_vehicle_ms(gs, "LOCAL_POSITION_NED", start_ms, FLIGHT_WALL_S)

        alts: list[float] = []
        tilts: list[tuple[float, float]] = []
        last_ms = start_ms
        while last_ms < end_ms:
            m = gs.recv(("LOCAL_POSITION_NED", "ATTITUDE"), FLIGHT_WALL_S)
            assert m is not None, "the SITL stopped sending while hovering"
            last_ms = m.time_boot_ms
            if m.get_type() == "LOCAL_POSITION_NED":
                alts.append(ground_z - m.z)
            else:
                tilts.append((math.degrees(m.roll), math.degrees(m.pitch)))

    assert len(alts) >= 0.8 * 20 * HOVER_S and len(tilts) >= 0.8 * 20 * HOVER_S
    assert max(abs(a - TAKEOFF_M) for a in alts) <= 0.05, (min(alts), max(alts))
    assert max(abs(r) for r, _ in tilts) <= 1.0, tilts
    assert max(abs(p) for _, p in tilts) <= 1.0, tilts

    assert sitl.netns in _netns_of(sitl.process.pid)
    sitl.process.send_signal(signal.SIGTERM)
    out, _ = sitl.process.communicate(timeout=15)
    assert sitl.process.returncode == 0
    assert "fplir-sitl stopped" in out
    for pid in arducopter:
        with pytest.raises(ProcessLookupError):
            os.kill(pid, 0)
    _assert_nothing_left(sitl.process.pid)


def test_sigint_stops_arducopter_and_deletes_the_namespace(sitl: Sitl) -> None:
    arducopter = _children(sitl.process.pid)
    assert len(arducopter) == 1
    assert sitl.netns in _netns_of(sitl.process.pid)
    sitl.process.send_signal(signal.SIGINT)
    out, err = sitl.process.communicate(timeout=15)
    assert sitl.process.returncode == 0, err
    assert out.strip().endswith("fplir-sitl stopped")
    with pytest.raises(ProcessLookupError):
        os.kill(arducopter[0], 0)
    _assert_nothing_left(sitl.process.pid)


def _run_failing(*args: str) -> tuple[int, str, int]:
    proc = _popen(_command("--out", f"udpout:127.0.0.1:{free_udp_port()}", *args))
    _, err = proc.communicate(timeout=60)
    return proc.returncode, err, proc.pid


def test_a_missing_ardupilot_bin_is_one_line_and_exit_2(tmp_path: Path) -> None:
    missing = tmp_path / "no-such-arducopter"
    code, err, pid = _run_failing("--ardupilot-bin", str(missing))
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("fplir-sitl: error: --ardupilot-bin:")
    assert str(missing) in lines[0]
    _assert_nothing_left(pid)


def test_a_binary_that_is_not_arducopter_is_one_line_and_exit_2(tmp_path: Path) -> None:
    fake = tmp_path / "fake-arducopter"
    fake.write_text("#!/bin/sh\necho 'fake: not an autopilot' >&2\nexit 3\n", encoding="ascii")
    fake.chmod(0o755)
    code, err, pid = _run_failing("--ardupilot-bin", str(fake))
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert "exited with code 3" in lines[0] and "fake: not an autopilot" in lines[0]
    _assert_nothing_left(pid)


def test_flags_it_cannot_honour_are_one_line_and_exit_2() -> None:
    two_spans = str(ROOT / "config" / "conductors" / "two-spans.toml")
    for args, flag in (
        # Under ArduCopter the walk's deadman is its own RC_OVERRIDE_TIME.
        (("--conductors", two_spans, "--walk-deadman-s", "0.3"), "--walk-deadman-s"),
        (("--conductors", "line.toml"), "line.toml"),
        (("--sysid", "0"), "--sysid"),
        (("--rate-hz", "1000"), "--rate-hz"),
    ):
        code, err, pid = _run_failing(*args)
        assert code == 2, args
        lines = err.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("fplir-sitl: error:"), err
        assert flag in lines[0]
        _assert_nothing_left(pid)


SYSID = 7


def test_sysid_makes_arducopter_that_system() -> None:
    with _running("--sysid", str(SYSID)) as sitl:
        assert f"sysid={SYSID} " in sitl.ready_line
        url = f"udpin:127.0.0.1:{sitl.ports[1]}"
        with GroundStation(url, target_sysid=SYSID, heartbeat_timeout_s=30.0) as gs:
            # Every vehicle HEARTBEAT on the wire (not only those the ground station keeps).
            seen = [gs.conn.recv_match(type="HEARTBEAT", blocking=True, timeout=5.0)]
            seen += [gs.conn.recv_match(type="HEARTBEAT", blocking=True, timeout=5.0)]
            vehicle = [m for m in seen if m is not None and m.type != mavlink2.MAV_TYPE_GCS]
            assert vehicle and {m.get_srcSystem() for m in vehicle} == {SYSID}
            gs.conn.mav.param_request_read_send(SYSID, 1, b"MAV_SYSID", -1)
            msg = gs.recv_param("MAV_SYSID", 5.0)
            assert msg is not None and msg.param_value == SYSID
            # Commands addressed to that system are obeyed: it arms and takes off.
            gs.wait_ready_to_arm(READY_TO_ARM_S)
            gs.request_streams({32: 10.0})  # LOCAL_POSITION_NED
            gs.set_mode(c.COPTER_MODE_GUIDED)
            gs.arm()
            gs.takeoff(1.0)
            gs.wait("LOCAL_POSITION_NED", lambda m: -m.z > 0.9, FLIGHT_WALL_S)


# --- --serve: ArduCopter's SERIAL2 to any number of TCP clients ------------------------------

#: Bound on an answer of ArduCopter's (it comes within milliseconds of vehicle time).
ANSWER_S = 10.0
MAV_CMD_REQUEST_MESSAGE = 512
AUTOPILOT_VERSION_ID = 148


def _serve_port(ready_line: str) -> int:
    m = re.search(r" serve=tcpin:127\.0\.0\.1:(\d+) ", ready_line)
    assert m is not None and int(m.group(1)) != 0, ready_line
    return int(m.group(1))


def _from_autopilot(conn: Any, msg_type: str, pred: Callable[[Any], bool] = lambda m: True) -> Any:
    """The next ``msg_type`` from ArduCopter (system SYSID, component 1) that ``pred`` accepts
    within ANSWER_S, or None."""
    deadline = time.monotonic() + ANSWER_S
    while (left := deadline - time.monotonic()) > 0:
        m = conn.recv_match(type=msg_type, blocking=True, timeout=min(left, 0.5))
        if m is not None and (m.get_srcSystem(), m.get_srcComponent()) == (SYSID, 1) and pred(m):
            return m
    return None


def _params(conn: Any, names: set[str]) -> dict[str, float]:
    """PARAM_VALUEs from ArduCopter until every one of ``names`` was seen (bounded)."""
    got: dict[str, float] = {}
    while not names <= set(got):
        m = _from_autopilot(conn, "PARAM_VALUE")
        assert m is not None, f"no PARAM_VALUE of {sorted(names - set(got))}"
        got[m.param_id] = m.param_value
    return {n: got[n] for n in names}


def _assert_closed(sock: socket.socket) -> None:
    """The far end closed ``sock`` (what is still queued is read first; bounded)."""
    deadline = time.monotonic() + ANSWER_S
    while time.monotonic() < deadline:
        if select.select([sock], [], [], 0.2)[0]:
            try:
                if sock.recv(65536) == b"":
                    return
            except ConnectionResetError:
                return
    pytest.fail("the TCP client's connection was not closed")


def test_serve_gives_every_tcp_client_arducopters_mavlink() -> None:
    with _running("--sysid", str(SYSID), "--serve", "tcpin:127.0.0.1:0") as sitl:
        port = _serve_port(sitl.ready_line)
        arducopter = _children(sitl.process.pid)
        assert len(arducopter) == 1
        a = mavutil.mavlink_connection(f"tcp:127.0.0.1:{port}", source_system=250)
        b = mavutil.mavlink_connection(f"tcp:127.0.0.1:{port}", source_system=251)
        try:
            for conn in (a, b):
                hb = _from_autopilot(conn, "HEARTBEAT")
                assert hb is not None and hb.type == mavlink2.MAV_TYPE_HEXAROTOR

            # Both clients' messages reach ArduCopter (A's in two pieces around all of B's),
            # and every client gets every answer.
            req = a.mav.param_request_read_encode(SYSID, 1, b"MAV_SYSID", -1).pack(a.mav)
            a.write(req[:7])
            b.mav.param_request_read_send(SYSID, 1, b"FRAME_CLASS", -1)
            a.write(req[7:])
            for conn in (a, b):
                assert _params(conn, {"MAV_SYSID", "FRAME_CLASS"}) == {
                    "MAV_SYSID": SYSID,
                    "FRAME_CLASS": 2.0,
                }

            # A command, acknowledged to the client that sent it.
            b.mav.command_long_send(
                SYSID, 1, MAV_CMD_REQUEST_MESSAGE, 0, AUTOPILOT_VERSION_ID, 0, 0, 0, 0, 0, 0
            )
            ack = _from_autopilot(b, "COMMAND_ACK", lambda m: m.command == MAV_CMD_REQUEST_MESSAGE)
            assert ack is not None and ack.result == mavlink2.MAV_RESULT_ACCEPTED
            assert ack.target_system == 251
            assert _from_autopilot(b, "AUTOPILOT_VERSION") is not None

            # A leaves: B keeps receiving, and ArduCopter keeps hearing it.
            a.close()
            b.mav.param_request_read_send(SYSID, 1, b"FRAME_TYPE", -1)
            assert _params(b, {"FRAME_TYPE"}) == {"FRAME_TYPE": 1.0}
            for _ in range(3):
                assert _from_autopilot(b, "HEARTBEAT") is not None

            # Stopping the SITL closes B's connection, ends ArduCopter, deletes the namespace
            # (``_running`` checks the last two for the whole session).
            sitl.process.send_signal(signal.SIGTERM)
            out, err = sitl.process.communicate(timeout=15)
            assert sitl.process.returncode == 0, err
            assert out.strip().endswith("fplir-sitl stopped")
            _assert_closed(b.port)
            for pid in arducopter:
                with pytest.raises(ProcessLookupError):
                    os.kill(pid, 0)
        finally:
            a.close()
            b.close()


def test_a_serve_address_in_use_is_one_line_and_exit_2() -> None:
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen(1)
        port = taken.getsockname()[1]
        code, err, pid = _run_failing("--serve", f"tcpin:127.0.0.1:{port}")
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith(
        f"fplir-sitl: error: cannot open socket: --serve tcpin:127.0.0.1:{port}"
    )
    _assert_nothing_left(pid)


def test_the_bridge_counts_only_the_given_systems_heartbeat() -> None:
    def heartbeat(sysid: int) -> bytes:
        mav = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=1)
        msg = mav.heartbeat_encode(mavlink2.MAV_TYPE_HEXAROTOR, 3, 0, 0, 0)
        return bytes(msg.pack(mav))

    assert has_autopilot_heartbeat(heartbeat(1))
    assert not has_autopilot_heartbeat(heartbeat(SYSID))
    assert has_autopilot_heartbeat(heartbeat(SYSID), SYSID)
    assert not has_autopilot_heartbeat(heartbeat(1), SYSID)
    assert not has_autopilot_heartbeat(b"\x00garbage", SYSID)


def test_the_sysid_becomes_arducopters_mav_sysid() -> None:
    assert with_sysid({"GUID_TIMEOUT": 2.0}, 1) == {"GUID_TIMEOUT": 2.0}
    assert with_sysid({}, SYSID) == {"MAV_SYSID": float(SYSID)}
    assert with_sysid({"MAV_SYSID": 7.0}, 7) == {"MAV_SYSID": 7.0}
    with pytest.raises(ConfigError, match="MAV_SYSID: is 3, but sysid is 7"):
        with_sysid({"MAV_SYSID": 3.0}, 7)
    with pytest.raises(ConfigError, match=r"must be 1\.\.255"):
        with_sysid({}, 0)
    assert ardupilot_run_params(400.0, SYSID)["MAV_SYSID"] == SYSID


# --- the service, and the launcher compare uses (sim.flights, physics fplir) -----------------

#: paper-abc at its own 0.2 m/s under ArduCopter on the FPLIR model, ``improved`` with the
#: ``ardupilot`` profile (what ``compare --model ardupilot`` flies). Measured over 17 flights at
#: --speedup 5 and 10 with the machine's load average at 3-5: corners 2.4-4.2 / 2.9-4.2 /
#: 3.6-4.6 cm (AUTO on the same start: 3.5-3.6 / 5.1-5.2 / 5.3-5.5 cm), and once 15.5 cm at
#: corner c; the larger figures come with gaps of up to 0.65 s of vehicle time between the
#: positions the service got (it was late under load, and acts on the newest only). That was
#: the hexa-tuned profile; the FPLIR-tuned one (2026-12-17) measured 2.0-2.1 / 2.3-2.5 /
#: 2.4-2.8 cm over two runs at --speedup 10, and this test passed with it: the bounds are kept
#: for the machine's load, not tightened. The flights are in lockstep (``fplir-sitl --lockstep``:
#: ArduCopter's physics waits for the service's setpoint after each position), so the service
#: being late on a loaded host no longer shows in them.
PAPER_SPEED_M_S = 0.2
PAPER_CORNER_MAX_M = (0.05, 0.06, 0.07)
FLIGHT_SPEEDUP = 10.0


def _ardupilot_sitl() -> ArduPilotSitl:
    assert FOUND is not None
    binary, defaults = FOUND
    return ArduPilotSitl(
        binary, tuple(defaults), speedup=FLIGHT_SPEEDUP, physics="fplir", lockstep=True
    )


def _pid_and_netns(handle: FplirArduCopter) -> tuple[int, str]:
    line = handle.sitl.ready_line
    assert "autopilot=ardupilot" in line, line
    return handle.sitl.process.pid, line.split("netns=", 1)[1].split()[0]


def _assert_stopped(pid: int, netns: str, arducopter: list[int]) -> None:
    assert arducopter, "no ArduCopter child was seen"
    for child in arducopter:
        with pytest.raises(ProcessLookupError):
            os.kill(child, 0)
    assert netns not in _netns_of(pid), "the SITL's network namespace is left"


def test_the_compare_launcher_stops_arducopter_and_its_namespace() -> None:
    handle = start_fplir_arducopter(_ardupilot_sitl())
    pid, netns = _pid_and_netns(handle)
    try:
        arducopter = _children(pid)
        assert len(arducopter) == 1
        assert netns in _netns_of(pid)
        with GroundStation(handle.gcs_url, heartbeat_timeout_s=30.0) as gs:
            assert gs.wait("HEARTBEAT", lambda m: True, 5.0).type == mavlink2.MAV_TYPE_HEXAROTOR
    finally:
        code = handle.stop()
    assert code == 0
    _assert_stopped(pid, netns, arducopter)


@pytest.mark.timeout(240)
def test_the_service_flies_paper_abc_under_arducopter_on_the_fplir_model(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    started: list[tuple[int, str, list[int]]] = []

    def recording(sitl: ArduPilotSitl) -> FplirArduCopter:
        handle = start_fplir_arducopter(sitl)
        pid, netns = _pid_and_netns(handle)
        started.append((pid, netns, _children(pid)))
        return handle

    monkeypatch.setattr(flights, "start_fplir_arducopter", recording)
    cfg = CompanionConfig()
    cfg = replace(cfg, zenoh=replace(cfg.zenoh, enabled=False))
    path = ardupilot_path(load_path(config_dir() / "paths" / "paper-abc.toml"))
    params = for_vehicle(
        cfg.guidance.params_for("improved", PAPER_SPEED_M_S),
        frozenset(cfg.guidance.overrides),
        autopilot="ardupilot",
    )
    report = asyncio.run(fly_in_ardupilot(cfg, path, params, _ardupilot_sitl()))

    assert len(started) == 1
    _assert_stopped(*started[0])
    s = report.summary
    assert report.completed and report.failsafes == [], s
    assert s["model"] == "ardupilot" and s["speed_m_s"] == PAPER_SPEED_M_S
    corners = [c["max_error_m"] for c in s["corners"]]
    assert [c["index"] for c in s["corners"]] == [1, 2, 3]
    assert all(c["switch_time_s"] is not None for c in s["corners"])
    assert all(e is not None for e in corners), corners
    assert all(e <= bound for e, bound in zip(corners, PAPER_CORNER_MAX_M, strict=True)), corners
    # About the length at cruise speed (vehicle time), and at least 10 setpoints a second.
    cruise_s = path.length_m / PAPER_SPEED_M_S
    assert cruise_s - 5.0 < s["duration_s"] < 1.2 * cruise_s
    assert report.setpoints_sent >= 10.0 * s["duration_s"]
