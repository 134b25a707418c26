"""MavlinkLink against a tiny fake autopilot over loopback UDP (127.0.0.1, ports chosen free).

The fake is a thread with a plain UDP socket and pymavlink's MAVLink 2 packer/parser: it sends
heartbeats, answers COMMAND_LONG as each test configures (accept, refuse, stay silent, report
progress) and records everything the link sends. Every wait has a deadline.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import os
import socket
import subprocess
import sys
import threading
import time
import tty
from collections.abc import AsyncIterator, Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

from fplir_companion.errors import LinkError, MissionError, NoHeartbeat
from fplir_companion.mavlink import constants as c
from fplir_companion.mavlink._dialect import mavlink2
from fplir_companion.mavlink.connection import MavlinkLink, open_link
from fplir_companion.mavlink.flavour import ARDUPILOT, PX4
from fplir_companion.mavlink.messages import (
    AutopilotReboot,
    CommandAck,
    Heartbeat,
    LocalPosition,
    Message,
)
from fplir_companion.sim.sitl_process import free_tcp_port, free_udp_port

pytestmark = [pytest.mark.integration, pytest.mark.timeout(20)]

LOOPBACK = "127.0.0.1"


class FakeAutopilot:
    """A MAVLink 2 peer on 127.0.0.1 that behaves as each test asks."""

    def __init__(self, sysid: int = 1, compid: int = 1, autopilot: int = 3) -> None:
        self.sysid = sysid
        self.compid = compid
        self.autopilot = autopilot
        self.custom_mode = c.COPTER_MODE_LOITER
        self.heartbeat_rate_hz = 0.0
        self.ack_result = c.MAV_RESULT_ACCEPTED
        self.ignore_commands = 0  # the first N COMMAND_LONGs get no answer
        self.in_progress_first = False
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((LOOPBACK, 0))
        self.sock.settimeout(0.01)
        self.port: int = self.sock.getsockname()[1]
        self.peer: tuple[str, int] | None = None
        self.received: list[Any] = []
        self.raw_magic: set[int] = set()
        self._lock = threading.Lock()
        self._tx = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self._rx = mavlink2.MAVLink(None)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._main, name="fake-autopilot", daemon=True)

    def start(self, peer: tuple[str, int] | None = None) -> FakeAutopilot:
        self.peer = peer
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self.sock.close()

    # --- sending ---

    def send(self, msg: Any, sysid: int | None = None, compid: int | None = None) -> None:
        if sysid is None and compid is None:
            with self._lock:
                buf = msg.pack(self._tx)
                self._tx.seq = (self._tx.seq + 1) % 256
        else:
            other = mavlink2.MAVLink(
                None,
                srcSystem=self.sysid if sysid is None else sysid,
                srcComponent=self.compid if compid is None else compid,
            )
            buf = msg.pack(other)
        self.send_raw(bytes(buf))

    def send_raw(self, data: bytes) -> None:
        assert self.peer is not None, "the link has not spoken yet"
        self.sock.sendto(data, self.peer)

    def heartbeat(self) -> Any:
        base = c.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        return mavlink2.MAVLink_heartbeat_message(
            c.MAV_TYPE_HEXAROTOR, self.autopilot, base, self.custom_mode, c.MAV_STATE_ACTIVE, 3
        )

    # --- what was received ---

    def of_type(self, mtype: str) -> list[Any]:
        with self._lock:
            return [m for m in self.received if m.get_type() == mtype]

    def wait_until(self, cond: Callable[[], bool], timeout_s: float = 3.0) -> None:
        deadline = time.monotonic() + timeout_s
        while not cond():
            if time.monotonic() > deadline:
                raise AssertionError("condition not met in time")
            time.sleep(0.005)

    async def await_until(self, cond: Callable[[], bool], timeout_s: float = 3.0) -> None:
        deadline = time.monotonic() + timeout_s
        while not cond():
            if time.monotonic() > deadline:
                raise AssertionError("condition not met in time")
            await asyncio.sleep(0.005)

    # --- thread ---

    def _main(self) -> None:
        next_hb = time.monotonic()
        while not self._stop.is_set():
            if self.heartbeat_rate_hz > 0 and self.peer and time.monotonic() >= next_hb:
                self.send(self.heartbeat())
                next_hb = time.monotonic() + 1.0 / self.heartbeat_rate_hz
            try:
                data, addr = self.sock.recvfrom(65536)
            except TimeoutError:
                continue
            except OSError:
                return
            if self.peer is None:
                self.peer = addr
            self.raw_magic.add(data[0])
            for m in self._rx.parse_buffer(data) or []:
                with self._lock:
                    self.received.append(m)
                if m.get_type() == "COMMAND_LONG":
                    self._answer(m)

    def _answer(self, m: Any) -> None:
        if self.ignore_commands > 0:
            self.ignore_commands -= 1
            return
        if self.in_progress_first:
            self.in_progress_first = False
            self.send(
                mavlink2.MAVLink_command_ack_message(
                    m.command,
                    c.MAV_RESULT_IN_PROGRESS,
                    50,
                    0,
                    m.get_srcSystem(),
                    m.get_srcComponent(),
                )
            )
        if m.command == c.MAV_CMD_DO_SET_MODE and self.ack_result == c.MAV_RESULT_ACCEPTED:
            if self.autopilot == c.MAV_AUTOPILOT_PX4:
                self.custom_mode = (int(m.param2) << 16) | (int(m.param3) << 24)
            else:
                self.custom_mode = int(m.param2)
        self.send(
            mavlink2.MAVLink_command_ack_message(
                m.command, self.ack_result, 0, 0, m.get_srcSystem(), m.get_srcComponent()
            )
        )


@pytest.fixture
def fake() -> Iterator[FakeAutopilot]:
    f = FakeAutopilot().start()
    yield f
    f.stop()


@contextlib.asynccontextmanager
async def linked(fake: FakeAutopilot, **kwargs: Any) -> AsyncIterator[MavlinkLink]:
    """A link (udpout to the fake) whose first HEARTBEAT has reached the fake."""
    kwargs.setdefault("command_timeout_s", 0.3)
    kwargs.setdefault("command_retries", 2)
    async with open_link(f"udpout:{LOOPBACK}:{fake.port}", **kwargs) as link:
        await fake.await_until(lambda: fake.peer is not None)
        yield link


def local_position(t_ms: int, north_m: float = 1.0) -> Any:
    return mavlink2.MAVLink_local_position_ned_message(t_ms, north_m, 2.0, -3.0, 0.1, 0.0, 0.0)


async def wait_latest(
    link: MavlinkLink, cond: Callable[[LocalPosition], bool], timeout_s: float = 3.0
) -> LocalPosition:
    deadline = time.monotonic() + timeout_s
    while True:
        pos = link.latest(LocalPosition)
        if pos is not None and cond(pos):
            return pos
        if time.monotonic() > deadline:
            raise AssertionError(f"latest LocalPosition never satisfied the condition: {pos}")
        await asyncio.sleep(0.002)


# --- heartbeats and flavour ------------------------------------------------------------------


async def test_own_heartbeat_is_mavlink2_onboard_controller(fake: FakeAutopilot) -> None:
    async with linked(fake, heartbeat_rate_hz=5.0):
        await fake.await_until(lambda: len(fake.of_type("HEARTBEAT")) >= 2)
    hb = fake.of_type("HEARTBEAT")[0]
    assert (hb.get_srcSystem(), hb.get_srcComponent()) == (1, 191)
    assert hb.type == c.MAV_TYPE_ONBOARD_CONTROLLER
    assert hb.autopilot == c.MAV_AUTOPILOT_INVALID
    assert fake.raw_magic == {0xFD}  # MAVLink 2 only


@pytest.mark.parametrize(("autopilot", "flavour"), [(3, ARDUPILOT), (12, PX4)])
async def test_wait_heartbeat_learns_flavour(autopilot: int, flavour: Any) -> None:
    fake = FakeAutopilot(autopilot=autopilot).start()
    fake.heartbeat_rate_hz = 50.0
    try:
        async with linked(fake) as link:
            assert link.flavour is None
            hb = await link.wait_heartbeat(timeout_s=3.0)
            assert link.flavour is flavour
            assert hb.autopilot == autopilot
            assert hb.armed is False
    finally:
        fake.stop()


async def test_configured_flavour_is_kept(fake: FakeAutopilot) -> None:
    async with linked(fake, flavour="px4") as link:
        assert link.flavour is PX4


async def test_wait_heartbeat_times_out_with_link_error(fake: FakeAutopilot) -> None:
    async with linked(fake) as link:
        t0 = time.monotonic()
        with pytest.raises(LinkError, match=r"no HEARTBEAT from sysid 1 compid 1 .* within 0.3 s"):
            await link.wait_heartbeat(timeout_s=0.3)
        assert time.monotonic() - t0 < 2.0


async def test_heartbeat_from_other_autopilot_is_ignored() -> None:
    fake = FakeAutopilot(sysid=2).start()
    fake.heartbeat_rate_hz = 50.0
    try:
        async with linked(fake) as link:
            await fake.await_until(lambda: len(fake.of_type("HEARTBEAT")) >= 1)
            with pytest.raises(LinkError, match="no HEARTBEAT"):
                await link.wait_heartbeat(timeout_s=0.3)
            assert link.stats.foreign > 0
    finally:
        fake.stop()


async def test_udpin_link_answers_the_first_sender() -> None:
    port = free_udp_port()
    fake = FakeAutopilot().start(peer=(LOOPBACK, port))
    fake.heartbeat_rate_hz = 50.0
    try:
        async with open_link(f"udpin:{LOOPBACK}:{port}", heartbeat_rate_hz=10.0) as link:
            await link.wait_heartbeat(timeout_s=3.0)
            await fake.await_until(lambda: len(fake.of_type("HEARTBEAT")) >= 1)
        # Our heartbeat reached the sender the udpin link learnt its peer from.
        assert fake.of_type("HEARTBEAT")[0].type == c.MAV_TYPE_ONBOARD_CONTROLLER
    finally:
        fake.stop()


async def test_udpin_link_sends_only_to_its_autopilot() -> None:
    port = free_udp_port()
    stranger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    stranger.bind((LOOPBACK, 0))
    stranger.setblocking(False)
    fake = FakeAutopilot().start(peer=(LOOPBACK, port))
    fake.heartbeat_rate_hz = 50.0
    try:
        async with open_link(f"udpin:{LOOPBACK}:{port}", heartbeat_rate_hz=20.0) as link:
            await link.wait_heartbeat(timeout_s=3.0)
            # A stranger writes to the port: garbage, and a heartbeat from another system.
            foreign = mavlink2.MAVLink(None, srcSystem=7, srcComponent=1)
            for _ in range(20):
                stranger.sendto(b"\xfd\x00garbage", (LOOPBACK, port))
                stranger.sendto(
                    foreign.heartbeat_encode(2, 3, 0, 0, 4).pack(foreign), (LOOPBACK, port)
                )
            link.send_setpoint((0.1, 0.0, 0.0), 0.0)
            n0 = len(fake.of_type("HEARTBEAT"))
            await fake.await_until(lambda: len(fake.of_type("HEARTBEAT")) >= n0 + 3)
        got = b""
        with contextlib.suppress(BlockingIOError):
            while True:
                got += stranger.recv(65536)
        assert got == b""  # nothing of ours went to the stranger
        assert fake.of_type("SET_POSITION_TARGET_LOCAL_NED")  # the autopilot got the setpoint
    finally:
        fake.stop()
        stranger.close()


# --- commands ----------------------------------------------------------------------------------


async def test_message_interval_is_acknowledged(fake: FakeAutopilot) -> None:
    async with linked(fake) as link:
        ack = await link.request_message_interval(c.MSG_ID_LOCAL_POSITION_NED, 20.0)
    assert ack.result_name == "ACCEPTED"
    cmd = fake.of_type("COMMAND_LONG")[0]
    assert cmd.command == c.MAV_CMD_SET_MESSAGE_INTERVAL
    assert (cmd.target_system, cmd.target_component) == (1, 1)
    assert cmd.param1 == 32
    assert cmd.param2 == pytest.approx(50_000.0)


async def test_command_retried_until_acknowledged(fake: FakeAutopilot) -> None:
    fake.ignore_commands = 2
    async with linked(fake, command_timeout_s=0.2, command_retries=3) as link:
        ack = await link.command_long(c.MAV_CMD_COMPONENT_ARM_DISARM, (1.0,))
    assert ack.command == c.MAV_CMD_COMPONENT_ARM_DISARM
    assert [m.confirmation for m in fake.of_type("COMMAND_LONG")] == [0, 1, 2]


async def test_command_timeout_raises_mission_error(fake: FakeAutopilot) -> None:
    fake.ignore_commands = 1000
    async with linked(fake, command_timeout_s=0.15, command_retries=1) as link:
        t0 = time.monotonic()
        with pytest.raises(MissionError, match=r"arm: no COMMAND_ACK .* after 2 attempts"):
            await link.arm()
        assert time.monotonic() - t0 < 2.0
    assert len(fake.of_type("COMMAND_LONG")) == 2


async def test_refused_command_raises_mission_error(fake: FakeAutopilot) -> None:
    fake.ack_result = c.MAV_RESULT_DENIED
    async with linked(fake) as link:
        with pytest.raises(MissionError, match="arm refused by the autopilot: DENIED"):
            await link.arm()
    assert len(fake.of_type("COMMAND_LONG")) == 1  # a refusal is an answer: no retry


async def test_in_progress_ack_keeps_waiting(fake: FakeAutopilot) -> None:
    fake.in_progress_first = True
    async with linked(fake) as link:
        ack = await link.takeoff(2.0)
    assert ack.result == c.MAV_RESULT_ACCEPTED
    cmd = fake.of_type("COMMAND_LONG")[0]
    assert (cmd.command, cmd.param7) == (c.MAV_CMD_NAV_TAKEOFF, pytest.approx(2.0))


async def test_set_mode_ardupilot_guided(fake: FakeAutopilot) -> None:
    fake.heartbeat_rate_hz = 50.0
    async with linked(fake) as link:
        await link.wait_heartbeat(3.0)
        await link.set_mode("GUIDED")
        hb = await link.wait_for(Heartbeat, lambda h: h.mode == "GUIDED", timeout_s=3.0)
        assert ARDUPILOT.in_control(hb.custom_mode)
    cmd = fake.of_type("COMMAND_LONG")[0]
    assert (cmd.command, cmd.param1, cmd.param2) == (c.MAV_CMD_DO_SET_MODE, 1.0, 4.0)
    assert fake.custom_mode == c.COPTER_MODE_GUIDED


async def test_set_mode_px4_offboard() -> None:
    fake = FakeAutopilot(autopilot=c.MAV_AUTOPILOT_PX4).start()
    fake.heartbeat_rate_hz = 50.0
    try:
        async with linked(fake) as link:
            await link.wait_heartbeat(3.0)
            await link.set_mode("OFFBOARD")
            await link.set_mode(PX4.hold_mode)
    finally:
        fake.stop()
    modes = [(m.param1, m.param2, m.param3) for m in fake.of_type("COMMAND_LONG")]
    assert modes == [(1.0, 6.0, 0.0), (1.0, 4.0, 3.0)]


async def test_set_mode_needs_a_flavour(fake: FakeAutopilot) -> None:
    async with linked(fake) as link:
        with pytest.raises(LinkError, match=r"flavour .* unknown"):
            await link.set_mode("GUIDED")


# --- setpoints -------------------------------------------------------------------------------


async def test_setpoint_reaches_the_autopilot(fake: FakeAutopilot) -> None:
    async with linked(fake) as link:
        link.send_setpoint((0.2, 0.1, -0.05), yaw_rad=0.5)
        link.send_setpoint((0.0, 0.0, 0.0), yaw_rad=0.0, accel_ned_m_s2=(0.1, 0.0, 0.0))
        with pytest.raises(ValueError, match="finite"):
            link.send_setpoint((math.nan, 0.0, 0.0), yaw_rad=0.0)
        await fake.await_until(lambda: len(fake.of_type("SET_POSITION_TARGET_LOCAL_NED")) >= 2)
    sps = fake.of_type("SET_POSITION_TARGET_LOCAL_NED")
    assert len(sps) == 2  # the NaN one was never sent
    first, second = sps
    assert (first.get_srcSystem(), first.get_srcComponent()) == (1, 191)
    assert (first.target_system, first.target_component) == (1, 1)
    assert first.coordinate_frame == c.MAV_FRAME_LOCAL_NED
    assert first.type_mask == 2503
    assert (first.vx, first.vy, first.vz, first.yaw) == pytest.approx((0.2, 0.1, -0.05, 0.5))
    assert second.type_mask == 2055
    assert second.afx == pytest.approx(0.1)


# --- receive path ----------------------------------------------------------------------------


async def test_only_target_sysid_compid_is_accepted(fake: FakeAutopilot) -> None:
    async with linked(fake) as link:
        q = link.subscribe()
        fake.send(local_position(1, north_m=-99.0), sysid=2)
        fake.send(local_position(2, north_m=-98.0), compid=0)
        fake.send(local_position(3, north_m=-97.0), compid=191)
        fake.send(local_position(4, north_m=7.0))
        pos = await wait_latest(link, lambda p: p.time_boot_ms == 4)
        assert pos.pos_ned_m == pytest.approx((7.0, 2.0, -3.0))
        seen: list[Message] = []
        while not q.empty():
            seen.append(q.get_nowait())
        assert seen == [pos]
        assert link.stats.foreign == 3


async def test_garbage_and_nan_are_ignored(fake: FakeAutopilot) -> None:
    rng_bytes = os.urandom(4096)
    async with linked(fake) as link:
        q = link.subscribe()
        fake.send(local_position(1))
        await wait_latest(link, lambda p: p.time_boot_ms == 1)
        fake.send_raw(rng_bytes[:300])
        fake.send_raw(b"\xfd\x1c\x00\x00\x00\x01\x01\x20\x00\x00" + rng_bytes[300:330])
        good = bytes(local_position(2).pack(mavlink2.MAVLink(None, 1, 1)))
        fake.send_raw(good[:-2] + bytes([good[-2] ^ 0xFF, good[-1]]))  # bad CRC
        fake.send(mavlink2.MAVLink_local_position_ned_message(3, math.nan, 0, 0, 0, 0, 0))
        fake.send(mavlink2.MAVLink_local_position_ned_message(4, 0, math.inf, 0, 0, 0, 0))
        for i in range(5, 10):  # a false header may swallow the next frame; send several
            fake.send(local_position(i, north_m=5.0))
        pos = await wait_latest(link, lambda p: p.time_boot_ms == 9)
        assert pos.pos_ned_m == pytest.approx((5.0, 2.0, -3.0))
        while not q.empty():
            m = q.get_nowait()
            assert isinstance(m, LocalPosition)
            assert all(math.isfinite(v) for v in (*m.pos_ned_m, *m.vel_ned_m_s))
            assert m.time_boot_ms not in (2, 3, 4)
        assert link.stats.bad_data > 0
        assert link.stats.rejected >= 2  # the NaN and inf positions
        # and the link still works both ways
        ack = await link.request_message_interval(c.MSG_ID_ATTITUDE, 20.0)
        assert ack.result == c.MAV_RESULT_ACCEPTED


async def test_burst_of_2000_msg_per_s_keeps_latest_and_loop_free(fake: FakeAutopilot) -> None:
    n = 2000
    async with linked(fake) as link:
        max_lag_s = 0.0
        stop = asyncio.Event()

        async def ticker() -> None:
            nonlocal max_lag_s
            loop = asyncio.get_running_loop()
            while not stop.is_set():
                t = loop.time()
                await asyncio.sleep(0.002)
                max_lag_s = max(max_lag_s, loop.time() - t - 0.002)

        def blast() -> None:
            # 2000 messages in about one second: 20 every 10 ms.
            t0 = time.monotonic()
            for i in range(n):
                fake.send(local_position(i, north_m=float(i)))
                if i % 20 == 19:
                    delay = t0 + (i + 1) / n - time.monotonic()
                    if delay > 0:
                        time.sleep(delay)

        async with asyncio.TaskGroup() as tg:
            tick = tg.create_task(ticker())
            t0 = time.monotonic()
            await asyncio.to_thread(blast)
            pos = await wait_latest(link, lambda p: p.time_boot_ms == n - 1, timeout_s=5.0)
            elapsed_s = time.monotonic() - t0
            stop.set()
            await tick
        assert pos.pos_ned_m[0] == pytest.approx(n - 1)
        assert elapsed_s < 3.0
        assert link.stats.accepted >= 0.99 * n
        assert max_lag_s < 0.1, f"event loop stalled {max_lag_s * 1e3:.1f} ms"


async def test_wait_for_next_message(fake: FakeAutopilot) -> None:
    async with linked(fake) as link:
        task = asyncio.create_task(
            link.wait_for(LocalPosition, lambda p: p.time_boot_ms >= 10, timeout_s=3.0)
        )
        deadline = time.monotonic() + 3.0
        i = 0
        while not task.done() and time.monotonic() < deadline:
            fake.send(local_position(i))
            i += 1
            await asyncio.sleep(0.005)
        pos = await asyncio.wait_for(task, 1.0)
        assert pos.time_boot_ms >= 10
        assert link.latest_age_s(LocalPosition) < 1.0
        with pytest.raises(TimeoutError):
            await link.wait_for(LocalPosition, lambda p: p.time_boot_ms < 0, timeout_s=0.05)


async def test_closed_link_refuses_to_send(fake: FakeAutopilot) -> None:
    async with linked(fake) as link:
        pass
    with pytest.raises(LinkError, match="closed"):
        link.send_setpoint((0.0, 0.0, 0.0), 0.0)


# --- opening -----------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "url", ["udpin:127.0.0.1:99999", "udpin:127.0.0.1", "udpin:192.0.2.1:14550", "ws:x:1"]
)
async def test_unopenable_url_is_one_line_link_error(url: str) -> None:
    with pytest.raises(LinkError) as info:
        async with open_link(url):
            pass
    msg = str(info.value)
    assert msg.startswith(f"cannot open MAVLink connection {url!r}: ")
    assert "\n" not in msg


def open_fds() -> set[str]:
    return set(os.listdir("/proc/self/fd"))


def thread_ids() -> set[int | None]:
    return {t.ident for t in threading.enumerate()}


async def test_a_failed_open_leaves_nothing_open() -> None:
    holder = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    holder.bind((LOOPBACK, 0))
    with holder:
        before = open_fds()
        threads = thread_ids()
        url = f"udpin:{LOOPBACK}:{holder.getsockname()[1]}"  # fails at bind, after its socket
        with pytest.raises(LinkError, match=rf"cannot open MAVLink connection '{url}': .*bound"):
            MavlinkLink(url)
        with pytest.raises(LinkError, match="cannot open MAVLink connection"):
            async with open_link(url):
                pass
        assert open_fds() == before
        assert thread_ids() == threads


async def test_close_releases_everything_at_once_and_is_idempotent(fake: FakeAutopilot) -> None:
    before = open_fds()
    threads = thread_ids()
    loop = asyncio.get_running_loop()
    fake.heartbeat_rate_hz = 50.0
    async with linked(fake) as link:
        await link.wait_heartbeat(timeout_s=3.0)
        assert thread_ids() == threads  # the link receives on the event loop: no thread
        fd = link._transport.fileno()
        pending = asyncio.create_task(link.wait_for(LocalPosition, timeout_s=5.0))
        await asyncio.sleep(0.01)
        t0 = time.monotonic()
        link.close()
        closing_s = time.monotonic() - t0
        with pytest.raises(LinkError, match="closed"):
            await pending
    link.close()  # again, and open_link's exit closed it once more: harmless
    assert closing_s < 0.5
    assert not loop.remove_reader(fd)  # close stopped watching the socket before closing it
    assert open_fds() == before
    with pytest.raises(LinkError, match="is closed"):
        link.send_message(mavlink2.MAVLink_heartbeat_message(18, 8, 0, 0, 4, 3))


async def test_an_idle_link_reads_nothing_until_a_datagram_arrives() -> None:
    # The reader wakes only on data: with nothing arriving, no read happens at all, and one
    # datagram makes exactly one wake-up.
    port = free_udp_port()
    async with open_link(f"udpin:{LOOPBACK}:{port}") as link:
        reads: list[bytes] = []
        transport = link._transport
        recv = transport.recv

        def counted() -> bytes:
            data = recv()
            reads.append(data)
            return data

        transport.recv = counted  # type: ignore[method-assign]
        await asyncio.sleep(0.5)
        assert reads == []
        enc = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.sendto(enc.heartbeat_encode(2, 3, 0, 0, 4).pack(enc), (LOOPBACK, port))
        hb = await link.wait_heartbeat(timeout_s=3.0)
    assert hb.autopilot == 3
    assert len(reads) == 2 and reads[0] and reads[1] == b""  # the datagram, then "no more"


async def test_a_link_never_started_closes_cleanly() -> None:
    before = open_fds()
    link = MavlinkLink(f"udpin:{LOOPBACK}:{free_udp_port()}")
    assert open_fds() != before
    link.close()
    link.close()
    assert open_fds() == before
    with pytest.raises(LinkError, match="is closed"):
        link.start()


async def test_a_truncated_frame_does_not_swallow_the_next_datagram(fake: FakeAutopilot) -> None:
    async with linked(fake) as link:
        good = bytes(local_position(1).pack(mavlink2.MAVLink(None, 1, 1)))
        for i in range(2, 7):
            # Each datagram: a frame cut short, then, in the next datagram, a whole one.
            fake.send_raw(good[:20])
            fake.send(local_position(i, north_m=float(i)))
        pos = await wait_latest(link, lambda p: p.time_boot_ms == 6)
        assert pos.pos_ned_m[0] == pytest.approx(6.0)
        assert link.stats.accepted == 5
        assert link.stats.bad_data == 0  # the partial frames were forgotten, not misparsed


async def test_tcpin_link_serves_an_autopilot_that_connects_and_reconnects() -> None:
    port = free_tcp_port()
    tx = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    rx = mavlink2.MAVLink(None)
    hb = mavlink2.MAVLink_heartbeat_message(13, 3, 1, c.COPTER_MODE_GUIDED, 4, 3)
    async with open_link(f"tcpin:{LOOPBACK}:{port}", heartbeat_rate_hz=20.0) as link:
        for _ in range(2):
            autopilot = await asyncio.to_thread(
                socket.create_connection, (LOOPBACK, port), timeout=3.0
            )
            with autopilot:
                autopilot.sendall(bytes(hb.pack(tx)))
                got = await link.wait_heartbeat(timeout_s=3.0)
                assert got.mode == "GUIDED"
                data = await asyncio.to_thread(autopilot.recv, 4096)
                ours = [m for m in rx.parse_buffer(data) or [] if m.get_type() == "HEARTBEAT"]
                assert ours and ours[0].type == c.MAV_TYPE_ONBOARD_CONTROLLER


async def test_serial_link_over_a_pseudo_terminal() -> None:
    master, slave = os.openpty()
    tty.setraw(master)
    path = os.ttyname(slave)
    os.close(slave)
    tx = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    rx = mavlink2.MAVLink(None)
    try:
        async with open_link(f"{path},921600", heartbeat_rate_hz=20.0) as link:
            os.write(master, bytes(mavlink2.MAVLink_heartbeat_message(13, 12, 1, 0, 4, 3).pack(tx)))
            await link.wait_heartbeat(timeout_s=3.0)
            assert link.flavour is PX4
            link.send_setpoint((0.3, 0.0, 0.0), yaw_rad=0.0)
            got: list[Any] = []
            deadline = time.monotonic() + 3.0
            while not any(m.get_type() == "SET_POSITION_TARGET_LOCAL_NED" for m in got):
                assert time.monotonic() < deadline, "no setpoint reached the device"
                with contextlib.suppress(BlockingIOError):
                    os.set_blocking(master, False)
                    got += rx.parse_buffer(os.read(master, 4096)) or []
                await asyncio.sleep(0.01)
        sp = next(m for m in got if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED")
        assert sp.vx == pytest.approx(0.3)
    finally:
        os.close(master)


def test_the_service_path_loads_no_mavutil() -> None:
    # mavutil (pymavlink's connections) imports numpy: ~0.25 s and ~15 MB of start-up.
    code = (
        "import sys, fplir_companion.service.cycle_runner, fplir_companion.cli.main\n"
        "print(sorted(m for m in ('pymavlink.mavutil', 'serial') if m in sys.modules))\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=True
    )
    assert out.stdout.strip() == "[]"


# --- failures while in use -------------------------------------------------------------------


def mavlink_heartbeat(tx: Any, custom_mode: int = 5) -> bytes:
    """An ArduCopter HEARTBEAT frame packed by ``tx``."""
    return bytes(mavlink2.MAVLink_heartbeat_message(13, 3, 1, custom_mode, 4, 3).pack(tx))


async def until(cond: Callable[[], bool], what: str, timeout_s: float = 3.0) -> None:
    """Wait (bounded) for ``cond`` to hold."""
    deadline = time.monotonic() + timeout_s
    while not cond():
        assert time.monotonic() < deadline, f"{what}: not within {timeout_s} s"
        await asyncio.sleep(0.005)


async def test_tcp_link_reconnects_when_its_peer_closes(caplog: pytest.LogCaptureFixture) -> None:
    server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    server.bind((LOOPBACK, 0))
    server.listen(1)
    server.settimeout(3.0)
    port = server.getsockname()[1]
    tx = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    with server:
        async with open_link(
            f"tcp:{LOOPBACK}:{port}", heartbeat_rate_hz=20.0, reopen_period_s=0.05
        ) as link:
            for mode, name in ((5, "LOITER"), (4, "GUIDED")):
                conn, _ = await asyncio.to_thread(server.accept)
                with conn:
                    conn.sendall(mavlink_heartbeat(tx, mode))
                    got = await link.wait_heartbeat(timeout_s=3.0)
                    assert got.mode == name
                    assert link.connected
                # The autopilot went away: the link says so and connects again (the next
                # accept), without ending the body.

                def lost(n: int = 1 if name == "LOITER" else 2) -> bool:
                    return sum("lost: connection" in r.getMessage() for r in caplog.records) == n

                await until(lost, "the closed peer noticed")


async def test_tcp_peer_that_refuses_is_waited_for_then_used(
    caplog: pytest.LogCaptureFixture,
) -> None:
    port = free_tcp_port()
    url = f"tcp:{LOOPBACK}:{port}"
    tx = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    async with open_link(url, reopen_period_s=0.05) as link:
        assert not link.connected
        with pytest.raises(NoHeartbeat) as info:
            await link.wait_heartbeat(timeout_s=0.2)
        msg = str(info.value)
        assert msg.startswith(f"no HEARTBEAT from sysid 1 compid 1 on {url} within 0.2 s (")
        assert "refused" in msg and "\n" not in msg
        waiting = [r.getMessage() for r in caplog.records if "waiting for it" in r.getMessage()]
        assert len(waiting) == 1 and url in waiting[0] and "refused" in waiting[0]
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as server:
            server.bind((LOOPBACK, port))
            server.listen(1)
            server.settimeout(3.0)
            conn, _ = await asyncio.to_thread(server.accept)
            with conn:
                conn.sendall(mavlink_heartbeat(tx))
                assert (await link.wait_heartbeat(timeout_s=3.0)).mode == "LOITER"
                assert link.connected and link.waiting_reason is None


async def test_tcp_peer_reading_slowly_receives_only_whole_frames() -> None:
    # The autopilot's receive buffer and the link's send buffer are small, the burst is far
    # larger than both and the peer reads a little at a time: the link queues what fits, drops
    # whole frames beyond its bound, and the peer parses every byte it gets.
    n = 3000
    listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    listener.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    listener.bind((LOOPBACK, 0))
    listener.listen(1)
    listener.settimeout(3.0)
    port = listener.getsockname()[1]
    rx = mavlink2.MAVLink(None)
    rx.robust_parsing = True
    got: list[Any] = []
    expected: list[int] = []
    with listener:
        async with open_link(f"tcp:{LOOPBACK}:{port}") as link:
            conn, _ = await asyncio.to_thread(listener.accept)
            await until(lambda: link.connected, "connected")
            link._transport._sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 4096)  # type: ignore[union-attr]
            with conn:
                conn.settimeout(0.5)
                for i in range(n):
                    link.send_setpoint((i * 1e-3, 0.0, 0.0), yaw_rad=0.0)  # never blocks
                st = link.stats
                assert st.setpoints_sent + st.setpoints_unsent == n
                assert st.send_errors == st.setpoints_unsent > 0  # whole frames refused
                expected.append(st.setpoints_sent)

                def read_slowly() -> None:
                    deadline = time.monotonic() + 10.0
                    while time.monotonic() < deadline:
                        sps = [m for m in got if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"]
                        if len(sps) >= expected[0]:
                            return
                        try:
                            data = conn.recv(200)
                        except TimeoutError:
                            continue
                        if not data:
                            return
                        got.extend(rx.parse_buffer(data) or [])
                        time.sleep(0.0005)

                await asyncio.to_thread(read_slowly)
    assert not [m for m in got if m.get_type() == "BAD_DATA"]
    sps = [m for m in got if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"]
    assert len(sps) == expected[0]
    steps = [round(m.vx * 1e3) for m in sps]
    assert steps == sorted(set(steps))  # in order, none twice, none cut
    assert steps[0] == 0


async def test_udpin_second_sender_never_receives_a_setpoint(
    caplog: pytest.LogCaptureFixture,
) -> None:
    port = free_udp_port()
    stranger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    stranger.bind((LOOPBACK, 0))
    stranger.settimeout(0.5)
    stranger_at = "{}:{}".format(*stranger.getsockname())
    fake = FakeAutopilot().start(peer=(LOOPBACK, port))
    fake.heartbeat_rate_hz = 50.0
    # The stranger claims the autopilot's ids: heartbeats, and a position far away.
    spoof = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    try:
        async with open_link(f"udpin:{LOOPBACK}:{port}", heartbeat_rate_hz=20.0) as link:
            await link.wait_heartbeat(timeout_s=3.0)
            for i in range(20):
                stranger.sendto(mavlink_heartbeat(spoof, 4), (LOOPBACK, port))
                stranger.sendto(bytes(local_position(i, -99.0).pack(spoof)), (LOOPBACK, port))
            await until(lambda: link.stats.strangers >= 40, "the stranger's datagrams read")
            for _ in range(5):
                link.send_setpoint((0.1, 0.0, 0.0), 0.0)
            await fake.await_until(lambda: len(fake.of_type("SET_POSITION_TARGET_LOCAL_NED")) >= 5)
            assert link.latest(LocalPosition) is None  # nothing of the stranger's taken
        with pytest.raises(TimeoutError):
            stranger.recv(65536)  # not a setpoint, not a heartbeat: nothing
    finally:
        fake.stop()
        stranger.close()
    named = [r.getMessage() for r in caplog.records if stranger_at in r.getMessage()]
    assert len(named) == 1 and "not the autopilot" in named[0]


async def test_time_boot_ms_going_back_asks_again_for_the_intervals(fake: FakeAutopilot) -> None:
    def intervals() -> list[tuple[float, float]]:
        return [
            (m.param1, m.param2)
            for m in fake.of_type("COMMAND_LONG")
            if m.command == c.MAV_CMD_SET_MESSAGE_INTERVAL
        ]

    async with linked(fake) as link:
        await link.request_message_interval(c.MSG_ID_LOCAL_POSITION_NED, 20.0)
        await link.request_message_interval(c.MSG_ID_ATTITUDE, 10.0)
        asked = [(32.0, 50_000.0), (30.0, 100_000.0)]
        assert intervals() == asked
        q = link.subscribe()
        fake.send(local_position(600_000))
        await wait_latest(link, lambda p: p.time_boot_ms == 600_000)
        fake.send(local_position(1_500))  # the autopilot started again
        await wait_latest(link, lambda p: p.time_boot_ms == 1_500)
        await fake.await_until(lambda: len(intervals()) == 4)
        assert intervals() == asked + asked
        seen = [m for m in (q.get_nowait() for _ in range(q.qsize())) if type(m) is not CommandAck]
        assert [type(m).__name__ for m in seen] == [
            "LocalPosition",
            "AutopilotReboot",
            "LocalPosition",
        ]
        reboot = seen[1]
        assert isinstance(reboot, AutopilotReboot)
        assert (reboot.boot, reboot.time_boot_ms) == (1, 1_500)
        assert "from 600000 to 1500 ms" in reboot.reason
        assert link.boot_count == 1


async def test_serial_device_missing_is_waited_for_then_used(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    device = tmp_path / "ttyACM0"
    url = f"{device},921600"
    tx = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    rx = mavlink2.MAVLink(None)
    async with open_link(url, heartbeat_rate_hz=20.0, reopen_period_s=0.05) as link:
        with pytest.raises(NoHeartbeat, match="No such file or directory"):
            await link.wait_heartbeat(timeout_s=0.2)
        assert not link.connected
        waiting = [r.getMessage() for r in caplog.records if "waiting for it" in r.getMessage()]
        assert len(waiting) == 1 and str(device) in waiting[0]
        master, slave = os.openpty()  # the device appears
        tty.setraw(master)
        os.symlink(os.ttyname(slave), device)
        os.close(slave)
        try:
            await until(lambda: link.connected, "the device opened")
            os.write(master, mavlink_heartbeat(tx))
            await link.wait_heartbeat(timeout_s=3.0)
            link.send_setpoint((0.3, 0.0, 0.0), yaw_rad=0.0)
            got: list[Any] = []
            os.set_blocking(master, False)

            def setpoint_read() -> bool:
                with contextlib.suppress(BlockingIOError):
                    got.extend(rx.parse_buffer(os.read(master, 4096)) or [])
                return any(m.get_type() == "SET_POSITION_TARGET_LOCAL_NED" for m in got)

            await until(setpoint_read, "a setpoint on the device")
        finally:
            os.close(master)
    sp = next(m for m in got if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED")
    assert sp.vx == pytest.approx(0.3)
