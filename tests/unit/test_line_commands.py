"""Ground-station commands in the work cycle's line phases (``WorkCycle.on_abort``,
``on_pause``, ``on_resume``, ``on_path``; ``mission.pause.LinePause``), and the service's side
(``ServiceCommands.apply_line``) through a real command desk.

The short mission's steps over the shipped two-spans line: land on A1 at 20 m (heading north,
0 rad), walk to 23 m at 0.5 m/s (a wheel command of 1 at the SITL's 0.5 m/s), lift off. Every
position is hand-placed: the CG 0.35 m below the wheels, level.
"""

from __future__ import annotations

import asyncio
import json
import math
import threading
from typing import Any

import pytest

from fplir_companion.files.config import CompanionConfig
from fplir_companion.guidance.conductors import point_along
from fplir_companion.guidance.vec import Vec3
from fplir_companion.mavlink.constants import (
    MAV_LANDED_STATE_IN_AIR,
    MAV_LANDED_STATE_ON_GROUND,
    MAV_LANDED_STATE_TAKEOFF,
)
from fplir_companion.mission.commands import request_body
from fplir_companion.mission.cycle import CycleParams, CyclePhase, WorkCycle
from fplir_companion.mission.pause import LinePause
from fplir_companion.mission.plan import PlannedLanding, PlannedLiftOff, PlannedWalk
from fplir_companion.service.commands import ServiceCommands
from tests.unit.test_cycle import SHORT, _plan

pytestmark = pytest.mark.timeout(20)

STILL: Vec3 = (0.0, 0.0, 0.0)
LEVEL_NORTH: Vec3 = (0.0, 0.0, 0.0)
WHEEL_M = 0.35


def _cycle(*types: type) -> WorkCycle:
    """A cycle of the short mission's steps of these types, in order."""
    full, _ = _plan(SHORT)
    steps = tuple(s for s in full.steps if isinstance(s, types))
    return WorkCycle(steps, full.conductors)


def _on_a1(cycle: WorkCycle, at_m: float) -> Vec3:
    """The CG of the robot hanging level on A1 with its wheels at ``at_m``."""
    q, _ = point_along(cycle.conductors["A1"], at_m)
    return (q[0], q[1], q[2] + WHEEL_M)


def _walk_cmds(cycle: WorkCycle, t_s: float, pos: Vec3) -> list[float]:
    out = cycle.on_state(t_s, pos, STILL, LEVEL_NORTH, MAV_LANDED_STATE_ON_GROUND, False)
    assert out.setpoint is None
    return [c.value for c in out.commands if c.kind == "walk"]


# --- the pause's clock ----------------------------------------------------------------------------


def test_the_pause_counts_its_vehicle_time_per_phase() -> None:
    p = LinePause()
    assert not p.paused and p.paused_s(100.0) == 0.0 and p.end(100.0) == 0.0
    p.start(10.0, "alice")
    p.start(12.0, "bob")  # already paused: the first one stands
    assert (p.paused, p.operator, p.paused_s(15.0)) == (True, "alice", 5.0)
    assert p.end(17.0) == 7.0
    assert (p.paused, p.operator, p.paused_s(20.0)) == (False, "", 7.0)
    p.start(30.0, "bob")
    assert p.paused_s(31.0) == 8.0
    # A new phase at 32 s: its paused time starts at 0, the pause holding it from then.
    p.new_phase(32.0)
    assert p.paused_s(35.0) == 3.0
    assert p.end(36.0) == 4.0 and p.paused_s(50.0) == 4.0
    p.new_phase(60.0)
    assert p.paused_s(70.0) == 0.0


# --- walking --------------------------------------------------------------------------------------


def test_a_paused_walk_stops_its_wheels_holds_and_goes_on_from_where_it_stood() -> None:
    cycle = _cycle(PlannedWalk)
    walk = cycle.steps[0]
    assert isinstance(walk, PlannedWalk) and cycle.phase == CyclePhase.WALK
    # 3 m to go at 0.5 m/s: the full wheel command (0.5 / 0.5).
    assert _walk_cmds(cycle, 10.0, _on_a1(cycle, 20.0)) == [1.0]
    assert _walk_cmds(cycle, 11.0, _on_a1(cycle, 20.5)) == []
    out = cycle.on_pause(11.05, "alice")
    assert out.ok and out.stop_wheels and out.setpoint is None and not out.ended
    assert out.detail == (
        "wheels stopped at 20.50 m on A1 (WALK of leg[2] walk A1 to 23 m) until resume"
    )
    # The next position sends the wheels' 0 (acknowledged), once; the walk does not end.
    assert _walk_cmds(cycle, 11.1, _on_a1(cycle, 20.55)) == [0.0]
    assert _walk_cmds(cycle, 40.0, _on_a1(cycle, 20.56)) == []
    assert cycle.phase == CyclePhase.WALK and cycle.results == []
    assert cycle.pause.paused_s(71.05) == pytest.approx(60.0)
    again = cycle.on_pause(50.0, "bob")
    assert again.ok and again.detail == "already paused by alice (WALK of leg[2] walk A1 to 23 m)"
    # 60 s later: on from where it stands, 2.44 m to go, the full command again.
    res = cycle.on_resume(71.05)
    assert (
        res.ok and res.detail == "going on with WALK of leg[2] walk A1 to 23 m after 60.0 s paused"
    )
    assert cycle.pause.paused_s(100.0) == pytest.approx(60.0)
    assert _walk_cmds(cycle, 71.1, _on_a1(cycle, 20.56)) == [1.0]
    # 0.3 m to go: 0.05 + 0.3 * 0.5 / 0.6 = 0.3 m/s, a command of 0.6.
    assert _walk_cmds(cycle, 75.0, _on_a1(cycle, 22.7)) == [pytest.approx(0.6)]
    assert _walk_cmds(cycle, 76.0, _on_a1(cycle, 23.0)) == [0.0]
    assert cycle.phase == CyclePhase.DONE
    assert [r.name for r in cycle.results] == ["walk_end_error_m"]
    events = [(e.event, e.detail) for e in cycle.take_events()]
    assert (
        "paused",
        "by alice in WALK of leg[2] walk A1 to 23 m: wheels stopped at 20.50 m on A1",
    ) in events
    assert ("unpaused", "going on with WALK of leg[2] walk A1 to 23 m after 60.0 s") in events


def test_resume_without_a_pause_and_a_path_on_the_line_are_refused_with_the_reason() -> None:
    cycle = _cycle(PlannedWalk)
    _walk_cmds(cycle, 10.0, _on_a1(cycle, 20.0))
    out = cycle.on_resume(10.1)
    assert (out.ok, out.detail) == (False, "not paused (WALK of leg[2] walk A1 to 23 m)")
    out = cycle.on_path(10.1)
    assert (out.ok, out.detail) == (
        False,
        "on the line (WALK of leg[2] walk A1 to 23 m): a new path is taken only in flight",
    )
    assert (out.setpoint, out.stop_wheels, out.ended) == (None, False, False)
    assert cycle.phase == CyclePhase.WALK


def test_an_abort_on_the_line_disarmed_stops_the_wheels_and_nothing_else() -> None:
    cycle = _cycle(PlannedWalk, PlannedLiftOff)
    _walk_cmds(cycle, 10.0, _on_a1(cycle, 20.0))
    out = cycle.on_abort(10.5, "alice")
    assert out.ok and out.stop_wheels and out.ended and out.setpoint is None
    assert out.detail == (
        "wheels stopped, standing on the line disarmed: no arming, no hold mode "
        "(WALK of leg[2] walk A1 to 23 m)"
    )
    assert cycle.phase == CyclePhase.FAILED
    assert (
        cycle.aborted
        == cycle.failure
        == "aborted by operator alice in WALK of leg[2] walk A1 to 23 m"
    )
    # Nothing after it: no wheel command, no arm, no take-off, whatever comes.
    assert _walk_cmds(cycle, 11.0, _on_a1(cycle, 20.2)) == []
    out2 = cycle.on_state(12.0, _on_a1(cycle, 20.2), STILL, LEVEL_NORTH, 1, False)
    assert out2.commands == () and out2.setpoint is None
    late = cycle.on_abort(12.0, "bob")
    assert (late.ok, late.detail) == (False, "not on the line (FAILED of leg[2] walk A1 to 23 m)")
    assert not cycle.on_pause(12.0, "bob").ok


# --- landing --------------------------------------------------------------------------------------


def _above(landing: PlannedLanding, height_m: float) -> Vec3:
    """The CG level above the landing point, its wheels ``height_m`` above the wire."""
    w = landing.landing_ned_m
    return (w[0], w[1], w[2] - height_m + WHEEL_M)


def test_a_paused_landing_holds_its_height_and_goes_on_descending_at_the_resume() -> None:
    cycle = _cycle(PlannedLanding)
    landing = cycle.steps[0]
    assert isinstance(landing, PlannedLanding) and landing.heading_rad == 0.0
    air = MAV_LANDED_STATE_IN_AIR
    pos = _above(landing, 1.0)
    out = cycle.on_state(10.0, pos, STILL, LEVEL_NORTH, air, True)
    assert out.setpoint is not None
    assert out.setpoint.vel_ned_m_s == pytest.approx((0.0, 0.0, 0.2))  # descending
    paused = cycle.on_pause(10.05, "alice")
    assert paused.ok and not paused.stop_wheels and not paused.ended
    assert (
        paused.detail == "holding the height: no descent (LAND of leg[1] land_on_line A1 at "
        "20 m) until resume"
    )
    assert paused.setpoint is not None
    assert (paused.setpoint.vel_ned_m_s, paused.setpoint.yaw_rad) == ((0.0, 0.0, 0.0), 0.0)
    # The height at the pause held: where it is, 0; 5 cm lower, back up at 1/s of the error.
    out = cycle.on_state(10.1, pos, STILL, LEVEL_NORTH, air, True)
    assert out.setpoint is not None and out.setpoint.vel_ned_m_s == pytest.approx(STILL)
    lower = (pos[0], pos[1], pos[2] + 0.05)
    out = cycle.on_state(10.2, lower, STILL, LEVEL_NORTH, air, True)
    assert out.setpoint is not None
    assert out.setpoint.vel_ned_m_s == pytest.approx((0.0, 0.0, -0.05))
    # At most the slow descent's 0.1 m/s back up.
    out = cycle.on_state(10.3, (pos[0], pos[1], pos[2] + 0.5), STILL, LEVEL_NORTH, air, True)
    assert out.setpoint is not None and out.setpoint.vel_ned_m_s[2] == pytest.approx(-0.1)
    assert cycle.results == []
    assert cycle.on_resume(20.0).ok
    out = cycle.on_state(20.05, pos, STILL, LEVEL_NORTH, air, True)
    assert out.setpoint is not None and out.setpoint.vel_ned_m_s[2] == pytest.approx(0.2)


def test_an_abort_in_a_landing_brakes_at_its_heading_then_the_hold_mode() -> None:
    cycle = _cycle(PlannedLanding, PlannedWalk)
    landing = cycle.steps[0]
    assert isinstance(landing, PlannedLanding)
    cycle.on_state(10.0, _above(landing, 1.0), STILL, LEVEL_NORTH, MAV_LANDED_STATE_IN_AIR, True)
    out = cycle.on_abort(10.05, "ops")
    assert out.ok and out.ended and out.stop_wheels
    assert out.setpoint is not None
    assert (out.setpoint.vel_ned_m_s, out.setpoint.yaw_rad) == ((0.0, 0.0, 0.0), 0.0)
    assert out.detail == (
        "braking (no descent, no climb), then the hold mode (LAND of leg[1] land_on_line A1 at 20 m)"
    )
    assert cycle.failure == "aborted by operator ops in LAND of leg[1] land_on_line A1 at 20 m"
    # Nothing descends after it.
    after = cycle.on_state(
        10.1, _above(landing, 1.0), STILL, LEVEL_NORTH, MAV_LANDED_STATE_IN_AIR, True
    )
    assert after.setpoint is None and after.commands == ()


def test_a_pause_on_the_line_keeps_the_robot_there_until_the_resume() -> None:
    cycle = _cycle(PlannedLanding, PlannedWalk)
    landing = cycle.steps[0]
    assert isinstance(landing, PlannedLanding)
    ground = MAV_LANDED_STATE_ON_GROUND
    on_wire = _above(landing, 0.0)
    cycle.on_state(10.0, on_wire, STILL, LEVEL_NORTH, MAV_LANDED_STATE_IN_AIR, True)  # touchdown
    out = cycle.on_pause(10.05, "alice")
    assert out.ok and out.detail.startswith("touched down: the disarm goes on")
    # The landing's rest goes on: the disarm, then ON_LINE, where the pause holds the cycle.
    out = cycle.on_state(10.1, on_wire, STILL, LEVEL_NORTH, ground, True)
    assert [c.kind for c in out.commands] == ["disarm"]
    cycle.on_state(10.5, on_wire, STILL, LEVEL_NORTH, ground, False)
    assert cycle.phase == CyclePhase.ON_LINE and cycle.pause.paused
    # Its paused time counts from ON_LINE's start (10.5 s), for ON_LINE's deadline.
    assert cycle.pause.paused_s(40.5) == pytest.approx(30.0)
    for t in (11.0, 30.0, 60.0):
        cycle.on_state(t, on_wire, STILL, LEVEL_NORTH, ground, False)
        assert cycle.phase == CyclePhase.ON_LINE
    assert cycle.on_resume(60.0).ok
    cycle.on_state(60.1, on_wire, STILL, LEVEL_NORTH, ground, False)
    assert cycle.phase == CyclePhase.WALK


# --- lift-off -------------------------------------------------------------------------------------


def test_a_paused_lift_off_arms_nothing_then_climbs_clear_of_the_conductor_before_holding() -> None:
    cycle = _cycle(PlannedLiftOff)
    lift = cycle.steps[0]
    assert isinstance(lift, PlannedLiftOff)
    p = CycleParams()
    ground, takeoff = MAV_LANDED_STATE_ON_GROUND, MAV_LANDED_STATE_TAKEOFF
    start = _on_a1(cycle, 23.0)
    assert cycle.on_pause(50.0, "alice").detail == (
        "on the line: no arming, no take-off (LIFT_OFF of leg[3] lift_off A1 at 23 m) until resume"
    )
    out = cycle.on_state(50.05, start, STILL, LEVEL_NORTH, ground, False)
    assert out.commands == () and out.setpoint is None
    assert cycle.on_resume(55.0).ok
    out = cycle.on_state(55.05, start, STILL, LEVEL_NORTH, ground, False)
    assert out.commands == ()  # resumed: standing still for lift_still_s first
    out = cycle.on_state(55.05 + p.lift_still_s, start, STILL, LEVEL_NORTH, ground, False)
    assert [c.kind for c in out.commands] == ["arm", "takeoff"]
    # Paused with the take-off commanded, the wire still in the slot: the climb goes on.
    out = cycle.on_pause(55.6, "alice")
    assert out.setpoint is None and "climbing until 1.5 m clear of the conductor" in out.detail
    out = cycle.on_state(55.7, start, STILL, LEVEL_NORTH, takeoff, True)
    assert out.setpoint is not None and out.setpoint.vel_ned_m_s[2] == pytest.approx(-p.climb_m_s)
    # 1.9 m up, the CG 1.55 m from the wire: clear, so the height there is held (not the
    # hover height, 2 m up).
    clear = (start[0], start[1], start[2] - 1.9)
    out = cycle.on_state(58.0, clear, STILL, LEVEL_NORTH, MAV_LANDED_STATE_IN_AIR, True)
    assert out.setpoint is not None and out.setpoint.vel_ned_m_s[2] == pytest.approx(0.0)
    sagged = (clear[0], clear[1], clear[2] + 0.1)
    out = cycle.on_state(58.1, sagged, STILL, LEVEL_NORTH, MAV_LANDED_STATE_IN_AIR, True)
    assert out.setpoint is not None
    assert out.setpoint.vel_ned_m_s[2] == pytest.approx(-0.1 * p.vertical_gain_1_s)
    assert cycle.phase == CyclePhase.LIFT_OFF
    # Resumed: the climb to the hover height.
    assert cycle.on_resume(60.0).ok
    out = cycle.on_state(60.1, clear, STILL, LEVEL_NORTH, MAV_LANDED_STATE_IN_AIR, True)
    assert out.setpoint is not None and out.setpoint.vel_ned_m_s[2] < -0.1


# --- the service's side: one desk, the same plumbing as in flight ---------------------------------


def test_line_commands_go_through_the_desk_answered_and_told_with_the_operator() -> None:
    cycle = _cycle(PlannedWalk)
    _walk_cmds(cycle, 10.0, _on_a1(cycle, 20.0))
    cycle.take_events()
    got = [{k: r[k] for k in ("ok", "detail")} for r in asyncio.run(_through_desk(cycle))]
    assert got[0] == {
        "ok": False,
        "detail": "on the line (WALK of leg[2] walk A1 to 23 m): a new path is taken only in flight",
    }
    assert got[1]["ok"] and got[1]["detail"].startswith("wheels stopped at 20.00 m on A1")
    assert got[2] == {
        "ok": True,
        "detail": "going on with WALK of leg[2] walk A1 to 23 m after 2.0 s paused",
    }
    commands = [e.detail for e in cycle.take_events() if e.event == "command"]
    assert commands[0] == (
        "path by alice: refused: on the line (WALK of leg[2] walk A1 to 23 m): a new path is taken only "
        "in flight"
    )
    assert commands[1].startswith("pause by alice: accepted: wheels stopped at 20.00 m")
    assert commands[2] == (
        "resume by bob: accepted: going on with WALK of leg[2] walk A1 to 23 m after 2.0 s paused"
    )


async def _through_desk(cycle: WorkCycle) -> list[dict[str, Any]]:
    from fplir_companion.telemetry.publisher import CommandDesk

    loop = asyncio.get_running_loop()
    t0 = loop.time()
    svc = ServiceCommands(CompanionConfig(), (), loop, clock=lambda: loop.time() - t0)
    desk = CommandDesk("fplir1", timeout_s=5.0, clock=lambda: loop.time() - t0)
    desk.set_handler(svc.handler)
    replies: list[dict[str, Any]] = []
    cv = threading.Condition()

    def send(data: bytes) -> None:
        with cv:
            replies.append(json.loads(data))
            cv.notify_all()

    async def one(key: str, body: dict[str, Any], now_s: float) -> None:
        n = len(replies)
        await asyncio.to_thread(desk.on_query, key, json.dumps(body).encode(), send)
        async with asyncio.timeout(5.0):
            await svc.arrived.wait()
        svc.apply_line(cycle, now_s)

        def wait() -> None:
            with cv:
                assert cv.wait_for(lambda: len(replies) > n, 5.0)

        await asyncio.to_thread(wait)

    base = "fplir/fplir1/command"
    # Not even read: a path that would not load is refused for being on the line.
    await one(f"{base}/alice", request_body("path", "alice", "not toml [", "x.toml"), 10.1)
    await one(f"{base}/alice", request_body("pause", "alice"), 10.2)
    await one(f"{base}/bob", request_body("resume", "bob"), 12.2)
    desk.close()
    assert not math.isnan(cycle.pause.paused_s(20.0))
    return replies


def test_an_abort_accepted_in_a_flight_ends_the_cycle_naming_the_operator() -> None:
    from tests.unit.test_service_commands import flying

    # The flight's commands (MissionLogic's) remember who aborted it ...
    v = flying()
    svc, applied = asyncio.run(_abort_in_flight(v, "carol"))
    assert applied.hold_mode and svc.aborted_by == "carol"
    # ... and the cycle ends there, as at an abort on the line.
    full, _ = _plan(SHORT)
    cycle = WorkCycle(full.steps, full.conductors)
    assert cycle.phase == CyclePhase.FLY
    cycle.flight_aborted(30.0, "carol")
    reason = "aborted by operator carol in FLY of leg[1] land_on_line A1 at 20 m"
    assert (cycle.phase, cycle.failure, cycle.aborted) == (CyclePhase.FAILED, reason, reason)
    assert (
        "aborted",
        "by carol in FLY of leg[1] land_on_line A1 at 20 m: braked, the hold mode",
    ) in [(e.event, e.detail) for e in cycle.take_events()]


async def _abort_in_flight(v: Any, operator: str) -> tuple[ServiceCommands, Any]:
    from fplir_companion.telemetry.publisher import CommandDesk

    loop = asyncio.get_running_loop()
    svc = ServiceCommands(CompanionConfig(), (), loop, clock=loop.time)
    desk = CommandDesk("fplir1", timeout_s=5.0, clock=loop.time)
    desk.set_handler(svc.handler)
    body = json.dumps(request_body("abort", operator)).encode()
    key = f"fplir/fplir1/command/{operator}"
    await asyncio.to_thread(desk.on_query, key, body, lambda data: None)
    async with asyncio.timeout(5.0):
        await svc.arrived.wait()
    assert svc.aborted_by == ""  # arrived, not yet applied
    applied = svc.apply(v.logic, v.t_s)
    desk.close()
    return svc, applied


def test_run_mission_exits_0_after_an_operator_s_abort_and_1_after_a_failure(
    capsys: pytest.CaptureFixture[str],
) -> None:
    from fplir_companion.cli.mission_demo import run_exit
    from fplir_companion.service.contracts import CycleReport

    reason = "aborted by operator ops in WALK of leg[2] walk A1 to 23 m"
    aborted = CycleReport(False, "FAILED", reason, "", [], [], [], aborted=reason)
    assert run_exit(aborted, (), stopped=False) == 0
    assert capsys.readouterr().out == f"{reason}\n"
    failed = CycleReport(False, "FAILED", "LAND of leg[1] not done in time", "", [], [], [])
    assert run_exit(failed, (), stopped=False) == 1
    assert capsys.readouterr().out == "failed: cycle failed: LAND of leg[1] not done in time\n"
    assert run_exit(failed, (), stopped=True) == 0
    assert capsys.readouterr().out == "stopped in phase FAILED\n"
