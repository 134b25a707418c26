"""Hand-computed geometry: corner angles, projection, LOS point (Eq. 2), Eq. 5, fillets."""

from __future__ import annotations

import itertools
import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fplir_companion.errors import GuidanceError
from fplir_companion.guidance.fillet import make_fillets
from fplir_companion.guidance.law import initial_state, make_guidance, step
from fplir_companion.guidance.params import method_params
from fplir_companion.guidance.path import WaypointPath, distance_to_path_m, nearest_segment, project
from fplir_companion.guidance.switching import adaptive_radius_m, sig

NORTH = WaypointPath("north", ((0.0, 0.0, 0.0), (10.0, 0.0, 0.0), (10.0, 10.0, 0.0)))


def test_corner_angles_hand_computed() -> None:
    # A right angle in the horizontal plane, then straight on.
    p = WaypointPath("p", ((0, 0, 0), (10, 0, 0), (10, 10, 0), (10, 20, 0)))
    assert p.corner_angles_rad[1] == pytest.approx(math.pi / 2)
    assert p.corner_angles_rad[2] == pytest.approx(math.pi)
    # A 3-D corner: up 1 m then north 1 m is also a right angle; a 45-degree V.
    q = WaypointPath("q", ((0, 0, 0), (0, 0, -1), (1, 0, -1), (0, 0, -2)))
    assert q.corner_angles_rad[1] == pytest.approx(math.pi / 2)
    assert q.corner_angles_rad[2] == pytest.approx(math.pi / 4)


def test_path_frame_of_level_and_vertical_segments() -> None:
    p = WaypointPath("c", ((0, 0, 0), (0, 0, -4), (8, 0, -4)))
    climb, level = p.segments
    assert climb.u == pytest.approx((0, 0, -1))
    assert level.l == pytest.approx((0, 1, 0))  # right of north is east
    assert level.w == pytest.approx((0, 0, 1))  # level: w is down
    assert climb.l == pytest.approx((0, 1, 0))  # borrowed from the level segment
    assert climb.yaw_rad == pytest.approx(0.0)


def test_projection_and_distances() -> None:
    seg = NORTH.segments[0]
    assert project(seg, (3.0, 2.0, -1.0)) == pytest.approx(3.0)
    assert distance_to_path_m(NORTH, (3.0, 2.0, 0.0)) == pytest.approx(2.0)
    assert distance_to_path_m(NORTH, (12.0, 5.0, 0.0)) == pytest.approx(2.0)
    assert nearest_segment(NORTH, (9.0, 8.0, 0.0)) == 1


def test_bad_paths_are_refused() -> None:
    with pytest.raises(GuidanceError, match="at least 2 waypoints"):
        WaypointPath("x", ((0.0, 0.0, 0.0),))
    with pytest.raises(GuidanceError, match="zero-length"):
        WaypointPath("x", ((0, 0, 0), (1, 0, 0), (1, 0, 0)))
    with pytest.raises(GuidanceError, match="not finite"):
        WaypointPath("x", ((0, 0, 0), (math.nan, 0, 0)))


def test_los_point_eq2_hand_computed() -> None:
    g = make_guidance(NORTH, method_params("traditional", 0.2))
    # 0.3 m east of the path: the sphere of 0.5 m cuts it 0.4 m ahead of P' = (2, 0, 0).
    _, out = step(g, initial_state(g), (2.0, 0.3, 0.0), (0.2, 0.0, 0.0), 0.1)
    assert out.proj_ned_m == pytest.approx((2.0, 0.0, 0.0))
    assert out.los_ned_m == pytest.approx((2.4, 0.0, 0.0))
    assert out.d_e_m == pytest.approx(-0.3)  # the path is on the robot's left (-l)
    # Farther than the lookahead: the documented fallback P_LOS = P'.
    _, out = step(g, initial_state(g), (2.0, 3.0, 0.0), (0.2, 0.0, 0.0), 0.1)
    assert out.los_ned_m == pytest.approx((2.0, 0.0, 0.0))


def test_sigmoid_and_eq5_hand_computed() -> None:
    assert sig(0.0) == 0.0
    assert sig(1e6) == pytest.approx(1.0)
    assert sig(-1e6) == pytest.approx(-1.0)
    # R0 = 0.5, k = 0.2, a = 2, b = 1, V = 0.2; values worked by hand from Eq. 5.
    expected = {
        math.pi / 3: 0.623827,
        math.pi / 2: 0.539475,
        2 * math.pi / 3: 0.437449,
        math.pi: 0.324225,
    }
    for theta, r in expected.items():
        assert adaptive_radius_m(0.5, 0.2, 0.2, 2.0, 1.0, 0.2, theta) == pytest.approx(r, abs=1e-5)
    # R_min wins when the sigmoid term would shrink the circle below it.
    assert adaptive_radius_m(0.5, 0.2, 1.0, 2.0, 1.0, 0.2, math.pi) == pytest.approx(0.2)


def test_fillet_tangent_and_radius() -> None:
    p = WaypointPath("r", ((0, 0, 0), (10, 0, 0), (10, 10, 0)))
    f = make_fillets(p, (0.5, 0.5, 0.5), lateral_accel_m_s2=1.0, min_radius_m=0.02)[1]
    assert f is not None
    # r = V²/a = 0.25 m; right angle: T = r / tan(45°) = r; centre 0.25 m inside the corner.
    assert f.radius_m == pytest.approx(0.25)
    assert f.tangent_m == pytest.approx(0.25)
    assert f.center_ned_m == pytest.approx((9.75, 0.25, 0.0))
    assert f.turn_rad == pytest.approx(math.pi / 2)


def test_switch_at_circle_and_when_the_circle_is_missed() -> None:
    g = make_guidance(NORTH, method_params("traditional", 0.2))
    s, out = step(g, initial_state(g), (9.6, 0.0, 0.0), (0.2, 0.0, 0.0), 0.1)
    assert (s.segment, out.switched_at) == (1, 1)
    # 0.8 m off, past P_1 along-track: outside the 0.5 m circle, but it still switches.
    s, out = step(g, initial_state(g), (10.2, -0.8, 0.0), (0.2, 0.0, 0.0), 0.1)
    assert (s.segment, out.switched_at) == (1, 1)
    # Far off the line and past P_1: no switch, it first closes on P_1.
    s, out = step(g, initial_state(g), (14.0, -6.0, 0.0), (0.2, 0.0, 0.0), 0.1)
    assert (s.segment, out.switched_at) == (0, -1)


def test_last_waypoint_ends_the_path_with_a_hold() -> None:
    g = make_guidance(NORTH, method_params("traditional", 0.2))
    s, out = step(g, initial_state(g, (10.0, 9.8, 0.0)), (10.0, 9.8, 0.0), (0, 0.2, 0), 0.1)
    assert s.done and out.done
    assert out.vel_ned_m_s == (0.0, 0.0, 0.0)
    assert out.switched_at == 2


coord = st.floats(min_value=-30.0, max_value=30.0, allow_nan=False)


@settings(max_examples=200, deadline=None)
@given(n=coord, e=coord, d=coord, vn=coord, ve=coord, vd=coord)
def test_los_point_on_segment_line_at_lookahead(
    n: float, e: float, d: float, vn: float, ve: float, vd: float
) -> None:
    path = WaypointPath("s", ((-50.0, -20.0, 0.0), (50.0, 20.0, -10.0), (60.0, 60.0, -10.0)))
    g = make_guidance(path, method_params("traditional", 0.3))
    pos = (n, e, d)
    st0 = initial_state(g)
    _, out = step(g, st0, pos, (vn, ve, vd), 0.1)
    seg = path.segments[out.segment]
    dist_line = math.dist(pos, out.proj_ned_m)
    if out.segment == 0 and dist_line < 0.5 and 0.5 < project(seg, pos) < seg.length_m - 1.0:
        # On the segment's line (collinear with its ends) and at Δ from the robot.
        assert math.dist(pos, out.los_ned_m) == pytest.approx(0.5, abs=1e-9)
        off = [out.los_ned_m[k] - seg.start_ned_m[k] for k in range(3)]
        t = sum(off[k] * seg.u[k] for k in range(3))
        assert (
            math.dist(out.los_ned_m, tuple(seg.start_ned_m[k] + t * seg.u[k] for k in range(3)))
            < 1e-9
        )
    for x in (*out.vel_ned_m_s, *out.accel_ned_m_s2, out.yaw_rad):
        assert math.isfinite(x)


@pytest.mark.slow
@settings(max_examples=100, deadline=None)
@given(
    starts=st.lists(st.tuples(coord, coord, coord), min_size=1, max_size=1),
    method=st.sampled_from(["traditional", "paper", "improved"]),
)
def test_switcher_never_goes_backwards_and_setpoints_stay_finite(
    starts: list[tuple[float, float, float]], method: str
) -> None:
    from fplir_companion.files.pathfile import default_path_file, load_path
    from fplir_companion.sim.experiments import simulate_kinematic

    path = load_path(default_path_file())
    run = simulate_kinematic(path, method_params(method, 0.5), start_ned_m=starts[0])
    segs = [o.segment for o in run.outputs]
    assert all(b - a in (0, 1) for a, b in itertools.pairwise(segs))
    reached = sorted(run.switch_times_s)
    assert reached == list(range(1, len(reached) + 1))  # in order, none skipped
    speed_cap = 0.5 + 1e-9
    for o in run.outputs:
        assert all(math.isfinite(x) for x in (*o.vel_ned_m_s, *o.accel_ned_m_s2))
        assert math.hypot(*o.vel_ned_m_s) <= speed_cap


def test_a_path_that_turns_straight_back_has_no_arc_there_and_is_flown_to_its_end() -> None:
    from fplir_companion.sim.experiments import simulate_kinematic

    path = WaypointPath("back", ((0.0, 0.0, -2.0), (5.0, 0.0, -2.0), (1.0, 0.0, -2.0)), 0.2)
    assert path.corner_angles_rad[1] == pytest.approx(0.0, abs=1e-12)
    assert make_fillets(path, (0.2, 0.2, 0.2), 1.0, 0.1) == (None, None, None)
    for method in ("traditional", "improved"):
        run = simulate_kinematic(path, method_params(method, 0.2))
        assert run.metrics.completed, method
        # Turning back at 0.2 m/s: the vehicle overshoots the reversal by less than a metre.
        assert max(p[0] for p in run.pos_ned_m) < 5.0 + 1.0, method
