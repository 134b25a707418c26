"""An asyncio-friendly MAVLink 2 link to one autopilot.

::

    async with open_link("udpin:127.0.0.1:14540", target_sysid=1) as link:
        hb = await link.wait_heartbeat(timeout_s=10.0)      # learns the flavour
        await link.request_message_interval(MSG_ID_LOCAL_POSITION_NED, 20.0)
        pos = await link.wait_for(LocalPosition, timeout_s=0.5)
        link.send_setpoint((0.2, 0.0, 0.0), yaw_rad=0.0)

The link owns its transport (``transport``: UDP, TCP or serial) and uses pymavlink only as the
codec: the ``ardupilotmega`` dialect's parser, encoder and message classes.

Receiving runs on the event loop: a reader on the transport's descriptor (``add_reader``; no
timeout, so an idle link costs nothing) reads what is there, at most ``_RX_MAX_READS`` reads per
wake-up so a flood never holds the loop for long, parses with pymavlink's MAVLink 2 parser, keeps
only messages from the target sysid/compid, decodes them into the codec dataclasses (dropping
non-finite ones) and delivers the batch at once: latest-value slots, waiters and per-subscriber
bounded queues (oldest dropped first, so a slow consumer still sees the newest state). The
kernel's receive buffer (``transport.RX_SOCKET_BUFFER_BYTES``) holds what arrives while the loop
is busy. One thread does everything: no hand-over between threads per message, which at 20 Hz
is a measurable part of the service's CPU.

Sending happens on the same thread (one non-blocking send of the encoded frame; a stream's
rest waits in the transport's bounded frame queue, drained when the descriptor is writable);
the parser and the encoder are separate ``MAVLink`` objects, so neither touches the other's
state.

Faults, each handled here so the service never sees it as an exception:

- **A send fails** (EAGAIN, ENOBUFS, ENETUNREACH, ECONNREFUSED on UDP, a broken TCP peer, a
  serial write error, a full frame queue): counted (``stats.send_errors``; a setpoint also in
  ``stats.setpoints_unsent``), logged at most every ``SEND_ERROR_LOG_PERIOD_S`` with the count
  and the last error, and the send returns normally (``send_message`` says ``False``). A frame with nobody to hear it (udpin
  before the autopilot, a device not open) is counted in ``stats.unsent``.
- **Nothing to open yet** (a serial device not plugged in, a TCP peer refusing), or **the peer
  gone** (TCP closed, a USB autopilot that re-enumerates): the link tries again every
  ``reopen_period_s``, logs every ``WAIT_LOG_PERIOD_S``, and uses the transport once it opens.
  To the service it is a missing HEARTBEAT; ``wait_heartbeat``'s error names the reason.
- **An autopilot reboot** (``time_boot_ms`` of LOCAL_POSITION_NED or ATTITUDE going back by
  more than ``boots.REBOOT_TOLERANCE_MS``, or a HEARTBEAT after a silence longer than
  ``heartbeat_timeout_s``): an ``AutopilotReboot`` is delivered before the message that showed
  it, ``boot_count`` grows, and every message interval the link was asked for is asked again.
  A position or attitude older than the last delivered one of the same boot is dropped
  (``stats.late``).
- **udpin/udpbcast**: the first address that sent the target's HEARTBEAT is the autopilot;
  datagrams from any other address are dropped unread (``stats.strangers``; one log line per
  address) and never answered, unless the autopilot has been silent for
  ``heartbeat_timeout_s`` and the other address sends the target's HEARTBEAT (a restarted
  autopilot on a new port): it then takes over, with a log line.
- **Signing** (``signing_key``): every frame sent is signed (``signing``), and from the
  target only frames signed with the key and newer than the last of their stream are taken;
  unsigned, badly signed, replayed and MAVLink 1 frames are dropped before they are decoded
  (``stats.unsigned``, ``bad_signature``, ``replayed``, ``mavlink1``), logged at most every
  ``SIGNING_LOG_PERIOD_S``. So a forged position, HEARTBEAT or COMMAND_ACK never reaches the
  service, and on udpin an unsigned HEARTBEAT never makes its sender the peer. The outgoing
  timestamp is stored in ``timestamp_file`` every ``signing.SAVE_PERIOD_S`` and at close.

Errors that still raise: a malformed URL, or one that cannot be opened for a reason worth
telling (a UDP port held by another process, a serial device locked by one), raises
``LinkError`` (one line) from the constructor; a failure of the receive path that is none of
the above fails every pending wait and every later call with ``LinkError``; no HEARTBEAT in
time raises ``NoHeartbeat`` (a ``LinkError``); a refused command,
or one never acknowledged, raises ``MissionError``; a non-finite setpoint raises ``ValueError``
and nothing is sent.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import time
from collections.abc import AsyncIterator, Awaitable, Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol, TypeVar

from fplir_companion.errors import LinkError, MissionError, NoHeartbeat
from fplir_companion.mavlink import codec
from fplir_companion.mavlink import constants as c
from fplir_companion.mavlink._dialect import mavlink2
from fplir_companion.mavlink.boots import BootWatch, Verdict
from fplir_companion.mavlink.flavour import FLAVOURS, Flavour, flavour_of_autopilot
from fplir_companion.mavlink.messages import (
    Attitude,
    AutopilotReboot,
    CommandAck,
    Heartbeat,
    LocalPosition,
    Message,
    ParamValue,
)
from fplir_companion.mavlink.signing import (
    SAVE_PERIOD_S,
    Drop,
    Signer,
    TimestampStore,
    start_timestamp,
)
from fplir_companion.mavlink.transport import PeerLost, Transport, Unavailable, parse_url

log = logging.getLogger("fplir_companion.mavlink.connection")

M = TypeVar("M", bound=Message)

#: Reads per wake-up before handing a batch over (bounds the batch latency under a flood).
_RX_MAX_READS = 64
#: The first HEARTBEAT's retry period while a udpin/tcpin link has nobody to answer yet (s).
_AWAITING_PEER_PERIOD_S = 0.05
#: Send errors are logged at most this often (s), with their count and the last one.
SEND_ERROR_LOG_PERIOD_S = 10.0
#: While the connection cannot be opened, a log line this often (s).
WAIT_LOG_PERIOD_S = 10.0
#: How often a connection that cannot be opened is tried again (s).
REOPEN_PERIOD_S = 0.5
#: Frames dropped by the signing check are logged at most this often (s), with their counts.
SIGNING_LOG_PERIOD_S = 10.0
#: Foreign udpin senders named in the log, at most (a flood of addresses costs no memory).
_STRANGERS_NAMED = 32


class Opener(Protocol):
    """What the link opens its transport with (``transport.Endpoint``; a test's fake)."""

    @property
    def url(self) -> str:
        """The URL it opens."""
        ...

    @property
    def blocking_open(self) -> bool:
        """Whether ``open`` may block (a TCP connect): the link then opens on its loop only."""
        ...

    def open(self) -> Transport:
        """Open now; ``Unavailable`` when worth trying again, ``LinkError`` otherwise."""
        ...

    def open_async(self) -> Awaitable[Transport]:
        """Open without blocking the running loop (the same errors)."""
        ...


@dataclass(slots=True)
class LinkStats:
    """Counters of the link (read on the event loop thread).

    Attributes
    ----------
    received:
        MAVLink frames parsed (any sender).
    accepted:
        Frames from the target decoded into a dataclass and delivered.
    foreign:
        Frames from another sysid/compid, ignored.
    rejected:
        Frames from the target dropped by the codec (non-finite values) or not used.
    bad_data:
        Byte runs the parser rejected (garbage, bad CRC).
    dropped:
        Messages a full subscriber queue lost (oldest first).
    late:
        Positions and attitudes older than the last delivered of the same boot, dropped.
    strangers:
        udpin/udpbcast datagrams from an address other than the autopilot's, dropped unread.
    sent:
        Frames handed to the transport (written, or queued whole behind a stream's backlog).
    send_errors:
        Sends that failed (the transport raised; a full frame queue included).
    unsent:
        Frames not sent for want of a peer (no connection open, udpin before the autopilot).
    setpoints_sent, setpoints_unsent:
        Of those, the SET_POSITION_TARGET_LOCAL_NED frames that went out, and that did not
        (send errors and want of a peer together).
    unsigned, bad_signature, replayed, mavlink1:
        With a signing key: frames from the target's ids dropped unread because they carry no
        signature, a wrong one, a timestamp not newer than their stream's last, or are
        MAVLink 1 (which cannot be signed).
    """

    received: int = 0
    accepted: int = 0
    foreign: int = 0
    rejected: int = 0
    bad_data: int = 0
    dropped: int = 0
    late: int = 0
    strangers: int = 0
    sent: int = 0
    send_errors: int = 0
    unsent: int = 0
    setpoints_sent: int = 0
    setpoints_unsent: int = 0
    unsigned: int = 0
    bad_signature: int = 0
    replayed: int = 0
    mavlink1: int = 0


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

    Use ``open_link`` (an async context manager that also runs the heartbeat and the upkeep);
    construct this directly only to drive ``start``/``run_heartbeat``/``run_upkeep``/``close``
    yourself.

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
    heartbeat_timeout_s:
        A HEARTBEAT after a longer silence (s) is taken for a reboot; a udpin autopilot silent
        this long may be replaced by another address sending its HEARTBEAT.
    reopen_period_s:
        How often a connection that cannot be opened (or was lost) is tried again (s).
    signing_key:
        The 32-byte MAVLink 2 signing key, or None for an unsigned link (see the module's
        docstring).
    signing_link_id:
        The link id in the signatures sent.
    timestamp_file:
        Where the signing timestamp is kept across restarts (None: not kept; the wall clock
        alone then orders the timestamps).
    wall_clock:
        Unix seconds: the signing timestamps.
    opener:
        What opens the transport; by default ``transport.parse_url(url)`` (tests pass a fake).
        The constructor opens it, except a TCP client's, which ``run_upkeep`` connects without
        blocking the loop (so does it every later attempt).
    clock:
        Monotonic seconds: message ages, the heartbeat silence, the log periods.

    Raises
    ------
    LinkError
        If the URL is malformed or cannot be opened for a reason other than its device or
        peer not being there yet (one line naming it and the reason).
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
        heartbeat_timeout_s: float = 3.0,
        reopen_period_s: float = REOPEN_PERIOD_S,
        signing_key: bytes | None = None,
        signing_link_id: int = 0,
        timestamp_file: Path | None = None,
        wall_clock: Callable[[], float] = time.time,
        opener: Opener | None = None,
        clock: Callable[[], float] = time.monotonic,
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
        self.heartbeat_timeout_s = heartbeat_timeout_s
        self.reopen_period_s = reopen_period_s
        self.stats = LinkStats()
        #: ArduCopter's WPNAV_SPEED_UP and WPNAV_SPEED_DN (m/s; its defaults until read): the
        #: scale of SET_ATTITUDE_TARGET's thrust as a climb rate (``send_attitude_target``).
        self.climb_limits_m_s: tuple[float, float] = (2.5, 1.5)
        #: Called with every whole frame received (any sender, before the filters) and every
        #: frame sent, on the event loop: the flight log's tlog. It must not block.
        self.raw_tap: Callable[[bytes], None] | None = None
        self._clock = clock
        self._flavour: Flavour | None = FLAVOURS[flavour] if flavour != "auto" else None  # type: ignore[index]
        self._rx_fd = -1  # the descriptor the event loop watches for reading, -1 when none
        self._tx_fd = -1  # ... for writing (a stream's queued frames), -1 when none
        self._loop: asyncio.AbstractEventLoop | None = None
        self._parser = _new_parser()
        self._encoder = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self._latest: dict[type[Any], tuple[Any, float]] = {}
        self._waiters: list[_Waiter] = []
        self._listeners: list[Callable[[Message], None]] = []
        self._queues: list[asyncio.Queue[Message]] = []
        self._command_lock: asyncio.Lock | None = None
        self._upkeep_due: asyncio.Event | None = None
        self._t0_s = clock()
        self._rx_error: BaseException | None = None
        self._closed = False
        self._boots = BootWatch(heartbeat_timeout_s)
        #: Every interval asked for, by message id (the last rate asked), replayed on a reboot.
        self._intervals: dict[int, float] = {}
        self._replay_due = False
        # send errors: the count at the last log line, when the next may be
        self._send_errors_logged = 0
        self._next_send_log_s = -math.inf
        self._last_send_error = ""
        # waiting for the connection: since when, why, when the next log line may be
        self._waiting_since_s: float | None = None
        self._waiting_reason: str | None = None
        self._next_wait_log_s = -math.inf
        # udpin: when the autopilot's address was last heard; strangers already named
        self._peer_heard_s = -math.inf
        self._strangers_named: set[object] = set()
        # signing: the state, where its timestamp is kept, when it is next saved and logged
        self._signer: Signer | None = None
        self._stamps = TimestampStore(timestamp_file) if timestamp_file is not None else None
        self._next_stamp_save_s = -math.inf
        self._next_signing_log_s = -math.inf
        self._signing_logged = 0
        if signing_key is not None:
            stored = self._stamps.load() if self._stamps is not None else None
            self._signer = Signer(
                signing_key,
                link_id=signing_link_id,
                initial_timestamp_10us=start_timestamp(stored, wall_clock()),
                wall_clock=wall_clock,
            )
            self._signer.install(self._encoder)
        self._opener: Opener = opener if opener is not None else parse_url(url)
        self._transport: Transport | None = None
        if self._opener.blocking_open:
            return  # a TCP connect: the upkeep makes it on the loop, which it never blocks
        try:
            self._transport = self._opener.open()  # last: nothing to undo if it fails
        except Unavailable as exc:
            self._waiting_since_s = clock()
            self._waiting_reason = str(exc)

    # --- lifecycle ----------------------------------------------------------------------------

    def start(self) -> None:
        """Start receiving on the running event loop (a reader on the transport)."""
        if self._loop is not None:
            raise RuntimeError("link already started")
        self._check_alive()
        self._loop = asyncio.get_running_loop()
        self._command_lock = asyncio.Lock()
        self._upkeep_due = asyncio.Event()
        if self._transport is not None:
            self._watch(self._transport.fileno())
        elif self._waiting_reason is not None:
            self._log_waiting(self._waiting_reason)

    def close(self) -> None:
        """Release everything the link holds; idempotent, and safe after a failed ``start``.

        Stops watching the transport, closes it, and fails pending waits with LinkError. Call
        it from the event loop's thread (``open_link`` does).
        """
        if self._closed:
            return
        self._closed = True
        self.save_signing_timestamp()
        self._unwatch()
        t, self._transport = self._transport, None
        if t is not None:
            with contextlib.suppress(OSError):
                t.close()
        if self._upkeep_due is not None:
            self._upkeep_due.set()
        self._fail_waiters(LinkError(f"MAVLink link {self.url} closed"))

    async def run_heartbeat(self) -> None:
        """Send the service's HEARTBEAT at ``heartbeat_rate_hz`` until cancelled."""
        period_s = 1.0 / self.heartbeat_rate_hz
        while True:
            self.send_message(codec.heartbeat_message())
            if self._clock() >= self._next_stamp_save_s:
                self.save_signing_timestamp()
            # udpin (tcpin) can answer only once the autopilot has been heard (has connected):
            # until then, try again soon, so the first HEARTBEAT follows by a moment, not a period.
            t = self._transport
            awaiting = t is None or t.awaiting_peer
            await asyncio.sleep(min(period_s, _AWAITING_PEER_PERIOD_S) if awaiting else period_s)

    async def run_upkeep(self) -> None:
        """Until cancelled: open the connection again while it is not open, and ask again for
        the message intervals after a reboot. Never raises for a fault of the link."""
        due = self._upkeep_due
        if due is None:
            raise RuntimeError("link not started")
        while not self._closed:
            due.clear()
            if self._transport is None:
                await self._reopen()
            if self._replay_due and self._transport is not None:
                self._replay_due = False
                await self._replay_intervals()
                continue
            if self._transport is None:
                with contextlib.suppress(TimeoutError):
                    async with asyncio.timeout(self.reopen_period_s):
                        await due.wait()
            else:
                await due.wait()

    # --- state ---------------------------------------------------------------------------------

    @property
    def flavour(self) -> Flavour | None:
        """The autopilot's flavour (from config, or learnt by ``wait_heartbeat``)."""
        return self._flavour

    @property
    def connected(self) -> bool:
        """Whether the transport is open (a serial device present, a TCP peer connected)."""
        return self._transport is not None

    @property
    def waiting_reason(self) -> str | None:
        """Why the connection is not open (one line naming the URL), or None when it is."""
        return None if self._transport is not None else self._waiting_reason

    @property
    def boot_count(self) -> int:
        """Autopilot reboots seen so far (each delivered as an ``AutopilotReboot``)."""
        return self._boots.boots

    @property
    def signed(self) -> bool:
        """Whether the link signs what it sends and takes only signed frames."""
        return self._signer is not None

    def save_signing_timestamp(self) -> None:
        """Store the signing timestamp now (a signed link with a ``timestamp_file``); a
        failure is logged, never raised (the wall clock still orders the timestamps)."""
        if self._signer is None or self._stamps is None:
            return
        self._next_stamp_save_s = self._clock() + SAVE_PERIOD_S
        try:
            self._stamps.save(self._signer.timestamp_10us)
        except OSError as exc:
            log.warning(
                "cannot store the MAVLink signing timestamp in %s: %s",
                self._stamps.path,
                exc.strerror or exc,
            )

    @property
    def send_errors(self) -> int:
        """Sends that failed so far (``stats.send_errors``)."""
        return self.stats.send_errors

    def latest(self, kind: type[M]) -> M | None:
        """The newest accepted message of a kind, or ``None`` if none yet."""
        slot = self._latest.get(kind)
        return None if slot is None else slot[0]

    def latest_age_s(self, kind: type[Message]) -> float:
        """Seconds (monotonic) since the newest message of a kind arrived; inf if never."""
        slot = self._latest.get(kind)
        return math.inf if slot is None else self._clock() - slot[1]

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
            # Not asyncio.wait_for: on Python 3.11 it swallows a cancellation that arrives as
            # the message does, and the cancelled caller carries on.
            async with asyncio.timeout(timeout_s):
                return await fut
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
            If no autopilot HEARTBEAT arrives in time (naming why, when the connection is not
            open).
        LinkError
            If the autopilot is neither ArduPilot nor PX4 while the flavour is ``auto``.
        """
        try:
            hb = await self.wait_for(
                Heartbeat, lambda h: h.autopilot != c.MAV_AUTOPILOT_INVALID, timeout_s
            )
        except TimeoutError:
            why = self.waiting_reason
            raise NoHeartbeat(
                f"no HEARTBEAT from sysid {self.target_sysid} compid {self.target_compid} "
                f"on {self.url} within {timeout_s:g} s" + (f" ({why})" if why else "")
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

    def send_message(self, msg: Any) -> bool:
        """Encode and send one pymavlink message as this service (MAVLink 2).

        Returns
        -------
        bool
            Whether the frame went out (or waits whole in a stream's queue). A send error or
            the want of a peer is counted (``stats``) and logged, never raised.

        Raises
        ------
        LinkError
            If the link is closed or its receive path failed.
        """
        self._check_alive()
        return self._send_frame(self._pack(msg), setpoint=False)

    def time_boot_ms(self) -> int:
        """Milliseconds since this link was opened (the service's own clock in messages)."""
        return int((self._clock() - self._t0_s) * 1000.0) & 0xFFFFFFFF

    def send_setpoint(
        self,
        vel_ned_m_s: Sequence[float],
        yaw_rad: float,
        accel_ned_m_s2: Sequence[float] | None = None,
        pos_ned_m: Sequence[float] | None = None,
    ) -> codec.PositionTarget:
        """Send one SET_POSITION_TARGET_LOCAL_NED ([position +] velocity [+ accel] + yaw,
        LOCAL_NED; ``codec.setpoint``).

        Whether it went out is counted in ``stats.setpoints_sent`` / ``stats.setpoints_unsent``
        (a send error never raises).

        Raises
        ------
        ValueError
            If a value is non-finite (nothing is sent, nothing counted).
        LinkError
            If the link is closed or its receive path failed.
        """
        sp = codec.setpoint(vel_ned_m_s, yaw_rad, accel_ned_m_s2, self.time_boot_ms(), pos_ned_m)
        self._send_setpoint(codec.setpoint_message(sp, self.target_sysid, self.target_compid))
        return sp

    def _send_setpoint(self, msg: Any) -> None:
        """Send one setpoint message (counted in ``stats`` as a setpoint)."""
        self._check_alive()
        self._send_frame(self._pack(msg), setpoint=True)

    def send_attitude_target(
        self,
        roll_rad: float,
        pitch_rad: float,
        yaw_rad: float,
        climb_m_s: float,
    ) -> codec.AttitudeTarget:
        """Send one SET_ATTITUDE_TARGET: the attitude (ZYX Euler angles, rad) and a climb rate
        (m/s, up positive) as ArduCopter GUIDED reads the thrust field, scaled by the
        autopilot's climb limits ``climb_limits_m_s`` (WPNAV_SPEED_UP, WPNAV_SPEED_DN).
        Counted as a setpoint (``stats``), as ``send_setpoint``.

        Raises
        ------
        ValueError
            If a value is non-finite (nothing is sent, nothing counted).
        LinkError
            If the link is closed or its receive path failed.
        """
        up_m_s, down_m_s = self.climb_limits_m_s
        at = codec.attitude_target(
            roll_rad, pitch_rad, yaw_rad, climb_m_s, up_m_s, down_m_s, self.time_boot_ms()
        )
        self._send_setpoint(
            codec.attitude_target_message(at, self.target_sysid, self.target_compid)
        )
        return at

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
                    async with asyncio.timeout(remaining_s):  # not wait_for (see wait_for)
                        ack = await acks.get()
                except TimeoutError:
                    return None
                if ack.result == c.MAV_RESULT_IN_PROGRESS:
                    deadline_s = loop.time() + timeout_s
                    continue
                return ack
        finally:
            with contextlib.suppress(ValueError):
                self._listeners.remove(listener)

    async def read_param(
        self, name: str, *, timeout_s: float | None = None, retries: int | None = None
    ) -> ParamValue:
        """One of the autopilot's parameters: PARAM_REQUEST_READ by its id, waiting for the
        PARAM_VALUE of that id, asked again on silence as ``command_long`` is (the link's
        ``command_timeout_s`` and ``command_retries`` unless given).

        Raises
        ------
        ValueError
            ``name`` is no parameter id (1-16 ASCII characters).
        MissionError
            No PARAM_VALUE of ``name`` after every attempt (the autopilot has no such
            parameter, or does not answer).
        LinkError
            If the link is closed or its receive path failed.
        """
        timeout_s = self.command_timeout_s if timeout_s is None else timeout_s
        retries = self.command_retries if retries is None else retries
        request = codec.param_request_read_message(self.target_sysid, self.target_compid, name)
        values: asyncio.Queue[ParamValue] = asyncio.Queue()

        def listener(msg: Message) -> None:
            if isinstance(msg, ParamValue) and msg.name == name:
                values.put_nowait(msg)

        self._listeners.append(listener)
        try:
            for _ in range(retries + 1):
                self.send_message(request)
                try:
                    async with asyncio.timeout(timeout_s):  # not wait_for (see wait_for)
                        return await values.get()
                except TimeoutError:
                    self._check_alive()
        finally:
            with contextlib.suppress(ValueError):
                self._listeners.remove(listener)
        raise MissionError(
            f"no PARAM_VALUE of {name} from sysid {self.target_sysid} after "
            f"{retries + 1} attempts of {timeout_s:g} s"
        )

    async def request_message_interval(self, msg_id: int, rate_hz: float) -> CommandAck:
        """Ask the autopilot to stream a message at ``rate_hz`` (0 stops it).

        Uses MAV_CMD_SET_MESSAGE_INTERVAL (param1 message id, param2 interval in µs). The link
        remembers the last rate asked for each message, refused or not, and asks again after
        an autopilot reboot (a rebooted autopilot streams its defaults).
        """
        interval_us = codec.message_interval_us(rate_hz)  # refuses a bad rate before it is kept
        self._intervals[msg_id] = rate_hz
        return await self.command_long(
            c.MAV_CMD_SET_MESSAGE_INTERVAL,
            (float(msg_id), interval_us),
            name=f"SET_MESSAGE_INTERVAL({msg_id}, {rate_hz:g} Hz)",
        )

    async def _replay_intervals(self) -> None:
        """Ask again for every interval asked so far (after a reboot); refusals are logged."""
        for msg_id, rate_hz in list(self._intervals.items()):
            try:
                await self.command_long(
                    c.MAV_CMD_SET_MESSAGE_INTERVAL,
                    (float(msg_id), codec.message_interval_us(rate_hz)),
                    name=f"SET_MESSAGE_INTERVAL({msg_id}, {rate_hz:g} Hz) after a reboot",
                )
            except MissionError as exc:
                log.warning("%s", exc)
            except LinkError:
                return  # closed meanwhile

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

    async def takeoff_amsl(self, alt_msl_m: float) -> CommandAck:
        """MAV_CMD_NAV_TAKEOFF to ``alt_msl_m`` (m above mean sea level) from where the vehicle
        stands, its heading kept: PX4 reads param7 as an altitude AMSL (and NaN latitude,
        longitude and yaw as "here, as it is")."""
        if not math.isfinite(alt_msl_m):
            raise ValueError(f"alt_msl_m must be finite, got {alt_msl_m!r}")
        return await self.command_long(
            c.MAV_CMD_NAV_TAKEOFF,
            (0.0, 0.0, 0.0, math.nan, math.nan, math.nan, alt_msl_m),
            name=f"takeoff to {alt_msl_m:.2f} m AMSL",
        )

    # --- internals: sending --------------------------------------------------------------------

    def _pack(self, msg: Any) -> bytes:
        enc = self._encoder
        buf: bytes = msg.pack(enc)
        enc.seq = (enc.seq + 1) & 0xFF
        return buf

    def _send_frame(self, buf: bytes, *, setpoint: bool) -> bool:
        st = self.stats
        t = self._transport
        if t is None or t.awaiting_peer:
            st.unsent += 1
            st.setpoints_unsent += setpoint
            return False
        try:
            t.send(buf)
        except OSError as exc:
            st.setpoints_unsent += setpoint
            self._send_failed(exc)
            return False
        st.sent += 1
        st.setpoints_sent += setpoint
        if self.raw_tap is not None:
            self.raw_tap(buf)
        if t.wants_write and self._tx_fd < 0 and self._loop is not None:
            self._tx_fd = t.fileno()
            self._loop.add_writer(self._tx_fd, self._on_writable)
        return True

    def _send_failed(self, exc: OSError) -> None:
        """Count a failed send; log the count and the last error at most every period."""
        st = self.stats
        st.send_errors += 1
        self._last_send_error = " ".join(str(exc).split()) or type(exc).__name__
        now_s = self._clock()
        if now_s < self._next_send_log_s:
            return
        self._next_send_log_s = now_s + SEND_ERROR_LOG_PERIOD_S
        log.warning(
            "MAVLink send on %s failed: %d send errors (%d since the last report), last: %s",
            self.url,
            st.send_errors,
            st.send_errors - self._send_errors_logged,
            self._last_send_error,
        )
        self._send_errors_logged = st.send_errors

    def _on_writable(self) -> None:
        """Event loop: the stream can take more of its queued frames."""
        t = self._transport
        try:
            if t is not None:
                t.flush()
        except OSError as exc:  # a broken peer: its reader hears of it and reopens
            self._send_failed(exc)
            self._unwatch_writer()
            return
        if t is None or not t.wants_write:
            self._unwatch_writer()

    # --- internals: the connection -------------------------------------------------------------

    def _log_waiting(self, reason: str) -> None:
        now_s = self._clock()
        if self._waiting_since_s is None:
            self._waiting_since_s = now_s
        self._waiting_reason = reason
        if now_s < self._next_wait_log_s:
            return
        self._next_wait_log_s = now_s + WAIT_LOG_PERIOD_S
        log.warning(
            "%s; waiting for it (%.0f s so far, trying every %g s)",
            reason,
            now_s - self._waiting_since_s,
            self.reopen_period_s,
        )

    async def _reopen(self) -> None:
        try:
            t = await self._opener.open_async()
        except LinkError as exc:
            # After the start every failure is waited for: a device that came back locked by
            # a modem prober, a peer that refuses for a while.
            self._log_waiting(str(exc))
            return
        if self._closed:
            t.close()
            return
        since_s = self._waiting_since_s
        self._transport = t
        self._parser = _new_parser()  # nothing of the old connection's bytes
        self._waiting_since_s = None
        self._waiting_reason = None
        self._next_wait_log_s = -math.inf  # the next outage is logged at once
        self._watch(t.fileno())
        if since_s is None:
            log.info("MAVLink connection %s open", self.url)
        else:
            log.info("MAVLink connection %s open after %.1f s", self.url, self._clock() - since_s)

    def _lost(self, exc: PeerLost) -> None:
        """The transport's peer went away: close it and have the upkeep open it again."""
        self._unwatch()
        t, self._transport = self._transport, None
        if t is not None:
            with contextlib.suppress(OSError):
                t.close()
        log.warning("MAVLink connection %s lost: %s; opening it again", self.url, exc)
        now_s = self._clock()
        self._waiting_since_s = now_s
        self._waiting_reason = f"MAVLink connection {self.url!r} lost: {exc}"
        self._next_wait_log_s = now_s + WAIT_LOG_PERIOD_S
        if self._upkeep_due is not None:
            self._upkeep_due.set()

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
        self._unwatch_writer()
        if self._rx_fd >= 0 and self._loop is not None:
            # A descriptor the transport already closed (a tcpin peer that left) is forgotten
            # by the selector all the same.
            with contextlib.suppress(OSError):
                self._loop.remove_reader(self._rx_fd)
        self._rx_fd = -1

    def _unwatch_writer(self) -> None:
        if self._tx_fd >= 0 and self._loop is not None:
            # epoll refuses to modify a descriptor already closed; the selector then forgets
            # it whole, which is what is wanted.
            with contextlib.suppress(OSError):
                self._loop.remove_writer(self._tx_fd)
        self._tx_fd = -1

    # --- internals: receiving ------------------------------------------------------------------

    def _on_readable(self) -> None:
        """Event loop: read what is there (bounded), parse, filter, decode, deliver."""
        t = self._transport
        if t is None:
            return
        batch: list[Message] = []
        try:
            for _ in range(_RX_MAX_READS):
                data = t.recv()
                if not data:
                    break
                if t.learns_peer:
                    self._datagram(t, data, batch)
                else:
                    self._accept(self._parse(data)[0], batch)
                # A MAVLink frame never spans UDP datagrams: forgetting a partial frame at the
                # end of each one stops a garbage datagram with a false header from swallowing
                # the next one.
                if t.datagrams and self._parser.buf_len():
                    self._parser = _new_parser()
            fd = t.fileno()  # tcpin: the listener until a peer connects, then the peer
            if fd != self._rx_fd:
                self._watch(fd)
        except PeerLost as exc:
            self._deliver(batch)
            self._lost(exc)
            return
        except Exception as exc:  # the link is broken: every wait and later call hears of it
            self._unwatch()
            self._deliver(batch)
            self._rx_failed(exc)
            return
        self._deliver(batch)

    def _datagram(self, t: Transport, data: bytes, batch: list[Message]) -> None:
        """One udpin/udpbcast datagram: the autopilot's, a stranger's, or the first HEARTBEAT."""
        sender, peer = t.sender, t.peer
        now_s = self._clock()
        if peer is not None and sender == peer:
            self._peer_heard_s = now_s
            self._accept(self._parse(data)[0], batch)
            return
        silent_s = now_s - self._peer_heard_s
        if peer is not None and silent_s <= self.heartbeat_timeout_s:
            self.stats.strangers += 1
            self._name_stranger(sender, peer)
            return
        msgs, heartbeat = self._parse(data)
        if heartbeat:
            t.heard_autopilot()
            self._peer_heard_s = now_s
            if peer is None:
                log.info("MAVLink %s: the autopilot is at %s", self.url, _address(sender))
            else:
                log.warning(
                    "MAVLink %s: the autopilot now answers from %s (%s silent for %.1f s)",
                    self.url,
                    _address(sender),
                    _address(peer),
                    silent_s,
                )
        elif peer is not None:
            self.stats.strangers += 1
            self._name_stranger(sender, peer)
            return
        self._accept(msgs, batch)

    def _name_stranger(self, sender: object, peer: object) -> None:
        named = self._strangers_named
        if sender in named or len(named) > _STRANGERS_NAMED:
            return
        named.add(sender)
        if len(named) > _STRANGERS_NAMED:
            log.warning("MAVLink %s: more foreign senders, no longer named", self.url)
            return
        log.warning(
            "MAVLink %s: ignoring datagrams from %s, not the autopilot (at %s); never answered",
            self.url,
            _address(sender),
            _address(peer),
        )

    def _parse(self, data: bytes) -> tuple[list[Message], bool]:
        """The target's messages in one read, decoded; whether one is its autopilot HEARTBEAT."""
        msgs = self._parser.parse_buffer(data)
        if not msgs:
            return [], False
        st = self.stats
        out: list[Message] = []
        heartbeat = False
        sysid, compid = self.target_sysid, self.target_compid
        tap = self.raw_tap
        for m in msgs:
            if m.get_type() == "BAD_DATA":
                st.bad_data += 1
                continue
            st.received += 1
            if tap is not None:
                tap(bytes(m.get_msgbuf()))
            if m.get_srcSystem() != sysid or m.get_srcComponent() != compid:
                st.foreign += 1
                continue
            if self._signer is not None:
                drop = self._signer.check(m)
                if drop is not None:
                    self._signing_dropped(drop)
                    continue
            decoded = codec.decode(m)
            if decoded is None:
                st.rejected += 1
                continue
            if isinstance(decoded, Heartbeat) and decoded.autopilot != c.MAV_AUTOPILOT_INVALID:
                heartbeat = True
            out.append(decoded)
        return out, heartbeat

    def _signing_dropped(self, drop: Drop) -> None:
        """Count a frame the signing check dropped; log the counts at most every period."""
        st = self.stats
        if drop is Drop.UNSIGNED:
            st.unsigned += 1
        elif drop is Drop.BAD_SIGNATURE:
            st.bad_signature += 1
        elif drop is Drop.REPLAYED:
            st.replayed += 1
        else:
            st.mavlink1 += 1
        now_s = self._clock()
        if now_s < self._next_signing_log_s:
            return
        self._next_signing_log_s = now_s + SIGNING_LOG_PERIOD_S
        total = st.unsigned + st.bad_signature + st.replayed + st.mavlink1
        log.warning(
            "MAVLink %s: dropped %d frames claiming to be the autopilot (%d since the last "
            "report) that the key does not sign: %d unsigned, %d badly signed, %d replayed, "
            "%d MAVLink 1",
            self.url,
            total,
            total - self._signing_logged,
            st.unsigned,
            st.bad_signature,
            st.replayed,
            st.mavlink1,
        )
        self._signing_logged = total

    def _accept(self, msgs: list[Message], batch: list[Message]) -> None:
        """Judge decoded messages by the autopilot's clock (late ones, reboots) into ``batch``."""
        boots = self._boots
        for msg in msgs:
            if isinstance(msg, (LocalPosition, Attitude)):
                verdict = boots.on_stamped(type(msg).__name__, msg.time_boot_ms)
                if verdict is Verdict.LATE:
                    self.stats.late += 1
                    continue
                if verdict is Verdict.REBOOT:
                    batch.append(self._rebooted(msg.time_boot_ms))
            elif (
                isinstance(msg, Heartbeat)
                and msg.autopilot != c.MAV_AUTOPILOT_INVALID
                and boots.on_heartbeat(self._clock())
            ):
                batch.append(self._rebooted(None))
            self.stats.accepted += 1
            batch.append(msg)

    def _rebooted(self, time_boot_ms: int | None) -> AutopilotReboot:
        reason = self._boots.reason
        log.warning(
            "autopilot on %s rebooted (%s): asking again for %d message intervals",
            self.url,
            reason,
            len(self._intervals),
        )
        if self._intervals:
            self._replay_due = True
            if self._upkeep_due is not None:
                self._upkeep_due.set()
        return AutopilotReboot(self._boots.boots, reason, time_boot_ms)

    def _deliver(self, batch: list[Message]) -> None:
        """Update slots, wake waiters, feed subscriber queues."""
        if not batch:
            return
        st = self.stats
        now_s = self._clock()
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


def _address(addr: object) -> str:
    """``HOST:PORT`` of a socket address."""
    if isinstance(addr, tuple) and len(addr) >= 2:
        return f"{addr[0]}:{addr[1]}"
    return str(addr)


def _new_parser() -> Any:
    """A MAVLink 2 parser (it reads MAVLink 1 too) that reports bad data instead of raising."""
    parser = mavlink2.MAVLink(None)
    parser.robust_parsing = True
    return parser


@contextlib.asynccontextmanager
async def open_link(url: str, **kwargs: Any) -> AsyncIterator[MavlinkLink]:
    """Open a link, start receiving, sending HEARTBEATs and its upkeep; close all on exit.

    A connection whose device or peer is not there yet does not fail here: the link opens it
    when it can (``MavlinkLink``), and waiting for the autopilot's HEARTBEAT is the caller's.

    The heartbeat and upkeep tasks are supervised like TaskGroup members, without wrapping the
    body's own exceptions in an ExceptionGroup: if one fails, the body is cancelled and that
    task's error is raised in its place, so no task dies silently. On exit both are cancelled
    and awaited.

    Parameters
    ----------
    url:
        Connection URL (see ``MavlinkLink``).
    **kwargs:
        Keyword arguments of ``MavlinkLink``.

    Raises
    ------
    LinkError
        If the URL is malformed or cannot be opened for a reason worth telling (see
        ``MavlinkLink``), or the link fails while in use.
    """
    link = MavlinkLink(url, **kwargs)
    body = asyncio.current_task()
    tasks: list[asyncio.Task[None]] = []
    failed: list[BaseException] = []

    def supervise(t: asyncio.Task[None]) -> None:
        if not t.cancelled() and t.exception() is not None and body is not None:
            failed.append(t.exception())  # type: ignore[arg-type]
            body.cancel()

    try:
        link.start()
        for work, name in (
            (link.run_heartbeat(), "mavlink-heartbeat"),
            (link.run_upkeep(), "mavlink-upkeep"),
        ):
            task = asyncio.create_task(work, name=name)
            task.add_done_callback(supervise)
            tasks.append(task)
        try:
            yield link
        except asyncio.CancelledError:
            if failed and body is not None:
                body.uncancel()
                raise failed[0] from None
            raise
    finally:
        for task in tasks:
            task.remove_done_callback(supervise)
            task.cancel()
        for task in tasks:
            with contextlib.suppress(asyncio.CancelledError, LinkError):
                await task
        link.close()


__all__ = [
    "REOPEN_PERIOD_S",
    "SEND_ERROR_LOG_PERIOD_S",
    "SIGNING_LOG_PERIOD_S",
    "WAIT_LOG_PERIOD_S",
    "LinkStats",
    "MavlinkLink",
    "Opener",
    "open_link",
]
