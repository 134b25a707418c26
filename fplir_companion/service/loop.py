"""The service's one control loop: every phase of a run flies on it (the path flight through
``MissionLogic``, the work cycle's landing, on the line, walking and lift-off through
``WorkCycle``, and the waits between them), the phase's own decisions a ``Step``.

One ``ServiceLoop`` per run (``run_service``, ``run_cycle``), over one link and one
subscription. What it does, once, for every phase:

- **Draining**: messages are taken in batches (all that queued while the loop was busy); in
  arrival order, except that only the newest LOCAL_POSITION_NED is stepped: when the loop fell
  behind (a loaded computer), acting on stale positions only adds lag. STATUSTEXT is logged
  and shown to the run's watcher (the cycle's collision rule).
- **The vehicle clock** (``service.clock``): ``time_boot_ms`` of the latest position, carried
  between positions by the service's own clock, so a phase deadline expires with no position.
- **The setpoint rate**: when no position brought a setpoint for a setpoint period, the step
  is ticked (``Step.on_tick``): it repeats its last setpoint, or brakes on stale telemetry
  (``mission.stale``), so the autopilot's own stream watch never starves.
- **The state rate** (``service.payloads.state_due``): the ``state`` goes out at
  ``telemetry_rate_hz`` of vehicle time, clocked by the positions.
- **The watchdog**: ``WATCHDOG=1`` from this loop, every ``watchdog_period_s`` (at most
  ``WATCHDOG_PERIOD_S``, at least twice per ``WATCHDOG_USEC``), so a stalled loop stops the
  pings; a command waited for (an ACK) runs beside the loop (``during``, ``Step.work``),
  never instead of it. While the autopilot's first HEARTBEAT is awaited
  (``wait_autopilot``) the pings go on, with ``EXTEND_TIMEOUT_USEC`` (systemd arms its
  watchdog only after READY=1), and READY=1 goes out once per run (``ready``).
- **The send path** (``send``): one non-blocking setpoint, counted; a non-finite one is logged
  and never reaches the autopilot.
- **The wheels** (``stop_wheels``, ``wheels_commanded``, ``refresh_wheels``): the robot's
  motor controller brakes a wheel command that is not refreshed within ``WALK_DEADMAN_S``
  (``mission.wheels``), so the command in force goes out again every ``WALK_REFRESH_S`` of
  vehicle time while the step asks for it, without waiting; a stop is never refreshed. Each
  goes the way the autopilot walks (``walk``: ``service.walk_output``; an RC override on
  ArduPilot, DO_SET_ACTUATOR on PX4).
- **Brake and hand-over** (``brake_and_hand_over``): at a stop or a failure, the wheels braked
  (on the line), zero-velocity setpoints, then the hold mode (``service.link.hand_over``).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import time
from collections.abc import Awaitable, Callable, Coroutine
from typing import Any, Literal, TypeVar

from fplir_companion.errors import LinkError, NoHeartbeat
from fplir_companion.mavlink.connection import MavlinkLink
from fplir_companion.mavlink.messages import (
    Attitude,
    AutopilotReboot,
    Heartbeat,
    LocalPosition,
    Message,
    StatusText,
)
from fplir_companion.mission.logic import Setpoint
from fplir_companion.mission.wheels import WALK_RC_CHANNEL, WheelRefresh
from fplir_companion.service.clock import VehicleClock
from fplir_companion.service.contracts import Notifier
from fplir_companion.service.link import hand_over
from fplir_companion.service.payloads import state_due
from fplir_companion.service.walk_output import WalkOutput

log = logging.getLogger("fplir_companion.service.loop")

T = TypeVar("T")

#: Longest period of the systemd watchdog pings (s): well inside any sane WatchdogSec.
WATCHDOG_PERIOD_S = 0.25
#: While waiting for the autopilot's first HEARTBEAT, or while it is lost, a log line this often (s).
HEARTBEAT_LOG_PERIOD_S = 10.0
#: While waiting for the first HEARTBEAT, each ping extends systemd's start timeout this far (s):
#: a wait that stalls is killed this long after its last ping.
START_EXTEND_S = 5.0
#: Subscription depth: seconds of every stream at full rate (the oldest are dropped when full).
QUEUE_SIZE = 4096


def watchdog_period_s(interval_s: float | None) -> float:
    """The ping period for a watchdog of ``interval_s`` (``WATCHDOG_USEC``; None: none): half
    of it, at most ``WATCHDOG_PERIOD_S``."""
    if interval_s is None or not math.isfinite(interval_s) or interval_s <= 0.0:
        return WATCHDOG_PERIOD_S
    return min(WATCHDOG_PERIOD_S, interval_s / 2.0)


class Step:
    """What a phase does with the loop's inputs; every hook does nothing unless overridden.

    The loop calls, per wake-up: ``on_message`` for every message but positions (in arrival
    order), ``on_position`` with the newest position (unless ``work`` is running), ``publish``
    when the state is due, ``on_tick`` when no setpoint went out for a setpoint period, and
    ``after``; it ends when ``done`` is true.
    """

    def on_message(self, now_s: float, msg: Message) -> None:
        """A message other than LOCAL_POSITION_NED (HEARTBEAT, ATTITUDE, ...)."""

    def on_position(self, now_s: float, lp: LocalPosition) -> Setpoint | None:
        """The newest position: the setpoint to send now, or None."""
        return None

    def restep(self) -> bool:
        """Whether to step the latest position again although no new one came (a new
        landed state is acted on at once)."""
        return False

    def work(self) -> Coroutine[Any, Any, None] | None:
        """Commands to run beside the loop before the next position is stepped (their
        acknowledgements awaited there, the loop and its pings going on meanwhile)."""
        return None

    def publish(self, now_s: float, lp: LocalPosition, sp: Setpoint | None) -> None:
        """The ``state`` of ``lp`` is due (``sp``: what this position answered)."""

    def on_tick(self, now_s: float) -> Setpoint | None:
        """No setpoint for a setpoint period: the one to send (a repeat, a brake), or None."""
        return None

    def after(self, now_s: float) -> None:
        """The end of a wake-up (events published, completion noted)."""

    def done(self) -> bool:
        """Whether the loop ends for this step."""
        return True


class _Wait(Step):
    """Between phases: the loop drains and pings while ``task`` runs."""

    def __init__(self, task: asyncio.Future[Any]) -> None:
        self.task = task

    def done(self) -> bool:
        return self.task.done()


class ServiceLoop:
    """The control loop of one run over ``link`` (module doc).

    Parameters
    ----------
    link:
        The MAVLink link; subscribed to at once, until ``close``.
    ntf:
        The systemd notifier.
    setpoint_rate_hz, telemetry_rate_hz:
        ``rates.setpoint_rate_hz`` and ``rates.telemetry_rate_hz``.
    watch:
        Called with every message (the cycle's collision rule reads STATUSTEXT).
    walk_rc_channel:
        ``[mission] walk_rc_channel``: the RC channel the wheels are overridden on (ArduPilot).
    """

    def __init__(
        self,
        link: MavlinkLink,
        ntf: Notifier,
        *,
        setpoint_rate_hz: float,
        telemetry_rate_hz: float,
        watch: Callable[[Message], None] | None = None,
        walk_rc_channel: int = WALK_RC_CHANNEL,
    ) -> None:
        self.link = link
        self.ntf = ntf
        self.watch = watch
        self.setpoint_period_s = 1.0 / setpoint_rate_hz
        self.state_period_s = 1.0 / telemetry_rate_hz
        self.watchdog_period_s = watchdog_period_s(ntf.watchdog_interval_s)
        self.clock = VehicleClock()
        self.attitude: Attitude | None = None
        self.position: LocalPosition | None = None
        self.sent = 0
        self._q = link.subscribe(maxsize=QUEUE_SIZE)
        self._t0 = time.monotonic()
        self._last_sent = -math.inf
        self._last_tick = -math.inf
        self._last_ping = -math.inf
        self._state_due_s: float | None = None
        self._ready = False
        #: The wheel command in force and when it is refreshed (``refresh_wheels``).
        self.wheels = WheelRefresh()
        #: How a wheel command reaches the walking motor on this autopilot.
        self.walk = WalkOutput(link, walk_rc_channel)

    def close(self) -> None:
        """Stop receiving (the link itself is the caller's)."""
        self.link.unsubscribe(self._q)

    # --- clocks --------------------------------------------------------------------------------

    def now_s(self) -> float:
        """The service's own clock (s since the loop started, monotonic)."""
        return time.monotonic() - self._t0

    def vehicle_s(self) -> float:
        """The vehicle time now (``service.clock``; NaN before the first position)."""
        return self.clock.now_s(self.now_s())

    # --- the loop ------------------------------------------------------------------------------

    async def run(self, step: Step) -> None:
        """Run ``step`` until it is done (module doc); an error of its work is raised here."""
        q = self._q
        period_s = self.setpoint_period_s
        work: asyncio.Future[None] | None = None
        try:
            while not step.done():
                # Wake when the next tick is due, not a whole period after the last wake-up:
                # messages that arrive in between would otherwise push a tick up to two
                # periods after the last setpoint.
                wait_s = min(period_s, max(0.0, self._tick_due_s() - time.monotonic()))
                try:
                    # Not asyncio.wait_for: on Python 3.11 it swallows a cancellation that
                    # arrives as a message does, and this loop (never idle) then outlives the
                    # TaskGroup's cancel: a crashed sibling task or a cancelled service hangs.
                    async with asyncio.timeout(wait_s):
                        batch = [await q.get()]
                except TimeoutError:
                    batch = []
                while not q.empty():
                    batch.append(q.get_nowait())
                now = self.now_s()
                newest: LocalPosition | None = None
                for msg in batch:
                    if isinstance(msg, LocalPosition):
                        newest = msg
                        continue
                    if isinstance(msg, Attitude):
                        self.attitude = msg
                    elif isinstance(msg, AutopilotReboot):
                        # Its clock started again: no dt, rate or deadline across the reboot.
                        log.warning("autopilot rebooted (%s): its clock starts again", msg.reason)
                        self.clock = VehicleClock()
                        self._state_due_s = None
                    elif isinstance(msg, StatusText):
                        log.info("autopilot: %s", msg.text)
                    if self.watch is not None:
                        self.watch(msg)
                    step.on_message(now, msg)
                if newest is not None:
                    self.position = newest
                    self.clock.position(newest.time_boot_ms / 1000.0, now)
                if work is not None and work.done():
                    finished, work = work, None
                    finished.result()  # a refused command raises here, as itself
                sp: Setpoint | None = None
                stepped = newest
                if stepped is None and step.restep():
                    stepped = self.position
                if work is None and stepped is not None:
                    sp = step.on_position(now, stepped)
                    pending = step.work()
                    if pending is not None:
                        work = asyncio.ensure_future(pending)
                if newest is not None and self._state_is_due(newest):
                    step.publish(now, newest, sp)
                if sp is None and time.monotonic() >= self._tick_due_s():
                    self._last_tick = time.monotonic()
                    sp = step.on_tick(now)
                if sp is not None:
                    self.send(sp)
                self.ping()
                step.after(now)
        finally:
            if work is not None and not work.done():
                work.cancel()
                with contextlib.suppress(asyncio.CancelledError):
                    await work

    async def during(self, work: Awaitable[T]) -> T:
        """``work`` (a command and its acknowledgement), the loop draining and pinging beside
        it; its result, or its error."""
        task = asyncio.ensure_future(work)
        try:
            await self.run(_Wait(task))
        finally:
            if not task.done():
                task.cancel()
                with contextlib.suppress(asyncio.CancelledError):
                    await task
        return task.result()

    # --- the pieces ------------------------------------------------------------------------------

    def send(self, sp: Setpoint) -> bool:
        """Send one setpoint; whether it went out (a non-finite one is logged, never sent; a
        send error is counted by the link)."""
        stats = self.link.stats
        before = stats.setpoints_sent
        try:
            if sp.lean_rp_rad is not None:
                roll_rad, pitch_rad = sp.lean_rp_rad
                self.link.send_attitude_target(roll_rad, pitch_rad, sp.yaw_rad, -sp.vel_ned_m_s[2])
            else:
                self.link.send_setpoint(sp.vel_ned_m_s, sp.yaw_rad, sp.accel_ned_m_s2, sp.pos_ned_m)
        except ValueError as exc:  # non-finite: never reaches the autopilot
            log.error("setpoint refused: %s", exc)
            return False
        # The stream's clock runs on what was tried; ``sent`` counts what went out (a send
        # error is the link's, counted and logged there, never an end of the run).
        self._last_sent = time.monotonic()
        if stats.setpoints_sent == before:
            return False
        self.sent += 1
        return True

    def _tick_due_s(self) -> float:
        """When the step is next ticked (monotonic): a setpoint period after the last setpoint
        or the last tick, whichever is later."""
        return max(self._last_sent, self._last_tick) + self.setpoint_period_s

    def ping(self) -> None:
        """WATCHDOG=1 when one is due (from the loop itself: a stalled loop stops them)."""
        t = time.monotonic()
        if t - self._last_ping >= self.watchdog_period_s:
            self._last_ping = t
            self.ntf.watchdog()
            if not self._ready:
                self.ntf.extend_timeout(START_EXTEND_S)

    def ready(self) -> None:
        """READY=1, once per run: the autopilot link is up."""
        if not self._ready:
            self._ready = True
            self.ntf.ready()

    def _state_is_due(self, lp: LocalPosition) -> bool:
        due = state_due(self._state_due_s, lp.time_boot_ms / 1000.0, self.state_period_s)
        if due is None:
            return False
        self._state_due_s = due
        return True

    def stop_wheels(self) -> None:
        """Wheel command 0 (the wheels braked; ``walk``), sent once without waiting: it must
        go out when nothing comes back (a cut link) and never end the run. Nothing is
        refreshed after it (``wheels``) until the next wheel command."""
        self.wheels.braked()
        self.walk.send(0.0)

    def wheels_commanded(self, cmd: float) -> None:
        """Wheel command ``cmd`` is going out (by the caller, ``walk.command``): the command
        in force, refreshed from now on (``refresh_wheels``)."""
        self.wheels.commanded(cmd, self.vehicle_s())

    def refresh_wheels(self) -> bool:
        """The wheel command in force sent again when its refresh is due (the motor
        controller's deadman, ``mission.wheels``): without waiting for its acknowledgement,
        never blocking the loop. Whether one went out."""
        cmd = self.wheels.due(self.vehicle_s())
        if cmd is None:
            return False
        self.walk.send(cmd)
        return True

    async def brake_and_hand_over(
        self, yaw_rad: float, how: Literal["confirm", "request"], *, wheels: bool = False
    ) -> None:
        """At a stop or a failure: the wheels braked (``wheels``), three zero-velocity
        setpoints at ``yaw_rad``, then the hold mode as ``how`` says (``hand_over``, the loop
        pinging meanwhile); never raises for a link that is down."""
        if wheels:
            self.stop_wheels()
        brake = Setpoint((0.0, 0.0, 0.0), None, yaw_rad, brake=True)
        for _ in range(3):
            with contextlib.suppress(LinkError):
                self.send(brake)
        fl = self.link.flavour
        if fl is not None:
            await self.during(hand_over(self.link, fl, how))

    # --- waiting for the autopilot -----------------------------------------------------------

    async def wait_autopilot(self, stop: asyncio.Event, limit_s: float | None) -> Heartbeat | None:
        """The autopilot's first HEARTBEAT, however long it takes (or None when stopped).

        Logs every ``HEARTBEAT_LOG_PERIOD_S`` and pings the watchdog meanwhile (with the start
        timeout's extension before READY=1), so a flight controller that boots after the
        onboard computer finds the service waiting, not restarted into systemd's start limit.

        Raises
        ------
        NoHeartbeat
            ``limit_s`` passed without one.
        """
        link = self.link
        t0 = time.monotonic()
        next_log = t0 + HEARTBEAT_LOG_PERIOD_S
        self.ntf.status(f"waiting for the autopilot heartbeat on {link.url}")
        log.info("waiting for the autopilot heartbeat on %s", link.url)
        while not stop.is_set():
            self._last_ping = -math.inf  # every wait ping is due: the wait is the loop here
            self.ping()
            try:
                return await link.wait_heartbeat(timeout_s=self.watchdog_period_s)
            except NoHeartbeat:
                waited_s = time.monotonic() - t0
                if limit_s is not None and waited_s >= limit_s:
                    raise NoHeartbeat(
                        f"no HEARTBEAT from the autopilot on {link.url} within {limit_s:g} s"
                    ) from None
                if time.monotonic() >= next_log:
                    next_log += HEARTBEAT_LOG_PERIOD_S
                    log.info(
                        "waiting for the autopilot heartbeat on %s, %.0f s", link.url, waited_s
                    )
        return None
