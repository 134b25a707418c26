"""MAVSDK (mavsdk.asyncio, as a ground station) flies the real ``fplir-sitl`` as ArduCopter."""

from __future__ import annotations

import asyncio
import math
from collections.abc import AsyncIterator, Callable
from pathlib import Path
from typing import Any, TypeVar

import pytest
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.offboard import OffboardAsync, VelocityNedYaw
from mavsdk.asyncio.plugins.telemetry import FlightMode, TelemetryAsync

from tests.integration.sitl_helpers import start_sitl

pytestmark = pytest.mark.integration
T = TypeVar("T")


async def first(gen: AsyncIterator[T], pred: Callable[[T], bool], timeout_s: float) -> T:
    """First item of a subscription satisfying ``pred``, within ``timeout_s`` (wall)."""

    async def scan() -> T:
        async for item in gen:
            if pred(item):
                return item
        raise AssertionError("subscription ended")

    try:
        return await asyncio.wait_for(scan(), timeout_s)
    finally:
        await gen.aclose()  # type: ignore[attr-defined]


async def test_mavsdk_discovers_arms_takes_off_flies_offboard_and_lands(tmp_path: Path) -> None:
    sitl = start_sitl(tmp_path, speedup=4.0)
    try:
        cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        async with Mavsdk(cfg) as mavsdk:
            await mavsdk.add_any_connection(f"tcpout://127.0.0.1:{sitl.tcp_port}")
            system = await mavsdk.first_autopilot(timeout_s=10.0)
            assert system is not None
            action, offboard = ActionAsync(system), OffboardAsync(system)
            tel = TelemetryAsync(system)
            await _fly(action, offboard, tel)
    finally:
        assert sitl.stop() == 0


async def _fly(action: Any, offboard: Any, tel: Any) -> None:
    pos = await first(tel.subscribe_position(), lambda p: True, 10.0)
    assert pos.latitude_deg == pytest.approx(-35.363261, abs=1e-6)
    assert pos.relative_altitude_m == pytest.approx(0.0, abs=0.01)
    att = await first(tel.subscribe_attitude_euler(), lambda a: True, 10.0)
    assert att.roll_deg == pytest.approx(0.0, abs=0.1)
    assert await first(tel.subscribe_armed(), lambda a: True, 10.0) is False

    await action.set_takeoff_altitude(3.0)
    await action.arm()
    await first(tel.subscribe_armed(), lambda a: a, 10.0)
    await action.takeoff()  # MAVSDK switches to GUIDED first on ArduPilot
    pos = await first(tel.subscribe_position(), lambda p: p.relative_altitude_m > 2.9, 20.0)
    await first(tel.subscribe_in_air(), lambda a: a, 10.0)

    await offboard.set_velocity_ned(VelocityNedYaw(1.0, 0.0, 0.0, 0.0))
    await offboard.start()
    mode = await first(tel.subscribe_flight_mode(), lambda m: True, 5.0)
    assert mode == FlightMode.OFFBOARD  # GUIDED, as MAVSDK names it
    vel = await first(
        tel.subscribe_position_velocity_ned(),
        lambda pv: abs(pv.velocity.north_m_s - 1.0) < 0.05 and pv.position.north_m > 1.0,
        20.0,
    )
    assert vel.velocity.east_m_s == pytest.approx(0.0, abs=0.05)
    await offboard.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 0.0))
    await first(
        tel.subscribe_position_velocity_ned(),
        lambda pv: math.hypot(pv.velocity.north_m_s, pv.velocity.east_m_s) < 0.05,
        20.0,
    )

    await action.land()
    await first(tel.subscribe_flight_mode(), lambda m: m == FlightMode.LAND, 5.0)
    await first(tel.subscribe_in_air(), lambda a: not a, 40.0)
    await first(tel.subscribe_armed(), lambda a: not a, 20.0)
    pos = await first(tel.subscribe_position(), lambda p: True, 5.0)
    assert pos.relative_altitude_m == pytest.approx(0.0, abs=0.01)
