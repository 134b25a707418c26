"""The command queryable's desk: a handler that answers later from another thread, none, one
that raises, one that never answers (no sockets: the queries are fed by hand)."""

from __future__ import annotations

import json
import threading
from typing import Any

import pytest

from fplir_companion.telemetry.publisher import CommandDesk, CommandQuery, NullTelemetry

pytestmark = pytest.mark.timeout(20)


class Answer:
    """A query's reply channel: records the one reply and who sent it."""

    def __init__(self) -> None:
        self.got = threading.Event()
        self.bodies: list[dict[str, Any]] = []
        self.thread = ""

    def send(self, data: bytes) -> None:
        self.bodies.append(json.loads(data))
        self.thread = threading.current_thread().name
        self.got.set()

    def wait(self) -> dict[str, Any]:
        assert self.got.wait(5.0), "no reply"
        return self.bodies[0]


def test_a_handler_answers_later_from_another_thread_and_once_only() -> None:
    desk = CommandDesk("fplir1", timeout_s=5.0)
    queries: list[CommandQuery] = []
    desk.set_handler(queries.append)
    a = Answer()
    desk.on_query("fplir/fplir1/command/alice", b'{"command": "abort"}', a.send)
    (q,) = queries
    assert (q.key_expr, q.command_key, q.payload) == (
        "fplir/fplir1/command/alice",
        "fplir/fplir1/command",
        b'{"command": "abort"}',
    )
    assert not a.got.is_set()  # the handler only took it
    replier = threading.Thread(target=q.reply, args=({"ok": True, "detail": "braking"},))
    replier.start()
    replier.join(5.0)
    assert a.wait() == {"ok": True, "detail": "braking", "vehicle_id": "fplir1"}
    assert a.thread == "commands-fplir1"
    q.reply({"ok": False, "detail": "again"})
    desk.close()
    assert len(a.bodies) == 1


def test_without_a_handler_or_with_one_that_raises_the_query_is_refused() -> None:
    desk = CommandDesk("fplir1")
    a = Answer()
    desk.on_query("fplir/fplir1/command", b"{}", a.send)
    assert a.wait() == {
        "ok": False,
        "detail": "this vehicle takes no commands now",
        "vehicle_id": "fplir1",
    }

    def broken(q: CommandQuery) -> None:
        raise RuntimeError("loop closed")

    desk.set_handler(broken)
    b = Answer()
    desk.on_query("fplir/fplir1/command", b"{}", b.send)
    assert b.wait()["detail"] == "the vehicle failed to take it: loop closed"
    assert desk.errors == 1
    desk.close()


def test_a_query_the_handler_never_answers_is_refused_after_the_timeout() -> None:
    desk = CommandDesk("fplir1", timeout_s=0.2)
    desk.set_handler(lambda q: None)
    a = Answer()
    desk.on_query("fplir/fplir1/command", b"{}", a.send)
    assert a.wait() == {
        "ok": False,
        "detail": "the service did not answer within 0.2 s: not applied",
        "vehicle_id": "fplir1",
    }
    desk.close()


def test_closing_refuses_what_is_pending_and_later_queries() -> None:
    desk = CommandDesk("fplir1", timeout_s=30.0)
    desk.set_handler(lambda q: None)
    a, b = Answer(), Answer()
    desk.on_query("fplir/fplir1/command", b"{}", a.send)
    desk.close()
    assert a.wait()["detail"] == "the service is stopping"
    desk.on_query("fplir/fplir1/command", b"{}", b.send)
    assert b.wait()["detail"] == "the service is stopping"


def test_null_telemetry_keeps_the_handler() -> None:
    tel = NullTelemetry()
    tel.set_command_handler(print)
    assert tel.command_handler is print
