"""The byte transports of a MAVLink link: UDP, TCP and serial, owned by the link.

``parse_url(url)`` checks a connection URL and returns its ``Endpoint`` (no socket yet);
``Endpoint.open`` (``open_async`` for the link's reconnections) opens one of:

=========================  ==================================================================
``udpin:HOST:PORT``        bind (exclusively); answer the autopilot once it sent a HEARTBEAT
``udp:HOST:PORT``          the same (pymavlink's legacy spelling)
``udpout:HOST:PORT``       a connected UDP socket: send there, receive its replies
``udpbcast:HOST:PORT``     broadcast there until the autopilot is heard, then answer it only
``tcp:HOST:PORT``          a TCP client (each connect attempt bounded)
``tcpin:HOST:PORT``        a TCP server: accept one peer at a time
``/dev/ttyACM0,921600``    a serial device (pyserial, imported only for these), baud optional
=========================  ==================================================================

Every transport has the same small interface (``Transport``): ``fileno`` to wait on (it may
change: a TCP server waits on its listening socket until a peer connects), ``recv`` (never
blocks: the bytes available, ``b""`` when none; ``PeerLost`` when the autopilot's end went away,
so the link opens the endpoint again), ``send`` (one encoded frame, never blocks; an ``OSError``
when the frame could not go out, which the link counts), ``flush`` (the stream transports'
queued bytes, when ``wants_write``), ``close`` (idempotent). The link calls all of them from its
event loop's thread; the TCP server's lock keeps a send safe from another thread too.

Streams (TCP, serial) write whole frames: what the kernel does not take at once waits, in
order, in a bounded queue (``TX_QUEUE_BYTES``) that the event loop drains when the descriptor
is writable; a frame that does not fit is refused whole (``SendBufferFull``), so a partial write
never cuts or interleaves frames and a peer that stops reading never blocks the control loop.

Every failure to open is a ``LinkError`` of one line, ``cannot open MAVLink connection 'URL':
reason``, and leaves no socket or file open behind it. ``Unavailable`` (a ``LinkError``) marks
the failures worth waiting for: a serial device that does not exist (yet) or cannot be opened,
a TCP peer that refuses or cannot be reached. A malformed URL, a port held by another process
or a serial device locked by one are mistakes, raised as plain ``LinkError``.
"""

from __future__ import annotations

import asyncio
import contextlib
import errno
import importlib
import os
import socket
import threading
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

from fplir_companion.errors import LinkError

#: Kernel receive buffer asked for, so a 2000 msg/s stream survives a busy event loop.
RX_SOCKET_BUFFER_BYTES = 4 * 1024 * 1024
#: The longest a TCP connect may take (s).
TCP_CONNECT_TIMEOUT_S = 5.0
#: Serial speed when the URL names none (pymavlink's default).
DEFAULT_BAUD = 115200
#: Bytes a stream transport queues behind the kernel's buffer before refusing frames: about
#: 3 s of setpoints and heartbeats at 20 Hz; older commands than that are not worth sending.
TX_QUEUE_BYTES = 4096
#: Largest read at once: a UDP datagram always fits.
_READ_BYTES = 65536
#: Serial open errors that mean "not there (yet)": no such device, not enumerated yet, its
#: permissions not set by udev yet, or gone while opening.
_SERIAL_WAITABLE = frozenset({errno.ENOENT, errno.ENODEV, errno.ENXIO, errno.EACCES, errno.EIO})

_USAGE = (
    "use udpin:HOST:PORT, udpout:HOST:PORT, udpbcast:HOST:PORT, tcp:HOST:PORT, tcpin:HOST:PORT "
    "or a serial device like /dev/ttyACM0,921600"
)


class Unavailable(LinkError):
    """The URL is right but its device or peer is not there (yet): worth waiting for."""


class PeerLost(LinkError):
    """The autopilot's end went away (a TCP peer closed, a serial device vanished)."""


class SendBufferFull(OSError):
    """A stream's send queue is full: the frame was refused whole, nothing of it written."""

    def __init__(self, queued_bytes: int) -> None:
        super().__init__(
            errno.ENOBUFS, f"send queue full ({queued_bytes} bytes waiting): frame dropped"
        )


class Transport(Protocol):
    """What the link needs of a transport."""

    #: Each ``recv`` returns whole datagrams: a MAVLink frame never spans two of them.
    datagrams: bool
    #: The peer is learnt from the senders (udpin, udpbcast), not fixed by the URL.
    learns_peer: bool

    def fileno(self) -> int:
        """The descriptor to wait on for ``recv`` (may change between calls)."""
        ...

    def recv(self) -> bytes:
        """The bytes available now, ``b""`` if none (never blocks).

        Raises ``PeerLost`` when the autopilot's end is gone (reopen the endpoint).
        """
        ...

    def send(self, buf: bytes) -> None:
        """Send one encoded frame, whole or not at all (dropped while nobody can receive it).

        Raises ``OSError`` when the frame could not go out.
        """
        ...

    @property
    def wants_write(self) -> bool:
        """Bytes are queued: call ``flush`` when ``fileno`` is writable."""
        ...

    def flush(self) -> None:
        """Write what the kernel takes of the queued bytes (never blocks)."""
        ...

    def close(self) -> None:
        """Release the descriptors (idempotent)."""
        ...

    @property
    def sender(self) -> object | None:
        """The address the last ``recv`` came from (``learns_peer`` transports; else None)."""
        ...

    @property
    def peer(self) -> object | None:
        """The address sends go to once learnt (``learns_peer`` transports; else None)."""
        ...

    def heard_autopilot(self) -> None:
        """The last ``recv`` carried the autopilot's HEARTBEAT: answer its sender from now on."""
        ...

    @property
    def awaiting_peer(self) -> bool:
        """Whether sends are dropped for now, for want of a peer (udpin, tcpin)."""
        ...


# --- whole frames on a stream ---------------------------------------------------------------


def _written(write: Callable[[Any], int], data: Any) -> int:
    """Bytes ``write`` took of ``data``; 0 when the descriptor is full."""
    try:
        return write(data)
    except (BlockingIOError, InterruptedError):
        return 0


class TxQueue:
    """Frames waiting for a stream descriptor, bounded, written from the front in order.

    Only the front frame can be partly written; a frame is queued whole or refused whole, so
    the bytes on the wire are always a run of whole frames.
    """

    def __init__(self, limit_bytes: int = TX_QUEUE_BYTES) -> None:
        self._limit_bytes = limit_bytes
        self._frames: deque[bytes] = deque()
        self._head_offset = 0
        self._bytes = 0

    @property
    def queued_bytes(self) -> int:
        """Bytes not yet written."""
        return self._bytes

    def __bool__(self) -> bool:
        return bool(self._frames)

    def write(self, frame: bytes, write: Callable[[Any], int]) -> None:
        """Write ``frame`` now if nothing waits, else queue it behind the others.

        Raises
        ------
        SendBufferFull
            If the frame does not fit: nothing of it is written or queued.
        OSError
            From ``write`` (a broken peer); the frame is not queued.
        """
        if self._frames:
            if self._bytes + len(frame) > self._limit_bytes:
                raise SendBufferFull(self._bytes)
            self._frames.append(frame)
            self._bytes += len(frame)
            return
        n = _written(write, frame)
        if n < len(frame):
            self._frames.append(frame)
            self._head_offset = n
            self._bytes = len(frame) - n

    def flush(self, write: Callable[[Any], int]) -> None:
        """Write queued bytes until the descriptor is full or the queue empty."""
        while self._frames:
            head = self._frames[0]
            n = _written(write, memoryview(head)[self._head_offset :])
            if n == 0:
                return
            self._head_offset += n
            self._bytes -= n
            if self._head_offset < len(head):
                return  # the kernel took part of it: full for now
            self._frames.popleft()
            self._head_offset = 0

    def clear(self) -> None:
        """Forget everything queued (the stream it was for is gone)."""
        self._frames.clear()
        self._head_offset = 0
        self._bytes = 0


# --- UDP ------------------------------------------------------------------------------------


class _PeerKnown:
    """Defaults for a transport whose peer is fixed by the URL (udpout, tcp, serial)."""

    learns_peer = False

    @property
    def sender(self) -> object | None:
        return None

    @property
    def peer(self) -> object | None:
        return None

    def heard_autopilot(self) -> None:
        """Nothing to learn: the peer is the URL's."""

    @property
    def awaiting_peer(self) -> bool:
        return False


class _Unbuffered:
    """Datagrams go out at once or not at all: nothing is ever queued."""

    @property
    def wants_write(self) -> bool:
        return False

    def flush(self) -> None:
        """Nothing queued."""


class _Udp(_Unbuffered):
    """A UDP socket: one ``recv`` is one datagram."""

    datagrams = True

    def __init__(self, sock: Any) -> None:
        self._sock = sock
        self._sender: Any = None
        sock.setblocking(False)
        with contextlib.suppress(OSError):
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RX_SOCKET_BUFFER_BYTES)

    def fileno(self) -> int:
        fd: int = self._sock.fileno()
        return fd

    def recv(self) -> bytes:
        try:
            data, self._sender = self._sock.recvfrom(_READ_BYTES)
        except (BlockingIOError, InterruptedError, ConnectionRefusedError):
            # ConnectionRefused: an ICMP "port unreachable" for an earlier send (udpout to an
            # autopilot not up yet); reading it clears it.
            return b""
        data_bytes: bytes = data
        return data_bytes

    def send(self, buf: bytes) -> None:
        raise NotImplementedError

    def close(self) -> None:
        self._sock.close()


class UdpServer(_Udp):
    """``udpin`` (and ``udpbcast``): replies go to the autopilot only, once it has been heard.

    The link decides who the autopilot is (the first address that sent its HEARTBEAT) and
    calls ``heard_autopilot`` after that datagram; whoever else writes to the port (a
    stranger, a ground station) is read, filtered out by the link, and never answered.
    ``udpbcast`` sends to its broadcast address until then.
    """

    learns_peer = True

    def __init__(self, sock: Any, broadcast_to: tuple[str, int] | None = None) -> None:
        super().__init__(sock)
        self._broadcast_to = broadcast_to
        self._peer: Any = None

    @property
    def sender(self) -> object | None:
        return self._sender  # type: ignore[no-any-return]

    @property
    def peer(self) -> object | None:
        return self._peer  # type: ignore[no-any-return]

    def send(self, buf: bytes) -> None:
        dest = self._peer or self._broadcast_to
        if dest is not None:
            self._sock.sendto(buf, dest)

    def heard_autopilot(self) -> None:
        # One attribute, replaced whole: a sender on another thread sees the old or the new.
        self._peer = self._sender

    @property
    def awaiting_peer(self) -> bool:
        return self._peer is None and self._broadcast_to is None


class UdpClient(_PeerKnown, _Udp):
    """``udpout``: a connected socket, so only the autopilot's replies are received.

    A send refused because nobody listens there (an ICMP error of an earlier datagram) is an
    ``OSError`` like any other: the link counts it.
    """

    def send(self, buf: bytes) -> None:
        self._sock.send(buf)


# --- TCP ------------------------------------------------------------------------------------


class TcpClient(_PeerKnown):
    """``tcp``: one connection; the autopilot closing it is ``PeerLost`` (the link reconnects)."""

    datagrams = False

    def __init__(self, sock: Any, tx_limit_bytes: int = TX_QUEUE_BYTES) -> None:
        self._sock = sock
        self._tx = TxQueue(tx_limit_bytes)

    def fileno(self) -> int:
        fd: int = self._sock.fileno()
        return fd

    def recv(self) -> bytes:
        try:
            data: bytes = self._sock.recv(_READ_BYTES)
        except (BlockingIOError, InterruptedError):
            return b""
        except OSError as exc:
            raise PeerLost(f"connection to the autopilot broken: {exc}") from None
        if not data:
            raise PeerLost("connection closed by the autopilot")
        return data

    def send(self, buf: bytes) -> None:
        self._tx.write(buf, self._sock.send)

    @property
    def wants_write(self) -> bool:
        return bool(self._tx)

    def flush(self) -> None:
        self._tx.flush(self._sock.send)

    def close(self) -> None:
        self._tx.clear()
        self._sock.close()


class TcpServer(_Unbuffered):
    """``tcpin``: listens, serves one peer at a time, and listens again when it leaves.

    Only ``recv`` accepts and drops peers; the lock keeps a send from using a peer socket
    while it is being closed.
    """

    datagrams = False
    learns_peer = False

    def __init__(self, listener: Any, tx_limit_bytes: int = TX_QUEUE_BYTES) -> None:
        self._listener = listener
        self._peer: Any = None
        self._tx = TxQueue(tx_limit_bytes)
        self._lock = threading.Lock()
        listener.setblocking(False)

    def fileno(self) -> int:
        peer = self._peer
        fd: int = (peer or self._listener).fileno()
        return fd

    def recv(self) -> bytes:
        peer = self._peer
        if peer is None:
            try:
                conn, _ = self._listener.accept()
            except (BlockingIOError, InterruptedError, ConnectionAbortedError):
                return b""
            conn.setblocking(False)
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            self._peer = conn
            return b""
        try:
            data: bytes = peer.recv(_READ_BYTES)
        except (BlockingIOError, InterruptedError):
            return b""
        except OSError:
            data = b""
        if not data:  # the peer left (or broke): listen for the next one
            self._drop_peer()
        return data

    def send(self, buf: bytes) -> None:
        with self._lock:
            peer = self._peer
            if peer is not None:
                self._tx.write(buf, peer.send)

    @property
    def wants_write(self) -> bool:
        return self._peer is not None and bool(self._tx)

    def flush(self) -> None:
        with self._lock:
            peer = self._peer
            if peer is not None:
                self._tx.flush(peer.send)

    def close(self) -> None:
        self._drop_peer()
        self._listener.close()

    @property
    def sender(self) -> object | None:
        return None

    @property
    def peer(self) -> object | None:
        return None

    def heard_autopilot(self) -> None:
        pass

    @property
    def awaiting_peer(self) -> bool:
        return self._peer is None

    def _drop_peer(self) -> None:
        with self._lock:
            peer, self._peer = self._peer, None
            self._tx.clear()  # a new peer starts on a frame boundary
        if peer is not None:
            peer.close()


# --- serial ---------------------------------------------------------------------------------


class Serial(_PeerKnown):
    """A serial device (pyserial), opened exclusively, non-blocking both ways.

    pyserial reads (timeout 0: what is there). Writes go to the descriptor directly through
    the frame queue: pyserial's own ``write`` either blocks the event loop for its
    ``write_timeout`` on every frame while the device does not drain, or, with a timeout of 0,
    spins on EAGAIN. A device that vanishes (a USB autopilot rebooting) is ``PeerLost``.
    """

    datagrams = False

    def __init__(self, port: Any, tx_limit_bytes: int = TX_QUEUE_BYTES) -> None:
        self._port = port
        self._tx = TxQueue(tx_limit_bytes)

    def fileno(self) -> int:
        fd: int = self._port.fileno()
        return fd

    def recv(self) -> bytes:
        try:
            data: bytes = self._port.read(_READ_BYTES)  # timeout=0: what is there
        except OSError as exc:  # pyserial's SerialException is one
            raise PeerLost(f"serial device gone: {' '.join(str(exc).split())}") from None
        return data

    def _write(self, data: Any) -> int:
        return os.write(self._port.fileno(), data)

    def send(self, buf: bytes) -> None:
        self._tx.write(buf, self._write)

    @property
    def wants_write(self) -> bool:
        return bool(self._tx)

    def flush(self) -> None:
        self._tx.flush(self._write)

    def close(self) -> None:
        self._tx.clear()
        self._port.close()


# --- opening --------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Endpoint:
    """A checked connection URL: what to open, not yet opened.

    Attributes
    ----------
    url:
        The URL as given.
    kind:
        ``udpin``, ``udpout``, ``udpbcast``, ``tcp``, ``tcpin`` or ``serial``.
    host, port:
        Address (``host`` is the device path and ``port`` the baud rate for ``serial``).
    """

    url: str
    kind: str
    host: str
    port: int

    @property
    def blocking_open(self) -> bool:
        """Whether ``open`` may block (a TCP connect): open it with ``open_async`` on a loop."""
        return self.kind == "tcp"

    def open(self) -> Transport:
        """Open the transport now (a TCP connect blocks for at most ``TCP_CONNECT_TIMEOUT_S``).

        Raises
        ------
        Unavailable
            If the device or peer is not there (yet): worth trying again.
        LinkError
            If it cannot be opened for another reason (a port taken, a device locked).
        """
        try:
            return self._open()
        except LinkError as exc:
            raise type(exc)(f"cannot open MAVLink connection {self.url!r}: {exc}") from None
        except (OSError, ValueError, OverflowError) as exc:
            err = Unavailable if self._waitable(exc) else LinkError
            raise err(f"cannot open MAVLink connection {self.url!r}: {_one_line(exc)}") from exc

    async def open_async(self) -> Transport:
        """``open``, with a TCP connect that waits on the running loop instead of blocking it."""
        if self.kind != "tcp":
            return self.open()
        sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        try:
            sock.setblocking(False)
            async with asyncio.timeout(TCP_CONNECT_TIMEOUT_S):
                await asyncio.get_running_loop().sock_connect(sock, (self.host, self.port))
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        except OSError as exc:  # TimeoutError included
            sock.close()
            if exc.errno:  # asyncio's text names the address, not the reason
                reason = f"[Errno {exc.errno}] {os.strerror(exc.errno)}"
            else:
                reason = _one_line(exc) if str(exc) else "connect timed out"
            raise Unavailable(f"cannot open MAVLink connection {self.url!r}: {reason}") from exc
        except BaseException:
            sock.close()
            raise
        return TcpClient(sock)

    def _waitable(self, exc: BaseException) -> bool:
        if self.kind == "tcp":
            return isinstance(exc, OSError)  # refused, unreachable, timed out, not resolved
        if self.kind == "serial":
            return isinstance(exc, OSError) and exc.errno in _SERIAL_WAITABLE
        return False

    def _open(self) -> Transport:
        if self.kind == "serial":
            return _open_serial(self.host, self.port)
        if self.kind == "udpin":
            return _bound_udp(self.host, self.port)
        if self.kind == "udpout":
            return _connected(socket.SOCK_DGRAM, self.host, self.port)
        if self.kind == "udpbcast":
            return _broadcast(self.host, self.port)
        if self.kind == "tcp":
            return _connected(socket.SOCK_STREAM, self.host, self.port)
        return _listening(self.host, self.port)


def parse_url(url: str) -> Endpoint:
    """The endpoint a connection URL names (nothing is opened).

    Raises
    ------
    LinkError
        If the URL is malformed: one line, naming the URL and the reason.
    """
    try:
        return _parse(url)
    except LinkError as exc:
        raise LinkError(f"cannot open MAVLink connection {url!r}: {exc}") from None


def open_transport(url: str) -> Transport:
    """Open the transport a connection URL names, once.

    Raises
    ------
    LinkError
        If the URL is malformed or cannot be opened: one line, naming the URL and the reason
        (``Unavailable`` when the device or peer is not there yet). Nothing stays open after a
        failure.
    """
    return parse_url(url).open()


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split()) or type(exc).__name__


def _parse(url: str) -> Endpoint:
    if url.startswith("/") or url.upper().startswith("COM"):
        device, _, baud = url.rpartition(",") if "," in url else (url, "", "")
        rate = _port_number(baud, "baud rate") if baud else DEFAULT_BAUD
        return Endpoint(url, "serial", device, rate)
    scheme, sep, rest = url.partition(":")
    if not sep:
        raise LinkError(f"not a MAVLink URL: {_USAGE}")
    host, sep, port_text = rest.rpartition(":")
    if scheme in ("udpin", "udp", "udpout", "udpbcast", "tcp", "tcpin") and not sep:
        raise LinkError(f"{scheme} needs HOST:PORT, got {rest!r}")
    if scheme in ("udpin", "udp"):
        return Endpoint(url, "udpin", host, _port(port_text))
    if scheme in ("udpout", "udpbcast", "tcp"):
        return Endpoint(url, scheme, _remote(host, scheme), _port(port_text))
    if scheme == "tcpin":
        return Endpoint(url, "tcpin", host, _port(port_text))
    raise LinkError(f"unknown scheme {scheme!r}: {_USAGE}")


def _port_number(text: str, what: str) -> int:
    if not text.isdigit() or int(text) == 0:
        raise LinkError(f"{what} must be a positive integer, got {text!r}")
    return int(text)


def _port(text: str) -> int:
    port = _port_number(text, "port")
    if port > 65535:
        raise LinkError(f"port must be 1..65535, got {port}")
    return port


def _remote(host: str, scheme: str) -> str:
    if not host:
        raise LinkError(f"{scheme} needs the host to reach, e.g. {scheme}:127.0.0.1:14550")
    return host


def _owned(kind: int, setup: Callable[[socket.socket], Transport]) -> Transport:
    """A new IPv4 socket handed to ``setup``; closed again if ``setup`` fails."""
    sock = socket.socket(socket.AF_INET, kind)
    try:
        return setup(sock)
    except BaseException:
        sock.close()
        raise


def _bind(sock: socket.socket, host: str, port: int, taken: str) -> None:
    """Bind, turning a port in use into a LinkError that says ``taken``."""
    try:
        sock.bind((host, port))
    except OSError as exc:
        if exc.errno == errno.EADDRINUSE:
            raise LinkError(taken) from None
        raise


def _bound_udp(host: str, port: int) -> Transport:
    def setup(sock: socket.socket) -> Transport:
        # No SO_REUSEADDR (pymavlink sets it): with it Linux lets two sockets share the port and
        # splits the autopilot's datagrams between them, so a second service or a ground station
        # on the port would silently take half the telemetry. Without it, a taken port fails.
        _bind(sock, host, port, f"UDP port {port} is already bound by another process")
        return UdpServer(sock)

    return _owned(socket.SOCK_DGRAM, setup)


def _broadcast(host: str, port: int) -> Transport:
    def setup(sock: socket.socket) -> Transport:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_BROADCAST, 1)
        return UdpServer(sock, broadcast_to=(socket.gethostbyname(host), port))

    return _owned(socket.SOCK_DGRAM, setup)


def _connected(kind: int, host: str, port: int) -> Transport:
    def setup(sock: socket.socket) -> Transport:
        if kind == socket.SOCK_DGRAM:
            sock.connect((host, port))
            return UdpClient(sock)
        sock.settimeout(TCP_CONNECT_TIMEOUT_S)
        sock.connect((host, port))  # one attempt: the link decides about retrying
        sock.setblocking(False)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        return TcpClient(sock)

    return _owned(kind, setup)


def _listening(host: str, port: int) -> Transport:
    def setup(sock: socket.socket) -> Transport:
        # TCP: SO_REUSEADDR only allows binding over connections in TIME_WAIT (a restart),
        # never two listeners.
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        _bind(sock, host, port, f"TCP port {port} is already in use")
        sock.listen(1)
        return TcpServer(sock)

    return _owned(socket.SOCK_STREAM, setup)


def _open_serial(device: str, baud: int) -> Transport:
    try:
        serial = importlib.import_module("serial")  # only serial URLs need pyserial
    except ModuleNotFoundError:
        raise LinkError("pyserial is not installed (pip install pyserial)") from None
    # Opened at 1200 baud, then set to the real rate, as pymavlink does: some Linux serial
    # drivers otherwise keep a stale rate. Exclusive: a second reader would split the stream.
    port = serial.Serial(
        device, 1200, timeout=0, dsrdtr=False, rtscts=False, xonxoff=False, exclusive=True
    )
    try:
        port.baudrate = baud
    except BaseException:
        port.close()
        raise
    return Serial(port)


__all__ = [
    "DEFAULT_BAUD",
    "RX_SOCKET_BUFFER_BYTES",
    "TCP_CONNECT_TIMEOUT_S",
    "TX_QUEUE_BYTES",
    "Endpoint",
    "PeerLost",
    "SendBufferFull",
    "Serial",
    "TcpClient",
    "TcpServer",
    "Transport",
    "TxQueue",
    "UdpClient",
    "UdpServer",
    "Unavailable",
    "open_transport",
    "parse_url",
]
