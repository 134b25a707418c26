"""The trajectory reference (``guidance.reference``) and trajectory setpoints in the mission
logic: hand-computed straight legs and arcs, the lead bound, holds, the path's end."""

from __future__ import annotations

import math

import pytest

from fplir_companion.errors import GuidanceError
from fplir_companion.files.config import SafetyConfig
from fplir_companion.guidance.law import Guidance, make_guidance
from fplir_companion.guidance.params import GuidanceParams, method_params
from fplir_companion.guidance.path import WaypointPath
from fplir_companion.guidance.reference import (
    Reference,
    ReferencePath,
    ReferenceState,
    reference_path,
    start_reference,
    step_reference,
    trajectory_velocity,
)
from fplir_companion.guidance.vec import Vec3, dist, norm, sub
from fplir_companion.mavlink import constants as c
from fplir_companion.mavlink.flavour import ARDUPILOT
from fplir_companion.mavlink.messages import ExtendedSysState, LocalPosition
from fplir_companion.mission.logic import MissionLogic, Phase
from tests.unit.test_holds import heartbeat

V = 0.5
DT_S = 0.1
LEVEL = -2.0


def _params(**kw: object) -> GuidanceParams:
    return method_params("improved", V, setpoints="trajectory", **kw)


def _guidance(wps: tuple[Vec3, ...], **kw: object) -> tuple[Guidance, ReferencePath]:
    g = make_guidance(WaypointPath("t", wps), _params(**kw))
    return g, reference_path(g)


STRAIGHT: tuple[Vec3, ...] = ((0.0, 0.0, LEVEL), (10.0, 0.0, LEVEL))
#: A right-angle corner at (10, 0): north, then east.
CORNER: tuple[Vec3, ...] = ((0.0, 0.0, LEVEL), (10.0, 0.0, LEVEL), (10.0, 10.0, LEVEL))


def _fly(
    rp: ReferencePath,
    state: ReferenceState,
    steps: int,
    pos: Vec3 | None = None,
    start: Vec3 = STRAIGHT[0],
) -> tuple[ReferenceState, list[Reference]]:
    """``steps`` steps with the vehicle on the reference (a perfect tracker, from ``start``),
    or held at ``pos``."""
    refs: list[Reference] = []
    vehicle = pos if pos is not None else start
    for _ in range(steps):
        state, ref = step_reference(rp, state, vehicle, DT_S)
        refs.append(ref)
        if pos is None:
            vehicle = ref.pos_ned_m
    return state, refs


def test_straight_leg_position_velocity_and_no_acceleration_at_cruise() -> None:
    _, rp = _guidance(STRAIGHT)
    assert rp.length_m == pytest.approx(10.0)
    state = start_reference(rp, STRAIGHT[0], (V, 0.0, 0.0), 0)
    assert state.s_m == 0.0 and state.speed_m_s == V
    state, refs = _fly(rp, state, 10)
    # Each step V·dt = 0.05 m on, along north, at V, no acceleration.
    for k, ref in enumerate(refs, start=1):
        assert ref.pos_ned_m == pytest.approx((0.05 * k, 0.0, LEVEL))
        assert ref.vel_ned_m_s == pytest.approx((V, 0.0, 0.0))
        assert ref.accel_ned_m_s2 == pytest.approx((0.0, 0.0, 0.0))


def test_from_rest_the_speed_ramps_at_max_accel() -> None:
    _, rp = _guidance(STRAIGHT)
    state = start_reference(rp, STRAIGHT[0], (0.0, 0.0, 0.0), 0)
    assert state.speed_m_s == 0.0
    a = _params().max_accel_m_s2
    state, refs = _fly(rp, state, 5)
    for k, ref in enumerate(refs, start=1):
        assert ref.speed_m_s == pytest.approx(a * DT_S * k)
        assert ref.accel_ned_m_s2 == pytest.approx((a, 0.0, 0.0))


def test_on_an_arc_the_acceleration_is_centripetal_v2_over_r() -> None:
    g, rp = _guidance(CORNER)
    arc = g.corners[1].fillet
    assert arc is not None
    r = arc.radius_m
    # The arc starts T before the corner: start the reference there, at cruise.
    entry = (10.0 - arc.tangent_m, 0.0, LEVEL)
    state = start_reference(rp, entry, (V, 0.0, 0.0), 0)
    assert state.s_m == pytest.approx(10.0 - arc.tangent_m)
    vehicle = entry
    on_arc = 0
    for _ in range(round(r * arc.turn_rad / (V * DT_S))):
        state, ref = step_reference(rp, state, vehicle, DT_S)
        vehicle = ref.pos_ned_m
        if rp.pieces[state.piece].fillet is None:
            continue
        on_arc += 1
        to_centre = sub(arc.center_ned_m, ref.pos_ned_m)
        assert norm(to_centre) == pytest.approx(r)
        assert norm(ref.accel_ned_m_s2) == pytest.approx(V * V / r)
        # Towards the centre, at right angles to the velocity.
        assert sum(a * b for a, b in zip(ref.accel_ned_m_s2, to_centre, strict=True)) / r == (
            pytest.approx(V * V / r)
        )
        assert sum(a * b for a, b in zip(ref.accel_ned_m_s2, ref.vel_ned_m_s, strict=True)) == (
            pytest.approx(0.0, abs=1e-9)
        )
    assert on_arc >= 2
    # The arc joins the two legs: its length is r β (β = 90°), shorter than the 2T it replaces.
    assert rp.length_m == pytest.approx(20.0 - 2.0 * arc.tangent_m + r * math.pi / 2.0)


def test_no_run_ahead_of_a_stopped_vehicle_beyond_the_bound() -> None:
    _, rp = _guidance(STRAIGHT)
    lead = _params().trajectory_lead_max_m
    stopped = (1.0, 0.0, LEVEL)
    state = start_reference(rp, stopped, (V, 0.0, 0.0), 0)
    state, refs = _fly(rp, state, 100, pos=stopped)
    assert max(r.s_m for r in refs) == pytest.approx(1.0 + lead)
    assert all(r.s_m - r.vehicle_s_m <= lead + 1e-9 for r in refs)
    assert refs[-1].pos_ned_m == pytest.approx((1.0 + lead, 0.0, LEVEL))


def test_a_vehicle_ahead_pulls_the_reference_forward() -> None:
    _, rp = _guidance(STRAIGHT)
    state = ReferenceState(1.0, V, 0)
    _, ref = step_reference(rp, state, (3.0, 0.2, LEVEL), DT_S)
    assert ref.s_m == pytest.approx(3.0)
    assert ref.vehicle_s_m == pytest.approx(3.0)


def test_the_reference_stops_at_the_path_end() -> None:
    _, rp = _guidance(STRAIGHT)
    state = start_reference(rp, (9.0, 0.0, LEVEL), (V, 0.0, 0.0), 0)
    state, refs = _fly(rp, state, 80, start=(9.0, 0.0, LEVEL))
    last = refs[-1]
    assert last.pos_ned_m == pytest.approx(STRAIGHT[1])
    assert last.speed_m_s == 0.0
    assert last.vel_ned_m_s == (0.0, 0.0, 0.0)


def test_the_law_corrects_only_across_the_path() -> None:
    ref = Reference((1.0, 0.0, 0.0), (V, 0.0, 0.0), (0.0, 0.0, 0.0), 1.0, V, 1.0, (1.0, 0.0, 0.0))
    # The law's along-track part is replaced by the reference's; its cross-track part kept.
    assert trajectory_velocity(ref, (0.3, 0.2, -0.1)) == pytest.approx((V, 0.2, -0.1))


def test_a_share_of_the_law_s_correction() -> None:
    ref = Reference((1.0, 0.0, 0.0), (V, 0.0, 0.0), (0.0, 0.0, 0.0), 1.0, V, 1.0, (1.0, 0.0, 0.0))
    assert trajectory_velocity(ref, (0.3, 0.2, -0.1), 0.5) == pytest.approx((V, 0.1, -0.05))
    assert trajectory_velocity(ref, (0.3, 0.2, -0.1), 0.0) == pytest.approx((V, 0.0, 0.0))


def test_the_arc_s_acceleration_is_sent_its_lead_time_early() -> None:
    g, rp = _guidance(CORNER, trajectory_accel_lead_s=0.4)
    arc = g.corners[1].fillet
    assert arc is not None
    # 0.1 m before the arc's entry at 0.5 m/s: the arc is 0.2 s ahead, within the 0.4 s.
    before = (10.0 - arc.tangent_m - 0.1 - V * DT_S, 0.0, LEVEL)
    state = start_reference(rp, before, (V, 0.0, 0.0), 0)
    _, ref = step_reference(rp, state, before, DT_S)
    assert rp.pieces[_piece_of(rp, ref.s_m)].fillet is None  # still on the straight part
    # The centripetal term of the arc's point 0.2 m on (0.1 m into it, at φ = 0.1 m / r):
    # V²/r towards the centre there, (-sin φ, cos φ, 0) on a turn from north to east.
    phi = 0.1 / arc.radius_m
    a_c = V * V / arc.radius_m
    assert ref.accel_ned_m_s2 == pytest.approx((-a_c * math.sin(phi), a_c * math.cos(phi), 0.0))
    _, rp0 = _guidance(CORNER)
    _, ref0 = step_reference(rp0, start_reference(rp0, before, (V, 0.0, 0.0), 0), before, DT_S)
    assert ref0.accel_ned_m_s2 == pytest.approx((0.0, 0.0, 0.0))


def _piece_of(rp: ReferencePath, s_m: float) -> int:
    return next(k for k, pc in enumerate(rp.pieces) if pc.s0_m <= s_m <= pc.s0_m + pc.length_m)


def test_trajectory_setpoints_need_corner_arcs() -> None:
    with pytest.raises(GuidanceError, match="setpoints = 'trajectory' needs corner arcs"):
        method_params("paper", V, setpoints="trajectory")
    with pytest.raises(GuidanceError, match="setpoints = 'position'"):
        method_params("improved", V, setpoints="position")


# ---------------------------------------------------------------- the mission logic


class _Tracker:
    """A vehicle whose position controller tracks pos + vel like ArduCopter's (P 1/s on the
    position error, the velocity fed forward), or flies a velocity setpoint."""

    def __init__(self, path: WaypointPath, params: GuidanceParams) -> None:
        self.logic = MissionLogic(path, params, SafetyConfig(), ARDUPILOT.in_control)
        self.logic.on_heartbeat(0.0, heartbeat())
        self.logic.on_extended_sys_state(ExtendedSysState(0, c.MAV_LANDED_STATE_IN_AIR))
        self.pos: Vec3 = path.waypoints_ned_m[0]
        self.vel: Vec3 = (0.0, 0.0, 0.0)
        self.setpoints: list[tuple[float, Vec3 | None, Vec3]] = []
        self.errors: list[float] = []

    def fly(self, max_s: float) -> None:
        dt = 0.05
        for i in range(round(max_s / dt)):
            t = i * dt
            sp = self.logic.on_position(t, LocalPosition(round(t * 1000.0), self.pos, self.vel))
            if self.logic.phase == Phase.DONE:
                return
            if sp is None:
                continue
            self.setpoints.append((t, sp.pos_ned_m, sp.vel_ned_m_s))
            if self.logic.samples:
                self.errors.append(self.logic.samples[-1].error_m)
            v = sp.vel_ned_m_s
            if sp.pos_ned_m is not None:
                e = sub(sp.pos_ned_m, self.pos)
                v = (v[0] + e[0], v[1] + e[1], v[2] + e[2])
            self.vel = v
            self.pos = (self.pos[0] + v[0] * dt, self.pos[1] + v[1] * dt, self.pos[2] + v[2] * dt)


def test_mission_sends_position_targets_on_the_path_and_completes() -> None:
    path = WaypointPath("corner", CORNER)
    flight = _Tracker(path, _params(corner_speed=True))
    flight.fly(120.0)
    assert flight.logic.completed
    targets = [p for _, p, _ in flight.setpoints if p is not None]
    assert len(targets) > 0.9 * len(flight.setpoints)
    # Every position target is on the filleted path (within the arc's cut of the corner) and
    # never farther ahead of the vehicle than the bound (plus one step of travel).
    g = make_guidance(path, _params(corner_speed=True))
    arc = g.corners[1].fillet
    assert arc is not None
    cut = arc.radius_m * (1.0 - math.sin(math.pi / 4.0))
    for p in targets:
        off = min(abs(p[1]) if p[0] <= 10.0 else math.inf, abs(p[0] - 10.0))
        assert off <= cut + 1e-9
    assert max(flight.errors) < 0.05


def test_a_hold_in_trajectory_mode_holds_the_waypoint_as_the_position_target() -> None:
    path = WaypointPath("corner", CORNER, hold_s=(0.0, 2.0, 0.0))
    flight = _Tracker(path, _params())
    flight.fly(120.0)
    assert flight.logic.completed
    (hold,) = flight.logic.holds
    assert hold.start_s is not None and hold.end_s is not None
    held = [(p, v) for t, p, v in flight.setpoints if hold.start_s < t < hold.end_s]
    assert held
    for p, v in held:
        assert p == CORNER[1]
        assert v == (0.0, 0.0, 0.0)
    assert dist(flight.pos, CORNER[2]) < 0.1


def test_velocity_mode_sends_no_position() -> None:
    path = WaypointPath("corner", CORNER)
    flight = _Tracker(path, method_params("improved", V))
    flight.fly(60.0)
    assert flight.setpoints
    assert all(p is None for _, p, _ in flight.setpoints)
