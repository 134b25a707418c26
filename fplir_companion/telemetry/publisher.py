"""Telemetry publisher: the service's state, guidance and events as JSON over Eclipse Zenoh.

The control loop calls ``publish_*`` at up to the setpoint rate; a publication must never slow
it down, and zenoh being down must never stop it (docs/architecture.md, Zenoh). So each call
only encodes the payload (JSON, UTF-8, with ``vehicle_id`` added) and appends it to a bounded
queue; when the queue is full the *oldest* message is dropped and counted, because the newest
state is the one a ground station wants. A dedicated worker thread owns every zenoh call (they
may block while a router is unreachable): it opens the session, declares the publishers, the
liveliness token and the status queryable, and drains the queue.

Key expressions (fixed contract)::

    fplir/<vehicle_id>/state      publish_state
    fplir/<vehicle_id>/guidance   publish_guidance
    fplir/<vehicle_id>/events     publish_event
    fplir/<vehicle_id>/alive      liveliness token, present while the session is up
    fplir/<vehicle_id>/status     queryable: the latest ``set_status`` dict, plus
                                  ``vehicle_id``, ``t_s`` and ``telemetry`` (the ``stats()``)
    fplir/<vehicle_id>/plan       queryable: the latest ``set_plan`` payload (no reply before
                                  the first); each ``set_plan`` also publishes the event
                                  ``plan``, so that a ground station fetches the new one
    fplir/<vehicle_id>/command    queryable (and ``.../command/<operator>``): a ground
                                  station's command, answered by ``set_command_handler``'s
                                  handler with ``{"ok", "detail"}`` (``CommandDesk``)

The payload fields are listed in :mod:`fplir_companion.telemetry.ground`.

Error handling
--------------
* A wrong ``[zenoh]`` section (malformed endpoint, listen port in use, bad TLS key) raises
  ``ConfigError("[zenoh]", key, reason)`` from :meth:`ZenohTelemetry.open`.
* An unreachable router (client mode, nothing listening at ``connect``) is not an error of the
  caller: ``open`` returns, the worker retries with back-off, and publications queue up and are
  dropped oldest-first until the link exists. A router lost later (client mode) is noticed
  within ``QueueOptions.link_check_s``; zenoh reconnects by itself.
* ``publish_*``, ``set_status`` and ``stats`` never raise and never wait on I/O.

Logging
-------
The flight goes on while the router is down, so the operator must hear about it without a
line per retry: ``OutageLog`` writes one warning when the router is found missing, one every
``OUTAGE_LOG_PERIOD_S`` (10 s) of its clock while it stays missing (with the messages dropped
so far), and one line when it is back (logger ``fplir_companion.telemetry.publisher``).
"""

from __future__ import annotations

import json
import logging
import math
import threading
import time
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, Protocol

from fplir_companion.errors import ConfigError
from fplir_companion.files.config import ZenohConfig
from fplir_companion.telemetry.closing import track
from fplir_companion.telemetry.zenoh_config import security_items

log = logging.getLogger("fplir_companion.telemetry.publisher")

#: The ``source`` of every ConfigError raised here: the config file section.
CONFIG_SECTION = "[zenoh]"
#: While something stays down, one log line this often (s of the logger's clock).
OUTAGE_LOG_PERIOD_S = 10.0

#: Channels of the queue and their key expression suffixes.
STATE = "state"
GUIDANCE = "guidance"
EVENTS = "events"
CHANNELS: tuple[str, ...] = (STATE, GUIDANCE, EVENTS)
#: Key expression suffixes of the queryables.
STATUS = "status"
PLAN = "plan"
#: The event ``set_plan`` publishes.
PLAN_EVENT = "plan"


def plan_event(plan: Mapping[str, Any]) -> dict[str, Any]:
    """The ``plan`` event announcing ``plan``: its time, the path's name and the counts."""
    path = plan.get("path")
    name = path.get("name") if isinstance(path, Mapping) else None
    wps = path.get("waypoints_ned_m") if isinstance(path, Mapping) else None
    n_wp = len(wps) if isinstance(wps, list) else 0
    n_c = len(plan.get("conductors") or ())
    n_t = len(plan.get("towers") or ())
    return {
        "t_s": plan.get("t_s"),
        "event": PLAN_EVENT,
        "detail": f"{name}: {n_wp} waypoints, {n_c} conductors, {n_t} towers",
    }


def key_expr(vehicle_id: str, suffix: str) -> str:
    """The key expression ``fplir/<vehicle_id>/<suffix>``."""
    return f"fplir/{vehicle_id}/{suffix}"


class Telemetry(Protocol):
    """What the service publishes through; ``NullTelemetry`` and ``ZenohTelemetry`` implement it."""

    def publish_state(self, payload: dict[str, Any]) -> None:
        """Queue a ``state`` sample; never blocks, never raises."""

    def publish_guidance(self, payload: dict[str, Any]) -> None:
        """Queue a ``guidance`` sample; never blocks, never raises."""

    def publish_event(self, payload: dict[str, Any]) -> None:
        """Queue an ``events`` sample; never blocks, never raises."""

    def set_status(self, status: dict[str, Any]) -> None:
        """Replace the dict the ``status`` queryable answers with."""

    def set_plan(self, plan: dict[str, Any]) -> None:
        """Replace what the ``plan`` queryable answers (``telemetry.plan.plan_payload``) and
        announce it with a ``plan`` event; never blocks, never raises."""

    def set_command_handler(self, handler: CommandHandler | None) -> None:
        """Answer the ``command`` queryable's queries with ``handler`` (None: refuse them)."""

    def stats(self) -> dict[str, int]:
        """Counters: ``published``, ``dropped``, ``errors`` (and implementation extras)."""

    def close(self) -> None:
        """Stop publishing; bounded in time, idempotent."""


# --------------------------------------------------------------------------------------------
# encoding


def _finite(value: Any) -> Any:
    """``value`` with every non-finite float replaced by ``None`` (JSON has no NaN)."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, Mapping):
        return {str(k): _finite(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_finite(v) for v in value]
    return value


def _default(obj: Any) -> Any:
    """JSON fallback for numpy scalars/arrays and other sequences the service may hand over."""
    for attr in ("tolist", "item"):
        fn = getattr(obj, attr, None)
        if callable(fn):
            return _finite(fn())
    if isinstance(obj, set | frozenset):
        return sorted(obj, key=str)
    raise TypeError(f"{type(obj).__name__} is not JSON serialisable")


def encode_payload(payload: Mapping[str, Any], vehicle_id: str) -> bytes:
    """One telemetry message: ``payload`` plus ``vehicle_id`` as compact UTF-8 JSON.

    NaN and infinities become ``null`` (NaN is how the service says "uncontrolled", but it is
    not JSON and most ground tools reject it).

    Raises
    ------
    TypeError, ValueError
        If a value cannot be represented in JSON.
    """
    body = dict(payload)
    body["vehicle_id"] = vehicle_id
    try:
        text = json.dumps(body, separators=(",", ":"), allow_nan=False, default=_default)
    except ValueError:
        text = json.dumps(_finite(body), separators=(",", ":"), allow_nan=False, default=_default)
    return text.encode("utf-8")


# --------------------------------------------------------------------------------------------
# outages


class OutageLog:
    """Log lines about something that is down, at most one per period while it stays down.

    ``down`` is called at every failed attempt or check (as often as the caller retries); it
    logs a warning the first time (``<subject> <state>: <detail>``) and then once per
    ``period_s`` of ``clock`` (``<subject> <state> for <n> s: <detail>``, n counted in whole
    periods since the first line); ``up`` logs once that it is back (``<subject> back after
    <n> s``) and re-arms the first line.

    Parameters
    ----------
    logger:
        Where the lines go.
    subject:
        What is down, as the operator reads it (``zenoh router at tcp/10.0.0.1:7447``).
    state:
        How it is down (``unreachable``, ``missing``).
    period_s:
        Least time between two lines while it stays down (s).
    clock:
        Monotonic clock (s); injectable so that tests need not wait ten seconds.
    """

    def __init__(
        self,
        logger: logging.Logger,
        subject: str,
        state: str = "unreachable",
        period_s: float = OUTAGE_LOG_PERIOD_S,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self._logger = logger
        self.subject = subject
        self.state = state
        self.period_s = period_s
        self._clock = clock
        self._since_s: float | None = None
        self._next_s = math.inf

    @property
    def is_down(self) -> bool:
        """Whether ``down`` was called since the last ``up``."""
        return self._since_s is not None

    def down(self, detail: str) -> bool:
        """It is (still) down; whether a line was logged."""
        now_s = self._clock()
        if self._since_s is None:
            self._since_s = now_s
            self._next_s = now_s + self.period_s
            self._logger.warning("%s %s: %s", self.subject, self.state, detail)
            return True
        if now_s < self._next_s:
            return False
        # On the grid of whole periods since the first line (10, 20, 30 s) however the calls
        # fall, and never two lines within one period.
        periods = math.floor((now_s - self._since_s) / self.period_s)
        self._next_s = self._since_s + (periods + 1) * self.period_s
        self._logger.warning(
            "%s %s for %.0f s: %s", self.subject, self.state, periods * self.period_s, detail
        )
        return True

    def up(self) -> bool:
        """It is back; whether a line was logged (only after a ``down``)."""
        if self._since_s is None:
            return False
        down_s = self._clock() - self._since_s
        self._since_s = None
        self._next_s = math.inf
        self._logger.info("%s back after %.0f s", self.subject, down_s)
        return True


# --------------------------------------------------------------------------------------------
# commands

#: The command queryable's suffix: ``fplir/<vehicle_id>/command`` and ``.../command/<operator>``.
COMMAND = "command"
#: A command the handler has not answered within this (s, monotonic) is answered with a
#: refusal; the service's side drops a command older than its own, shorter limit unapplied
#: (``service.commands``), so a command answered this way is never applied later.
COMMAND_REPLY_TIMEOUT_S = 2.0


@dataclass(frozen=True, slots=True)
class CommandQuery:
    """One query on the ``command`` queryable, as its handler gets it.

    Attributes
    ----------
    key_expr:
        The query's key expression (``fplir/<id>/command`` or ``.../command/<operator>``; a
        querier may send a wildcard, which the handler should refuse).
    command_key:
        ``fplir/<vehicle_id>/command`` of this vehicle.
    payload:
        The request (JSON bytes; empty when the query had none).
    received_s:
        When it arrived (``time.monotonic``), for the handler's age limit.
    reply:
        Answer once with a JSON object (``{"ok": ..., "detail": ...}``; ``vehicle_id`` is
        added); from any thread, never blocks; later calls are ignored.
    """

    key_expr: str
    command_key: str
    payload: bytes
    received_s: float
    reply: Callable[[Mapping[str, Any]], None]


#: Called in a zenoh thread for every command query; must not block (the service hands the
#: query over to its event loop and answers from there).
CommandHandler = Callable[[CommandQuery], None]


class CommandDesk:
    """Between zenoh's query threads, the command handler and the replies.

    Each query goes to the handler with a ``reply`` function; the replies are sent by the
    desk's own thread (a zenoh reply may wait on the network: neither the handler's caller nor
    the service's loop must), each query finalised after its one reply. Without a handler, or
    when the handler raises, the query is refused at once; one not answered within
    ``timeout_s`` is refused then (``COMMAND_REPLY_TIMEOUT_S``). The thread starts with the
    first query.
    """

    def __init__(
        self,
        vehicle_id: str,
        timeout_s: float = COMMAND_REPLY_TIMEOUT_S,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.vehicle_id = vehicle_id
        self.command_key = key_expr(vehicle_id, COMMAND)
        self.timeout_s = timeout_s
        self._clock = clock
        self._cv = threading.Condition()
        self._handler: CommandHandler | None = None
        self._pending: dict[int, tuple[float, Callable[[bytes], None]]] = {}
        self._outbox: deque[tuple[Callable[[bytes], None], bytes]] = deque()
        self._next_id = 0
        self._thread: threading.Thread | None = None
        self._closed = False
        self.errors = 0

    def set_handler(self, handler: CommandHandler | None) -> None:
        """Answer queries with ``handler`` from now on (None: refuse them)."""
        with self._cv:
            self._handler = handler

    def on_query(self, key: str, payload: bytes, send: Callable[[bytes], None]) -> None:
        """A query arrived (a zenoh thread): hand it to the handler. ``send`` delivers the one
        encoded reply and finalises the query; only the desk's thread calls it."""
        with self._cv:
            closed = self._closed
            if not closed:
                handler = self._handler
                self._next_id += 1
                qid = self._next_id
                self._pending[qid] = (self._clock() + self.timeout_s, send)
                self._start()
        if closed:  # the reply thread is gone: answer from this (zenoh's) thread
            self._deliver(send, self._encode({"ok": False, "detail": "the service is stopping"}))
            return
        if handler is None:
            self._answer(qid, {"ok": False, "detail": "this vehicle takes no commands now"})
            return
        query = CommandQuery(
            key, self.command_key, payload, self._clock(), lambda body: self._answer(qid, body)
        )
        try:
            handler(query)
        except Exception as exc:
            with self._cv:
                self.errors += 1
            self._answer(qid, {"ok": False, "detail": f"the vehicle failed to take it: {exc}"})

    def close(self, timeout_s: float = 1.0) -> None:
        """Refuse what is pending, send what is queued, stop the thread (bounded)."""
        with self._cv:
            if self._closed:
                return
            self._closed = True
            for qid in list(self._pending):
                self._queue_reply(qid, {"ok": False, "detail": "the service is stopping"})
            self._cv.notify_all()
            thread = self._thread
        if thread is not None:
            thread.join(timeout_s)
            track(thread)

    def _encode(self, body: Mapping[str, Any]) -> bytes:
        try:
            return encode_payload(body, self.vehicle_id)
        except Exception:
            self.errors += 1
            return encode_payload({"ok": False, "detail": "unencodable reply"}, self.vehicle_id)

    def _answer(self, qid: int, body: Mapping[str, Any]) -> None:
        with self._cv:
            self._queue_reply(qid, body)
            self._cv.notify_all()

    def _queue_reply(self, qid: int, body: Mapping[str, Any]) -> None:
        """Queue the reply of ``qid`` (a late or second one is ignored); holds ``_cv``."""
        entry = self._pending.pop(qid, None)
        if entry is None:
            return
        self._outbox.append((entry[1], self._encode(body)))

    def _start(self) -> None:
        """Start the reply thread if it is not running; holds ``_cv``."""
        if self._thread is None:
            self._thread = threading.Thread(
                target=self._run, name=f"commands-{self.vehicle_id}", daemon=True
            )
            self._thread.start()

    def _deliver(self, send: Callable[[bytes], None], data: bytes) -> None:
        try:
            send(data)
        except Exception:  # the querier gone, the session closing
            with self._cv:
                self.errors += 1

    def _run(self) -> None:
        while True:
            with self._cv:
                now_s = self._clock()
                for qid, (deadline_s, _) in list(self._pending.items()):
                    if now_s >= deadline_s:
                        self._queue_reply(
                            qid,
                            {
                                "ok": False,
                                "detail": f"the service did not answer within "
                                f"{self.timeout_s:g} s: not applied",
                            },
                        )
                if not self._outbox:
                    if self._closed and not self._pending:
                        return
                    next_s = min((d for d, _ in self._pending.values()), default=now_s + 1.0)
                    self._cv.wait(timeout=max(0.001, min(next_s - now_s, 1.0)))
                    continue
                send, data = self._outbox.popleft()
            self._deliver(send, data)


# --------------------------------------------------------------------------------------------
# the transport seam


class SinkUnreachable(Exception):
    """The sink could not be opened because its peer is not there (retry later)."""


class Sink(Protocol):
    """Where the worker thread delivers messages (zenoh in production, a fake in unit tests).

    Only the worker thread calls a sink, so it may block. A sink that can tell whether its
    peer is still there also has ``linked() -> bool`` (zenoh in client mode: a router is
    connected); the worker asks it every ``QueueOptions.link_check_s``.
    """

    def put(self, channel: str, data: bytes) -> None:
        """Deliver one encoded message of ``channel`` (``state``, ``guidance``, ``events``)."""

    def close(self) -> None:
        """Withdraw everything the sink declared (the liveliness token first)."""


#: Opens the sink; receives a function returning the encoded status reply. Raises
#: ``SinkUnreachable`` to be retried, anything else to give up.
SinkFactory = Callable[[Callable[[], bytes]], Sink]


@dataclass(frozen=True, slots=True)
class QueueOptions:
    """Sizing and timing of the publication queue and its worker.

    Attributes
    ----------
    capacity:
        Messages kept while the sink is slow or absent; older ones are dropped.
    close_timeout_s:
        Upper bound of ``close()``: time to flush the queue and undeclare (s).
    retry_initial_s, retry_max_s:
        Back-off between attempts to open an unreachable sink (s).
    open_wait_s:
        How long ``open`` waits for the first attempt, so that configuration errors are
        raised to the caller while a slow network does not hold it up (s).
    link_check_s:
        How often an open sink that can tell (``linked()``) is asked whether its peer is
        still there (s).
    """

    capacity: int = 1000
    close_timeout_s: float = 2.0
    retry_initial_s: float = 0.25
    retry_max_s: float = 5.0
    open_wait_s: float = 5.0
    link_check_s: float = 1.0


class QueuedTelemetry:
    """``Telemetry`` over any ``Sink``: bounded drop-oldest queue plus one worker thread.

    Parameters
    ----------
    vehicle_id:
        Added to every payload and to the status reply.
    sink_factory:
        Called once (or again after ``SinkUnreachable``) in the worker thread.
    options:
        Queue size and timeouts.
    clock:
        Monotonic clock (s) for the status reply's ``t_s`` when the status has none, and of
        the outage log.
    peer:
        What the sink reaches, for the log (``zenoh router at tcp/10.0.0.1:7447``).
    commands:
        The desk of the ``command`` queryable, which the sink factory feeds (a new one when
        None).
    """

    def __init__(
        self,
        vehicle_id: str,
        sink_factory: SinkFactory,
        options: QueueOptions | None = None,
        clock: Callable[[], float] = time.monotonic,
        peer: str = "telemetry sink",
        commands: CommandDesk | None = None,
    ) -> None:
        self.vehicle_id = vehicle_id
        #: Where command queries go (the sink declares the queryable and feeds it).
        self.commands = commands if commands is not None else CommandDesk(vehicle_id)
        self._opts = options or QueueOptions()
        if self._opts.capacity < 1:
            raise ValueError("capacity must be at least 1")
        self._factory = sink_factory
        self._clock = clock
        self._outage = OutageLog(log, f"telemetry {vehicle_id}: {peer}", clock=clock)
        self._cv = threading.Condition()
        self._queue: deque[tuple[str, bytes]] = deque()
        self._status: dict[str, Any] = {}
        self._plan: bytes | None = None
        self._published = 0
        self._dropped = 0
        self._errors = 0
        self._connected = False
        self._stopping = False
        self._closed = False
        self._flush_deadline_s = math.inf
        # Set once the first attempt to open the sink has finished; carries its fatal error.
        self._first_attempt = threading.Event()
        self._fatal: BaseException | None = None
        self._thread = threading.Thread(
            target=self._run, name=f"telemetry-{vehicle_id}", daemon=True
        )
        self._thread.start()

    # ---------------------------------------------------------------- caller side (never blocks)

    def publish_state(self, payload: dict[str, Any]) -> None:
        """Queue ``payload`` on ``fplir/<vehicle_id>/state``."""
        self._enqueue(STATE, payload)

    def publish_guidance(self, payload: dict[str, Any]) -> None:
        """Queue ``payload`` on ``fplir/<vehicle_id>/guidance``."""
        self._enqueue(GUIDANCE, payload)

    def publish_event(self, payload: dict[str, Any]) -> None:
        """Queue ``payload`` on ``fplir/<vehicle_id>/events``."""
        self._enqueue(EVENTS, payload)

    def set_status(self, status: dict[str, Any]) -> None:
        """Replace the status the queryable answers with (a shallow copy is kept)."""
        try:
            snapshot = dict(status)
        except Exception:
            with self._cv:
                self._errors += 1
            return
        with self._cv:
            self._status = snapshot

    def set_plan(self, plan: dict[str, Any]) -> None:
        """Replace the plan the ``plan`` queryable answers with, and queue the ``plan``
        event. Encoded here, once: a query is answered with the same bytes."""
        try:
            data = encode_payload(plan, self.vehicle_id)
            event = plan_event(plan)
        except Exception:
            with self._cv:
                self._errors += 1
            return
        with self._cv:
            self._plan = data
        self._enqueue(EVENTS, event)

    def plan_reply(self) -> bytes | None:
        """The ``plan`` queryable's answer: the last ``set_plan`` payload, or None."""
        with self._cv:
            return self._plan

    def set_command_handler(self, handler: CommandHandler | None) -> None:
        """Answer the ``command`` queryable with ``handler`` (see ``CommandDesk``); None
        refuses every command."""
        self.commands.set_handler(handler)

    def stats(self) -> dict[str, int]:
        """``published``, ``dropped``, ``errors``, plus ``queued`` and ``connected`` (0/1)."""
        with self._cv:
            return {
                "published": self._published,
                "dropped": self._dropped,
                "errors": self._errors,
                "queued": len(self._queue),
                "connected": int(self._connected),
            }

    def close(self) -> None:
        """Flush what is queued, undeclare, stop the worker; returns within ``close_timeout_s``.

        Messages still queued at the deadline are counted as dropped.
        """
        with self._cv:
            if self._closed:
                return
            self._closed = True
        # Commands first, answered ("the service is stopping") while the session is still up.
        self.commands.close(0.25 * self._opts.close_timeout_s)
        with self._cv:
            self._stopping = True
            self._flush_deadline_s = time.monotonic() + 0.5 * self._opts.close_timeout_s
            self._cv.notify_all()
        self._thread.join(0.75 * self._opts.close_timeout_s)
        track(self._thread)  # still closing the session: the process exit waits a little more
        with self._cv:
            # Whatever the worker could not send is lost: count it so the numbers add up.
            self._dropped += len(self._queue)
            self._queue.clear()

    def wait_first_attempt(self, timeout_s: float) -> BaseException | None:
        """Wait (bounded) for the first attempt to open the sink; its fatal error, if any."""
        self._first_attempt.wait(timeout_s)
        return self._fatal

    def _enqueue(self, channel: str, payload: Mapping[str, Any]) -> None:
        try:
            data = encode_payload(payload, self.vehicle_id)
        except Exception:
            # A bad payload is the service's bug, but telemetry must not take the loop down.
            with self._cv:
                self._errors += 1
            return
        with self._cv:
            if self._closed:
                self._dropped += 1
                return
            if len(self._queue) >= self._opts.capacity:
                self._queue.popleft()
                self._dropped += 1
            self._queue.append((channel, data))
            # The worker waits only on an empty queue: wake it for the first item alone.
            if len(self._queue) == 1:
                self._cv.notify()

    def _status_reply(self) -> bytes:
        """The status queryable's answer, built on demand in a zenoh thread."""
        with self._cv:
            body = dict(self._status)
        body.setdefault("t_s", self._clock())
        body["telemetry"] = self.stats()
        try:
            return encode_payload(body, self.vehicle_id)
        except Exception:
            with self._cv:
                self._errors += 1
            return encode_payload(
                {"t_s": self._clock(), "telemetry": self.stats()}, self.vehicle_id
            )

    # ---------------------------------------------------------------- worker thread

    def _run(self) -> None:
        sink = self._open_sink()
        if sink is None:
            return
        try:
            self._drain(sink)
        finally:
            try:
                sink.close()
            except Exception:
                with self._cv:
                    self._errors += 1
            with self._cv:
                self._connected = False

    def _open_sink(self) -> Sink | None:
        """Open the sink, retrying while it is unreachable; ``None`` when stopping or fatal."""
        delay_s = self._opts.retry_initial_s
        while True:
            try:
                sink = self._factory(self._status_reply)
            except SinkUnreachable:
                # Logged before it is counted: whoever sees the count sees the line too.
                self._outage.down(self._outage_detail())
                with self._cv:
                    self._errors += 1
                self._first_attempt.set()
            except Exception as exc:
                with self._cv:
                    self._errors += 1
                    self._fatal = exc
                self._first_attempt.set()
                return None
            else:
                self._outage.up()
                with self._cv:
                    self._connected = True
                self._first_attempt.set()
                if self._stopping_now():
                    sink.close()
                    return None
                return sink
            with self._cv:
                if self._cv.wait_for(lambda: self._stopping, timeout=delay_s):
                    return None
            delay_s = min(2.0 * delay_s, self._opts.retry_max_s)

    def _stopping_now(self) -> bool:
        with self._cv:
            return self._stopping

    def _outage_detail(self) -> str:
        with self._cv:
            dropped = self._dropped
        return f"retrying, telemetry lost meanwhile ({dropped} dropped so far); the flight goes on"

    def _check_link(self, sink: Sink) -> None:
        """Ask the sink (if it can tell) whether its peer is there; log an outage and its end."""
        linked = getattr(sink, "linked", None)
        if not callable(linked):
            return
        try:
            up = bool(linked())
        except Exception:
            up = False
        with self._cv:
            self._connected = up
        if up:
            self._outage.up()
        else:
            self._outage.down(self._outage_detail())

    def _drain(self, sink: Sink) -> None:
        next_check_s = time.monotonic() + self._opts.link_check_s
        while True:
            now_s = time.monotonic()
            if now_s >= next_check_s:
                self._check_link(sink)
                next_check_s = now_s + self._opts.link_check_s
            with self._cv:
                self._cv.wait_for(
                    lambda: self._queue or self._stopping,
                    timeout=max(0.0, next_check_s - time.monotonic()),
                )
                if self._stopping and (
                    not self._queue or time.monotonic() >= self._flush_deadline_s
                ):
                    return
                if not self._queue:
                    continue
                # Everything queued in one go: one wake-up per burst (a state and its guidance
                # come together), not one per message.
                batch = list(self._queue)
                self._queue.clear()
            ok = errors = 0
            for i, (channel, data) in enumerate(batch):
                if self._stopping and time.monotonic() >= self._flush_deadline_s:
                    with self._cv:
                        self._dropped += len(batch) - i
                    break
                try:
                    sink.put(channel, data)
                except Exception:
                    errors += 1
                else:
                    ok += 1
            with self._cv:
                self._published += ok
                self._errors += errors


class NullTelemetry:
    """``Telemetry`` when zenoh is disabled: counts every call, sends nothing."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._published = 0
        self.status: dict[str, Any] = {}
        self.plan: dict[str, Any] = {}
        self.command_handler: CommandHandler | None = None

    def _count(self) -> None:
        with self._lock:
            self._published += 1

    def publish_state(self, payload: dict[str, Any]) -> None:
        """Count one state sample."""
        self._count()

    def publish_guidance(self, payload: dict[str, Any]) -> None:
        """Count one guidance sample."""
        self._count()

    def publish_event(self, payload: dict[str, Any]) -> None:
        """Count one event."""
        self._count()

    def set_status(self, status: dict[str, Any]) -> None:
        """Keep the status (nobody can query it)."""
        self.status = dict(status)

    def set_plan(self, plan: dict[str, Any]) -> None:
        """Keep the plan (nobody can query it) and count its event."""
        self.plan = dict(plan)
        self._count()

    def set_command_handler(self, handler: CommandHandler | None) -> None:
        """Keep the handler (no command can arrive)."""
        self.command_handler = handler

    def stats(self) -> dict[str, int]:
        """``published`` counts calls; nothing is ever dropped."""
        with self._lock:
            return {"published": self._published, "dropped": 0, "errors": 0}

    def close(self) -> None:
        """Nothing to release."""


# --------------------------------------------------------------------------------------------
# zenoh


def zenoh_config(cfg: ZenohConfig) -> Any:
    """The ``zenoh.Config`` for ``cfg``.

    Keys set: ``mode``, ``listen/endpoints``, ``connect/endpoints``,
    ``scouting/multicast/enabled``, and with ``[zenoh.tls]`` and ``access_control``
    zenoh's ``transport/link/tls`` and ``access_control`` (``telemetry.zenoh_config``).

    Raises
    ------
    ConfigError
        ``("[zenoh]", key, reason)`` for a value zenoh rejects.
    """
    import zenoh

    for name, endpoints in (("listen", cfg.listen), ("connect", cfg.connect)):
        for i, ep in enumerate(endpoints):
            problem = _endpoint_problem(ep)
            if problem:
                raise ConfigError(CONFIG_SECTION, f"{name}[{i}]", f"{ep!r}: {problem}")
    conf = zenoh.Config()
    items: list[tuple[str, str, Any]] = [
        ("mode", "mode", cfg.mode),
        ("listen", "listen/endpoints", list(cfg.listen)),
        ("connect", "connect/endpoints", list(cfg.connect)),
        ("multicast_scouting", "scouting/multicast/enabled", cfg.multicast_scouting),
    ]
    items += security_items(cfg.tls, cfg.acl)
    for key, path, value in items:
        try:
            conf.insert_json5(path, json.dumps(value))
        except zenoh.ZError as exc:
            raise ConfigError(CONFIG_SECTION, key, _zenoh_reason(exc, value)) from exc
    return conf


#: Protocols whose address is ``host:port``; zenoh only finds a bad port when it dials, and a
#: client would then retry a typo for ever as if the router were down.
_IP_PROTOCOLS = ("tcp", "udp", "tls", "quic", "ws")


def _endpoint_problem(endpoint: str) -> str:
    """What is wrong with the address of an IP endpoint, or ``""``."""
    proto, _, rest = endpoint.partition("/")
    if proto not in _IP_PROTOCOLS:
        return ""
    address = rest.split("?", 1)[0].split("#", 1)[0]
    host, sep, port = address.rpartition(":")
    if not sep or not host:
        return f"use {proto}/HOST:PORT"
    if not port.isdigit() or not 0 <= int(port) <= 65535:
        return f"port {port!r} is not a number in 0..65535"
    return ""


def _zenoh_reason(exc: BaseException, value: Any = None) -> str:
    """One readable line from a zenoh error (drop the Rust source locations)."""
    text = " ".join(str(exc).split())
    for marker in (" at /", ' at "/'):
        cut = text.find(marker)
        if cut > 0:
            text = text[:cut]
    text = text.replace("[", "").replace("]", "").rstrip(". ") or type(exc).__name__
    prefix = f"{value!r}: " if value is not None and not isinstance(value, bool) else ""
    return f"{prefix}zenoh rejected it: {text}"


def _open_error_key(message: str, cfg: ZenohConfig) -> str:
    """Which ``[zenoh]`` key an error of ``zenoh.open`` is most likely about."""
    lowered = message.lower()
    if "address already in use" in lowered:
        return "listen"
    for ep in cfg.listen:
        if ep in message:
            return "listen"
    for ep in cfg.connect:
        if ep in message:
            return "connect"
    if "tls" in lowered or "certificate" in lowered:
        return "tls"
    if "listener" in lowered or "bind" in lowered:
        return "listen"
    if cfg.listen and not cfg.connect:
        return "listen"
    if cfg.connect and not cfg.listen:
        return "connect"
    return ""


class _ZenohSink:
    """The zenoh session of one vehicle: publishers, liveliness token, status and plan
    queryables."""

    def __init__(
        self,
        cfg: ZenohConfig,
        vehicle_id: str,
        status_reply: Callable[[], bytes],
        plan_reply: Callable[[], bytes | None] = lambda: None,
        commands: CommandDesk | None = None,
    ):
        import zenoh

        conf = zenoh_config(cfg)
        # Typed loosely: zenoh's stubs leave close()/undeclare() unannotated.
        session: Any
        try:
            session = zenoh.open(conf)
        except zenoh.ZError as exc:
            message = str(exc)
            if cfg.mode == "client" and "unable to connect" in message.lower():
                raise SinkUnreachable(message) from exc
            raise ConfigError(
                CONFIG_SECTION, _open_error_key(message, cfg), _zenoh_reason(exc)
            ) from exc
        self._session: Any = session
        self._client = cfg.mode == "client"
        self._status_key = key_expr(vehicle_id, STATUS)
        self._plan_key = key_expr(vehicle_id, PLAN)
        self._encoding = zenoh.Encoding.APPLICATION_JSON
        self._status_reply = status_reply
        self._plan_reply = plan_reply
        try:
            # DROP: a congested link loses samples instead of stalling this thread, and the
            # queue in front already keeps only the newest ones.
            drop = zenoh.CongestionControl.DROP
            self._publishers = {
                STATE: session.declare_publisher(
                    key_expr(vehicle_id, STATE), congestion_control=drop
                ),
                GUIDANCE: session.declare_publisher(
                    key_expr(vehicle_id, GUIDANCE), congestion_control=drop
                ),
                EVENTS: session.declare_publisher(
                    key_expr(vehicle_id, EVENTS),
                    congestion_control=drop,
                    priority=zenoh.Priority.INTERACTIVE_HIGH,
                ),
            }
            self._queryable = session.declare_queryable(self._status_key, self._on_query)
            self._plan_queryable = session.declare_queryable(self._plan_key, self._on_plan_query)
            self._commands = commands
            if commands is not None:
                # ``/**`` takes the key itself and ``.../command/<operator>`` (mission.commands).
                self._command_queryable = session.declare_queryable(
                    commands.command_key + "/**", self._on_command
                )
            self._token: Any = session.liveliness().declare_token(key_expr(vehicle_id, "alive"))
        except zenoh.ZError as exc:
            session.close()
            raise ConfigError(CONFIG_SECTION, "", _zenoh_reason(exc)) from exc

    def _on_query(self, query: Any) -> None:
        # Runs in a zenoh thread; an exception here would only be logged by zenoh.
        try:
            with query:
                query.reply(self._status_key, self._status_reply(), encoding=self._encoding)
        except Exception:  # pragma: no cover - depends on the querier going away mid-reply
            pass

    def _on_plan_query(self, query: Any) -> None:
        # No plan yet: no reply; the querier's get ends empty as soon as the query is
        # finalised, when it leaves this callback.
        try:
            with query:
                data = self._plan_reply()
                if data is not None:
                    query.reply(self._plan_key, data, encoding=self._encoding)
        except Exception:  # pragma: no cover - depends on the querier going away mid-reply
            pass

    def _on_command(self, query: Any) -> None:
        # A zenoh thread: the desk hands the query to the handler and replies from its own
        # thread (``send``), which also finalises the query.
        commands = self._commands
        assert commands is not None
        key = str(query.key_expr)
        payload = query.payload
        data = b"" if payload is None else payload.to_bytes()
        # A wildcard query (fplir/*/command) is answered on this vehicle's own key.
        reply_key = key if not any(ch in key for ch in "*$") else commands.command_key
        encoding = self._encoding

        def send(body: bytes) -> None:
            try:
                query.reply(reply_key, body, encoding=encoding)
            finally:
                query.drop()

        commands.on_query(key, data, send)

    def put(self, channel: str, data: bytes) -> None:
        self._publishers[channel].put(data, encoding=self._encoding)

    def linked(self) -> bool:
        """Client mode: whether a router is connected (zenoh reconnects by itself after a
        loss). A peer is linked by definition: other peers come and go."""
        return not self._client or bool(list(self._session.info.routers_zid()))

    def close(self) -> None:
        # The token first, so that ground stations see the vehicle leave even if the rest of
        # the teardown is slow.
        try:
            self._token.undeclare()
        finally:
            self._session.close()


class ZenohTelemetry(QueuedTelemetry):
    """``Telemetry`` over a zenoh session configured from ``[zenoh]``.

    Build it with :meth:`open`.
    """

    @classmethod
    def open(
        cls,
        cfg: ZenohConfig,
        vehicle_id: str,
        options: QueueOptions | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> ZenohTelemetry:
        """Open the session (in the worker thread) and return once it is up or pending.

        Waits at most ``options.open_wait_s`` for the first attempt, so that a configuration
        mistake is reported here; an unreachable router is not waited for.

        Parameters
        ----------
        cfg:
            The ``[zenoh]`` section.
        vehicle_id:
            The ``<vehicle_id>`` of the key expressions.
        options:
            Queue size and timeouts (defaults: ``QueueOptions()``).
        clock:
            Monotonic clock (s) of the status reply and of the outage log (tests).

        Raises
        ------
        ConfigError
            ``("[zenoh]", key, reason)``: zenoh rejected an endpoint, the listen port is in
            use, a TLS key is wrong.
        """
        zenoh_config(cfg)  # syntax errors are raised here, in the caller's thread
        commands = CommandDesk(vehicle_id)

        # The plan's answer comes from the instance the factory is made for, which exists
        # only after the factory: looked up at each query.
        owner: list[QueuedTelemetry] = []

        def plan_reply() -> bytes | None:
            return owner[0].plan_reply() if owner else None

        def factory(status_reply: Callable[[], bytes]) -> Sink:
            return _ZenohSink(cfg, vehicle_id, status_reply, plan_reply, commands)

        opts = options or QueueOptions()
        where = ", ".join(cfg.connect) or "-"
        peer = f"zenoh router at {where} (client mode)" if cfg.mode == "client" else "zenoh"
        tel = cls(vehicle_id, factory, opts, clock=clock, peer=peer, commands=commands)
        owner.append(tel)
        fatal = tel.wait_first_attempt(opts.open_wait_s)
        if fatal is not None:
            tel.close()
            if isinstance(fatal, ConfigError):
                raise fatal
            raise ConfigError(CONFIG_SECTION, "", _zenoh_reason(fatal)) from fatal
        return tel


def open_telemetry(cfg: ZenohConfig, vehicle_id: str) -> Telemetry:
    """``ZenohTelemetry.open`` when ``cfg.enabled``, else a ``NullTelemetry``.

    Says in one INFO line whether the telemetry is encrypted (``[zenoh.tls]``) and who may
    read it (``access_control``), so that an open link is never a surprise in the journal.
    """
    if not cfg.enabled:
        return NullTelemetry()
    log.info("%s", security_line(cfg))
    return ZenohTelemetry.open(cfg, vehicle_id)


def security_line(cfg: ZenohConfig) -> str:
    """One line: the session's TLS and access control, or that it has neither."""
    if cfg.tls is None:
        return (
            "zenoh telemetry is unencrypted and unauthenticated (no [zenoh.tls]): anyone "
            "on the network can read it and query the vehicle"
        )
    who = f"certificate {cfg.tls.certificate}"
    if cfg.acl is None:
        return f"zenoh telemetry over mutual TLS ({who}); no access_control file"
    names = ", ".join(cfg.acl.common_names())
    return f"zenoh telemetry over mutual TLS ({who}); access control {cfg.acl.source} ({names})"
