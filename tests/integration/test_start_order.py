"""Start order: the service waits for an autopilot that boots after it, and owns its port.

A flight controller often boots after the onboard computer. The service must then wait as long
as it takes, feeding the systemd watchdog and saying so in its log every 10 s, and send READY=1
only once the autopilot answers; a ``udpin`` port that another process holds is a clear error,
not a link that silently shares the autopilot's datagrams.
"""

from __future__ import annotations

import asyncio
import logging
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from fplir_companion.errors import LinkError
from fplir_companion.files.config import parse_config
from fplir_companion.guidance.path import WaypointPath
from fplir_companion.mavlink.connection import open_link
from fplir_companion.service import loop as loop_mod
from fplir_companion.service.contracts import ServiceOptions
from fplir_companion.service.path_service import run_service
from fplir_companion.service.planning import service_params
from tests.integration.relay import LOOPBACK
from tests.integration.sitl_helpers import free_udp_port, start_sitl, write_path
from tests.integration.waits import wait_until

pytestmark = pytest.mark.integration

PATH = WaypointPath("start-order", ((0.0, 0.0, -2.0), (3.0, 0.0, -2.0)), speed_m_s=0.5)


class RecordingNotifier:
    """The systemd notifier's calls, in order."""

    def __init__(self) -> None:
        self.calls: list[tuple[str, str]] = []

    def ready(self) -> None:
        self.calls.append(("ready", ""))

    def status(self, text: str) -> None:
        self.calls.append(("status", text))

    watchdog_interval_s: float | None = None

    def watchdog(self) -> None:
        self.calls.append(("watchdog", ""))

    def extend_timeout(self, timeout_s: float) -> None:
        self.calls.append(("extend_timeout", f"{timeout_s:g}"))

    def stopping(self) -> None:
        self.calls.append(("stopping", ""))

    def count(self, kind: str) -> int:
        return sum(1 for k, _ in self.calls if k == kind)


async def test_the_service_waits_for_a_late_autopilot_and_is_ready_only_then(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    monkeypatch.setattr(loop_mod, "HEARTBEAT_LOG_PERIOD_S", 0.5)
    caplog.set_level(logging.INFO, logger="fplir_companion.service.loop")
    port = free_udp_port()
    url = f"udpin:{LOOPBACK}:{port}"
    cfg = parse_config({"mavlink": {"connection": url}, "zenoh": {"enabled": False}}, source="test")
    params = service_params(cfg, None, PATH.speed_m_s)
    ntf = RecordingNotifier()
    stop = asyncio.Event()
    task = asyncio.create_task(
        run_service(cfg, PATH, params, stop=stop, notifier=ntf, options=ServiceOptions())
    )
    sitl = None
    try:
        # No autopilot yet: waiting, the watchdog fed, not ready, and a log line per period.
        await wait_until(lambda: ntf.count("watchdog") >= 8, 10.0, "watchdog pings")
        await wait_until(
            lambda: (
                sum("waiting for the autopilot heartbeat" in r.message for r in caplog.records) >= 3
            ),
            10.0,
            "the first waiting log line and two periodic ones",
        )
        assert not task.done()
        assert ntf.count("ready") == 0
        assert ("status", f"waiting for the autopilot heartbeat on {url}") in ntf.calls
        lines = [r.message for r in caplog.records if "waiting for the autopilot" in r.message]
        assert lines[0] == f"waiting for the autopilot heartbeat on {url}"
        assert lines[1].startswith(f"waiting for the autopilot heartbeat on {url}, ")
        assert lines[1].endswith(" s")
        # The autopilot boots: READY=1.
        sitl = start_sitl(tmp_path, udp_ports=[port])
        await wait_until(lambda: ntf.count("ready") == 1, 20.0, "READY=1 once the SITL answers")
        first_ready = ntf.calls.index(("ready", ""))
        assert ntf.count("watchdog") >= 8
        assert all(k != "ready" for k, _ in ntf.calls[:first_ready])
    finally:
        stop.set()
        report = await asyncio.wait_for(task, 15.0)
        if sitl is not None:
            sitl.stop()
    assert report.failsafes == []


async def test_a_stop_while_waiting_for_the_autopilot_returns_at_once() -> None:
    cfg = parse_config(
        {"mavlink": {"connection": f"udpin:{LOOPBACK}:{free_udp_port()}"}}, source="test"
    )
    params = service_params(cfg, None, PATH.speed_m_s)
    ntf = RecordingNotifier()
    stop = asyncio.Event()
    task = asyncio.create_task(run_service(cfg, PATH, params, stop=stop, notifier=ntf))
    await wait_until(lambda: ntf.count("watchdog") >= 2, 10.0, "the wait to begin")
    stop.set()
    report = await asyncio.wait_for(task, 5.0)
    assert not report.completed and report.setpoints_sent == 0
    assert ntf.count("ready") == 0


async def test_a_udpin_port_held_by_another_socket_is_refused() -> None:
    # Held as pymavlink holds a udpin port (SO_REUSEADDR), which Linux would let us share.
    holder = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    holder.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    holder.bind((LOOPBACK, 0))
    port = holder.getsockname()[1]
    try:
        with pytest.raises(LinkError, match=rf"UDP port {port} is already bound by another"):
            async with open_link(f"udpin:{LOOPBACK}:{port}"):
                pass
    finally:
        holder.close()
    # And a link that holds its port keeps it to itself: a second one is refused.
    url = f"udpin:{LOOPBACK}:{free_udp_port()}"
    async with open_link(url):
        with pytest.raises(LinkError, match="already bound by another process"):
            async with open_link(url):
                pass
        late = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        late.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        with pytest.raises(OSError, match="Address already in use"):
            late.bind((LOOPBACK, int(url.rsplit(":", 1)[1])))
        late.close()


def run_cli(tmp_path: Path, *args: str) -> tuple[subprocess.Popen[str], Path]:
    """``fplir-companion run`` as a process; its stderr (the log) goes to a file."""
    path_file = write_path(tmp_path, PATH.waypoints_ned_m, 0.5)
    cfg_file = tmp_path / "companion.toml"
    cfg_file.write_text(
        f'[mission]\npath = "{path_file.name}"\n[zenoh]\nenabled = false\n', encoding="utf-8"
    )
    err_path = tmp_path / "stderr.log"
    with open(err_path, "w", encoding="utf-8") as err:
        proc = subprocess.Popen(
            [sys.executable, "-m", "fplir_companion", "run", "--config", str(cfg_file), *args],
            stdout=subprocess.DEVNULL,
            stderr=err,
            text=True,
        )
    return proc, err_path


def finish(proc: subprocess.Popen[str], timeout_s: float) -> int:
    try:
        return proc.wait(timeout_s)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10.0)


def test_run_on_a_taken_port_exits_2_with_one_line(tmp_path: Path) -> None:
    holder = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    holder.bind((LOOPBACK, 0))
    port = holder.getsockname()[1]
    try:
        proc, err_path = run_cli(tmp_path, "--connection", f"udpin:{LOOPBACK}:{port}")
        rc = finish(proc, 30.0)
    finally:
        holder.close()
    err = err_path.read_text(encoding="utf-8")
    assert rc == 2, err
    # One line says what is wrong; the service's INFO log lines of its start may precede it.
    lines = [ln for ln in err.strip().splitlines() if " INFO " not in ln]
    assert len(lines) == 1, err
    assert f"udpin:{LOOPBACK}:{port}" in lines[0]
    assert "already bound by another process" in lines[0]


def test_run_waiting_for_the_autopilot_exits_0_on_sigterm(tmp_path: Path) -> None:
    url = f"udpin:{LOOPBACK}:{free_udp_port()}"
    proc, err_path = run_cli(tmp_path, "--connection", url)
    try:
        deadline = time.monotonic() + 20.0
        while f"waiting for the autopilot heartbeat on {url}" not in err_path.read_text():
            assert proc.poll() is None, err_path.read_text()
            assert time.monotonic() < deadline, "no waiting line within 20 s"
            time.sleep(0.05)
        proc.send_signal(signal.SIGTERM)
        rc = finish(proc, 10.0)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10.0)
    err = err_path.read_text(encoding="utf-8")
    assert rc == 0, err
    assert "Traceback" not in err
