"""The pieces of the service's one loop that are pure, and the rules it applies in every phase.

The vehicle clock between positions, a phase's deadline with no position, the stale-telemetry
rule, the watchdog period from ``WATCHDOG_USEC``, the heading of a brake before guidance has
one, the walk commanded again after a stop, the cycle's line step failing a phase whose
deadline passes while no position comes, and its refresh of the wheel command while walking
(its times given, no clock read).
"""

from __future__ import annotations

import asyncio
import math
from dataclasses import replace
from pathlib import Path
from typing import Any

import pytest

from fplir_companion.files.config import CompanionConfig, load_config
from fplir_companion.guidance.params import for_vehicle, method_params
from fplir_companion.guidance.path import WaypointPath
from fplir_companion.mavlink import constants as c
from fplir_companion.mavlink.flavour import ARDUPILOT, PX4, Flavour
from fplir_companion.mavlink.messages import (
    Attitude,
    ExtendedSysState,
    LocalPosition,
    Message,
    StatusText,
)
from fplir_companion.mission.cycle import CycleParams, CyclePhase, WorkCycle
from fplir_companion.mission.logic import MissionLogic, Phase
from fplir_companion.mission.plan import PlannedWalk
from fplir_companion.mission.stale import StaleWatch
from fplir_companion.mission.wheels import (
    WALK_DEADMAN_S,
    WALK_REFRESH_S,
    deadman_text,
    walk_pwm_us,
)
from fplir_companion.service import cycle_runner
from fplir_companion.service.clock import PhaseDeadline, VehicleClock
from fplir_companion.service.contracts import ServiceOptions
from fplir_companion.service.loop import WATCHDOG_PERIOD_S, watchdog_period_s
from fplir_companion.service.planning import plan_mission_file
from fplir_companion.telemetry.publisher import NullTelemetry
from tests.unit.autopilot_messages import heartbeat

SHORT = Path(__file__).parents[1] / "integration" / "data" / "short-cycle.toml"


def test_vehicle_time_runs_on_between_positions() -> None:
    clock = VehicleClock()
    assert math.isnan(clock.now_s(5.0))
    clock.position(120.0, 10.0)
    assert clock.now_s(10.0) == 120.0
    assert clock.now_s(13.5) == pytest.approx(123.5)
    # A service time before the arrival (never, monotonic) does not run the clock backwards.
    assert clock.now_s(9.0) == 120.0


def test_a_phase_deadline_expires_without_a_position() -> None:
    clock = VehicleClock()
    clock.position(50.0, 0.0)
    deadline = PhaseDeadline()
    assert not deadline.expired((1, "LAND"), clock.now_s(0.0), 30.0)  # starts the bound
    assert not deadline.expired((1, "LAND"), clock.now_s(29.9), 30.0)
    # No position since: the vehicle time is carried on by the service's clock.
    assert deadline.expired((1, "LAND"), clock.now_s(30.1), 30.0)
    # A new phase restarts it; no vehicle time at all never expires.
    assert not deadline.expired((2, "ON_LINE"), clock.now_s(30.1), 30.0)
    assert not PhaseDeadline().expired((1, "LAND"), math.nan, 0.0)


def test_stale_begins_after_the_timeout_and_ends_with_a_position() -> None:
    watch = StaleWatch(0.5)
    assert watch.check(0.0)  # no position ever: stale
    assert watch.fresh(0.0)  # the first position ends it
    assert not watch.check(0.5)
    assert watch.age_s(0.5) == 0.5
    assert watch.check(0.51)
    assert watch.stale and watch.fresh(0.6)
    assert not watch.stale


@pytest.mark.parametrize(
    ("interval_s", "period_s"),
    [(None, WATCHDOG_PERIOD_S), (2.0, WATCHDOG_PERIOD_S), (0.3, 0.15), (0.0, WATCHDOG_PERIOD_S)],
)
def test_the_watchdog_period_is_half_of_watchdog_usec_at_most_the_loop_s(
    interval_s: float | None, period_s: float
) -> None:
    assert watchdog_period_s(interval_s) == pytest.approx(period_s)


def test_a_brake_before_the_hand_over_keeps_the_attitude_s_heading() -> None:
    cfg = CompanionConfig()
    path = WaypointPath("p", ((0.0, 0.0, -2.0), (3.0, 0.0, -2.0)), speed_m_s=0.5)
    logic = MissionLogic(
        path, for_vehicle(method_params("improved", 0.5)), cfg.safety, ARDUPILOT.in_control
    )
    assert logic.hold_setpoint().yaw_rad == 0.0
    logic.on_heartbeat(0.0, heartbeat(c.COPTER_MODE_GUIDED, armed=False))
    assert logic.phase == Phase.WAIT_HANDOVER
    logic.on_attitude(1.2)
    assert logic.hold_setpoint().yaw_rad == 1.2
    logic.on_attitude(math.nan)  # a broken ATTITUDE keeps the last good one
    assert logic.hold_setpoint().yaw_rad == 1.2


def test_after_a_stop_the_next_position_commands_the_walk_again() -> None:
    cfg = load_config("config/companion.toml")
    mission, steps = plan_mission_file(cfg, SHORT)
    cycle = WorkCycle(steps, {x.name: x for x in mission.obstacles.conductors})
    walk = next(s for s in steps if isinstance(s, PlannedWalk))
    cycle.index = steps.index(walk)
    cycle.phase = CyclePhase.WALK
    conductor = cycle.conductors[walk.conductor]
    from fplir_companion.guidance.conductors import point_along

    wheel, _ = point_along(conductor, walk.from_m + 1.0)
    pos = (wheel[0], wheel[1], wheel[2] + CycleParams().wheel_offset_m)
    args = (pos, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), c.MAV_LANDED_STATE_ON_GROUND, False)
    first = cycle.on_state(1.0, *args)
    assert [x.kind for x in first.commands] == ["walk"] and first.commands[0].value > 0.0
    assert cycle.on_state(1.05, *args).commands == ()  # unchanged: not sent again
    cycle.motion_stopped()
    again = cycle.on_state(4.0, *args)
    assert [x.kind for x in again.commands] == ["walk"]
    assert again.commands[0].value == pytest.approx(first.commands[0].value)


# --- the cycle's line step, its times given --------------------------------------------------


class _Link:
    """What the cycle's loop asks of a link before anything is sent; no socket."""

    url = "udpin:127.0.0.1:0"
    target_sysid = 1
    target_compid = 1

    def __init__(self, flavour: Flavour = ARDUPILOT) -> None:
        self.flavour = flavour
        self.latest_msgs: dict[type[Any], Any] = {}
        self.sent: list[Any] = []

    def subscribe(self, maxsize: int = 0) -> asyncio.Queue[Message]:
        return asyncio.Queue()

    def unsubscribe(self, q: asyncio.Queue[Message]) -> None:
        pass

    def latest(self, kind: type[Any]) -> Any:
        return self.latest_msgs.get(kind)

    def send_setpoint(self, vel: Any, yaw: float, accel: Any = None) -> None:
        self.sent.append(("setpoint", tuple(vel), yaw))

    def send_message(self, msg: Any) -> None:
        if msg.get_type() == "RC_CHANNELS_OVERRIDE":
            chans = tuple(getattr(msg, f"chan{i}_raw") for i in range(1, 19))
            self.sent.append(("rc", msg.target_system, msg.target_component, chans))
        else:
            self.sent.append(("command", msg.command, msg.param1))


def _wheels(flavour: Flavour, cmd: float, channel: int = 9) -> tuple[Any, ...]:
    """What ``_Link`` records of wheel command ``cmd``: on ArduPilot an RC override of
    ``channel`` alone (chan1..8 UINT16_MAX, the rest 0: left as they are), its pulse
    1500 + 400 cmd µs; on PX4 MAV_CMD_DO_SET_ACTUATOR, param1 the command."""
    if flavour is PX4:
        return ("command", c.MAV_CMD_DO_SET_ACTUATOR, cmd)
    chans = [65535] * 8 + [0] * 10
    chans[channel - 1] = round(1500 + 400 * cmd)
    return ("rc", 1, 1, tuple(chans))


class _Notifier:
    watchdog_interval_s: float | None = None

    def ready(self) -> None: ...
    def status(self, text: str) -> None: ...
    def watchdog(self) -> None: ...
    def extend_timeout(self, timeout_s: float) -> None: ...
    def stopping(self) -> None: ...


def _runner_in(
    phase: CyclePhase, flavour: Flavour = ARDUPILOT, channel: int = 9, link: _Link | None = None
) -> tuple[Any, _Link]:
    cfg = load_config("config/companion.toml")
    cfg = replace(cfg, mission=replace(cfg.mission, walk_rc_channel=channel))
    mission, steps = plan_mission_file(cfg, SHORT)
    link = link if link is not None else _Link(flavour)
    runner = cycle_runner._CycleRunner(
        cfg,
        steps,
        tuple(mission.obstacles.conductors),
        CycleParams(),
        link,  # type: ignore[arg-type]
        asyncio.Event(),
        NullTelemetry(),
        _Notifier(),
        ServiceOptions(),
    )
    cyc = runner.cycle
    while cyc.phase != phase:
        cyc.index += 1
        cyc._enter(0.0)
    return runner, link


def test_a_line_phase_fails_at_its_deadline_with_no_position() -> None:
    runner, _link = _runner_in(CyclePhase.LAND)
    loop = runner.loop
    loop.clock.position(100.0, 0.0)  # the flight's last position, at service time 0
    step = cycle_runner._LineStep(runner)
    assert step.on_tick(0.1) is None  # starts the phase's bound
    assert runner.cycle.phase == CyclePhase.LAND
    # Nothing since: the service's clock carries the vehicle's past the landing's budget.
    loop._t0 -= cycle_runner.LAND_BUDGET_S + 1.0
    step.on_tick(cycle_runner.LAND_BUDGET_S + 1.0)
    assert runner.cycle.phase == CyclePhase.FAILED
    assert runner.cycle.failure.startswith("LAND of leg[1]")
    assert runner.cycle.failure.endswith("not done in time")
    assert step.done()
    loop.close()


@pytest.mark.parametrize(("flavour", "channel"), [(ARDUPILOT, 9), (ARDUPILOT, 13), (PX4, 9)])
def test_stale_positions_on_a_walk_stop_the_wheels_and_a_landing_s_descent(
    flavour: Flavour, channel: int
) -> None:
    runner, link = _runner_in(CyclePhase.WALK, flavour, channel)
    step = cycle_runner._LineStep(runner)
    runner.loop.clock.position(10.0, 0.0)
    timeout_s = runner.cfg.safety.telemetry_timeout_s
    assert step.on_tick(timeout_s) is None  # not yet stale, nothing to repeat
    assert link.sent == []
    assert step.on_tick(timeout_s + 0.01) is None  # stale: the wheels stopped, no setpoint
    stop_msg = _wheels(flavour, 0.0, channel)
    assert link.sent == [stop_msg]
    if flavour is ARDUPILOT:  # neutral, on the configured channel only
        assert stop_msg[3][channel - 1] == 1500
    step.on_tick(timeout_s + 0.5)  # not again within WHEELS_REPEAT_S
    step.on_tick(timeout_s + 0.01 + cycle_runner.WHEELS_REPEAT_S)
    assert link.sent.count(stop_msg) == 2
    events = [e["event"] for e in runner.events]
    assert events.count("telemetry_stale") == 1
    # A position arrives while a command waits for its ACK (not stepped): fresh all the same.
    runner.loop.clock.position(13.0, timeout_s + 2.0)
    assert step.on_tick(timeout_s + 2.01) is None
    events = [e["event"] for e in runner.events]
    assert events.count("telemetry_fresh") == 1 and not step.stale.stale
    runner.loop.close()

    runner, link = _runner_in(CyclePhase.LAND)
    step = cycle_runner._LineStep(runner)
    link.latest_msgs[Attitude] = Attitude(0, 0.0, 0.0, 0.3, (0.0, 0.0, 0.0))
    link.latest_msgs[ExtendedSysState] = ExtendedSysState(0, c.MAV_LANDED_STATE_IN_AIR)
    link.latest_msgs[type(heartbeat())] = heartbeat()
    lp = LocalPosition(10_000, (20.0, 5.0, -6.0), (0.0, 0.0, 0.0))
    runner.loop.clock.position(10.0, 0.0)  # what the loop does as the position arrives
    sp = step.on_position(0.0, lp)
    assert sp is not None and sp != (0.0, 0.0, 0.0)
    assert step.on_tick(0.1) == step.on_tick(0.15)  # a repeat while fresh
    brake = step.on_tick(timeout_s + 0.01)
    assert brake is not None and brake.brake and brake.vel_ned_m_s == (0.0, 0.0, 0.0)
    assert brake.yaw_rad == sp.yaw_rad
    runner.loop.close()


@pytest.mark.parametrize(("flavour", "channel"), [(ARDUPILOT, 9), (ARDUPILOT, 16), (PX4, 9)])
def test_walking_refreshes_the_wheel_command_and_never_while_stale_or_stopped(
    flavour: Flavour, channel: int
) -> None:
    walk_msg = _wheels(flavour, 0.6, channel)
    stop_msg = _wheels(flavour, 0.0, channel)
    if flavour is ARDUPILOT:
        assert walk_msg[3][channel - 1] == walk_pwm_us(0.6) == 1740
    runner, link = _runner_in(CyclePhase.WALK, flavour, channel)
    loop = runner.loop
    loop.clock.position(10.0, loop.now_s())  # vehicle time 10 s now
    step = cycle_runner._LineStep(runner)
    loop.wheels_commanded(0.6)  # the walk's command goes out (its ACK waited for elsewhere)
    step.after(0.0)
    assert link.sent == []  # the first refresh is due WALK_REFRESH_S after it
    loop._t0 -= WALK_REFRESH_S  # the vehicle clock carried 0.1 s on
    step.after(0.0)
    step.after(0.0)
    assert link.sent == [walk_msg]  # once, unacknowledged
    loop._t0 -= 3.0 * WALK_REFRESH_S  # a late wake-up: one refresh, not three
    step.after(0.0)
    step.after(0.0)
    assert link.sent == [walk_msg, walk_msg] and loop.wheels.sent == 2
    # Stale positions: the wheels commanded to 0 and nothing refreshed after it, fresh or not.
    timeout_s = runner.cfg.safety.telemetry_timeout_s
    loop._t0 -= timeout_s + 0.1
    now = loop.now_s()
    step.after(now)  # past the timeout, before the tick notices it: not refreshed either
    assert link.sent == [walk_msg, walk_msg]
    assert step.on_tick(now) is None and step.stale.stale
    step.after(now)
    assert link.sent[-1] == stop_msg
    loop.clock.position(12.0, loop.now_s())
    step.on_tick(loop.now_s())
    assert not step.stale.stale
    loop._t0 -= 2.0 * WALK_REFRESH_S  # fresh: a refresh would be due, but nothing is in force
    step.after(loop.now_s())
    assert link.sent.count(walk_msg) == 2 and link.sent[-1] == stop_msg
    # The walk commanded again (fresh positions): refreshed again; a halt stops that.
    loop.clock.position(12.2, loop.now_s())
    step.on_tick(loop.now_s())
    loop.wheels_commanded(0.6)
    loop._t0 -= WALK_REFRESH_S
    step.after(loop.now_s())
    assert link.sent[-1] == walk_msg and link.sent.count(walk_msg) == 3
    runner.halt.set()
    loop._t0 -= WALK_REFRESH_S
    step.after(loop.now_s())
    assert link.sent.count(walk_msg) == 3
    assert loop.wheels.sent == 3
    loop.close()


def test_a_deadman_statustext_is_an_event() -> None:
    runner, _link = _runner_in(CyclePhase.WALK)
    runner._watch_message(StatusText(4, deadman_text(WALK_DEADMAN_S), 0, 0))
    walk_events = [e for e in runner.events if e["event"] == "walk_deadman"]
    assert [e["detail"] for e in walk_events] == ["walk deadman: no command for 0.30 s, braked"]
    assert runner.cycle.phase == CyclePhase.WALK  # not a collision: nothing else changes
    runner.loop.close()


class _CommandLink(_Link):
    """``_Link`` that also answers COMMAND_LONG: accepted, or refused with ``refuse``."""

    def __init__(self, flavour: Flavour, refuse: str = "") -> None:
        super().__init__(flavour)
        self.refuse = refuse
        self.commands: list[tuple[int, tuple[float, ...]]] = []

    async def command_long(self, command: int, params: Any = (), **kwargs: Any) -> None:
        self.commands.append((command, tuple(params)))
        if self.refuse:
            from fplir_companion.errors import MissionError

            raise MissionError(f"{kwargs.get('name')} refused by the autopilot: {self.refuse}")


@pytest.mark.parametrize("flavour", [ARDUPILOT, PX4])
def test_the_cycle_s_walk_goes_the_autopilot_s_way_and_is_the_command_refreshed(
    flavour: Flavour,
) -> None:
    from fplir_companion.mission.cycle import Command

    link = _CommandLink(flavour)
    runner, _ = _runner_in(CyclePhase.WALK, flavour, 11, link)
    runner.loop.clock.position(10.0, runner.loop.now_s())
    assert asyncio.run(runner._command(Command("walk", 0.8), 10.0))
    if flavour is ARDUPILOT:
        # No acknowledgement exists: sent at once, on walk_rc_channel, counted accepted.
        assert link.sent == [_wheels(ARDUPILOT, 0.8, 11)] and link.commands == []
        assert link.sent[0][3][10] == 1820
    else:
        assert link.sent == [] and link.commands == [(c.MAV_CMD_DO_SET_ACTUATOR, (0.8,))]
    assert runner.loop.wheels.cmd == 0.8 and runner.cycle.phase == CyclePhase.WALK
    runner.loop.close()


def test_a_refused_walk_fails_the_cycle_on_px4() -> None:
    from fplir_companion.mission.cycle import Command

    link = _CommandLink(PX4, refuse="DENIED")
    runner, _ = _runner_in(CyclePhase.WALK, PX4, link=link)
    assert not asyncio.run(runner._command(Command("walk", 0.5), 10.0))
    assert runner.cycle.phase == CyclePhase.FAILED
    assert "walk +0.500 refused by the autopilot: DENIED" in runner.cycle.failure
    runner.loop.close()
