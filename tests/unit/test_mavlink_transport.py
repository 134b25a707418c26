"""The link's transports over loopback and a pseudo-terminal: URLs, who is answered, peers that
come and go, and that nothing stays open, whether an open fails or a transport closes.

Every wait has a deadline (``wait_readable``); sockets are plain loopback ones on free ports.
"""

from __future__ import annotations

import contextlib
import os
import select
import socket
import time
import tty
from collections.abc import Iterator

import pytest

from fplir_companion.errors import LinkError
from fplir_companion.mavlink.transport import (
    PeerLost,
    Serial,
    TcpClient,
    TcpServer,
    Transport,
    UdpClient,
    UdpServer,
    Unavailable,
    open_transport,
    parse_url,
)
from fplir_companion.sim.sitl_process import free_tcp_port, free_udp_port

pytestmark = pytest.mark.timeout(20)

LOOPBACK = "127.0.0.1"


def open_fds() -> set[str]:
    return set(os.listdir("/proc/self/fd"))


def wait_readable(fd: int, timeout_s: float = 3.0) -> None:
    readable, _, _ = select.select([fd], [], [], timeout_s)
    assert readable, f"fd {fd} not readable within {timeout_s} s"


def recv_some(t: Transport, timeout_s: float = 3.0) -> bytes:
    """The first non-empty ``recv`` (a TCP server accepts on an earlier, empty one)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        wait_readable(t.fileno(), max(0.0, deadline - time.monotonic()))
        data = t.recv()
        if data:
            return data
    raise AssertionError("nothing received in time")


@contextlib.contextmanager
def opened(url: str) -> Iterator[Transport]:
    t = open_transport(url)
    try:
        yield t
    finally:
        t.close()


def udp_socket() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind((LOOPBACK, 0))
    s.settimeout(3.0)
    return s


# --- URLs --------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("url", "reason"),
    [
        ("udpin:127.0.0.1", "udpin needs HOST:PORT, got '127.0.0.1'"),
        ("udpin:127.0.0.1:99999", "port must be 1..65535, got 99999"),
        ("udpin:127.0.0.1:0", "port must be a positive integer, got '0'"),
        ("udpout:127.0.0.1:x", "port must be a positive integer, got 'x'"),
        ("udpout::14550", "udpout needs the host to reach"),
        ("tcp::5760", "tcp needs the host to reach"),
        ("udpin:192.0.2.1:14550", "Cannot assign requested address"),
        ("ws:127.0.0.1:80", "unknown scheme 'ws': use udpin:HOST:PORT"),
        ("localhost", "not a MAVLink URL: use udpin:HOST:PORT"),
        ("/dev/ttyACM0,fast", "baud rate must be a positive integer, got 'fast'"),
        ("/nonexistent/ttyACM9,921600", "could not open port /nonexistent/ttyACM9"),
    ],
)
def test_a_bad_url_is_one_line_naming_it(url: str, reason: str) -> None:
    before = open_fds()
    with pytest.raises(LinkError) as info:
        open_transport(url)
    msg = str(info.value)
    assert msg.startswith(f"cannot open MAVLink connection {url!r}: ")
    assert reason in msg
    assert "\n" not in msg
    assert open_fds() == before


def test_what_is_worth_waiting_for_is_unavailable_and_mistakes_are_not() -> None:
    holder = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    holder.bind((LOOPBACK, 0))
    with holder:
        waitable = [f"tcp:{LOOPBACK}:{free_tcp_port()}", "/nonexistent/ttyACM9,921600"]
        mistakes = [f"udpin:{LOOPBACK}:{holder.getsockname()[1]}", "udpin:192.0.2.1:14550"]
        for url in waitable:
            with pytest.raises(Unavailable):
                open_transport(url)
        for url in mistakes:
            with pytest.raises(LinkError) as info:
                open_transport(url)
            assert not isinstance(info.value, Unavailable), url


def test_parsing_a_url_opens_nothing() -> None:
    before = open_fds()
    ep = parse_url(f"tcp:{LOOPBACK}:5760")
    assert (ep.kind, ep.host, ep.port) == ("tcp", LOOPBACK, 5760)
    assert parse_url("udp:0.0.0.0:14550").kind == "udpin"
    assert (parse_url("/dev/ttyACM0").kind, parse_url("/dev/ttyACM0").port) == ("serial", 115200)
    with pytest.raises(LinkError, match="cannot open MAVLink connection 'udpin:x': udpin needs"):
        parse_url("udpin:x")
    assert open_fds() == before


def test_each_scheme_opens_its_transport() -> None:
    server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    server.bind((LOOPBACK, 0))
    server.listen(1)
    with server:
        tcp_url = f"tcp:{LOOPBACK}:{server.getsockname()[1]}"
        kinds = {
            f"udpin:{LOOPBACK}:{free_udp_port()}": UdpServer,
            f"udp:{LOOPBACK}:{free_udp_port()}": UdpServer,
            f"udpout:{LOOPBACK}:{free_udp_port()}": UdpClient,
            f"udpbcast:{LOOPBACK}:{free_udp_port()}": UdpServer,
            tcp_url: TcpClient,
            f"tcpin:{LOOPBACK}:{free_tcp_port()}": TcpServer,
        }
        for url, kind in kinds.items():
            with opened(url) as t:
                assert type(t) is kind, url
                assert t.datagrams is url.startswith("udp"), url


# --- nothing stays open ------------------------------------------------------------------------


def test_a_failed_open_leaves_no_socket_behind() -> None:
    # Each fails after its socket exists: a refused connect, taken ports, a foreign address.
    holder = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    holder.bind((LOOPBACK, 0))
    listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    listener.bind((LOOPBACK, 0))
    listener.listen(1)
    urls = [
        f"tcp:{LOOPBACK}:{free_tcp_port()}",
        f"udpin:{LOOPBACK}:{holder.getsockname()[1]}",
        f"tcpin:{LOOPBACK}:{listener.getsockname()[1]}",
        "udpin:192.0.2.1:14550",
    ]
    try:
        before = open_fds()
        for url in urls:
            with pytest.raises(LinkError, match="cannot open MAVLink connection"):
                open_transport(url)
        assert open_fds() == before
    finally:
        holder.close()
        listener.close()


def test_close_releases_every_descriptor_and_is_idempotent() -> None:
    before = open_fds()
    for url in (
        f"udpin:{LOOPBACK}:{free_udp_port()}",
        f"udpout:{LOOPBACK}:{free_udp_port()}",
        f"tcpin:{LOOPBACK}:{free_tcp_port()}",
    ):
        t = open_transport(url)
        assert open_fds() != before
        t.close()
        t.close()
        assert open_fds() == before, url


def test_a_taken_udpin_port_is_refused_even_if_shareable() -> None:
    # Held as pymavlink holds a udpin port (SO_REUSEADDR), which Linux would let us share.
    holder = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    holder.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    holder.bind((LOOPBACK, 0))
    port = holder.getsockname()[1]
    with holder, pytest.raises(LinkError) as info:
        open_transport(f"udpin:{LOOPBACK}:{port}")
    assert str(info.value) == (
        f"cannot open MAVLink connection 'udpin:{LOOPBACK}:{port}': "
        f"UDP port {port} is already bound by another process"
    )


# --- UDP ---------------------------------------------------------------------------------------


def test_udpin_answers_only_the_autopilot_once_heard() -> None:
    port = free_udp_port()
    autopilot, stranger = udp_socket(), udp_socket()
    with autopilot, stranger, opened(f"udpin:{LOOPBACK}:{port}") as t:
        assert t.awaiting_peer
        t.send(b"dropped: nobody heard yet")
        stranger.sendto(b"stranger", (LOOPBACK, port))
        assert recv_some(t) == b"stranger"  # read (the link filters it), never answered
        t.send(b"still dropped")
        autopilot.sendto(b"autopilot", (LOOPBACK, port))
        assert recv_some(t) == b"autopilot"
        t.heard_autopilot()
        assert not t.awaiting_peer
        t.send(b"reply")
        assert autopilot.recvfrom(100) == (b"reply", (LOOPBACK, port))
        stranger.setblocking(False)
        with pytest.raises(BlockingIOError):
            stranger.recv(100)
        autopilot.setblocking(False)
        with pytest.raises(BlockingIOError):
            autopilot.recv(100)  # the two dropped sends never went anywhere


def test_udpout_talks_to_its_address_only() -> None:
    autopilot, stranger = udp_socket(), udp_socket()
    with autopilot, stranger, opened(f"udpout:{LOOPBACK}:{autopilot.getsockname()[1]}") as t:
        assert not t.awaiting_peer
        t.send(b"hello")
        data, addr = autopilot.recvfrom(100)
        assert data == b"hello"
        stranger.sendto(b"stranger", addr)  # connected: the kernel drops it
        autopilot.sendto(b"reply", addr)
        assert recv_some(t) == b"reply"
        assert t.recv() == b""


def test_udpout_to_nobody_refuses_with_an_oserror_and_never_spins() -> None:
    # The kernel reports the ICMP "port unreachable" of one datagram on a later send: an
    # OSError the link counts as a send error; reading clears it too.
    with opened(f"udpout:{LOOPBACK}:{free_udp_port()}") as t:
        refused = 0
        for _ in range(3):
            try:
                t.send(b"anyone?")
            except ConnectionRefusedError:
                refused += 1
            time.sleep(0.01)
        assert refused >= 1
        assert t.recv() == b""
        readable, _, _ = select.select([t.fileno()], [], [], 0.0)
        if readable:  # a pending ICMP error: reading clears it
            assert t.recv() == b""


def test_udpbcast_sends_to_its_address_until_the_autopilot_is_heard() -> None:
    autopilot = udp_socket()
    with autopilot, opened(f"udpbcast:{LOOPBACK}:{autopilot.getsockname()[1]}") as t:
        assert not t.awaiting_peer
        t.send(b"anyone?")
        data, addr = autopilot.recvfrom(100)
        assert data == b"anyone?"
        answerer = udp_socket()
        with answerer:
            answerer.sendto(b"me", addr)
            assert recv_some(t) == b"me"
            t.heard_autopilot()
            t.send(b"to you")
            assert answerer.recvfrom(100)[0] == b"to you"


# --- TCP ---------------------------------------------------------------------------------------


def test_tcp_client_reads_and_fails_when_the_autopilot_closes() -> None:
    server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    server.bind((LOOPBACK, 0))
    server.listen(1)
    server.settimeout(3.0)
    with server, opened(f"tcp:{LOOPBACK}:{server.getsockname()[1]}") as t:
        conn, _ = server.accept()
        with conn:
            conn.settimeout(3.0)
            t.send(b"ping")
            assert conn.recv(100) == b"ping"
            conn.sendall(b"pong")
            assert recv_some(t) == b"pong"
        wait_readable(t.fileno())
        with pytest.raises(PeerLost, match="connection closed by the autopilot"):
            t.recv()


def test_tcpin_serves_one_peer_then_the_next() -> None:
    port = free_tcp_port()
    with opened(f"tcpin:{LOOPBACK}:{port}") as t:
        listening_fd = t.fileno()
        assert t.awaiting_peer
        t.send(b"dropped: no peer")
        for name in (b"first", b"second"):
            peer = socket.create_connection((LOOPBACK, port), timeout=3.0)
            with peer:
                peer.sendall(name)
                assert recv_some(t) == name
                assert t.fileno() != listening_fd
                assert not t.awaiting_peer
                t.send(b"hello " + name)
                assert peer.recv(100) == b"hello " + name
            # The peer left: the transport notices and listens again.
            deadline = time.monotonic() + 3.0
            while t.fileno() != listening_fd:
                assert time.monotonic() < deadline, "the departed peer was never dropped"
                wait_readable(t.fileno())
                assert t.recv() == b""
            assert t.awaiting_peer


# --- serial ------------------------------------------------------------------------------------


@pytest.fixture
def pty_pair() -> Iterator[tuple[int, str]]:
    """A pseudo-terminal: the master's fd and the slave's path (the "device")."""
    master, slave = os.openpty()
    tty.setraw(master)
    path = os.ttyname(slave)
    os.close(slave)
    try:
        yield master, path
    finally:
        os.close(master)


def test_serial_reads_and_writes_the_device(pty_pair: tuple[int, str]) -> None:
    master, path = pty_pair
    with opened(f"{path},57600") as t:
        assert isinstance(t, Serial)
        assert not t.datagrams
        assert t.recv() == b""
        os.write(master, b"from the autopilot")
        got = b""
        while len(got) < len(b"from the autopilot"):
            got += recv_some(t)
        assert got == b"from the autopilot"
        t.send(b"from us")
        wait_readable(master)
        assert os.read(master, 100) == b"from us"


def test_serial_device_is_opened_exclusively(pty_pair: tuple[int, str]) -> None:
    _, path = pty_pair
    before = open_fds()
    with opened(path) as t:
        assert isinstance(t, Serial)
        with pytest.raises(LinkError, match="Could not exclusively lock port"):
            open_transport(f"{path},115200")
    assert open_fds() == before
