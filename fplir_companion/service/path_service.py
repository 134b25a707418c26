"""The path service: MAVLink in, guidance, setpoints out, telemetry, failsafes (asyncio).

``run_service`` opens the link (``service.link``), learns the autopilot's flavour, asks for the
streams it needs, and runs its tasks in one ``asyncio.TaskGroup`` so that no task dies silently
— a crash of any of them ends the service with that error:

- **control**: the service's one loop (``service.loop``) with this flight's step: every decoded
  message goes through ``MissionLogic`` (pure, ``mission.logic``); one guidance step per fresh
  LOCAL_POSITION_NED, its setpoint sent at once. When no position arrives for a setpoint
  period the loop ticks the logic, which brakes on stale telemetry and keeps a hold streaming.
  The loop pings the systemd watchdog, so a stalled control loop gets the service killed.
- **actions**: commands that wait for an ACK (``auto_start``: mode, arm, take-off; at the end:
  hold or land), off the control path.
- **telemetry**: the status queryable and the systemd STATUS line; the ``state`` publication
  itself is clocked by the positions in **control** (``telemetry_rate_hz`` of vehicle time,
  ``service.payloads``).

The work cycle (``service.cycle_runner``) flies each of its flights through ``PathService``, on
the cycle's own loop (READY=1 once per run, the pings uninterrupted between flights).

The stop event (SIGTERM/SIGINT) ends every task; then the service brakes, hands over to the hold
mode if it was flying (``ServiceLoop.brake_and_hand_over``: confirmed on the robot, requested
once for a simulator torn down with the service), and returns. STOPPING=1 is not sent here: a
flight of the work cycle ends this way too, and the process goes on (``run`` sends it, once,
as it exits).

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
from collections.abc import Coroutine, Sequence
from typing import Any

from fplir_companion.errors import LinkError, MissionError
from fplir_companion.files.config import CompanionConfig
from fplir_companion.guidance.conductors import Obstacle
from fplir_companion.guidance.metrics import run_metrics, summary_of
from fplir_companion.guidance.params import GuidanceParams
from fplir_companion.guidance.path import WaypointPath
from fplir_companion.mavlink import constants as c
from fplir_companion.mavlink.connection import MavlinkLink
from fplir_companion.mavlink.messages import (
    Attitude,
    AutopilotReboot,
    ExtendedSysState,
    Heartbeat,
    LocalPosition,
    Message,
)
from fplir_companion.mission.logic import Event, MissionLogic, Phase, Setpoint
from fplir_companion.service.collector import steady_collector
from fplir_companion.service.commands import ServiceCommands
from fplir_companion.service.contracts import (
    Notifier,
    ServiceOptions,
    ServiceReport,
    TelemetrySink,
)
from fplir_companion.service.link import (
    home_position,
    lock_home_here,
    open_service_link,
    request_mode,
)
from fplir_companion.service.loop import HEARTBEAT_LOG_PERIOD_S, ServiceLoop, Step
from fplir_companion.service.notify import SystemdNotifier
from fplir_companion.service.payloads import (
    event_payload,
    guidance_payload,
    state_payload,
    status_payload,
)
from fplir_companion.service.tasks import first_failure
from fplir_companion.telemetry.plan import plan_payload
from fplir_companion.telemetry.publisher import NullTelemetry, OutageLog

log = logging.getLogger("fplir_companion.service.path_service")

#: Lowest take-off height when the path starts on the ground (m): clear of ground effect.
MIN_TAKEOFF_HEIGHT_M = 0.5
#: Longest wait for the autopilot's own take-off mode to end in its hold mode (s).
TAKEOFF_TIMEOUT_S = 60.0
#: Period of the telemetry task: heartbeat watch, status while no position comes (s).
TELEMETRY_TASK_PERIOD_S = 0.5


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
    async with open_service_link(cfg, url) as link:
        link.raw_tap = getattr(tel, "on_raw", None)  # the flight log's tlog, when it keeps one
        svc = PathService(cfg, path, params, link, stop, tel, ntf, opts, tuple(conductors))
        return await svc.run()


#: How long the pre-stream before OFFBOARD waits for the vehicle's first ATTITUDE (s).
PRESTREAM_ATTITUDE_S = 5.0


class PathService:
    """One path flown over a link: the tasks of ``run_service`` and its shutdown and report (the
    work cycle runs one per planned flight, on its own ``loop``; without one the flight makes
    its own)."""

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
        loop: ServiceLoop | None = None,
    ) -> None:
        self.cfg = cfg
        self.loop = loop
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
        self.commands: ServiceCommands | None = None
        self.sent = 0
        self.prestream = False
        # Set once auto_start has commanded the vehicle: from then on a stop hands it over to
        # the hold mode even before the service flies (a SIGTERM during its own take-off).
        self.owns_flight = False
        #: Lock home where ``auto_start`` arms, before its take-off (ArduPilot: the work
        #: cycle's, whose arming on the line would move home onto the conductor).
        self.lock_home = False
        self.last_attitude: Attitude | None = None
        self.last_position: LocalPosition | None = None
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
        if self.loop is not None:
            return await self._run(self.loop)
        rates = self.cfg.rates
        loop = ServiceLoop(
            self.link,
            self.ntf,
            setpoint_rate_hz=rates.setpoint_rate_hz,
            telemetry_rate_hz=rates.telemetry_rate_hz,
        )
        try:
            return await self._run(loop)
        finally:
            loop.close()

    async def _run(self, loop: ServiceLoop) -> ServiceReport:
        hb = await loop.wait_autopilot(self.stop, self.opts.heartbeat_timeout_s)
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
        att = self.link.latest(Attitude)
        if att is not None:
            self.logic.on_attitude(att.yaw_rad)
        log.info(
            "autopilot %s (%s), mode %s", fl.name, hb.mode, "armed" if hb.armed else "disarmed"
        )
        await loop.during(self._request_streams())
        # --- progress (service.progress): a restart joins the segment it was flying ---
        if self.opts.tracker is not None:
            await loop.during(self.opts.tracker.resume_flight(self.link, self.ntf, self.logic))
        loop.ready()
        # What the flight flies through, for a ground station's 3-D view and the flight log.
        self.tel.set_plan(
            plan_payload(self.path, self.conductors, self.cfg.vehicle_id, loop.vehicle_s())
        )
        self.commands = ServiceCommands(self.cfg, self.conductors, asyncio.get_running_loop())
        self.tel.set_command_handler(self.commands.handler)
        self._flush_events()
        try:
            with steady_collector():
                async with asyncio.TaskGroup() as tg:
                    tg.create_task(loop.run(_PathStep(self, loop)), name="control")
                    tg.create_task(self._actions(), name="actions")
                    tg.create_task(self._telemetry(), name="telemetry")
        except BaseExceptionGroup as eg:
            # One task failed and the group cancelled the others: raise that failure itself.
            raise first_failure(eg) from eg
        finally:
            self.tel.set_command_handler(None)
            await self._shutdown(loop)
        return self._report()

    # --- tasks ---------------------------------------------------------------------------------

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
        elif fl.takeoff_mode is not None:
            await self._takeoff_then_hold(lp)
        else:
            height = self._takeoff_height_m(lp)
            logic.takeoff_altitude_m = height
            self._event("auto_start", f"arming in {fl.control_mode}, {self._takeoff_text(height)}")
            await self.link.set_mode(fl.control_mode)
            self.owns_flight = True
            await self.link.arm()
            if self.lock_home:
                await lock_home_here(self.link)
                self._event("home", "locked where the robot armed, on the ground")
            await self.link.takeoff(height)
            return
        await self._request_control()

    async def _takeoff_then_hold(self, lp: LocalPosition) -> None:
        """PX4: arm, take off in PX4's Takeoff mode, wait for the Hold it ends in; the caller
        then asks for OFFBOARD, a setpoint stream already running.

        Why this way and not "stream, OFFBOARD, arm, climb by setpoints": PX4's Offboard mode
        page says that taking off, landing and returning are best handled by the modes made for
        them, and that OFFBOARD needs a live stream before it is engaged. Its Takeoff mode lifts
        off with PX4's own ground handling (land detector, take-off ramp, MPC_TKO_SPEED) and
        ends in Hold, where a hand-over to OFFBOARD is the same as any in-air hand-over the
        service already flies (the mission logic never sends a setpoint during a take-off).
        PX4 reads NAV_TAKEOFF's param7 as an altitude AMSL, so the height is added to the
        take-off point's AMSL altitude from HOME_POSITION; PX4 raises a target below
        MIS_TAKEOFF_ALT above home to it (docs/architecture.md).
        """
        logic = self._logic()
        fl = self.link.flavour
        assert fl is not None and fl.takeoff_mode is not None
        height = self._takeoff_height_m(lp)
        logic.takeoff_altitude_m = height
        home = await home_position(self.link)
        point_msl_m = home.alt_msl_m + (home.pos_ned_m[2] - lp.pos_ned_m[2])
        self._event(
            "auto_start",
            f"arming, then {fl.takeoff_mode} {self._takeoff_text(height)} "
            f"({point_msl_m + height:.2f} m AMSL), {fl.control_mode} from {fl.hold_mode}",
        )
        await self.link.arm()
        self.owns_flight = True
        await self.link.takeoff_amsl(point_msl_m + height)
        await self._wait_takeoff_hold(lp.pos_ned_m[2] - 0.9 * height)

    async def _wait_takeoff_hold(self, reached_z_ned_m: float) -> None:
        """Wait until the autopilot's take-off mode has handed over to its hold mode with the
        vehicle at or above ``reached_z_ned_m`` (bounded by ``TAKEOFF_TIMEOUT_S``).

        Raises ``MissionError`` when the take-off ends any other way (a pilot's mode change,
        a disarm): the service does not ask for OFFBOARD over someone else's decision.
        """
        fl = self.link.flavour
        assert fl is not None and fl.takeoff_mode is not None
        loop = asyncio.get_running_loop()
        deadline = loop.time() + TAKEOFF_TIMEOUT_S
        seen_takeoff = False
        while True:
            remaining_s = deadline - loop.time()
            if remaining_s <= 0.0:
                raise MissionError(
                    f"the take-off did not end in {fl.hold_mode} within {TAKEOFF_TIMEOUT_S:g} s "
                    f"(mode {self._logic().mode or '-'})"
                )
            try:
                hb = await self.link.wait_for(Heartbeat, timeout_s=remaining_s)
            except TimeoutError:
                continue
            mode = fl.mode_name(hb.custom_mode)
            if mode == fl.takeoff_mode and hb.armed:
                seen_takeoff = True
                continue
            if not seen_takeoff:
                continue  # sent before the take-off began
            lp = self.link.latest(LocalPosition)
            if mode == fl.hold_mode and hb.armed:
                if lp is not None and lp.pos_ned_m[2] <= reached_z_ned_m:
                    self._event("takeoff_done", f"{fl.takeoff_mode} ended in {mode}")
                    return
                continue
            why = "disarmed" if not hb.armed else f"mode {mode}"
            raise MissionError(
                f"the take-off ended otherwise ({why}): not requesting {fl.control_mode}"
            )

    async def _request_control(self) -> None:
        """Ask for the control mode; on PX4 after a setpoint stream of ``setpoint_lead_s``."""
        fl = self.link.flavour
        assert fl is not None
        try:
            if fl.setpoint_lead_s > 0.0:
                await self._prestream(fl.setpoint_lead_s)
            try:
                await self.link.set_mode(fl.control_mode)
            except MissionError as exc:
                if fl.setpoint_lead_s <= 0.0:
                    raise
                raise MissionError(
                    f"{exc} (PX4 takes {fl.control_mode} only from a setpoint stream of at least "
                    f"2 Hz; the service streamed {fl.setpoint_lead_s:g} s before asking)"
                ) from None
        finally:
            self.prestream = False

    async def _prestream(self, lead_s: float) -> None:
        """PX4: a setpoint stream must run before OFFBOARD is accepted (COM_OF_LOSS_T). Its
        setpoints hold the vehicle's own heading, so the stream starts only once an ATTITUDE
        has said what it is (at most ``PRESTREAM_ATTITUDE_S``): a hold setpoint before that
        would turn the vehicle north.

        Raises
        ------
        MissionError
            No ATTITUDE within ``PRESTREAM_ATTITUDE_S``.
        """
        if self.link.latest(Attitude) is None:
            try:
                att = await self.link.wait_for(Attitude, timeout_s=PRESTREAM_ATTITUDE_S)
            except TimeoutError:
                raise MissionError(
                    f"no ATTITUDE within {PRESTREAM_ATTITUDE_S:g} s: the setpoint stream before "
                    f"OFFBOARD holds the vehicle's heading, which is unknown"
                ) from None
            self._logic().on_attitude(att.yaw_rad)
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

    def _publish_state(self, lp: LocalPosition) -> None:
        """Publish ``lp`` as ``state`` and refresh the status (the loop says when: at
        ``telemetry_rate_hz`` of *vehicle* time)."""
        t_s = lp.time_boot_ms / 1000.0
        logic = self._logic()
        self.tel.publish_state(
            state_payload(t_s, lp, self.last_attitude, logic.mode, logic.armed, str(logic.phase))
        )
        # The status queryable follows the same clock: refreshed only on the telemetry task's
        # wall-clock period, it lagged a sped-up SITL by seconds of vehicle time.
        self.tel.set_status(self._status())

    def _publish_guidance(self, lp: LocalPosition) -> None:
        out = self._logic().last_output
        if out is None:
            return
        self.tel.publish_guidance(guidance_payload(lp.time_boot_ms / 1000.0, out))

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
        return status_payload(
            self._now(),
            self._logic(),
            link_age_s=self.link.latest_age_s(LocalPosition),
            heartbeat_age_s=self.link.latest_age_s(Heartbeat),
            method=self.params.method,
            path=self.path.name,
            setpoints_sent=self.sent,
            config_digest=self.config_digest,
        )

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
            self.tel.publish_event(event_payload(t_s, ev.t_s, ev.event, ev.detail))

    def _event(self, name: str, detail: str) -> None:
        self._logic().events.append(Event(self._now(), name, detail))
        self._flush_events()

    async def _shutdown(self, loop: ServiceLoop) -> None:
        """Brake and hand over to the hold mode if the service was flying."""
        logic = self.logic
        if logic is None:
            return
        # Only while the vehicle is still ours: armed in GUIDED/OFFBOARD and either flying the
        # path or in the take-off this service commanded. Never after a pilot took it back.
        if logic.phase == Phase.DONE or not logic.in_control_mode:
            return
        if not (logic.streaming or self.owns_flight):
            return
        fl = self.link.flavour
        if fl is None:
            return
        if self.opts.stop_handover == "request":
            self._event("shutdown", f"braking; {fl.hold_mode} requested (the simulator stops too)")
        else:
            self._event("shutdown", f"braking; handing over to {fl.hold_mode}")
        base = loop.sent
        await loop.brake_and_hand_over(logic.hold_setpoint().yaw_rad, self.opts.stop_handover)
        self.sent += loop.sent - base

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


class _PathStep(Step):
    """The path flight on the service's loop: ``MissionLogic`` decides, ``PathService``
    publishes."""

    def __init__(self, svc: PathService, loop: ServiceLoop) -> None:
        self.svc = svc
        self.loop = loop
        self.logic = svc._logic()
        self.base = loop.sent
        self.next_progress_s = 0.0

    def on_message(self, now_s: float, msg: Message) -> None:
        if isinstance(msg, Heartbeat):
            self.logic.on_heartbeat(now_s, msg)
        elif isinstance(msg, ExtendedSysState):
            self.logic.on_extended_sys_state(msg)
        elif isinstance(msg, Attitude):
            self.svc.last_attitude = msg
            self.logic.on_attitude(msg.yaw_rad)
        elif isinstance(msg, AutopilotReboot):
            self.logic.on_reboot(now_s, msg.reason)

    def on_position(self, now_s: float, lp: LocalPosition) -> Setpoint | None:
        svc = self.svc
        svc.last_position = lp
        sp = self.logic.on_position(now_s, lp)
        # --- progress (service.progress): saved on a segment change ---
        if svc.opts.tracker is not None:
            svc.opts.tracker.on_flight(self.logic, lp.time_boot_ms)
        sp = self._commanded(now_s) or sp
        t_sim = lp.time_boot_ms / 1000.0
        if svc.opts.progress is not None and t_sim >= self.next_progress_s:
            self.next_progress_s = t_sim + 2.0
            svc.opts.progress(svc._progress_line(lp))
        return sp

    def publish(self, now_s: float, lp: LocalPosition, sp: Setpoint | None) -> None:
        self.svc._publish_state(lp)
        # Guidance diagnostics ride with the state, at telemetry_rate_hz of vehicle time:
        # every step would double the telemetry's cost for a ground station that redraws at
        # a few hertz.
        if sp is not None and not sp.brake:
            self.svc._publish_guidance(lp)

    def on_tick(self, now_s: float) -> Setpoint | None:
        sp = self.logic.on_tick(now_s)
        if sp is None and self.svc.prestream:
            sp = self.logic.hold_setpoint()
        return self._commanded(now_s) or sp

    def _commanded(self, now_s: float) -> Setpoint | None:
        """A ground station's commands that arrived (``service.commands``), applied here, on
        the loop: the setpoint one asks for (an abort's brake), the hold mode requested
        without waiting (a pilot's mode change still wins: nothing asks for GUIDED), a new
        path flown from now on."""
        svc = self.svc
        commands = svc.commands
        if commands is None:
            return None
        act = commands.apply(self.logic, now_s)
        fl = svc.link.flavour
        if act.hold_mode and fl is not None:
            with contextlib.suppress(LinkError, ValueError):
                request_mode(svc.link, fl, fl.hold_mode)
        if act.path is not None and act.params is not None:
            svc.path, svc.params = act.path, act.params
            svc.tel.set_plan(
                plan_payload(act.path, svc.conductors, svc.cfg.vehicle_id, self.loop.vehicle_s())
            )
            # The saved progress is of the path the service was started with: a restart
            # must not resume the new path's segment on it.
            if svc.opts.tracker is not None:
                svc.opts.tracker.complete()
        return act.setpoint

    def after(self, now_s: float) -> None:
        svc = self.svc
        svc.sent = self.loop.sent - self.base
        svc._flush_events()
        logic = self.logic
        if not svc.done.is_set() and (
            logic.phase == Phase.DONE or (svc.opts.end_on_hold and logic.phase == Phase.HOLD)
        ):
            svc.done.set()

    def done(self) -> bool:
        return self.svc.stop.is_set()
