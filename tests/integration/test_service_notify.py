"""systemd for the whole mission: ``run`` and ``run --mission`` under a real notify socket.

Each test binds an AF_UNIX datagram socket in its folder as systemd does, starts the command
as a process with ``NOTIFY_SOCKET`` and ``WATCHDOG_USEC=2000000`` (``WatchdogSec=2``), and
keeps every datagram with the kernel's receive time (``SO_TIMESTAMPNS``: when it reached the
socket, not when this process got round to reading it). Asserted: READY=1 exactly once,
STOPPING=1 once and last (never between the flights of the cycle), WATCHDOG=1 throughout with
no gap above 1 s (half of WatchdogSec: systemd's watchdog runs on wall time, so wall time is
right here; the loop pings every 0.25 s, a 4x margin), and exit 0.

``run --mission`` flies the short cycle (take-off, flight, landing, walk, lift-off) at 5x and
exits by itself; ``run`` flies a short path at 2x, holds, and is stopped with SIGTERM.
"""

from __future__ import annotations

import contextlib
import itertools
import os
import signal
import socket
import struct
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from fplir_companion.files.missionfile import load_mission
from fplir_companion.sim.sitl_process import free_udp_port, start_sitl
from tests.integration import sitl_helpers
from tests.integration.sitl_helpers import write_mission_config
from tests.integration.waits import wait_until_blocking

pytestmark = pytest.mark.integration

SHORT = Path(__file__).parent / "data" / "short-cycle.toml"
#: 5x: ``run --mission`` exits 0 only with the cycle's setpoint gap within 0.5 s of vehicle
#: time, 100 ms of wall time here (at 10x, 50 ms, a loaded two-core machine did not always give
#: the process: 0.55-0.65 s measured at a load of 9); and the longer run checks more pings.
SPEEDUP = 5.0
#: The path of ``run`` is short: at 2x its flight lasts seconds of wall time, tens of pings.
PATH_SPEEDUP = 2.0
WATCHDOG_USEC = 2_000_000
MAX_PING_GAP_S = WATCHDOG_USEC / 2e6
PATH: tuple[tuple[float, float, float], ...] = ((0.0, 0.0, -1.0), (3.0, 0.0, -1.0))
#: SO_TIMESTAMPNS (Linux): the receive time of each datagram, as ancillary data.
SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)


class Manager:
    """The notify socket and a thread that keeps ``(kernel receive time, text)`` of each
    datagram (module doc)."""

    def __init__(self, folder: Path) -> None:
        path = folder / "notify.sock"
        self._short_dir: str | None = None
        if len(str(path)) > 100:  # AF_UNIX paths are short
            self._short_dir = tempfile.mkdtemp(prefix="fplir-notify-")
            path = Path(self._short_dir) / "notify.sock"
        self.path = path
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(str(path))
        self.sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
        self.sock.settimeout(0.2)
        self.msgs: list[tuple[float, str]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._main, name="notify", daemon=True)
        self._thread.start()

    def _main(self) -> None:
        while not self._stop.is_set():
            try:
                data, anc, _flags, _addr = self.sock.recvmsg(4096, 64)
            except TimeoutError:
                continue
            except OSError:
                return
            t_s = time.time()
            for level, kind, raw in anc:
                if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS and len(raw) >= 16:
                    sec, nsec = struct.unpack("qq", raw[:16])
                    t_s = sec + nsec / 1e9
            self.msgs.append((t_s, data.decode("utf-8")))

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)
        self.sock.close()
        self.path.unlink(missing_ok=True)
        if self._short_dir is not None:
            os.rmdir(self._short_dir)

    def texts(self) -> list[str]:
        return [m for _, m in self.msgs]


@contextlib.contextmanager
def manager(folder: Path) -> Iterator[Manager]:
    m = Manager(folder)
    try:
        yield m
    finally:
        m.close()


def env_for(m: Manager) -> dict[str, str]:
    env = dict(os.environ, NOTIFY_SOCKET=str(m.path), WATCHDOG_USEC=str(WATCHDOG_USEC))
    env.pop("WATCHDOG_PID", None)
    return env


def check_sequence(m: Manager, log: str) -> None:
    """READY once, STOPPING once and last, the pings' largest gap within half WatchdogSec."""
    texts = m.texts()
    assert texts.count("READY=1") == 1, log[-2000:]
    assert texts.count("STOPPING=1") == 1, texts[-5:]
    assert texts[-1] == "STOPPING=1", texts[-5:]
    ready_at = texts.index("READY=1")
    before = set(texts[:ready_at])
    # Before READY only the wait for the autopilot: pings, the start timeout's extension and
    # the waiting status.
    assert all(
        t in ("WATCHDOG=1", "EXTEND_TIMEOUT_USEC=5000000")
        or t.startswith("STATUS=waiting for the autopilot heartbeat")
        for t in before
    ), before
    assert "EXTEND_TIMEOUT_USEC=5000000" not in texts[ready_at:]
    pings = [t for t, x in m.msgs if x == "WATCHDOG=1"]
    # Throughout: from the first datagram to STOPPING, with no longer gap than allowed.
    times = [m.msgs[0][0], *pings, m.msgs[-1][0]]
    gaps = [b - a for a, b in itertools.pairwise(times)]
    print(
        f"notify: {len(texts)} datagrams, {len(pings)} WATCHDOG=1 over "
        f"{times[-1] - times[0]:.1f} s, largest gap {max(gaps):.3f} s"
    )
    assert len(pings) >= 10
    assert max(gaps) <= MAX_PING_GAP_S


@pytest.mark.timeout(300)
def test_run_mission_is_ready_once_fed_throughout_and_stopping_only_at_its_end(
    tmp_path: Path,
) -> None:
    mission = load_mission(SHORT)
    sitl = start_sitl(
        speedup=SPEEDUP,
        start_ned_m=mission.start_ned_m,
        conductors=SHORT.parent / mission.conductors_file,
        # Lockstep: the cycle's goals are judged in vehicle time, whatever the host's load.
        extra_args=("--lockstep",),
    )
    cfg = write_mission_config(tmp_path, sitl.service_url)
    try:
        with manager(tmp_path) as m:
            proc = subprocess.run(
                [
                    *(sys.executable, "-m", "fplir_companion", "run"),
                    *("--config", str(cfg), "--mission", str(SHORT)),
                ],
                capture_output=True,
                text=True,
                timeout=250,
                env=env_for(m),
            )
            # Everything sent before the exit is in the socket: until the reader has it.
            wait_until_blocking(lambda: "STOPPING=1" in m.texts(), 5.0, "STOPPING=1 read")
    finally:
        sitl.stop()
    assert proc.returncode == 0, (proc.stdout[-3000:], proc.stderr[-3000:])
    assert "work cycle complete: every goal met" in proc.stdout
    check_sequence(m, proc.stderr)
    statuses = [x for x in m.texts() if x.startswith("STATUS=")]
    # Every phase was shown, the lift-off (the last) before the end.
    for phase in ("FOLLOW", "LAND", "ON_LINE", "WALK", "LIFT_OFF"):
        assert any(s.startswith(f"STATUS={phase}") for s in statuses), (phase, statuses)


@pytest.mark.timeout(240)
def test_run_is_ready_once_fed_throughout_and_stopping_once_at_sigterm(tmp_path: Path) -> None:
    path_file = sitl_helpers.write_path(tmp_path, PATH, 0.5, "notify-test")
    port = free_udp_port()
    cfg = tmp_path / "companion.toml"
    cfg.write_text(
        f'[mavlink]\nconnection = "udpin:127.0.0.1:{port}"\n'
        "[mission]\nauto_start = true\ntakeoff_altitude_m = 1.0\n"
        f'on_done = "hold"\npath = "{path_file.name}"\n'
        "[zenoh]\nenabled = false\n",
        encoding="utf-8",
    )
    sitl = start_sitl(speedup=PATH_SPEEDUP, start_ned_m=PATH[0], udp_port=port)
    log_path = tmp_path / "service.log"
    proc: subprocess.Popen[bytes] | None = None
    try:
        with manager(tmp_path) as m, open(log_path, "wb") as log:
            proc = subprocess.Popen(
                [sys.executable, "-m", "fplir_companion", "run", "--config", str(cfg)],
                stdout=log,
                stderr=subprocess.STDOUT,
                env=env_for(m),
            )
            running = proc

            def complete() -> bool:
                # The path flown and held: the service keeps serving until it is stopped.
                assert running.poll() is None, log_path.read_text()
                return "path complete" in log_path.read_text(errors="replace")

            wait_until_blocking(complete, 120.0, "the path complete", poll_s=0.1)
            proc.send_signal(signal.SIGTERM)
            rc = proc.wait(timeout=20.0)
            wait_until_blocking(lambda: "STOPPING=1" in m.texts(), 5.0, "STOPPING=1 read")
    finally:
        if proc is not None and proc.poll() is None:
            proc.kill()
            proc.wait(10.0)
        sitl.stop()
    text = log_path.read_text()
    assert rc == 0, text[-2000:]
    assert "Traceback" not in text
    check_sequence(m, text)
