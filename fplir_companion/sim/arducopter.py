"""Start the real ArduCopter SITL firmware as a child process, reachable only over loopback.

::

    netns (private, only lo)                          root namespace
    arducopter --serial1 udpclient:127.0.0.1:14551 -> UdpBridge -> service udpin:127.0.0.1:<P>
               --serial0 udpclient:127.0.0.1:14550 -> UdpBridge -> ground station udpin:127.0.0.1:<Q>
               --serial2 udpclient:127.0.0.1:14552 -> TcpServeBridge -> TCP clients of HOST:<R>
                                                      (only with ``serve``)

The service is on SERIAL1, as a companion computer is on a telemetry port: SERIAL0 also carries
ArduCopter's console text (plain, non-MAVLink datagrams) around start-up. SERIAL2, when served,
goes to any number of TCP clients (:class:`TcpServeBridge`: whole MAVLink frames both ways, so
the messages of several clients never interleave).

ArduCopter binds its own ports (SERIAL2's TCP server, RC input, ...) on all interfaces, so when
we are root it runs inside a private network namespace that has only a loopback interface: no
port it opens is reachable from outside, and several instances never collide (each runs with
``-I0``). A :class:`UdpBridge` thread owns one socket inside that namespace per serial port (the
address ArduCopter sends to) and one in the root namespace (a kernel-chosen port on 127.0.0.1)
that talks to the service or ground station; datagrams are forwarded unchanged both ways.

Without root (or without ``ip``) there is no namespace: ArduCopter runs directly, its serial
ports send to bridge sockets on free 127.0.0.1 ports, SERIAL2 becomes a UDP client too, and ``-I``
is chosen so that the ports it still binds on all interfaces (RC input on UDP 5501 + 10·I and the
TCP base ports 5760 + 10·I) were free; those are then reachable from outside for as long as it
runs.

ArduCopter writes ``eeprom.bin``, logs and ``terrain/`` into its working directory: each start
gets a fresh temporary one named after this process (``sitl_process.make_workdir``), removed
by :meth:`ArduCopterProcess.stop`; one left by a process killed with SIGKILL is removed by the
next start, or by ``SitlProcess.stop`` of the killed ``fplir-sitl``. Every wait is bounded, and
``stop`` leaves no process, namespace or directory behind, also after a start that failed half
way. The child gets SIGTERM when this process dies (``PR_SET_PDEATHSIG``; ``ip netns exec`` execs
the binary, so the hook reaches ArduCopter itself).
"""

from __future__ import annotations

import atexit
import collections
import contextlib
import ctypes
import itertools
import math
import os
import pathlib
import re
import select
import shutil
import socket
import subprocess
import threading
import time
import weakref
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from fplir_companion.errors import ConfigError, LinkError
from fplir_companion.mavlink._dialect import mavlink2
from fplir_companion.sim.sitl_process import NETNS_PREFIX as NETNS_PREFIX
from fplir_companion.sim.sitl_process import (
    _pdeathsig_hook,
    can_use_netns,
    delete_netns,
    free_udp_port,
    make_workdir,
    netns_names,
    remove_stale_netns,
    run_ip,
    stop_process,
)

ARDUCOPTER_BIN_ENV = "ARDUCOPTER_BIN"
ARDUPILOT_DEFAULTS_ENV = "ARDUPILOT_DEFAULTS"
#: Defaults looked for in ``<binary>/../../params/`` when ARDUPILOT_DEFAULTS is unset.
DEFAULT_PARM_NAMES = ("copter.parm", "copter-hexa.parm")
LOOPBACK = "127.0.0.1"
#: The endpoints of the bridge, and the ArduCopter serial port each one carries.
SERVICE = "service"
GCS = "gcs"
#: Where ArduCopter's SERIAL0 and SERIAL1 send, inside its namespace.
NETNS_SERIAL_PORTS = {SERVICE: 14551, GCS: 14550}
#: Where its SERIAL2 sends inside the namespace when it is served over TCP.
NETNS_SERVE_PORT = 14552
#: Bytes queued for a TCP client that does not read, beyond its socket buffer; then it loses
#: whole frames.
SERVE_MAX_PENDING_BYTES = 1 << 20
LOG_NAME = "arducopter.log"
EXTRA_PARM_NAME = "extra.parm"
#: ArduCopter's MAVLink system id parameter (SYSID_THISMAV before ArduPilot 4.7).
SYSID_PARAM = "MAV_SYSID"

_CLONE_NEWNET = 0x40000000
_NETNS_DIR = pathlib.Path("/run/netns")
_PARAM_NAME_RE = re.compile(r"^[A-Z][A-Z0-9_]{0,15}$")
_netns_counter = itertools.count()
_live: weakref.WeakSet[ArduCopterProcess] = weakref.WeakSet()


# --- configuration from the environment ---


def _check_binary(binary: pathlib.Path) -> pathlib.Path:
    """``binary`` made absolute, or ConfigError naming ARDUCOPTER_BIN when it cannot run."""
    path = pathlib.Path(binary).expanduser()
    if not path.is_file():
        raise ConfigError(ARDUCOPTER_BIN_ENV, "", f"{path} does not exist or is not a file")
    if not os.access(path, os.X_OK):
        raise ConfigError(ARDUCOPTER_BIN_ENV, "", f"{path} is not executable")
    return path.resolve()


def _check_defaults(defaults: Sequence[pathlib.Path], source: str) -> list[pathlib.Path]:
    """Each defaults file made absolute, or ConfigError naming ``source`` and the file."""
    out = []
    for d in defaults:
        path = pathlib.Path(d).expanduser()
        if not path.is_file():
            raise ConfigError(source, "", f"defaults file {path} does not exist")
        out.append(path.resolve())
    return out


def arducopter_from_env(
    env: Mapping[str, str] | None = None,
) -> tuple[pathlib.Path, list[pathlib.Path]] | None:
    """The ArduCopter SITL binary and its ``--defaults`` files named by the environment.

    Parameters
    ----------
    env:
        The environment to read (``os.environ`` when None).

    Returns
    -------
    tuple or None
        ``(binary, defaults)`` with absolute paths, or None when ``ARDUCOPTER_BIN`` is unset or
        empty. ``ARDUPILOT_DEFAULTS`` is a comma-separated list of ``.parm`` files; when it is
        unset, ``params/copter.parm`` and ``params/copter-hexa.parm`` beside the binary's folder
        (``bin/../params/``) are used.

    Raises
    ------
    ConfigError
        One line naming the variable and the path: the binary is missing or not executable, or
        a defaults file is missing.
    """
    env = os.environ if env is None else env
    raw_bin = env.get(ARDUCOPTER_BIN_ENV, "").strip()
    if not raw_bin:
        return None
    binary = _check_binary(pathlib.Path(raw_bin))
    raw_defaults = env.get(ARDUPILOT_DEFAULTS_ENV, "").strip()
    if raw_defaults:
        items = [pathlib.Path(s.strip()) for s in raw_defaults.split(",") if s.strip()]
        return binary, _check_defaults(items, ARDUPILOT_DEFAULTS_ENV)
    params = binary.parent.parent / "params"
    found = []
    for name in DEFAULT_PARM_NAMES:
        path = params / name
        if not path.is_file():
            raise ConfigError(
                ARDUPILOT_DEFAULTS_ENV,
                "",
                f"unset, and the default {path} (beside {ARDUCOPTER_BIN_ENV}) does not exist",
            )
        found.append(path)
    return binary, found


# --- the bridge ---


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


def _has_autopilot_heartbeat(data: bytes, sysid: int = 1) -> bool:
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


def _socket_in_netns(netns: str, port: int, timeout_s: float = 5.0) -> socket.socket:
    """A UDP socket bound to 127.0.0.1:``port`` inside the network namespace ``netns``.

    Network namespaces are per thread and a socket stays in the namespace it was made in, so a
    short-lived helper thread enters the namespace (``setns``), makes and binds the socket, and
    ends; the calling thread never leaves the root namespace.
    """
    made: list[socket.socket] = []
    failed: list[BaseException] = []

    def work() -> None:
        try:
            libc = ctypes.CDLL(None, use_errno=True)
            fd = os.open(_NETNS_DIR / netns, os.O_RDONLY)
            try:
                if libc.setns(fd, _CLONE_NEWNET) != 0:
                    err = ctypes.get_errno()
                    raise OSError(err, f"setns into {netns}: {os.strerror(err)}")
            finally:
                os.close(fd)
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            try:
                s.bind((LOOPBACK, port))
            except BaseException:
                s.close()
                raise
            made.append(s)
        except BaseException as exc:
            failed.append(exc)

    t = threading.Thread(target=work, name=f"netns-socket-{netns}", daemon=True)
    t.start()
    t.join(timeout_s)
    if made:
        return made[0]
    if failed:
        raise LinkError(f"cannot bind {LOOPBACK}:{port} in netns {netns}: {failed[0]}")
    raise LinkError(f"binding {LOOPBACK}:{port} in netns {netns} took over {timeout_s:g} s")


def _inner_socket(netns: str | None, port: int) -> socket.socket:
    """A UDP socket bound to 127.0.0.1:``port`` where ArduCopter runs: in ``netns``, or here."""
    if netns is not None:
        return _socket_in_netns(netns, port)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        sock.bind((LOOPBACK, port))
    except BaseException:
        sock.close()
        raise
    return sock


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
        if not ep.heartbeat.is_set() and _has_autopilot_heartbeat(data, self.sysid):
            ep.heartbeat.set()

    def _from_peer(self, ep: _Endpoint) -> None:
        data, _ = ep.outer.recvfrom(65536)
        with self._lock:
            if ep.autopilot_addr is None or ep.cut_to_autopilot.is_set():
                ep.dropped_to_autopilot += 1
                return
            ep.inner.sendto(data, ep.autopilot_addr)
            ep.to_autopilot += 1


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


# --- namespace and process helpers ---


_can_use_netns = can_use_netns


def netns_exists(name: str) -> bool:
    """Whether ``ip netns list`` lists ``name``."""
    return name in netns_names()


def _create_netns() -> str:
    """A new loopback-only network namespace with ``lo`` up; its name.

    Namespaces of ours whose maker is gone (a process killed before it could delete its own)
    are deleted first, one log line each (``sitl_process.remove_stale_netns``).
    """
    remove_stale_netns()
    last = ""
    for _ in range(5):
        name = f"{NETNS_PREFIX}-{os.getpid()}-{next(_netns_counter)}"
        r = run_ip("netns", "add", name)
        if r.returncode != 0:
            last = (r.stderr or r.stdout).strip()
            continue
        up = run_ip("-n", name, "link", "set", "lo", "up")
        if up.returncode != 0:
            _delete_netns(name)
            raise LinkError(f"cannot bring lo up in netns {name}: {up.stderr.strip()}")
        return name
    raise LinkError(f"cannot create a network namespace: {last or 'ip netns add failed'}")


def _delete_netns(name: str) -> None:
    """Kill whatever still runs in ``name`` (only our children can), then delete it."""
    delete_netns(name)


def _close_quietly(bridge: UdpBridge | TcpServeBridge) -> None:
    """Close ``bridge`` while another error is on its way out (that one matters more)."""
    with contextlib.suppress(LinkError):
        bridge.close()


def _last_line(path: pathlib.Path) -> str:
    """The last non-empty line of a log file ("" when there is none)."""
    try:
        with path.open("rb") as f:
            f.seek(0, os.SEEK_END)
            f.seek(max(0, f.tell() - 4096))
            tail = f.read().decode("utf-8", "replace")
    except OSError:
        return ""
    lines = [ln.strip() for ln in tail.splitlines() if ln.strip()]
    return lines[-1] if lines else ""


def _ports_free(ports: Sequence[tuple[int, int]]) -> bool:
    """Whether every ``(socket type, port)`` can be bound on all interfaces right now."""
    for kind, port in ports:
        with socket.socket(socket.AF_INET, kind) as s:
            try:
                s.bind(("", port))
            except OSError:
                return False
    return True


def _free_instance() -> int:
    """An ``-I`` whose ports ArduCopter binds on all interfaces were free a moment ago."""
    start = os.getpid() % 50
    for k in range(200):
        i = 1 + (start + k) % 200
        tcp = [(socket.SOCK_STREAM, 5760 + 10 * i + j) for j in range(4)]
        if _ports_free([(socket.SOCK_DGRAM, 5501 + 10 * i), *tcp]):
            return i
    raise LinkError("no free ArduCopter instance (-I 1..200): their ports are all taken")


def _parm_text(params: Mapping[str, float]) -> str:
    """``params`` as the text of a ``.parm`` file; ConfigError on a bad name or value."""
    lines = []
    for name, value in params.items():
        if not isinstance(name, str) or not _PARAM_NAME_RE.match(name):
            raise ConfigError("extra_params", str(name), "not an ArduPilot parameter name")
        try:
            v = float(value)
        except (TypeError, ValueError):
            raise ConfigError("extra_params", name, f"must be a number, got {value!r}") from None
        if not math.isfinite(v):
            raise ConfigError("extra_params", name, f"must be finite, got {value!r}")
        lines.append(f"{name} {v:.10g}\n")
    return "".join(lines)


#: SIM_WIND_TC (s): how fast ArduCopter's simulated wind follows its parameters. The wind is
#: set at boot and ArduCopter holds it at zero for its first 5 s; with 1 s it is at full
#: strength a few seconds later, long before the EKF lets the vehicle arm (about 40 s).
SIM_WIND_TC_S = 1.0
#: SIM_WIND_T = 1: the same wind at every height. ArduPilot's default (0, a square law up to
#: SIM_WIND_T_ALT = 60 m) would give a 3 m high flight only 22 % of the wind asked for.
SIM_WIND_UNIFORM = 1.0


def ardupilot_wind_params(
    wind_ned_m_s: tuple[float, float, float], gust_m_s: float
) -> dict[str, float]:
    """ArduCopter's own physics (``--model hexa``) in the air of ``wind_ned_m_s`` (the air's
    velocity, NED m/s) and ``gust_m_s``: its SIM_WIND_* parameters; none for calm air.

    ArduPilot's SITL (``SIM_Aircraft::update_wind``) moves the air at
    ``-SPD · (cos DIR cos DIR_Z, sin DIR cos DIR_Z, sin DIR_Z)``: SIM_WIND_DIR is where the wind
    comes *from* (deg, clockwise from north), SIM_WIND_DIR_Z its vertical angle (90: an
    updraft). So SPD = |w|, DIR = atan2(-w_E, -w_N), DIR_Z = asin(-w_D / |w|). SIM_WIND_TURB is
    ArduPilot's turbulence: white noise through a first-order filter at its physics rate
    (standard deviation about SIM_WIND_TURB on each axis, a time constant of a few tens of
    milliseconds, a fresh horizontal direction each step), not our Dryden spectrum: the same
    intensity, not the same gusts. SIM_WIND_TC and SIM_WIND_T as above.
    """
    n, e, d = wind_ned_m_s
    speed = math.sqrt(n * n + e * e + d * d)
    if speed == 0.0 and gust_m_s == 0.0:
        return {}
    direction = math.degrees(math.atan2(-e, -n)) % 360.0 if math.hypot(n, e) > 0.0 else 0.0
    dir_z = math.degrees(math.asin(max(-1.0, min(1.0, -d / speed)))) if speed > 0.0 else 0.0
    return {
        "SIM_WIND_SPD": speed,
        "SIM_WIND_DIR": direction,
        "SIM_WIND_DIR_Z": dir_z,
        "SIM_WIND_TURB": gust_m_s,
        "SIM_WIND_TC": SIM_WIND_TC_S,
        "SIM_WIND_T": SIM_WIND_UNIFORM,
    }


def _with_sysid(params: Mapping[str, float], sysid: int) -> dict[str, float]:
    """``params`` with MAV_SYSID = ``sysid`` (left out for the default 1 when unset);
    ConfigError when ``sysid`` is not 1-255 or ``params`` set another one."""
    if not 1 <= sysid <= 255:
        raise ConfigError("sysid", "", f"must be 1..255, got {sysid}")
    out = dict(params)
    given = out.get(SYSID_PARAM)
    if isinstance(given, int | float) and given != sysid:
        raise ConfigError("extra_params", SYSID_PARAM, f"is {given:g}, but sysid is {sysid}")
    if sysid != 1:
        out[SYSID_PARAM] = float(sysid)
    return out


# --- the process ---


@dataclass(eq=False)
class ArduCopterProcess:
    """A running ArduCopter SITL and the bridge that carries its MAVLink.

    Attributes
    ----------
    process:
        The child (ArduCopter itself; ``ip netns exec`` execs it).
    netns:
        Its private network namespace, or None when it runs in the root namespace.
    workdir:
        Its working directory (``eeprom.bin``, logs, :data:`LOG_NAME` with its output).
    service_url:
        ``udpin:127.0.0.1:P``: where the service listens to talk to it (its SERIAL1).
    gcs_url:
        ``udpin:127.0.0.1:Q``: a second MAVLink endpoint, for a ground station or a test
        (its SERIAL0).
    bridge:
        The :class:`UdpBridge` between its serial ports and those two URLs (``cut``/``restore``).
    serve:
        The :class:`TcpServeBridge` of its SERIAL2 when it was started with ``serve``.
    """

    process: subprocess.Popen[bytes]
    netns: str | None
    workdir: pathlib.Path
    service_url: str
    gcs_url: str
    bridge: UdpBridge
    serve: TcpServeBridge | None = None
    _stopped: bool = field(default=False, init=False, repr=False)

    def __post_init__(self) -> None:
        _live.add(self)

    @property
    def service_port(self) -> int:
        """The service's ``udpin`` port on 127.0.0.1."""
        return self.bridge.peer_port(SERVICE)

    @property
    def gcs_port(self) -> int:
        """The ground station's ``udpin`` port on 127.0.0.1."""
        return self.bridge.peer_port(GCS)

    @property
    def serve_port(self) -> int | None:
        """The port TCP clients connect to (SERIAL2), or None when it is not served."""
        return None if self.serve is None else self.serve.address[1]

    @property
    def log_path(self) -> pathlib.Path:
        """ArduCopter's stdout and stderr (gone after :meth:`stop`)."""
        return self.workdir / LOG_NAME

    def last_output_line(self) -> str:
        """The last line ArduCopter printed so far ("" when none, or once stopped)."""
        return _last_line(self.log_path)

    def stop(self, timeout_s: float = 5.0) -> int | None:
        """End ArduCopter and clean up everything; its exit code. Idempotent.

        SIGTERM, a bounded wait, SIGKILL as a last resort; then the bridges are closed (the TCP
        clients with them), the namespace deleted (anything left in it killed first) and the
        working directory removed. Each step runs even when an earlier one fails.
        """
        if self._stopped:
            return self.process.returncode
        self._stopped = True
        _live.discard(self)
        try:
            return stop_process(self.process, timeout_s)
        finally:
            try:
                try:
                    if self.serve is not None:
                        self.serve.close()
                finally:
                    self.bridge.close()
            finally:
                if self.netns is not None:
                    _delete_netns(self.netns)
                shutil.rmtree(self.workdir, ignore_errors=True)

    def __enter__(self) -> ArduCopterProcess:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


def stop_all(timeout_s: float = 5.0) -> None:
    """Stop every ArduCopter this process started and has not stopped (also run at exit)."""
    for ac in list(_live):
        with contextlib.suppress(Exception):
            ac.stop(timeout_s)


atexit.register(stop_all)


@contextlib.contextmanager
def arducopter(**kwargs: Any) -> Iterator[ArduCopterProcess]:
    """:func:`start_arducopter` as a context manager that always stops it."""
    ac = start_arducopter(**kwargs)
    try:
        yield ac
    finally:
        ac.stop()


def _fmt(x: float) -> str:
    return repr(float(x))


def start_arducopter(
    *,
    binary: pathlib.Path,
    defaults: Sequence[pathlib.Path],
    speedup: float = 10.0,
    home: tuple[float, float, float, float] = (-35.363261, 149.165230, 584.0, 353.0),
    model: str = "hexa",
    extra_params: Mapping[str, float] | None = None,
    service_port: int | None = None,
    gcs_port: int | None = None,
    ready_timeout_s: float = 30.0,
    on_netns: Callable[[str | None], object] | None = None,
    sysid: int = 1,
    serve: socket.socket | None = None,
) -> ArduCopterProcess:
    """Start ArduCopter SITL, bridged to loopback, and wait (bounded) for its first HEARTBEAT.

    As root (with ``ip``), it runs in a new private network namespace with only ``lo``, as
    ``-I0`` with SERIAL0/SERIAL1 (and SERIAL2 when served) sending to 127.0.0.1:14550/14551
    (/14552) inside it; otherwise directly,
    with a free ``-I`` and its serial ports sending to free 127.0.0.1 ports (see the module doc:
    then some of its own ports are bound on all interfaces).

    Parameters
    ----------
    binary:
        The ArduCopter SITL executable.
    defaults:
        ``.parm`` files for ``--defaults``, in order (later ones win).
    speedup:
        ``--speedup``: simulated seconds per real second (lock-stepped).
    home:
        ``--home``: latitude (deg), longitude (deg), altitude (m AMSL), heading (deg).
    model:
        ``--model``, e.g. ``"hexa"`` or ``"JSON:127.0.0.1"``.
    extra_params:
        Parameters (e.g. ``SIM_WIND_SPD``, ``GUID_TIMEOUT``, ``WPNAV_SPEED``) written to a
        ``.parm`` file in the working directory, loaded after ``defaults``.
    service_port, gcs_port:
        The root-namespace ports on 127.0.0.1 where the service and the ground station listen
        (``udpin``); free ports when None.
    ready_timeout_s:
        Bound on the wait for the first HEARTBEAT (``sysid``, compid 1) through the bridge.
    on_netns:
        Called with ArduCopter's namespace (None: it runs in the root namespace) once that
        exists and before ArduCopter starts, e.g. to bind an external physics backend's socket
        there (``model="JSON:127.0.0.1"``), which must answer while this waits for the
        HEARTBEAT. An exception from it aborts the start, leaving nothing behind.
    sysid:
        The MAVLink system id ArduCopter runs as: MAV_SYSID, added to ``extra_params``
        unless they already set it (to the same value), and the HEARTBEAT the start waits for.
    serve:
        A listening TCP socket (root namespace) whose clients, any number, get SERIAL2
        (:class:`TcpServeBridge`, the returned process's ``serve``). Owned from the call on:
        closed by :meth:`ArduCopterProcess.stop`, or before this raises.

    Returns
    -------
    ArduCopterProcess
        Running, its first HEARTBEAT forwarded to ``service_port``; stop it (or use ``with``).

    Raises
    ------
    ConfigError
        The binary cannot run, a defaults file is missing, an extra parameter is bad, or
        ``sysid`` is not 1-255 or disagrees with ``extra_params``' MAV_SYSID (before
        anything is started).
    LinkError
        It exited or sent no HEARTBEAT within ``ready_timeout_s`` (its last output line is in
        the message), or the namespace or bridge could not be set up; nothing is left behind.
    """
    try:
        binary = _check_binary(binary)
        parms = _check_defaults(defaults, ARDUPILOT_DEFAULTS_ENV)
        extra_text = _parm_text(_with_sysid(extra_params or {}, sysid))
        svc_port = service_port if service_port is not None else free_udp_port()
        gcs = gcs_port if gcs_port is not None else free_udp_port()
        if gcs == svc_port:
            raise ConfigError("gcs_port", "", f"must differ from service_port ({svc_port})")
    except BaseException:
        if serve is not None:
            serve.close()
        raise
    with contextlib.ExitStack() as cleanup:
        if serve is not None:
            cleanup.callback(serve.close)
        workdir = make_workdir()
        cleanup.callback(shutil.rmtree, workdir, ignore_errors=True)
        if extra_text:
            extra = workdir / EXTRA_PARM_NAME
            extra.write_text(extra_text, encoding="ascii")
            parms.append(extra)
        netns: str | None = None
        if _can_use_netns():
            netns = _create_netns()
            cleanup.callback(_delete_netns, netns)
            routes = {
                SERVICE: (NETNS_SERIAL_PORTS[SERVICE], svc_port),
                GCS: (NETNS_SERIAL_PORTS[GCS], gcs),
            }
        else:
            routes = {SERVICE: (0, svc_port), GCS: (0, gcs)}
        bridge = UdpBridge(routes, netns, sysid=sysid)
        cleanup.callback(_close_quietly, bridge)
        bridge.start()
        served: TcpServeBridge | None = None
        if serve is not None:
            served = TcpServeBridge(serve, NETNS_SERVE_PORT if netns is not None else 0, netns)
            cleanup.callback(_close_quietly, served)
            served.start()
        if on_netns is not None:
            on_netns(netns)
        cmd = [
            str(binary),
            "--model",
            model,
            "--speedup",
            f"{speedup:g}",
            "-I" + ("0" if netns is not None else str(_free_instance())),
            "-w",
            "--home",
            ",".join(_fmt(x) for x in home),
            "--defaults",
            ",".join(str(p) for p in parms),
            "--serial0",
            f"udpclient:{LOOPBACK}:{bridge.inner_port(GCS)}",
            "--serial1",
            f"udpclient:{LOOPBACK}:{bridge.inner_port(SERVICE)}",
        ]
        if served is not None:
            cmd += ["--serial2", f"udpclient:{LOOPBACK}:{served.inner_port}"]
        elif netns is None:
            # No namespace: keep SERIAL2 off a TCP server on all interfaces.
            cmd += ["--serial2", f"udpclient:{LOOPBACK}:{free_udp_port()}"]
        cmd.append(f"--sim-address={LOOPBACK}")
        if netns is not None:
            cmd = ["ip", "netns", "exec", netns, *cmd]
        log_path = workdir / LOG_NAME
        # Output to a file, not a pipe: a chatty child must never block on a full pipe.
        with log_path.open("wb") as log:
            proc = subprocess.Popen(
                cmd,
                cwd=workdir,
                stdin=subprocess.DEVNULL,
                stdout=log,
                stderr=subprocess.STDOUT,
                preexec_fn=_pdeathsig_hook(),
            )
        # Registered last, so it runs first: the process ends before its namespace goes.
        cleanup.callback(stop_process, proc, 5.0)
        deadline = time.monotonic() + ready_timeout_s
        why = f"no HEARTBEAT within {ready_timeout_s:g} s"
        while True:
            if bridge.wait_heartbeat(SERVICE, 0.05):
                cleanup.pop_all()
                return ArduCopterProcess(
                    proc,
                    netns,
                    workdir,
                    f"udpin:{LOOPBACK}:{svc_port}",
                    f"udpin:{LOOPBACK}:{gcs}",
                    bridge,
                    served,
                )
            if proc.poll() is not None:
                why = f"it exited with code {proc.returncode}"
                break
            if bridge.error is not None:
                why = f"the bridge failed: {bridge.error!r}"
                break
            if served is not None and served.error is not None:
                why = f"the TCP serve bridge failed: {served.error!r}"
                break
            if time.monotonic() >= deadline:
                break
        stop_process(proc, 5.0)
        last = _last_line(log_path)
        raise LinkError(f"ArduCopter SITL did not start ({why}): {last or 'no output'}")
    raise AssertionError("unreachable")  # pragma: no cover - the with block returns or raises
