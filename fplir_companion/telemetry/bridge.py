"""``watch --foxglove``: every vehicle's zenoh telemetry on a Foxglove WebSocket server.

The ground station hands every sample to ``FoxgloveBridge`` (a ``ground.Listener``) in a zenoh
thread; the bridge only appends it to a bounded queue (the oldest dropped and counted when
full), so a slow client or a slow conversion never holds zenoh up. Its worker thread
converts and logs (``channels.SceneChannels``, one per vehicle, created when the vehicle is
first heard of). A second thread fetches plans, since a query may take up to its timeout:
when a vehicle appears, on its ``plan`` event (a new flight), every ``PLAN_RETRY_S`` while it
has none and every ``PLAN_REFRESH_S`` when it has one (in case an event was lost); a plan
fetched joins the queue like a sample, and redraws the scene only when it differs. The server (foxglove-sdk)
sends to each client from its own threads, dropping the oldest messages of a client that does
not keep up.

A port in use, or an address that cannot be bound, is a ``ConfigError`` naming
``--foxglove`` (one line, exit 2).
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from collections.abc import Callable
from typing import Any

import foxglove

from fplir_companion.errors import ConfigError
from fplir_companion.telemetry.channels import SceneChannels
from fplir_companion.telemetry.ground import FOXGLOVE_HOST, FOXGLOVE_PORT, PLAN_QUERY_TIMEOUT_S
from fplir_companion.telemetry.publisher import PLAN_EVENT

log = logging.getLogger("fplir_companion.telemetry.bridge")

#: While a vehicle has no plan, ask again this often (s, the ground station's clock).
PLAN_RETRY_S = 2.0
#: With a plan, ask again this often all the same: a ``plan`` event lost on the way (the
#: vehicle's queue drops its oldest messages while a router is down) delays a new plan by at
#: most this much (s).
PLAN_REFRESH_S = 10.0
#: Samples kept while the worker is behind.
QUEUE_CAPACITY = 2000

#: Fetches a vehicle's plan payload (``GroundStation.query_plan``); blocks, bounded.
PlanQuery = Callable[[str], "dict[str, Any] | None"]


def _reason(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return text.removeprefix("FoxgloveError: ") or type(exc).__name__


class FoxgloveBridge:
    """A Foxglove WebSocket server fed with telemetry samples.

    Parameters
    ----------
    host, port:
        Where the server listens (port 0: any free port, see ``port``).
    query_plan:
        How to fetch a vehicle's plan; may be set later (``query_plan`` attribute), since the
        ground station is opened after the server.
    capacity:
        Samples kept while the worker is behind; older ones are dropped.
    clock:
        Monotonic clock (s) of the plan retries.

    Raises
    ------
    ConfigError
        ``--foxglove``: the address cannot be bound (a port in use, an unknown host).
    """

    def __init__(
        self,
        host: str = FOXGLOVE_HOST,
        port: int = FOXGLOVE_PORT,
        query_plan: PlanQuery | None = None,
        capacity: int = QUEUE_CAPACITY,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.ctx = foxglove.Context()
        try:
            self._server = foxglove.start_server(
                name="fplir-companion", host=host, port=port, context=self.ctx
            )
        except RuntimeError as exc:
            raise ConfigError(
                "--foxglove", "", f"cannot serve on {host}:{port}: {_reason(exc)}"
            ) from exc
        self.host = host
        self._query_plan = query_plan
        self._clock = clock
        self._capacity = capacity
        self._cv = threading.Condition()
        self._queue: deque[tuple[str, str, Any]] = deque()
        self._stopping = False
        self._vehicles: dict[str, SceneChannels] = {}
        # Vehicle id -> when to ask for its plan next (0: at once); absent while the fetcher
        # asks. Guarded by _cv.
        self._plan_due: dict[str, float] = {}
        self.dropped = 0
        self.handled = 0
        self._thread = threading.Thread(target=self._run, name="foxglove-bridge", daemon=True)
        self._fetcher = threading.Thread(target=self._fetch, name="foxglove-plans", daemon=True)
        self._thread.start()
        self._fetcher.start()

    @property
    def query_plan(self) -> PlanQuery | None:
        """How plans are fetched (``None``: not yet)."""
        return self._query_plan

    @query_plan.setter
    def query_plan(self, query: PlanQuery | None) -> None:
        with self._cv:
            self._query_plan = query
            self._cv.notify_all()

    def channels_of(self, vehicle_id: str) -> SceneChannels | None:
        """The channels of ``vehicle_id`` once it has been heard of (its ``counts`` say what
        was logged), else None."""
        return self._vehicles.get(vehicle_id)

    @property
    def port(self) -> int:
        """The port the server listens on."""
        return int(self._server.port)

    @property
    def app_url(self) -> str | None:
        """A link that opens Foxglove's web app on this server (None once stopped)."""
        url = self._server.app_url()
        return None if url is None else str(url)

    @property
    def url(self) -> str:
        """``ws://host:port``: what Foxglove's "Open connection" asks for."""
        return f"ws://{self.host}:{self.port}"

    # ---------------------------------------------------------------- zenoh side (never waits)

    def sample(self, vehicle_id: str, kind: str, payload: dict[str, Any]) -> None:
        """Queue a sample of ``vehicle_id`` (``state``, ``guidance``, ``events``)."""
        self._put((vehicle_id, kind, payload))

    def alive(self, vehicle_id: str, alive: bool) -> None:
        """A vehicle appeared (its plan is fetched) or went away (its channels stay)."""
        if alive:
            self._put((vehicle_id, "alive", None))

    def _put(self, item: tuple[str, str, Any]) -> None:
        with self._cv:
            if self._stopping:
                return
            if len(self._queue) >= self._capacity:
                self._queue.popleft()
                self.dropped += 1
            self._queue.append(item)
            if len(self._queue) == 1:
                # Both threads wait on this condition: wake the worker whichever waits first.
                self._cv.notify_all()

    # ---------------------------------------------------------------- worker

    def _ask_plan(self, vehicle_id: str) -> None:
        with self._cv:
            self._plan_due[vehicle_id] = 0.0
            self._cv.notify_all()

    def _channels(self, vehicle_id: str) -> SceneChannels:
        ch = self._vehicles.get(vehicle_id)
        if ch is None:
            ch = self._vehicles[vehicle_id] = SceneChannels(self.ctx, vehicle_id)
            self._ask_plan(vehicle_id)
        return ch

    def _handle(self, vehicle_id: str, kind: str, payload: Any) -> None:
        ch = self._channels(vehicle_id)
        if kind == "state":
            ch.on_state(payload)
        elif kind == "guidance":
            ch.on_guidance(payload)
        elif kind == "events":
            ch.on_event(payload)
            if payload.get("event") == PLAN_EVENT:
                self._ask_plan(vehicle_id)
        elif kind == "plan" and payload != ch.plan:
            ch.on_plan(payload)
        self.handled += 1

    def _run(self) -> None:
        while True:
            with self._cv:
                self._cv.wait_for(lambda: self._queue or self._stopping)
                if self._stopping:
                    return
                batch = list(self._queue)
                self._queue.clear()
            for vehicle_id, kind, payload in batch:
                try:
                    self._handle(vehicle_id, kind, payload)
                except Exception:
                    # A payload the conversion cannot take must not end the bridge.
                    log.exception("foxglove bridge: cannot convert a %s sample", kind)

    # ---------------------------------------------------------------- plan fetcher

    def _next_due(self) -> tuple[str | None, float]:
        """(a vehicle whose plan is due now, or None; how long until the next is due, s).
        Called with ``_cv`` held; a vehicle returned is taken off the list."""
        if self.query_plan is None or not self._plan_due:
            return None, PLAN_RETRY_S
        now_s = self._clock()
        vehicle_id, due_s = min(self._plan_due.items(), key=lambda kv: kv[1])
        if due_s <= now_s:
            del self._plan_due[vehicle_id]
            return vehicle_id, 0.0
        return None, due_s - now_s

    def _fetch(self) -> None:
        while True:
            with self._cv:
                vehicle_id, wait_s = self._next_due()
                while vehicle_id is None and not self._stopping:
                    self._cv.wait(wait_s)
                    vehicle_id, wait_s = self._next_due()
                if self._stopping or vehicle_id is None:
                    return
                query = self.query_plan
            if query is None:
                continue
            try:
                plan = query(vehicle_id)
            except Exception:
                log.exception("foxglove bridge: cannot fetch the plan of %s", vehicle_id)
                plan = None
            again_s = self._clock() + (PLAN_RETRY_S if plan is None else PLAN_REFRESH_S)
            with self._cv:
                # Unless a plan event asked again meanwhile: then at once.
                self._plan_due.setdefault(vehicle_id, again_s)
            if plan is not None:
                self._put((vehicle_id, "plan", plan))

    def close(self) -> None:
        """Stop the worker and the server (bounded); idempotent."""
        with self._cv:
            if self._stopping:
                return
            self._stopping = True
            self._cv.notify_all()
        self._thread.join(PLAN_QUERY_TIMEOUT_S + 1.0)
        self._fetcher.join(PLAN_QUERY_TIMEOUT_S + 1.0)
        self._server.stop()
