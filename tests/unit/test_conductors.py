"""Conductor clearance: hand-computed geometry, brute-force property tests, the file loader,
the shipped conductors and the check report."""

from __future__ import annotations

import itertools
import math
import re
from pathlib import Path

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from fplir_companion.errors import ConfigError, GuidanceError, PathFileError
from fplir_companion.files.checks import check_report
from fplir_companion.files.conductorfile import load_conductors
from fplir_companion.files.config import CompanionConfig
from fplir_companion.files.pathfile import config_dir, load_path
from fplir_companion.guidance.conductors import (
    Conductor,
    clearance_m,
    path_clearance,
    segment_distance,
)
from fplir_companion.guidance.path import WaypointPath
from fplir_companion.guidance.vec import Vec3
from tests.unit.geometry_helpers import on_segment, sampled_distance_m, segment_samples

NORTH_WIRE = Conductor("north", ((0.0, 0.0, 0.0), (10.0, 0.0, 0.0)))

# ---------------------------------------------------------------- one position


def test_clearance_beside_and_beyond_the_end() -> None:
    # Beside the wire: |(0, 3, 4)| = 5; beyond its end at north 10: |(3, 0, 4)| = 5.
    for pos, expected in (((5.0, 3.0, 4.0), 5.0), ((13.0, 0.0, 4.0), 5.0), ((-1.0, 0.0, 0.0), 1.0)):
        d, name = clearance_m([NORTH_WIRE], pos)
        assert d == pytest.approx(expected)
        assert name == "north"


def test_clearance_picks_the_nearest_conductor_and_segment() -> None:
    # A sagging wire (north 0..20, lowest 1 m at north 10) and a straight one 2 m east.
    sag = Conductor("sag", ((0.0, 0.0, -5.0), (10.0, 0.0, -4.0), (20.0, 0.0, -5.0)))
    east = Conductor("east", ((0.0, 2.0, -5.0), (20.0, 2.0, -5.0)))
    # 0.5 m above the sag's low point: both halves slope 1 in 10, so the nearest point is
    # off the vertex, at 0.5·cos(atan 0.1) = 0.5/√1.01 = 0.497519 m; east is ≥ 2 m away.
    d, name = clearance_m([east, sag], (10.0, 0.0, -4.5))
    assert d == pytest.approx(0.497519, abs=1e-6)
    assert name == "sag"
    # 1.5 m east of the sag's support: east is 0.5 m away, the sag 1.5 m.
    d, name = clearance_m([sag, east], (0.0, 1.5, -5.0))
    assert d == pytest.approx(0.5)
    assert name == "east"


def test_no_conductors() -> None:
    assert clearance_m([], (1.0, 2.0, 3.0)) == (math.inf, "")


def test_conductor_validation() -> None:
    with pytest.raises(GuidanceError, match="needs at least 2 points, got 1"):
        Conductor("a", ((0.0, 0.0, 0.0),))
    with pytest.raises(GuidanceError, match="point 2 is not finite"):
        Conductor("a", ((0.0, 0.0, 0.0), (math.nan, 0.0, 0.0)))
    with pytest.raises(GuidanceError, match="needs a name"):
        Conductor("", ((0.0, 0.0, 0.0), (1.0, 0.0, 0.0)))


# ---------------------------------------------------------------- segment to segment

SEG_CASES = {
    # skew and perpendicular, nearest pair inside both: 2 m straight down
    "skew": (((0, 0, 0), (10, 0, 0)), ((5, -5, 2), (5, 5, 2)), 2.0, (5, 0, 0), (5, 0, 2)),
    # skew, nearest pair at an end of the first: |(2, 0, 1)| = √5
    "skew_end": (
        ((0, 0, 0), (1, 0, 0)),
        ((3, -1, 1), (3, 1, 1)),
        math.sqrt(5),
        (1, 0, 0),
        (3, 0, 1),
    ),
    # crossing
    "crossing": (((0, 0, 0), (2, 2, 0)), ((0, 2, 0), (2, 0, 0)), 0.0, (1, 1, 0), (1, 1, 0)),
    # parallel and overlapping: 1 m apart everywhere on north 3..10
    "parallel": (((0, 0, 0), (10, 0, 0)), ((3, 1, 0), (20, 1, 0)), 1.0, None, None),
    # collinear with a gap of 2 m
    "collinear": (((0, 0, 0), (10, 0, 0)), ((15, 0, 0), (12, 0, 0)), 2.0, (10, 0, 0), (12, 0, 0)),
    # a point against a segment: |(0, 3, 4)| = 5
    "point": (((5, 3, 4), (5, 3, 4)), ((0, 0, 0), (10, 0, 0)), 5.0, (5, 3, 4), (5, 0, 0)),
    # two points: |(1, 2, 2)| = 3
    "points": (((0, 0, 0), (0, 0, 0)), ((1, 2, 2), (1, 2, 2)), 3.0, (0, 0, 0), (1, 2, 2)),
}


@pytest.mark.parametrize("case", sorted(SEG_CASES))
def test_segment_distance_hand_cases(case: str) -> None:
    (p0, p1), (q0, q1), expected, on_p, on_q = SEG_CASES[case]
    f = [tuple(float(x) for x in v) for v in (p0, p1, q0, q1)]
    d, pp, qq = segment_distance(*f)  # type: ignore[arg-type]
    assert d == pytest.approx(expected, abs=1e-12)
    assert math.dist(pp, qq) == pytest.approx(d, abs=1e-12)
    if on_p is not None:
        assert pp == pytest.approx(on_p, abs=1e-12)
        assert qq == pytest.approx(on_q, abs=1e-12)
    # Symmetric in the two segments and in their directions.
    assert segment_distance(f[3], f[2], f[1], f[0])[0] == pytest.approx(expected, abs=1e-12)  # type: ignore[arg-type]


N_SAMPLES = 401  # per segment: a sample within L/800 of every point


def _brute_bounds(p: np.ndarray, q: np.ndarray, slack_m: float) -> tuple[float, float]:
    """[lower, upper] bounds of the true distance from the sampled point sets.

    The sampled minimum is an upper bound; every point is within half a sample spacing of a
    sample and distance is 1-Lipschitz in each point, so minus ``slack_m`` it is a lower one.
    """
    grid = sampled_distance_m(p, q)
    return grid - slack_m, grid


coord = st.floats(-10.0, 10.0, allow_nan=False)
point = st.tuples(coord, coord, coord)


@st.composite
def segment_pairs(draw: st.DrawFn) -> tuple[Vec3, Vec3, Vec3, Vec3]:
    p0, p1 = draw(point), draw(point)
    kind = draw(st.sampled_from(["free", "near_parallel", "shared_end"]))
    if kind == "free":
        return p0, p1, draw(point), draw(point)
    if kind == "shared_end":
        return p0, p1, p1, draw(point)
    # Nearly parallel: the other segment is a shifted, slightly bent copy (ill-conditioned).
    off = draw(point)
    tilt = draw(st.tuples(*[st.floats(-1e-6, 1e-6)] * 3))
    scale = draw(st.floats(-2.0, 2.0))
    q0 = tuple(p0[k] + off[k] for k in range(3))
    q1 = tuple(q0[k] + scale * (p1[k] - p0[k]) + tilt[k] for k in range(3))
    return p0, p1, q0, q1  # type: ignore[return-value]


@pytest.mark.slow
@settings(max_examples=150, deadline=None)
@given(segment_pairs())
@example(  # crossing at a microradian: the end points decide, to a micrometre
    (
        (0.0, 0.0, 0.0),
        (0.0, 1.0, 0.0),
        (0.0, 0.0, 3.41454021912314e-07),
        (0.0, 1.0, -6.58320589780019e-07),
    )
)
def test_segment_distance_against_brute_force(seg: tuple[Vec3, Vec3, Vec3, Vec3]) -> None:
    p0, p1, q0, q1 = seg
    d, pp, qq = segment_distance(p0, p1, q0, q1)
    slack = (math.dist(p0, p1) + math.dist(q0, q1)) / (2 * (N_SAMPLES - 1))
    lo, hi = _brute_bounds(
        segment_samples(p0, p1, N_SAMPLES), segment_samples(q0, q1, N_SAMPLES), slack
    )
    # Within a microradian of parallel the stationary point is not solved for (ill-conditioned)
    # and the end-point candidates are exact only to about a micrometre per metre of length.
    tol = 1e-6 * max(1.0, math.dist(p0, p1), math.dist(q0, q1))
    assert lo - tol <= d <= hi + tol
    assert math.dist(pp, qq) == pytest.approx(d, abs=1e-9)
    assert on_segment(pp, p0, p1) and on_segment(qq, q0, q1)


@pytest.mark.slow
@settings(max_examples=40, deadline=None)
@given(
    st.lists(point, min_size=2, max_size=4, unique=True),
    st.lists(st.lists(point, min_size=2, max_size=3), min_size=1, max_size=3),
)
def test_path_clearance_against_brute_force(wps: list[Vec3], wires: list[list[Vec3]]) -> None:
    if any(math.dist(a, b) <= 1e-3 for a, b in itertools.pairwise(wps)):
        return  # a path needs distinct consecutive waypoints
    path = WaypointPath("p", tuple(wps))
    conds = [Conductor(f"c{i}", tuple(w)) for i, w in enumerate(wires)]
    d, name, where = path_clearance(path, conds)
    p = np.concatenate([segment_samples(a, b, N_SAMPLES) for a, b in itertools.pairwise(wps)])
    best_lo, best_hi = math.inf, math.inf
    for w in wires:
        q = np.concatenate([segment_samples(a, b, N_SAMPLES) for a, b in itertools.pairwise(w)])
        longest = max(math.dist(a, b) for a, b in itertools.pairwise(wps))
        longest_w = max(math.dist(a, b) for a, b in itertools.pairwise(w))
        lo, hi = _brute_bounds(p, q, (longest + longest_w) / (2 * (N_SAMPLES - 1)))
        best_lo, best_hi = min(best_lo, lo), min(best_hi, hi)
    assert best_lo - 1e-9 <= d <= best_hi + 1e-9
    # The reported point is on the path and really that far from the named conductor.
    assert any(on_segment(where, a, b) for a, b in itertools.pairwise(wps))
    named = next(c for c in conds if c.name == name)
    assert clearance_m([named], where)[0] == pytest.approx(d, abs=1e-9)


def test_path_clearance_hand_case() -> None:
    # An L path at 2 m up over a wire along east at north 5, 1 m up: the first leg (north
    # 0..10, east 0) passes straight over it, 1 m clear, at (5, 0, -2).
    path = WaypointPath("l", ((0.0, 0.0, -2.0), (10.0, 0.0, -2.0), (10.0, 10.0, -2.0)))
    wire = Conductor("w", ((5.0, -20.0, -1.0), (5.0, 20.0, -1.0)))
    d, name, where = path_clearance(path, [wire])
    assert d == pytest.approx(1.0)
    assert name == "w"
    assert where == pytest.approx((5.0, 0.0, -2.0))
    assert path_clearance(path, []) == (math.inf, "", (0.0, 0.0, -2.0))


# ---------------------------------------------------------------- the shipped conductors

SHIPPED = config_dir() / "conductors" / "line-approach.toml"
LINE_APPROACH = config_dir() / "paths" / "line-approach.toml"


def test_line_approach_passes_between_its_conductors() -> None:
    conds = load_conductors(SHIPPED)
    assert [c.name for c in conds] == ["phase-A", "phase-B", "phase-C"]
    # The climb (0, 0, -3) -> (2, 0, -6) stays at east 0 and reaches the wires' height
    # (down -4.5) halfway, at (1, 0, -4.5): 1.8 m from phase-A (east -1.8) on one side and
    # 1.6 m from phase-B (east 1.6) on the other. Elsewhere it is farther: over phase-B at
    # ≥ 1.73 m (the descent 1.15 m east of it, 1.3 m above), and 1.7 m above phase-C
    # (down -4.1) on the last leg (down -5.8).
    d, name, where = path_clearance(load_path(LINE_APPROACH), conds)
    assert d == pytest.approx(1.6)
    assert name == "phase-B"
    assert where == pytest.approx((1.0, 0.0, -4.5))
    assert d >= CompanionConfig().safety.min_clearance_m
    a_east, b_east = conds[0].points_ned_m[0][1], conds[1].points_ned_m[0][1]
    assert a_east < where[1] < b_east
    assert clearance_m([conds[0]], where)[0] == pytest.approx(1.8)
    last = load_path(LINE_APPROACH).waypoints_ned_m[-1]
    assert clearance_m([conds[2]], last)[0] == pytest.approx(1.7)


# ---------------------------------------------------------------- the file loader

GOOD = """frame = "local_ned"
[[conductor]]
name = "phase-A"
points_ned_m = [[0.0, -1.0, -6.0], [30.0, -1.0, -6.5]]
[[conductor]]
name = "earth"
points_ned_m = [[0.0, 0.0, -9.0], [15, 0.0, -8.5], [30.0, 0.0, -9.0]]
"""


def test_good_file(tmp_path: Path) -> None:
    f = tmp_path / "c.toml"
    f.write_text(GOOD)
    a, earth = load_conductors(f)
    assert a == Conductor("phase-A", ((0.0, -1.0, -6.0), (30.0, -1.0, -6.5)))
    assert earth.points_ned_m[1] == (15.0, 0.0, -8.5)


BAD = {
    "bad_toml": ("[[conductor]", "bad TOML"),
    "unknown_top": (
        GOOD.replace('frame = "local_ned"', "voltage_kv = 110"),
        "voltage_kv: unknown key",
    ),
    "frame": (GOOD.replace("local_ned", "wgs84"), "frame: must be one of local_ned"),
    "none": ('frame = "local_ned"\n', "conductor: missing"),
    "not_tables": ("conductor = [1, 2]\n", "conductor: must be a non-empty array of tables"),
    "unknown_key": (
        GOOD.replace('name = "earth"', 'name = "earth"\nvoltage_kv = 110'),
        "conductor[2].voltage_kv: unknown key",
    ),
    "no_name": (GOOD.replace('name = "earth"\n', ""), "conductor[2].name: missing"),
    "empty_name": (GOOD.replace('"earth"', '""'), "conductor[2].name: must be a non-empty string"),
    "duplicate": (
        GOOD.replace('"earth"', '"phase-A"'),
        "conductor[2].name: 'phase-A' is already conductor[1]",
    ),
    "no_points": (
        GOOD.replace("points_ned_m = [[0.0, -1.0, -6.0], [30.0, -1.0, -6.5]]\n", ""),
        "conductor[1].points_ned_m: missing",
    ),
    "one_point": (
        GOOD.replace(", [30.0, -1.0, -6.5]]", "]"),
        "conductor[1].points_ned_m: must be a list of at least 2 points",
    ),
    "short_point": (
        GOOD.replace("[30.0, -1.0, -6.5]", "[30.0, -1.0]"),
        "conductor[1].points_ned_m[1]: must be a list of 3 numbers",
    ),
    "nan": (
        GOOD.replace("[15, 0.0, -8.5]", "[15, nan, -8.5]"),
        "conductor[2].points_ned_m[1][1]: must be finite",
    ),
    "text": (
        GOOD.replace("[15, 0.0, -8.5]", '[15, 0.0, "low"]'),
        "conductor[2].points_ned_m[1][2]: must be a number",
    ),
    "bool": (
        GOOD.replace("[15, 0.0, -8.5]", "[true, 0.0, -8.5]"),
        "conductor[2].points_ned_m[1][0]: must be a number",
    ),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_file(case: str, tmp_path: Path) -> None:
    text, expected = BAD[case]
    f = tmp_path / "c.toml"
    f.write_text(text)
    with pytest.raises(ConfigError, match=re.escape(f"{f}: {expected}")):
        load_conductors(f)


def test_unreadable(tmp_path: Path) -> None:
    f = tmp_path / "missing.toml"
    with pytest.raises(ConfigError, match=re.escape(f"{f}: cannot read")):
        load_conductors(f)


# ---------------------------------------------------------------- the check report


def test_check_report_clear() -> None:
    # Length: 3 + √13 + √4.25 + √4.5625 + √4.49 + 4 = 3 + 3.6056 + 2.0616 + 2.1360 + 2.1190 + 4
    # = 16.92 m.
    ok, line = check_report(str(LINE_APPROACH), str(SHIPPED), 1.5)
    assert ok
    assert line == (
        f"{LINE_APPROACH}: ok: line-approach, 7 waypoints, 16.92 m, corner angles "
        "[146.3, 101.6, 109.9, 152.1, 160.7] deg, clearance 1.60 m to 'phase-B' at "
        "(1.00, 0.00, -4.50) NED m (minimum 1.50 m)"
    )


def test_check_report_too_close() -> None:
    ok, line = check_report(str(LINE_APPROACH), str(SHIPPED), 1.75)
    assert not ok
    assert line == (
        f"{LINE_APPROACH}: too close: 1.60 m to 'phase-B' at (1.00, 0.00, -4.50) NED m, "
        "below the minimum clearance 1.75 m"
    )


def test_check_report_without_conductors_reads_any_format() -> None:
    plan = Path(__file__).resolve().parents[1] / "data" / "line-approach.plan"
    ok, line = check_report(str(plan), None, 1.5)
    assert ok
    # The TAKEOFF is the take-off height and the LAND on_done: 3 waypoints of the 5 items.
    assert line.startswith(f"{plan}: ok: line-approach, 3 waypoints, ")


def test_check_report_bad_input(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="min_clearance_m: must be a finite number >= 0"):
        check_report(str(LINE_APPROACH), None, math.nan)
    with pytest.raises(PathFileError, match="cannot read"):
        check_report(str(tmp_path / "none.plan"), None, 0.5)
    with pytest.raises(ConfigError, match=re.escape(f"{tmp_path / 'none.toml'}: cannot read")):
        check_report(str(LINE_APPROACH), str(tmp_path / "none.toml"), 0.5)
