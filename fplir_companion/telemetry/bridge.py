"""``watch --foxglove``: every vehicle's zenoh telemetry on a Foxglove WebSocket server.

The ground station hands every sample to ``FoxgloveBridge`` (a ``ground.Listener``) in a zenoh
thread; the bridge only appends it to a bounded queue (the oldest dropped and counted when
full), so a slow client or a slow conversion never holds zenoh up. Its own worker thread
converts and logs (``channels.SceneChannels``, one per vehicle, created when the vehicle is
first heard of) and fetches plans: when a vehicle appears, on its ``plan`` event (a new
flight), and every ``PLAN_RETRY_S`` while it has none. The server (foxglove-sdk) sends to
each client from its own threads, dropping the oldest messages of a client that does not keep
up.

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

log = logging.getLogger("fplir_companion.telemetry.bridge")

#: While a vehicle has no plan, ask again this often (s, the ground station's clock).
PLAN_RETRY_S = 2.0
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
        self.query_plan = query_plan
        self._clock = clock
        self._capacity = capacity
        self._cv = threading.Condition()
        self._queue: deque[tuple[str, str, Any]] = deque()
        self._stopping = False
        self._vehicles: dict[str, SceneChannels] = {}
        # Vehicle id -> when to ask for its plan next (0: at once); absent: it has one.
        self._plan_due: dict[str, float] = {}
        self.dropped = 0
        self.handled = 0
        self._thread = threading.Thread(target=self._run, name="foxglove-bridge", daemon=True)
        self._thread.start()

    @property
    def port(self) -> int:
        """The port the server listens on."""
        return int(self._server.port)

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
                self._cv.notify()

    # ---------------------------------------------------------------- worker

    def _channels(self, vehicle_id: str) -> SceneChannels:
        ch = self._vehicles.get(vehicle_id)
        if ch is None:
            ch = self._vehicles[vehicle_id] = SceneChannels(self.ctx, vehicle_id)
            self._plan_due[vehicle_id] = 0.0
        return ch

    def _handle(self, vehicle_id: str, kind: str, payload: Any) -> None:
        ch = self._channels(vehicle_id)
        if kind == "state":
            ch.on_state(payload)
        elif kind == "guidance":
            ch.on_guidance(payload)
        elif kind == "events":
            ch.on_event(payload)
            if payload.get("event") == "plan":
                self._plan_due[vehicle_id] = 0.0
        self.handled += 1

    def _fetch_plans(self) -> None:
        query = self.query_plan
        if query is None:
            return
        now_s = self._clock()
        for vehicle_id, due_s in list(self._plan_due.items()):
            if due_s > now_s or self._stopping_now():
                continue
            plan = query(vehicle_id)
            if plan is None:
                self._plan_due[vehicle_id] = self._clock() + PLAN_RETRY_S
                continue
            del self._plan_due[vehicle_id]
            self._vehicles[vehicle_id].on_plan(plan)

    def _stopping_now(self) -> bool:
        with self._cv:
            return self._stopping

    def _run(self) -> None:
        while True:
            with self._cv:
                self._cv.wait_for(lambda: self._queue or self._stopping, timeout=PLAN_RETRY_S / 4.0)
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
            try:
                self._fetch_plans()
            except Exception:
                log.exception("foxglove bridge: cannot fetch a plan")

    def close(self) -> None:
        """Stop the worker and the server (bounded); idempotent."""
        with self._cv:
            if self._stopping:
                return
            self._stopping = True
            self._cv.notify_all()
        self._thread.join(PLAN_QUERY_TIMEOUT_S + 1.0)
        self._server.stop()
