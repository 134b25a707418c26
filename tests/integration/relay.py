"""A UDP relay between the SITL and the service that records what each side sends.

::

    fplir-sitl --out udpout:127.0.0.1:<in_port>  <->  UdpRelay  <->  service udpin:127.0.0.1:<P>

One thread, two sockets on 127.0.0.1 (ports chosen by the kernel): datagrams from the SITL go
to the service's port, datagrams from the service go back to the SITL's address, each parsed
with pymavlink's MAVLink 2 parser and recorded with the ``time.monotonic()`` of its delivery.
``cut_to_service`` drops the SITL -> service direction (a link loss) until it is cleared; what it
drops is recorded too (``dropped``): the SITL's own view of the vehicle during the cut.
Datagrams are forwarded unchanged; parsing happens after the ``sendto``, so recording adds no
latency to the forwarded traffic. Each record also keeps ``sent_s``, the kernel's receive time
of the datagram (``SO_TIMESTAMPNS``, on the ``time.monotonic()`` scale): on loopback, when its
sender sent it, however late this thread got to it on a loaded machine.
"""

from __future__ import annotations

import math
import select
import socket
import struct
import threading
import time
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

LOOPBACK = "127.0.0.1"
#: SO_TIMESTAMPNS (Linux): each datagram's receive time, as ancillary data.
SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)


@dataclass(frozen=True, slots=True)
class Record:
    """One MAVLink message the relay delivered, at ``t_s`` (``time.monotonic()``)."""

    t_s: float
    msg: Any
    #: When the kernel received it (its sender's send time on loopback), monotonic scale.
    sent_s: float = math.nan

    @property
    def type(self) -> str:
        return str(self.msg.get_type())


def _kernel_time(anc: list[tuple[int, int, bytes]]) -> float:
    """The kernel's receive time of a datagram (``recvmsg``'s ancillary data), moved from the
    real-time clock to ``time.monotonic()``'s; NaN without one."""
    for level, kind, raw in anc:
        if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS and len(raw) >= 16:
            sec, nsec = struct.unpack("qq", raw[:16])
            return time.monotonic() - (time.time() - (sec + nsec / 1e9))
    return math.nan


def _parse(data: bytes) -> list[Any]:
    """The MAVLink messages of one datagram (a frame never spans datagrams); bad ones left out."""
    parser = mavlink2.MAVLink(None)
    parser.robust_parsing = True
    try:
        msgs = parser.parse_buffer(data) or []
    except mavlink2.MAVError:
        return []
    return [m for m in msgs if m.get_type() != "BAD_DATA"]


class UdpRelay:
    """Forward and record MAVLink datagrams between the SITL and the service (see module doc).

    Parameters
    ----------
    service_port:
        The service's ``udpin`` port on 127.0.0.1.
    """

    def __init__(self, service_port: int) -> None:
        self.service_addr = (LOOPBACK, service_port)
        self._sitl_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sitl_sock.bind((LOOPBACK, 0))
        self._svc_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._svc_sock.bind((LOOPBACK, 0))
        for sock in (self._sitl_sock, self._svc_sock):
            sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
        #: Where the SITL must send (``--out udpout:127.0.0.1:<in_port>``).
        self.in_port: int = self._sitl_sock.getsockname()[1]
        self.cut_to_service = threading.Event()
        self.dropped_to_service = 0
        self._sitl_addr: tuple[str, int] | None = None
        self._to_service: list[Record] = []
        self._to_sitl: list[Record] = []
        self._dropped: list[Record] = []
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._main, name="udp-relay", daemon=True)

    def __enter__(self) -> UdpRelay:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)
        self._sitl_sock.close()
        self._svc_sock.close()
        if self._error is not None:
            raise RuntimeError(f"relay thread failed: {self._error!r}") from self._error

    # --- what was seen ---

    def to_service(self, msg_type: str | None = None) -> list[Record]:
        """Messages delivered SITL -> service (optionally of one type), in order."""
        with self._lock:
            recs = list(self._to_service)
        return recs if msg_type is None else [r for r in recs if r.type == msg_type]

    def to_sitl(self, msg_type: str | None = None) -> list[Record]:
        """Messages delivered service -> SITL (optionally of one type), in order."""
        with self._lock:
            recs = list(self._to_sitl)
        return recs if msg_type is None else [r for r in recs if r.type == msg_type]

    def dropped(self, msg_type: str | None = None) -> list[Record]:
        """Messages the cut dropped (SITL -> service), in order."""
        with self._lock:
            recs = list(self._dropped)
        return recs if msg_type is None else [r for r in recs if r.type == msg_type]

    def setpoints(self) -> list[Record]:
        """SET_POSITION_TARGET_LOCAL_NED the service sent."""
        return self.to_sitl("SET_POSITION_TARGET_LOCAL_NED")

    # --- thread ---

    def _main(self) -> None:
        socks = [self._sitl_sock, self._svc_sock]
        try:
            while not self._stop.is_set():
                readable, _, _ = select.select(socks, [], [], 0.05)
                for s in readable:
                    try:
                        self._forward(s)
                    except ConnectionRefusedError:
                        # ICMP port unreachable from an earlier datagram: the peer is not (or
                        # no longer) listening; UDP carries on.
                        continue
        except BaseException as exc:  # reported by close(), so a broken relay fails the test
            if not self._stop.is_set():
                self._error = exc

    def _forward(self, s: socket.socket) -> None:
        data, anc, _flags, addr = s.recvmsg(65536, 64)
        sent_s = _kernel_time(anc)
        if s is self._sitl_sock:
            self._sitl_addr = addr
            if self.cut_to_service.is_set():
                self.dropped_to_service += 1
                self._record(self._dropped, time.monotonic(), data, sent_s)
                return
            self._svc_sock.sendto(data, self.service_addr)
            self._record(self._to_service, time.monotonic(), data, sent_s)
        elif self._sitl_addr is not None:
            self._sitl_sock.sendto(data, self._sitl_addr)
            self._record(self._to_sitl, time.monotonic(), data, sent_s)

    def _record(self, into: list[Record], t_s: float, data: bytes, sent_s: float) -> None:
        recs = [Record(t_s, m, sent_s) for m in _parse(data)]
        with self._lock:
            into.extend(recs)
