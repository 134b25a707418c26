"""The guidance step's behaviour: outputs against cases worked out by hand from the paper's
equations (as the project corrects them), the bounds, convergence, and properties.

Each expected value below is written from the equations (Eq. 2 LOS point, Eq. 6 heading,
Eq. 14 law with ψ_des = atan(tan ψ_ref + (k1/k2) d_e), Eq. 5 radius), not from the code's own
intermediate values; only the designed gains come from ``gains`` (tested in test_gains.py).
"""

from __future__ import annotations

import itertools
import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fplir_companion.errors import GuidanceError
from fplir_companion.guidance.law import (
    Guidance,
    GuidanceOutput,
    GuidanceState,
    initial_state,
    make_guidance,
    step,
)
from fplir_companion.guidance.params import METHODS, method_params
from fplir_companion.guidance.path import WaypointPath, distance_to_path_m
from fplir_companion.guidance.switching import adaptive_radius_m

#: A 20 m straight leg north, then east: u = north, l = east, w = down on the first leg.
LEG = WaypointPath("leg", ((0.0, 0.0, 0.0), (20.0, 0.0, 0.0), (20.0, 20.0, 0.0)))
ZIGZAG = WaypointPath(
    "zigzag",
    ((0.0, 0.0, 0.0), (4.0, 0.0, 0.0), (4.0, 3.0, -1.0), (8.0, 3.0, -1.0), (8.0, 6.0, -1.0)),
)
DT = 0.1


def _k1_over_k2(g: Guidance) -> float:
    return g.horizontal.k_d_rad_s_m / g.horizontal.k_angle_1_s


@pytest.mark.parametrize("offset_m", [0.02, -0.03, 0.05])
def test_los_law_on_a_straight_leg_with_a_known_offset(offset_m: float) -> None:
    # Robot at (5, y, 0) flying north at cruise, y east of the path. P' = (5, 0, 0), so
    # d_e = P' - P along l (east) = -y. Eq. 2: P_LOS = P' + sqrt(Δ² - y²) north, so
    # ψ_LOS = atan2(-y, sqrt(Δ² - y²)); ψ = 0, so ψ_e = ψ_LOS. The law: ψ_des =
    # atan(tan ψ_LOS + (k1/k2) d_e), ω = k2 ψ_des (not bounded here), the new direction
    # (cos ω dt, sin ω dt, 0) and the acceleration V ω along l.
    v = 0.2
    g = make_guidance(LEG, method_params("traditional", v))
    delta = g.params.lookahead_m
    y = offset_m
    _, out = step(g, initial_state(g), (5.0, y, 0.0), (v, 0.0, 0.0), DT)
    ahead = math.sqrt(delta * delta - y * y)
    psi_los = math.atan2(-y, ahead)
    psi_des = math.atan(math.tan(psi_los) + _k1_over_k2(g) * -y)
    omega = g.horizontal.k_angle_1_s * psi_des
    assert abs(omega) < g.params.max_turn_rate_rad_s
    assert out.d_e_m == pytest.approx(-y, abs=1e-12)
    assert out.h_e_m == pytest.approx(0.0, abs=1e-12)
    assert out.proj_ned_m == pytest.approx((5.0, 0.0, 0.0), abs=1e-12)
    assert out.los_ned_m == pytest.approx((5.0 + ahead, 0.0, 0.0), abs=1e-12)
    assert out.psi_e_rad == pytest.approx(psi_los, abs=1e-12)
    assert out.gamma_e_rad == pytest.approx(0.0, abs=1e-12)
    want_vel = (v * math.cos(omega * DT), v * math.sin(omega * DT), 0.0)
    assert out.vel_ned_m_s == pytest.approx(want_vel, abs=1e-12)
    assert out.accel_ned_m_s2 == pytest.approx((0.0, v * omega, 0.0), abs=1e-12)
    assert out.speed_m_s == v
    assert out.yaw_rad == pytest.approx(0.0, abs=1e-12)
    # The correction turns the robot towards the path: west when it is east of it.
    assert math.copysign(1.0, out.vel_ned_m_s[1]) == -math.copysign(1.0, y)


@pytest.mark.parametrize("offset_m", [0.05, -0.2])
def test_eq6_heading_on_a_straight_leg(offset_m: float) -> None:
    # Eq. 6: n ∝ m (P' - P) + u, so ψ_ref = atan(m d_e) with d_e = -y; the law as above.
    v = 0.3
    g = make_guidance(LEG, method_params("adaptive-heading", v))
    m = g.params.m_1_m
    y = offset_m
    _, out = step(g, initial_state(g), (5.0, y, 0.0), (v, 0.0, 0.0), DT)
    psi_ref = math.atan(m * -y)
    psi_des = math.atan(math.tan(psi_ref) + _k1_over_k2(g) * -y)
    omega = g.horizontal.k_angle_1_s * psi_des
    assert out.psi_e_rad == pytest.approx(psi_ref, abs=1e-12)
    assert out.accel_ned_m_s2 == pytest.approx((0.0, v * omega, 0.0), abs=1e-12)


def test_vertical_offset_is_corrected_in_the_normal_plane() -> None:
    # The robot 3 cm above a level path (z = -0.03, NED): h_e = P' - P along w (down) = +0.03,
    # and the law turns it down, by the same design as the lateral plane.
    v = 0.2
    g = make_guidance(LEG, method_params("traditional", v))
    delta = g.params.lookahead_m
    h = 0.03
    _, out = step(g, initial_state(g), (5.0, 0.0, -h), (v, 0.0, 0.0), DT)
    gamma_los = math.atan2(h, math.sqrt(delta * delta - h * h))
    gamma_des = math.atan(math.tan(gamma_los) + _k1_over_k2(g) * h)
    omega = g.vertical.k_angle_1_s * gamma_des
    assert abs(omega) < g.params.max_turn_rate_rad_s
    assert out.h_e_m == pytest.approx(h, abs=1e-12)
    assert out.d_e_m == pytest.approx(0.0, abs=1e-12)
    assert out.gamma_e_rad == pytest.approx(gamma_los, abs=1e-12)
    assert out.accel_ned_m_s2 == pytest.approx((0.0, 0.0, v * omega), abs=1e-12)


@pytest.mark.parametrize("method", METHODS)
def test_the_turn_rate_is_bounded(method: str) -> None:
    # Flying straight away from the path's direction at 90° (east, 3 m off): the law asks for
    # more than the bound, so the direction turns by exactly ω_max dt and |a| = V ω_max.
    v = 0.5
    g = make_guidance(LEG, method_params(method, v))
    wmax = g.params.max_turn_rate_rad_s
    _, out = step(g, initial_state(g), (5.0, 3.0, 0.0), (0.0, v, 0.0), DT)
    vx, vy, vz = out.vel_ned_m_s
    turned = math.acos(max(-1.0, min(1.0, vy / v)))
    assert turned == pytest.approx(wmax * DT, abs=1e-12)
    assert math.hypot(vx, vy, vz) == pytest.approx(v, abs=1e-12)
    assert math.hypot(*out.accel_ned_m_s2) == pytest.approx(v * wmax, abs=1e-12)
    assert vx > 0.0  # the short way, towards the path's direction


@pytest.mark.parametrize("method", METHODS)
def test_the_approach_angle_is_bounded_far_from_the_path(method: str) -> None:
    # 30 m east of the path, flying at the path: the desired direction is the bound
    # max_approach_angle (80°) from u, never straight across, so the robot keeps moving along
    # the path. Aligned with n_des, the step does not turn (no acceleration).
    v = 0.4
    g = make_guidance(LEG, method_params(method, v))
    a = g.params.max_approach_angle_rad
    n_des = (math.cos(a), -math.sin(a), 0.0)
    _, out = step(g, initial_state(g), (5.0, 30.0, 0.0), (v * n_des[0], v * n_des[1], 0.0), DT)
    assert out.vel_ned_m_s == pytest.approx((v * n_des[0], v * n_des[1], 0.0), abs=1e-9)
    assert out.accel_ned_m_s2 == pytest.approx((0.0, 0.0, 0.0), abs=1e-9)


def _fly(
    g: Guidance, pos: tuple[float, float, float], vel: tuple[float, float, float], n: int
) -> list[tuple[tuple[float, float, float], GuidanceOutput]]:
    """The closed loop of the paper's kinematic model at the commanded velocity."""
    state = initial_state(g, pos)
    out_list = []
    for _ in range(n):
        state, out = step(g, state, pos, vel, DT)
        out_list.append((pos, out))
        if out.done:
            break
        vel = out.vel_ned_m_s
        pos = (pos[0] + DT * vel[0], pos[1] + DT * vel[1], pos[2] + DT * vel[2])
    return out_list


STRAIGHT = WaypointPath("straight", ((0.0, 0.0, 0.0), (200.0, 0.0, 0.0)))


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("offset", [(0.0, 15.0, 0.0), (0.0, -8.0, 4.0), (0.0, 2.0, -3.0)])
def test_converges_from_a_large_offset(method: str, offset: tuple[float, float, float]) -> None:
    v = 1.0
    g = make_guidance(STRAIGHT, method_params(method, v))
    start = (10.0 + offset[0], offset[1], offset[2])
    flown = _fly(g, start, (v, 0.0, 0.0), 1500)
    errs = [distance_to_path_m(STRAIGHT, p) for p, _ in flown]
    north = [p[0] for p, _ in flown]
    # Always forward along the path, and on it (within 1 cm, for good) well before the end.
    assert all(b > a for a, b in itertools.pairwise(north))
    assert not flown[-1][1].done
    settled = len(errs)
    while settled > 0 and errs[settled - 1] < 0.01:
        settled -= 1
    assert settled < len(errs)
    assert north[settled] < 150.0


def test_eq5_radius_is_the_switchers_at_the_robots_speed() -> None:
    # The paper method reports Eq. 5's radius for the waypoint ending the segment, at the
    # robot's speed (cruise while it has none).
    g = make_guidance(ZIGZAG, method_params("paper", 0.3))
    p = g.params
    theta = ZIGZAG.corner_angles_rad[1]
    for vel, speed in (((0.4, 0.0, 0.0), 0.4), ((0.0, 0.0, 0.0), 0.3)):
        _, out = step(g, initial_state(g), (1.0, 0.1, 0.0), vel, DT)
        want = adaptive_radius_m(p.r0_m, p.r_min_m, p.k_m, p.a_s_m, p.b_1_rad, speed, theta)
        assert out.acceptance_radius_m == want


def test_switches_inside_the_circle_and_holds_at_the_end() -> None:
    g = make_guidance(ZIGZAG, method_params("traditional", 0.2))
    st0 = initial_state(g)
    st1, out = step(g, st0, (1.0, 0.1, 0.0), (0.2, 0.0, 0.0), DT)
    assert st1 == st0
    assert out.switched_at == -1
    # Within R0 = 0.5 m of waypoint 1 (4, 0, 0): on to segment 1.
    st2, out = step(g, st0, (3.6, 0.0, 0.0), (0.2, 0.0, 0.0), DT)
    assert (st2.segment, st2.done, out.switched_at, out.segment) == (1, False, 1, 1)
    # Past waypoint 1 along-track, near the line, outside the circle: the missed-circle rule.
    st3, out = step(g, st0, (4.6, 0.2, 0.0), (0.2, 0.0, 0.0), DT)
    assert (st3.segment, out.switched_at) == (1, 1)
    # At the last waypoint: done, zero velocity, and done from then on.
    last = GuidanceState(segment=3)
    st4, out = step(g, last, (8.0, 5.9, -1.0), (0.0, 0.2, 0.0), DT)
    assert st4.done and out.done and out.switched_at == 4
    assert out.vel_ned_m_s == (0.0, 0.0, 0.0)
    assert out.dist_to_wp_m == pytest.approx(0.1, abs=1e-12)
    _, out = step(g, st4, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), DT)
    assert out.done and out.switched_at == -1


def test_corner_speed_profile_brakes_to_a_crawl_at_the_end() -> None:
    # With corner_speed, no fillet: v = min(V, sqrt(v_end² + 2 a_max s_to_go)) towards the
    # last waypoint, v_end = corner_speed_min_ratio × V / 4 there.
    p = method_params("traditional", 0.5, corner_speed=True, end_radius_m=0.05)
    g = make_guidance(STRAIGHT, p)
    v_end = p.corner_speed_min_ratio * 0.25 * p.speed_m_s
    for x in (10.0, 199.9, 199.5, 199.0):
        _, out = step(g, initial_state(g), (x, 0.0, 0.0), (0.0, 0.0, 0.0), DT)
        want = min(p.speed_m_s, math.sqrt(v_end**2 + 2.0 * p.max_accel_m_s2 * (200.0 - x)))
        assert out.speed_m_s == pytest.approx(want, abs=1e-12)
        assert math.hypot(*out.vel_ned_m_s) == pytest.approx(want, abs=1e-12)


def test_on_the_arc_the_turn_is_fed_forward() -> None:
    # improved: on the fillet of LEG's right-angle corner, exactly on the arc and flying along
    # its tangent at V, the errors are zero and the command is the arc's centripetal
    # acceleration V²/r towards its centre, with the direction turned by (V/r) dt.
    v = 0.5
    g = make_guidance(LEG, method_params("improved", v))
    f = g.fillets[1]
    assert f is not None
    r, phi = f.radius_m, 0.4 * f.turn_rad
    cx, cy, _ = f.center_ned_m
    # The corner turns from north to east about the centre east-south of... (cx, cy): the arc
    # starts due west of the centre and the robot is at angle φ along it.
    pos = (cx + r * math.sin(phi), cy - r * math.cos(phi), 0.0)
    tangent = (math.cos(phi), math.sin(phi), 0.0)
    vel = (v * tangent[0], v * tangent[1], 0.0)
    _, out = step(g, GuidanceState(segment=1), pos, vel, DT)
    assert out.d_e_m == pytest.approx(0.0, abs=1e-12)
    assert out.psi_e_rad == pytest.approx(0.0, abs=1e-12)
    a = out.accel_ned_m_s2
    assert math.hypot(*a) == pytest.approx(v * v / r, rel=1e-9)
    to_centre = (cx - pos[0], cy - pos[1])
    assert (a[0] * to_centre[0] + a[1] * to_centre[1]) / (r * math.hypot(*a)) == pytest.approx(
        1.0, abs=1e-9
    )
    turned = math.atan2(out.vel_ned_m_s[1], out.vel_ned_m_s[0]) - phi
    assert turned == pytest.approx(v / r * DT, rel=1e-9)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
@pytest.mark.parametrize("k", range(6))
def test_any_non_finite_input_is_refused(bad: float, k: int) -> None:
    g = make_guidance(ZIGZAG, method_params("traditional", 0.2))
    values = [1.0, 0.1, 0.0, 0.2, 0.0, 0.0]
    values[k] = bad
    pos = (values[0], values[1], values[2])
    vel = (values[3], values[4], values[5])
    with pytest.raises(GuidanceError, match="not finite"):
        step(g, initial_state(g), pos, vel, DT)


@pytest.mark.parametrize("dt", [0.0, -0.1])
def test_a_non_positive_period_is_refused(dt: float) -> None:
    g = make_guidance(ZIGZAG, method_params("traditional", 0.2))
    with pytest.raises(GuidanceError, match="dt_s"):
        step(g, initial_state(g), (1.0, 0.0, 0.0), (0.2, 0.0, 0.0), dt)


@pytest.mark.parametrize(
    ("pos", "vel"),
    [
        ((1.0e150, -1.0e150, 5.0e-324), (0.2, 0.0, 0.0)),
        ((1.0, 0.0, 0.0), (1.0e150, -1.0e150, 5.0e-324)),
    ],
)
def test_extreme_finite_inputs_are_not_refused(
    pos: tuple[float, float, float], vel: tuple[float, float, float]
) -> None:
    g = make_guidance(ZIGZAG, method_params("traditional", 0.2))
    _, out = step(g, initial_state(g), pos, vel, DT)
    assert all(math.isfinite(c) for c in out.vel_ned_m_s)


_coord = st.floats(-15.0, 15.0, allow_nan=False)
_vel = st.floats(-1.5, 1.5, allow_nan=False)


@settings(max_examples=300, deadline=None)
@given(
    method=st.sampled_from(METHODS),
    corner_speed=st.booleans(),
    segment=st.integers(0, len(ZIGZAG.segments) - 1),
    pos=st.tuples(_coord, _coord, _coord),
    vel=st.tuples(_vel, _vel, _vel),
)
def test_properties_of_every_step(
    method: str,
    corner_speed: bool,
    segment: int,
    pos: tuple[float, float, float],
    vel: tuple[float, float, float],
) -> None:
    v = 0.4
    g = make_guidance(ZIGZAG, method_params(method, v, corner_speed=corner_speed))
    state, out = step(g, GuidanceState(segment=segment), pos, vel, DT)
    values = [*out.vel_ned_m_s, *out.accel_ned_m_s2, out.d_e_m, out.h_e_m, out.psi_e_rad]
    assert all(math.isfinite(x) for x in values)
    if out.done:
        assert out.vel_ned_m_s == (0.0, 0.0, 0.0)
        return
    # One waypoint per step at most, in order.
    assert state.segment in (segment, segment + 1)
    assert out.segment == state.segment
    # The setpoint's speed is the commanded one, never above cruise.
    assert 0.0 < out.speed_m_s <= v
    assert math.hypot(*out.vel_ned_m_s) == pytest.approx(out.speed_m_s, rel=1e-12)
    assert -math.pi < out.psi_e_rad <= math.pi
    speed_now = math.hypot(*vel)
    if speed_now > 1e-3 and not g.fillets:
        # On a segment the direction turns by at most ω_max dt.
        n = tuple(c / speed_now for c in vel)
        cos_t = sum(a * b for a, b in zip(n, out.vel_ned_m_s, strict=True)) / out.speed_m_s
        turned = math.acos(max(-1.0, min(1.0, cos_t)))
        assert turned <= g.params.max_turn_rate_rad_s * DT + 1e-9


def _drift_offsets(integral: bool, drift_m_s: float) -> list[float]:
    """|d| on a straight leg flown from its start in the kinematic model (the commanded
    velocity, integrated) with a steady crosswind drift east added to every position step."""
    v, dt = 0.5, 0.05
    path = WaypointPath("s", ((0.0, 0.0, 0.0), (30.0, 0.0, 0.0)))
    g = make_guidance(path, method_params("improved", v, cross_track_integral=integral))
    state, pos, vel = initial_state(g), (0.0, 0.0, 0.0), (v, 0.0, 0.0)
    offsets = []
    for _ in range(int(20.0 / dt)):
        state, out = step(g, state, pos, vel, dt)
        vel = out.vel_ned_m_s
        pos = (pos[0] + dt * vel[0], pos[1] + dt * (vel[1] + drift_m_s), pos[2] + dt * vel[2])
        offsets.append(abs(pos[1]))
    return offsets


def test_cross_track_integral_removes_the_standing_offset_in_a_crosswind() -> None:
    # A drift of 20 % of the cruise speed across the leg: without the integral the law leans
    # into it only as far as a standing offset makes it (about 6.5 cm); with it, the offset is
    # within 2 cm from 5 s after the leg starts, and goes to zero.
    after_5_s = int(5.0 / 0.05)
    without = _drift_offsets(False, 0.1)
    with_integral = _drift_offsets(True, 0.1)
    assert min(without[after_5_s:]) > 0.05
    assert max(with_integral[after_5_s:]) <= 0.02
    assert with_integral[-1] < 0.001


def test_cross_track_integral_winds_up_on_a_leg_and_resets_on_a_switch() -> None:
    g = make_guidance(ZIGZAG, method_params("paper", 0.3, cross_track_integral=True))
    state = initial_state(g)
    assert state.integral_sigma == 0.0  # a hand-over (a new state) starts at zero
    # 5 cm east of the first leg, flying along it: σ grows by dt V d_e / (d_e² + Δ²) a step.
    state, _ = step(g, state, (1.0, 0.05, 0.0), (0.3, 0.0, 0.0), DT)
    delta = g.params.lookahead_m
    assert state.integral_sigma == pytest.approx(DT * 0.3 * -0.05 / (0.05**2 + delta**2))
    for _ in range(200):
        state, _ = step(g, state, (1.0, 0.05, 0.0), (0.3, 0.0, 0.0), DT)
    # Bounded: |κ σ| <= integral_max_m.
    bound = g.params.integral_max_m / g.params.integral_kappa_m
    assert state.integral_sigma == pytest.approx(-bound)
    # A switch (inside waypoint 1's circle) resets it.
    state, out = step(g, state, (3.7, 0.0, 0.0), (0.3, 0.0, 0.0), DT)
    assert out.switched_at == 1
    assert abs(state.integral_sigma) < 1e-3


def test_cross_track_integral_is_frozen_while_the_turn_is_saturated() -> None:
    g = make_guidance(LEG, method_params("traditional", 0.5, cross_track_integral=True))
    state = GuidanceState(segment=0, integral_sigma=0.1)
    new, _ = step(g, state, (5.0, 3.0, 0.0), (0.0, 0.5, 0.0), DT)
    assert new.integral_sigma == 0.1
