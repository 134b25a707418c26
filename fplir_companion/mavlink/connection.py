"""An asyncio-friendly MAVLink 2 link to one autopilot.

::

    async with open_link("udpin:127.0.0.1:14540", target_sysid=1) as link:
        hb = await link.wait_heartbeat(timeout_s=10.0)      # learns the flavour
        await link.request_message_interval(MSG_ID_LOCAL_POSITION_NED, 20.0)
        pos = await link.wait_for(LocalPosition, timeout_s=0.5)
        link.send_setpoint((0.2, 0.0, 0.0), yaw_rad=0.0)

Receiving runs on a dedicated thread: it waits on the socket with ``select``, parses with
pymavlink's MAVLink 2 parser, keeps only messages from the target sysid/compid, decodes them into
the codec dataclasses (dropping non-finite ones) and hands each batch to the event loop with one
``call_soon_threadsafe``. So a busy event loop never makes the kernel drop datagrams, and a burst
of messages never blocks guidance: the loop sees latest-value slots, waiters and per-subscriber
bounded queues (oldest dropped first, so a slow consumer still sees the newest state).

Sending happens on the event loop thread (one ``sendto``, non-blocking). pymavlink's socket
objects are shared by the two threads, so their ``recv`` and ``write`` are serialised by a lock;
the parser and the encoder are separate ``MAVLink`` objects, so neither touches the other's state.

Errors: an unopenable URL raises ``LinkError`` (one line); no HEARTBEAT in time raises
``LinkError``; a refused command, or one never acknowledged, raises ``MissionError``.
"""

from __future__ import annotations

import asyncio
import contextlib
import errno
import math
import select
import socket
import threading
import time
from collections.abc import AsyncIterator, Callable, Sequence
from dataclasses import dataclass
from typing import Any, TypeVar

from fplir_companion.errors import LinkError, MissionError, NoHeartbeat
from fplir_companion.mavlink import codec
from fplir_companion.mavlink import constants as c
from fplir_companion.mavlink._dialect import mavlink2, mavutil
from fplir_companion.mavlink.flavour import FLAVOURS, Flavour, flavour_of_autopilot
from fplir_companion.mavlink.messages import CommandAck, Heartbeat, Message

M = TypeVar("M", bound=Message)

#: How often the receive thread looks at its stop flag when nothing arrives (s).
_RX_POLL_S = 0.05
#: Reads per wake-up before handing a batch over (bounds the batch latency under a flood).
_RX_MAX_READS = 64
#: Kernel receive buffer asked for, so a 2000 msg/s stream survives a stalled thread.
_RX_SOCKET_BUFFER_BYTES = 4 * 1024 * 1024


@dataclass(slots=True)
class LinkStats:
    """Counters of the receive path (read on the event loop thread).

    Attributes
    ----------
    received:
        MAVLink frames parsed (any sender).
    accepted:
        Frames from the target decoded into a dataclass.
    foreign:
        Frames from another sysid/compid, ignored.
    rejected:
        Frames from the target dropped by the codec (non-finite values) or not used.
    bad_data:
        Byte runs the parser rejected (garbage, bad CRC).
    dropped:
        Messages a full subscriber queue lost (oldest first).
    """

    received: int = 0
    accepted: int = 0
    foreign: int = 0
    rejected: int = 0
    bad_data: int = 0
    dropped: int = 0


class _Waiter:
    __slots__ = ("future", "kind", "predicate")

    def __init__(
        self, kind: type[Any], predicate: Callable[[Any], bool], future: asyncio.Future[Any]
    ) -> None:
        self.kind = kind
        self.predicate = predicate
        self.future = future


class _LockedWriter:
    """The ``file`` pymavlink's encoder writes to: the link's transport, under its lock."""

    def __init__(self, link: MavlinkLink) -> None:
        self._link = link

    def write(self, buf: bytes) -> None:
        self._link._write(buf)


class MavlinkLink:
    """A MAVLink 2 link to one autopilot, used from one asyncio event loop.

    Use ``open_link`` (an async context manager that also runs the heartbeat); construct this
    directly only to drive ``start``/``run_heartbeat``/``close`` yourself.

    Parameters
    ----------
    url:
        pymavlink URL (``udpin:HOST:PORT``, ``udpout:HOST:PORT``, ``tcp:HOST:PORT``,
        ``tcpin:HOST:PORT``, ``/dev/ttyACM0,921600``).
    sysid, compid:
        The service's identity (compid 191 = MAV_COMP_ID_ONBOARD_COMPUTER).
    target_sysid, target_compid:
        The autopilot: state from anyone else is ignored.
    flavour:
        ``"auto"`` to learn it from the autopilot's HEARTBEAT, or ``"ardupilot"``/``"px4"``.
    command_timeout_s, command_retries:
        Defaults for ``command_long``: wait per attempt (s), extra attempts.
    heartbeat_rate_hz:
        Rate of the service's own HEARTBEAT (Hz).

    Raises
    ------
    LinkError
        If the URL cannot be opened (one line naming it and the reason).
    """

    def __init__(
        self,
        url: str,
        *,
        sysid: int = 1,
        compid: int = c.MAV_COMP_ID_ONBOARD_COMPUTER,
        target_sysid: int = 1,
        target_compid: int = c.MAV_COMP_ID_AUTOPILOT1,
        flavour: str = "auto",
        command_timeout_s: float = 1.0,
        command_retries: int = 3,
        heartbeat_rate_hz: float = 1.0,
    ) -> None:
        if flavour != "auto" and flavour not in FLAVOURS:
            raise ValueError(f"flavour must be auto, ardupilot or px4, got {flavour!r}")
        self.url = url
        self.sysid = sysid
        self.compid = compid
        self.target_sysid = target_sysid
        self.target_compid = target_compid
        self.command_timeout_s = command_timeout_s
        self.command_retries = command_retries
        self.heartbeat_rate_hz = heartbeat_rate_hz
        self.stats = LinkStats()
        self._flavour: Flavour | None = FLAVOURS[flavour] if flavour != "auto" else None  # type: ignore[index]
        self._file = _open(url, sysid, compid)
        self._io_lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._parser = mavlink2.MAVLink(None)
        self._parser.robust_parsing = True
        self._encoder = mavlink2.MAVLink(_LockedWriter(self), srcSystem=sysid, srcComponent=compid)
        self._latest: dict[type[Any], tuple[Any, float]] = {}
        self._waiters: list[_Waiter] = []
        self._listeners: list[Callable[[Message], None]] = []
        self._queues: list[asyncio.Queue[Message]] = []
        self._command_lock: asyncio.Lock | None = None
        self._t0_s = time.monotonic()
        self._rx_error: BaseException | None = None
        # udpin: the sender of the datagram being parsed, and the autopilot's address.
        self._rx_addr: Any = None
        self._peer: Any = None
        self._closed = False

    # --- lifecycle ----------------------------------------------------------------------------

    def start(self) -> None:
        """Start the receive thread, delivering to the running event loop."""
        if self._thread is not None:
            raise RuntimeError("link already started")
        self._loop = asyncio.get_running_loop()
        self._command_lock = asyncio.Lock()
        self._thread = threading.Thread(target=self._rx_main, name="mavlink-rx", daemon=True)
        self._thread.start()

    def close(self) -> None:
        """Stop the receive thread, fail pending waits with LinkError, close the transport."""
        if self._closed:
            return
        self._closed = True
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        with self._io_lock, contextlib.suppress(OSError):
            self._file.close()
        self._fail_waiters(LinkError(f"MAVLink link {self.url} closed"))

    async def run_heartbeat(self) -> None:
        """Send the service's HEARTBEAT at ``heartbeat_rate_hz`` until cancelled."""
        period_s = 1.0 / self.heartbeat_rate_hz
        while True:
            self.send_message(codec.heartbeat_message())
            # udpin can answer only once the autopilot has been heard: until then, try again
            # soon, so the first HEARTBEAT follows the autopilot's by a moment, not a period.
            awaiting = self._peer is None and isinstance(self._file, mavutil.mavudp)
            await asyncio.sleep(
                min(period_s, 0.05) if awaiting and self._file.udp_server else period_s
            )

    # --- state ---------------------------------------------------------------------------------

    @property
    def flavour(self) -> Flavour | None:
        """The autopilot's flavour (from config, or learnt by ``wait_heartbeat``)."""
        return self._flavour

    def latest(self, kind: type[M]) -> M | None:
        """The newest accepted message of a kind, or ``None`` if none yet."""
        slot = self._latest.get(kind)
        return None if slot is None else slot[0]

    def latest_age_s(self, kind: type[Message]) -> float:
        """Seconds (monotonic) since the newest message of a kind arrived; inf if never."""
        slot = self._latest.get(kind)
        return math.inf if slot is None else time.monotonic() - slot[1]

    def subscribe(self, maxsize: int = 1024) -> asyncio.Queue[Message]:
        """A queue receiving every accepted message from now on (oldest dropped when full)."""
        q: asyncio.Queue[Message] = asyncio.Queue(maxsize=maxsize)
        self._queues.append(q)
        return q

    def unsubscribe(self, q: asyncio.Queue[Message]) -> None:
        """Stop delivering to a queue from ``subscribe``."""
        with contextlib.suppress(ValueError):
            self._queues.remove(q)

    async def wait_for(
        self,
        kind: type[M],
        predicate: Callable[[M], bool] | None = None,
        timeout_s: float = 1.0,
    ) -> M:
        """The next message of a kind (arriving after this call) that satisfies ``predicate``.

        Raises
        ------
        TimeoutError
            If none arrives within ``timeout_s``.
        LinkError
            If the link fails or closes meanwhile.
        """
        self._check_alive()
        loop = asyncio.get_running_loop()
        fut: asyncio.Future[M] = loop.create_future()
        waiter = _Waiter(kind, predicate or (lambda _m: True), fut)
        self._waiters.append(waiter)
        try:
            return await asyncio.wait_for(fut, timeout_s)
        finally:
            with contextlib.suppress(ValueError):
                self._waiters.remove(waiter)

    async def wait_heartbeat(self, timeout_s: float = 10.0) -> Heartbeat:
        """Wait for the autopilot's HEARTBEAT and learn its flavour.

        Heartbeats from the target ids that announce no autopilot (MAV_AUTOPILOT_INVALID, as
        ground stations and companions send) are skipped.

        Raises
        ------
        NoHeartbeat
            If no autopilot HEARTBEAT arrives in time.
        LinkError
            If the autopilot is neither ArduPilot nor PX4 while the flavour is ``auto``.
        """
        try:
            hb = await self.wait_for(
                Heartbeat, lambda h: h.autopilot != c.MAV_AUTOPILOT_INVALID, timeout_s
            )
        except TimeoutError:
            raise NoHeartbeat(
                f"no HEARTBEAT from sysid {self.target_sysid} compid {self.target_compid} "
                f"on {self.url} within {timeout_s:g} s"
            ) from None
        learnt = flavour_of_autopilot(hb.autopilot)
        if self._flavour is None:
            if learnt is None:
                raise LinkError(
                    f"autopilot on {self.url} is neither ArduPilot nor PX4 "
                    f"(MAV_AUTOPILOT {hb.autopilot}); set mavlink.flavour"
                )
            self._flavour = learnt
        return hb

    # --- sending -------------------------------------------------------------------------------

    def send_message(self, msg: Any) -> None:
        """Encode and send one pymavlink message as this service (MAVLink 2)."""
        self._check_alive()
        self._encoder.send(msg)

    def time_boot_ms(self) -> int:
        """Milliseconds since this link was opened (the service's own clock in messages)."""
        return int((time.monotonic() - self._t0_s) * 1000.0) & 0xFFFFFFFF

    def send_setpoint(
        self,
        vel_ned_m_s: Sequence[float],
        yaw_rad: float,
        accel_ned_m_s2: Sequence[float] | None = None,
    ) -> codec.Setpoint:
        """Send one SET_POSITION_TARGET_LOCAL_NED (velocity [+ accel] + yaw, LOCAL_NED).

        Raises
        ------
        ValueError
            If a value is non-finite (nothing is sent).
        """
        sp = codec.setpoint(vel_ned_m_s, yaw_rad, accel_ned_m_s2, self.time_boot_ms())
        self.send_message(codec.setpoint_message(sp, self.target_sysid, self.target_compid))
        return sp

    async def command_long(
        self,
        command: int,
        params: Sequence[float] = (),
        *,
        timeout_s: float | None = None,
        retries: int | None = None,
        name: str | None = None,
    ) -> CommandAck:
        """Send a COMMAND_LONG and wait for its COMMAND_ACK, retrying on silence.

        Each retry increments ``confirmation`` as MAVLink asks. IN_PROGRESS acks extend the wait
        of the current attempt.

        Parameters
        ----------
        command:
            MAV_CMD number.
        params:
            param1..param7 (missing ones are 0).
        timeout_s, retries:
            Wait per attempt (s) and extra attempts (defaults from the link).
        name:
            What to call the command in error messages.

        Raises
        ------
        MissionError
            If the autopilot refuses (any result but ACCEPTED) or never answers.
        """
        timeout_s = self.command_timeout_s if timeout_s is None else timeout_s
        retries = self.command_retries if retries is None else retries
        label = name or f"MAV_CMD {command}"
        lock = self._command_lock
        if lock is None:
            raise RuntimeError("link not started")
        async with lock:
            for attempt in range(retries + 1):
                ack = await self._command_attempt(command, params, attempt, timeout_s)
                if ack is None:
                    continue
                if ack.result == c.MAV_RESULT_ACCEPTED:
                    return ack
                raise MissionError(f"{label} refused by the autopilot: {ack.result_name}")
        raise MissionError(
            f"{label}: no COMMAND_ACK from sysid {self.target_sysid} after "
            f"{retries + 1} attempts of {timeout_s:g} s"
        )

    async def _command_attempt(
        self, command: int, params: Sequence[float], attempt: int, timeout_s: float
    ) -> CommandAck | None:
        def mine(a: CommandAck) -> bool:
            return a.command == command and a.target_sysid in (0, self.sysid)

        loop = asyncio.get_running_loop()
        acks: asyncio.Queue[CommandAck] = asyncio.Queue()

        def listener(msg: Message) -> None:
            # Every matching ack is kept: IN_PROGRESS ones come before the final answer.
            if isinstance(msg, CommandAck) and mine(msg):
                acks.put_nowait(msg)

        self._listeners.append(listener)
        try:
            self.send_message(
                codec.command_long_message(
                    self.target_sysid, self.target_compid, command, params, attempt
                )
            )
            deadline_s = loop.time() + timeout_s
            while True:
                remaining_s = deadline_s - loop.time()
                if remaining_s <= 0.0:
                    return None
                try:
                    ack = await asyncio.wait_for(acks.get(), remaining_s)
                except TimeoutError:
                    return None
                if ack.result == c.MAV_RESULT_IN_PROGRESS:
                    deadline_s = loop.time() + timeout_s
                    continue
                return ack
        finally:
            with contextlib.suppress(ValueError):
                self._listeners.remove(listener)

    async def request_message_interval(self, msg_id: int, rate_hz: float) -> CommandAck:
        """Ask the autopilot to stream a message at ``rate_hz`` (0 stops it).

        Uses MAV_CMD_SET_MESSAGE_INTERVAL (param1 message id, param2 interval in µs).
        """
        return await self.command_long(
            c.MAV_CMD_SET_MESSAGE_INTERVAL,
            (float(msg_id), codec.message_interval_us(rate_hz)),
            name=f"SET_MESSAGE_INTERVAL({msg_id}, {rate_hz:g} Hz)",
        )

    async def set_mode(self, mode: str) -> CommandAck:
        """Request a flight mode by name (``GUIDED``, ``LOITER``, ``OFFBOARD``, ``AUTO_LOITER``).

        ArduPilot: MAV_CMD_DO_SET_MODE with the custom mode in param2; PX4: main mode in
        param2, sub mode in param3.

        Raises
        ------
        LinkError
            If the flavour is not known yet (call ``wait_heartbeat`` first).
        ValueError
            If the flavour has no such mode.
        MissionError
            If the autopilot refuses or does not answer.
        """
        fl = self._require_flavour()
        params = fl.set_mode_params(mode)
        return await self.command_long(
            c.MAV_CMD_DO_SET_MODE, params, name=f"set mode {mode.upper()} ({fl.name})"
        )

    async def arm(self, *, force: bool = False) -> CommandAck:
        """Arm the motors (``force`` skips pre-arm checks: SITL and tests only)."""
        return await self.command_long(
            c.MAV_CMD_COMPONENT_ARM_DISARM,
            (1.0, float(c.ARM_FORCE_MAGIC) if force else 0.0),
            name="arm",
        )

    async def disarm(self, *, force: bool = False) -> CommandAck:
        """Disarm the motors (``force`` disarms in flight: emergencies only)."""
        return await self.command_long(
            c.MAV_CMD_COMPONENT_ARM_DISARM,
            (0.0, float(c.ARM_FORCE_MAGIC) if force else 0.0),
            name="disarm",
        )

    async def takeoff(self, altitude_m: float) -> CommandAck:
        """MAV_CMD_NAV_TAKEOFF to ``altitude_m`` above the take-off point (m, up)."""
        if not (math.isfinite(altitude_m) and altitude_m > 0.0):
            raise ValueError(f"altitude_m must be finite and > 0, got {altitude_m!r}")
        return await self.command_long(
            c.MAV_CMD_NAV_TAKEOFF,
            (0.0, 0.0, 0.0, math.nan, 0.0, 0.0, altitude_m),
            name=f"takeoff to {altitude_m:g} m",
        )

    # --- internals -----------------------------------------------------------------------------

    def _require_flavour(self) -> Flavour:
        if self._flavour is None:
            raise LinkError(f"autopilot flavour on {self.url} unknown: no HEARTBEAT seen yet")
        return self._flavour

    def _check_alive(self) -> None:
        if self._rx_error is not None:
            raise LinkError(f"MAVLink link {self.url} failed: {self._rx_error}")
        if self._closed:
            raise LinkError(f"MAVLink link {self.url} is closed")

    def _write(self, buf: bytes) -> None:
        with self._io_lock:
            try:
                if isinstance(self._file, mavutil.mavtcp):
                    # Send directly: pymavlink's mavtcp prints and swallows a broken pipe.
                    self._file.port.sendall(buf)
                elif isinstance(self._file, mavutil.mavudp) and self._file.udp_server:
                    # udpin: only to the autopilot, once it has been heard from; pymavlink would
                    # send to every recent sender, a stranger on this port included.
                    if self._peer is not None:
                        self._file.port.sendto(buf, self._peer)
                else:
                    self._file.write(buf)
            except OSError as exc:
                raise LinkError(f"cannot send on {self.url}: {exc}") from exc

    def _rx_main(self) -> None:
        """Receive thread: read, parse, filter, decode; hand batches to the event loop."""
        loop = self._loop
        assert loop is not None
        # A MAVLink frame never spans UDP datagrams: forgetting a partial frame at the end of
        # each one stops a garbage datagram with a false header from swallowing the next one.
        datagrams = isinstance(self._file, mavutil.mavudp)
        try:
            while not self._stop.is_set():
                fd = self._file.fd
                try:
                    readable, _, _ = select.select([fd], [], [], _RX_POLL_S)
                except (OSError, ValueError):
                    if self._stop.is_set():
                        return
                    raise
                if not readable:
                    continue
                batch: list[Message] = []
                counts = [0, 0, 0, 0]  # received, foreign, rejected, bad_data
                for _ in range(_RX_MAX_READS):
                    with self._io_lock:
                        data = self._recv()
                    if not data:
                        break
                    self._parse(data, batch, counts)
                    if datagrams:
                        self._reset_parser()
                if batch or any(counts):
                    loop.call_soon_threadsafe(self._deliver, batch, counts)
        except BaseException as exc:  # the loop must hear of any failure, then the thread ends
            if not self._stop.is_set():
                with contextlib.suppress(RuntimeError):
                    loop.call_soon_threadsafe(self._rx_failed, exc)

    def _recv(self) -> bytes:
        f = self._file
        if isinstance(f, mavutil.mavtcp):
            # Read the socket directly: pymavlink's mavtcp prints and retries on EOF.
            try:
                data = f.port.recv(65536)
            except (BlockingIOError, InterruptedError):
                return b""
            if not data:
                raise LinkError(f"{self.url}: connection closed by the autopilot")
            return bytes(data)
        if isinstance(f, mavutil.mavtcpin) and f.port is not None:
            # pymavlink's mavtcpin never notices a client leaving; go back to listening.
            try:
                data = f.port.recv(65536)
            except (BlockingIOError, InterruptedError):
                return b""
            except OSError:
                data = b""
            if not data:
                f.port.close()
                f.port = None
                f.fd = f.listen.fileno()
            return bytes(data)
        if isinstance(f, mavutil.mavudp) and f.udp_server:
            # Read the socket directly to know each datagram's sender: replies go to the
            # autopilot only (see _peer), never to whoever else sends to this port.
            try:
                data, addr = f.port.recvfrom(65536)
            except (BlockingIOError, InterruptedError, ConnectionRefusedError):
                return b""
            self._rx_addr = addr
            return bytes(data)
        out = f.recv(65536) if isinstance(f, mavutil.mavtcpin | mavutil.mavserial) else f.recv()
        return bytes(out) if out else b""

    def _reset_parser(self) -> None:
        p = self._parser
        if len(p.buf) > p.buf_index:
            p.buf = bytearray()
            p.buf_index = 0
            p.expected_length = mavlink2.HEADER_LEN_V1 + 2
            p.have_prefix_error = False

    def _parse(self, data: bytes, batch: list[Message], counts: list[int]) -> None:
        msgs = self._parser.parse_buffer(data)
        if not msgs:
            return
        for m in msgs:
            if m.get_type() == "BAD_DATA":
                counts[3] += 1
                continue
            counts[0] += 1
            if m.get_srcSystem() != self.target_sysid or m.get_srcComponent() != self.target_compid:
                counts[1] += 1
                continue
            if self._rx_addr is not None:
                # udpin: the autopilot is where its own messages come from.
                self._peer = self._rx_addr
            decoded = codec.decode(m)
            if decoded is None:
                counts[2] += 1
            else:
                batch.append(decoded)

    def _deliver(self, batch: list[Message], counts: list[int]) -> None:
        """Event loop side: update slots, wake waiters, feed subscriber queues."""
        st = self.stats
        st.received += counts[0]
        st.foreign += counts[1]
        st.rejected += counts[2]
        st.bad_data += counts[3]
        st.accepted += len(batch)
        now_s = time.monotonic()
        for msg in batch:
            kind = type(msg)
            self._latest[kind] = (msg, now_s)
            if self._waiters:
                for w in list(self._waiters):
                    if w.kind is kind and not w.future.done() and w.predicate(msg):
                        w.future.set_result(msg)
            for listen in self._listeners:
                listen(msg)
            for q in self._queues:
                if q.full():
                    q.get_nowait()
                    st.dropped += 1
                q.put_nowait(msg)

    def _rx_failed(self, exc: BaseException) -> None:
        self._rx_error = exc
        self._fail_waiters(LinkError(f"MAVLink link {self.url} failed: {exc}"))

    def _fail_waiters(self, err: LinkError) -> None:
        for w in self._waiters:
            if not w.future.done():
                w.future.set_exception(err)


def _close_leaked_sockets(exc: BaseException) -> None:
    """Close sockets pymavlink created before failing (its constructors do not clean up)."""
    tb = exc.__traceback__
    while tb is not None:
        for value in tb.tb_frame.f_locals.values():
            port = getattr(value, "port", None)
            for candidate in (value, port):
                if isinstance(candidate, socket.socket):
                    candidate.close()
        tb = tb.tb_next


def _check_udpin_free(url: str) -> None:
    """Refuse a ``udpin:`` port that another socket holds.

    pymavlink binds ``udpin`` with SO_REUSEADDR, with which Linux lets two processes share a
    UDP port and splits the autopilot's datagrams between them: a second service (or a ground
    station) on the port would silently take half the telemetry. A bind without it fails
    if anyone holds the port.
    """
    if not url.startswith("udpin:"):
        return
    host, _, port = url[len("udpin:") :].rpartition(":")
    try:
        addr = (host or "0.0.0.0", int(port))
    except ValueError:
        return  # pymavlink's own error names the URL
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        try:
            probe.bind(addr)
        except (OverflowError, socket.gaierror):
            return  # a bad port or host: pymavlink's own error names it
        except OSError as exc:
            if exc.errno == errno.EADDRINUSE:
                raise LinkError(
                    f"cannot open MAVLink connection {url!r}: UDP port {addr[1]} is already "
                    "bound by another process"
                ) from None
            # Anything else (a bad address): pymavlink's own error names it.


def _open(url: str, sysid: int, compid: int) -> Any:
    """Open a pymavlink transport, translating every failure into one-line LinkError."""
    _check_udpin_free(url)
    try:
        f = mavutil.mavlink_connection(
            url,
            source_system=sysid,
            source_component=compid,
            retries=0,  # one TCP connect attempt; the caller decides about retrying
            autoreconnect=False,
        )
    except ModuleNotFoundError as exc:
        raise LinkError(
            f"cannot open MAVLink connection {url!r}: {exc.name} is not installed"
        ) from exc
    except Exception as exc:
        _close_leaked_sockets(exc)
        reason = str(exc) or type(exc).__name__
        raise LinkError(f"cannot open MAVLink connection {url!r}: {reason}") from exc
    if not isinstance(f, mavutil.mavudp | mavutil.mavtcp | mavutil.mavtcpin | mavutil.mavserial):
        with contextlib.suppress(Exception):
            f.close()
        raise LinkError(f"cannot open MAVLink connection {url!r}: not a udp, tcp or serial URL")
    port = getattr(f, "port", None)
    if isinstance(port, socket.socket) and port.type == socket.SOCK_DGRAM:
        with contextlib.suppress(OSError):
            port.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, _RX_SOCKET_BUFFER_BYTES)
        if url.startswith("udpin:"):
            # Bound: from now on no other socket may share the port (see _check_udpin_free).
            with contextlib.suppress(OSError):
                port.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 0)
    return f


@contextlib.asynccontextmanager
async def open_link(url: str, **kwargs: Any) -> AsyncIterator[MavlinkLink]:
    """Open a link, start receiving and sending HEARTBEATs; close everything on exit.

    The heartbeat task is supervised like a TaskGroup member, without wrapping the body's own
    exceptions in an ExceptionGroup: if it fails (e.g. the link broke), the body is cancelled
    and the heartbeat's error is raised in its place, so no task dies silently. On exit the
    task is cancelled and awaited.

    Parameters
    ----------
    url:
        pymavlink URL.
    **kwargs:
        Keyword arguments of ``MavlinkLink``.

    Raises
    ------
    LinkError
        If the URL cannot be opened, or the link fails while in use.
    """
    link = MavlinkLink(url, **kwargs)
    body = asyncio.current_task()
    hb_task: asyncio.Task[None] | None = None
    failed: list[BaseException] = []

    def supervise(t: asyncio.Task[None]) -> None:
        if not t.cancelled() and t.exception() is not None and body is not None:
            failed.append(t.exception())  # type: ignore[arg-type]
            body.cancel()

    try:
        link.start()
        hb_task = asyncio.create_task(link.run_heartbeat(), name="mavlink-heartbeat")
        hb_task.add_done_callback(supervise)
        try:
            yield link
        except asyncio.CancelledError:
            if failed and body is not None:
                body.uncancel()
                raise failed[0] from None
            raise
    finally:
        if hb_task is not None:
            hb_task.remove_done_callback(supervise)
            hb_task.cancel()
            with contextlib.suppress(asyncio.CancelledError, LinkError):
                await hb_task
        link.close()


__all__ = ["LinkStats", "MavlinkLink", "open_link"]
