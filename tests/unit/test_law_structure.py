"""The law's own bookkeeping: records built field by field, tables derived once per guidance."""

from __future__ import annotations

import dataclasses
import inspect
import math
from collections.abc import Sequence

import pytest

from fplir_companion.errors import GuidanceError
from fplir_companion.guidance import law
from fplir_companion.guidance.fillet import arc_angle_rad, rotate
from fplir_companion.guidance.law import (
    GuidanceOutput,
    acceptance_radius_m,
    corner_speed_m_s,
    initial_state,
    make_guidance,
    step,
)
from fplir_companion.guidance.params import METHODS, method_params
from fplir_companion.guidance.path import WaypointPath

ZIGZAG = WaypointPath(
    "zigzag",
    ((0.0, 0.0, 0.0), (4.0, 0.0, 0.0), (4.0, 3.0, -1.0), (8.0, 3.0, -1.0), (8.0, 6.0, -1.0)),
)


def test_new_output_sets_each_field_from_its_own_keyword() -> None:
    names = GuidanceOutput._fields
    params = inspect.signature(law._new_output).parameters
    assert tuple(params) == names
    assert all(p.kind is inspect.Parameter.KEYWORD_ONLY for p in params.values())
    out = law._new_output(**{name: f"<{name}>" for name in names})
    assert type(out) is GuidanceOutput
    assert out._asdict() == {name: f"<{name}>" for name in names}


@pytest.mark.parametrize("method", METHODS)
def test_track_fills_in_every_field(method: str) -> None:
    g = make_guidance(ZIGZAG, method_params(method, 0.3))
    for segment in range(len(ZIGZAG.segments)):
        track = law._track(g, segment, (2.0, 0.5, -0.2), 0.3)
        values = {f.name: getattr(track, f.name) for f in dataclasses.fields(track)}
        assert values["segment"] == segment
        assert 0.0 <= values["proj_along_m"] <= ZIGZAG.segments[segment].length_m


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("speed_m_s", [0.2, 1.5])
def test_corner_table_is_the_switching_rule(method: str, speed_m_s: float) -> None:
    p = method_params(method, speed_m_s, corner_speed=True, end_radius_m=0.1)
    g = make_guidance(ZIGZAG, p)
    last = len(ZIGZAG.waypoints_ned_m) - 1
    for wp, corner in enumerate(g._corners):
        angle = ZIGZAG.corner_angles_rad[wp]
        f = g.fillets[wp] if g.fillets else None
        assert corner.angle_rad == angle
        assert corner.speed_m_s == corner_speed_m_s(p, angle)
        assert corner.tangent_m == (f.tangent_m if f is not None else 0.0)
        if wp == last:
            assert (corner.fixed_radius_m, corner.lead_m) == (0.1, 0.0)
        elif f is not None:
            assert (corner.fixed_radius_m, corner.lead_m) == (f.tangent_m, f.tangent_m)
        elif p.switcher == "fixed":
            assert (corner.fixed_radius_m, corner.lead_m) == (p.r0_m, 0.0)
        else:
            assert corner.fixed_radius_m is None
            assert corner.lead_m == 0.0
            if wp > 0:
                # Eq. 5 at the robot's speed, as the switcher computes it for the segment
                # ending at the waypoint (no segment ends at the first).
                track = law._track(g, wp - 1, ZIGZAG.waypoints_ned_m[wp - 1], 0.4)
                assert track.acceptance_radius_m == acceptance_radius_m(p, 0.4, angle)


def test_derived_tables_follow_the_parameters() -> None:
    g = make_guidance(ZIGZAG, method_params("paper", 0.2))
    assert g == make_guidance(ZIGZAG, method_params("paper", 0.2))
    assert "_limits" not in repr(g)
    faster = dataclasses.replace(g, params=method_params("paper", 0.8))
    assert faster._limits.speed_m_s == 0.8
    assert faster._corners[1].speed_m_s == 0.8
    assert faster._legs[0].end_speed_m_s == 0.8
    assert g._limits.speed_m_s == 0.2
    assert [
        (leg.start_ned_m, leg.end_ned_m, leg.length_m, leg.u, leg.yaw_rad) for leg in g._legs
    ] == [(s.start_ned_m, s.end_ned_m, s.length_m, s.u, s.yaw_rad) for s in ZIGZAG.segments]
    assert [(leg.frame.u, leg.frame.l, leg.frame.w) for leg in g._legs] == [
        (s.u, s.l, s.w) for s in ZIGZAG.segments
    ]


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("los_next_segment", [False, True])
def test_leg_table_is_the_corner_table(method: str, los_next_segment: bool) -> None:
    p = method_params(method, 0.5, corner_speed=True, los_next_segment=los_next_segment)
    g = make_guidance(ZIGZAG, p)
    segs = ZIGZAG.segments
    last = len(segs) - 1
    for i, leg in enumerate(g._legs):
        start, end = g._corners[i], g._corners[i + 1]
        f = g.fillets[i] if g.fillets else None
        assert (leg.arc.fillet if leg.arc is not None else None) is f
        assert leg.end_radius_m == end.fixed_radius_m
        if end.fixed_radius_m is None:
            assert leg.eq5_angle_term == p.b_1_rad * (math.pi - 2.0 * end.angle_rad)
        assert leg.switch_along_m == segs[i].length_m - end.lead_m
        assert leg.brake_along_m == segs[i].length_m - end.tangent_m
        crawl = p.corner_speed_min_ratio * 0.25 * p.speed_m_s
        assert leg.end_speed_m_s == (crawl if i == last else end.speed_m_s)
        assert leg.start_tangent_m == start.tangent_m
        assert leg.start_speed_m_s == (None if i == 0 else start.speed_m_s)
        nxt = segs[i + 1] if los_next_segment and i < last else None
        assert leg.next_segment == nxt


def test_arc_frame_fills_in_every_field_and_turns_the_fillet_frame() -> None:
    g = make_guidance(ZIGZAG, method_params("improved", 0.5))
    leg = g._legs[1]
    arc = leg.arc
    assert arc is not None
    fil = arc.fillet
    for frac in (0.0, 0.3, 0.7):
        phi = frac * fil.turn_rad
        c, s = math.cos(phi), math.sin(phi)
        rho = rotate(fil.rho_entry, fil.axis, c, s)
        r = fil.radius_m
        cx, cy, cz = fil.center_ned_m
        pos = (cx + r * rho[0], cy + r * rho[1], cz + r * rho[2])
        frame = law._arc_frame(leg.frame, arc, pos, (0.3, 0.2, 0.0), 0.36, 0.5)
        values = {f.name: getattr(frame, f.name) for f in dataclasses.fields(frame)}
        phi_robot = arc_angle_rad(fil, pos)[0]
        c, s = math.cos(max(phi_robot, 0.0)), math.sin(max(phi_robot, 0.0))
        # The precomputed Rodrigues terms give ``fillet.rotate``'s vectors to the bit.
        assert values["u"] == rotate(fil.u_in, fil.axis, c, s)
        assert values["l"] == rotate(fil.l_in, fil.axis, c, s)
        assert values["w"] == rotate(fil.w_in, fil.axis, c, s)
        rho = rotate(fil.rho_entry, fil.axis, c, s)
        assert values["arc_point_ned_m"] == (cx + r * rho[0], cy + r * rho[1], cz + r * rho[2])
        assert values["axis"] == fil.axis
        assert values["rate_rad_s"] > 0.0


@pytest.mark.parametrize("method", ["adaptive-heading", "paper", "improved"])
def test_eq6_alone_is_the_blend_of_angles_at_b_1(method: str) -> None:
    # With b = 1 the law takes Eq. 6's directions as they are, forming no angle; the general
    # path blends the angles b·ψ_6 + (1 - b)·ψ_LOS and turns them back into directions.
    g = make_guidance(ZIGZAG, method_params(method, 0.3))
    assert g._limits.eq6_alone
    full = make_guidance(ZIGZAG, method_params(method, 0.3))
    object.__setattr__(full, "_limits", dataclasses.replace(full._limits, eq6_alone=False))
    seg = ZIGZAG.segments[0]
    # On the path (d_e and h_e zero, with either sign), near it and far from it.
    positions = [
        (x, y, z) for x in (0.0, 1.0, 3.9) for y in (-0.0, 0.0, 0.2) for z in (-0.0, 0.0, 0.7)
    ]
    positions += [(2.0, -30.0, 5.0), (-3.0, 0.0, 0.0), seg.end_ned_m]
    for pos in positions:
        for vel in ((0.3, 0.0, 0.0), (0.0, 0.0, 0.0), (-0.3, 0.0, -0.0), (0.1, -0.2, 0.05)):
            a = step(g, initial_state(g), pos, vel, 0.1)[1]
            b = step(full, initial_state(full), pos, vel, 0.1)[1]
            assert _floats(a) == pytest.approx(_floats(b), rel=0.0, abs=1e-12), (pos, vel)


def _floats(out: GuidanceOutput) -> list[float]:
    flat: list[float] = []
    for v in out:
        flat.extend(v if isinstance(v, tuple) else (float(v),))
    return flat


def test_state_is_kept_until_a_switch() -> None:
    g = make_guidance(ZIGZAG, method_params("traditional", 0.2))
    st0 = initial_state(g)
    st1, out = step(g, st0, (1.0, 0.1, 0.0), (0.2, 0.0, 0.0), 0.1)
    assert st1 is st0
    assert out.switched_at == -1
    st2, out = step(g, st0, (3.9, 0.0, 0.0), (0.2, 0.0, 0.0), 0.1)
    assert (st2.segment, st2.done, out.switched_at, out.segment) == (1, False, 1, 1)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
@pytest.mark.parametrize("k", range(6))
def test_any_non_finite_input_is_refused(bad: float, k: int) -> None:
    g = make_guidance(ZIGZAG, method_params("traditional", 0.2))
    values = [1.0, 0.1, 0.0, 0.2, 0.0, 0.0]
    values[k] = bad
    pos = (values[0], values[1], values[2])
    vel = (values[3], values[4], values[5])
    with pytest.raises(GuidanceError, match="not finite"):
        step(g, initial_state(g), pos, vel, 0.1)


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
    _, out = step(g, initial_state(g), pos, vel, 0.1)
    assert all(math.isfinite(c) for c in out.vel_ned_m_s)


def _angle_law(along: float, side: float, term: float, dist: float, max_rad: float) -> float:
    """The cross-track law written with angles: ψ_des = atan(tan ψ_ref + term), kept on the
    path's side, with a reference at or beyond ±90° taken as it is, bounded to ±max_rad."""
    ref = math.atan2(side, along)
    if abs(ref) >= 0.5 * math.pi:
        a = ref
    else:
        x = math.tan(ref) + term
        a = 0.0 if x * dist < 0.0 else math.atan(x)
    return max(-max_rad, min(max_rad, a))


@pytest.mark.parametrize("along", [1.0, 0.3, 1e-6, 0.0, -0.5])
@pytest.mark.parametrize("side", [0.0, 0.2, -0.7, 5.0])
@pytest.mark.parametrize(("term", "dist"), [(0.0, 0.0), (0.4, 0.5), (-0.4, -0.5), (-0.9, 0.3)])
def test_desired_slope_is_the_tangent_of_the_angle_law(
    along: float, side: float, term: float, dist: float
) -> None:
    max_rad = math.radians(80.0)
    got = law._desired_slope(along, side, term, dist, math.tan(max_rad))
    assert math.atan(got) == pytest.approx(_angle_law(along, side, term, dist, max_rad), abs=1e-12)


def _unit(x: float, y: float, z: float) -> tuple[float, float, float]:
    n = math.sqrt(x * x + y * y + z * z)
    return (x / n, y / n, z / n)


def _cross(a: Sequence[float], b: Sequence[float]) -> tuple[float, float, float]:
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


@pytest.mark.parametrize("arc_rate_rad_s", [0.0, 0.15])
@pytest.mark.parametrize(
    ("n", "n_des"),
    [
        ((1.0, 0.0, 0.0), (0.8, 0.6, 0.0)),
        ((0.6, -0.3, 0.2), (0.1, 0.9, -0.4)),
        ((0.0, 0.0, -1.0), (1.0, 0.0, 0.0)),
        ((1.0, 0.0, 0.0), (-0.9, 0.1, 0.3)),  # past 90°: the rate is bounded
        ((1.0, 0.0, 0.0), (-1.0, 0.0, 0.0)),  # straight back: about the frame's w
        ((0.3, 0.4, 0.5), (0.3, 0.4, 0.5)),  # aligned: no turn
    ],
)
def test_turn_is_rodrigues_about_n_cross_n_des(
    n: tuple[float, float, float], n_des: tuple[float, float, float], arc_rate_rad_s: float
) -> None:
    # Ω = k2·angle(n, n_des) (bounded) about n × n_des, plus the arc's rate about its axis;
    # n turns by |Ω|·dt about Ω (fillet.rotate) and the acceleration is V (Ω × n).
    g = make_guidance(ZIGZAG, method_params("improved", 0.3))
    k = g._limits
    frame = dataclasses.replace(
        g._legs[1].frame, axis=_unit(0.2, -0.1, 1.0), rate_rad_s=arc_rate_rad_s
    )
    n, n_des = _unit(*n), _unit(*n_des)
    v, dt = 0.3, 0.1
    cross = _cross(n, n_des)
    sin_a = math.sqrt(sum(c * c for c in cross))
    cos_a = sum(a * b for a, b in zip(n, n_des, strict=True))
    rate = min(k.turn_gain_1_s * math.atan2(sin_a, cos_a), k.max_turn_rate_rad_s)
    if sin_a > 1e-9:
        axis = tuple(c / sin_a for c in cross)
    elif cos_a < 0.0:
        axis = frame.w
    else:
        axis = (0.0, 0.0, 0.0)
    omega = tuple(rate * a + arc_rate_rad_s * f for a, f in zip(axis, frame.axis, strict=True))
    om = math.sqrt(sum(c * c for c in omega))
    want_n = n
    if om > 0.0:
        unit = (omega[0] / om, omega[1] / om, omega[2] / om)
        want_n = rotate(n, unit, math.cos(om * dt), math.sin(om * dt))
    want_a = tuple(v * c for c in _cross(omega, n))
    got = law._turn(k, frame, v, dt, *n, *n_des)
    assert got[:3] == pytest.approx(want_n, abs=1e-12)
    assert got[3:] == pytest.approx(want_a, abs=1e-12)
    if om > 0.0:
        assert math.dist(got[:3], n) > 1e-4  # it did turn
