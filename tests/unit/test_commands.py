"""Ground-station commands: the request, the new path's checks, and what ``MissionLogic`` does
with each command (its setpoints and phases), on a perfect vehicle."""

from __future__ import annotations

import json
import math
from dataclasses import replace

import pytest

from fplir_companion.errors import ConfigError, PathFileError
from fplir_companion.files.config import SafetyConfig
from fplir_companion.guidance.conductors import Conductor
from fplir_companion.guidance.params import GuidanceParams, for_vehicle, method_params
from fplir_companion.guidance.path import WaypointPath
from fplir_companion.guidance.vec import Vec3
from fplir_companion.mavlink import constants as c
from fplir_companion.mavlink.flavour import ARDUPILOT
from fplir_companion.mavlink.messages import ExtendedSysState, LocalPosition
from fplir_companion.mission.commands import (
    CommandName,
    RequestError,
    checked_path,
    key_operator,
    parse_request,
    request_body,
)
from fplir_companion.mission.logic import MissionLogic, Phase, Setpoint
from tests.unit.autopilot_messages import heartbeat

H_M = 2.0
PATH = WaypointPath("line", ((0.0, 0.0, -H_M), (10.0, 0.0, -H_M), (10.0, 10.0, -H_M)))
SPEED_M_S = 0.5
DT_S = 0.05
IN_AIR = ExtendedSysState(0, c.MAV_LANDED_STATE_IN_AIR)
KEY = "fplir/fplir1/command"


def params_for(speed_m_s: float) -> GuidanceParams:
    return for_vehicle(method_params("improved", speed_m_s))


def make_logic(
    path: WaypointPath = PATH,
    params: GuidanceParams | None = None,
    safety: SafetyConfig | None = None,
) -> MissionLogic:
    """The mission logic of PATH in the air, in GUIDED (by default with the test's own speed
    and the default safety limits)."""
    logic = MissionLogic(
        path,
        params_for(SPEED_M_S) if params is None else params,
        SafetyConfig() if safety is None else safety,
        ARDUPILOT.in_control,
    )
    logic.on_heartbeat(0.0, heartbeat())
    logic.on_extended_sys_state(IN_AIR)
    return logic


class Vehicle:
    """A perfect vehicle: each setpoint's velocity is flown exactly for DT_S."""

    def __init__(self, logic: MissionLogic, pos: Vec3) -> None:
        self.logic = logic
        self.pos = pos
        self.vel: Vec3 = (0.0, 0.0, 0.0)
        self.t_s = 0.0
        self.last: Setpoint | None = None

    def position(self) -> LocalPosition:
        return LocalPosition(round(self.t_s * 1000.0), self.pos, self.vel)

    def step(self) -> Setpoint | None:
        sp = self.logic.on_position(self.t_s, self.position())
        self.apply(sp)
        return sp

    def apply(self, sp: Setpoint | None) -> None:
        if sp is not None:
            self.vel = sp.vel_ned_m_s
            self.last = sp
        self.pos = tuple(p + v * DT_S for p, v in zip(self.pos, self.vel, strict=True))  # type: ignore[assignment]
        self.t_s += DT_S

    def fly(self, steps: int) -> list[Setpoint | None]:
        return [self.step() for _ in range(steps)]


def flying(
    start: Vec3 = (0.0, 0.0, -H_M), steps: int = 100, logic: MissionLogic | None = None
) -> Vehicle:
    """A vehicle handed over at ``start`` and flown ``steps`` positions along PATH (by
    ``logic``, else ``make_logic()``)."""
    v = Vehicle(make_logic() if logic is None else logic, start)
    v.fly(steps)
    assert v.logic.phase == Phase.FOLLOW
    return v


def phase_of(logic: MissionLogic) -> Phase:
    """The phase, read through a call so that mypy does not narrow it between steps."""
    return logic.phase


def speed(v: Vec3) -> float:
    return math.sqrt(sum(x * x for x in v))


# --- the request --------------------------------------------------------------------------------


def test_a_request_names_its_command_and_operator() -> None:
    cmd = parse_request(json.dumps(request_body("abort", "alice")).encode(), None)
    assert (cmd.name, cmd.operator, cmd.path_text) == (CommandName.ABORT, "alice", None)


def test_the_keys_operator_is_the_one_and_a_different_field_is_refused() -> None:
    assert key_operator(KEY + "/alice", KEY) == "alice"
    assert key_operator(KEY, KEY) is None
    assert parse_request(b'{"command": "pause"}', "alice").operator == "alice"
    with pytest.raises(RequestError, match="'bob' differs from 'alice' named by the key"):
        parse_request(b'{"command": "pause", "operator": "bob"}', "alice")


@pytest.mark.parametrize("key", [KEY + "/*", KEY + "/**", KEY + "/a/b", KEY + "/$*x"])
def test_a_wildcard_or_nested_operator_key_is_refused(key: str) -> None:
    with pytest.raises(RequestError, match="name one operator"):
        key_operator(key, KEY)


@pytest.mark.parametrize(
    ("data", "match"),
    [
        (b"\xff", "not UTF-8 JSON"),
        (b"[1]", "not a JSON object"),
        (b'{"command": "land", "operator": "a"}', "'land' is not one of abort, pause"),
        (b'{"command": "abort"}', "operator: None"),
        (b'{"command": "abort", "operator": "a b"}', "operator: 'a b'"),
        (b'{"command": "path", "operator": "a"}', "path: give the path file's text"),
        (b'{"command": "abort", "operator": "a", "path": "x"}', "only the path command"),
        (b'{"command": "abort", "operator": "a", "speed": 3}', "unknown field 'speed'"),
    ],
)
def test_a_malformed_request_is_refused_with_the_reason(data: bytes, match: str) -> None:
    with pytest.raises(RequestError, match=match):
        parse_request(data, None)


# --- the new path's checks ------------------------------------------------------------------------

GOOD = """
name = "new"
speed_m_s = 0.4
[[waypoint]]
north_m = 0.0
east_m = 0.0
down_m = -2.0
[[waypoint]]
north_m = 10.0
east_m = 0.0
down_m = -2.0
"""


def check(text: str, conductors: tuple[Conductor, ...] = ()) -> tuple[WaypointPath, GuidanceParams]:
    return checked_path(text, "new.toml", SafetyConfig(), "fplir.toml", 0.2, params_for, conductors)


def test_a_good_path_is_checked_and_flown_at_its_own_speed() -> None:
    path, params = check(GOOD)
    assert path.name == "new"
    assert path.waypoints_ned_m[1] == (10.0, 0.0, -2.0)
    assert params.speed_m_s == pytest.approx(0.4)


def test_a_bad_path_is_refused_naming_the_file_and_key() -> None:
    with pytest.raises(PathFileError, match=r"^new.toml: waypoint\[1\].down_m: "):
        check(GOOD.replace("down_m = -2.0\n[[waypoint]]", 'down_m = "low"\n[[waypoint]]'))
    with pytest.raises(PathFileError, match=r"new\.toml: bad TOML"):
        check("[[waypoint")
    low = GOOD.replace(
        "north_m = 10.0\neast_m = 0.0\ndown_m = -2.0", "north_m = 10.0\neast_m = 0.0\ndown_m = -0.1"
    )
    with pytest.raises(ConfigError, match=r"new.toml: waypoint\[2\]: .*below safety.min_height_m"):
        check(low)
    fast = GOOD.replace("speed_m_s = 0.4", "speed_m_s = 9.0")
    with pytest.raises(
        ConfigError, match=r"new.toml: speed_m_s: 9.0 m/s exceeds safety.max_speed_m_s"
    ):
        check(fast)


def test_a_path_too_close_to_a_conductor_is_refused() -> None:
    wire = Conductor("A", ((5.0, -5.0, -2.5), (5.0, 5.0, -2.5)))
    with pytest.raises(
        ConfigError, match=r"new.toml: waypoint: path new passes 0.50 m from conductor A"
    ):
        check(GOOD, (wire,))


# --- abort ----------------------------------------------------------------------------------------


def test_abort_brakes_at_once_holds_and_asks_for_the_hold_mode() -> None:
    v = flying()
    assert speed(v.vel) > 0.3
    out = v.logic.abort(v.t_s)
    assert out.ok and out.hold_mode
    assert out.setpoint is not None and out.setpoint.brake
    assert out.setpoint.vel_ned_m_s == (0.0, 0.0, 0.0)
    assert v.logic.phase == Phase.HOLD
    assert [e.event for e in v.logic.take_events()][-2:] == ["aborted", "phase"]
    # Braking goes on until the mode changes; then nothing is sent and nothing switches back.
    v.apply(out.setpoint)
    assert all(sp is not None and sp.brake for sp in v.fly(10))
    v.logic.on_heartbeat(v.t_s, heartbeat(c.COPTER_MODE_LOITER))
    assert phase_of(v.logic) == Phase.WAIT_HANDOVER
    assert v.fly(5) == [None] * 5
    assert v.logic.on_tick(v.t_s + 1.0) is None


def test_abort_outside_the_control_mode_is_refused() -> None:
    v = flying()
    v.logic.on_heartbeat(v.t_s, heartbeat(c.COPTER_MODE_LOITER))
    out = v.logic.abort(v.t_s)
    assert not out.ok and not out.hold_mode and out.setpoint is None
    assert out.detail == "mode LOITER, armed: not in the control mode, the pilot has it"


def test_abort_in_guided_before_the_hand_over_asks_for_the_hold_mode_only() -> None:
    logic = MissionLogic(PATH, params_for(SPEED_M_S), SafetyConfig(), ARDUPILOT.in_control)
    logic.on_heartbeat(0.0, heartbeat())  # GUIDED, armed, not airborne: no setpoint allowed
    out = logic.abort(0.0)
    assert out.ok and out.hold_mode and out.setpoint is None
    assert logic.phase == Phase.WAIT_HANDOVER


# --- pause and resume -----------------------------------------------------------------------------


def test_pause_holds_within_5_cm_still_streaming_and_resume_goes_on_to_the_end() -> None:
    v = flying(steps=120)
    at = v.pos
    out = v.logic.pause(v.t_s)
    assert out.ok and not out.hold_mode and out.setpoint is not None
    assert v.logic.paused and v.logic.phase == Phase.FOLLOW
    v.apply(out.setpoint)
    sps = v.fly(200)  # 10 s of holding
    assert all(sp is not None and not sp.brake for sp in sps)
    assert v.logic.streaming
    assert math.dist(v.pos, at) < 0.05
    assert speed(v.vel) < 0.01
    # A repeat while positions are late pulls the same way (the stream keeps its rate).
    assert v.logic.on_tick(v.t_s) is not None
    assert v.logic.pause(v.t_s).detail.startswith("already paused at NED")
    res = v.logic.resume(v.t_s)
    assert res.ok and res.detail == "going on on segment 1" and not v.logic.paused
    for _ in range(2000):
        v.step()
        if v.logic.phase == Phase.DONE:
            break
    assert v.logic.phase == Phase.DONE and v.logic.completed
    assert math.dist(v.pos, PATH.waypoints_ned_m[-1]) < 0.3
    assert not v.logic.failsafes


def test_resume_without_a_pause_and_pause_outside_the_path_are_refused() -> None:
    v = flying()
    out = v.logic.resume(v.t_s)
    assert (out.ok, out.detail) == (False, "not paused")
    v.logic.abort(v.t_s)
    out = v.logic.pause(v.t_s)
    assert (out.ok, out.detail) == (False, "holding after an abort: the pilot takes over")


def test_a_pilots_mode_change_ends_a_pause_and_the_next_hand_over_joins_afresh() -> None:
    v = flying()
    v.logic.pause(v.t_s)
    v.logic.on_heartbeat(v.t_s, heartbeat(c.COPTER_MODE_LOITER))
    assert v.fly(3) == [None] * 3
    v.logic.on_heartbeat(v.t_s, heartbeat())
    sp = v.step()
    assert not v.logic.paused and v.logic.phase in (Phase.JOIN, Phase.FOLLOW)
    assert sp is not None and speed(sp.vel_ned_m_s) > 0.0


# --- a new path -----------------------------------------------------------------------------------

NEW = WaypointPath("new", ((4.0, 1.0, -H_M), (4.0, 8.0, -H_M)))


def test_a_new_path_is_joined_from_where_the_vehicle_is_and_flown_to_its_end() -> None:
    v = flying(steps=120)  # about 3 m along the first segment
    out = v.logic.new_path(v.t_s, NEW, params_for(0.4))
    assert out.ok, out.detail
    assert out.detail.startswith("path new: ") and "joining segment 1" in out.detail
    assert v.logic.path is NEW and v.logic.phase == Phase.JOIN
    for _ in range(2000):
        v.step()
        if phase_of(v.logic) == Phase.DONE:
            break
    assert phase_of(v.logic) == Phase.DONE and v.logic.completed
    assert math.dist(v.pos, NEW.waypoints_ned_m[-1]) < 0.3
    assert not v.logic.failsafes


def test_a_new_path_beyond_the_join_distance_is_refused_and_the_old_one_flown_on() -> None:
    v = flying()
    far = WaypointPath("far", ((40.0, 0.0, -H_M), (50.0, 0.0, -H_M)))
    out = v.logic.new_path(v.t_s, far, params_for(0.4))
    assert not out.ok
    assert out.detail.startswith("path far: ")
    assert "beyond safety.max_join_distance_m" in out.detail
    assert v.logic.path is PATH and v.logic.phase == Phase.FOLLOW
    sp = v.step()
    assert sp is not None and not sp.brake and sp.vel_ned_m_s[0] > 0.3


def test_a_new_path_whose_join_passes_a_conductor_is_refused() -> None:
    logic = MissionLogic(
        PATH,
        params_for(SPEED_M_S),
        SafetyConfig(),
        ARDUPILOT.in_control,
        conductors=(Conductor("W", ((1.0, -5.0, -H_M), (1.0, 5.0, -H_M))),),
    )
    logic.on_heartbeat(0.0, heartbeat())
    logic.on_extended_sys_state(IN_AIR)
    v = Vehicle(logic, (3.0, 0.0, -H_M))
    v.fly(5)
    back = WaypointPath("back", ((-1.0, 0.0, -H_M), (-1.0, 3.0, -H_M)))
    out = logic.new_path(v.t_s, back, params_for(0.4))
    assert not out.ok and "the join leg passes" in out.detail and "conductor W" in out.detail
    assert logic.path is PATH and logic.phase == Phase.FOLLOW


def test_a_new_path_waiting_for_the_hand_over_is_joined_at_the_hand_over() -> None:
    logic = MissionLogic(PATH, params_for(SPEED_M_S), SafetyConfig(), ARDUPILOT.in_control)
    logic.on_heartbeat(0.0, heartbeat(c.COPTER_MODE_LOITER))
    out = logic.new_path(0.0, NEW, params_for(0.4))
    assert out == replace(out, ok=True, detail="path new: joined at the next hand-over")
    logic.on_heartbeat(0.1, heartbeat())
    logic.on_extended_sys_state(IN_AIR)
    v = Vehicle(logic, (4.0, 0.5, -H_M))
    v.step()
    assert logic.phase == Phase.JOIN and logic.path is NEW


def test_a_new_path_while_holding_after_a_failsafe_is_refused() -> None:
    v = flying()
    v.logic.abort(v.t_s)
    out = v.logic.new_path(v.t_s, NEW, params_for(0.4))
    assert not out.ok and v.logic.path is PATH and v.logic.phase == Phase.HOLD
