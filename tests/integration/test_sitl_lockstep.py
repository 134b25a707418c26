"""``fplir-sitl --lockstep`` over loopback: while a companion streams setpoints, each position
holds the simulation until the companion's setpoint for it comes back.

The test is the companion (pymavlink over TCP): it takes off in GUIDED, then answers every
LOCAL_POSITION_NED with a velocity setpoint only after a delay of ``DELAY_S`` of wall time,
longer than ten position periods at ``--speedup 10``. In lockstep the vehicle time between two
positions stays the stream's period however late the answer; paced by the wall clock
(no ``--lockstep``) it runs on by speed-up x delay. When the answers stop, the lockstep gives
up after its bound and simulates on.
"""

from __future__ import annotations

import itertools
import re
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from tests.integration.sitl_helpers import SitlHandle, start_sitl
from tests.integration.test_sitl_mavlink import VEL_MASK, connect, local, set_target, take_off

pytestmark = pytest.mark.integration

SPEEDUP = 10.0
#: The companion's late answer (s of wall time): 0.05 s is 0.5 s of vehicle time at x10, ten
#: periods of the 20 Hz position stream.
DELAY_S = 0.05
#: The position stream the test asks for (s of vehicle time between two positions).
PERIOD_S = 0.05


@pytest.fixture(params=[True, False], ids=["lockstep", "paced"])
def sitl(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[tuple[SitlHandle, bool]]:
    lockstep: bool = request.param
    h = start_sitl(tmp_path, speedup=SPEEDUP, extra_args=["--lockstep"] if lockstep else [])
    yield h, lockstep
    assert h.stop() == 0
    stopped = h.last_lines[-1]
    if lockstep:
        # The late answers never timed out (0.05 s < 0.25 s); the answers that stopped did,
        # once: no position waits again until a setpoint comes (a busy companion is not held
        # one bound per position until GUID_TIMEOUT).
        m = re.fullmatch(r"fplir-sitl stopped \(lockstep: (\d+) holds, (\d+) timed out\)", stopped)
        assert m is not None, stopped
        assert int(m[1]) >= 20 and int(m[2]) == 1, stopped
    else:
        assert stopped == "fplir-sitl stopped"


def _answer_late(conn: Any, n: int) -> list[float]:
    """Answer ``n`` positions, each after ``DELAY_S``; the vehicle times of the positions
    answered (s)."""
    times = []
    for _ in range(n):
        m = local(conn)
        times.append(m.time_boot_ms / 1000.0)
        time.sleep(DELAY_S)  # the late companion under test, not a wait for the vehicle
        # The newest position, not the one queued behind a late answer: the lockstep holds
        # at most one in flight.
        while (newer := conn.recv_match(type="LOCAL_POSITION_NED", blocking=False)) is not None:
            times.append(newer.time_boot_ms / 1000.0)
        set_target(conn, 1, VEL_MASK, vel=(0.2, 0.0, 0.0))
    return times


def test_positions_wait_for_the_setpoint_in_lockstep_and_not_when_paced(
    sitl: tuple[SitlHandle, bool],
) -> None:
    h, lockstep = sitl
    conn = connect(h)
    try:
        conn.mav.command_long_send(1, 1, 511, 0, 32, PERIOD_S * 1e6, 0, 0, 0, 0, 0)
        take_off(conn, 2.0)
        set_target(conn, 1, VEL_MASK, vel=(0.2, 0.0, 0.0))  # the stream starts
        times = _answer_late(conn, 20)
        steps = [b - a for a, b in itertools.pairwise(times[5:])]
        if lockstep:
            # One position in flight at a time: each the stream's period after the last.
            assert steps and max(steps) <= PERIOD_S + 0.0011, steps
        else:
            # Paced: the vehicle flies on while the answer is late (x10: ~0.5 s per answer).
            span_s = times[-1] - times[5]
            assert span_s >= 14 * SPEEDUP * DELAY_S * 0.8, (span_s, steps)
        # The answers stop: lockstep gives up after its bound, and the vehicle time goes on.
        first = local(conn).time_boot_ms / 1000.0
        deadline = time.monotonic() + 15.0
        last = first
        while last - first < 2.0 and time.monotonic() < deadline:
            last = local(conn).time_boot_ms / 1000.0
        assert last - first >= 2.0, (first, last)
    finally:
        conn.close()
