"""The byte transports of a MAVLink link: UDP, TCP and serial, owned by the link.

``open_transport(url)`` parses a connection URL and opens one of:

=========================  ==================================================================
``udpin:HOST:PORT``        bind (exclusively); answer the autopilot's address once heard
``udp:HOST:PORT``          the same (pymavlink's legacy spelling)
``udpout:HOST:PORT``       a connected UDP socket: send there, receive its replies
``udpbcast:HOST:PORT``     broadcast there until the autopilot is heard, then answer it only
``tcp:HOST:PORT``          a TCP client (one connect attempt, bounded)
``tcpin:HOST:PORT``        a TCP server: accept one peer at a time
``/dev/ttyACM0,921600``    a serial device (pyserial, imported only for these), baud optional
=========================  ==================================================================

Every transport has the same small interface (``Transport``): ``fileno`` to wait on (it may
change: a TCP server waits on its listening socket until a peer connects), ``recv`` (never
blocks: the bytes available, ``b""`` when none; raises when the autopilot is gone for good),
``send`` (one encoded frame, never blocks for long; dropped when nobody is there to hear it),
``close`` (idempotent). The link calls all of them from its event loop's thread; the TCP
server's lock keeps a send safe from another thread too.

Every failure to open is a ``LinkError`` of one line, ``cannot open MAVLink connection 'URL':
reason``, and leaves no socket or file open behind it.
"""

from __future__ import annotations

import contextlib
import errno
import importlib
import socket
import threading
from collections.abc import Callable
from typing import Any, Protocol

from fplir_companion.errors import LinkError

#: Kernel receive buffer asked for, so a 2000 msg/s stream survives a busy event loop.
RX_SOCKET_BUFFER_BYTES = 4 * 1024 * 1024
#: The longest a TCP connect may take (s): the link is opened on the event loop thread.
TCP_CONNECT_TIMEOUT_S = 5.0
#: Serial speed when the URL names none (pymavlink's default).
DEFAULT_BAUD = 115200
#: Largest read at once: a UDP datagram always fits.
_READ_BYTES = 65536

_USAGE = (
    "use udpin:HOST:PORT, udpout:HOST:PORT, udpbcast:HOST:PORT, tcp:HOST:PORT, tcpin:HOST:PORT "
    "or a serial device like /dev/ttyACM0,921600"
)


class Transport(Protocol):
    """What the link needs of a transport."""

    #: Each ``recv`` returns whole datagrams: a MAVLink frame never spans two of them.
    datagrams: bool

    def fileno(self) -> int:
        """The descriptor to wait on for ``recv`` (may change between calls)."""
        ...

    def recv(self) -> bytes:
        """The bytes available now, ``b""`` if none (never blocks)."""
        ...

    def send(self, buf: bytes) -> None:
        """Send one encoded frame (dropped while nobody is there to receive it)."""
        ...

    def close(self) -> None:
        """Release the descriptors (idempotent)."""
        ...

    def heard_autopilot(self) -> None:
        """The last ``recv`` carried a frame from the autopilot: answer there from now on."""
        ...

    @property
    def awaiting_peer(self) -> bool:
        """Whether sends are dropped for now, for want of a peer (udpin, tcpin)."""
        ...


# --- UDP ------------------------------------------------------------------------------------


class _PeerKnown:
    """Defaults for a transport whose peer is fixed by the URL (udpout, tcp, serial)."""

    def heard_autopilot(self) -> None:
        """Nothing to learn: the peer is the URL's."""

    @property
    def awaiting_peer(self) -> bool:
        return False


class _Udp(_PeerKnown):
    """A UDP socket: one ``recv`` is one datagram."""

    datagrams = True

    def __init__(self, sock: socket.socket) -> None:
        self._sock = sock
        self._sender: Any = None
        sock.setblocking(False)
        with contextlib.suppress(OSError):
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RX_SOCKET_BUFFER_BYTES)

    def fileno(self) -> int:
        return self._sock.fileno()

    def recv(self) -> bytes:
        try:
            data, self._sender = self._sock.recvfrom(_READ_BYTES)
        except (BlockingIOError, InterruptedError, ConnectionRefusedError):
            # ConnectionRefused: an ICMP "port unreachable" for an earlier send (udpout to an
            # autopilot not up yet); reading it clears it.
            return b""
        return data

    def send(self, buf: bytes) -> None:
        raise NotImplementedError

    def close(self) -> None:
        self._sock.close()


class UdpServer(_Udp):
    """``udpin`` (and ``udpbcast``): replies go to the autopilot only, once it has been heard.

    Whoever else writes to the port (a stranger, a ground station) is read, filtered out by the
    link, and never answered. ``udpbcast`` sends to its broadcast address until then.
    """

    def __init__(self, sock: socket.socket, broadcast_to: tuple[str, int] | None = None) -> None:
        super().__init__(sock)
        self._broadcast_to = broadcast_to
        self._peer: Any = None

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


class UdpClient(_Udp):
    """``udpout``: a connected socket, so only the autopilot's replies are received."""

    def send(self, buf: bytes) -> None:
        with contextlib.suppress(ConnectionRefusedError):  # nobody listening there (yet)
            self._sock.send(buf)


# --- TCP ------------------------------------------------------------------------------------


class TcpClient(_PeerKnown):
    """``tcp``: one connection; the autopilot closing it ends the link."""

    datagrams = False

    def __init__(self, sock: socket.socket) -> None:
        self._sock = sock

    def fileno(self) -> int:
        return self._sock.fileno()

    def recv(self) -> bytes:
        try:
            data = self._sock.recv(_READ_BYTES)
        except (BlockingIOError, InterruptedError):
            return b""
        if not data:
            raise LinkError("connection closed by the autopilot")
        return data

    def send(self, buf: bytes) -> None:
        self._sock.sendall(buf)

    def close(self) -> None:
        self._sock.close()


class TcpServer:
    """``tcpin``: listens, serves one peer at a time, and listens again when it leaves.

    Only ``recv`` accepts and drops peers; the lock keeps a send from using a peer socket
    while it is being closed.
    """

    datagrams = False

    def __init__(self, listener: socket.socket) -> None:
        self._listener = listener
        self._peer: socket.socket | None = None
        self._lock = threading.Lock()
        listener.setblocking(False)

    def fileno(self) -> int:
        peer = self._peer
        return (peer or self._listener).fileno()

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
            data = peer.recv(_READ_BYTES)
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
            if peer is None:
                return
            with contextlib.suppress(OSError):  # a peer gone: the next recv drops it
                peer.sendall(buf)

    def close(self) -> None:
        self._drop_peer()
        self._listener.close()

    def heard_autopilot(self) -> None:
        pass

    @property
    def awaiting_peer(self) -> bool:
        return self._peer is None

    def _drop_peer(self) -> None:
        with self._lock:
            peer, self._peer = self._peer, None
        if peer is not None:
            peer.close()


# --- serial ---------------------------------------------------------------------------------


class Serial(_PeerKnown):
    """A serial device (pyserial), opened exclusively, non-blocking."""

    datagrams = False

    def __init__(self, port: Any) -> None:
        self._port = port

    def fileno(self) -> int:
        fd: int = self._port.fileno()
        return fd

    def recv(self) -> bytes:
        data: bytes = self._port.read(_READ_BYTES)  # timeout=0: what is there
        return data

    def send(self, buf: bytes) -> None:
        self._port.write(buf)

    def close(self) -> None:
        self._port.close()


# --- opening --------------------------------------------------------------------------------


def open_transport(url: str) -> Transport:
    """Open the transport a connection URL names.

    Raises
    ------
    LinkError
        If the URL is malformed or cannot be opened: one line, naming the URL and the reason.
        Nothing stays open after a failure.
    """
    try:
        return _open(url)
    except LinkError as exc:
        raise LinkError(f"cannot open MAVLink connection {url!r}: {exc}") from None
    except (OSError, ValueError, OverflowError) as exc:
        reason = " ".join(str(exc).split()) or type(exc).__name__
        raise LinkError(f"cannot open MAVLink connection {url!r}: {reason}") from exc


def _open(url: str) -> Transport:
    if url.startswith("/") or url.upper().startswith("COM"):
        device, _, baud = url.rpartition(",") if "," in url else (url, "", "")
        return _open_serial(device, _port_number(baud, "baud rate") if baud else DEFAULT_BAUD)
    scheme, sep, rest = url.partition(":")
    if not sep:
        raise LinkError(f"not a MAVLink URL: {_USAGE}")
    host, sep, port_text = rest.rpartition(":")
    if scheme in ("udpin", "udp", "udpout", "udpbcast", "tcp", "tcpin") and not sep:
        raise LinkError(f"{scheme} needs HOST:PORT, got {rest!r}")
    if scheme in ("udpin", "udp"):
        return _bound_udp(host, _port(port_text))
    if scheme == "udpout":
        return _connected(socket.SOCK_DGRAM, _remote(host, scheme), _port(port_text))
    if scheme == "udpbcast":
        return _broadcast(_remote(host, scheme), _port(port_text))
    if scheme == "tcp":
        return _connected(socket.SOCK_STREAM, _remote(host, scheme), _port(port_text))
    if scheme == "tcpin":
        return _listening(host, _port(port_text))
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
        sock.connect((host, port))  # one attempt: the caller decides about retrying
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
    "Serial",
    "TcpClient",
    "TcpServer",
    "Transport",
    "UdpClient",
    "UdpServer",
    "open_transport",
]
