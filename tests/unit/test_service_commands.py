"""The service's side of the commands: a query from another thread onto the loop, applied to a
real ``MissionLogic``, answered through a real desk, told as an event (no sockets)."""

from __future__ import annotations

import asyncio
import json
import threading
from typing import Any

import pytest

from fplir_companion.files.config import CompanionConfig
from fplir_companion.mission.commands import request_body
from fplir_companion.mission.logic import Phase
from fplir_companion.service.commands import COMMAND_MAX_AGE_S, ServiceCommands
from fplir_companion.service.planning import service_params
from fplir_companion.telemetry.publisher import CommandDesk
from tests.unit.test_commands import PATH, Vehicle, make_logic
from tests.unit.test_commands import flying as flying_along

pytestmark = pytest.mark.timeout(20)

CFG = CompanionConfig()
KEY = "fplir/fplir1/command"


class Replies:
    def __init__(self) -> None:
        self.cv = threading.Condition()
        self.got: list[dict[str, Any]] = []

    def send(self, data: bytes) -> None:
        with self.cv:
            self.got.append(json.loads(data))
            self.cv.notify_all()

    def wait(self, n: int) -> list[dict[str, Any]]:
        with self.cv:
            assert self.cv.wait_for(lambda: len(self.got) >= n, 5.0), self.got
            return list(self.got)


def flying() -> Vehicle:
    logic = make_logic(params=service_params(CFG, None, None), safety=CFG.safety)
    return flying_along(PATH.waypoints_ned_m[0], logic=logic)


async def send_and_apply(
    v: Vehicle, requests: list[tuple[str, dict[str, Any]]], clock_skew_s: float = 0.0
) -> tuple[Any, list[dict[str, Any]]]:
    loop = asyncio.get_running_loop()
    t0 = loop.time()
    svc = ServiceCommands(CFG, (), loop, clock=lambda: loop.time() - t0 + clock_skew_s)
    desk = CommandDesk("fplir1", timeout_s=5.0, clock=lambda: loop.time() - t0)
    desk.set_handler(svc.handler)
    replies = Replies()

    def zenoh_thread() -> None:
        for key, body in requests:
            desk.on_query(key, json.dumps(body).encode(), replies.send)

    t = threading.Thread(target=zenoh_thread)
    t.start()
    await asyncio.to_thread(t.join, 5.0)
    async with asyncio.timeout(5.0):
        await svc.arrived.wait()
    applied = svc.apply(v.logic, v.t_s)
    got = await asyncio.to_thread(replies.wait, len(requests))
    desk.close()
    return applied, got


def test_an_abort_from_another_thread_brakes_on_the_loop_and_is_told_as_an_event() -> None:
    v = flying()
    applied, got = asyncio.run(
        send_and_apply(v, [(KEY + "/alice", request_body("abort", "alice"))])
    )
    assert got == [{"ok": True, "detail": "braking, then the hold mode", "vehicle_id": "fplir1"}]
    assert applied.hold_mode and applied.setpoint is not None and applied.setpoint.brake
    assert applied.path is None
    assert v.logic.phase == Phase.HOLD
    events = [(e.event, e.detail) for e in v.logic.take_events()]
    assert ("command", "abort by alice: accepted: braking, then the hold mode") in events


def test_a_bad_path_and_a_bad_request_are_refused_naming_why() -> None:
    v = flying()
    low = "[[waypoint]]\nnorth_m = 0.0\neast_m = 0.0\ndown_m = -2.0\n[[waypoint]]\nnorth_m = 5.0\neast_m = 0.0\ndown_m = -0.1\n"
    applied, got = asyncio.run(
        send_and_apply(
            v,
            [
                (KEY, request_body("path", "bob", low, "low.toml")),
                (KEY + "/*", request_body("abort", "bob")),
            ],
        )
    )
    assert not got[0]["ok"]
    assert got[0]["detail"].startswith("low.toml: waypoint[2]: ")
    assert "safety.min_height_m" in got[0]["detail"]
    assert not got[1]["ok"] and got[1]["detail"].startswith(
        "bad request: key 'fplir/fplir1/command/*'"
    )
    assert applied.setpoint is None and not applied.hold_mode and applied.path is None
    assert v.logic.phase == Phase.FOLLOW and v.logic.path is PATH
    details = [e.detail for e in v.logic.take_events() if e.event == "command"]
    assert details[0].startswith("path by bob: refused: low.toml: waypoint[2]")
    assert details[1].startswith("? by an unnamed operator: refused: bad request")


def test_a_good_path_is_flown_and_handed_back_to_the_loop() -> None:
    v = flying()
    text = "[[waypoint]]\nnorth_m = 3.0\neast_m = 1.0\ndown_m = -2.0\n[[waypoint]]\nnorth_m = 3.0\neast_m = 6.0\ndown_m = -2.0\n"
    applied, got = asyncio.run(
        send_and_apply(v, [(KEY, request_body("path", "carol", text, "n.toml"))])
    )
    assert got[0]["ok"], got
    assert applied.path is not None and applied.path.waypoints_ned_m[0] == (3.0, 1.0, -2.0)
    assert applied.params is not None and applied.params.speed_m_s == CFG.guidance.speed_m_s
    assert v.logic.path is applied.path and v.logic.phase == Phase.JOIN


def test_a_command_taken_too_late_is_refused_unapplied() -> None:
    v = flying()
    applied, got = asyncio.run(
        send_and_apply(
            v, [(KEY, request_body("abort", "dave"))], clock_skew_s=COMMAND_MAX_AGE_S + 0.1
        )
    )
    assert not got[0]["ok"] and got[0]["detail"].endswith(": not applied")
    assert not applied.hold_mode and v.logic.phase == Phase.FOLLOW
