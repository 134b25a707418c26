"""Line geometry: catenary spans and towers, their distances against hand values and dense
sampling, ``point_along``, the conductor files that declare them and the shipped two-span line."""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fplir_companion.cli.main import main
from fplir_companion.errors import ConfigError, GuidanceError
from fplir_companion.files.conductorfile import load_conductors
from fplir_companion.files.pathfile import config_dir
from fplir_companion.guidance.conductors import (
    SEGMENT_TOL_M,
    Conductor,
    Obstacle,
    Tower,
    clearance_m,
    path_clearance,
    point_along,
)
from fplir_companion.guidance.path import WaypointPath
from fplir_companion.guidance.vec import Vec3, cross
from tests.unit.geometry_helpers import on_segment, sampled_distance_m, segment_samples

TWO_SPANS = config_dir() / "conductors" / "two-spans.toml"
LINE_APPROACH = config_dir() / "conductors" / "line-approach.toml"

#: A1 of the shipped line: 60 m north at 12 m up, 1.5 m sag.
A1 = Conductor("A1", ((0.0, 1.0, -12.0), (60.0, 1.0, -12.0)), sag_m=1.5)


def span(
    p0: Vec3, heading_rad: float, span_m: float, rise_m: float, sag_m: float, name: str = "s"
) -> Conductor:
    """A catenary from ``p0`` over ``span_m`` horizontally along ``heading_rad``, rising ``rise_m``."""
    p1 = (
        p0[0] + span_m * math.cos(heading_rad),
        p0[1] + span_m * math.sin(heading_rad),
        p0[2] - rise_m,
    )
    return Conductor(name, (p0, p1), sag_m=sag_m)


def samples(c: Conductor, n: int) -> tuple[np.ndarray, float]:
    """``n`` points of ``c`` evenly spaced along its arc length, and the spacing (m)."""
    at = np.linspace(0.0, c.length_m, n)
    return np.array([point_along(c, float(s))[0] for s in at]), c.length_m / (n - 1)


def horizontal_m(a: Vec3, b: Vec3) -> float:
    return math.hypot(b[0] - a[0], b[1] - a[1])


def at_horizontal(c: Conductor, u_m: float) -> Vec3:
    """The point of ``c`` whose horizontal distance from its first point is ``u_m`` (bisection)."""
    p0 = c.points_ned_m[0]
    lo, hi = 0.0, c.length_m
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if horizontal_m(p0, point_along(c, mid)[0]) < u_m:
            lo = mid
        else:
            hi = mid
    return point_along(c, 0.5 * (lo + hi))[0]


def in_plane_normal(tangent: Vec3) -> Vec3:
    """The unit normal of the curve in its vertical plane (tangent × horizontal lateral)."""
    h = math.hypot(tangent[0], tangent[1])
    lateral = (-tangent[1] / h, tangent[0] / h, 0.0)
    return cross(tangent, lateral)


# ---------------------------------------------------------------- the catenary's shape


def test_equal_heights_lowest_point_is_the_sag_below_the_chord_midpoint() -> None:
    # By symmetry the middle of the arc is the horizontal mid-point and the lowest point.
    mid, tangent = point_along(A1, A1.length_m / 2)
    assert mid == pytest.approx((30.0, 1.0, -10.5), abs=1e-9)
    assert tangent == pytest.approx((1.0, 0.0, 0.0), abs=1e-12)
    pts, _ = samples(A1, 2001)
    assert pts[:, 2].max() == pytest.approx(-10.5, abs=1e-9)  # down: the largest is the lowest
    # a(cosh(L/2a) - 1) = sag, the textbook form.
    a = A1.catenary_a_m
    assert a is not None
    assert a * (math.cosh(30.0 / a) - 1.0) == pytest.approx(1.5, rel=1e-12)


SPANS = {
    "level": ((0.0, 1.0, -12.0), 0.0, 60.0, 0.0, 1.5),
    "rising": ((5.0, -3.0, -10.0), 0.7, 50.0, 8.0, 2.0),
    "falling_deep": ((-2.0, 4.0, -30.0), 2.5, 40.0, -12.0, 15.0),
    "steep": ((0.0, 0.0, 0.0), -1.2, 20.0, 25.0, 1.0),
    "taut": ((0.0, 0.0, -10.0), 0.3, 80.0, 3.0, 1e-4),
    "vertex_outside": ((0.0, 0.0, -5.0), 1.0, 30.0, 10.0, 0.3),
}


@pytest.mark.parametrize("case", sorted(SPANS))
def test_passes_through_both_attachments(case: str) -> None:
    c = span(*SPANS[case])
    p0, p1 = c.points_ned_m
    assert point_along(c, 0.0)[0] == pytest.approx(p0, abs=1e-9)
    assert point_along(c, c.length_m)[0] == pytest.approx(p1, abs=1e-9)
    assert c.distance_m(p0) == pytest.approx(0.0, abs=1e-9)
    assert c.distance_m(p1) == pytest.approx(0.0, abs=1e-9)


@pytest.mark.parametrize("case", sorted(SPANS))
def test_sag_is_chord_to_curve_at_the_horizontal_midpoint(case: str) -> None:
    c = span(*SPANS[case])
    p0, p1 = c.points_ned_m
    mid = at_horizontal(c, horizontal_m(p0, p1) / 2)
    chord_down = 0.5 * (p0[2] + p1[2])
    assert mid[2] - chord_down == pytest.approx(c.sag_m, rel=1e-9, abs=1e-9)


@pytest.mark.parametrize("case", sorted(SPANS))
def test_it_is_a_catenary(case: str) -> None:
    # The catenary's intrinsic equation: the slope tan θ grows linearly with arc length, by
    # 1/a per metre. And the tangent is the derivative of the points, and a unit vector.
    c = span(*SPANS[case])
    a = c.catenary_a_m
    assert a is not None
    at = np.linspace(0.0, c.length_m, 41)
    slopes = []
    for s in at:
        p, t = point_along(c, float(s))
        assert math.hypot(*t) == pytest.approx(1.0, abs=1e-12)
        slopes.append(-t[2] / math.hypot(t[0], t[1]))
        h = 1e-5 * c.length_m
        lo, hi = max(float(s) - h, 0.0), min(float(s) + h, c.length_m)
        diff = np.subtract(point_along(c, hi)[0], point_along(c, lo)[0]) / (hi - lo)
        # One-sided at the ends: off by up to curvature x step, and the curvature is <= 1/a.
        assert diff == pytest.approx(t, abs=h / a + 1e-7)
        assert c.distance_m(p) == pytest.approx(0.0, abs=1e-9)
    assert np.diff(slopes) / np.diff(at) == pytest.approx(np.full(40, 1.0 / a), rel=1e-6)


def test_arc_length_of_a_shallow_span_is_the_parabola_approximation() -> None:
    # chord + 8 s² / (3 L) = 60 + 8·2.25/180 = 60.1; the next term, -32 s⁴/(5 L³), is 1.5e-4.
    assert A1.length_m == pytest.approx(60.0 + 8.0 * 1.5**2 / (3.0 * 60.0), abs=2e-4)
    assert A1.length_m < 60.1
    # And a polyline's length is the sum of its pieces: 3 + 4 (with a repeated point).
    poly = Conductor("p", ((0.0, 0.0, 0.0), (3.0, 0.0, 0.0), (3.0, 0.0, 0.0), (3.0, 4.0, 0.0)))
    assert poly.length_m == 7.0
    assert not poly.is_catenary and poly.catenary_a_m is None


# ---------------------------------------------------------------- point_along


def test_point_along_a_polyline() -> None:
    poly = Conductor("p", ((0.0, 0.0, 0.0), (3.0, 0.0, 0.0), (3.0, 0.0, 0.0), (3.0, 4.0, 0.0)))
    assert point_along(poly, 0.0) == ((0.0, 0.0, 0.0), (1.0, 0.0, 0.0))
    assert point_along(poly, 1.5) == ((1.5, 0.0, 0.0), (1.0, 0.0, 0.0))
    # At a vertex: the piece that starts there (the zero-length one skipped).
    assert point_along(poly, 3.0) == ((3.0, 0.0, 0.0), (0.0, 1.0, 0.0))
    assert point_along(poly, 5.0) == ((3.0, 2.0, 0.0), (0.0, 1.0, 0.0))
    assert point_along(poly, 7.0) == ((3.0, 4.0, 0.0), (0.0, 1.0, 0.0))
    assert point_along(poly, 7.0 + 1e-12)[0] == (3.0, 4.0, 0.0)


def test_point_along_refuses_what_is_not_along() -> None:
    with pytest.raises(GuidanceError, match=r"'A1': -0.5 m is not along it \(0 .. 60.100 m\)"):
        point_along(A1, -0.5)
    with pytest.raises(GuidanceError, match="is not along it"):
        point_along(A1, 61.0)
    with pytest.raises(GuidanceError, match="is not along it"):
        point_along(A1, math.nan)
    with pytest.raises(GuidanceError, match="'p': has no length"):
        point_along(Conductor("p", ((1.0, 2.0, 3.0), (1.0, 2.0, 3.0))), 0.0)


# ---------------------------------------------------------------- point to catenary


def test_point_distance_by_hand() -> None:
    # 0.5 m above the lowest point (the radius of curvature there is a = 300 m): 0.5 m.
    assert A1.distance_m((30.0, 1.0, -11.0)) == pytest.approx(0.5, abs=1e-9)
    # Straight out of the plane, beside the lowest point: 3 m.
    assert A1.distance_m((30.0, 4.0, -10.5)) == pytest.approx(3.0, abs=1e-9)
    # Beyond the end along the chord, nearest to the attachment: |(-4, 3, 0)| = 5 m (the
    # tangent there points down, away, so the end is the nearest point).
    assert A1.distance_m((-4.0, 4.0, -12.0)) == pytest.approx(5.0, abs=1e-9)


@pytest.mark.parametrize("case", sorted(SPANS))
@pytest.mark.parametrize("offset_m", [-0.4, -0.05, 0.001, 0.3])
def test_offset_along_the_normal_is_the_offset(case: str, offset_m: float) -> None:
    c = span(*SPANS[case])
    for frac in (0.1, 0.37, 0.5, 0.81):
        p, t = point_along(c, frac * c.length_m)
        n = in_plane_normal(t)
        q = (p[0] + offset_m * n[0], p[1] + offset_m * n[1], p[2] + offset_m * n[2])
        assert c.distance_m(q) == pytest.approx(abs(offset_m), abs=1e-9)
        # Out of the plane, by Pythagoras.
        h = math.hypot(t[0], t[1])
        w = (q[0] - 2.0 * t[1] / h, q[1] + 2.0 * t[0] / h, q[2])
        assert c.distance_m(w) == pytest.approx(math.hypot(offset_m, 2.0), abs=1e-9)


def test_two_nearest_points_above_a_deep_span() -> None:
    # 60 m with 20 m sag: a ≈ 25 m. High above the vertex, past its centre of curvature, the
    # distance along the span has two minima, one on each side, and a maximum at the vertex.
    c = Conductor("deep", ((0.0, 0.0, -30.0), (60.0, 0.0, -30.0)), sag_m=20.0)
    a = c.catenary_a_m
    assert a is not None and 20.0 < a < 30.0
    above = (30.0, 0.0, -10.0 - 3.0 * a)  # vertex at down -10
    d = c.distance_m(above)
    assert d < 3.0 * a - 1.0  # not the vertex
    pts, h = samples(c, 40001)
    brute = sampled_distance_m(pts, above)
    assert brute - h / 2 - 1e-9 <= d <= brute + 1e-9
    # Off-centre, the two minima differ: the global one is still found.
    off = (31.5, 0.0, above[2])
    brute = sampled_distance_m(pts, off)
    assert brute - h / 2 - 1e-9 <= c.distance_m(off) <= brute + 1e-9


@st.composite
def spans(draw: st.DrawFn) -> Conductor:
    coord = st.floats(-20.0, 20.0)
    return span(
        (draw(coord), draw(coord), draw(coord)),
        draw(st.floats(-math.pi, math.pi)),
        draw(st.floats(5.0, 100.0)),
        draw(st.floats(-15.0, 15.0)),
        draw(st.floats(0.01, 25.0)),
    )


@st.composite
def points_near(draw: st.DrawFn, c: Conductor) -> Vec3:
    """A point within some tens of metres of span ``c``, in coordinates of its plane."""
    p0, p1 = c.points_ned_m
    L = horizontal_m(p0, p1)
    hn, he = (p1[0] - p0[0]) / L, (p1[1] - p0[1]) / L
    u = draw(st.floats(-15.0, L + 15.0))
    w = draw(st.sampled_from([0.0, draw(st.floats(-10.0, 10.0))]))
    up = draw(st.floats(-c.sag_m - 20.0, 40.0))
    return (p0[0] + u * hn - w * he, p0[1] + u * he + w * hn, p0[2] - up)


N_DENSE = 8001


@pytest.mark.slow
@settings(max_examples=80, deadline=None)
@given(st.data())
def test_point_distance_against_dense_sampling(data: st.DataObject) -> None:
    c = data.draw(spans())
    pts, h = samples(c, N_DENSE)
    for _ in range(5):
        p = data.draw(points_near(c))
        brute = sampled_distance_m(pts, p)
        # The sampled minimum is reached; every curve point is within h/2 of a sample along
        # the arc, and distance is 1-Lipschitz in arc length.
        assert brute - h / 2 - 1e-9 <= c.distance_m(p) <= brute + 1e-9


@settings(max_examples=60, deadline=None)
@given(spans(), st.floats(0.0, 1.0))
def test_points_on_the_curve_are_on_it(c: Conductor, frac: float) -> None:
    p, _ = point_along(c, frac * c.length_m)
    assert c.distance_m(p) == pytest.approx(0.0, abs=1e-9)


# ---------------------------------------------------------------- segment to catenary


def point_segment_distances(pts: np.ndarray, a: Vec3, b: Vec3) -> np.ndarray:
    """Exact distances from each row of ``pts`` to the segment a-b."""
    av, d = np.asarray(a), np.subtract(b, a)
    dd = float(d @ d)
    t = np.zeros(len(pts)) if dd == 0.0 else np.clip((pts - av) @ d / dd, 0.0, 1.0)
    out: np.ndarray = np.linalg.norm(pts - (av + t[:, None] * d), axis=1)
    return out


def test_segment_distance_by_hand() -> None:
    # Across the span, east-west, 0.5 m above the lowest point.
    d, where = A1.segment_distance_m((30.0, -10.0, -11.0), (30.0, 10.0, -11.0))
    assert d == pytest.approx(0.5, abs=SEGMENT_TOL_M)
    assert where == pytest.approx((30.0, 1.0, -11.0), abs=1e-3)
    # Through the curve: 0.
    d, where = A1.segment_distance_m((30.0, 1.0, -20.0), (30.0, 1.0, 0.0))
    assert d == pytest.approx(0.0, abs=SEGMENT_TOL_M)
    assert where == pytest.approx((30.0, 1.0, -10.5), abs=1e-3)
    # Along the chord, 2 m east: nearest at the attachments, 2 m.
    d, _ = A1.segment_distance_m((0.0, 3.0, -12.0), (60.0, 3.0, -12.0))
    assert d == pytest.approx(2.0, abs=SEGMENT_TOL_M)
    # A point segment is the point distance.
    d, where = A1.segment_distance_m((20.0, 5.0, -9.0), (20.0, 5.0, -9.0))
    assert d == pytest.approx(A1.distance_m((20.0, 5.0, -9.0)), abs=SEGMENT_TOL_M)
    assert where == (20.0, 5.0, -9.0)


@pytest.mark.slow
@settings(max_examples=60, deadline=None)
@given(st.data())
def test_segment_distance_against_dense_sampling(data: st.DataObject) -> None:
    c = data.draw(spans())
    pts, h = samples(c, N_DENSE)
    for _ in range(3):
        a = data.draw(points_near(c))
        b = data.draw(st.one_of(points_near(c), st.just(a)))
        d, where = c.segment_distance_m(a, b)
        brute = float(point_segment_distances(pts, a, b).min())
        # Never below the truth (a real pair of points), at most SEGMENT_TOL_M above it.
        assert brute - h / 2 - 1e-9 <= d <= brute + SEGMENT_TOL_M
        # The reported point is on a-b and that far from the span.
        assert on_segment(where, a, b)
        assert c.distance_m(where) == pytest.approx(d, abs=SEGMENT_TOL_M)


def test_segment_close_along_a_deep_span() -> None:
    # A chord-parallel leg 0.2 m under a deep span's attachments, and one tangent to the
    # lowest point: the bound still closes to the tolerance.
    c = Conductor("deep", ((0.0, 0.0, -30.0), (60.0, 0.0, -30.0)), sag_m=20.0)
    pts, h = samples(c, 40001)
    for a, b in (
        ((0.0, 0.0, -29.8), (60.0, 0.0, -29.8)),
        ((-10.0, 0.0, -10.0), (70.0, 0.0, -10.0)),
        ((30.0, -5.0, -10.0), (30.0, 5.0, -10.0)),
    ):
        d, _ = c.segment_distance_m(a, b)
        brute = float(point_segment_distances(pts, a, b).min())
        assert brute - h / 2 - 1e-9 <= d <= brute + SEGMENT_TOL_M


# ---------------------------------------------------------------- towers

T = Tower("T", (10.0, 20.0, 0.0), (2.0, 4.0, 12.0))  # north 9..11, east 18..22, down -12..0


def test_tower_box() -> None:
    assert T.box_ned_m == ((9.0, 18.0, -12.0), (11.0, 22.0, 0.0))
    assert T.contains((10.0, 20.0, -6.0))
    assert not T.contains((11.0, 20.0, -6.0))  # on a face


@pytest.mark.parametrize(
    ("pos", "expected"),
    [
        ((10.0, 20.0, -6.0), 0.0),  # inside: 0, the simplest for a clearance
        ((11.0, 21.0, -12.0), 0.0),  # on a top corner
        ((14.0, 20.0, -6.0), 3.0),  # 3 m north of the north face
        ((10.0, 15.0, -6.0), 3.0),  # 3 m west of the west face
        ((10.0, 20.0, -14.5), 2.5),  # 2.5 m above the top
        ((10.0, 20.0, 1.0), 1.0),  # under the base (below ground)
        ((14.0, 26.0, -6.0), 5.0),  # beside a vertical edge: |(3, 4)|
        ((13.0, 24.0, -13.0), 3.0),  # beyond the top corner: |(2, 2, 1)|
    ],
)
def test_tower_point_distance_by_hand(pos: Vec3, expected: float) -> None:
    assert T.distance_m(pos) == pytest.approx(expected, abs=1e-12)


@pytest.mark.parametrize(
    ("a", "b", "expected", "where"),
    [
        # Through the box: 0, where it enters.
        ((0.0, 20.0, -6.0), (20.0, 20.0, -6.0), 0.0, (9.0, 20.0, -6.0)),
        # Over the top, 2 m above it, crossing the whole box.
        ((10.0, 0.0, -14.0), (10.0, 40.0, -14.0), 2.0, (10.0, 18.0, -14.0)),
        # Past a vertical edge diagonally: nearest the corner (11, 22), line n + e = 36 at
        # |(11, 22) - (12.5, 23.5)| = 1.5·√2.
        ((16.0, 20.0, -6.0), (9.0, 27.0, -6.0), 1.5 * math.sqrt(2.0), (12.5, 23.5, -6.0)),
        # Ends short of the box: the end point, 2 m from the north face.
        ((20.0, 20.0, -6.0), (13.0, 20.0, -6.0), 2.0, (13.0, 20.0, -6.0)),
        # A point segment.
        ((14.0, 26.0, -6.0), (14.0, 26.0, -6.0), 5.0, (14.0, 26.0, -6.0)),
        # Along east at north 12, 1 m above the top, ending 8 m short of the west face:
        # the end, |(1, 8, 1)|.
        ((12.0, 0.0, -13.0), (12.0, 10.0, -13.0), math.hypot(1.0, 1.0, 8.0), (12.0, 10.0, -13.0)),
        # Skew past the top's north-east corner: north 12, east 16 -> 24 while climbing from
        # down -14 to -12. Beyond the corner (11, 22, -12) by x in east the excesses are
        # (1, x, 1/2 - x/4): least at x = 2/17, |(1, 2/17, 8/17)|² = 21/17.
        (
            (12.0, 16.0, -14.0),
            (12.0, 24.0, -12.0),
            math.sqrt(21.0 / 17.0),
            (12.0, 22.0 + 2.0 / 17.0, -12.5 + 0.5 / 17.0),
        ),
    ],
)
def test_tower_segment_distance_by_hand(a: Vec3, b: Vec3, expected: float, where: Vec3) -> None:
    d, on = T.segment_distance_m(a, b)
    assert d == pytest.approx(expected, abs=1e-12)
    assert on == pytest.approx(where, abs=1e-9)
    assert T.segment_distance_m(b, a)[0] == pytest.approx(expected, abs=1e-12)


coord = st.floats(-10.0, 40.0)
point = st.tuples(coord, coord, st.floats(-30.0, 10.0))


@settings(max_examples=150, deadline=None)
@given(point, point)
def test_tower_segment_distance_against_dense_sampling(a: Vec3, b: Vec3) -> None:
    n = 4001
    pts = segment_samples(a, b, n)
    lo, hi = np.asarray(T.box_ned_m[0]), np.asarray(T.box_ned_m[1])
    brute = float(np.linalg.norm(pts - np.clip(pts, lo, hi), axis=1).min())
    d, on = T.segment_distance_m(a, b)
    slack = math.dist(a, b) / (2 * (n - 1))
    assert brute - slack - 1e-9 <= d <= brute + 1e-9
    assert T.distance_m(on) == pytest.approx(d, abs=1e-9)


def test_tower_validation() -> None:
    with pytest.raises(GuidanceError, match=r"'t': size must be > 0"):
        Tower("t", (0.0, 0.0, 0.0), (1.0, 0.0, 3.0))
    with pytest.raises(GuidanceError, match="base is not finite"):
        Tower("t", (0.0, math.inf, 0.0), (1.0, 1.0, 3.0))
    with pytest.raises(GuidanceError, match="needs a name"):
        Tower("", (0.0, 0.0, 0.0), (1.0, 1.0, 3.0))


def test_conductor_sag_validation() -> None:
    three = ((0.0, 0.0, -5.0), (10.0, 0.0, -5.0), (20.0, 0.0, -5.0))
    with pytest.raises(GuidanceError, match="a sag needs exactly 2 points"):
        Conductor("a", three, sag_m=1.0)
    with pytest.raises(GuidanceError, match="sag_m must be a finite number >= 0"):
        Conductor("a", three[:2], sag_m=-1.0)
    with pytest.raises(GuidanceError, match="apart horizontally"):
        Conductor("a", ((0.0, 0.0, -5.0), (0.0, 0.0, -9.0)), sag_m=1.0)
    # No sag: the straight polyline, as before.
    assert not Conductor("a", three[:2], sag_m=0.0).is_catenary


# ---------------------------------------------------------------- clearance over obstacles


def test_clearance_over_conductors_and_towers() -> None:
    tower = Tower("T1", (60.0, 0.0, 0.0), (2.0, 2.0, 12.0))
    obstacles: tuple[Obstacle, ...] = (A1, tower)
    # 3 m north of T1's north face at 6 m up: the tower (A1 is ~7 m away).
    assert clearance_m(obstacles, (64.0, 0.0, -6.0)) == pytest.approx((3.0, "T1"))
    # Under A1's lowest point: A1.
    assert clearance_m(obstacles, (30.0, 1.0, -10.0)) == pytest.approx((0.5, "A1"))
    path = WaypointPath("p", ((30.0, -10.0, -11.0), (30.0, 10.0, -11.0), (63.0, 10.0, -6.0)))
    d, name, where = path_clearance(path, obstacles)
    assert d == pytest.approx(0.5, abs=SEGMENT_TOL_M)
    assert name == "A1"
    assert where == pytest.approx((30.0, 1.0, -11.0), abs=1e-3)


# ---------------------------------------------------------------- the files

GOOD = """frame = "local_ned"
[[conductor]]
name = "A1"
points_ned_m = [[0.0, 1.0, -12.0], [60.0, 1.0, -12.0]]
sag_m = 1.5
[[conductor]]
name = "earth"
points_ned_m = [[0.0, 0.0, -14.0], [30.0, 0.0, -13.5], [60.0, 0.0, -14.0]]
[[tower]]
name = "T0"
base_ned_m = [0.0, 0.0, 0.0]
size_m = [2.0, 2.0, 14.0]
[[tower]]
name = "T1"
base_ned_m = [60.0, 0.0, 0.0]
size_m = [2.0, 2.0, 14.0]
"""


def test_good_file(tmp_path: Path) -> None:
    f = tmp_path / "c.toml"
    f.write_text(GOOD)
    a1, earth, t0, t1 = load_conductors(f)
    assert a1 == A1
    assert earth == Conductor("earth", ((0.0, 0.0, -14.0), (30.0, 0.0, -13.5), (60.0, 0.0, -14.0)))
    assert t0 == Tower("T0", (0.0, 0.0, 0.0), (2.0, 2.0, 14.0))
    assert isinstance(t1, Tower) and t1.name == "T1"


def test_old_polyline_files_load_unchanged() -> None:
    conds = load_conductors(LINE_APPROACH)
    assert conds == (
        Conductor("phase-A", ((-10.0, -1.8, -4.5), (20.0, -1.8, -4.5))),
        Conductor("phase-B", ((-10.0, 1.6, -4.5), (20.0, 1.6, -4.5))),
        Conductor("phase-C", ((-10.0, 2.75, -4.1), (20.0, 2.75, -4.1))),
    )
    assert all(isinstance(c, Conductor) and not c.is_catenary for c in conds)


BAD = {
    "sag_three_points": (
        GOOD.replace(
            "[[0.0, 1.0, -12.0], [60.0, 1.0, -12.0]]",
            "[[0.0, 1.0, -12.0], [30.0, 1.0, -11.0], [60.0, 1.0, -12.0]]",
        ),
        "conductor[1].sag_m: a sagging span needs exactly 2 points_ned_m (its attachments), got 3",
    ),
    "negative_sag": (
        GOOD.replace("sag_m = 1.5", "sag_m = -1.5"),
        "conductor[1].sag_m: must be >= 0.0, got -1.5",
    ),
    "nan_sag": (GOOD.replace("sag_m = 1.5", "sag_m = nan"), "conductor[1].sag_m: must be finite"),
    "text_sag": (
        GOOD.replace("sag_m = 1.5", 'sag_m = "1.5"'),
        "conductor[1].sag_m: must be a number",
    ),
    "vertical_sag": (
        GOOD.replace("[60.0, 1.0, -12.0]]", "[0.0, 1.0, -20.0]]"),
        "conductor[1].sag_m: a sagging span needs its 2 points apart horizontally",
    ),
    "zero_size": (
        GOOD.replace("size_m = [2.0, 2.0, 14.0]", "size_m = [2.0, 2.0, 0.0]", 1),
        "tower[1].size_m[2]: must be > 0.0, got 0.0",
    ),
    "negative_size": (
        GOOD.replace("size_m = [2.0, 2.0, 14.0]", "size_m = [-2.0, 2.0, 14.0]", 1),
        "tower[1].size_m[0]: must be > 0.0, got -2.0",
    ),
    "short_size": (
        GOOD.replace("size_m = [2.0, 2.0, 14.0]", "size_m = [2.0, 14.0]", 1),
        "tower[1].size_m: must be a list of 3 numbers [north extent, east extent, height]",
    ),
    "bad_base": (
        GOOD.replace("base_ned_m = [60.0, 0.0, 0.0]", "base_ned_m = [60.0, inf, 0.0]"),
        "tower[2].base_ned_m[1]: must be finite",
    ),
    "no_size": (
        GOOD.replace("size_m = [2.0, 2.0, 14.0]\n", "", 1),
        "tower[1].size_m: missing",
    ),
    "unknown_tower_key": (
        GOOD.replace('name = "T0"', 'name = "T0"\nheight_m = 14.0'),
        "tower[1].height_m: unknown key",
    ),
    "same_name": (
        GOOD.replace('name = "T1"', 'name = "earth"'),
        "tower[2].name: 'earth' is already conductor[2]",
    ),
    "inside_tower": (
        GOOD.replace("[60.0, 1.0, -12.0]]", "[60.0, 0.5, -12.0]]"),
        "conductor[1].points_ned_m[1]: is inside tower[2] 'T1'",
    ),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_file(case: str, tmp_path: Path) -> None:
    text, expected = BAD[case]
    f = tmp_path / "c.toml"
    f.write_text(text)
    with pytest.raises(ConfigError, match=re.escape(f"{f}: {expected}")):
        load_conductors(f)


def test_towers_not_an_array_of_tables(tmp_path: Path) -> None:
    f = tmp_path / "c.toml"
    f.write_text("tower = 3\n" + GOOD.split("[[tower]]")[0])
    with pytest.raises(ConfigError, match=re.escape(f"{f}: tower: must be an array of tables")):
        load_conductors(f)


# ---------------------------------------------------------------- the shipped two-span line


def test_two_spans_is_consistent() -> None:
    a1, a2, t0, t1, t2 = load_conductors(TWO_SPANS)
    assert isinstance(a1, Conductor) and isinstance(a2, Conductor)
    assert isinstance(t0, Tower) and isinstance(t1, Tower) and isinstance(t2, Tower)
    assert a1.points_ned_m[1] == a2.points_ned_m[0]
    for c, towers in ((a1, (t0, t1)), (a2, (t1, t2))):
        assert c.sag_m == 1.5
        assert c.length_m == pytest.approx(60.0998836, abs=1e-6)
        assert point_along(c, c.length_m / 2)[0][2] == pytest.approx(-10.5, abs=1e-9)
        for p, tower in zip(c.points_ned_m, towers, strict=True):
            # At the tower's top, 1 m east of its centre: on the box, not in it.
            assert p[2] == tower.box_ned_m[0][2] == -12.0
            assert p[1] - tower.base_ned_m[1] == 1.0
            assert tower.distance_m(p) == 0.0 and not tower.contains(p)


def test_check_refuses_a_path_crossing_a1_too_close(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # East-west across the first span, 0.5 m above its lowest point (30, 1, -10.5).
    f = tmp_path / "cross.toml"
    f.write_text(
        'name = "cross-A1"\nframe = "local_ned"\n'
        "[[waypoint]]\nnorth_m = 30.0\neast_m = -10.0\ndown_m = -11.0\n"
        "[[waypoint]]\nnorth_m = 30.0\neast_m = 10.0\ndown_m = -11.0\n"
    )
    argv = ["check", "--path", str(f), "--conductors", str(TWO_SPANS), "--min-clearance", "1.0"]
    assert main(argv) == 1
    first = capsys.readouterr().out.splitlines()[0]
    assert first == (
        f"{f}: too close: 0.50 m to 'A1' at (30.00, 1.00, -11.00) NED m, "
        "below the minimum clearance 1.00 m"
    )


def test_check_names_a_tower(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    # Up past T1 (north face at 61), 1 m north of it, under the wires: T1 is nearest.
    f = tmp_path / "climb.toml"
    f.write_text(
        'name = "climb"\nframe = "local_ned"\n'
        "[[waypoint]]\nnorth_m = 62.0\neast_m = 0.0\ndown_m = -2.0\n"
        "[[waypoint]]\nnorth_m = 62.0\neast_m = 0.0\ndown_m = -8.0\n"
    )
    argv = ["check", "--path", str(f), "--conductors", str(TWO_SPANS), "--min-clearance", "1.5"]
    assert main(argv) == 1
    first = capsys.readouterr().out.splitlines()[0]
    assert "too close: 1.00 m to 'T1' at (62.00, 0.00, -2.00) NED m" in first
