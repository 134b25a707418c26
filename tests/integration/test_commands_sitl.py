"""An abort and a pause from the ground during a real flight: ``fplir-sitl`` on loopback, the
path service in-process (auto_start, zenoh on a free port), the ``command`` client in a thread.

The service takes the commands on its own loop (``service.commands``, applied by the path
step): the test only listens, to the vehicle's positions and modes on the link and to the
``command`` events the service publishes (their vehicle time is when each was applied). Every
wait is bounded, on vehicle state.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
from dataclasses import replace
from pathlib import Path
from typing import Any

import pytest

from fplir_companion.cli.main import main as cli_main
from fplir_companion.files.config import parse_config
from fplir_companion.mavlink import constants as c
from fplir_companion.mavlink.messages import Heartbeat, LocalPosition
from fplir_companion.mission.logic import Phase
from fplir_companion.service.contracts import ServiceOptions
from fplir_companion.service.link import open_service_link
from fplir_companion.service.notify import SystemdNotifier
from fplir_companion.service.path_service import PathService
from fplir_companion.service.planning import service_params
from fplir_companion.telemetry.publisher import ZenohTelemetry
from tests.integration import sitl_helpers
from tests.integration.sitl_helpers import free_udp_port, start_sitl
from tests.integration.waits import wait_until
from tests.integration.zenoh_helpers import free_endpoint, peer_config

pytestmark = [pytest.mark.integration, pytest.mark.timeout(120)]

HEIGHT_M = 2.0
SPEED_M_S = 0.5
#: One long leg: room to pause and abort on it.
WAYPOINTS = ((0.0, 0.0, -HEIGHT_M), (12.0, 0.0, -HEIGHT_M))
#: Braking: this much vehicle time after the abort is applied, the vehicle is slower than at the
#: abort (by 0.02 m/s: the SITL's velocity loop answers the brake after about 0.15 s).
BRAKE_WITHIN_S = 0.3


def speed(lp: LocalPosition) -> float:
    return math.sqrt(sum(v * v for v in lp.vel_ned_m_s))


async def command(argv: list[str]) -> int:
    """``fplir-companion command ...`` in a thread (it blocks while it waits for the answer)."""
    return await asyncio.to_thread(cli_main, ["command", *argv])


def test_abort_brakes_within_0_3_s_of_vehicle_time_then_loiter_and_pause_holds(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    udp = free_udp_port()
    sitl = start_sitl(tmp_path, speedup=1.0, udp_ports=[udp])
    endpoint = free_endpoint()
    figures: list[str] = []
    try:
        asyncio.run(_fly(tmp_path, udp, endpoint, figures))
    finally:
        sitl.stop()
    with capsys.disabled():
        print("\n" + "\n".join(figures))
    out = [line for line in capsys.readouterr().out.splitlines() if line.startswith("cmd1: ")]
    assert len(out) == 3
    assert out[0].startswith("cmd1: pause: ok: holding at NED (")
    assert out[1] == "cmd1: resume: ok: going on on segment 1"
    assert out[2] == "cmd1: abort: ok: braking, then the hold mode"


async def _fly(tmp_path: Path, udp: int, endpoint: str, figures: list[str]) -> None:
    cfg = parse_config(
        {
            "vehicle_id": "cmd1",
            "mavlink": {"connection": f"udpin:127.0.0.1:{udp}"},
            "mission": {"auto_start": True, "takeoff_altitude_m": HEIGHT_M},
            "zenoh": {"enabled": False},
        },
        source="test",
    )
    path_file = sitl_helpers.write_path(tmp_path, WAYPOINTS, SPEED_M_S, "commands")
    from fplir_companion.files.pathfile import load_path

    path = load_path(path_file)
    params = service_params(cfg, None, path.speed_m_s)
    tel = EventTap(ZenohTelemetry.open(peer_config(endpoint), cfg.vehicle_id))
    stop = asyncio.Event()
    try:
        async with open_service_link(cfg, cfg.mavlink.connection) as link:
            svc = PathService(
                cfg,
                path,
                params,
                link,
                stop,
                tel,
                SystemdNotifier(env={}),
                replace(ServiceOptions(), stop_handover="request", heartbeat_timeout_s=15.0),
                (),
            )
            task = asyncio.create_task(svc.run())
            try:
                await _commands(svc, tel, task, endpoint, figures)
            finally:
                stop.set()
                with contextlib.suppress(Exception):
                    await asyncio.wait_for(task, timeout=10.0)
    finally:
        tel.close()


class EventTap:
    """The service's telemetry, unchanged, keeping the ``command`` events it publishes."""

    def __init__(self, tel: ZenohTelemetry) -> None:
        self.tel = tel
        self.commands: list[dict[str, Any]] = []

    def publish_event(self, payload: dict[str, Any]) -> None:
        if payload.get("event") == "command":
            self.commands.append(dict(payload))
        self.tel.publish_event(payload)

    def __getattr__(self, name: str) -> Any:
        return getattr(self.tel, name)


async def _commands(
    svc: PathService,
    tel: EventTap,
    task: asyncio.Task[Any],
    endpoint: str,
    figures: list[str],
) -> None:
    await wait_until(
        lambda: svc.logic is not None and svc.logic.phase == Phase.FOLLOW, 60.0, "FOLLOW", task
    )
    logic = svc.logic
    assert logic is not None
    link = svc.link
    fl = link.flavour
    assert fl is not None
    positions: list[LocalPosition] = []
    modes: list[int] = []
    q = link.subscribe(maxsize=100_000)

    def applied_ms(word: str) -> int:
        """Vehicle time (ms) the service applied the last command ``word`` at."""
        ev = [e for e in tel.commands if f" {word} by " in f" {e['detail']}"][-1]
        return round(1000.0 * ev["t_s"])

    async def record() -> None:
        while True:
            msg = await q.get()
            if isinstance(msg, LocalPosition):
                positions.append(msg)
            elif isinstance(msg, Heartbeat):
                modes.append(msg.custom_mode)

    helpers = [asyncio.create_task(record())]
    try:
        # Along the leg at cruise speed first.
        await wait_until(
            lambda: positions and positions[-1].pos_ned_m[0] > 2.0 and speed(positions[-1]) > 0.4,
            30.0,
            "cruise along the leg",
            task,
        )
        base = ["--vehicle", "cmd1", "--connect", endpoint, "--operator", "ops"]
        assert await command(["pause", *base]) == 0
        await wait_until(lambda: tel.commands, 5.0, "the pause's event", task)
        t_pause_ms = applied_ms("pause")
        # Held: 5 s of vehicle time later, within 5 cm of where the pause was taken.
        at_pause = next(p for p in positions if p.time_boot_ms >= t_pause_ms)
        await wait_until(
            lambda: positions[-1].time_boot_ms >= t_pause_ms + 5000, 20.0, "5 s paused", task
        )
        held = [p for p in positions if p.time_boot_ms >= t_pause_ms + 3000]
        worst_m = max(math.dist(p.pos_ned_m, at_pause.pos_ned_m) for p in held)
        figures.append(
            f"pause: worst distance from the pause point 3-5 s after it: {worst_m:.3f} m"
        )
        assert worst_m < 0.05  # the goal: a pause holds within 5 cm
        assert logic.phase == Phase.FOLLOW and logic.streaming
        assert await command(["resume", *base]) == 0
        # Steady at the cruise speed again (not still accelerating): braking is then plain.
        await wait_until(
            lambda: (
                len(positions) > 10
                and all(abs(speed(p) - SPEED_M_S) < 0.02 for p in positions[-10:])
            ),
            20.0,
            "cruise again after resume",
            task,
        )
        n_before = len(tel.commands)
        assert await command(["abort", *base]) == 0
        await wait_until(lambda: len(tel.commands) > n_before, 5.0, "the abort's event", task)
        t_abort_ms = applied_ms("abort")
        assert logic.phase in (Phase.HOLD, Phase.WAIT_HANDOVER)
        v0 = speed(next(p for p in positions if p.time_boot_ms >= t_abort_ms))
        await wait_until(
            lambda: positions[-1].time_boot_ms >= t_abort_ms + 1000 * BRAKE_WITHIN_S,
            10.0,
            "0.3 s after the abort",
            task,
        )
        v1 = speed(
            next(p for p in positions if p.time_boot_ms >= t_abort_ms + 1000 * BRAKE_WITHIN_S)
        )
        figures.append(
            f"abort: speed {v0:.3f} m/s at the abort, {v1:.3f} m/s {BRAKE_WITHIN_S} s later"
        )
        assert v1 < v0 - 0.02
        await wait_until(lambda: modes and modes[-1] == c.COPTER_MODE_LOITER, 10.0, "LOITER", task)
        await wait_until(lambda: logic.phase == Phase.WAIT_HANDOVER, 5.0, "hand-back", task)
        await wait_until(lambda: speed(positions[-1]) < 0.05, 20.0, "stopped", task)
        assert modes[-1] == c.COPTER_MODE_LOITER  # nothing switched it back
    finally:
        for h in helpers:
            h.cancel()
        link.unsubscribe(q)
