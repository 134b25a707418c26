"""MAVSDK (mavsdk.asyncio, as a ground station) flies the real ``fplir-sitl`` as ArduCopter:
with its built-in autopilot (TCP), and with ``--autopilot ardupilot``, the real ArduCopter
firmware flying the same FPLIR physics (UDP: its MAVLink goes to the ``--out`` ports).

The ArduCopter case is skipped unless ``ARDUCOPTER_BIN`` names an ArduCopter SITL binary.
Every wait is on vehicle state (a MAVSDK subscription) with a wall-clock bound; ArduCopter's
EKF needs about 40 s of vehicle time before it may arm and fly GUIDED, so that case asks for
the streams a GCS asks for and waits for MAVSDK's ``is_armable`` and the EKF's position.
"""

from __future__ import annotations

import asyncio
import json
import math
from collections.abc import AsyncIterator, Callable
from pathlib import Path
from typing import Any, TypeVar

import pytest
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.mavlink_direct import MavlinkDirectAsync, MavlinkMessage
from mavsdk.asyncio.plugins.offboard import OffboardAsync, VelocityNedYaw
from mavsdk.asyncio.plugins.telemetry import FlightMode, TelemetryAsync

from fplir_companion.mavlink.groundstation import EKF_CONST_POS_MODE, EKF_POS_HORIZ_ABS
from fplir_companion.sim.ardupilot_binary import ARDUCOPTER_BIN_ENV, arducopter_from_env
from fplir_companion.sim.sitl_process import SitlProcess
from fplir_companion.sim.sitl_process import start_sitl as start_sitl_process
from tests.integration.sitl_helpers import free_udp_port, start_sitl

pytestmark = pytest.mark.integration
T = TypeVar("T")

#: --speedup of each autopilot: ArduCopter's EKF start takes 40 s of vehicle time.
SPEEDUP = {"builtin": 4.0, "ardupilot": 10.0}
#: Bound (wall s) on ArduCopter's start (its ready line) and on its EKF start (is_armable).
ARDUPILOT_READY_S = 90.0
ARMABLE_S = 60.0
#: How far the reported state on the ground may be from the true one. The built-in autopilot
#: reports the physics' state; ArduCopter its EKF's: measured (three runs) 0.0 m before the
#: take-off and -2.1 to -2.2 cm after landing, roll 0.08° on the ground.
GROUND_ALT_TOL_M = {"builtin": 0.01, "ardupilot": 0.04}
ROLL_TOL_DEG = {"builtin": 0.1, "ardupilot": 0.2}
MAV_CMD_SET_MESSAGE_INTERVAL = 511
#: Streams asked of ArduCopter (Hz): SYS_STATUS, ATTITUDE, GLOBAL_POSITION_INT,
#: LOCAL_POSITION_NED, EXTENDED_SYS_STATE, EKF_STATUS_REPORT.
STREAMS_HZ = {1: 2.0, 30: 10.0, 33: 10.0, 32: 10.0, 245: 2.0, 193: 2.0}

AUTOPILOTS = [
    "builtin",
    pytest.param(
        "ardupilot",
        marks=pytest.mark.skipif(
            arducopter_from_env() is None,
            reason=f"{ARDUCOPTER_BIN_ENV} is not set (point it at an ArduCopter SITL binary)",
        ),
    ),
]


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


def _start(tmp_path: Path, autopilot: str) -> tuple[SitlProcess, str]:
    """``fplir-sitl`` with ``autopilot``, and the MAVSDK URL to reach it."""
    if autopilot == "builtin":
        sitl = start_sitl(tmp_path, speedup=SPEEDUP[autopilot])
        return sitl, f"tcpout://127.0.0.1:{sitl.tcp_port}"
    ports = [free_udp_port(), free_udp_port()]
    sitl = start_sitl_process(
        speedup=SPEEDUP[autopilot],
        udp_ports=ports,
        extra_args=("--autopilot", "ardupilot"),
        ready_timeout_s=ARDUPILOT_READY_S,
    )
    return sitl, f"udpin://127.0.0.1:{ports[0]}"


@pytest.mark.parametrize("autopilot", AUTOPILOTS)
async def test_mavsdk_discovers_arms_takes_off_flies_offboard_and_lands(
    tmp_path: Path, autopilot: str
) -> None:
    sitl, url = _start(tmp_path, autopilot)
    try:
        cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        async with Mavsdk(cfg) as mavsdk:
            await mavsdk.add_any_connection(url)
            system = await mavsdk.first_autopilot(timeout_s=10.0)
            assert system is not None
            action, offboard = ActionAsync(system), OffboardAsync(system)
            tel = TelemetryAsync(system)
            if autopilot == "ardupilot":
                await _ask_streams(system, tel)
            await _fly(action, offboard, tel, autopilot)
    finally:
        assert sitl.stop(15.0) == 0


async def _ask_streams(system: Any, tel: Any) -> None:
    """What a GCS does on an ArduCopter telemetry port, which streams only what it is asked
    for: SYS_STATUS (MAVSDK's health and ``is_armable`` come from it) and the telemetry the
    test subscribes to, with SET_MESSAGE_INTERVAL (vehicle time)."""
    direct = MavlinkDirectAsync(system)
    for msg_id, rate_hz in STREAMS_HZ.items():
        fields = {
            "target_system": 1,
            "target_component": 1,
            "command": MAV_CMD_SET_MESSAGE_INTERVAL,
            "confirmation": 0,
            "param1": msg_id,
            "param2": 1e6 / rate_hz,
            "param3": 0,
            "param4": 0,
            "param5": 0,
            "param6": 0,
            "param7": 0,
        }
        msg = MavlinkMessage("COMMAND_LONG", 0, 0, 1, 1, json.dumps(fields))
        ack = await asyncio.wait_for(direct.send_command(msg), 10.0)
        assert json.loads(ack.fields_json)["result"] == 0, (msg_id, ack.fields_json)
    # GUIDED needs the EKF's absolute horizontal position, which it reports only in
    # EKF_STATUS_REPORT (MAVSDK's health flags come earlier): wait for it, as a GCS would.
    await first(
        direct.subscribe_message("EKF_STATUS_REPORT"),
        lambda m: _ekf_has_position(json.loads(m.fields_json)["flags"]),
        ARMABLE_S,
    )


def _ekf_has_position(flags: int) -> bool:
    return bool(flags & EKF_POS_HORIZ_ABS) and not flags & EKF_CONST_POS_MODE


async def _fly(action: Any, offboard: Any, tel: Any, autopilot: str = "builtin") -> None:
    alt_tol_m = GROUND_ALT_TOL_M[autopilot]
    if autopilot == "ardupilot":
        await first(tel.subscribe_health(), lambda h: h.is_armable, ARMABLE_S)
    pos = await first(tel.subscribe_position(), lambda p: True, 10.0)
    assert pos.latitude_deg == pytest.approx(-35.363261, abs=1e-6)
    assert pos.relative_altitude_m == pytest.approx(0.0, abs=alt_tol_m)
    att = await first(tel.subscribe_attitude_euler(), lambda a: True, 10.0)
    assert att.roll_deg == pytest.approx(0.0, abs=ROLL_TOL_DEG[autopilot])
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
    assert pos.relative_altitude_m == pytest.approx(0.0, abs=alt_tol_m)
