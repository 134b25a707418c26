"""An asyncio-friendly MAVLink 2 link to one autopilot.

::

    async with open_link("udpin:127.0.0.1:14540", target_sysid=1) as link:
        hb = await link.wait_heartbeat(timeout_s=10.0)      # learns the flavour
        await link.request_message_interval(MSG_ID_LOCAL_POSITION_NED, 20.0)
        pos = await link.wait_for(LocalPosition, timeout_s=0.5)
        link.send_setpoint((0.2, 0.0, 0.0), yaw_rad=0.0)

The link owns its transport (``transport.open_transport``: UDP, TCP or serial) and uses
pymavlink only as the codec: the ``ardupilotmega`` dialect's parser, encoder and message classes.

Receiving runs on the event loop: a reader on the transport's descriptor (``add_reader``; no
timeout, so an idle link costs nothing) reads what is there, at most ``_RX_MAX_READS`` reads per
wake-up so a flood never holds the loop for long, parses with pymavlink's MAVLink 2 parser, keeps
only messages from the target sysid/compid, decodes them into the codec dataclasses (dropping
non-finite ones) and delivers the batch at once: latest-value slots, waiters and per-subscriber
bounded queues (oldest dropped first, so a slow consumer still sees the newest state). The
kernel's receive buffer (``transport.RX_SOCKET_BUFFER_BYTES``) holds what arrives while the loop
is busy. One thread does everything: no hand-over between threads per message, which at 20 Hz
is a measurable part of the service's CPU. A failure while receiving fails every pending wait
and every later call with ``LinkError``.

Sending happens on the same thread (one non-blocking send of the encoded frame); the parser and
the encoder are separate ``MAVLink`` objects, so neither touches the other's state.

Errors: an unopenable URL raises ``LinkError`` (one line); no HEARTBEAT in time raises
``LinkError``; a refused command, or one never acknowledged, raises ``MissionError``.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import time
from collections.abc import AsyncIterator, Callable, Sequence
from dataclasses import dataclass
from typing import Any, TypeVar

from fplir_companion.errors import LinkError, MissionError, NoHeartbeat
from fplir_companion.mavlink import codec
from fplir_companion.mavlink import constants as c
from fplir_companion.mavlink._dialect import mavlink2
from fplir_companion.mavlink.flavour import FLAVOURS, Flavour, flavour_of_autopilot
from fplir_companion.mavlink.messages import CommandAck, Heartbeat, Message
from fplir_companion.mavlink.transport import Transport, open_transport

M = TypeVar("M", bound=Message)

#: Reads per wake-up before handing a batch over (bounds the batch latency under a flood).
_RX_MAX_READS = 64
#: The first HEARTBEAT's retry period while a udpin/tcpin link has nobody to answer yet (s).
_AWAITING_PEER_PERIOD_S = 0.05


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


class MavlinkLink:
    """A MAVLink 2 link to one autopilot, used from one asyncio event loop.

    Use ``open_link`` (an async context manager that also runs the heartbeat); construct this
    directly only to drive ``start``/``run_heartbeat``/``close`` yourself.

    Parameters
    ----------
    url:
        Connection URL (``udpin:HOST:PORT``, ``udpout:HOST:PORT``, ``udpbcast:HOST:PORT``,
        ``tcp:HOST:PORT``, ``tcpin:HOST:PORT``, ``/dev/ttyACM0,921600``): see ``transport``.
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
        self._rx_fd = -1  # the descriptor the event loop watches for this link, -1 when none
        self._loop: asyncio.AbstractEventLoop | None = None
        self._parser = _new_parser()
        self._encoder = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self._latest: dict[type[Any], tuple[Any, float]] = {}
        self._waiters: list[_Waiter] = []
        self._listeners: list[Callable[[Message], None]] = []
        self._queues: list[asyncio.Queue[Message]] = []
        self._command_lock: asyncio.Lock | None = None
        self._t0_s = time.monotonic()
        self._rx_error: BaseException | None = None
        self._closed = False
        self._transport: Transport = open_transport(url)  # last: nothing to undo if it fails

    # --- lifecycle ----------------------------------------------------------------------------

    def start(self) -> None:
        """Start receiving on the running event loop (a reader on the transport)."""
        if self._loop is not None:
            raise RuntimeError("link already started")
        self._check_alive()
        self._loop = asyncio.get_running_loop()
        self._command_lock = asyncio.Lock()
        self._watch(self._transport.fileno())

    def close(self) -> None:
        """Release everything the link holds; idempotent, and safe after a failed ``start``.

        Stops watching the transport, closes it, and fails pending waits with LinkError. Call
        it from the event loop's thread (``open_link`` does).
        """
        if self._closed:
            return
        self._closed = True
        self._unwatch()
        with contextlib.suppress(OSError):
            self._transport.close()
        self._fail_waiters(LinkError(f"MAVLink link {self.url} closed"))

    async def run_heartbeat(self) -> None:
        """Send the service's HEARTBEAT at ``heartbeat_rate_hz`` until cancelled."""
        period_s = 1.0 / self.heartbeat_rate_hz
        while True:
            self.send_message(codec.heartbeat_message())
            # udpin (tcpin) can answer only once the autopilot has been heard (has connected):
            # until then, try again soon, so the first HEARTBEAT follows by a moment, not a period.
            awaiting = self._transport.awaiting_peer
            await asyncio.sleep(min(period_s, _AWAITING_PEER_PERIOD_S) if awaiting else period_s)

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
        """Encode and send one pymavlink message as this service (MAVLink 2).

        Raises
        ------
        LinkError
            If the link is closed or failed, or the transport refuses the frame.
        """
        self._check_alive()
        enc = self._encoder
        buf = msg.pack(enc)
        enc.seq = (enc.seq + 1) & 0xFF
        try:
            self._transport.send(buf)
        except OSError as exc:
            raise LinkError(f"cannot send on {self.url}: {exc}") from exc

    def time_boot_ms(self) -> int:
        """Milliseconds since this link was opened (the service's own clock in messages)."""
        return int((time.monotonic() - self._t0_s) * 1000.0) & 0xFFFFFFFF

    def send_setpoint(
        self,
        vel_ned_m_s: Sequence[float],
        yaw_rad: float,
        accel_ned_m_s2: Sequence[float] | None = None,
    ) -> codec.PositionTarget:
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

    def _watch(self, fd: int) -> None:
        """Have the event loop call ``_on_readable`` when ``fd`` has data (instead of any other)."""
        self._unwatch()
        assert self._loop is not None
        self._loop.add_reader(fd, self._on_readable)
        self._rx_fd = fd

    def _unwatch(self) -> None:
        if self._rx_fd >= 0 and self._loop is not None:
            # A descriptor the transport already closed (a tcpin peer that left) is forgotten
            # by the selector all the same.
            self._loop.remove_reader(self._rx_fd)
        self._rx_fd = -1

    def _on_readable(self) -> None:
        """Event loop: read what is there (bounded), parse, filter, decode, deliver."""
        t = self._transport
        batch: list[Message] = []
        counts = [0, 0, 0, 0]  # received, foreign, rejected, bad_data
        try:
            for _ in range(_RX_MAX_READS):
                data = t.recv()
                if not data:
                    break
                if self._parse(data, batch, counts):
                    t.heard_autopilot()
                # A MAVLink frame never spans UDP datagrams: forgetting a partial frame at the
                # end of each one stops a garbage datagram with a false header from swallowing
                # the next one.
                if t.datagrams and self._parser.buf_len():
                    self._parser = _new_parser()
            fd = t.fileno()  # tcpin: the listener until a peer connects, then the peer
            if fd != self._rx_fd:
                self._watch(fd)
        except Exception as exc:  # the link is broken: every wait and later call hears of it
            self._unwatch()
            if batch or any(counts):
                self._deliver(batch, counts)
            self._rx_failed(exc)
            return
        if batch or any(counts):
            self._deliver(batch, counts)

    def _parse(self, data: bytes, batch: list[Message], counts: list[int]) -> bool:
        """Parse one read into ``batch``; whether any frame came from the target."""
        msgs = self._parser.parse_buffer(data)
        if not msgs:
            return False
        from_target = False
        sysid, compid = self.target_sysid, self.target_compid
        for m in msgs:
            if m.get_type() == "BAD_DATA":
                counts[3] += 1
                continue
            counts[0] += 1
            if m.get_srcSystem() != sysid or m.get_srcComponent() != compid:
                counts[1] += 1
                continue
            from_target = True
            decoded = codec.decode(m)
            if decoded is None:
                counts[2] += 1
            else:
                batch.append(decoded)
        return from_target

    def _deliver(self, batch: list[Message], counts: list[int]) -> None:
        """Update slots, wake waiters, feed subscriber queues."""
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


def _new_parser() -> Any:
    """A MAVLink 2 parser (it reads MAVLink 1 too) that reports bad data instead of raising."""
    parser = mavlink2.MAVLink(None)
    parser.robust_parsing = True
    return parser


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
        Connection URL (see ``MavlinkLink``).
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
