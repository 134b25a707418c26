"""``sim.ardupilot_bridges.TcpServeBridge``: one ArduCopter serial port (UDP) served to TCP clients.

No ArduCopter here: a UDP socket on loopback plays its serial port (the bridge's inner socket
is in the root namespace, ``netns=None``), and raw TCP sockets play the clients, so every frame
that crosses the bridge can be checked byte for byte. Every wait is bounded; the real
ArduCopter behind the bridge is in ``test_fplir_ardupilot.py``.
"""

from __future__ import annotations

import select
import socket
import time
from collections.abc import Iterator

import pytest

from fplir_companion.mavlink._dialect import mavlink2
from fplir_companion.sim.ardupilot_bridges import TcpServeBridge, split_mavlink_frames
from tests.integration.waits import wait_until_blocking

pytestmark = [pytest.mark.integration, pytest.mark.timeout(60)]

LOOPBACK = "127.0.0.1"
WAIT_S = 10.0
#: What a client that does not read may have queued beyond its socket buffer, in this test.
SMALL_PENDING = 4096


def _param_value(index: int, sysid: int = 7) -> bytes:
    """A PARAM_VALUE frame from ``sysid`` numbered ``index``."""
    mav = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=1)
    return bytes(mav.param_value_encode(b"SEQ", float(index), 9, 65535, index).pack(mav))


def _bulky(index: int) -> bytes:
    """An ENCAPSULATED_DATA frame (267 bytes) numbered ``index`` (0-65535)."""
    mav = mavlink2.MAVLink(None, srcSystem=7, srcComponent=1)
    return bytes(mav.encapsulated_data_encode(index, b"\x55" * 253).pack(mav))


def _param_request(sysid: int, name: bytes) -> bytes:
    """A PARAM_REQUEST_READ for ``name`` from ground station ``sysid``."""
    mav = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=190)
    return bytes(mav.param_request_read_encode(7, 1, name, -1).pack(mav))


class _Rig:
    """A bridge, the UDP socket that plays ArduCopter's serial port, and TCP clients."""

    def __init__(self, max_pending_bytes: int = 1 << 20) -> None:
        listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        listener.bind((LOOPBACK, 0))
        listener.listen(8)
        self.bridge = TcpServeBridge(listener, 0, None, max_pending_bytes)
        self.bridge.start()
        self.autopilot = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.autopilot.bind((LOOPBACK, 0))
        self.clients: list[socket.socket] = []

    def connect(self, rcvbuf: int | None = None) -> socket.socket:
        c = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        if rcvbuf is not None:
            c.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
        c.settimeout(WAIT_S)
        want = self.bridge.stats().accepted + 1
        c.connect(self.bridge.address)
        self.clients.append(c)
        wait_until_blocking(lambda: self.bridge.stats().accepted >= want, WAIT_S, "the accept")
        return c

    def from_autopilot(self, data: bytes) -> None:
        self.autopilot.sendto(data, (LOOPBACK, self.bridge.inner_port))

    def to_autopilot(self, count: int) -> list[bytes]:
        """The next ``count`` datagrams the bridge sent to the autopilot (bounded)."""
        got = []
        deadline = time.monotonic() + WAIT_S
        while len(got) < count:
            left = deadline - time.monotonic()
            assert left > 0, f"only {len(got)} of {count} datagrams reached the autopilot"
            if select.select([self.autopilot], [], [], left)[0]:
                got.append(self.autopilot.recv(65536))
        return got

    def close(self) -> None:
        for c in self.clients:
            c.close()
        self.autopilot.close()
        self.bridge.close()


@pytest.fixture
def rig() -> Iterator[_Rig]:
    r = _Rig()
    try:
        yield r
    finally:
        r.close()


def _read_exactly(c: socket.socket, n: int) -> bytes:
    """``n`` bytes from ``c`` (its timeout bounds each read)."""
    buf = b""
    while len(buf) < n:
        chunk = c.recv(n - len(buf))
        assert chunk, f"the connection closed after {len(buf)} of {n} bytes"
        buf += chunk
    return buf


def _assert_eof(c: socket.socket) -> None:
    """``c`` is closed by the far end (what is still queued is read first; bounded)."""
    deadline = time.monotonic() + WAIT_S
    while time.monotonic() < deadline:
        if select.select([c], [], [], 0.2)[0]:
            try:
                if c.recv(65536) == b"":
                    return
            except ConnectionResetError:
                return
    pytest.fail("the bridge did not close the client's connection")


def test_every_client_gets_every_frame_and_its_messages_arrive_whole(rig: _Rig) -> None:
    a, b = rig.connect(), rig.connect()
    frames = [_param_value(i) for i in range(3)]
    rig.from_autopilot(b"".join(frames))
    for c in (a, b):
        assert _read_exactly(c, sum(map(len, frames))) == b"".join(frames)

    # A's message in two pieces with all of B's in between: each reaches the autopilot whole,
    # as one datagram of its own.
    msg_a, msg_b = _param_request(250, b"FRAME_CLASS"), _param_request(251, b"MAV_SYSID")
    a.sendall(msg_a[:7])
    b.sendall(msg_b)
    a.sendall(msg_a[7:])
    assert sorted(rig.to_autopilot(2)) == sorted([msg_a, msg_b])

    # Bytes that are no valid message are dropped (stray bytes, a frame with a bad CRC); the
    # messages after them go through.
    corrupt = bytearray(msg_a)
    corrupt[-1] ^= 0xFF
    b.sendall(b"stray bytes" + msg_b + bytes(corrupt) + msg_a)
    assert rig.to_autopilot(2) == [msg_b, msg_a]
    wait_until_blocking(
        lambda: rig.bridge.stats().messages_to_autopilot == 4, WAIT_S, "the bridge's count"
    )
    assert rig.bridge.stats().dropped_to_autopilot == 0


def test_a_client_leaving_does_not_disturb_the_others(rig: _Rig) -> None:
    a, b = rig.connect(), rig.connect()
    rig.from_autopilot(_param_value(0))
    for c in (a, b):
        assert _read_exactly(c, len(_param_value(0))) == _param_value(0)
    a.close()
    rig.clients.remove(a)
    # The bridge finds A gone (EOF) and closes it alone.
    wait_until_blocking(lambda: rig.bridge.stats().clients == 1, WAIT_S, "A to be dropped")
    for i in range(1, 4):
        rig.from_autopilot(_param_value(i))
        assert _read_exactly(b, len(_param_value(i))) == _param_value(i)
    msg = _param_request(251, b"MAV_SYSID")
    b.sendall(msg)
    assert rig.to_autopilot(1) == [msg]
    # A new client is served as the first ones were.
    c = rig.connect()
    rig.from_autopilot(_param_value(9))
    for peer in (b, c):
        assert _read_exactly(peer, len(_param_value(9))) == _param_value(9)


def test_a_client_that_does_not_read_loses_whole_frames_only() -> None:
    rig = _Rig(max_pending_bytes=SMALL_PENDING)
    try:
        slow = rig.connect(rcvbuf=4096)
        reader = rig.connect()
        # More than the kernel buffers on loopback take for a client that does not read (about
        # 3 MB here): 20000 frames of 267 bytes.
        frames = [_bulky(i) for i in range(20000)]
        per_datagram = 200
        got = b""
        for k in range(0, len(frames), per_datagram):
            batch = frames[k : k + per_datagram]
            want = rig.bridge.stats().frames_to_clients + len(batch)
            rig.from_autopilot(b"".join(batch))
            wait_until_blocking(
                lambda w=want: rig.bridge.stats().frames_to_clients >= w,
                WAIT_S,
                "the bridge to take the datagram",
            )
            got += _read_exactly(reader, sum(map(len, batch)))
        # The client that reads gets every frame, in order.
        assert got == b"".join(frames)
        stats = rig.bridge.stats()
        assert stats.dropped_to_clients > 0, "the slow client was never over its bound"

        # The slow one: whole frames, in order, with gaps.
        slow.setblocking(False)
        received = b""
        deadline = time.monotonic() + WAIT_S
        while time.monotonic() < deadline:
            if not select.select([slow], [], [], 0.5)[0]:
                break
            chunk = slow.recv(65536)
            if not chunk:
                break
            received += chunk
        chunks, rest = split_mavlink_frames(received)
        assert rest == b""
        index = {f: i for i, f in enumerate(frames)}
        seq = [index[c] for c in chunks]  # KeyError: a chunk that is not one whole frame
        assert seq == sorted(seq) and len(seq) < len(frames)
        assert len(frames) - len(seq) == stats.dropped_to_clients
    finally:
        rig.close()


def test_close_closes_every_client_and_the_listener() -> None:
    rig = _Rig()
    a, b = rig.connect(), rig.connect()
    address = rig.bridge.address
    rig.bridge.close()
    for c in (a, b):
        _assert_eof(c)
    with socket.socket() as probe, pytest.raises(ConnectionRefusedError):
        probe.connect(address)
    rig.close()  # idempotent
