"""The threads that carry ArduCopter's MAVLink between its serial ports and our peers.

:class:`UdpBridge` owns one socket inside ArduCopter's namespace per serial port (the address
ArduCopter sends to) and one in the root namespace (a kernel-chosen port on 127.0.0.1) that
talks to the service or ground station; datagrams are forwarded unchanged both ways.
:class:`TcpServeBridge` serves one serial port to any number of TCP clients, whole MAVLink
frames both ways (:func:`split_mavlink_frames`), so the messages of several clients never
interleave. Both are daemon threads around ``select``, with bounded joins on ``close``.
"""

from __future__ import annotations

import collections
import contextlib
import queue
import select
import socket
import threading
import time
from collections.abc import Mapping
from dataclasses import dataclass

from fplir_companion.errors import LinkError
from fplir_companion.mavlink._dialect import mavlink2
from fplir_companion.sim.netns import LOOPBACK, socket_in_netns

#: The endpoints of the bridge, and the ArduCopter serial port each one carries.
SERVICE = "service"
GCS = "gcs"
#: Bytes queued for a TCP client that does not read, beyond its socket buffer; then it loses
#: whole frames.
SERVE_MAX_PENDING_BYTES = 1 << 20


# --- the UDP bridge ---


@dataclass(frozen=True, slots=True)
class BridgeStats:
    """What one bridge endpoint has carried so far (datagrams)."""

    to_peer: int
    to_autopilot: int
    dropped_to_peer: int
    dropped_to_autopilot: int
    last_to_peer_s: float | None
    heartbeat_seen: bool


class _Endpoint:
    """One serial port of ArduCopter and the root-namespace peer it is bridged to."""

    def __init__(self, name: str, inner: socket.socket, peer_port: int) -> None:
        self.name = name
        self.inner = inner
        self.outer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.outer.bind((LOOPBACK, 0))
        self.peer_addr = (LOOPBACK, peer_port)
        self.autopilot_addr: tuple[str, int] | None = None
        self.cut_to_peer = threading.Event()
        self.cut_to_autopilot = threading.Event()
        self.heartbeat = threading.Event()
        self.to_peer = 0
        self.to_autopilot = 0
        self.dropped_to_peer = 0
        self.dropped_to_autopilot = 0
        self.last_to_peer_s: float | None = None

    def close(self) -> None:
        self.inner.close()
        self.outer.close()


def has_autopilot_heartbeat(data: bytes, sysid: int = 1) -> bool:
    """Whether a datagram holds a HEARTBEAT from ``sysid`` (ArduCopter's MAV_SYSID),
    compid 1 (bad bytes are skipped)."""
    parser = mavlink2.MAVLink(None)
    parser.robust_parsing = True
    try:
        msgs = parser.parse_buffer(data) or []
    except mavlink2.MAVError:
        return False
    return any(
        m.get_type() == "HEARTBEAT" and m.get_srcSystem() == sysid and m.get_srcComponent() == 1
        for m in msgs
    )


def _inner_socket(netns: str | None, port: int) -> socket.socket:
    """A UDP socket bound to 127.0.0.1:``port`` where ArduCopter runs: in ``netns``, or here."""
    if netns is not None:
        return socket_in_netns(netns, port)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        sock.bind((LOOPBACK, port))
    except BaseException:
        sock.close()
        raise
    return sock


#: The message ids the lockstep watches: what the service steers by, and what it answers with.
_LOCAL_POSITION_NED = 32
_SET_POSITION_TARGET_LOCAL_NED = 84


#: MAV_SEVERITY_CRITICAL.
_SEVERITY_CRITICAL = 2


def statustext_frames(sysid: int, texts: list[str]) -> bytes:
    """CRITICAL STATUSTEXTs (MAVLink 2) as ArduCopter's (``sysid``, compid 1) would be, each
    cut to the message's 50 characters."""
    mav = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=1)
    out = b""
    for text in texts:
        out += bytes(mav.statustext_encode(_SEVERITY_CRITICAL, text[:50].encode()).pack(mav))
        mav.seq = (mav.seq + 1) & 0xFF
    return out


def _message_id(frame: bytes) -> int | None:
    """The message id of one whole MAVLink frame (v2 or v1), or None for too short a one."""
    if frame[0] == 0xFD and len(frame) >= 10:
        return frame[7] | frame[8] << 8 | frame[9] << 16
    if frame[0] == 0xFE and len(frame) >= 6:
        return frame[5]
    return None


def mavlink_message_ids(data: bytes) -> list[int]:
    """The message id of every whole MAVLink frame in a datagram (``split_mavlink_frames``)."""
    ids = (_message_id(frame) for frame in split_mavlink_frames(data)[0])
    return [i for i in ids if i is not None]


class ServiceLockstep:
    """``fplir-sitl --autopilot ardupilot --lockstep``: ArduCopter's physics held after each
    position the service is sent until the service's setpoint for it has passed the bridge.

    ArduCopter's JSON backend waits for every physics reply, so a reply held is ArduCopter
    held, one physics step (2.5 ms of vehicle time at 400 Hz) after the position went out. The
    bridge thread calls :meth:`position_sent` and :meth:`setpoint_seen`; the physics thread
    calls :meth:`hold` before each reply. Only while the service streams (a setpoint seen since
    the last wait that timed out): ArduCopter's own AUTO, or a service that stopped
    streaming, is never held. A wait is bounded by ``WAIT_S`` of wall time.
    """

    #: The longest hold (s of wall time), as the built-in SITL's lockstep.
    WAIT_S = 0.25

    def __init__(self) -> None:
        self._answered = threading.Event()
        self._answered.set()
        self._streaming = False
        self.holds = 0
        self.timeouts = 0

    def position_sent(self) -> None:
        """A LOCAL_POSITION_NED went to the service (bridge thread)."""
        if self._streaming:
            self._answered.clear()

    def setpoint_seen(self) -> None:
        """A SET_POSITION_TARGET_LOCAL_NED came from the service (bridge thread)."""
        self._streaming = True
        self._answered.set()

    def hold(self) -> None:
        """Before a physics reply (physics thread): wait for the setpoint of the last position,
        at most ``WAIT_S``; a wait that times out ends the stream until the next setpoint."""
        if self._answered.is_set():
            return
        self.holds += 1
        if not self._answered.wait(self.WAIT_S):
            self.timeouts += 1
            self._streaming = False
            self._answered.set()


class UdpBridge:
    """Forward MAVLink datagrams between ArduCopter's serial ports and root-namespace peers.

    One daemon thread and ``select``; per endpoint, an *inner* socket where ArduCopter sends
    (inside its namespace when there is one) and an *outer* socket on 127.0.0.1 (kernel-chosen
    port, root namespace) that sends to the peer's ``udpin`` port and receives its answers,
    which go back to the address ArduCopter last sent from. Datagrams are forwarded unchanged;
    the only inspection (looking for ArduCopter's first HEARTBEAT, for readiness) happens after
    the ``sendto`` and stops once one was seen.

    Parameters
    ----------
    routes:
        Endpoint name -> ``(inner_port, peer_port)``: the port ArduCopter sends to (0: a free
        one, read back with :meth:`inner_port`) and the peer's port on 127.0.0.1.
    netns:
        The namespace the inner sockets are bound in; None for the root namespace.
    sysid:
        The system id whose HEARTBEAT counts as ArduCopter's (its MAV_SYSID).
    """

    def __init__(
        self,
        routes: Mapping[str, tuple[int, int]],
        netns: str | None = None,
        sysid: int = 1,
    ) -> None:
        self.netns = netns
        self.sysid = sysid
        self._endpoints: dict[str, _Endpoint] = {}
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._error: BaseException | None = None
        self._closed = False
        try:
            for name, (inner_port, peer_port) in routes.items():
                inner = _inner_socket(netns, inner_port)
                try:
                    self._endpoints[name] = _Endpoint(name, inner, peer_port)
                except BaseException:
                    inner.close()
                    raise
        except BaseException:
            for ep in self._endpoints.values():
                ep.close()
            raise
        self._by_sock: dict[socket.socket, tuple[_Endpoint, bool]] = {}
        for ep in self._endpoints.values():
            self._by_sock[ep.inner] = (ep, True)
            self._by_sock[ep.outer] = (ep, False)
        #: ``--lockstep``: told of the positions to the service and the setpoints from it.
        self.lockstep: ServiceLockstep | None = None
        #: (endpoint, message id) -> queue of ArduCopter's whole frames of it (``watch``).
        self._watches: dict[tuple[str, int], queue.SimpleQueue[bytes]] = {}
        #: The service endpoint's autopilot -> service cut, as an Event (like the test relay's).
        self.cut_to_service = self._ep(SERVICE).cut_to_peer if SERVICE in routes else None
        self._thread = threading.Thread(target=self._main, name="udp-bridge", daemon=True)

    def __enter__(self) -> UdpBridge:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def endpoints(self) -> list[str]:
        """The endpoint names, in the order given."""
        return list(self._endpoints)

    def inner_port(self, endpoint: str) -> int:
        """The port ArduCopter must send to for ``endpoint``."""
        return int(self._ep(endpoint).inner.getsockname()[1])

    def peer_port(self, endpoint: str) -> int:
        """The peer's ``udpin`` port on 127.0.0.1 for ``endpoint``."""
        return self._ep(endpoint).peer_addr[1]

    def watch(self, endpoint: str, msg_id: int) -> queue.SimpleQueue[bytes]:
        """From now on, a copy of every whole frame with ``msg_id`` that ArduCopter sends on
        ``endpoint`` (still forwarded), until :meth:`unwatch`."""
        self._ep(endpoint)
        q: queue.SimpleQueue[bytes] = queue.SimpleQueue()
        with self._lock:
            self._watches[(endpoint, msg_id)] = q
        return q

    def unwatch(self, endpoint: str, msg_id: int) -> None:
        """Stop copying the frames of :meth:`watch`."""
        with self._lock:
            self._watches.pop((endpoint, msg_id), None)

    def send_to_autopilot(self, endpoint: str, data: bytes) -> bool:
        """Send ``data`` to ArduCopter's serial port of ``endpoint`` as its peer would; False
        while ArduCopter has sent nothing there yet (its address is not known)."""
        ep = self._ep(endpoint)
        with self._lock:
            if ep.autopilot_addr is None:
                return False
            ep.inner.sendto(data, ep.autopilot_addr)
            ep.to_autopilot += 1
        return True

    def send_to_peer(self, endpoint: str, data: bytes) -> None:
        """Send ``data`` to ``endpoint``'s peer as if ArduCopter had (unless that way is cut)."""
        ep = self._ep(endpoint)
        with self._lock:
            if ep.cut_to_peer.is_set():
                ep.dropped_to_peer += 1
                return
            ep.outer.sendto(data, ep.peer_addr)
            ep.to_peer += 1

    def start(self) -> None:
        """Start forwarding (once)."""
        if not self._thread.is_alive() and not self._closed:
            self._thread.start()

    def close(self, timeout_s: float = 2.0) -> None:
        """Stop the thread (bounded join) and close every socket; idempotent.

        Raises
        ------
        LinkError
            If the forwarding thread had failed (so a broken bridge does not pass unnoticed).
        """
        if self._closed:
            return
        self._closed = True
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout_s)
        for ep in self._endpoints.values():
            ep.close()
        if self._error is not None:
            raise LinkError(f"UDP bridge thread failed: {self._error!r}") from self._error

    # --- control ---

    def cut(
        self, endpoint: str = SERVICE, *, to_peer: bool = True, to_autopilot: bool = False
    ) -> None:
        """Drop datagrams of ``endpoint`` until :meth:`restore`: a link loss.

        Parameters
        ----------
        endpoint:
            ``"service"`` or ``"gcs"``.
        to_peer:
            Drop ArduCopter -> peer (the peer hears nothing).
        to_autopilot:
            Drop peer -> ArduCopter (ArduCopter hears nothing).

        Once this returns no datagram of a cut direction is sent any more (the forwarding
        thread checks and sends under the same lock).
        """
        ep = self._ep(endpoint)
        with self._lock:
            if to_peer:
                ep.cut_to_peer.set()
            if to_autopilot:
                ep.cut_to_autopilot.set()

    def restore(self, endpoint: str | None = None) -> None:
        """Forward both directions of ``endpoint`` again (every endpoint when None)."""
        eps = self._endpoints.values() if endpoint is None else [self._ep(endpoint)]
        with self._lock:
            for ep in eps:
                ep.cut_to_peer.clear()
                ep.cut_to_autopilot.clear()

    def is_cut(self, endpoint: str = SERVICE) -> bool:
        """Whether either direction of ``endpoint`` is cut."""
        ep = self._ep(endpoint)
        return ep.cut_to_peer.is_set() or ep.cut_to_autopilot.is_set()

    def stats(self, endpoint: str = SERVICE) -> BridgeStats:
        """The counters of ``endpoint``."""
        ep = self._ep(endpoint)
        with self._lock:
            return BridgeStats(
                ep.to_peer,
                ep.to_autopilot,
                ep.dropped_to_peer,
                ep.dropped_to_autopilot,
                ep.last_to_peer_s,
                ep.heartbeat.is_set(),
            )

    def wait_heartbeat(self, endpoint: str = SERVICE, timeout_s: float = 0.0) -> bool:
        """Whether a datagram with ArduCopter's HEARTBEAT was forwarded to the peer (bounded)."""
        return self._ep(endpoint).heartbeat.wait(timeout_s)

    @property
    def error(self) -> BaseException | None:
        """What made the forwarding thread fail, if it did."""
        return self._error

    def _ep(self, endpoint: str) -> _Endpoint:
        try:
            return self._endpoints[endpoint]
        except KeyError:
            raise KeyError(
                f"no bridge endpoint {endpoint!r} (have {list(self._endpoints)})"
            ) from None

    # --- thread ---

    def _main(self) -> None:
        socks = list(self._by_sock)
        try:
            while not self._stop.is_set():
                readable, _, _ = select.select(socks, [], [], 0.05)
                for s in readable:
                    ep, from_autopilot = self._by_sock[s]
                    try:
                        if from_autopilot:
                            self._from_autopilot(ep)
                        else:
                            self._from_peer(ep)
                    except ConnectionRefusedError:
                        # ICMP port unreachable from an earlier datagram: that side is not (or
                        # no longer) listening; UDP carries on.
                        continue
        except BaseException as exc:  # reported by close()
            if not self._stop.is_set():
                self._error = exc

    def _from_autopilot(self, ep: _Endpoint) -> None:
        data, addr = ep.inner.recvfrom(65536)
        with self._lock:
            ep.autopilot_addr = addr
            if ep.cut_to_peer.is_set():
                ep.dropped_to_peer += 1
                return
            ep.outer.sendto(data, ep.peer_addr)
            ep.to_peer += 1
            ep.last_to_peer_s = time.monotonic()
            watches = self._watches
        if watches:
            for frame in split_mavlink_frames(data)[0]:
                msg_id = _message_id(frame)
                q = None if msg_id is None else watches.get((ep.name, msg_id))
                if q is not None:
                    q.put(frame)
        lockstep = self.lockstep
        if (
            lockstep is not None
            and ep.name == SERVICE
            and _LOCAL_POSITION_NED in mavlink_message_ids(data)
        ):
            lockstep.position_sent()
        if not ep.heartbeat.is_set() and has_autopilot_heartbeat(data, self.sysid):
            ep.heartbeat.set()

    def _from_peer(self, ep: _Endpoint) -> None:
        data, _ = ep.outer.recvfrom(65536)
        with self._lock:
            if ep.autopilot_addr is None or ep.cut_to_autopilot.is_set():
                ep.dropped_to_autopilot += 1
                return
            ep.inner.sendto(data, ep.autopilot_addr)
            ep.to_autopilot += 1
        lockstep = self.lockstep
        if (
            lockstep is not None
            and ep.name == SERVICE
            and _SET_POSITION_TARGET_LOCAL_NED in mavlink_message_ids(data)
        ):
            lockstep.setpoint_seen()


# --- serving one serial port over TCP ---


def split_mavlink_frames(buf: bytes) -> tuple[list[bytes], bytes]:
    """``buf`` cut into whole MAVLink frames, and the incomplete rest.

    Frames are found by their start byte (0xFD: MAVLink 2, 0xFE: MAVLink 1) and length fields
    (MAVLink 2: 12 bytes + payload, 13 more when signed; MAVLink 1: 8 + payload), with no CRC
    check: the cuts only decide what a slow client may lose, every byte is passed on in order.
    Bytes before a start byte are a chunk of their own. Joining the chunks and the rest gives
    ``buf`` back.
    """
    out: list[bytes] = []
    i, n = 0, len(buf)
    while i < n:
        b0 = buf[i]
        if b0 == 0xFD:
            if n - i < 3:
                break
            size = 12 + buf[i + 1] + (13 if buf[i + 2] & 0x01 else 0)
        elif b0 == 0xFE:
            if n - i < 2:
                break
            size = 8 + buf[i + 1]
        else:
            j = min((k for k in (buf.find(b"\xfd", i), buf.find(b"\xfe", i)) if k >= 0), default=n)
            out.append(buf[i:j])
            i = j
            continue
        if n - i < size:
            break
        out.append(buf[i : i + size])
        i += size
    return out, buf[i:]


@dataclass(frozen=True, slots=True)
class ServeStats:
    """What a :class:`TcpServeBridge` has carried so far."""

    clients: int
    accepted: int
    frames_to_clients: int
    dropped_to_clients: int
    messages_to_autopilot: int
    dropped_to_autopilot: int


class _TcpClient:
    """One TCP client: its socket, what is queued for it, and the parser of what it sends."""

    def __init__(self, sock: socket.socket) -> None:
        self.sock = sock
        self.parser = mavlink2.MAVLink(None)
        self.parser.robust_parsing = True
        self.pending: collections.deque[bytes] = collections.deque()
        self.pending_bytes = 0
        self.alive = True

    def offer(self, chunks: list[bytes], max_pending: int) -> int:
        """Send ``chunks`` (whole frames) or queue them; how many were dropped (over the cap)."""
        if not self.pending:
            data = chunks[0] if len(chunks) == 1 else b"".join(chunks)
            sent = self._send(data)
            if sent == len(data) or not self.alive:
                return 0
            # Queue the rest, frame by frame; the frame cut by the kernel must be finished.
            for k, chunk in enumerate(chunks):
                if sent >= len(chunk):
                    sent -= len(chunk)
                    continue
                self.pending.append(chunk[sent:])
                self.pending_bytes += len(chunk) - sent
                return self._queue(chunks[k + 1 :], max_pending)
            return 0
        return self._queue(chunks, max_pending)

    def _queue(self, chunks: list[bytes], max_pending: int) -> int:
        dropped = 0
        for chunk in chunks:
            if self.pending_bytes + len(chunk) > max_pending:
                dropped += 1
                continue
            self.pending.append(chunk)
            self.pending_bytes += len(chunk)
        return dropped

    def flush(self) -> None:
        """Send what is queued, as far as the socket takes it."""
        while self.pending and self.alive:
            chunk = self.pending[0]
            sent = self._send(chunk)
            self.pending_bytes -= sent
            if sent < len(chunk):
                if sent:
                    self.pending[0] = chunk[sent:]
                return
            self.pending.popleft()

    def _send(self, data: bytes) -> int:
        try:
            return self.sock.send(data, socket.MSG_DONTWAIT)
        except (BlockingIOError, InterruptedError):
            return 0
        except OSError:
            self.alive = False
            return 0

    def receive(self) -> list[bytes]:
        """The whole, valid MAVLink messages that arrived, each as its bytes (CRC checked)."""
        try:
            data = self.sock.recv(65536)
        except (BlockingIOError, InterruptedError):
            return []
        except OSError:
            data = b""
        if not data:
            self.alive = False
            return []
        try:
            msgs = self.parser.parse_buffer(data) or []
        except Exception:  # a client's bad bytes never stop the bridge
            return []
        return [bytes(m.get_msgbuf()) for m in msgs if m.get_type() != "BAD_DATA"]


class TcpServeBridge:
    """One serial port of ArduCopter (MAVLink over UDP) served to any number of TCP clients.

    One daemon thread and ``select``. ArduCopter's serial port sends to the *inner* UDP socket
    (inside its namespace when there is one); clients connect to ``listener`` (root
    namespace). Both ways carry whole MAVLink frames, unchanged:

    - ArduCopter -> clients: its datagrams, cut into frames (:func:`split_mavlink_frames`), go
      to every client in order. A client that does not read gets up to ``max_pending_bytes``
      queued beyond its socket buffer, then loses whole frames (never part of one), as a slow
      client of the built-in SITL loses messages; the others and ArduCopter never wait for it.
    - clients -> ArduCopter: each client's stream is parsed on its own (pymavlink, CRC checked)
      and every message goes to ArduCopter as one datagram, to the address it last sent from,
      so the messages of several clients never interleave. Bytes that are no valid message of
      the ardupilotmega dialect (corrupt, or unknown ids) are dropped.

    A client that leaves or fails is closed alone. ArduCopter answers on the port, so every
    client sees every answer, as with the built-in SITL.

    Parameters
    ----------
    listener:
        A listening TCP socket; owned from now on (closed by :meth:`close`, or here when the
        bridge cannot be made).
    inner_port:
        The port ArduCopter's serial port sends to (0: a free one, read back with
        :attr:`inner_port`).
    netns:
        The namespace the inner socket is bound in; None for the root namespace.
    max_pending_bytes:
        Bound on what is queued for one client beyond its socket buffer.
    """

    def __init__(
        self,
        listener: socket.socket,
        inner_port: int = 0,
        netns: str | None = None,
        max_pending_bytes: int = SERVE_MAX_PENDING_BYTES,
    ) -> None:
        self._listener = listener
        try:
            listener.setblocking(False)
            inner = _inner_socket(netns, inner_port)
        except BaseException:
            listener.close()
            raise
        self._inner = inner
        self.max_pending_bytes = max_pending_bytes
        self._clients: dict[socket.socket, _TcpClient] = {}
        self._autopilot_addr: tuple[str, int] | None = None
        self._rest = b""
        self._accepted = 0
        self._frames_to_clients = 0
        self._dropped_to_clients = 0
        self._to_autopilot = 0
        self._dropped_to_autopilot = 0
        self._stop = threading.Event()
        self._error: BaseException | None = None
        self._closed = False
        self._thread = threading.Thread(target=self._main, name="tcp-serve", daemon=True)

    @property
    def inner_port(self) -> int:
        """The port ArduCopter's serial port must send to."""
        return int(self._inner.getsockname()[1])

    @property
    def address(self) -> tuple[str, int]:
        """Where clients connect: the listener's host and (real) port."""
        host, port = self._listener.getsockname()[:2]
        return str(host), int(port)

    @property
    def error(self) -> BaseException | None:
        """What made the thread fail, if it did."""
        return self._error

    def stats(self) -> ServeStats:
        """The counters so far (read without a lock: each is one int)."""
        return ServeStats(
            len(self._clients),
            self._accepted,
            self._frames_to_clients,
            self._dropped_to_clients,
            self._to_autopilot,
            self._dropped_to_autopilot,
        )

    def start(self) -> None:
        """Start serving (once)."""
        if not self._thread.is_alive() and not self._closed:
            self._thread.start()

    def close(self, timeout_s: float = 2.0) -> None:
        """Stop the thread (bounded join), close every client, the listener and the inner
        socket; idempotent.

        Raises
        ------
        LinkError
            If the thread had failed.
        """
        if self._closed:
            return
        self._closed = True
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout_s)
        for client in self._clients.values():
            client.sock.close()
        self._clients.clear()
        self._listener.close()
        self._inner.close()
        if self._error is not None:
            raise LinkError(f"TCP serve thread failed: {self._error!r}") from self._error

    # --- thread ---

    def _main(self) -> None:
        try:
            while not self._stop.is_set():
                clients = self._clients
                readable, writable, _ = select.select(
                    [self._inner, self._listener, *clients],
                    [s for s, c in clients.items() if c.pending],
                    [],
                    0.05,
                )
                for s in writable:
                    clients[s].flush()
                for s in readable:
                    if s is self._inner:
                        self._from_autopilot()
                    elif s is self._listener:
                        self._accept()
                    else:
                        self._from_client(clients[s])
                for s in [s for s, c in clients.items() if not c.alive]:
                    del clients[s]
                    s.close()
        except BaseException as exc:  # reported by close()
            if not self._stop.is_set():
                self._error = exc

    def _accept(self) -> None:
        try:
            conn, _ = self._listener.accept()
        except (BlockingIOError, InterruptedError, ConnectionAbortedError):
            return
        conn.setblocking(False)
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._clients[conn] = _TcpClient(conn)
        self._accepted += 1

    def _from_autopilot(self) -> None:
        try:
            data, addr = self._inner.recvfrom(65536)
        except ConnectionRefusedError:
            return  # ICMP from an earlier datagram to an ArduCopter that is not listening
        self._autopilot_addr = addr
        frames, self._rest = split_mavlink_frames(self._rest + data if self._rest else data)
        if not frames:
            return
        for client in self._clients.values():
            self._dropped_to_clients += client.offer(frames, self.max_pending_bytes)
        if self._clients:
            self._frames_to_clients += len(frames)

    def _from_client(self, client: _TcpClient) -> None:
        for frame in client.receive():
            if self._autopilot_addr is None:
                self._dropped_to_autopilot += 1
                continue
            try:
                self._inner.sendto(frame, self._autopilot_addr)
            except ConnectionRefusedError:
                self._dropped_to_autopilot += 1
                continue
            self._to_autopilot += 1


def close_quietly(bridge: UdpBridge | TcpServeBridge) -> None:
    """Close ``bridge`` while another error is on its way out (that one matters more)."""
    with contextlib.suppress(LinkError):
        bridge.close()
