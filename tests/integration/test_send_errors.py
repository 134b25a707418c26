"""A link that refuses sends never ends the service: 1000 setpoint sends failing with EAGAIN
(two of every three until then, spread over the flight) while the service flies a path in the
SITL; the flight completes and the service counts what did not go out. (Commands are not made
to fail here: a lost command is retried until acknowledged, a matter of the command path.)

The fault is injected where the operating system would raise it: the ``udpin`` socket's send
(``mavlink.transport.UdpServer.send``), below the link, which must handle it.
"""

from __future__ import annotations

import asyncio
import errno
from dataclasses import replace
from pathlib import Path

import pytest

from fplir_companion.files.config import CompanionConfig
from fplir_companion.files.pathfile import load_path
from fplir_companion.mavlink import transport
from fplir_companion.service.planning import service_params
from fplir_companion.sim.flights import fly_in_sitl
from tests.integration.sitl_helpers import write_path

pytestmark = [pytest.mark.integration, pytest.mark.timeout(180)]

INJECTED = 1000
SET_POSITION_TARGET_LOCAL_NED = 84


def _msgid(frame: bytes) -> int:
    """The message id of a MAVLink 2 (or 1) frame."""
    if frame[:1] == b"\xfd":
        return frame[7] | frame[8] << 8 | frame[9] << 16
    return frame[5]


#: A long L: about a minute of flight at 0.5 m/s, 20 setpoints a second (1500 sends make
#: 1000 failures).
WAYPOINTS = [(0.0, 0.0, -2.0), (15.0, 0.0, -2.0), (15.0, 15.0, -2.0)]


def test_1000_failed_sends_leave_the_service_flying_to_the_end(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    calls = {"sends": 0, "failed": 0}
    send = transport.UdpServer.send

    def flaky(self: transport.UdpServer, buf: bytes) -> None:
        if _msgid(buf) != SET_POSITION_TARGET_LOCAL_NED:
            send(self, buf)
            return
        calls["sends"] += 1
        if calls["failed"] < INJECTED and calls["sends"] % 3 != 0:
            calls["failed"] += 1
            raise BlockingIOError(errno.EAGAIN, "Resource temporarily unavailable")
        send(self, buf)

    monkeypatch.setattr(transport.UdpServer, "send", flaky)
    cfg = CompanionConfig()
    cfg = replace(cfg, zenoh=replace(cfg.zenoh, enabled=False))
    path = load_path(write_path(tmp_path, WAYPOINTS, 0.5, "long-l"))
    params = service_params(cfg, "improved", None)
    report = asyncio.run(fly_in_sitl(cfg, path, params, speedup=10.0))
    print(
        f"measured: {calls['failed']} of {calls['sends']} sends failed; "
        f"{report.setpoints_sent} setpoints went out, max error {report.summary['max_error_m']:.3f} m"
    )
    assert calls["failed"] == INJECTED
    assert report.completed and report.failsafes == []
    # Only what went out is counted as sent: at most the sends that were let through.
    assert 0 < report.setpoints_sent <= calls["sends"] - calls["failed"]
