"""What the path service and the work cycle share with their callers: the telemetry sink and
systemd notifier they need (protocols), how a run behaves (``ServiceOptions``) and what it
reports (``ServiceReport``, ``CycleReport``).

Nothing here runs: the runners are ``service.path_service`` (``run_service``) and
``service.cycle_runner`` (``run_cycle``).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Literal, Protocol

from fplir_companion.mission.cycle import LegResult
from fplir_companion.mission.logic import Sample

if TYPE_CHECKING:
    from fplir_companion.service.progress import ProgressTracker

#: Bound on the wait for the hold mode's acknowledgement at a stop (s), retries included.
HANDOVER_TIMEOUT_S = 3.0


class TelemetrySink(Protocol):
    """What the service needs of a telemetry publisher (``telemetry.publisher`` implements it)."""

    def publish_state(self, payload: dict[str, Any]) -> None:
        """Publish a ``state`` sample (never blocks)."""

    def publish_guidance(self, payload: dict[str, Any]) -> None:
        """Publish a ``guidance`` sample (never blocks)."""

    def publish_event(self, payload: dict[str, Any]) -> None:
        """Publish an event (never blocks)."""

    def set_status(self, status: dict[str, Any]) -> None:
        """Update what the status queryable answers."""

    def set_plan(self, plan: dict[str, Any]) -> None:
        """Update what the plan queryable answers (``telemetry.plan.plan_payload``)."""

    def set_command_handler(self, handler: Callable[[Any], None] | None) -> None:
        """Hand the ground's commands to ``handler`` (``service.commands``); None refuses
        them."""


class Notifier(Protocol):
    """What the service needs of the systemd notifier (``service.notify`` implements it)."""

    def ready(self) -> None:
        """READY=1."""

    def status(self, text: str) -> None:
        """STATUS=..."""

    def watchdog(self) -> None:
        """WATCHDOG=1."""

    def extend_timeout(self, timeout_s: float) -> None:
        """EXTEND_TIMEOUT_USEC=... (the start may take ``timeout_s`` more)."""

    @property
    def watchdog_interval_s(self) -> float | None:
        """The unit's WatchdogSec from ``WATCHDOG_USEC`` (s), or None."""

    def stopping(self) -> None:
        """STOPPING=1."""


@dataclass
class ServiceOptions:
    """How ``run_service`` behaves beyond the config.

    Attributes
    ----------
    exit_when_done:
        Return once the path is complete (``demo``); ``run`` keeps serving until stopped.
    mission_timeout_s:
        Give up (``MissionError``) after this much wall time without completing (demo/tests).
    progress:
        Called with a one-line progress text about once per simulated second.
    land_when_done:
        Overrides the path's ``on_done`` and ``mission.on_done`` when not None.
    record:
        Keep every step and event for the report (demo, compare, tests); ``run``, which serves
        for days, keeps none, so its memory does not grow with flight time.
    heartbeat_timeout_s:
        Give up (``NoHeartbeat``) when no autopilot HEARTBEAT arrives for this long after the
        start (a SITL that failed to boot); None, for ``run``, waits as long as it takes: a
        flight controller may boot long after the onboard computer.
    model:
        What is flown, for the run summary's ``model``: ``vehicle`` on the robot, or the
        simulator the caller started (``sitl``, ``ardupilot``).
    end_on_hold:
        Also return, with the report (not completed, its failsafes), once a failsafe holds the
        vehicle (phase HOLD), instead of holding until the pilot takes the mode away: for a
        simulated vehicle nobody will take over (``demo``, the fleet). The vehicle is handed
        over as at a stop.
    stop_handover:
        At a stop while flying: ``confirm`` (``run``) requests the hold mode and waits, at
        most ``HANDOVER_TIMEOUT_S``, for the autopilot's acknowledgement with the link's
        retries; ``request`` sends the request once and returns, for a simulator that is torn
        down with the service (a Ctrl-C reaches it too, and it would never answer).
    tracker:
        Where the run keeps its progress, so that a restart resumes (``service.progress``);
        None keeps none (a demo, a test, no state directory).
    """

    exit_when_done: bool = False
    mission_timeout_s: float | None = None
    progress: Callable[[str], None] | None = None
    land_when_done: bool | None = None
    record: bool = True
    heartbeat_timeout_s: float | None = None
    model: str = "vehicle"
    end_on_hold: bool = False
    stop_handover: Literal["confirm", "request"] = "confirm"
    tracker: ProgressTracker | None = None


@dataclass
class ServiceReport:
    """What a run did: completion, failsafes, and the run summary (docs/architecture.md)."""

    completed: bool
    failsafes: list[str]
    summary: dict[str, Any]
    setpoints_sent: int = 0
    events: list[dict[str, Any]] = field(default_factory=list)
    samples: list[Sample] = field(default_factory=list)
    #: (start, end) of every timed hold, vehicle time (s): the metrics leave them out.
    holds_s: list[tuple[float, float]] = field(default_factory=list)


@dataclass
class CycleReport:
    """What ``run_cycle`` did: the cycle's end, its measurements and every flight's report.

    Attributes
    ----------
    completed:
        The cycle reached DONE: every step flown (the goals are judged from ``results``).
    phase:
        The cycle's last phase (``DONE``, ``FAILED``, or where a stop left it).
    failure:
        Why it failed (a collision's STATUSTEXT, a failsafe, a timeout, a stop), or "".
    collision:
        The first collision STATUSTEXT, or "".
    results:
        Every landing's, walk's and lift-off's measurement against its goal.
    flights:
        The reports of the flights flown, in order.
    failsafes:
        The failsafes of every flight.
    events:
        The cycle's own events (phases, touchdowns, walks, lift-offs), vehicle time.
    setpoints_sent:
        Setpoints the cycle sent between the flights (the flights' are in their reports).
    control_s:
        Vehicle time the cycle was in control between the flights (streaming setpoints, s).
    longest_gap_s:
        The longest vehicle-time gap between two of those setpoints (s).
    aborted:
        ``aborted by operator NAME in PHASE of STEP`` when a ground station's abort ended the
        cycle on the line (then also its ``failure``), else "".
    wheel_refreshes:
        Wheel commands sent again while walking (``ServiceLoop.refresh_wheels``: the motor
        controller's deadman, ``mission.wheels``), unacknowledged.
    """

    completed: bool
    phase: str
    failure: str
    collision: str
    results: list[LegResult]
    flights: list[ServiceReport]
    failsafes: list[str]
    events: list[dict[str, Any]] = field(default_factory=list)
    setpoints_sent: int = 0
    control_s: float = 0.0
    longest_gap_s: float = 0.0
    aborted: str = ""
    wheel_refreshes: int = 0

    @property
    def setpoint_rate_hz(self) -> float:
        """Setpoints per second of vehicle time while the cycle was in control (inf: never)."""
        return self.setpoints_sent / self.control_s if self.control_s > 0.0 else math.inf
