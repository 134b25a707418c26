"""Positions cut on the line as in the air: a landing, a walk and a lift-off of the short work
cycle, each with the autopilot -> service traffic dropped for 3 s of vehicle time.

``fplir-sitl --conductors`` plays the robot; a ``UdpRelay`` between it and ``run_cycle``
forwards and records every message, and records what the cut drops (the SITL's own positions,
its view of the vehicle). The stale-telemetry rule measures the age of the last position on
the service's own clock (``mission.stale``), which is the vehicle's only at 1x: so the SITL
runs at 1x, and every time below is vehicle time: a message sent at wall time ``w`` (the
kernel's receive time at the relay, ``Record.sent_s``: its sender's send time on loopback)
is at the vehicle time of the SITL's latest position sent before it plus ``w`` less that
position's send time. The last position the service was given counts from when the relay
forwarded it (``Record.t_s``, taken just after its ``sendto``).

Asserted per cut: no descending (landing), walking or climbing (lift-off) command later than
``safety.telemetry_timeout_s`` after the last position the service was given; the wheels
commanded to 0 on the walk; the vehicle at rest by the end of the cut (the SITL's positions);
and the cycle completes after the traffic returns. The SITL plays ArduCopter, so every wheel
command is an RC override of ``[mission] walk_rc_channel`` (9) alone: its pulse
``round(1500 + 400 cmd)`` µs, the walk's 1900 (0.5 m/s, the maximum; less in its last
metres), a stop's 1500.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any

import pytest

from fplir_companion.files.config import load_config
from fplir_companion.files.pathfile import config_dir
from fplir_companion.mavlink import constants as c
from fplir_companion.mission.plan import PlannedFlight
from fplir_companion.mission.wheels import walk_cmd_from_pwm, walk_pwm_us
from fplir_companion.service.contracts import ServiceOptions
from fplir_companion.service.cycle_runner import run_cycle
from fplir_companion.service.planning import plan_mission_file, service_params
from fplir_companion.sim.flights import flight_budget_s
from fplir_companion.sim.sitl_process import start_sitl
from tests.integration.relay import LOOPBACK, Record, UdpRelay
from tests.integration.sitl_helpers import free_udp_port
from tests.integration.waits import wait_until

pytestmark = pytest.mark.integration

SHORT = Path(__file__).parent / "data" / "short-cycle.toml"
CUT_S = 3.0
#: Motion thresholds of a setpoint or command (m/s, and the wheel command's fraction).
MOVING_M_S = 0.02
#: What the wire-to-vehicle time map may be off by (s): the SITL at 1x keeps its own pace
#: within that, and the relay's forward of the last position (the service's clock starts
#: there) is a thread's sendto on a loaded machine.
MAP_S = 0.03
#: At rest, by the end of the cut, along what was commanded (m/s): the descent or the climb,
#: the walk. (Horizontally in a landing the autopilot's own position hold swings the vehicle
#: back and forth at 0.1 m/s for seconds after a stop from 0.2 m/s: its controller, not a
#: command of ours.)
REST_M_S = 0.03
#: The wheels' stop goes out at the loop's first tick past the timeout: a setpoint period
#: (0.05 s) and the map's error after it.
STOP_WITHIN_S = 0.05 + 2 * MAP_S


class PhaseSink:
    """A telemetry sink that keeps the cycle's phase of the latest ``state``."""

    def __init__(self) -> None:
        self.phase = ""

    def publish_state(self, payload: dict[str, Any]) -> None:
        self.phase = str(payload.get("cycle_phase", ""))

    def publish_guidance(self, payload: dict[str, Any]) -> None:
        pass

    def publish_event(self, payload: dict[str, Any]) -> None:
        pass

    def set_status(self, status: dict[str, Any]) -> None:
        pass

    def set_plan(self, plan: dict[str, Any]) -> None:
        pass

    def set_command_handler(self, handler: Any) -> None:
        pass


class VehicleTime:
    """Wall time of the relay -> vehicle time, from every SITL position (delivered or not)."""

    def __init__(self, relay: UdpRelay) -> None:
        recs = relay.to_service("LOCAL_POSITION_NED") + relay.dropped("LOCAL_POSITION_NED")
        self.positions = sorted(recs, key=lambda r: r.sent_s)

    def at(self, wall_s: float) -> float:
        before = [r for r in self.positions if r.sent_s <= wall_s]
        last = before[-1]
        return float(last.msg.time_boot_ms) / 1000.0 + (wall_s - last.sent_s)


#: ``[mission] walk_rc_channel`` of the shipped config.
WALK_CHANNEL = 9


def wheel_commands(relay: UdpRelay) -> list[Record]:
    """The service's wheel commands: RC overrides (the SITL plays ArduCopter)."""
    return relay.to_sitl("RC_CHANNELS_OVERRIDE")


def channels(r: Record) -> list[int]:
    return [int(getattr(r.msg, f"chan{i}_raw")) for i in range(1, 19)]


def wheel_cmd(r: Record) -> float:
    """The wheel command an override's pulse is (what the motor controller reads)."""
    return walk_cmd_from_pwm(channels(r)[WALK_CHANNEL - 1])


async def cut(relay: UdpRelay, task: asyncio.Task[Any]) -> tuple[float, float]:
    """Drop SITL -> service traffic for ``CUT_S`` of the SITL's time; the wall times of the
    last position delivered and of the traffic's return."""
    last = relay.to_service("LOCAL_POSITION_NED")[-1]
    relay.cut_to_service.set()
    try:
        end_ms = last.msg.time_boot_ms + round(CUT_S * 1000.0)

        def over() -> bool:
            dropped = relay.dropped("LOCAL_POSITION_NED")
            return bool(dropped) and dropped[-1].msg.time_boot_ms >= end_ms

        await wait_until(over, 3.0 * CUT_S + 5.0, f"{CUT_S:g} s of vehicle time cut", task)
    finally:
        back = time.monotonic()
        relay.cut_to_service.clear()
    return last.t_s, back


@pytest.mark.timeout(420)
async def test_stale_positions_stop_landing_walking_and_climbing_and_the_cycle_completes() -> None:
    cfg = load_config(config_dir() / "companion.toml")
    port = free_udp_port()
    cfg = replace(
        cfg,
        zenoh=replace(cfg.zenoh, enabled=False),
        mavlink=replace(cfg.mavlink, connection=f"udpin:{LOOPBACK}:{port}"),
    )
    timeout_s = cfg.safety.telemetry_timeout_s
    mission, plan = plan_mission_file(cfg, SHORT)
    obstacles = (*mission.obstacles.conductors, *mission.obstacles.towers)
    per_flight_s = max(
        flight_budget_s(s.path, service_params(cfg, None, s.path.speed_m_s), 1.0)
        for s in plan
        if isinstance(s, PlannedFlight)
    )
    stop = asyncio.Event()
    sink = PhaseSink()
    cuts: dict[str, tuple[float, float]] = {}
    with UdpRelay(port) as relay:
        sitl = start_sitl(
            speedup=1.0,
            start_ned_m=mission.start_ned_m,
            conductors=SHORT.parent / mission.conductors_file,
            udp_ports=[relay.in_port],
        )
        task = asyncio.create_task(
            run_cycle(
                cfg,
                plan,
                obstacles,
                stop=stop,
                telemetry=sink,
                options=ServiceOptions(
                    mission_timeout_s=per_flight_s,
                    heartbeat_timeout_s=30.0,
                    model="sitl",
                    stop_handover="request",
                ),
            )
        )
        try:

            def sending(phase: str, moving: Callable[[Any], bool]) -> Callable[[], bool]:
                def cond() -> bool:
                    sps = relay.setpoints()
                    return sink.phase == phase and bool(sps) and moving(sps[-1].msg)

                return cond

            await wait_until(
                sending("LAND", lambda m: m.vz > MOVING_M_S), 120.0, "the landing's descent", task
            )
            cuts["LAND"] = await cut(relay, task)

            def walking() -> bool:
                # The walk's override in force (none is acknowledged): the SITL walks.
                cmds = wheel_commands(relay)
                seen = relay.to_service("LOCAL_POSITION_NED")
                return (
                    sink.phase == "WALK"
                    and bool(cmds)
                    and wheel_cmd(cmds[-1]) > MOVING_M_S
                    and bool(seen)
                    and math.hypot(seen[-1].msg.vx, seen[-1].msg.vy) > MOVING_M_S
                )

            await wait_until(walking, 120.0, "the walk under way", task)
            cuts["WALK"] = await cut(relay, task)
            await wait_until(
                sending("LIFT_OFF", lambda m: m.vz < -MOVING_M_S), 120.0, "the climb", task
            )
            cuts["LIFT_OFF"] = await cut(relay, task)
            report = await asyncio.wait_for(asyncio.shield(task), 180.0)
        finally:
            stop.set()
            if not task.done():
                with contextlib.suppress(BaseException):
                    await asyncio.wait_for(task, 15.0)
            sitl.stop()

    vt = VehicleTime(relay)
    sps = relay.setpoints()
    wheels = wheel_commands(relay)
    for phase, (last_w, back_w) in cuts.items():
        t_last = vt.at(last_w)
        t_back = vt.at(back_w)
        limit = t_last + timeout_s + MAP_S

        def late(recs: list[Record], limit: float = limit, back_w: float = back_w) -> list[Any]:
            return [r for r in recs if r.sent_s < back_w and vt.at(r.sent_s) > limit]

        moving = [
            r
            for r in late(sps)
            if abs(r.msg.vx) + abs(r.msg.vy) + abs(r.msg.vz) > 1e-9  # every axis zero
        ]
        walk = [r for r in late(wheels) if wheel_cmd(r) != 0.0]
        during = [r for r in sps if last_w < r.sent_s < back_w]
        offsets = [(vt.at(r.sent_s) - t_last, r) for r in during]
        last_moving = max(
            (d for d, r in offsets if abs(r.msg.vx) + abs(r.msg.vy) + abs(r.msg.vz) > 1e-9),
            default=math.nan,
        )
        stop_at = min(
            (vt.at(r.sent_s) - t_last for r in wheels if last_w < r.sent_s < back_w),
            default=math.nan,
        )
        print(
            f"{phase}: cut {t_back - t_last:.2f} s of vehicle time, {len(during)} setpoints in "
            f"it, the last moving one {last_moving:.3f} s after the last position, the wheels' "
            f"stop {stop_at:.3f} s after it (telemetry_timeout_s {timeout_s:g} s)"
        )
        assert t_back - t_last >= CUT_S - 0.1
        assert moving == [], (
            f"{phase}: moving setpoints after the timeout",
            [(round(vt.at(r.sent_s) - t_last, 3), r.msg.vx, r.msg.vy, r.msg.vz) for r in during],
        )
        assert walk == [], f"{phase}: the wheels commanded after the timeout"
        # The SITL's view: the vehicle at rest at the end of the cut.
        seen = [r.msg for r in relay.dropped("LOCAL_POSITION_NED") if last_w < r.sent_s <= back_w]
        end = seen[-1]
        speed = abs(end.vz) if phase != "WALK" else (end.vx**2 + end.vy**2) ** 0.5
        print(f"  at the end of the cut: velocity NED ({end.vx:.3f}, {end.vy:.3f}, {end.vz:.3f})")
        assert speed < REST_M_S, f"{phase}: still moving at {speed:.3f} m/s at the end of the cut"
        if phase == "WALK":
            stops = [
                r
                for r in wheels
                if last_w < r.sent_s < back_w
                and channels(r)[WALK_CHANNEL - 1] == walk_pwm_us(0.0) == 1500
                and vt.at(r.sent_s) <= limit + STOP_WITHIN_S
            ]
            assert stops, "the wheels were not commanded to 0 on going stale"
        else:
            assert [r for r in during if vt.at(r.sent_s) > limit], (
                f"{phase}: no brake during the cut"
            )

    # Every wheel command: walk_rc_channel alone (chan1..8 UINT16_MAX and chan10..18 0 leave
    # ArduCopter's flight inputs and the rest as they are), the walk's full speed or a stop.
    actuator = [
        r for r in relay.to_sitl("COMMAND_LONG") if r.msg.command == c.MAV_CMD_DO_SET_ACTUATOR
    ]
    assert wheels and actuator == []
    for r in wheels:
        chans = channels(r)
        assert chans[:8] == [65535] * 8 and chans[9:] == [0] * 9, chans
        assert (r.msg.target_system, r.msg.target_component) == (1, 1)
    # Walking north at 0.5 m/s (1900 µs), slower in the walk's last metres, stops at neutral.
    pulses = {channels(r)[WALK_CHANNEL - 1] for r in wheels}
    assert min(pulses) == 1500 and max(pulses) == walk_pwm_us(1.0) == 1900, pulses
    assert report.wheel_refreshes > 0
    assert report.completed and report.phase == "DONE", report.failure
    assert report.collision == ""
    events = [e["event"] for e in report.events]
    assert events.count("telemetry_stale") == 3 and events.count("telemetry_fresh") == 3
