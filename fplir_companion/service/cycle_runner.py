"""The work cycle of a planned mission over one link (``run_cycle``): its flights through the
path service (``service.path_service.PathService``, one after the other), the landings, walks
and lift-offs through ``mission.cycle``'s ``WorkCycle``, a collision reported by the autopilot
ending it.

The stop event (SIGTERM/SIGINT) ends it as a collision does: whatever step flies is halted,
the wheels are braked, and, if the vehicle is armed, it is braked and handed over to the hold
mode (``service.link.hand_over``). Steps are shown and published by their plan keys.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import time
from collections.abc import Sequence
from dataclasses import replace
from typing import Any

from fplir_companion.errors import LinkError, MissionError
from fplir_companion.files.config import CompanionConfig
from fplir_companion.guidance.conductors import Conductor, Obstacle
from fplir_companion.mavlink import codec
from fplir_companion.mavlink import constants as c
from fplir_companion.mavlink.connection import MavlinkLink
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
    WorkCycle,
)
from fplir_companion.mission.logic import Event
from fplir_companion.mission.plan import PlannedFlight, PlannedStep, PlannedWalk
from fplir_companion.service.collector import steady_collector
from fplir_companion.service.contracts import (
    HANDOVER_TIMEOUT_S,
    CycleReport,
    Notifier,
    ServiceOptions,
    ServiceReport,
    TelemetrySink,
)
from fplir_companion.service.link import hand_over, open_service_link
from fplir_companion.service.notify import SystemdNotifier
from fplir_companion.service.path_service import PathService
from fplir_companion.service.payloads import event_payload, state_due, state_payload
from fplir_companion.service.planning import service_params
from fplir_companion.service.progress import resume_cycle
from fplir_companion.service.tasks import first_failure
from fplir_companion.telemetry.publisher import NullTelemetry

log = logging.getLogger("fplir_companion.service.cycle_runner")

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

    Each flight is flown by the path service (``PathService``, ``auto_start``, ending in the hold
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
    async with open_service_link(cfg, url) as link:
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
    """The work cycle over one link: flights through ``PathService``, the rest through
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
            raise first_failure(eg) from eg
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
            # --- progress (service.progress): a restart resumes the step it was in ---
            if self.opts.tracker is not None:
                resumed = await resume_cycle(self.opts.tracker, self.link, cyc, self.ntf)
                if resumed is not None:
                    self._event("resumed", resumed)
                    self.ntf.ready()  # a resumed line phase has no flight to say it first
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
        svc = PathService(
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
            first = first_failure(eg)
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
        await hand_over(self.link, fl, self.opts.stop_handover)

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
        # --- progress (service.progress): saved on a step or phase change ---
        lp = self.link.latest(LocalPosition)
        if self.opts.tracker is not None and lp is not None:
            self.opts.tracker.on_cycle(self.cycle, lp.time_boot_ms)
        for ev in self.cycle.take_events():
            log.info("%s: %s", ev.event, ev.detail)
            payload = event_payload(ev.t_s, self._now(), ev.event, ev.detail)
            if self.opts.record:
                self.events.append(payload)
            self.tel.publish_event(payload)

    def _publish_state(self, lp: LocalPosition, hb: Heartbeat | None, att: Attitude) -> None:
        """The state at ``telemetry_rate_hz`` of vehicle time, its phase the cycle's."""
        period_s = 1.0 / self.cfg.rates.telemetry_rate_hz
        t_s = lp.time_boot_ms / 1000.0
        due = state_due(self._state_due_s, t_s, period_s)
        if due is None:
            return
        self._state_due_s = due
        mode = "" if hb is None else hb.mode
        armed = hb is not None and hb.armed
        self.tel.publish_state(state_payload(t_s, lp, att, mode, armed, str(self.cycle.phase)))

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
