"""The companion service: MAVLink in, guidance, setpoints out, telemetry, failsafes (asyncio).

``run_service`` opens the link (``mavlink.open_link``), learns the autopilot's flavour, asks for
the streams it needs, and runs its tasks in one ``asyncio.TaskGroup`` so that no task dies
silently — a crash of any of them ends the service with that error:

- **control**: every decoded message goes through ``MissionLogic`` (pure, ``mission.logic``); one
  guidance step per fresh LOCAL_POSITION_NED, its setpoint sent at once. When no position
  arrives for a setpoint period it ticks the logic, which brakes on stale telemetry and keeps a
  hold streaming. It pings the systemd watchdog, so a stalled control loop gets the service
  killed.
- **actions**: commands that wait for an ACK (``auto_start``: mode, arm, take-off; at the end:
  hold or land), off the control path.
- **telemetry**: the status queryable and the systemd STATUS line; the ``state`` publication
  itself is clocked by the positions in **control** (``telemetry_rate_hz`` of vehicle time).

``run_cycle`` flies a planned mission's work cycle over one link: its flights through the same
service (one after the other), the landings, walks and lift-offs through ``mission.cycle``'s
``WorkCycle``, a collision reported by the autopilot ending it.

The stop event (SIGTERM/SIGINT) ends every task; then the service brakes, hands over to the hold
mode if it was flying, and returns. On the robot the hand-over waits (bounded) for the
autopilot's acknowledgement, with the link's retries; a simulated flight whose simulator is torn
down with the service (``stop_handover="request"``) sends the request once and does not wait.

Segments are counted from 0 inside (guidance, the mission logic) and shown and published from
1 (segment k joins waypoints k and k + 1): the progress line, the ``guidance`` payload's and the
status queryable's ``segment``, the events' texts.

Receiving is a reader on the event loop and sending is one non-blocking ``sendto``, so
nothing on the control path waits on a socket; telemetry goes through the publisher's bounded
queue and never waits on zenoh. While the tasks run, the garbage collector walks only what the
flight allocates (``service.collector``): a full collection is a pause of a millisecond or so,
not tens of milliseconds spent on the start-up objects.
"""

from __future__ import annotations

import asyncio
import contextlib
import hashlib
import logging
import math
import time
from collections.abc import Callable, Coroutine, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Literal, Protocol

from fplir_companion.errors import LinkError, MissionError, NoHeartbeat
from fplir_companion.files.config import CompanionConfig
from fplir_companion.files.missionfile import Mission, load_mission
from fplir_companion.guidance.conductors import Conductor, Obstacle
from fplir_companion.guidance.metrics import run_metrics, summary_of
from fplir_companion.guidance.params import GuidanceParams, for_vehicle
from fplir_companion.guidance.path import WaypointPath
from fplir_companion.mavlink import codec
from fplir_companion.mavlink import constants as c
from fplir_companion.mavlink.connection import MavlinkLink, open_link
from fplir_companion.mavlink.flavour import Flavour
from fplir_companion.mavlink.messages import (
    Attitude,
    ExtendedSysState,
    Heartbeat,
    LocalPosition,
    Message,
    StatusText,
)
from fplir_companion.mission.cycle import (
    Command,
    CycleParams,
    CyclePhase,
    CycleSetpoint,
    LegResult,
    WorkCycle,
)
from fplir_companion.mission.logic import Event, MissionLogic, Phase, Sample, Setpoint
from fplir_companion.mission.plan import (
    PlanLimits,
    PlannedFlight,
    PlannedStep,
    PlannedWalk,
    plan_mission,
)
from fplir_companion.service.collector import steady_collector
from fplir_companion.service.notify import SystemdNotifier
from fplir_companion.telemetry.publisher import NullTelemetry, OutageLog

log = logging.getLogger("fplir_companion.service.runner")

#: Lowest take-off height when the path starts on the ground (m): clear of ground effect.
MIN_TAKEOFF_HEIGHT_M = 0.5
#: Period of the systemd watchdog pings (s): well inside any sane WatchdogSec.
WATCHDOG_PERIOD_S = 0.25
#: Period of the telemetry task: heartbeat watch, status while no position comes (s).
TELEMETRY_TASK_PERIOD_S = 0.5
#: While waiting for the autopilot's first HEARTBEAT, or while it is lost, a log line this often (s).
HEARTBEAT_LOG_PERIOD_S = 10.0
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


class Notifier(Protocol):
    """What the service needs of the systemd notifier (``telemetry.notify`` implements it)."""

    def ready(self) -> None:
        """READY=1."""

    def status(self, text: str) -> None:
        """STATUS=..."""

    def watchdog(self) -> None:
        """WATCHDOG=1."""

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


def service_params(
    cfg: CompanionConfig, method: str | None, speed_m_s: float | None
) -> GuidanceParams:
    """Guidance parameters the service flies with: the config's, ``improved`` with the vehicle
    profile of ``guidance.profile`` (``guidance.params.for_vehicle``) except where the config
    sets a value itself."""
    params = cfg.guidance.params_for(method, speed_m_s)
    return for_vehicle(
        params,
        keep=frozenset(cfg.guidance.overrides),
        autopilot=cfg.guidance.profile,  # type: ignore[arg-type]  # checked by the schema
    )


def plan_mission_file(
    cfg: CompanionConfig, mission_file: str | Path
) -> tuple[Mission, tuple[PlannedStep, ...]]:
    """A mission file, loaded with walks stopping ``safety.min_clearance_m`` short of towers,
    and its plan to ``plan_limits(cfg)``: what ``plan``, ``demo --mission`` and ``run --mission``
    fly."""
    mission = load_mission(mission_file, tower_stop_m=cfg.safety.min_clearance_m)
    return mission, plan_mission(mission, plan_limits(cfg))


def _request_mode(link: MavlinkLink, fl: Flavour, mode: str) -> None:
    """Send MAV_CMD_DO_SET_MODE for ``mode`` once, without waiting for its acknowledgement (a
    stop's hand-over to a simulator that is torn down with the service)."""
    link.send_message(
        codec.command_long_message(
            link.target_sysid, link.target_compid, c.MAV_CMD_DO_SET_MODE, fl.set_mode_params(mode)
        )
    )


def plan_limits(cfg: CompanionConfig) -> PlanLimits:
    """What a mission's flights are planned to: the config's safety limits and the guidance
    the service flies them with (``service_params``)."""
    s = cfg.safety
    return PlanLimits(
        min_clearance_m=s.min_clearance_m,
        guidance=service_params(cfg, None, None),
        default_speed_m_s=cfg.guidance.speed_m_s,
        max_speed_m_s=s.max_speed_m_s,
        max_accel_m_s2=s.max_accel_m_s2,
    )


def _open_link(
    cfg: CompanionConfig, url: str
) -> contextlib.AbstractAsyncContextManager[MavlinkLink]:
    """The MAVLink link of ``cfg.mavlink`` on ``url`` (an async context manager)."""
    m = cfg.mavlink
    return open_link(
        url,
        sysid=m.sysid,
        compid=m.compid,
        target_sysid=m.target_sysid,
        target_compid=m.target_compid,
        flavour=m.flavour,
        command_timeout_s=m.command_timeout_s,
        command_retries=m.command_retries,
        heartbeat_rate_hz=m.heartbeat_rate_hz,
    )


async def run_service(
    cfg: CompanionConfig,
    path: WaypointPath,
    params: GuidanceParams,
    *,
    stop: asyncio.Event,
    telemetry: TelemetrySink | None = None,
    notifier: Notifier | None = None,
    options: ServiceOptions | None = None,
    connection: str | None = None,
    conductors: Sequence[Obstacle] = (),
) -> ServiceReport:
    """Run the service until ``stop`` is set (or, with ``exit_when_done``, the path is done).

    Raises
    ------
    LinkError
        The connection cannot be opened, or (``heartbeat_timeout_s``) no autopilot HEARTBEAT
        arrives.
    MissionError
        A command of ``auto_start`` was refused, or ``mission_timeout_s`` ran out.
    """
    opts = options or ServiceOptions()
    tel: TelemetrySink = telemetry if telemetry is not None else NullTelemetry()
    ntf: Notifier = notifier if notifier is not None else SystemdNotifier(env={})
    url = connection or cfg.mavlink.connection
    async with _open_link(cfg, url) as link:
        svc = _Service(cfg, path, params, link, stop, tel, ntf, opts, tuple(conductors))
        return await svc.run()


class _Service:
    def __init__(
        self,
        cfg: CompanionConfig,
        path: WaypointPath,
        params: GuidanceParams,
        link: MavlinkLink,
        stop: asyncio.Event,
        tel: TelemetrySink,
        ntf: Notifier,
        opts: ServiceOptions,
        conductors: tuple[Obstacle, ...],
    ) -> None:
        self.cfg = cfg
        self.path = path
        self.params = params
        self.link = link
        self.stop = stop
        self.tel = tel
        self.ntf = ntf
        self.opts = opts
        self.conductors = conductors
        self.done = asyncio.Event()
        self.logic: MissionLogic | None = None
        self.sent = 0
        self.prestream = False
        # Set once auto_start has commanded the vehicle: from then on a stop hands it over to
        # the hold mode even before the service flies (a SIGTERM during its own take-off).
        self.owns_flight = False
        self.last_attitude: Attitude | None = None
        self.last_position: LocalPosition | None = None
        self._state_due_s: float | None = None
        self._event_log: list[Event] = []
        self._t0 = time.monotonic()
        self.hb_outage = OutageLog(
            log, f"autopilot HEARTBEAT on {link.url}", "missing", HEARTBEAT_LOG_PERIOD_S
        )
        # Which configuration is flying, for the status queryable: config, path (with its
        # holds, take-off height and on_done) and parameters.
        flown = (path.waypoints_ned_m, path.hold_s, path.takeoff_altitude_m, path.on_done)
        self.config_digest = hashlib.sha256(repr((cfg, *flown, params)).encode()).hexdigest()[:16]

    async def run(self) -> ServiceReport:
        hb = await self._wait_autopilot()
        if hb is None:  # stopped before the autopilot answered: nothing was flown
            return ServiceReport(False, [], {}, 0)
        fl = self.link.flavour
        assert fl is not None  # wait_heartbeat learnt it or raised
        self.logic = MissionLogic(
            self.path,
            self.params,
            self.cfg.safety,
            fl.in_control,
            takeoff_altitude_m=self._takeoff_height_m(None),
            conductors=self.conductors,
            record=self.opts.record,
        )
        self.logic.on_heartbeat(self._now(), hb)
        log.info(
            "autopilot %s (%s), mode %s", fl.name, hb.mode, "armed" if hb.armed else "disarmed"
        )
        await self._request_streams()
        self.ntf.ready()
        self._flush_events()
        try:
            with steady_collector():
                async with asyncio.TaskGroup() as tg:
                    tg.create_task(self._control(), name="control")
                    tg.create_task(self._actions(), name="actions")
                    tg.create_task(self._telemetry(), name="telemetry")
        except BaseExceptionGroup as eg:
            # One task failed and the group cancelled the others: raise that failure itself.
            first = next(
                (e for e in eg.exceptions if not isinstance(e, asyncio.CancelledError)),
                eg.exceptions[0],
            )
            raise first from eg
        finally:
            await self._shutdown()
        return self._report()

    # --- tasks ---------------------------------------------------------------------------------

    async def _control(self) -> None:
        logic = self._logic()
        q = self.link.subscribe(maxsize=4096)
        period_s = 1.0 / self.cfg.rates.setpoint_rate_hz
        last_sent = time.monotonic()
        last_watchdog = 0.0
        next_progress = 0.0
        try:
            while not self.stop.is_set():
                try:
                    # Not asyncio.wait_for: on Python 3.11 it swallows a cancellation that
                    # arrives as a message does, and this loop (never idle) then outlives the
                    # TaskGroup's cancel: a crashed sibling task or a cancelled service hangs.
                    async with asyncio.timeout(period_s):
                        batch = [await q.get()]
                except TimeoutError:
                    batch = []
                while not q.empty():
                    batch.append(q.get_nowait())
                now = self._now()
                sp: Setpoint | None = None
                # In arrival order, except that only the newest position steps guidance: when the
                # loop fell behind (a loaded computer), acting on stale positions only adds lag.
                newest: LocalPosition | None = None
                for msg in batch:
                    if isinstance(msg, LocalPosition):
                        newest = msg
                    elif isinstance(msg, Heartbeat):
                        logic.on_heartbeat(now, msg)
                    elif isinstance(msg, ExtendedSysState):
                        logic.on_extended_sys_state(msg)
                    elif isinstance(msg, Attitude):
                        self.last_attitude = msg
                    elif isinstance(msg, StatusText):
                        log.info("autopilot: %s", msg.text)
                if newest is not None:
                    self.last_position = newest
                    sp = logic.on_position(now, newest)
                    # Guidance diagnostics ride with the state, at telemetry_rate_hz of vehicle
                    # time: every step would double the telemetry's cost for a ground station
                    # that redraws at a few hertz.
                    if self._publish_state(newest) and sp is not None and not sp.brake:
                        self._publish_guidance(newest)
                    t_sim = newest.time_boot_ms / 1000.0
                    if self.opts.progress is not None and t_sim >= next_progress:
                        next_progress = t_sim + 2.0
                        self.opts.progress(self._progress_line(newest))
                if sp is None and time.monotonic() - last_sent >= period_s:
                    sp = logic.on_tick(now)
                    if sp is None and self.prestream:
                        sp = logic.hold_setpoint()
                if sp is not None:
                    self._send(sp)
                    last_sent = time.monotonic()
                if time.monotonic() - last_watchdog >= WATCHDOG_PERIOD_S:
                    # From the control loop itself: a stalled loop stops the pings.
                    self.ntf.watchdog()
                    last_watchdog = time.monotonic()
                self._flush_events()
                if not self.done.is_set() and (
                    logic.phase == Phase.DONE
                    or (self.opts.end_on_hold and logic.phase == Phase.HOLD)
                ):
                    self.done.set()
        finally:
            self.link.unsubscribe(q)

    async def _actions(self) -> None:
        logic = self._logic()
        if self.cfg.mission.auto_start and not await self._unless_stopped(self._auto_start()):
            return
        deadline = (
            None
            if self.opts.mission_timeout_s is None
            else time.monotonic() + self.opts.mission_timeout_s
        )
        stop_wait = asyncio.ensure_future(self.stop.wait())
        done_wait = asyncio.ensure_future(self.done.wait())
        try:
            timeout = None if deadline is None else max(deadline - time.monotonic(), 0.0)
            await asyncio.wait(
                {stop_wait, done_wait}, timeout=timeout, return_when=asyncio.FIRST_COMPLETED
            )
        finally:
            stop_wait.cancel()
            done_wait.cancel()
        if self.stop.is_set():
            return
        if not self.done.is_set():
            raise MissionError(
                f"mission not completed within {self.opts.mission_timeout_s:g} s "
                f"(phase {logic.phase}, failsafes {logic.failsafes or 'none'})"
            )
        if logic.phase == Phase.HOLD:  # end_on_hold
            self._event("mission", f"held by {', '.join(logic.failsafes)}: the run ends")
            self.stop.set()
            return
        # Precedence: the caller's option, then the path's own on_done (a mission's last
        # NAV_LAND, a path file's key), then the configuration.
        land = self.opts.land_when_done
        if land is None:
            on_done = self.path.on_done or self.cfg.mission.on_done
            land = on_done == "land"
        fl = self.link.flavour
        assert fl is not None
        mode = fl.land_mode if land else fl.hold_mode
        self._event("mission", f"path complete: switching to {mode}")
        with contextlib.suppress(MissionError, ValueError):
            await self.link.set_mode(mode)
        if self.opts.exit_when_done:
            self.stop.set()

    async def _auto_start(self) -> None:
        logic = self._logic()
        fl = self.link.flavour
        assert fl is not None
        lp = await self._first_position()
        if logic.armed and -lp.pos_ned_m[2] > MIN_TAKEOFF_HEIGHT_M * 0.5:
            self._event("auto_start", "already armed and airborne")
        else:
            height = self._takeoff_height_m(lp)
            logic.takeoff_altitude_m = height
            self._event("auto_start", f"arming in {fl.control_mode}, {self._takeoff_text(height)}")
            if fl.setpoint_lead_s > 0.0:
                await self._prestream(fl.setpoint_lead_s)
            await self.link.set_mode(fl.control_mode)
            self.owns_flight = True
            await self.link.arm()
            await self.link.takeoff(height)
            self.prestream = False
            return
        if fl.setpoint_lead_s > 0.0:
            await self._prestream(fl.setpoint_lead_s)
        await self.link.set_mode(fl.control_mode)
        self.prestream = False

    async def _prestream(self, lead_s: float) -> None:
        """PX4: a setpoint stream must run before OFFBOARD is accepted (COM_OF_LOSS_T)."""
        self.prestream = True
        self._event("prestream", f"streaming setpoints {lead_s:g} s before requesting offboard")
        await asyncio.sleep(lead_s * 1.2)

    async def _telemetry(self) -> None:
        # The state and status go out with the positions (``_publish_state``); this task only
        # watches the heartbeat, keeps the status fresh while no position comes, and updates
        # systemd's STATUS: twice a second is plenty, and every wake-up costs on the robot.
        period_s = TELEMETRY_TASK_PERIOD_S
        logic = self._logic()
        hb_lost = False
        while not self.stop.is_set():
            # The autopilot's heartbeat is watched here (off the control path): its loss is an
            # event for the ground; positions stopping with it already brake the vehicle.
            hb_age = self.link.latest_age_s(Heartbeat)
            if (hb_age > self.cfg.mavlink.heartbeat_timeout_s) != hb_lost:
                hb_lost = not hb_lost
                if hb_lost:
                    self._event("heartbeat_lost", f"no autopilot HEARTBEAT for {hb_age:.1f} s")
                else:
                    self._event("heartbeat_back", "autopilot HEARTBEAT received again")
                    self.hb_outage.up()
            if hb_lost:
                # The event says it once; the log keeps saying it every HEARTBEAT_LOG_PERIOD_S
                # while the link stays lost, whatever the flight does meanwhile.
                self.hb_outage.down(self._link_lost_detail())
            self.tel.set_status(self._status())
            self.ntf.status(f"{logic.phase} mode={logic.mode or '-'}")
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self.stop.wait(), timeout=period_s)

    # --- helpers -------------------------------------------------------------------------------

    async def _wait_autopilot(self) -> Heartbeat | None:
        """The autopilot's first HEARTBEAT, however long it takes (or None when stopped).

        Logs every ``HEARTBEAT_LOG_PERIOD_S`` and feeds the systemd watchdog meanwhile, so a
        flight controller that boots after the onboard computer finds the service waiting,
        not restarted into systemd's start limit. READY=1 comes only after this.
        """
        t0 = time.monotonic()
        next_log = t0 + HEARTBEAT_LOG_PERIOD_S
        limit = self.opts.heartbeat_timeout_s
        self.ntf.status(f"waiting for the autopilot heartbeat on {self.link.url}")
        log.info("waiting for the autopilot heartbeat on %s", self.link.url)
        while not self.stop.is_set():
            self.ntf.watchdog()
            try:
                return await self.link.wait_heartbeat(timeout_s=WATCHDOG_PERIOD_S)
            except NoHeartbeat:
                waited_s = time.monotonic() - t0
                if limit is not None and waited_s >= limit:
                    raise NoHeartbeat(
                        f"no HEARTBEAT from the autopilot on {self.link.url} within {limit:g} s"
                    ) from None
                if time.monotonic() >= next_log:
                    next_log += HEARTBEAT_LOG_PERIOD_S
                    log.info(
                        "waiting for the autopilot heartbeat on %s, %.0f s",
                        self.link.url,
                        waited_s,
                    )
        return None

    async def _request_streams(self) -> None:
        rate = self.cfg.mavlink.stream_rate_hz
        for msg_id, hz in (
            (c.MSG_ID_LOCAL_POSITION_NED, rate),
            (c.MSG_ID_ATTITUDE, rate),
            # As often as the position: a lift-off is steered from the moment the autopilot
            # says its take-off has left the ground (landed_state TAKEOFF).
            (c.MSG_ID_EXTENDED_SYS_STATE, rate),
        ):
            try:
                await self.link.request_message_interval(msg_id, hz)
            except MissionError as exc:
                # Some autopilots refuse intervals they already stream; the staleness rule
                # covers a stream that really is missing.
                log.warning("%s", exc)

    async def _first_position(self) -> LocalPosition:
        lp = self.link.latest(LocalPosition)
        if lp is not None:
            return lp
        try:
            return await self.link.wait_for(LocalPosition, timeout_s=5.0)
        except TimeoutError:
            raise LinkError("no LOCAL_POSITION_NED from the autopilot within 5 s") from None

    def _takeoff_text(self, height_m: float) -> str:
        """The take-off as commanded, for the log: the height sent in MAV_CMD_NAV_TAKEOFF, and
        why it is not ``mission.takeoff_altitude_m`` when it is not (the path's first waypoint
        sets it when the vehicle stands below it)."""
        text = f"take-off to {height_m:.2f} m above the take-off point"
        cfg_m = self.cfg.mission.takeoff_altitude_m
        if self.path.takeoff_altitude_m is not None:
            text += " (the path's takeoff_altitude_m, which wins over mission.takeoff_altitude_m)"
        elif abs(height_m - cfg_m) >= 0.005:
            text += (
                f" (the path's first waypoint height, at least {MIN_TAKEOFF_HEIGHT_M:.2f} m, not "
                f"mission.takeoff_altitude_m {cfg_m:.2f} m: the vehicle stands below the path's "
                "start)"
            )
        return text

    def _link_lost_detail(self) -> str:
        logic = self._logic()
        pos_age_s = self.link.latest_age_s(LocalPosition)
        return f"phase {logic.phase}, last position {pos_age_s:.1f} s ago"

    async def _unless_stopped(self, work: Coroutine[Any, Any, None]) -> bool:
        """Run ``work`` unless the stop event comes first (then cancel it); whether it ended.

        A stop during ``auto_start`` must not wait for the acknowledgements of a take-off that
        is being abandoned (a SITL that a Ctrl-C stopped too would never send them).
        """
        task = asyncio.ensure_future(work)
        stop_wait = asyncio.ensure_future(self.stop.wait())
        try:
            await asyncio.wait({task, stop_wait}, return_when=asyncio.FIRST_COMPLETED)
        finally:
            stop_wait.cancel()
            if not task.done():
                task.cancel()
                with contextlib.suppress(asyncio.CancelledError):
                    await task
        if task.cancelled():
            return False
        task.result()  # a refused command raises here, as itself
        return True

    def _takeoff_height_m(self, lp: LocalPosition | None) -> float:
        """Take-off height for ``auto_start`` (m above the take-off point), also the height
        the airborne test expects without EXTENDED_SYS_STATE.

        The path's own ``takeoff_altitude_m`` (a mission's NAV_TAKEOFF, a path file's key)
        when it has one. Otherwise, below the path's first waypoint: its height, at least
        ``MIN_TAKEOFF_HEIGHT_M`` (a path that starts on the ground starts flying just above
        it); elsewhere: ``mission.takeoff_altitude_m``.
        """
        if self.path.takeoff_altitude_m is not None:
            return self.path.takeoff_altitude_m
        p1 = self.path.waypoints_ned_m[0]
        if lp is None:
            return max(MIN_TAKEOFF_HEIGHT_M, -p1[2])
        horiz = math.hypot(lp.pos_ned_m[0] - p1[0], lp.pos_ned_m[1] - p1[1])
        if horiz < 1.0:
            return max(MIN_TAKEOFF_HEIGHT_M, lp.pos_ned_m[2] - p1[2])
        return self.cfg.mission.takeoff_altitude_m

    def _send(self, sp: Setpoint) -> None:
        try:
            self.link.send_setpoint(sp.vel_ned_m_s, sp.yaw_rad, sp.accel_ned_m_s2)
        except ValueError as exc:  # non-finite: never reaches the autopilot
            log.error("setpoint refused: %s", exc)
            return
        self.sent += 1

    def _publish_state(self, lp: LocalPosition) -> bool:
        """Publish ``lp`` as ``state`` (and refresh the status) when due: ``telemetry_rate_hz``
        of *vehicle* time. Returns whether it did.

        Clocked by the positions themselves (not a wall-clock timer), so that the rate holds
        per simulated second in a sped-up SITL as it does per second on the robot; due times
        advance by whole periods, so the average never falls below the rate.
        """
        period_s = 1.0 / self.cfg.rates.telemetry_rate_hz
        t_s = lp.time_boot_ms / 1000.0
        due = self._state_due_s
        if due is None or abs(t_s - due) > 2.0 * period_s:  # first, a gap, or a reboot
            due = t_s
        if t_s + 0.001 < due:  # 1 ms: time_boot_ms is truncated to whole milliseconds
            return False
        self._state_due_s = due + period_s
        att = self.last_attitude
        logic = self._logic()
        self.tel.publish_state(
            {
                "t_s": t_s,
                "pos_ned_m": list(lp.pos_ned_m),
                "vel_ned_m_s": list(lp.vel_ned_m_s),
                "attitude_rad": None if att is None else [att.roll_rad, att.pitch_rad, att.yaw_rad],
                "mode": logic.mode,
                "armed": logic.armed,
                "phase": str(logic.phase),
            }
        )
        # The status queryable follows the same clock: refreshed only on the telemetry task's
        # wall-clock period, it lagged a sped-up SITL by seconds of vehicle time.
        self.tel.set_status(self._status())
        return True

    def _publish_guidance(self, lp: LocalPosition) -> None:
        out = self._logic().last_output
        if out is None:
            return
        self.tel.publish_guidance(
            {
                "t_s": lp.time_boot_ms / 1000.0,
                "segment": out.segment + 1,
                "proj_ned_m": list(out.proj_ned_m),
                "los_ned_m": list(out.los_ned_m),
                "d_e_m": out.d_e_m,
                "h_e_m": out.h_e_m,
                "psi_e_rad": out.psi_e_rad,
                "gamma_e_rad": out.gamma_e_rad,
                "acceptance_radius_m": out.acceptance_radius_m,
                "dist_to_wp_m": out.dist_to_wp_m,
                "vel_sp_ned_m_s": list(out.vel_ned_m_s),
                "accel_sp_ned_m_s2": list(out.accel_ned_m_s2),
                "yaw_sp_rad": out.yaw_rad,
            }
        )

    def _progress_line(self, lp: LocalPosition) -> str:
        logic = self._logic()
        out = logic.last_output
        err = logic.samples[-1].error_m if logic.samples else math.nan
        seg = "-" if out is None else f"{out.segment + 1}/{len(self.path.segments)}"
        return (
            f"t={lp.time_boot_ms / 1000.0:6.1f} s  {logic.phase!s:<13} mode={logic.mode:<8} "
            f"segment={seg:<5} error={err:.3f} m"
        )

    def _status(self) -> dict[str, Any]:
        logic = self._logic()
        out = logic.last_output
        return {
            "t_s": self._now(),
            "phase": str(logic.phase),
            "mode": logic.mode,
            "armed": logic.armed,
            "segment": None if out is None else out.segment + 1,
            "d_e_m": None if out is None else out.d_e_m,
            "h_e_m": None if out is None else out.h_e_m,
            "link_age_s": self.link.latest_age_s(LocalPosition),
            "heartbeat_age_s": self.link.latest_age_s(Heartbeat),
            "method": self.params.method,
            "path": self.path.name,
            "failsafes": list(logic.failsafes),
            "setpoints_sent": self.sent,
            "config_digest": self.config_digest,
        }

    def _flush_events(self) -> None:
        logic = self._logic()
        lp = self.last_position
        for ev in logic.take_events():
            if self.opts.record:
                self._event_log.append(ev)
            log.info("%s: %s", ev.event, ev.detail)
            # t_s in vehicle time like state and guidance, so ground tools can line them up;
            # the service's own clock rides along.
            t_s = ev.t_s if lp is None else lp.time_boot_ms / 1000.0
            self.tel.publish_event(
                {"t_s": t_s, "service_t_s": ev.t_s, "event": ev.event, "detail": ev.detail}
            )

    def _event(self, name: str, detail: str) -> None:
        self._logic().events.append(Event(self._now(), name, detail))
        self._flush_events()

    async def _shutdown(self) -> None:
        """Brake and hand over to the hold mode if the service was flying."""
        logic = self.logic
        if logic is None:
            return
        self.ntf.stopping()
        # Only while the vehicle is still ours: armed in GUIDED/OFFBOARD and either flying the
        # path or in the take-off this service commanded. Never after a pilot took it back.
        if logic.phase == Phase.DONE or not logic.in_control_mode:
            return
        if not (logic.streaming or self.owns_flight):
            return
        for _ in range(3):
            with contextlib.suppress(LinkError, ValueError):
                self._send(logic.hold_setpoint())
        fl = self.link.flavour
        if fl is None:
            return
        if self.opts.stop_handover == "request":
            self._event("shutdown", f"braked; {fl.hold_mode} requested (the simulator stops too)")
            with contextlib.suppress(LinkError, ValueError):
                _request_mode(self.link, fl, fl.hold_mode)
            return
        self._event("shutdown", f"braked; handing over to {fl.hold_mode}")
        try:
            await asyncio.wait_for(self.link.set_mode(fl.hold_mode), timeout=HANDOVER_TIMEOUT_S)
        except (MissionError, LinkError, ValueError, TimeoutError) as exc:
            # The brake is out and the request was sent; an unacknowledged hand-over (the link
            # is down, a SIGTERM during a failsafe) must not turn a stop into a crash.
            reason = str(exc) or f"no COMMAND_ACK within {HANDOVER_TIMEOUT_S:g} s"
            log.error("hand-over to %s not confirmed: %s", fl.hold_mode, reason)

    def _report(self) -> ServiceReport:
        logic = self._logic()
        s = logic.samples
        metrics = run_metrics(
            self.path,
            [x.t_s for x in s],
            [x.error_m for x in s],
            logic.switch_times_s,
            logic.radii_m,
            logic.completed,
            holds_s=logic.hold_intervals_s,
        )
        summary = summary_of(self.path, self.params, self.opts.model, metrics)
        events = [{"t_s": e.t_s, "event": e.event, "detail": e.detail} for e in self._event_log]
        return ServiceReport(
            logic.completed,
            list(logic.failsafes),
            summary,
            self.sent,
            events,
            list(s),
            list(logic.hold_intervals_s),
        )

    def _logic(self) -> MissionLogic:
        assert self.logic is not None
        return self.logic

    def _now(self) -> float:
        return time.monotonic() - self._t0


# --- the work cycle (``run_cycle``) -----------------------------------------------------------

#: Vehicle-time bound of a landing (s): the turn to the landing heading and a 2 m descent at
#: 0.1–0.2 m/s take about 20 s.
LAND_BUDGET_S = 120.0
#: Vehicle-time bound of ON_LINE before the walk or lift-off (s): the disarm and its heartbeat.
ON_LINE_BUDGET_S = 30.0
#: Vehicle-time bound of a lift-off (s): arm and a 2 m NAV_TAKEOFF climb.
LIFT_OFF_BUDGET_S = 60.0
#: A walk's vehicle-time bound: three times its length at its speed, plus this (s).
WALK_MARGIN_S = 30.0
#: A CRITICAL STATUSTEXT starting with this is a collision (the SITL's line model sends them).
COLLISION_PREFIX = "collision"
#: How often the cycle's own progress line is given, in vehicle time (s).
_CYCLE_PROGRESS_S = 2.0
_LINE_PHASES = frozenset(
    {CyclePhase.LAND, CyclePhase.ON_LINE, CyclePhase.WALK, CyclePhase.LIFT_OFF}
)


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

    @property
    def setpoint_rate_hz(self) -> float:
        """Setpoints per second of vehicle time while the cycle was in control (inf: never)."""
        return self.setpoints_sent / self.control_s if self.control_s > 0.0 else math.inf


class _CycleTelemetry:
    """A telemetry sink that stamps every state and status with the cycle's phase and step.

    The flights publish through it unchanged otherwise, so a ground station sees which step of
    the work cycle a guidance phase (JOIN, FOLLOW) belongs to.
    """

    def __init__(self, sink: TelemetrySink, cycle: WorkCycle) -> None:
        self.sink = sink
        self.cycle = cycle

    def _stamp(self, payload: dict[str, Any]) -> dict[str, Any]:
        step = self.cycle.step
        return {
            **payload,
            "cycle_phase": str(self.cycle.phase),
            "cycle_step": None if step is None else step.key,
        }

    def publish_state(self, payload: dict[str, Any]) -> None:
        self.sink.publish_state(self._stamp(payload))

    def publish_guidance(self, payload: dict[str, Any]) -> None:
        self.sink.publish_guidance(payload)

    def publish_event(self, payload: dict[str, Any]) -> None:
        self.sink.publish_event(payload)

    def set_status(self, status: dict[str, Any]) -> None:
        self.sink.set_status(self._stamp(status))


async def run_cycle(
    cfg: CompanionConfig,
    plan: Sequence[PlannedStep],
    obstacles: Sequence[Obstacle],
    *,
    stop: asyncio.Event,
    telemetry: TelemetrySink | None = None,
    notifier: Notifier | None = None,
    options: ServiceOptions | None = None,
    connection: str | None = None,
    cycle_params: CycleParams | None = None,
) -> CycleReport:
    """Fly a planned mission's whole work cycle over one link (``mission.cycle.WorkCycle``).

    Each flight is flown by the path service (``_Service``, ``auto_start``, ending in the hold
    mode, ``options.mission_timeout_s`` its wall-time bound), then GUIDED is requested again;
    the landings, walks and lift-offs are ``WorkCycle``'s, fed LOCAL_POSITION_NED, ATTITUDE's
    yaw, EXTENDED_SYS_STATE and the HEARTBEAT's arming, its setpoints sent with every position
    (repeated at ``rates.setpoint_rate_hz`` when none comes) and its commands sent with their
    acknowledgement (walking: MAV_CMD_DO_SET_ACTUATOR, param1 the wheel command). A CRITICAL
    STATUSTEXT starting with ``collision`` fails the cycle at once: nothing after it flies,
    the vehicle is braked and the hold mode requested. ``stop`` ends it the same way (walking
    braked on the line). At DONE the vehicle is handed to the hold mode, as a finished path.

    Raises
    ------
    LinkError
        The connection cannot be opened, or no autopilot HEARTBEAT arrives
        (``options.heartbeat_timeout_s``).
    """
    opts = options or ServiceOptions()
    tel: TelemetrySink = telemetry if telemetry is not None else NullTelemetry()
    ntf: Notifier = notifier if notifier is not None else SystemdNotifier(env={})
    url = connection or cfg.mavlink.connection
    auto_cfg = replace(cfg, mission=replace(cfg.mission, auto_start=True))
    async with _open_link(cfg, url) as link:
        params = cycle_params or CycleParams(
            min_clearance_m=cfg.safety.min_clearance_m,
            max_speed_m_s=cfg.safety.max_speed_m_s,
            max_accel_m_s2=cfg.safety.max_accel_m_s2,
        )
        runner = _CycleRunner(
            auto_cfg, tuple(plan), tuple(obstacles), params, link, stop, tel, ntf, opts
        )
        return await runner.run()


class _CycleRunner:
    """The work cycle over one link: flights through ``_Service``, the rest through
    ``WorkCycle``'s outputs (the adapter between the pure cycle and MAVLink)."""

    def __init__(
        self,
        cfg: CompanionConfig,
        plan: tuple[PlannedStep, ...],
        obstacles: tuple[Obstacle, ...],
        params: CycleParams,
        link: MavlinkLink,
        stop: asyncio.Event,
        tel: TelemetrySink,
        ntf: Notifier,
        opts: ServiceOptions,
    ) -> None:
        self.cfg = cfg
        self.obstacles = obstacles
        self.link = link
        self.stop = stop
        self.ntf = ntf
        self.opts = opts
        conductors = {o.name: o for o in obstacles if isinstance(o, Conductor)}
        self.cycle = WorkCycle(plan, conductors, params)
        self.tel = _CycleTelemetry(tel, self.cycle)
        self.halt = asyncio.Event()
        self.ended = asyncio.Event()
        self.collision = ""
        self.flights: list[ServiceReport] = []
        self.failsafes: list[str] = []
        self.events: list[dict[str, Any]] = []
        self.sent = 0
        self.control_s = 0.0
        self.longest_gap_s = 0.0
        self._last_sp_t: float | None = None
        self._state_due_s: float | None = None
        self._next_progress_s = 0.0
        self._t0 = time.monotonic()

    async def run(self) -> CycleReport:
        self._flush()
        q = self.link.subscribe(maxsize=1024)
        try:
            with steady_collector():
                async with asyncio.TaskGroup() as tg:
                    tg.create_task(self._watch(q), name="cycle-watch")
                    tg.create_task(self._steps(), name="cycle-steps")
        except BaseExceptionGroup as eg:
            first = next(
                (e for e in eg.exceptions if not isinstance(e, asyncio.CancelledError)),
                eg.exceptions[0],
            )
            raise first from eg
        finally:
            self.link.unsubscribe(q)
        await self._finish()
        cyc = self.cycle
        return CycleReport(
            cyc.phase == CyclePhase.DONE,
            str(cyc.phase),
            cyc.failure,
            self.collision,
            list(cyc.results),
            self.flights,
            self.failsafes,
            self.events,
            self.sent,
            self.control_s,
            self.longest_gap_s,
        )

    # --- tasks ---------------------------------------------------------------------------------

    async def _watch(self, q: asyncio.Queue[Message]) -> None:
        """Collisions (STATUSTEXT) and the stop, whatever step is flying: both halt the cycle."""
        while not self.ended.is_set():
            try:
                async with asyncio.timeout(0.05):
                    msg = await q.get()
            except TimeoutError:
                msg = None
            if isinstance(msg, StatusText):
                self._note(msg)
            if self.stop.is_set():
                self.halt.set()

    async def _steps(self) -> None:
        cyc = self.cycle
        try:
            while not self.halt.is_set() and cyc.phase not in (CyclePhase.DONE, CyclePhase.FAILED):
                flight = cyc.current_flight
                if flight is not None:
                    await self._fly(flight)
                else:
                    await self._line()
                self._flush()
        finally:
            self.ended.set()

    # --- flights -------------------------------------------------------------------------------

    async def _fly(self, flight: PlannedFlight) -> None:
        """One planned flight by the path service; then GUIDED again for what follows."""
        fstop = asyncio.Event()
        opts = replace(self.opts, exit_when_done=True, land_when_done=False)
        path = flight.path
        params = service_params(self.cfg, None, path.speed_m_s)
        svc = _Service(
            self.cfg, path, params, self.link, fstop, self.tel, self.ntf, opts, self.obstacles
        )

        async def relay() -> None:
            # The flight's own stop: the cycle's halt (a collision, the operator) or a failsafe.
            while not fstop.is_set():
                if self.halt.is_set() or (svc.logic is not None and svc.logic.failsafes):
                    fstop.set()
                    return
                with contextlib.suppress(TimeoutError):
                    async with asyncio.timeout(0.05):
                        await self.halt.wait()

        report: ServiceReport | None = None
        error = ""
        try:
            async with asyncio.TaskGroup() as tg:
                tg.create_task(relay(), name="cycle-relay")
                flying = tg.create_task(svc.run(), name="cycle-flight")
            report = flying.result()
        except BaseExceptionGroup as eg:
            first = next(
                (e for e in eg.exceptions if not isinstance(e, asyncio.CancelledError)),
                eg.exceptions[0],
            )
            if not isinstance(first, MissionError):
                raise first from eg
            error = str(first)
        t = self._vehicle_s()
        if report is not None:
            self.flights.append(report)
            self.failsafes += report.failsafes
        if self.halt.is_set():
            return
        if error:
            self.cycle.fail(t, f"{flight.key} {flight.kind}: {error}")
        elif report is None or report.failsafes:
            fs = ", ".join(report.failsafes) if report is not None else "none"
            self.cycle.fail(t, f"{flight.key} {flight.kind}: failsafe {fs}")
        elif not report.completed:
            self.cycle.fail(t, f"{flight.key} {flight.kind}: not completed")
        else:
            self.cycle.flight_done(t)
            if self.cycle.phase in _LINE_PHASES:
                fl = self.link.flavour
                assert fl is not None  # the flight learnt it
                try:
                    await self.link.set_mode(fl.control_mode)
                except MissionError as exc:
                    self.cycle.fail(t, f"{flight.key}: {exc}")

    # --- landing, on the line, walking, lift-off -------------------------------------------------

    async def _line(self) -> None:
        """The phases between two flights, one ``WorkCycle.on_state`` per position."""
        cyc = self.cycle
        link = self.link
        q = link.subscribe(maxsize=4096)
        period_s = 1.0 / self.cfg.rates.setpoint_rate_hz
        last_sp: CycleSetpoint | None = None
        last_sent = time.monotonic()
        at: tuple[int, CyclePhase] | None = None
        deadline_s = math.inf
        seen = link.latest(ExtendedSysState)
        last_landed = c.MAV_LANDED_STATE_UNDEFINED if seen is None else seen.landed_state
        try:
            while not self.halt.is_set() and cyc.phase in _LINE_PHASES:
                try:
                    async with asyncio.timeout(period_s):
                        batch = [await q.get()]
                except TimeoutError:
                    batch = []
                while not q.empty():
                    batch.append(q.get_nowait())
                newest: LocalPosition | None = None
                landed_changed = False
                for msg in batch:
                    if isinstance(msg, LocalPosition):
                        newest = msg
                    elif isinstance(msg, ExtendedSysState):
                        landed_changed |= msg.landed_state != last_landed
                        last_landed = msg.landed_state
                    elif isinstance(msg, StatusText):
                        self._note(msg)
                if self.halt.is_set():
                    break
                if newest is None and landed_changed:
                    # A new landed state is acted on at once, with the latest position: the
                    # lift-off is steered from the moment its take-off leaves the line.
                    newest = link.latest(LocalPosition)
                if newest is not None:
                    t = newest.time_boot_ms / 1000.0
                    if at != (cyc.index, cyc.phase):
                        at = (cyc.index, cyc.phase)
                        deadline_s = t + self._budget_s()
                    elif t > deadline_s:
                        cyc.fail(t, f"{cyc.phase} of {self._step_key()} not done in time")
                        break
                    att = link.latest(Attitude)
                    if att is None:
                        continue
                    ext = link.latest(ExtendedSysState)
                    hb = link.latest(Heartbeat)
                    landed = c.MAV_LANDED_STATE_UNDEFINED if ext is None else ext.landed_state
                    out = cyc.on_state(
                        t,
                        newest.pos_ned_m,
                        newest.vel_ned_m_s,
                        (att.roll_rad, att.pitch_rad, att.yaw_rad),
                        landed,
                        hb is not None and hb.armed,
                    )
                    self._publish_state(newest, hb, att)
                    self._progress(newest)
                    for cmd in out.commands:
                        if not await self._command(cmd, t):
                            break
                    if out.setpoint is not None and cyc.phase not in (
                        CyclePhase.FAILED,
                        CyclePhase.DONE,
                    ):
                        self._send(out.setpoint, t)
                        last_sp, last_sent = out.setpoint, time.monotonic()
                        if cyc.phase not in _LINE_PHASES:
                            # The step's last setpoint (a lift-off's stop at the hover height):
                            # the next flight's own stream takes over.
                            last_sp, self._last_sp_t = None, None
                    else:
                        last_sp, self._last_sp_t = None, None
                elif last_sp is not None and time.monotonic() - last_sent >= period_s:
                    self._send(last_sp, self._vehicle_s())
                    last_sent = time.monotonic()
                self._flush()
        finally:
            link.unsubscribe(q)

    def _budget_s(self) -> float:
        """Vehicle-time bound of the current phase (s)."""
        cyc = self.cycle
        s = cyc.step
        if cyc.phase == CyclePhase.LAND:
            return LAND_BUDGET_S
        if cyc.phase == CyclePhase.WALK and isinstance(s, PlannedWalk):
            return 3.0 * s.length_m / max(s.speed_m_s, 1e-3) + WALK_MARGIN_S
        if cyc.phase == CyclePhase.LIFT_OFF:
            return LIFT_OFF_BUDGET_S
        return ON_LINE_BUDGET_S

    async def _command(self, cmd: Command, t: float) -> bool:
        """Send one of the cycle's commands and wait for its acknowledgement; a refusal fails
        the cycle. Whether it was accepted."""
        link = self.link
        try:
            if cmd.kind == "arm":
                await link.arm()
            elif cmd.kind == "disarm":
                await link.disarm()
            elif cmd.kind == "takeoff":
                await link.takeoff(cmd.value)
            else:
                await link.command_long(
                    c.MAV_CMD_DO_SET_ACTUATOR, (cmd.value,), name=f"walk {cmd.value:+.3f}"
                )
        except (MissionError, ValueError) as exc:
            self.cycle.fail(t, f"{self._step_key()}: {exc}")
            return False
        return True

    def _send(self, sp: CycleSetpoint, t: float) -> None:
        """A setpoint of the cycle, counted with the vehicle time it went out at."""
        try:
            self.link.send_setpoint(sp.vel_ned_m_s, sp.yaw_rad, sp.accel_ned_m_s2)
        except ValueError as exc:  # non-finite: never reaches the autopilot
            log.error("setpoint refused: %s", exc)
            return
        self.sent += 1
        if self._last_sp_t is not None and t >= self._last_sp_t:
            gap = t - self._last_sp_t
            self.control_s += gap
            self.longest_gap_s = max(self.longest_gap_s, gap)
        self._last_sp_t = t

    # --- the end -------------------------------------------------------------------------------

    async def _finish(self) -> None:
        """After the last step, a collision, a failure or a stop: leave the vehicle safe."""
        cyc = self.cycle
        t = self._vehicle_s()
        if self.collision:
            cyc.fail(t, self.collision)
        elif self.stop.is_set() and cyc.phase != CyclePhase.DONE:
            cyc.fail(t, f"stopped in {cyc.phase} of {self._step_key()}")
        self._flush()
        fl = self.link.flavour
        hb = self.link.latest(Heartbeat)
        if fl is None or hb is None:
            return
        if cyc.phase == CyclePhase.DONE:
            self._event("mission", f"work cycle complete: switching to {fl.hold_mode}")
            with contextlib.suppress(MissionError, LinkError, ValueError, TimeoutError):
                await asyncio.wait_for(self.link.set_mode(fl.hold_mode), HANDOVER_TIMEOUT_S)
            return
        with contextlib.suppress(LinkError, ValueError):
            # The wheels braked, whether or not the robot was walking.
            self.link.send_message(
                codec.command_long_message(
                    self.link.target_sysid,
                    self.link.target_compid,
                    c.MAV_CMD_DO_SET_ACTUATOR,
                    (0.0,),
                )
            )
        if not hb.armed:
            return
        att = self.link.latest(Attitude)
        yaw = 0.0 if att is None else att.yaw_rad
        for _ in range(3):
            with contextlib.suppress(LinkError, ValueError):
                self.link.send_setpoint((0.0, 0.0, 0.0), yaw)
        self._event("shutdown", f"braked; {fl.hold_mode} requested: {cyc.failure}")
        if self.opts.stop_handover == "request":
            with contextlib.suppress(LinkError, ValueError):
                _request_mode(self.link, fl, fl.hold_mode)
            return
        try:
            await asyncio.wait_for(self.link.set_mode(fl.hold_mode), timeout=HANDOVER_TIMEOUT_S)
        except (MissionError, LinkError, ValueError, TimeoutError) as exc:
            reason = str(exc) or f"no COMMAND_ACK within {HANDOVER_TIMEOUT_S:g} s"
            log.error("hand-over to %s not confirmed: %s", fl.hold_mode, reason)

    # --- helpers -------------------------------------------------------------------------------

    def _note(self, msg: StatusText) -> None:
        """A STATUSTEXT: logged; the first CRITICAL ``collision ...`` halts the cycle."""
        log.info("autopilot: %s", msg.text)
        if (
            not self.collision
            and msg.severity <= c.MAV_SEVERITY_CRITICAL
            and msg.text.lower().startswith(COLLISION_PREFIX)
        ):
            self.collision = msg.text
            self.cycle.fail(self._vehicle_s(), msg.text)
            self._flush()
            self.halt.set()

    def _step_key(self) -> str:
        s = self.cycle.step
        return "-" if s is None else f"{s.key} {s.label}"

    def _vehicle_s(self) -> float:
        lp = self.link.latest(LocalPosition)
        return math.nan if lp is None else lp.time_boot_ms / 1000.0

    def _now(self) -> float:
        return time.monotonic() - self._t0

    def _event(self, name: str, detail: str) -> None:
        self.cycle.events.append(Event(self._vehicle_s(), name, detail))
        self._flush()

    def _flush(self) -> None:
        """Publish the cycle's events like the service's (vehicle time, service time)."""
        for ev in self.cycle.take_events():
            log.info("%s: %s", ev.event, ev.detail)
            payload = {
                "t_s": ev.t_s,
                "service_t_s": self._now(),
                "event": ev.event,
                "detail": ev.detail,
            }
            if self.opts.record:
                self.events.append(payload)
            self.tel.publish_event(payload)

    def _publish_state(self, lp: LocalPosition, hb: Heartbeat | None, att: Attitude) -> None:
        """The state at ``telemetry_rate_hz`` of vehicle time, its phase the cycle's."""
        period_s = 1.0 / self.cfg.rates.telemetry_rate_hz
        t_s = lp.time_boot_ms / 1000.0
        due = self._state_due_s
        if due is None or abs(t_s - due) > 2.0 * period_s:
            due = t_s
        if t_s + 0.001 < due:
            return
        self._state_due_s = due + period_s
        self.tel.publish_state(
            {
                "t_s": t_s,
                "pos_ned_m": list(lp.pos_ned_m),
                "vel_ned_m_s": list(lp.vel_ned_m_s),
                "attitude_rad": [att.roll_rad, att.pitch_rad, att.yaw_rad],
                "mode": "" if hb is None else hb.mode,
                "armed": hb is not None and hb.armed,
                "phase": str(self.cycle.phase),
            }
        )

    def _progress(self, lp: LocalPosition) -> None:
        t_s = lp.time_boot_ms / 1000.0
        if self.opts.progress is None or t_s < self._next_progress_s:
            return
        self._next_progress_s = t_s + _CYCLE_PROGRESS_S
        n, e, d = lp.pos_ned_m
        self.opts.progress(
            f"t={t_s:6.1f} s  {self.cycle.phase!s:<13} {self._step_key()}  "
            f"NED ({n:.2f}, {e:.2f}, {d:.2f})"
        )
