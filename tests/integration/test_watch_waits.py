"""Nothing listening yet: ``watch`` waits for the vehicles, the publisher logs the missing router.

A ground station and a vehicle are often started before their router (or the ground station
before the vehicle). ``watch`` then says once that it waits and keeps retrying until the first
vehicle appears (Ctrl-C: exit 0; ``--once``: exit 1 after ``--timeout``); a service whose
router is down keeps flying and logs it once per 10 s of its clock, never once per retry.

All on 127.0.0.1, ports chosen free at run time, every wait bounded and on a state (a line
printed, a vehicle in the table, a count of attempts), every process ended in ``finally``.
"""

from __future__ import annotations

import json
import logging
import os
import queue
import re
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from typing import IO, Any

import pytest

from fplir_companion.files.config import ZenohConfig
from fplir_companion.telemetry.publisher import QueueOptions, ZenohTelemetry
from tests.integration.waits import wait_until_blocking
from tests.integration.zenoh_helpers import free_endpoint, peer_config, publish_until

pytestmark = [pytest.mark.integration, pytest.mark.timeout(90)]

VEHICLE = "late1"
STATE = {
    "pos_ned_m": [0.1, 5.0, -2.0],
    "vel_ned_m_s": [0.3, 0.4, 0.0],
    "attitude_rad": [0.0, 0.0, 0.0],
    "mode": "GUIDED",
    "armed": True,
    "phase": "WAIT_HANDOVER",
}
#: Published from 1: the vehicle is on the path's second segment.
GUIDANCE = {"segment": 2, "d_e_m": 0.04, "h_e_m": -0.01, "proj_ned_m": [0.1, 5.0, -2.0]}


class Lines:
    """The lines a child writes on one stream, read by a thread, for bounded waits."""

    def __init__(self, stream: IO[str]) -> None:
        self._q: queue.Queue[str] = queue.Queue()
        self.seen: list[str] = []
        self._thread = threading.Thread(target=self._read, args=(stream,), daemon=True)
        self._thread.start()

    def _read(self, stream: IO[str]) -> None:
        for line in stream:
            self._q.put(line.rstrip("\n"))

    def _drain(self) -> None:
        while True:
            try:
                self.seen.append(self._q.get_nowait())
            except queue.Empty:
                return

    def all(self) -> list[str]:
        self._drain()
        return list(self.seen)

    def wait_for(self, pattern: str, timeout_s: float) -> str:
        def found() -> str | None:
            return next((line for line in self.all() if re.search(pattern, line)), None)

        line = wait_until_blocking(found, timeout_s, f"a line matching {pattern!r}")
        return line

    def join(self, timeout_s: float) -> None:
        self._thread.join(timeout_s)
        self._drain()


def watch(*args: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "fplir_companion", "watch", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=dict(os.environ, PYTHONUNBUFFERED="1"),
    )


def end(proc: subprocess.Popen[str], *readers: Lines) -> None:
    """Kill the child if it still runs, let the readers see the end, close its pipes."""
    if proc.poll() is None:
        proc.kill()
    proc.wait(10.0)
    for r in readers:
        r.join(5.0)
    for stream in (proc.stdout, proc.stderr):
        if stream is not None:
            stream.close()


def peer_vehicle(endpoint: str) -> ZenohTelemetry:
    """A vehicle's telemetry in peer mode listening on ``endpoint`` (watch connects to it)."""
    return ZenohTelemetry.open(peer_config(endpoint), VEHICLE)


@pytest.fixture
def flying() -> Iterator[threading.Event]:
    """Set it to start a vehicle publishing; the thread ends with the test."""
    stop = threading.Event()
    yield stop
    stop.set()


# --- watch ---------------------------------------------------------------------------------


def test_watch_once_with_nothing_running_says_it_waits_and_exits_1_after_the_timeout() -> None:
    endpoint = free_endpoint()  # nothing listens there
    t0 = time.monotonic()
    proc = watch("--once", "--timeout", "3", "--connect", endpoint)
    try:
        out, err = proc.communicate(timeout=30.0)
    finally:
        end(proc)
    waited_s = time.monotonic() - t0
    assert proc.returncode == 1, err
    assert err.splitlines() == [f"waiting for vehicles on {endpoint} …"]
    assert out.splitlines()[-1] == "(no vehicle yet)"
    # It waited its whole --timeout, retrying, before giving up (a lower bound: no race).
    assert waited_s >= 3.0


def test_ctrl_c_while_watch_waits_for_the_connection_exits_0() -> None:
    endpoint = free_endpoint()  # nothing listens there
    proc = watch("--connect", endpoint)
    assert proc.stdout is not None and proc.stderr is not None
    out, err = Lines(proc.stdout), Lines(proc.stderr)
    try:
        err.wait_for("waiting for vehicles", 20.0)
        assert proc.poll() is None  # still retrying
        proc.send_signal(signal.SIGINT)
        rc = proc.wait(timeout=10.0)
    finally:
        end(proc, out, err)
    assert rc == 0
    assert err.all() == [f"waiting for vehicles on {endpoint} …"]  # no traceback
    assert out.all() == []  # no table before a connection


def test_watch_started_first_shows_the_vehicle_that_appears_and_ctrl_c_exits_0(
    flying: threading.Event,
) -> None:
    endpoint = free_endpoint()
    proc = watch("--connect", endpoint, "--json", "--refresh-hz", "10")
    assert proc.stdout is not None and proc.stderr is not None
    out, err = Lines(proc.stdout), Lines(proc.stderr)
    tel: ZenohTelemetry | None = None
    try:
        assert err.wait_for("waiting for vehicles", 20.0) == f"waiting for vehicles on {endpoint} …"
        assert proc.poll() is None  # waiting, not failed
        tel = peer_vehicle(endpoint)
        publish_until(tel, flying, STATE, GUIDANCE)

        def vehicle_row() -> dict[str, Any] | None:
            # Its token, state and guidance travel separately: wait until all three are in.
            for line in reversed(out.all()):
                row = json.loads(line)["vehicles"].get(VEHICLE)
                if row is None or not row["alive"]:
                    continue
                if row["samples"]["state"] > 0 and row["samples"]["guidance"] > 0:
                    return dict(row)
            return None

        row = wait_until_blocking(vehicle_row, 30.0, "the vehicle in watch's table")
        assert (row["alive"], row["phase"], row["mode"], row["segment"]) == (
            True,
            "WAIT_HANDOVER",
            "GUIDED",
            2,
        )
        proc.send_signal(signal.SIGINT)
        rc = proc.wait(timeout=10.0)
    finally:
        flying.set()
        end(proc, out, err)
        if tel is not None:
            tel.close()
    assert rc == 0
    # Said once, however long it waited; no traceback from the Ctrl-C.
    assert err.all() == [f"waiting for vehicles on {endpoint} …"]


def test_watch_once_started_first_reports_the_vehicle_when_it_appears(
    flying: threading.Event,
) -> None:
    endpoint = free_endpoint()
    proc = watch("--once", "--json", "--timeout", "40", "--connect", endpoint)
    assert proc.stdout is not None and proc.stderr is not None
    out, err = Lines(proc.stdout), Lines(proc.stderr)
    tel: ZenohTelemetry | None = None
    try:
        err.wait_for("waiting for vehicles", 20.0)
        tel = peer_vehicle(endpoint)
        publish_until(tel, flying, STATE, GUIDANCE)
        rc = proc.wait(timeout=60.0)
    finally:
        flying.set()
        end(proc, out, err)
        if tel is not None:
            tel.close()
    assert rc == 0, err.all()
    snap = json.loads(out.all()[-1])
    row = snap["vehicles"][VEHICLE]
    assert row["alive"] is True and row["samples"]["state"] > 0
    assert row["phase"] == "WAIT_HANDOVER"


# --- the publisher with its router down ------------------------------------------------------


class SteppingClock:
    """A clock that advances one second at every reading: one reading per connection attempt."""

    def __init__(self) -> None:
        self.readings = 0
        self._lock = threading.Lock()

    def __call__(self) -> float:
        with self._lock:
            self.readings += 1
            return float(self.readings - 1)


def test_router_down_in_client_mode_is_logged_once_per_10_s_of_the_loggers_clock(
    caplog: pytest.LogCaptureFixture,
) -> None:
    caplog.set_level(logging.INFO, logger="fplir_companion.telemetry.publisher")
    endpoint = free_endpoint()  # nothing listens there
    cfg = ZenohConfig(mode="client", listen=(), connect=(endpoint,), multicast_scouting=False)
    opts = QueueOptions(retry_initial_s=0.01, retry_max_s=0.01, close_timeout_s=1.0)
    clock = SteppingClock()
    tel = ZenohTelemetry.open(cfg, "ghost", opts, clock=clock)
    try:
        for i in range(50):
            tel.publish_state({"t_s": 0.1 * i, **STATE})  # the flight goes on meanwhile
        wait_until_blocking(lambda: tel.stats()["errors"] >= 35, 30.0, "35 connection attempts")
    finally:
        tel.close()
    attempts = tel.stats()["errors"]
    where = f"telemetry ghost: zenoh router at {endpoint} (client mode) unreachable"
    lines = [
        r.getMessage()
        for r in caplog.records
        if r.name == "fplir_companion.telemetry.publisher" and where in r.getMessage()
    ]
    print(f"{attempts} attempts, {len(lines)} log lines: {lines[:2]}")
    assert lines[0].startswith(f"{where}: retrying")
    repeated = [int(m.group(1)) for x in lines[1:] if (m := re.search(r" for (\d+) s: ", x))]
    # Attempt n read n - 1 s: a line at 0 s, then exactly one per 10 s of the clock.
    assert repeated == [10 * k for k in range(1, (attempts - 1) // 10 + 1)]
    assert len(lines) == 1 + len(repeated) and len(repeated) >= 3
    assert tel.stats()["connected"] == 0
