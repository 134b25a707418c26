"""The join against the built-in SITL: a pilot hands over off the path, as pilots do.

A pilot (pymavlink GCS on the SITL's TCP port) sets GUIDED, arms and takes off to 3 m at the
origin; the path is elsewhere. The service joins it and flies it, or refuses and holds when the
join is too long or would pass a conductor. What crossed the wire is recorded by a relay.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import re
from collections.abc import AsyncIterator, Sequence
from pathlib import Path

import pytest

from fplir_companion.files.config import parse_config
from fplir_companion.guidance.conductors import Conductor
from fplir_companion.guidance.metrics import following_error
from fplir_companion.guidance.path import WaypointPath
from fplir_companion.service.contracts import ServiceOptions, ServiceReport
from fplir_companion.service.path_service import run_service
from fplir_companion.service.planning import service_params
from tests.integration.relay import UdpRelay
from tests.integration.test_service_safety import (
    GUIDED,
    Pilot,
    is_zero,
    last_position,
    sitl_via_relay,
    wait_until,
)

pytestmark = pytest.mark.integration

TAKEOFF_M = 3.0
SPEED_M_S = 0.5


def lifted_l(east_m: float, down_m: float) -> WaypointPath:
    """An L: 4 m north, then 2 m east, starting at (0, east_m, down_m)."""
    return WaypointPath(
        "join-test",
        ((0.0, east_m, down_m), (4.0, east_m, down_m), (4.0, east_m + 2.0, down_m)),
        speed_m_s=SPEED_M_S,
    )


@contextlib.asynccontextmanager
async def handed_over(
    tmp_path: Path,
    path: WaypointPath,
    safety: dict[str, float],
    conductors: Sequence[Conductor] = (),
) -> AsyncIterator[tuple[asyncio.Task[ServiceReport], Pilot, UdpRelay]]:
    """The service (no auto_start) and a SITL; the pilot takes off to 3 m in GUIDED."""
    with sitl_via_relay(tmp_path, speedup=5) as (relay, sitl, port):
        cfg = parse_config(
            {
                "mavlink": {"connection": f"udpin:127.0.0.1:{port}"},
                "safety": safety,
                "zenoh": {"enabled": False},
            },
            source="test",
        )
        stop = asyncio.Event()
        params = service_params(cfg, None, path.speed_m_s)
        task = asyncio.create_task(
            run_service(
                cfg,
                path,
                params,
                stop=stop,
                conductors=conductors,
                options=ServiceOptions(exit_when_done=True, mission_timeout_s=60.0),
            )
        )
        pilot = await asyncio.to_thread(Pilot, sitl.tcp_url)
        try:
            await wait_until(lambda: relay.to_sitl("HEARTBEAT"), 10.0, "the service", task)
            await asyncio.to_thread(pilot.set_mode, GUIDED)
            await asyncio.to_thread(pilot.arm)
            await asyncio.to_thread(pilot.takeoff, TAKEOFF_M)
            yield task, pilot, relay
        finally:
            pilot.close()
            stop.set()
            await asyncio.wait_for(asyncio.shield(task), 15.0)


@pytest.mark.parametrize(
    ("path", "offset_m"),
    [
        (lifted_l(0.0, -2.0), 1.0),  # handed over 1 m above the first waypoint
        (lifted_l(5.0, -3.0), 5.0),  # 5 m west of it, at its height
    ],
    ids=["1m-above", "5m-beside"],
)
async def test_a_handover_off_the_path_is_joined_and_flown(
    tmp_path: Path, path: WaypointPath, offset_m: float
) -> None:
    async with handed_over(tmp_path, path, {}) as (task, _pilot, relay):
        report = await asyncio.wait_for(asyncio.shield(task), 90.0)
        positions = [r.msg for r in relay.to_service("LOCAL_POSITION_NED")]
        setpoints = relay.setpoints()
    assert report.completed, report.events
    assert report.failsafes == []
    events = {e["event"]: e["detail"] for e in report.events}
    started = events["join_started"]
    d0 = float(started.split(" m from the path")[0])
    assert d0 == pytest.approx(offset_m, abs=0.15)
    assert "joining segment 1 at NED (0.00" in started
    assert "joined" in events
    # Never faster than the path speed.
    assert max(math.sqrt(r.msg.vx**2 + r.msg.vy**2 + r.msg.vz**2) for r in setpoints) <= (
        SPEED_M_S + 1e-6
    )
    # The error falls from the hand-over distance (at most the take-off's own overshoot above
    # it: the vehicle is still climbing when it reports IN_AIR) and, past the first metre of the
    # path, stays below 0.15 m (the corner at the join point included).
    errors = [s.error_m for s in report.samples]
    assert errors[0] == pytest.approx(offset_m, abs=0.15)
    assert max(errors) <= errors[0] + 0.15
    on_path = [following_error(path, (p.x, p.y, p.z)).error_m for p in positions if p.x > 1.0]
    assert on_path and max(on_path) < 0.15
    # It ended at the last waypoint.
    end = path.waypoints_ned_m[-1]
    last = positions[-1]
    assert math.dist((last.x, last.y, last.z), end) < 0.2


async def test_a_join_beyond_the_limit_is_refused_and_held(tmp_path: Path) -> None:
    path = lifted_l(5.0, -3.0)
    async with handed_over(tmp_path, path, {"max_join_distance_m": 3.0}) as (task, _p, relay):

        def refused() -> bool:
            return any(is_zero(r) for r in relay.setpoints())

        await wait_until(refused, 30.0, "the brake of a refused join", task)
        p0 = last_position(relay)
        t0 = p0.time_boot_ms

        def two_seconds_later() -> bool:
            p = last_position(relay)
            return p is not None and p.time_boot_ms - t0 >= 2000

        await wait_until(two_seconds_later, 10.0, "2 s of vehicle time")
        p1 = last_position(relay)
        sent = relay.setpoints()
    # Only brakes, and it stayed where it was handed over.
    assert sent and all(is_zero(r) for r in sent)
    assert math.dist((p0.x, p0.y, p0.z), (p1.x, p1.y, p1.z)) < 0.3
    assert math.hypot(p1.x, p1.y) < 0.5
    report = task.result()
    assert report.failsafes == ["join_refused"]
    (why,) = [e["detail"] for e in report.events if e["event"] == "join_refused"]
    assert "beyond safety.max_join_distance_m = 3 m" in why


async def test_a_join_through_a_conductor_is_refused(tmp_path: Path) -> None:
    path = lifted_l(5.0, -3.0)
    # A conductor between the take-off point and the path, at the path's height.
    wire = Conductor("A1", ((-10.0, 2.5, -3.0), (10.0, 2.5, -3.0)))
    async with handed_over(tmp_path, path, {"min_clearance_m": 1.5}, [wire]) as (task, _p, relay):

        def braked() -> bool:
            return any(is_zero(r) for r in relay.setpoints())

        await wait_until(braked, 30.0, "the brake of a refused join", task)
        sent = relay.setpoints()
    assert sent and all(is_zero(r) for r in sent)
    report = task.result()
    assert report.failsafes == ["join_refused"]
    (why,) = [e["detail"] for e in report.events if e["event"] == "join_refused"]
    assert re.match(r"the join leg passes 0\.0\d m from conductor A1 at NED", why), why
