"""The link under faults, on an in-process wire: no socket is opened.

The ``Wire`` is a transport (the link's seam, ``MavlinkLink(opener=...)``) whose descriptor is
a pipe: each frame fed in is one "datagram" the link reads; every frame the link sends is
parsed and kept, and a COMMAND_LONG is acknowledged as an autopilot would. ``Opener`` hands
out wires, or fails as a missing device does. The link's clock is a ``FakeClock``, so the log
periods and the heartbeat's silence are set by the test, not waited for.
"""

from __future__ import annotations

import asyncio
import errno
import logging
import os
import time
from collections import deque
from collections.abc import AsyncIterator, Callable
from contextlib import asynccontextmanager
from typing import Any

import pytest

from fplir_companion.mavlink import constants as c
from fplir_companion.mavlink._dialect import mavlink2
from fplir_companion.mavlink.boots import REBOOT_TOLERANCE_MS, BootWatch, Verdict
from fplir_companion.mavlink.connection import MavlinkLink, open_link
from fplir_companion.mavlink.messages import (
    Attitude,
    AutopilotReboot,
    CommandAck,
    LocalPosition,
    Message,
)
from fplir_companion.mavlink.transport import (
    PeerLost,
    SendBufferFull,
    Transport,
    TxQueue,
    UdpClient,
    Unavailable,
)

pytestmark = pytest.mark.timeout(20)

URL = "udpout:autopilot.test:14550"
LOG = "fplir_companion.mavlink.connection"


class FakeClock:
    def __init__(self) -> None:
        self.now_s = 1000.0

    def __call__(self) -> float:
        return self.now_s


class Wire:
    """A datagram transport on a pipe, with an autopilot's ear on the far end."""

    datagrams = True
    learns_peer = False
    sender = None
    peer = None
    awaiting_peer = False
    wants_write = False

    def __init__(self, send_error: OSError | None = None, ack: bool = True) -> None:
        self._r, self._w = os.pipe()
        os.set_blocking(self._r, False)
        self.inbox: deque[bytes] = deque()
        self.sent: list[Any] = []
        self.send_error = send_error
        self.send_calls = 0
        self.ack = ack
        self.lost: str | None = None
        self.closed = False
        self._tx = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
        self._rx = mavlink2.MAVLink(None)

    # the autopilot's side
    def feed(self, msg: Any) -> None:
        self.inbox.append(bytes(msg.pack(self._tx)))
        os.write(self._w, b"x")

    def lose(self, why: str) -> None:
        self.lost = why
        os.write(self._w, b"x")

    def of_type(self, mtype: str) -> list[Any]:
        return [m for m in self.sent if m.get_type() == mtype]

    # the transport
    def fileno(self) -> int:
        return self._r

    def recv(self) -> bytes:
        if self.lost is not None:
            raise PeerLost(self.lost)
        if not self.inbox:
            return b""
        os.read(self._r, 1)
        return self.inbox.popleft()

    def send(self, buf: bytes) -> None:
        self.send_calls += 1
        if self.send_error is not None:
            raise self.send_error
        for m in self._rx.parse_buffer(buf) or []:
            self.sent.append(m)
            if m.get_type() == "COMMAND_LONG" and self.ack:
                self.feed(
                    mavlink2.MAVLink_command_ack_message(
                        m.command, c.MAV_RESULT_ACCEPTED, 0, 0, m.get_srcSystem(), 191
                    )
                )

    def flush(self) -> None:
        pass

    def heard_autopilot(self) -> None:
        pass

    def close(self) -> None:
        if not self.closed:
            self.closed = True
            os.close(self._r)
            os.close(self._w)


class Opener:
    """Opens the next of ``outcomes``: a wire, or an exception raised as the open's."""

    url = URL
    blocking_open = False

    def __init__(self, *outcomes: Wire | Exception) -> None:
        self.outcomes = deque(outcomes)
        self.attempts = 0

    def open(self) -> Transport:
        self.attempts += 1
        nxt = self.outcomes[0] if len(self.outcomes) == 1 else self.outcomes.popleft()
        if isinstance(nxt, Exception):
            raise nxt
        return nxt

    async def open_async(self) -> Transport:
        return self.open()


def missing() -> Unavailable:
    return Unavailable(
        f"cannot open MAVLink connection {URL!r}: [Errno 2] No such file or directory"
    )


@asynccontextmanager
async def link_on(opener: Opener, clock: FakeClock, **kwargs: Any) -> AsyncIterator[MavlinkLink]:
    kwargs.setdefault("command_timeout_s", 0.5)
    kwargs.setdefault("command_retries", 1)
    async with open_link(URL, opener=opener, clock=clock, **kwargs) as link:
        yield link


async def until(cond: Callable[[], bool], what: str, timeout_s: float = 3.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not cond():
        assert time.monotonic() < deadline, f"{what}: not within {timeout_s} s"
        await asyncio.sleep(0.002)


def position(t_ms: int, north_m: float = 0.0) -> Any:
    return mavlink2.MAVLink_local_position_ned_message(t_ms, north_m, 0.0, -2.0, 0.0, 0.0, 0.0)


def attitude(t_ms: int) -> Any:
    return mavlink2.MAVLink_attitude_message(t_ms, 0.0, 0.0, 0.5, 0.0, 0.0, 0.0)


def heartbeat() -> Any:
    return mavlink2.MAVLink_heartbeat_message(13, 3, 1, c.COPTER_MODE_GUIDED, 4, 3)


def drain(q: asyncio.Queue[Message]) -> list[Message]:
    return [q.get_nowait() for _ in range(q.qsize())]


def warnings_of(caplog: pytest.LogCaptureFixture, needle: str) -> list[str]:
    return [
        r.getMessage()
        for r in caplog.records
        if r.name == LOG and r.levelno >= logging.WARNING and needle in r.getMessage()
    ]


# --- send errors -------------------------------------------------------------------------------


async def test_a_thousand_eagain_leave_the_link_alive_and_counted(
    caplog: pytest.LogCaptureFixture,
) -> None:
    wire = Wire(send_error=BlockingIOError(errno.EAGAIN, "Resource temporarily unavailable"))
    clock = FakeClock()
    async with link_on(Opener(wire), clock, heartbeat_rate_hz=0.2) as link:
        for i in range(1000):
            sp = link.send_setpoint((0.001 * i, 0.0, 0.0), yaw_rad=0.0)  # returns normally
        assert sp.vel_ned_m_s[0] == pytest.approx(0.999)
        st = link.stats
        assert (link.send_errors, st.setpoints_unsent, st.setpoints_sent) == (1000, 1000, 0)
        assert len(warnings_of(caplog, "send errors")) == 1  # at most one line per 10 s
        first = warnings_of(caplog, "send errors")[0]
        assert "1 send errors" in first and "Resource temporarily unavailable" in first
        clock.now_s += 10.0
        wire.send_error = OSError(errno.ENETUNREACH, "Network is unreachable")
        link.send_setpoint((0.0, 0.0, 0.0), yaw_rad=0.0)
        lines = warnings_of(caplog, "send errors")
        assert len(lines) == 2
        assert "1001 send errors (1000 since the last report)" in lines[1]
        assert "Network is unreachable" in lines[1]
        # The link still works both ways once the network is back.
        wire.send_error = None
        link.send_setpoint((0.2, 0.0, 0.0), yaw_rad=0.0)
        assert link.stats.setpoints_sent == 1
        assert wire.of_type("SET_POSITION_TARGET_LOCAL_NED")[0].vx == pytest.approx(0.2)
        wire.feed(heartbeat())
        await link.wait_heartbeat(timeout_s=3.0)


async def test_a_non_finite_setpoint_is_still_refused_and_not_counted() -> None:
    wire = Wire()
    async with link_on(Opener(wire), FakeClock()) as link:
        with pytest.raises(ValueError, match="finite"):
            link.send_setpoint((float("nan"), 0.0, 0.0), yaw_rad=0.0)
        assert (link.stats.setpoints_sent, link.stats.setpoints_unsent) == (0, 0)
        assert wire.of_type("SET_POSITION_TARGET_LOCAL_NED") == []


async def test_commands_survive_send_errors_as_unanswered_attempts() -> None:
    wire = Wire(send_error=OSError(errno.ENOBUFS, "No buffer space available"))
    async with link_on(Opener(wire), FakeClock(), command_timeout_s=0.05) as link:
        with pytest.raises(Exception, match="no COMMAND_ACK") as info:
            await link.arm()
        assert type(info.value).__name__ == "MissionError"
        assert link.send_errors >= 2  # both attempts failed to go out; nothing raised them


# --- the connection not there yet, or lost ----------------------------------------------------


async def test_a_missing_device_is_waited_for_and_used_once_there(
    caplog: pytest.LogCaptureFixture,
) -> None:
    wire = Wire()
    opener = Opener(missing(), missing(), missing(), wire)
    clock = FakeClock()
    async with link_on(opener, clock, reopen_period_s=0.01) as link:
        assert not link.connected
        assert link.waiting_reason is not None and "No such file" in link.waiting_reason
        await until(lambda: link.connected, "the device opened")
        assert opener.attempts == 4
        assert len(warnings_of(caplog, "waiting for it")) == 1  # the clock stood still
        wire.feed(heartbeat())
        hb = await link.wait_heartbeat(timeout_s=3.0)
        assert hb.mode == "GUIDED"
        assert link.waiting_reason is None


async def test_waiting_is_logged_every_ten_seconds(caplog: pytest.LogCaptureFixture) -> None:
    opener = Opener(missing())
    clock = FakeClock()
    async with link_on(opener, clock, reopen_period_s=0.01):
        for n in (2, 3):
            await until(lambda: opener.attempts >= 3, "retried")
            assert len(warnings_of(caplog, "waiting for it")) == n - 1  # the clock stood still
            clock.now_s += 10.0
            opener.attempts = 0
            await until(lambda: opener.attempts >= 1, "retried after 10 s")
            assert len(warnings_of(caplog, "waiting for it")) == n
    lines = warnings_of(caplog, "waiting for it")
    assert "20 s so far" in lines[-1] and "No such file" in lines[-1]


async def test_a_lost_peer_is_opened_again_and_the_body_carries_on(
    caplog: pytest.LogCaptureFixture,
) -> None:
    first, second = Wire(), Wire()
    opener = Opener(first, missing(), second)
    async with link_on(opener, FakeClock(), reopen_period_s=0.01) as link:
        first.feed(heartbeat())
        await link.wait_heartbeat(timeout_s=3.0)
        first.lose("connection closed by the autopilot")
        await until(lambda: first.closed, "the lost transport closed")
        link.send_setpoint((0.1, 0.0, 0.0), yaw_rad=0.0)  # nobody to hear it: counted
        await until(lambda: link.connected, "opened again")
        assert link.stats.unsent >= 1
        second.feed(heartbeat())
        await link.wait_heartbeat(timeout_s=3.0)
    assert warnings_of(caplog, "lost: connection closed by the autopilot")


# --- reboots and late messages ----------------------------------------------------------------


async def test_a_late_position_is_dropped_not_delivered() -> None:
    wire = Wire()
    async with link_on(Opener(wire), FakeClock()) as link:
        q = link.subscribe()
        for t_ms in (1000, 1100, 1050, 1100, 1150):
            wire.feed(position(t_ms))
        wire.feed(attitude(1040))  # its own clock: attitude is judged against attitude
        await until(lambda: link.stats.accepted >= 5, "delivered")
        got = [(type(m).__name__, m.time_boot_ms) for m in drain(q)]  # type: ignore[union-attr]
        assert got == [
            ("LocalPosition", 1000),
            ("LocalPosition", 1100),
            ("LocalPosition", 1100),
            ("LocalPosition", 1150),
            ("Attitude", 1040),
        ]
        assert link.stats.late == 1
        assert link.boot_count == 0
        latest = link.latest(LocalPosition)
        assert latest is not None and latest.time_boot_ms == 1150


async def test_time_boot_ms_going_back_is_a_reboot_with_intervals_asked_again() -> None:
    wire = Wire()
    async with link_on(Opener(wire), FakeClock()) as link:
        await link.request_message_interval(c.MSG_ID_LOCAL_POSITION_NED, 20.0)
        await link.request_message_interval(c.MSG_ID_ATTITUDE, 20.0)
        await link.request_message_interval(c.MSG_ID_ATTITUDE, 50.0)  # the last rate counts
        q = link.subscribe()
        wire.feed(position(90_000))
        wire.feed(attitude(90_010))
        wire.feed(attitude(2_000))  # a new boot
        wire.feed(position(2_005))  # not a second reboot
        await until(lambda: len(wire.of_type("COMMAND_LONG")) == 5, "intervals asked again")
        replay = [(m.param1, m.param2) for m in wire.of_type("COMMAND_LONG")[3:]]
        assert replay == [(32.0, 50_000.0), (30.0, 20_000.0)]
        got = [m for m in drain(q) if not isinstance(m, CommandAck)]
        assert [type(m).__name__ for m in got] == [
            "LocalPosition",
            "Attitude",
            "AutopilotReboot",
            "Attitude",
            "LocalPosition",
        ]
        reboot = got[2]
        assert isinstance(reboot, AutopilotReboot)
        assert (reboot.boot, reboot.time_boot_ms) == (1, 2_000)
        assert link.boot_count == 1
        assert link.latest(AutopilotReboot) == reboot


async def test_a_heartbeat_after_a_silence_is_a_reboot(caplog: pytest.LogCaptureFixture) -> None:
    wire = Wire()
    clock = FakeClock()
    async with link_on(Opener(wire), clock, heartbeat_timeout_s=3.0) as link:
        await link.request_message_interval(c.MSG_ID_LOCAL_POSITION_NED, 20.0)
        q = link.subscribe()
        for step_s in (0.0, 1.0, 2.9):  # heartbeats within the timeout: nothing
            clock.now_s += step_s
            wire.feed(heartbeat())
            await until(lambda: q.qsize() >= 1, "heartbeat delivered")
            drain(q)
        clock.now_s += 3.5
        wire.feed(heartbeat())
        wire.feed(position(1_000))
        await until(lambda: len(wire.of_type("COMMAND_LONG")) == 2, "interval asked again")
        got = [m for m in drain(q) if not isinstance(m, CommandAck)]
        assert [type(m).__name__ for m in got] == ["AutopilotReboot", "Heartbeat", "LocalPosition"]
        assert isinstance(got[0], AutopilotReboot) and got[0].time_boot_ms is None
        assert "after 3.5 s of silence" in got[0].reason
        assert link.boot_count == 1
    assert len(warnings_of(caplog, "rebooted")) == 1


def test_boot_watch_tells_late_from_reboot() -> None:
    w = BootWatch(heartbeat_timeout_s=3.0)
    assert w.on_stamped("LocalPosition", 50_000) is Verdict.DELIVER
    assert w.on_stamped("LocalPosition", 50_000 - REBOOT_TOLERANCE_MS) is Verdict.LATE
    assert w.on_stamped("Attitude", 10) is Verdict.DELIVER  # kinds apart
    assert w.on_stamped("LocalPosition", 50_000 - REBOOT_TOLERANCE_MS - 1) is Verdict.REBOOT
    assert w.boots == 1
    assert w.on_stamped("Attitude", 20) is Verdict.DELIVER  # the old boot forgotten
    assert w.on_heartbeat(100.0) is False
    assert w.on_heartbeat(103.0) is False
    assert w.on_heartbeat(106.5) is True
    assert w.on_heartbeat(107.0) is False
    assert w.boots == 2
    with pytest.raises(ValueError):
        BootWatch(heartbeat_timeout_s=0.0)


async def test_attitude_and_positions_share_a_reboot_not_one_each() -> None:
    wire = Wire()
    async with link_on(Opener(wire), FakeClock()) as link:
        q = link.subscribe()
        wire.feed(position(70_000))
        wire.feed(attitude(70_000))
        wire.feed(position(500))
        wire.feed(attitude(505))
        await until(lambda: link.stats.accepted >= 4, "delivered")
        kinds = [type(m) for m in drain(q)]
        assert kinds.count(AutopilotReboot) == 1
        assert kinds.count(Attitude) == 2 and kinds.count(LocalPosition) == 2


def test_a_link_constructed_on_a_missing_device_holds_nothing() -> None:
    link = MavlinkLink(URL, opener=Opener(missing()))
    assert not link.connected
    assert link.waiting_reason is not None
    link.close()


# --- whole frames on a stream -----------------------------------------------------------------


class Trickle:
    """A stream descriptor that takes at most ``per_call`` bytes a call, ``None`` = full."""

    def __init__(self, per_call: int | None) -> None:
        self.per_call = per_call
        self.wire = bytearray()

    def __call__(self, data: Any) -> int:
        if self.per_call is None:
            raise BlockingIOError(errno.EAGAIN, "full")
        taken = bytes(data[: self.per_call])
        self.wire += taken
        return len(taken)


def test_a_stream_gets_whole_frames_in_order_and_a_full_queue_refuses_whole_ones() -> None:
    tx = mavlink2.MAVLink(None, srcSystem=1, srcComponent=191)
    frames = [bytes(position(i, float(i)).pack(tx)) for i in range(200)]
    size = len(frames[0])
    q = TxQueue(limit_bytes=10 * size)
    out = Trickle(per_call=7)  # every write is partial
    refused = 0
    for i, f in enumerate(frames):
        if i % 3 == 0:
            out.per_call = None  # the peer stops reading for a while
        try:
            q.write(f, out)
        except SendBufferFull:
            refused += 1
        if i % 3 == 2:
            out.per_call = 7
            q.flush(out)
    out.per_call = 10_000
    q.flush(out)
    assert not q and q.queued_bytes == 0
    rx = mavlink2.MAVLink(None)
    got = rx.parse_buffer(bytes(out.wire)) or []
    assert [m.get_type() for m in got] == ["LOCAL_POSITION_NED"] * (200 - refused)
    times = [m.time_boot_ms for m in got]
    assert times == sorted(set(times))
    assert len(out.wire) == (200 - refused) * size  # not one byte of a refused frame


def test_a_full_queue_is_refused_before_anything_is_written() -> None:
    q = TxQueue(limit_bytes=10)
    out = Trickle(per_call=4)
    q.write(b"0123456789", out)  # 4 written, 6 queued
    assert q.queued_bytes == 6
    with pytest.raises(SendBufferFull) as info:
        q.write(b"abcde", out)
    assert info.value.errno == errno.ENOBUFS
    q.write(b"abcd", out)  # fits: 6 + 4
    q.flush(Trickle(per_call=100))
    assert q.queued_bytes == 0


class RefusingSocket:
    """A UDP socket whose every send fails with EAGAIN (its descriptor is a pipe)."""

    def __init__(self) -> None:
        self._r, self._w = os.pipe()
        self.sends = 0

    def setblocking(self, flag: bool) -> None:
        pass

    def setsockopt(self, *args: Any) -> None:
        pass

    def fileno(self) -> int:
        return self._r

    def send(self, buf: bytes) -> int:
        self.sends += 1
        raise BlockingIOError(errno.EAGAIN, "Resource temporarily unavailable")

    def recvfrom(self, n: int) -> tuple[bytes, Any]:
        raise BlockingIOError(errno.EAGAIN, "nothing")

    def close(self) -> None:
        if self._r >= 0:
            os.close(self._r)
            os.close(self._w)
            self._r = -1


async def test_a_udp_socket_refusing_1000_sends_leaves_the_link_alive() -> None:
    sock = RefusingSocket()
    wire = UdpClient(sock)
    async with link_on(Opener(wire), FakeClock(), heartbeat_rate_hz=0.2) as link:  # type: ignore[arg-type]
        for _ in range(1000):
            link.send_setpoint((0.1, 0.0, 0.0), yaw_rad=0.0)
        assert link.stats.setpoints_unsent == 1000
        assert link.send_errors == sock.sends >= 1000  # every refusal counted (heartbeats too)
        assert link.connected
        await asyncio.sleep(0)  # the heartbeat task runs, and fails to send too
        assert link.send_errors == sock.sends


# --- udpin: who the autopilot is ----------------------------------------------------------------


class PortWire(Wire):
    """A udpin-like wire: each datagram has a sender; sends go to the learnt peer."""

    learns_peer = True

    def __init__(self) -> None:
        super().__init__()
        self._senders: deque[object] = deque()
        self.sender: object | None = None
        self.peer: object | None = None
        self.to: list[object] = []

    @property
    def awaiting_peer(self) -> bool:  # type: ignore[override]
        return self.peer is None

    def feed_from(self, sender: object, msg: Any) -> None:
        self._senders.append(sender)
        self.feed(msg)

    def recv(self) -> bytes:
        data = super().recv()
        if data:
            self.sender = self._senders.popleft()
        return data

    def send(self, buf: bytes) -> None:
        self.to.append(self.peer)
        super().send(buf)

    def heard_autopilot(self) -> None:
        self.peer = self.sender


async def test_udpin_keeps_the_first_autopilot_until_it_falls_silent(
    caplog: pytest.LogCaptureFixture,
) -> None:
    wire = PortWire()
    clock = FakeClock()
    a, b = ("10.0.0.1", 14550), ("10.0.0.66", 40000)
    async with link_on(Opener(wire), clock, heartbeat_timeout_s=3.0) as link:
        wire.feed_from(a, heartbeat())
        await link.wait_heartbeat(timeout_s=3.0)
        assert wire.peer == a
        for _ in range(3):
            wire.feed_from(b, heartbeat())
            wire.feed_from(b, position(5_000, north_m=-99.0))
        wire.feed_from(a, position(1_000))
        await until(lambda: link.latest(LocalPosition) is not None, "a's position")
        assert link.stats.strangers == 6
        assert link.latest(LocalPosition).pos_ned_m[0] == 0.0  # type: ignore[union-attr]
        assert len(warnings_of(caplog, "10.0.0.66:40000, not the autopilot")) == 1
        link.send_setpoint((0.1, 0.0, 0.0), yaw_rad=0.0)
        assert wire.to[-1] == a
        # a falls silent (a restarted autopilot on a new port): b's HEARTBEAT takes over.
        clock.now_s += 3.5
        wire.feed_from(b, heartbeat())
        await until(lambda: wire.peer == b, "b taken for the autopilot")
        assert warnings_of(caplog, "now answers from 10.0.0.66:40000 (10.0.0.1:14550 silent")
        link.send_setpoint((0.1, 0.0, 0.0), yaw_rad=0.0)
        assert wire.to[-1] == b
        wire.feed_from(a, heartbeat())  # now a is the stranger
        await until(lambda: link.stats.strangers == 7, "a dropped")


# --- parameters -------------------------------------------------------------------------------


async def test_a_parameter_is_read_by_its_id_and_asked_again_on_silence() -> None:
    wire = Wire()
    async with link_on(Opener(wire), FakeClock(), command_timeout_s=0.05) as link:
        got = asyncio.ensure_future(link.read_param("SERVO9_FUNCTION"))
        await until(lambda: len(wire.of_type("PARAM_REQUEST_READ")) == 2, "asked again")
        # Another parameter's value is not the answer; the one asked for is.
        wire.feed(mavlink2.MAVLink_param_value_message(b"SERVO10_FUNCTION", 0.0, 4, 900, 1))
        wire.feed(mavlink2.MAVLink_param_value_message(b"SERVO9_FUNCTION", 1.0, 4, 900, 2))
        pv = await got
        assert (pv.name, pv.value, pv.index, pv.count) == ("SERVO9_FUNCTION", 1.0, 2, 900)
        req = wire.of_type("PARAM_REQUEST_READ")[0]
        assert (req.target_system, req.target_component) == (1, 1)
        assert (req.param_id, req.param_index) == ("SERVO9_FUNCTION", -1)


async def test_a_parameter_that_never_answers_is_a_mission_error() -> None:
    wire = Wire()
    async with link_on(Opener(wire), FakeClock(), command_timeout_s=0.05) as link:
        with pytest.raises(Exception, match="no PARAM_VALUE of MAV_GCS_SYSID") as info:
            await link.read_param("MAV_GCS_SYSID", retries=2)
        assert type(info.value).__name__ == "MissionError"
        assert "after 3 attempts of 0.05 s" in str(info.value)
        assert len(wire.of_type("PARAM_REQUEST_READ")) == 3
