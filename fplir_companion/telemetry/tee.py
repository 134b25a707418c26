"""One telemetry sink feeding two: the zenoh publisher and the onboard flight log.

The service publishes through one ``TelemetrySink``; on the robot its messages go both to
zenoh (the ground stations) and to the MCAP flight log. Neither side blocks or raises
(``telemetry.publisher``, ``telemetry.flightlog``), so the tee is a plain fan-out. The status
the zenoh queryable answers carries the log's counters as ``flight_log``: a ground station sees
messages dropped from the log, or the log turned off, while the flight goes on.
"""

from __future__ import annotations

from typing import Any

from fplir_companion.telemetry.flightlog import FlightLog
from fplir_companion.telemetry.publisher import CommandHandler, Telemetry


class TeeTelemetry:
    """``Telemetry`` over ``primary`` (zenoh, or its null stand-in) and a ``FlightLog``.

    ``stats()`` is the primary's, plus the log's counters prefixed ``log_``; ``close()``
    closes the primary, then the log (its files finished last, the flight's end included).
    """

    def __init__(self, primary: Telemetry, flight_log: FlightLog) -> None:
        self.primary = primary
        self.flight_log = flight_log

    def publish_state(self, payload: dict[str, Any]) -> None:
        """To both."""
        self.primary.publish_state(payload)
        self.flight_log.publish_state(payload)

    def publish_guidance(self, payload: dict[str, Any]) -> None:
        """To both."""
        self.primary.publish_guidance(payload)
        self.flight_log.publish_guidance(payload)

    def publish_event(self, payload: dict[str, Any]) -> None:
        """To both."""
        self.primary.publish_event(payload)
        self.flight_log.publish_event(payload)

    def publish_setpoint(self, payload: dict[str, Any]) -> None:
        """A setpoint as sent: to the log only (zenoh's ``guidance`` carries guidance's own)."""
        self.flight_log.publish_setpoint(payload)

    def set_plan(self, plan: dict[str, Any]) -> None:
        """The live view's plan to both: zenoh's ``plan`` queryable and the log's scene."""
        self.primary.set_plan(plan)
        self.flight_log.set_plan(plan)

    def set_command_handler(self, handler: CommandHandler | None) -> None:
        """Commands come over zenoh only: the primary's."""
        self.primary.set_command_handler(handler)

    def on_raw(self, frame: bytes) -> None:
        """A raw MAVLink frame, in or out: to the log's tlog."""
        self.flight_log.on_raw(frame)

    def set_status(self, status: dict[str, Any]) -> None:
        """The status to both; zenoh's with the log's counters as ``flight_log``."""
        self.flight_log.set_status(status)
        self.primary.set_status({**status, "flight_log": self.flight_log.stats()})

    def stats(self) -> dict[str, int]:
        """The primary's counters and the log's, prefixed ``log_``."""
        out = dict(self.primary.stats())
        out.update({f"log_{k}": v for k, v in self.flight_log.stats().items()})
        return out

    def close(self) -> None:
        """The primary, then the log; both bounded in time, idempotent."""
        try:
            self.primary.close()
        finally:
            self.flight_log.close()
