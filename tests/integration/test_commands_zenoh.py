"""Ground-station commands end to end over zenoh on loopback: the ``command`` client against a
real ``ZenohTelemetry`` whose command handler is the service's adapter (``ServiceCommands``)
on an event loop of its own, applying each command to a real ``MissionLogic`` and publishing
its events, as the service's loop does. Every wait is bounded."""

from __future__ import annotations

import asyncio
import json
import queue
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from fplir_companion.cli.main import main as cli_main
from fplir_companion.files.config import CompanionConfig
from fplir_companion.mission.logic import Phase
from fplir_companion.service.commands import ServiceCommands
from fplir_companion.service.payloads import event_payload
from fplir_companion.service.planning import service_params
from fplir_companion.telemetry.publisher import ZenohTelemetry
from tests.integration.test_zenoh_telemetry import client_session
from tests.integration.zenoh_helpers import free_endpoint, peer_config
from tests.unit.test_commands import PATH, Vehicle, flying, make_logic

pytestmark = [pytest.mark.integration, pytest.mark.timeout(60)]

VEHICLE = "cmd1"
CFG = CompanionConfig(vehicle_id=VEHICLE)


class ServiceLoop:
    """A service's loop, reduced to its commands: a thread running an event loop that applies
    every command to ``logic`` as it arrives and publishes the logic's events."""

    def __init__(self, tel: ZenohTelemetry, vehicle: Vehicle) -> None:
        self.tel = tel
        self.vehicle = vehicle
        self.ready = threading.Event()
        self.stop = threading.Event()
        self.applied: queue.Queue[Any] = queue.Queue()
        self.thread = threading.Thread(target=lambda: asyncio.run(self._main()), daemon=True)
        self.thread.start()
        assert self.ready.wait(5.0)

    async def _main(self) -> None:
        commands = ServiceCommands(CFG, (), asyncio.get_running_loop())
        self.tel.set_command_handler(commands.handler)
        self.ready.set()
        logic = self.vehicle.logic
        while not self.stop.is_set():
            try:
                async with asyncio.timeout(0.1):
                    await commands.arrived.wait()
            except TimeoutError:
                continue
            applied = commands.apply(logic, self.vehicle.t_s)
            if applied.setpoint is not None:
                self.vehicle.apply(applied.setpoint)
            for ev in logic.take_events():
                self.tel.publish_event(event_payload(self.vehicle.t_s, ev.t_s, ev.event, ev.detail))
            self.applied.put(applied)
        self.tel.set_command_handler(None)

    def close(self) -> None:
        self.stop.set()
        self.thread.join(5.0)


@pytest.fixture
def endpoint() -> str:
    return free_endpoint()


@pytest.fixture
def vehicle() -> Vehicle:
    logic = make_logic(params=service_params(CFG, None, None), safety=CFG.safety)
    return flying(PATH.waypoints_ned_m[0], logic=logic)


@pytest.fixture
def service(endpoint: str, vehicle: Vehicle) -> Iterator[ServiceLoop]:
    tel = ZenohTelemetry.open(peer_config(endpoint), VEHICLE)
    svc = ServiceLoop(tel, vehicle)
    yield svc
    svc.close()
    tel.close()


def command(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    rc = cli_main(["command", *argv])
    out = capsys.readouterr()
    return rc, out.out, out.err


def test_pause_is_accepted_held_and_told_as_an_event_naming_the_operator(
    service: ServiceLoop, endpoint: str, vehicle: Vehicle, capsys: pytest.CaptureFixture[str]
) -> None:
    events: queue.Queue[dict[str, Any]] = queue.Queue()
    session = client_session(endpoint)
    try:
        session.declare_subscriber(
            f"fplir/{VEHICLE}/events", lambda s: events.put(json.loads(s.payload.to_bytes()))
        )
        rc, out, err = command(
            ["pause", "--vehicle", VEHICLE, "--connect", endpoint, "--operator", "alice"], capsys
        )
        assert (rc, err) == (0, "")
        assert out.startswith(f"{VEHICLE}: pause: ok: holding at NED (")
        assert vehicle.logic.paused and vehicle.logic.phase == Phase.FOLLOW
        got: list[dict[str, Any]] = []
        while not any(e["event"] == "command" for e in got):
            got.append(events.get(timeout=5.0))
        (cmd,) = [e for e in got if e["event"] == "command"]
        assert cmd["detail"].startswith("pause by alice: accepted: holding at NED (")
        assert cmd["vehicle_id"] == VEHICLE
    finally:
        session.close()


def test_a_refusal_is_printed_with_its_reason_and_exit_1(
    service: ServiceLoop, endpoint: str, vehicle: Vehicle, capsys: pytest.CaptureFixture[str]
) -> None:
    rc, out, _ = command(["resume", "--vehicle", VEHICLE, "--connect", endpoint], capsys)
    assert (rc, out) == (1, f"{VEHICLE}: resume: refused: not paused\n")


def test_a_new_path_too_far_is_refused_and_one_that_joins_is_flown(
    service: ServiceLoop,
    endpoint: str,
    vehicle: Vehicle,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    far = tmp_path / "far.toml"
    far.write_text(
        'name = "far"\n[[waypoint]]\nnorth_m = 60.0\neast_m = 0.0\ndown_m = -2.0\n'
        "[[waypoint]]\nnorth_m = 70.0\neast_m = 0.0\ndown_m = -2.0\n"
    )
    rc, out, _ = command(["path", str(far), "--vehicle", VEHICLE, "--connect", endpoint], capsys)
    assert rc == 1
    assert out.startswith(f"{VEHICLE}: path: refused: path far: ")
    assert "beyond safety.max_join_distance_m = 30 m" in out
    assert vehicle.logic.path is PATH
    near = tmp_path / "near.toml"
    near.write_text(
        'name = "near"\n[[waypoint]]\nnorth_m = 3.0\neast_m = 1.0\ndown_m = -2.0\n'
        "[[waypoint]]\nnorth_m = 3.0\neast_m = 6.0\ndown_m = -2.0\n"
    )
    rc, out, _ = command(["path", str(near), "--vehicle", VEHICLE, "--connect", endpoint], capsys)
    assert rc == 0, out
    assert out.startswith(f"{VEHICLE}: path: ok: path near: ")
    assert vehicle.logic.path.name == "near" and vehicle.logic.phase == Phase.JOIN


def test_no_vehicle_answering_is_one_line_and_exit_1(
    service: ServiceLoop, endpoint: str, capsys: pytest.CaptureFixture[str]
) -> None:
    rc, out, err = command(
        ["abort", "--vehicle", "other", "--connect", endpoint, "--timeout", "0.5"], capsys
    )
    assert (rc, out) == (1, "")
    assert err == (
        f"fplir-companion: no vehicle on {endpoint}: no answer from other to abort within 0.5 s\n"
    )


def test_nothing_listening_is_one_line_and_exit_1(capsys: pytest.CaptureFixture[str]) -> None:
    endpoint = free_endpoint()
    rc, out, err = command(
        ["abort", "--vehicle", VEHICLE, "--connect", endpoint, "--timeout", "0.5"], capsys
    )
    assert (rc, out) == (1, "")
    assert err == (
        f"fplir-companion: no session on {endpoint} (nothing listening, or not letting this "
        f"station in): no answer from {VEHICLE} to abort within 0.5 s\n"
    )


def test_a_vehicle_without_a_handler_refuses(
    endpoint: str, capsys: pytest.CaptureFixture[str]
) -> None:
    tel = ZenohTelemetry.open(peer_config(endpoint), VEHICLE)
    try:
        rc, out, _ = command(["abort", "--vehicle", VEHICLE, "--connect", endpoint], capsys)
    finally:
        tel.close()
    assert (rc, out) == (1, f"{VEHICLE}: abort: refused: this vehicle takes no commands now\n")
