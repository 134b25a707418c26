"""MissionLogic, the service's pure state machine: hand-over, failsafes and limits.

No sockets and no clock: messages are the codec dataclasses and the time is an argument, so
every safety rule is checked here with exact times.
"""

from __future__ import annotations

import math
from collections.abc import Iterator

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fplir_companion.files.config import SafetyConfig
from fplir_companion.guidance.conductors import Conductor
from fplir_companion.guidance.params import for_vehicle, method_params
from fplir_companion.guidance.path import WaypointPath
from fplir_companion.guidance.vec import Vec3
from fplir_companion.mavlink import constants as c
from fplir_companion.mavlink.flavour import ARDUPILOT
from fplir_companion.mavlink.messages import ExtendedSysState, LocalPosition
from fplir_companion.mission.logic import Event, MissionLogic, Phase, Setpoint
from tests.unit.autopilot_messages import heartbeat

HEIGHT_M = 2.0
#: Three 3 m level segments at 2 m height: north, east, north.
PATH = WaypointPath(
    "unit-z",
    ((0.0, 0.0, -HEIGHT_M), (3.0, 0.0, -HEIGHT_M), (3.0, 3.0, -HEIGHT_M), (6.0, 3.0, -HEIGHT_M)),
)
SPEED_M_S = 0.5
DT_S = 0.05
IN_AIR = ExtendedSysState(0, c.MAV_LANDED_STATE_IN_AIR)
TAKEOFF = ExtendedSysState(0, c.MAV_LANDED_STATE_TAKEOFF)
ON_GROUND = ExtendedSysState(0, c.MAV_LANDED_STATE_ON_GROUND)


def position(t_s: float, pos: Vec3, vel: Vec3 = (0.0, 0.0, 0.0)) -> LocalPosition:
    return LocalPosition(round(t_s * 1000.0), pos, vel)


def make_logic(safety: SafetyConfig | None = None, path: WaypointPath = PATH) -> MissionLogic:
    params = for_vehicle(method_params("improved", SPEED_M_S))
    return MissionLogic(path, params, safety or SafetyConfig(), ARDUPILOT.in_control)


def handed_over(safety: SafetyConfig | None = None, path: WaypointPath = PATH) -> MissionLogic:
    """A logic that has seen GUIDED, armed and IN_AIR (nothing flown yet)."""
    logic = make_logic(safety, path)
    logic.on_heartbeat(0.0, heartbeat())
    logic.on_extended_sys_state(IN_AIR)
    return logic


def phase_of(logic: MissionLogic) -> Phase:
    """The phase, read through a call so that mypy does not narrow it between steps."""
    return logic.phase


def speed(v: Vec3) -> float:
    return math.sqrt(v[0] ** 2 + v[1] ** 2 + v[2] ** 2)


def fly(
    logic: MissionLogic, start: Vec3, t0_s: float, steps: int
) -> Iterator[tuple[float, Vec3, Setpoint | None]]:
    """A perfect vehicle: each setpoint's velocity is flown exactly for DT_S."""
    pos = start
    vel: Vec3 = (0.0, 0.0, 0.0)
    for i in range(steps):
        t = t0_s + i * DT_S
        sp = logic.on_position(t, position(t, pos, vel))
        yield t, pos, sp
        if sp is not None:
            vel = sp.vel_ned_m_s
        pos = (pos[0] + vel[0] * DT_S, pos[1] + vel[1] * DT_S, pos[2] + vel[2] * DT_S)


# --- hand-over -------------------------------------------------------------------------------


def test_first_heartbeat_leaves_wait_link() -> None:
    logic = make_logic()
    assert phase_of(logic) == Phase.WAIT_LINK
    logic.on_heartbeat(0.0, heartbeat(c.COPTER_MODE_LOITER, armed=False))
    assert phase_of(logic) == Phase.WAIT_HANDOVER
    assert not logic.streaming


@pytest.mark.parametrize(
    ("custom_mode", "armed", "landed"),
    [
        (c.COPTER_MODE_GUIDED, False, IN_AIR),  # disarmed
        (c.COPTER_MODE_LOITER, True, IN_AIR),  # pilot still flying
        (c.COPTER_MODE_STABILIZE, True, IN_AIR),
        (c.COPTER_MODE_GUIDED, True, ON_GROUND),
        (c.COPTER_MODE_GUIDED, True, TAKEOFF),
        (c.COPTER_MODE_GUIDED, True, ExtendedSysState(0, c.MAV_LANDED_STATE_LANDING)),
    ],
)
def test_no_handover_unless_armed_guided_and_in_air(
    custom_mode: int, armed: bool, landed: ExtendedSysState
) -> None:
    logic = make_logic()
    logic.on_heartbeat(0.0, heartbeat(custom_mode, armed))
    logic.on_extended_sys_state(landed)
    for i in range(40):
        t = 0.1 + i * DT_S
        assert logic.on_position(t, position(t, PATH.waypoints_ned_m[0])) is None
        assert logic.on_tick(t + 0.01) is None
    assert phase_of(logic) == Phase.WAIT_HANDOVER
    assert not logic.streaming
    assert logic.samples == []


def test_hands_over_when_armed_guided_and_in_air() -> None:
    logic = make_logic()
    logic.on_heartbeat(0.0, heartbeat())
    logic.on_extended_sys_state(IN_AIR)
    sp = logic.on_position(0.1, position(0.1, PATH.waypoints_ned_m[0]))
    assert sp is not None and not sp.brake
    assert phase_of(logic) == Phase.FOLLOW
    assert logic.streaming
    # Along the first segment (north), at most the cruise speed.
    assert sp.vel_ned_m_s[0] > 0.0
    assert speed(sp.vel_ned_m_s) <= SPEED_M_S + 1e-9
    assert any(e.event == "phase" and "FOLLOW" in e.detail for e in logic.events)


def test_no_setpoint_during_takeoff_even_at_the_takeoff_height() -> None:
    logic = make_logic()
    logic.on_heartbeat(0.0, heartbeat())
    logic.on_extended_sys_state(TAKEOFF)
    # Climbing to, and even holding at, the path height: TAKEOFF still means hands off.
    for i in range(60):
        t = i * DT_S
        down = -min(HEIGHT_M, 0.05 * i)
        lp = position(t, (0.0, 0.0, down), (0.0, 0.0, -1.0 if down > -HEIGHT_M else 0.0))
        assert logic.on_position(t, lp) is None
        assert logic.on_tick(t + 0.02) is None
    assert phase_of(logic) == Phase.WAIT_HANDOVER
    logic.on_extended_sys_state(IN_AIR)
    sp = logic.on_position(3.0, position(3.0, (0.0, 0.0, -HEIGHT_M)))
    assert sp is not None and not sp.brake
    assert phase_of(logic) == Phase.FOLLOW


def test_without_extended_sys_state_waits_for_height_and_steady_climb() -> None:
    logic = make_logic()
    logic.takeoff_altitude_m = HEIGHT_M
    logic.on_heartbeat(0.0, heartbeat())
    # Below 90 % of the take-off height: no.
    assert logic.on_position(0.0, position(0.0, (0.0, 0.0, -1.7))) is None
    assert logic.on_position(0.05, position(0.05, (0.0, 0.0, -1.75))) is None
    # At the height but still climbing fast: no.
    assert logic.on_position(0.1, position(0.1, (0.0, 0.0, -1.9), (0.0, 0.0, -0.5))) is None
    assert phase_of(logic) == Phase.WAIT_HANDOVER
    # At the height, steady: yes.
    sp = logic.on_position(0.15, position(0.15, (0.0, 0.0, -1.95), (0.0, 0.0, -0.05)))
    assert sp is not None
    assert phase_of(logic) == Phase.JOIN  # 5 cm below the first waypoint: a short join leg


def test_mode_taken_away_stops_at_once_and_never_switches_back() -> None:
    logic = handed_over()
    flown = list(fly(logic, PATH.waypoints_ned_m[0], 0.1, 40))
    assert all(sp is not None and not sp.brake for _, _, sp in flown)
    t_last, pos_last, _ = flown[-1]
    n_events = len(logic.events)

    t = t_last + DT_S
    logic.on_heartbeat(t, heartbeat(c.COPTER_MODE_LOITER))
    assert phase_of(logic) == Phase.WAIT_HANDOVER
    assert not logic.streaming
    new = [e.event for e in logic.events[n_events:]]
    assert "handover_lost" in new and "mode" in new
    # From that message on: nothing, neither per position nor per tick, nor on staleness.
    for i in range(40):
        ti = t + (i + 1) * DT_S
        assert logic.on_position(ti, position(ti, pos_last)) is None
        assert logic.on_tick(ti + 0.01) is None
    assert logic.on_tick(t + 10.0) is None
    assert "stale_telemetry" not in logic.failsafes
    # The logic has no way to command a mode; it only answers setpoints, and there are none.
    assert phase_of(logic) == Phase.WAIT_HANDOVER

    # Handed over again (GUIDED again): it flies again, from where the vehicle is.
    t2 = t + 3.0
    logic.on_heartbeat(t2, heartbeat(c.COPTER_MODE_GUIDED))
    sp = logic.on_position(t2 + 0.05, position(t2 + 0.05, pos_last))
    assert sp is not None and not sp.brake
    assert phase_of(logic) == Phase.FOLLOW


def test_disarm_stops_the_stream() -> None:
    logic = handed_over()
    list(fly(logic, PATH.waypoints_ned_m[0], 0.1, 10))
    logic.on_heartbeat(1.0, heartbeat(c.COPTER_MODE_GUIDED, armed=False))
    assert phase_of(logic) == Phase.WAIT_HANDOVER
    assert logic.on_position(1.05, position(1.05, (0.3, 0.0, -HEIGHT_M))) is None
    assert logic.on_tick(2.0) is None


def test_taking_over_mid_path_starts_at_the_nearest_segment() -> None:
    logic = handed_over()
    # Halfway along segment 2 (east at north 3 m), 0.1 m off it.
    mid2: Vec3 = (3.1, 1.5, -HEIGHT_M)
    sp = logic.on_position(0.1, position(0.1, mid2))
    assert sp is not None and not sp.brake
    out = logic.last_output
    assert out is not None and out.segment == 1
    assert phase_of(logic) == Phase.JOIN
    # 0.1 m ahead of the nearest point: a 45° merge.
    assert any("joining segment 2 at NED (3.00, 1.60, -2.00)" in e.detail for e in logic.events)
    # It goes east (along segment 2) while closing on it at 45°, not back to the first waypoint.
    assert sp.vel_ned_m_s[1] > 0.0
    assert sp.vel_ned_m_s[0] == pytest.approx(-sp.vel_ned_m_s[1], abs=1e-6)
    # And near the last segment it starts there.
    logic3 = handed_over()
    logic3.on_position(0.1, position(0.1, (4.5, 3.0, -HEIGHT_M)))
    out3 = logic3.last_output
    assert out3 is not None and out3.segment == 2


# --- join ----------------------------------------------------------------------------------


def fly_until_done(
    logic: MissionLogic, start: Vec3, max_s: float
) -> tuple[list[tuple[float, Vec3, Setpoint | None]], list[Event]]:
    """Fly the perfect vehicle until DONE or HOLD (bounded); the steps and the events."""
    steps = []
    events: list[Event] = []
    for t, pos, sp in fly(logic, start, 0.1, int(max_s / DT_S)):
        steps.append((t, pos, sp))
        events += logic.take_events()
        if phase_of(logic) in (Phase.DONE, Phase.HOLD):
            break
    return steps, events


@pytest.mark.parametrize("offset_m", [1.0, 5.0, 20.0])
def test_a_handover_off_the_path_is_joined_then_followed_to_the_end(offset_m: float) -> None:
    # The pilot hands over beside the first segment, offset_m to the west and 1 m high.
    logic = handed_over(SafetyConfig(max_following_error_m=1.0))
    start: Vec3 = (1.0, -offset_m, -HEIGHT_M - 1.0)
    steps, events = fly_until_done(logic, start, 400.0)
    assert logic.completed and phase_of(logic) == Phase.DONE
    assert logic.failsafes == []
    names = [e.event for e in events]
    assert names.index("join_started") < names.index("joined") < names.index("waypoint")
    d0 = math.hypot(offset_m, 1.0)
    assert events[names.index("join_started")].detail.startswith(f"{d0:.2f} m from the path")
    # Never faster than the path speed, while joining or after.
    sent = [sp for _, _, sp in steps if sp is not None]
    assert max(speed(sp.vel_ned_m_s) for sp in sent) <= SPEED_M_S + 1e-9
    # The error never grows while joining: it falls from d0 towards the path.
    errs = [x.error_m for x in logic.samples]
    assert errs[0] == pytest.approx(d0, abs=0.05)
    assert max(errs) <= d0 + 1e-6
    assert min(errs) < 0.05


def test_a_handover_before_the_start_joins_at_the_first_waypoint() -> None:
    # As a ground station's take-off leaves it: 5 m south of the first waypoint, 1 m above.
    logic = handed_over()
    sp = logic.on_position(0.1, position(0.1, (-5.0, 0.0, -HEIGHT_M - 1.0)))
    assert sp is not None and not sp.brake
    assert phase_of(logic) == Phase.JOIN
    start = next(e for e in logic.events if e.event == "join_started")
    assert "5.10 m from the path: joining segment 1 at NED (0.00, 0.00, -2.00)" in start.detail
    # Straight at the first waypoint: north and down, at the path speed.
    v = sp.vel_ned_m_s
    assert speed(v) <= SPEED_M_S + 1e-9
    assert v[0] > 0.0 and v[2] > 0.0
    assert v[2] / v[0] == pytest.approx(1.0 / 5.0, abs=0.02)


@pytest.mark.parametrize(
    ("north_m", "joins_at_north_m", "segment"),
    [(-0.01, 0.0, 1), (0.0, 0.0, 1), (0.01, 0.02, 1), (1.0, 2.0, 1), (2.5, 3.0, 2)],
)
def test_near_the_start_the_join_point_moves_continuously(
    north_m: float, joins_at_north_m: float, segment: int
) -> None:
    # 2 m west of the first segment (north along x from 0 to 3 m): a hand-over millimetres
    # before or after the start joins within centimetres of it; farther on, a 45° merge
    # (at most to the segment's end, where the next segment is joined).
    logic = handed_over()
    logic.on_position(0.1, position(0.1, (north_m, -2.0, -HEIGHT_M)))
    start = next(e for e in logic.events if e.event == "join_started")
    assert f"joining segment {segment} at NED ({joins_at_north_m:.2f}, 0.00, -2.00)" in start.detail


def test_a_handover_beyond_max_join_distance_is_refused() -> None:
    logic = handed_over(SafetyConfig(max_join_distance_m=10.0))
    sp = logic.on_position(0.1, position(0.1, (1.0, -10.5, -HEIGHT_M)))
    assert sp is not None and sp.brake and sp.vel_ned_m_s == (0.0, 0.0, 0.0)
    assert phase_of(logic) == Phase.HOLD
    assert logic.failsafes == ["join_refused"]
    refused = [e.detail for e in logic.events if e.event == "join_refused"]
    assert refused == [
        "10.50 m from the path, beyond safety.max_join_distance_m = 10 m: braking and holding"
    ]
    # Holding: brakes until the pilot takes it back, never flies.
    for i in range(5):
        sp = logic.on_position(0.2 + i * DT_S, position(0.2 + i * DT_S, (1.0, -10.5, -HEIGHT_M)))
        assert sp is not None and sp.brake


def test_a_join_leg_through_a_conductor_is_refused() -> None:
    logic = handed_over(SafetyConfig(min_clearance_m=1.5))
    # A wire along the north axis 2 m west of the path, at the path's height.
    logic.conductors = (Conductor("A1", ((-10.0, -2.0, -HEIGHT_M), (10.0, -2.0, -HEIGHT_M))),)
    # Handed over 4 m west of the path: the leg east crosses the wire.
    sp = logic.on_position(0.1, position(0.1, (1.0, -4.0, -HEIGHT_M)))
    assert sp is not None and sp.brake
    assert phase_of(logic) == Phase.HOLD and logic.failsafes == ["join_refused"]
    (refused,) = [e.detail for e in logic.events if e.event == "join_refused"]
    assert refused.startswith("the join leg passes 0.00 m from conductor A1")
    assert "safety.min_clearance_m is 1.5 m" in refused
    # The same hand-over on the other side of the path, away from the wire, is joined.
    ok = handed_over(SafetyConfig(min_clearance_m=1.5))
    ok.conductors = logic.conductors
    sp = ok.on_position(0.1, position(0.1, (1.0, 4.0, -HEIGHT_M)))
    assert sp is not None and not sp.brake and phase_of(ok) == Phase.JOIN


def test_a_diverging_join_brakes_and_holds() -> None:
    logic = handed_over(SafetyConfig(max_following_error_m=1.0, join_divergence_m=1.0))
    # 3 m off: above max_following_error_m, so only divergence is watched.
    t = 0.1
    sp = logic.on_position(t, position(t, (1.0, -3.0, -HEIGHT_M)))
    assert sp is not None and not sp.brake and phase_of(logic) == Phase.JOIN
    # It closes to 2.5 m, then drifts away (wind): 3.4 m is 0.9 m above the minimum, 3.6 m 1.1 m.
    for west_m in (2.8, 2.5, 2.9, 3.4):
        t += DT_S
        sp = logic.on_position(t, position(t, (1.0, -west_m, -HEIGHT_M)))
        assert sp is not None and not sp.brake, west_m
    t += DT_S
    sp = logic.on_position(t, position(t, (1.0, -3.6, -HEIGHT_M)))
    assert sp is not None and sp.brake
    assert phase_of(logic) == Phase.HOLD and logic.failsafes == ["join_diverging"]
    (why,) = [e.detail for e in logic.events if e.event == "join_diverging"]
    assert why.startswith("3.60 m from the path, 1.10 m above the 2.50 m reached")


def test_while_joining_only_divergence_is_watched_then_the_error_limit() -> None:
    logic = handed_over(SafetyConfig(max_following_error_m=1.0, join_divergence_m=1.0))
    t = 0.1
    # Handed over 0.97 m off, just inside the limit; the take-off's overshoot carries it to
    # 1.2 m: a join, not a hold (0.23 m above the minimum, within the divergence bound).
    for west_m in (0.97, 1.1, 1.2, 1.0):
        sp = logic.on_position(t, position(t, (1.0, -west_m, -HEIGHT_M)))
        assert sp is not None and not sp.brake, west_m
        t += DT_S
    assert phase_of(logic) == Phase.JOIN and logic.failsafes == []
    # Joined (the perfect vehicle flies the leg), the limit is armed: a gust to 1.2 m holds.
    pos: Vec3 = (1.0, -1.0, -HEIGHT_M)
    vel: Vec3 = (0.0, 0.0, 0.0)
    for _ in range(int(20 / DT_S)):
        sp = logic.on_position(t, position(t, pos, vel))
        assert sp is not None and not sp.brake
        vel = sp.vel_ned_m_s
        pos = (pos[0] + vel[0] * DT_S, pos[1] + vel[1] * DT_S, pos[2] + vel[2] * DT_S)
        t += DT_S
        if phase_of(logic) == Phase.FOLLOW:
            break
    assert phase_of(logic) == Phase.FOLLOW
    sp = logic.on_position(t, position(t, (pos[0], pos[1] - 1.2, pos[2])))
    assert sp is not None and sp.brake
    assert logic.failsafes == ["following_error"]


def test_a_handover_past_the_end_joins_the_last_waypoint_and_completes() -> None:
    logic = handed_over()
    end = PATH.waypoints_ned_m[-1]
    start: Vec3 = (end[0] + 2.0, end[1], end[2])
    _, events = fly_until_done(logic, start, 60.0)
    names = [e.event for e in events]
    assert "join_started" in names and "joined" in names
    assert logic.completed and logic.failsafes == []


# --- stale telemetry -------------------------------------------------------------------------


def test_stale_telemetry_brakes_after_the_timeout_and_resumes_on_fresh_data() -> None:
    safety = SafetyConfig(telemetry_timeout_s=0.5)
    logic = handed_over(safety)
    flown = list(fly(logic, PATH.waypoints_ned_m[0], 0.1, 20))
    t_last, pos_last, last_sp = flown[-1]
    assert last_sp is not None and not last_sp.brake

    # Within the timeout: ticks repeat the last setpoint, so the stream keeps its rate.
    for dt in (0.05, 0.25, 0.49):
        assert logic.on_tick(t_last + dt) == last_sp
    assert logic.failsafes == []

    # Past it: zero velocity, at every tick, one failsafe and one event.
    brakes = [logic.on_tick(t_last + 0.51 + 0.05 * i) for i in range(20)]
    for sp in brakes:
        assert sp is not None and sp.brake
        assert sp.vel_ned_m_s == (0.0, 0.0, 0.0)
        assert math.isfinite(sp.yaw_rad)
    assert logic.failsafes == ["stale_telemetry"]
    assert [e.event for e in logic.events].count("telemetry_stale") == 1
    assert phase_of(logic) == Phase.FOLLOW  # still in control, braking

    # Fresh position: guidance resumes with a non-zero setpoint.
    t_back = t_last + 2.0
    sp = logic.on_position(t_back, position(t_back, pos_last))
    assert sp is not None and not sp.brake
    assert speed(sp.vel_ned_m_s) > 0.05
    assert "telemetry_fresh" in [e.event for e in logic.events]
    again = logic.on_tick(t_back + 0.1)  # fresh again: the new setpoint, no more braking
    assert again == sp


def test_mission_completes_through_a_stale_gap() -> None:
    logic = handed_over()
    pos = PATH.waypoints_ned_m[0]
    vel: Vec3 = (0.0, 0.0, 0.0)
    t = 0.1
    gap = (4.0, 6.0)
    saw_brake = False
    for _ in range(int(60 / DT_S)):
        t += DT_S
        if gap[0] <= t < gap[1]:
            sp = logic.on_tick(t)
            if sp is not None and sp.brake:
                saw_brake = True
                vel = sp.vel_ned_m_s
        else:
            sp = logic.on_position(t, position(t, pos, vel))
            if sp is not None:
                vel = sp.vel_ned_m_s
        pos = (pos[0] + vel[0] * DT_S, pos[1] + vel[1] * DT_S, pos[2] + vel[2] * DT_S)
        if phase_of(logic) == Phase.DONE:
            break
    assert saw_brake
    assert logic.completed and phase_of(logic) == Phase.DONE
    assert logic.failsafes == ["stale_telemetry"]


# --- following error -------------------------------------------------------------------------


def test_following_error_above_max_brakes_and_holds() -> None:
    logic = handed_over(SafetyConfig(max_following_error_m=1.0))
    list(fly(logic, PATH.waypoints_ned_m[0], 0.1, 10))
    assert phase_of(logic) == Phase.FOLLOW
    # A gust pushes it 1.5 m off the first segment.
    far: Vec3 = (0.5, 1.5, -HEIGHT_M)
    sp = logic.on_position(1.0, position(1.0, far))
    assert sp is not None and sp.brake and sp.vel_ned_m_s == (0.0, 0.0, 0.0)
    assert phase_of(logic) == Phase.HOLD
    assert logic.failsafes == ["following_error"]
    # Holding: every position and every tick brakes, even back near the path.
    for i in range(10):
        t = 1.05 + i * DT_S
        sp = logic.on_position(t, position(t, (0.5, 0.0, -HEIGHT_M)))
        assert sp is not None and sp.brake and sp.vel_ned_m_s == (0.0, 0.0, 0.0)
        tick = logic.on_tick(t + 0.01)
        assert tick is not None and tick.brake
    assert phase_of(logic) == Phase.HOLD
    # The pilot takes over: silence.
    logic.on_heartbeat(2.0, heartbeat(c.COPTER_MODE_LOITER))
    assert phase_of(logic) == Phase.WAIT_HANDOVER
    assert logic.on_tick(2.1) is None


def test_following_error_just_below_max_keeps_flying() -> None:
    logic = handed_over(SafetyConfig(max_following_error_m=1.0))
    sp = logic.on_position(0.1, position(0.1, (0.5, 0.9, -HEIGHT_M)))
    assert sp is not None and not sp.brake
    assert phase_of(logic) == Phase.JOIN
    assert logic.failsafes == []


def test_clearance_below_min_brakes_and_holds() -> None:
    logic = make_logic(SafetyConfig(min_clearance_m=1.5))
    # A wire 1.6 m west of the first segment, from north 1 m on.
    logic.conductors = (Conductor("west", ((1.0, -1.6, -HEIGHT_M), (3.0, -1.6, -HEIGHT_M))),)
    logic.on_heartbeat(0.0, heartbeat())
    logic.on_extended_sys_state(IN_AIR)
    sp = logic.on_position(0.1, position(0.1, (0.5, 0.0, -HEIGHT_M)))
    assert sp is not None and not sp.brake
    # A gust: 0.2 m west, 1.4 m from the wire.
    sp = logic.on_position(0.15, position(0.15, (1.2, -0.2, -HEIGHT_M)))
    assert sp is not None and sp.brake
    assert phase_of(logic) == Phase.HOLD and logic.failsafes == ["clearance"]
    assert any("1.40 m from conductor west" in e.detail for e in logic.events)


# --- limits ----------------------------------------------------------------------------------


def test_a_whole_flight_stays_within_limits_and_completes() -> None:
    safety = SafetyConfig(max_speed_m_s=0.3, max_accel_m_s2=0.1)
    logic = handed_over(safety)
    sps = [sp for _, _, sp in fly(logic, PATH.waypoints_ned_m[0], 0.1, int(80 / DT_S))]
    sent = [sp for sp in sps if sp is not None]
    assert logic.completed and phase_of(logic) == Phase.DONE
    assert len(sent) > 100
    assert max(speed(sp.vel_ned_m_s) for sp in sent) == pytest.approx(0.3, abs=1e-9)
    for sp in sent:
        vals = (*sp.vel_ned_m_s, sp.yaw_rad, *(sp.accel_ned_m_s2 or (0.0, 0.0, 0.0)))
        assert all(math.isfinite(v) for v in vals)
        assert speed(sp.vel_ned_m_s) <= 0.3 + 1e-9
        if sp.accel_ned_m_s2 is not None:
            assert speed(sp.accel_ned_m_s2) <= 0.1 + 1e-9
    assert logic.failsafes == []


finite = st.floats(min_value=-1e6, max_value=1e6, allow_nan=False, allow_infinity=False)
small = st.floats(min_value=-5.0, max_value=5.0, allow_nan=False, allow_infinity=False)


@settings(max_examples=150, deadline=None)
@given(
    pos=st.tuples(finite, finite, finite),
    vel=st.tuples(small, small, small),
    max_speed=st.floats(min_value=0.01, max_value=2.0),
    max_accel=st.floats(min_value=0.01, max_value=2.0),
)
def test_every_setpoint_is_finite_and_within_limits(
    pos: Vec3, vel: Vec3, max_speed: float, max_accel: float
) -> None:
    # No following-error fault, so guidance itself answers from anywhere (up to 1e6 m off).
    safety = SafetyConfig(
        max_following_error_m=1e9, max_speed_m_s=max_speed, max_accel_m_s2=max_accel
    )
    logic = handed_over(safety)
    for k in range(3):
        t = 0.1 + k * DT_S
        p: Vec3 = (pos[0] + vel[0] * k * DT_S, pos[1] + vel[1] * k * DT_S, pos[2])
        sp = logic.on_position(t, position(t, p, vel))
        assert sp is not None
        vals = (*sp.vel_ned_m_s, sp.yaw_rad, *(sp.accel_ned_m_s2 or (0.0, 0.0, 0.0)))
        assert all(math.isfinite(v) for v in vals)
        assert speed(sp.vel_ned_m_s) <= max_speed * (1.0 + 1e-9)
        if sp.accel_ned_m_s2 is not None:
            assert speed(sp.accel_ned_m_s2) <= max_accel * (1.0 + 1e-9)


def test_duplicate_position_repeats_the_last_setpoint() -> None:
    logic = handed_over()
    a = logic.on_position(0.1, position(0.1, PATH.waypoints_ned_m[0]))
    lp = position(0.15, (0.02, 0.0, -HEIGHT_M), (0.2, 0.0, 0.0))
    b = logic.on_position(0.15, lp)
    # Same time_boot_ms again (a duplicate datagram): no guidance step, the same answer.
    n = len(logic.samples)
    b2 = logic.on_position(0.16, lp)
    assert a is not None and b is not None and b2 is not None
    assert len(logic.samples) == n
    assert b2.vel_ned_m_s == pytest.approx(b.vel_ned_m_s)


def test_a_non_finite_position_is_not_fresh_and_goes_stale() -> None:
    # The codec drops non-finite messages; the logic must still never pass one to guidance.
    logic = handed_over(SafetyConfig(telemetry_timeout_s=0.5))
    flown = list(fly(logic, PATH.waypoints_ned_m[0], 0.1, 10))
    t_last, pos_last, _ = flown[-1]
    n = len(logic.samples)
    for i in range(1, 20):
        t = t_last + i * DT_S
        bad = position(t, (math.nan, pos_last[1], pos_last[2]), (0.5, math.inf, 0.0))
        assert logic.on_position(t, bad) is None
        tick = logic.on_tick(t + 0.001)
        if t + 0.001 - t_last <= 0.5:
            assert tick is not None and not tick.brake  # the last good setpoint, repeated
        else:
            assert tick is not None and tick.brake and tick.vel_ned_m_s == (0.0, 0.0, 0.0)
    assert len(logic.samples) == n
    assert logic.failsafes == ["stale_telemetry"]
    assert phase_of(logic) == Phase.FOLLOW


def test_without_record_a_long_flight_keeps_no_history() -> None:
    logic = handed_over()
    logic.record = False
    sent = [sp for _, _, sp in fly(logic, PATH.waypoints_ned_m[0], 0.1, int(80 / DT_S))]
    assert logic.completed and any(sp is not None and not sp.brake for sp in sent)
    assert logic.samples == []  # nothing kept per step
    events = logic.take_events()
    assert "waypoint" in [e.event for e in events]
    assert logic.take_events() == []  # drained: the list does not grow with flight time
    assert logic.switch_times_s  # per-waypoint facts are still kept (bounded by the path)
