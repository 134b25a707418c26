"""The work cycle of a planned mission over one link (``run_cycle``): its flights through the
path service (``service.path_service.PathService``, one after the other), the landings, walks
and lift-offs through ``mission.cycle``'s ``WorkCycle``, a collision reported by the autopilot
ending it.

Every phase runs on one ``service.loop.ServiceLoop`` for the whole cycle: the flights' steps,
the line phases' step (``_LineStep``) and the waits between them (a mode change, a command's
acknowledgement), so the watchdog pings, the setpoint rate and the vehicle clock never pause
between steps, and READY=1 goes out once.

On the line, as in the air, positions older than ``safety.telemetry_timeout_s``
(``mission.stale``) stop every motion: zero-velocity setpoints in a landing or a lift-off that
is streaming (no descent, no climb), the wheels commanded to 0 when walking
(``ServiceLoop.stop_wheels``: the autopilot's way, ``service.walk_output``; sent without
waiting, again every ``WHEELS_REPEAT_S`` while stale);
fresh positions resume the phase where it was (the walk commanded again). A phase's deadline is
measured on the vehicle clock (``service.clock``) and fires whether positions come or not.

The robot's motor controller brakes a wheel command that is not refreshed within
``WALK_DEADMAN_S`` of vehicle time (``mission.wheels``: a service that dies mid-walk leaves the
robot standing, not walking on toward a tower). So while walking the command in force is sent
again every ``WALK_REFRESH_S`` (``ServiceLoop.refresh_wheels``, at the end of every wake-up of
the line step), without waiting for its acknowledgement; only a change of command waits for
its own, as before, and it becomes the command refreshed when it is sent (no refresh of the
one before can follow it). Stale positions stop the refreshes with the wheels (the stale rule
commands 0 and nothing restarts them until fresh positions command the walk again), and so do
a pause, an abort, a stop and the walk's own end. A ``walk deadman`` STATUSTEXT (the SITL
sends one when its deadman brakes) is an event.

On ArduPilot the walk is an RC override of ``[mission] walk_rc_channel`` (no acknowledgement:
sent and counted accepted), and ArduCopter drops it after ``RC_OVERRIDE_TIME``; so before a
plan that walks, once the autopilot's HEARTBEAT is in, its parameters for that are read
(``WalkOutput.check``): a wrong one ends the run there, one line, nothing armed.

The stop event (SIGTERM/SIGINT) ends it as a collision does: whatever step flies is halted,
the wheels are braked, and, if the vehicle is armed, it is braked and handed over to the hold
mode (``ServiceLoop.brake_and_hand_over``). Steps are shown and published by their plan keys.

Ground-station commands (``fplir/<id>/command``) are taken in every phase: in a flight by the
path service (``MissionLogic``), in the line phases by the cycle (``service.commands``'
``apply_line``: ``WorkCycle.on_abort``, ``on_pause``, ``on_resume``, ``on_path``), applied at
the end of every wake-up of the line step (``_LineStep.after``). What the cycle answers is acted
on at once: a landing's or lift-off's brake sent, the wheels commanded to 0 without waiting; an
abort ends the cycle as a stop does (above), its report's ``aborted`` naming the operator. An
abort accepted in a flight (``MissionLogic``: braked, the hold mode asked) ends that flight and
the cycle the same way (``ServiceCommands.aborted_by``): nothing after it flies. A
paused phase's deadline does not count the pause (``WorkCycle.pause``). A command that arrives
between two steps (a flight's start or end, a mode change) waits for the next line step, where
one older than ``COMMAND_MAX_AGE_S`` is refused unapplied; what is still waiting at the cycle's
end is refused.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import time
from collections.abc import Callable, Coroutine, Sequence
from dataclasses import replace
from typing import Any

from fplir_companion.errors import LinkError, MissionError
from fplir_companion.files.config import CompanionConfig
from fplir_companion.guidance.conductors import Conductor, Obstacle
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
    LINE_PHASES,
    Command,
    CycleParams,
    CyclePhase,
    CycleSetpoint,
    WorkCycle,
)
from fplir_companion.mission.logic import Event, Setpoint
from fplir_companion.mission.plan import PlannedFlight, PlannedLiftOff, PlannedStep, PlannedWalk
from fplir_companion.mission.stale import StaleWatch
from fplir_companion.mission.wheels import DEADMAN_TEXT_PREFIX, WALK_REFRESH_S
from fplir_companion.service.clock import PhaseDeadline
from fplir_companion.service.collector import steady_collector
from fplir_companion.service.commands import ServiceCommands
from fplir_companion.service.contracts import (
    HANDOVER_TIMEOUT_S,
    CycleReport,
    Notifier,
    ServiceOptions,
    ServiceReport,
    TelemetrySink,
)
from fplir_companion.service.link import (
    home_position,
    open_service_link,
    read_climb_limits,
    takeoff_to,
)
from fplir_companion.service.loop import ServiceLoop, Step
from fplir_companion.service.notify import SystemdNotifier
from fplir_companion.service.path_service import PathService
from fplir_companion.service.payloads import event_payload, state_payload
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
#: While positions are stale on a walk, the wheels' stop is sent again this often (s).
WHEELS_REPEAT_S = 1.0
#: How often the cycle's own progress line is given, in vehicle time (s).
_CYCLE_PROGRESS_S = 2.0


class _CycleTelemetry:
    """A telemetry sink that stamps every state and status with the cycle's phase and step.

    The flights publish through it unchanged otherwise, so a ground station sees which step of
    the work cycle a guidance phase (JOIN, FOLLOW) belongs to.
    """

    def __init__(self, sink: TelemetrySink, cycle: WorkCycle) -> None:
        self.sink = sink
        self.cycle = cycle
        #: The cycle's own command handler (the line phases'), set whenever no flight's is.
        self.line_handler: Callable[[Any], None] | None = None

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

    def set_plan(self, plan: dict[str, Any]) -> None:
        self.sink.set_plan(plan)

    def set_command_handler(self, handler: Callable[[Any], None] | None) -> None:
        # A flight's handler (MissionLogic's) while it flies; when it ends (None), the
        # cycle's own again, so the line phases take commands too.
        self.sink.set_command_handler(handler if handler is not None else self.line_handler)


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
    acknowledgement (walking, ``service.walk_output``: PX4's MAV_CMD_DO_SET_ACTUATOR, param1
    the wheel command; ArduPilot's RC override, unacknowledged). A CRITICAL
    STATUSTEXT starting with ``collision`` fails the cycle at once: nothing after it flies,
    the vehicle is braked and the hold mode requested. ``stop`` ends it the same way (walking
    braked on the line). At DONE the vehicle is handed to the hold mode, as a finished path.

    Raises
    ------
    LinkError
        The connection cannot be opened, or no autopilot HEARTBEAT arrives
        (``options.heartbeat_timeout_s``).
    AutopilotSetupError
        The plan walks and ArduCopter is not set up for the walk's RC override
        (``WalkOutput.check``): before anything is armed or moved.
    """
    opts = options or ServiceOptions()
    tel: TelemetrySink = telemetry if telemetry is not None else NullTelemetry()
    ntf: Notifier = notifier if notifier is not None else SystemdNotifier(env={})
    url = connection or cfg.mavlink.connection
    auto_cfg = replace(cfg, mission=replace(cfg.mission, auto_start=True))
    async with open_service_link(cfg, url) as link:
        link.raw_tap = getattr(tel, "on_raw", None)  # the flight log's tlog, when it keeps one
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
        self._next_progress_s = 0.0
        self._t0 = time.monotonic()
        #: The line phases' commands (``run`` makes them, on the running event loop).
        self.commands: ServiceCommands | None = None
        self.loop = ServiceLoop(
            link,
            ntf,
            setpoint_rate_hz=cfg.rates.setpoint_rate_hz,
            telemetry_rate_hz=cfg.rates.telemetry_rate_hz,
            watch=self._watch_message,
            walk_rc_channel=cfg.mission.walk_rc_channel,
        )
        #: Whether the plan walks: then the autopilot's walking output is checked first.
        self.walks = any(isinstance(s, PlannedWalk) for s in plan)
        self.lifts = any(isinstance(s, PlannedLiftOff) for s in plan)

    async def run(self) -> CycleReport:
        self._flush()
        self.commands = ServiceCommands(self.cfg, self.obstacles, asyncio.get_running_loop())
        self.tel.line_handler = self.commands.handler
        self.tel.set_command_handler(None)  # the cycle's own: no flight yet
        try:
            try:
                with steady_collector():
                    async with asyncio.TaskGroup() as tg:
                        tg.create_task(self._watch_stop(), name="cycle-watch")
                        tg.create_task(self._steps(), name="cycle-steps")
            except BaseExceptionGroup as eg:
                raise first_failure(eg) from eg
            await self._finish()
        finally:
            self.tel.line_handler = None
            self.tel.set_command_handler(None)
            self._refuse_waiting()
            self.loop.close()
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
            cyc.aborted,
            self.loop.wheels.sent,
        )

    # --- tasks ---------------------------------------------------------------------------------

    async def _watch_stop(self) -> None:
        """The stop, whatever step is flying, halts the cycle (a collision does it from the
        loop's watch, ``_watch_message``)."""
        while not self.ended.is_set():
            if self.stop.is_set():
                self.halt.set()
                return
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(0.05):
                    await self.stop.wait()

    def _watch_message(self, msg: Message) -> None:
        if isinstance(msg, StatusText):
            self._note(msg)

    async def _steps(self) -> None:
        cyc = self.cycle
        try:
            # --- the walking motor's output (service.walk_output), before anything moves ---
            if self.walks:
                hb = await self.loop.wait_autopilot(self.stop, self.opts.heartbeat_timeout_s)
                if hb is None:  # stopped before the autopilot answered: nothing flown
                    return
                await self.loop.during(self.loop.walk.check(self.cfg.mavlink.sysid))
            # --- the lift-off by attitude on ArduPilot (mission.cycle), its climb scale read ---
            if self.lifts:
                hb = await self.loop.wait_autopilot(self.stop, self.opts.heartbeat_timeout_s)
                if hb is None:
                    return
                fl = self.link.flavour
                if fl is not None and fl.name == "ardupilot":
                    await self.loop.during(read_climb_limits(self.link))
                    cyc.params = replace(cyc.params, lift_by_attitude=True)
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
            self.cfg,
            path,
            params,
            self.link,
            fstop,
            self.tel,
            self.ntf,
            opts,
            self.obstacles,
            loop=self.loop,
        )
        svc.lock_home = True

        async def relay() -> None:
            # The flight's own stop: the cycle's halt (a collision, the operator), a failsafe, or
            # a ground station's abort of the flight (MissionLogic braked, the hold mode asked).
            while not fstop.is_set():
                aborted = svc.commands is not None and svc.commands.aborted_by
                if self.halt.is_set() or aborted or (svc.logic is not None and svc.logic.failsafes):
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
        if svc.commands is not None and svc.commands.aborted_by:
            self.cycle.flight_aborted(t, svc.commands.aborted_by)
            self._flush()
            self.halt.set()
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
            if self.cycle.phase in LINE_PHASES:
                fl = self.link.flavour
                assert fl is not None  # the flight learnt it
                try:
                    await self.loop.during(self.link.set_mode(fl.control_mode))
                except MissionError as exc:
                    self.cycle.fail(t, f"{flight.key}: {exc}")

    # --- landing, on the line, walking, lift-off -------------------------------------------------

    async def _line(self) -> None:
        """The phases between two flights, on the loop: one ``WorkCycle.on_state`` per
        position (``_LineStep``)."""
        await self.loop.run(_LineStep(self))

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
                fl = link.flavour
                if fl is not None and fl.takeoff_mode is not None:
                    # PX4 arms in OFFBOARD only with a live setpoint stream, and a robot
                    # disarmed on the line streams none: it arms in the hold mode, and its
                    # NAV_TAKEOFF then climbs in Takeoff mode (the next flight asks for
                    # OFFBOARD after a stream, as after any take-off).
                    await link.set_mode(fl.hold_mode)
                await link.arm()
            elif cmd.kind == "disarm":
                await link.disarm()
            elif cmd.kind == "takeoff":
                above_home_m = await takeoff_to(link, cmd.value)
                self._event(
                    "takeoff",
                    f"to {-cmd.value:.2f} m up: {above_home_m:.2f} m above home "
                    f"({-cmd.value - above_home_m:.2f} m up)",
                )
            elif cmd.kind == "home":
                home = await home_position(link)
                self._event(
                    "takeoff",
                    f"by attitude to {-cmd.value:.2f} m up: home {-home.pos_ned_m[2]:.2f} m up",
                )
            else:
                # The command in force from now: refreshes (of it, never of the one before)
                # go out while its acknowledgement (PX4's; an RC override has none) is
                # waited for.
                self.loop.wheels_commanded(cmd.value)
                await self.loop.walk.command(cmd.value)
        except (MissionError, ValueError) as exc:
            self.cycle.fail(t, f"{self._step_key()}: {exc}")
            return False
        return True

    def _count(self, t: float) -> None:
        """A setpoint of the cycle going out at vehicle time ``t``: counted, and its gap to the
        previous one measured (``CycleReport.longest_gap_s``)."""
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
                await self.loop.during(
                    asyncio.wait_for(self.link.set_mode(fl.hold_mode), HANDOVER_TIMEOUT_S)
                )
            return
        if not hb.armed:
            # The wheels braked, whether or not the robot was walking.
            self.loop.stop_wheels()
            return
        att = self.link.latest(Attitude)
        yaw = 0.0 if att is None else att.yaw_rad
        self._event("shutdown", f"braking; {fl.hold_mode} requested: {cyc.failure}")
        await self.loop.brake_and_hand_over(yaw, self.opts.stop_handover, wheels=True)

    # --- helpers -------------------------------------------------------------------------------

    def _refuse_waiting(self) -> None:
        """Commands still waiting at the cycle's end: refused (``WorkCycle`` answers, its
        phase no longer a line phase), told as events."""
        if self.commands is not None:
            self.commands.apply_line(self.cycle, self._vehicle_s())
            self._flush()

    def _note(self, msg: StatusText) -> None:
        """A STATUSTEXT (the loop logs it): the first CRITICAL ``collision ...`` halts the
        cycle; a ``walk deadman ...`` is an event (the wheels were braked by the robot)."""
        if msg.text.lower().startswith(DEADMAN_TEXT_PREFIX):
            self._event("walk_deadman", msg.text)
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
        """The state (the loop says when: ``telemetry_rate_hz`` of vehicle time), its phase the
        cycle's."""
        t_s = lp.time_boot_ms / 1000.0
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


class _LineStep(Step):
    """Landing, on the line, walking and lift-off on the cycle's loop: ``WorkCycle`` decides;
    stale positions stop every motion; the phase's deadline fires with or without positions
    (module doc)."""

    def __init__(self, runner: _CycleRunner) -> None:
        self.r = runner
        self.cyc = runner.cycle
        self.loop = runner.loop
        link = runner.link
        rx_s = self.loop.clock.rx_s
        self.stale = StaleWatch(
            runner.cfg.safety.telemetry_timeout_s, None if math.isnan(rx_s) else rx_s
        )
        self.deadline = PhaseDeadline()
        self.last_sp: CycleSetpoint | None = None
        seen = link.latest(ExtendedSysState)
        self.landed = c.MAV_LANDED_STATE_UNDEFINED if seen is None else seen.landed_state
        self.landed_changed = False
        self.commands: tuple[Command, ...] = ()
        self.commands_t_s = math.nan
        self.wheels_due_s = -math.inf
        self.shown: tuple[int, CyclePhase] | None = None

    def on_message(self, now_s: float, msg: Message) -> None:
        if isinstance(msg, ExtendedSysState):
            self.landed_changed |= msg.landed_state != self.landed
            self.landed = msg.landed_state

    def restep(self) -> bool:
        # A new landed state is acted on at once, with the latest position: the lift-off is
        # steered from the moment its take-off leaves the line.
        return self.landed_changed

    def on_position(self, now_s: float, lp: LocalPosition) -> Setpoint | None:
        self.landed_changed = False
        cyc = self.cyc
        r = self.r
        self._arrivals()
        t = lp.time_boot_ms / 1000.0
        if self._expired(t):
            return None
        link = r.link
        att = link.latest(Attitude)
        if att is None:
            return None
        ext = link.latest(ExtendedSysState)
        hb = link.latest(Heartbeat)
        landed = c.MAV_LANDED_STATE_UNDEFINED if ext is None else ext.landed_state
        out = cyc.on_state(
            t,
            lp.pos_ned_m,
            lp.vel_ned_m_s,
            (att.roll_rad, att.pitch_rad, att.yaw_rad),
            landed,
            hb is not None and hb.armed,
        )
        r._progress(lp)
        self.commands, self.commands_t_s = out.commands, t
        if out.setpoint is None or cyc.phase in (CyclePhase.FAILED, CyclePhase.DONE):
            self.last_sp, r._last_sp_t = None, None
            return None
        sp = out.setpoint
        r._count(t)
        if cyc.phase in LINE_PHASES:
            self.last_sp = sp
        else:
            # The step's last setpoint (a lift-off's stop at the hover height): the next
            # flight's own stream takes over.
            self.last_sp, r._last_sp_t = None, None
        return Setpoint(sp.vel_ned_m_s, sp.accel_ned_m_s2, sp.yaw_rad, lean_rp_rad=sp.lean_rp_rad)

    def work(self) -> Coroutine[Any, Any, None] | None:
        if not self.commands:
            return None
        cmds, t = self.commands, self.commands_t_s
        self.commands = ()
        return self._send_commands(cmds, t)

    async def _send_commands(self, cmds: tuple[Command, ...], t: float) -> None:
        for cmd in cmds:
            if not await self.r._command(cmd, t):
                return

    def publish(self, now_s: float, lp: LocalPosition, sp: Setpoint | None) -> None:
        att = self.r.link.latest(Attitude)
        if att is not None:
            self.r._publish_state(lp, self.r.link.latest(Heartbeat), att)

    def on_tick(self, now_s: float) -> Setpoint | None:
        cyc = self.cyc
        t = self.loop.vehicle_s()
        if self._expired(t):
            return None
        self._arrivals()
        was_stale = self.stale.stale
        if self.stale.check(now_s):
            if not was_stale:
                age_s = self.stale.age_s(now_s)
                self.r._event(
                    "telemetry_stale",
                    f"no position for {age_s:.2f} s in {cyc.phase}: every motion stopped",
                )
                cyc.motion_stopped()
            return self._stopped(now_s, t)
        if self.last_sp is None:
            return None
        self.r._count(t)
        sp = self.last_sp
        return Setpoint(sp.vel_ned_m_s, sp.accel_ned_m_s2, sp.yaw_rad, lean_rp_rad=sp.lean_rp_rad)

    def _arrivals(self) -> None:
        """Positions count as fresh when they arrive (the loop's clock), stepped or not: a
        command waiting for its acknowledgement holds the stepping, not the stream."""
        rx_s = self.loop.clock.rx_s
        last = self.stale.last_rx_s
        if math.isnan(rx_s) or (last is not None and rx_s <= last):
            return
        if self.stale.fresh(rx_s):
            self.r._event("telemetry_fresh", f"position stream back: resuming {self.cyc.phase}")

    def _stopped(self, now_s: float, t: float) -> Setpoint | None:
        """While stale: the wheels stopped (walking), zero velocity (a streaming landing or
        lift-off: no descent, no climb), nothing else."""
        cyc = self.cyc
        if cyc.phase == CyclePhase.WALK and now_s >= self.wheels_due_s:
            self.wheels_due_s = now_s + WHEELS_REPEAT_S
            self.loop.stop_wheels()
        if self.last_sp is None or cyc.phase not in (CyclePhase.LAND, CyclePhase.LIFT_OFF):
            return None
        self.r._count(t)
        return Setpoint((0.0, 0.0, 0.0), None, self.last_sp.yaw_rad, brake=True)

    def _commanded(self) -> None:
        """A ground station's commands that arrived, given to the cycle (``apply_line``) and
        acted on at once: the wheels commanded to 0 (sent without waiting; a paused walk's own
        acknowledged 0 follows with the next position), a landing's or lift-off's brake sent
        and repeated until the next position is stepped, an abort's end of the cycle."""
        r = self.r
        if r.commands is None:
            return
        t = self.loop.vehicle_s()
        for out in r.commands.apply_line(self.cyc, t):
            if out.stop_wheels:
                self.loop.stop_wheels()
            if out.setpoint is not None:
                sp = out.setpoint
                self.last_sp = sp
                r._count(t)
                self.loop.send(Setpoint(sp.vel_ned_m_s, None, sp.yaw_rad, brake=True))
            if out.ended:
                r.halt.set()

    def _expired(self, t: float) -> bool:
        """The phase's deadline at vehicle time ``t``: when passed, the cycle fails."""
        cyc = self.cyc
        # The phase's own time: a ground station's pause does not count (mission.pause).
        own_s = t - cyc.pause.paused_s(t)
        if not self.deadline.expired((cyc.index, cyc.phase), own_s, self.r._budget_s()):
            return False
        cyc.fail(t, f"{cyc.phase} of {self.r._step_key()} not done in time")
        return True

    def after(self, now_s: float) -> None:
        self._commanded()
        if self._walking_fresh(now_s):
            self.loop.refresh_wheels()
        self.r._flush()
        shown = (self.cyc.index, self.cyc.phase)
        if shown != self.shown:
            # systemctl status shows the line phases as it shows a flight's.
            self.shown = shown
            self.r.ntf.status(f"{self.cyc.phase} {self.r._step_key()}")

    def _walking_fresh(self, now_s: float) -> bool:
        """Whether the wheel command in force may be refreshed (module doc): walking, not
        halted, and positions fresh: never within one refresh period of their timeout, so
        that a refresh a loaded host sends late still leaves before the timeout (and the
        motor controller's deadman, not a late refresh, keeps the wheels going up to it)."""
        st = self.stale
        return (
            self.cyc.phase == CyclePhase.WALK
            and not self.r.halt.is_set()
            and not st.stale
            and st.age_s(now_s) <= st.timeout_s - WALK_REFRESH_S
        )

    def done(self) -> bool:
        return self.r.halt.is_set() or self.cyc.phase not in LINE_PHASES
