"""The work-cycle planner and ``fplir-companion plan``: routes by hand geometry, the shipped
two-spans mission checked by brute-force sampling, and the refusals."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from fplir_companion.cli.main import main
from fplir_companion.errors import ConfigError
from fplir_companion.files.conductorfile import load_conductors
from fplir_companion.files.config import load_config
from fplir_companion.files.missionfile import (
    Fly,
    LandOnLine,
    LiftOff,
    Mission,
    Obstacles,
    Walk,
)
from fplir_companion.files.pathfile import config_dir, load_path
from fplir_companion.guidance.conductors import Conductor, Tower, path_clearance
from fplir_companion.guidance.params import for_vehicle, method_params
from fplir_companion.guidance.path import WaypointPath
from fplir_companion.guidance.vec import Vec3
from fplir_companion.mission.plan import (
    PlanLimits,
    PlannedFlight,
    PlannedLanding,
    PlannedLiftOff,
    PlannedWalk,
    plan_mission,
)

CONFIG = config_dir() / "companion.toml"
MISSION = config_dir() / "missions" / "two-spans.toml"
CONDUCTORS = config_dir() / "conductors" / "two-spans.toml"
MIN_CLEARANCE_M = load_config(CONFIG).safety.min_clearance_m
#: The documented hover height: min_clearance_m plus a 0.5 m margin.
HOVER_M = MIN_CLEARANCE_M + 0.5


def _one_line(err: str) -> str:
    lines = [x for x in err.splitlines() if x.strip()]
    assert len(lines) == 1, err
    assert "Traceback" not in err
    return lines[0]


# ---------------------------------------------------------------- by hand: straight spans

# Two straight spans along north at east 0, 10 m up; 2 m x 2 m towers 10 m high west of the
# line (east -2..0), touching each span at its top east edge.
L1 = Conductor("L1", ((0.0, 0.0, -10.0), (40.0, 0.0, -10.0)))
L2 = Conductor("L2", ((40.0, 0.0, -10.0), (80.0, 0.0, -10.0)))


def tower(name: str, north_m: float, height_m: float = 10.0) -> Tower:
    return Tower(name, (north_m, -1.0, 0.0), (2.0, 2.0, height_m))


SPANS = Obstacles((L1, L2), (tower("T0", 0.0), tower("T1", 40.0), tower("T2", 80.0)))
LIMITS = PlanLimits(
    min_clearance_m=1.5,
    guidance=for_vehicle(method_params("improved", 0.3), autopilot="ardupilot"),
    default_speed_m_s=0.2,
    max_speed_m_s=1.0,
    max_accel_m_s2=1.0,
)


def mission(*legs: LandOnLine | Walk | LiftOff | Fly, obstacles: Obstacles = SPANS) -> Mission:
    return Mission("hand", "hand.toml", "spans.toml", obstacles, 0.3, (0.0, 10.0, 0.0), legs)


CYCLE = (
    LandOnLine("leg[1]", "L1", 20.0),
    Walk("leg[2]", "L1", 20.0, 30.0),
    LiftOff("leg[3]", "L1", 30.0),
    LandOnLine("leg[4]", "L2", 10.0),
)


def test_the_cycle_by_hand() -> None:
    steps = plan_mission(mission(*CYCLE), LIMITS)
    assert [type(s) for s in steps] == [
        PlannedFlight,
        PlannedLanding,
        PlannedWalk,
        PlannedLiftOff,
        PlannedFlight,
        PlannedLanding,
    ]
    approach, land1, walk, lift, crossing, land2 = steps
    # Approach from the ground at (0, 10, 0): the landing point is L1 at 20 m, (20, 0, -10);
    # the hover point 2 m above it; the lead-in 2 m back along L1 (the next walk goes north).
    # The ground track (0, 10) -> (18, 0) comes within 2 m of L1 only (top -10), so the level
    # flight is at -12, the lead-in's height: climb, fly level to the lead-in, no descent.
    assert isinstance(approach, PlannedFlight)
    assert approach.kind == "approach"
    assert approach.path.waypoints_ned_m == (
        (0.0, 10.0, 0.0),
        (0.0, 10.0, -12.0),
        (18.0, 0.0, -12.0),
        (20.0, 0.0, -12.0),
    )
    assert approach.path.speed_m_s == 0.3
    assert approach.path.on_done == "hold"
    # Nearest: L1, 2 m below the lead-in.
    assert approach.clearance.distance_m == pytest.approx(2.0)
    assert approach.clearance.what == "conductor L1"
    assert 1.5 <= approach.flown_clearance_m <= 2.0
    assert isinstance(land1, PlannedLanding)
    assert land1.hover_ned_m == (20.0, 0.0, -12.0)
    assert land1.landing_ned_m == (20.0, 0.0, -10.0)
    assert land1.heading_rad == pytest.approx(0.0)
    # Other obstacles from the descent: L2 20 m, T0 and T1 19 m (the first is reported).
    assert land1.clearance.distance_m == pytest.approx(19.0)
    assert land1.clearance.what == "tower T0"
    assert isinstance(walk, PlannedWalk)
    assert (walk.from_ned_m, walk.to_ned_m, walk.length_m) == (
        (20.0, 0.0, -10.0),
        (30.0, 0.0, -10.0),
        10.0,
    )
    assert walk.clearance.distance_m == pytest.approx(9.0)  # T1's box starts at north 39
    assert walk.clearance.what == "tower T1"
    assert isinstance(lift, PlannedLiftOff)
    assert (lift.from_ned_m, lift.to_ned_m) == ((30.0, 0.0, -10.0), (30.0, 0.0, -12.0))
    assert lift.clearance.distance_m == pytest.approx(9.0)
    # The crossing: from (30, 0, -12) to above L2 at 10 m, (50, 0, -12). The track runs along
    # the line over T1 (top -10) and both spans (at -10): level at -12, the lift-off's and the
    # lead-in's height, so climb, descent and lead-in all merge into one straight segment,
    # 2 m above T1's top.
    assert isinstance(crossing, PlannedFlight)
    assert crossing.kind == "crossing"
    assert crossing.path.waypoints_ned_m == ((30.0, 0.0, -12.0), (50.0, 0.0, -12.0))
    assert crossing.clearance.distance_m == pytest.approx(2.0)
    assert crossing.flown_clearance_m == pytest.approx(2.0)  # no corner to cut
    assert isinstance(land2, PlannedLanding)
    assert land2.landing_ned_m == (50.0, 0.0, -10.0)
    assert land2.hover_ned_m == (50.0, 0.0, -12.0)


def test_a_crossing_climbs_over_a_tall_tower() -> None:
    # T1 13 m high: level flight 2 m above its top, at -15; the lift-off top (30, 0, -12)
    # climbs 3 m, and the descent to the lead-in start (48, 0, -12) is 3 m.
    tall = Obstacles((L1, L2), (tower("T0", 0.0), tower("T1", 40.0, 13.0)))
    steps = plan_mission(mission(*CYCLE, obstacles=tall), LIMITS)
    crossing = steps[4]
    assert isinstance(crossing, PlannedFlight)
    assert crossing.path.waypoints_ned_m == (
        (30.0, 0.0, -12.0),
        (30.0, 0.0, -15.0),
        (48.0, 0.0, -15.0),
        (48.0, 0.0, -12.0),
        (50.0, 0.0, -12.0),
    )
    # Nearest: the spans 2 m below the hover height, where the route starts and ends.
    assert crossing.clearance.distance_m == pytest.approx(2.0)
    # Yaw follows the segments; the vertical ones borrow the next segment's heading first.
    yaws = [s.yaw_rad for s in crossing.path.segments]
    assert yaws == pytest.approx([0.0, 0.0, 0.0, 0.0])


def test_the_descent_to_the_lead_in_faces_along_the_conductor() -> None:
    # Approach from (0, 10, 0) to L1 at 20 m with a 14 m tower beside the track: level flight
    # at -16, then down to the lead-in start (18, 0, -12). The vertical descent takes the
    # lead-in's heading (north), the climb the level flight's.
    block = Obstacles((L1, L2), (Tower("X", (9.0, 5.0, 0.0), (1.0, 1.0, 14.0)),))
    steps = plan_mission(mission(LandOnLine("leg[1]", "L1", 20.0), obstacles=block), LIMITS)
    approach = steps[0]
    assert isinstance(approach, PlannedFlight)
    assert approach.path.waypoints_ned_m == (
        (0.0, 10.0, 0.0),
        (0.0, 10.0, -16.0),
        (18.0, 0.0, -16.0),
        (18.0, 0.0, -12.0),
        (20.0, 0.0, -12.0),
    )
    level = math.atan2(-10.0, 18.0)
    yaws = [s.yaw_rad for s in approach.path.segments]
    assert yaws == pytest.approx([level, level, 0.0, 0.0])


def test_the_hover_point_too_close_to_a_tower() -> None:
    # T1 13 m high (box north 39..41, down -13..0): above L2 at 2.2 m the hover point
    # (42.2, 0, -12) is 1.2 m from it.
    tall = Obstacles((L1, L2), (tower("T1", 40.0, 13.0),))
    legs = (LandOnLine("leg[1]", "L1", 20.0), LiftOff("leg[2]", "L1", 20.0))
    legs += (LandOnLine("leg[3]", "L2", 2.2),)
    with pytest.raises(ConfigError) as info:
        plan_mission(mission(*legs, obstacles=tall), LIMITS)
    assert str(info.value) == (
        "hand.toml: leg[3] (land_on_line L2 at 2.2 m): no safe route: the hover point is "
        "1.20 m from tower T1, below safety.min_clearance_m = 1.5"
    )


def test_the_landing_point_on_a_tower() -> None:
    # L2 at 0.5 m is on T1's top face: its hover point is 2 m above that (fine), the landing
    # point itself 0 m from the tower.
    legs = (LandOnLine("leg[1]", "L2", 0.5),)
    with pytest.raises(ConfigError) as info:
        plan_mission(mission(*legs), LIMITS)
    assert str(info.value) == (
        "hand.toml: leg[1] (land_on_line L2 at 0.5 m): no safe route: the landing point is "
        "0.00 m from tower T1, below safety.min_clearance_m = 1.5"
    )


def test_a_corner_that_does_not_fit() -> None:
    # A 5 cm lead-in leaves no room for the fillet of the 29° turn onto it (the guidance would
    # shrink it below the radius the vehicle profile needs), nor for the 90° ones.
    short = PlanLimits(**{**_fields(LIMITS), "lead_in_m": 0.05})
    with pytest.raises(ConfigError) as info:
        plan_mission(mission(LandOnLine("leg[1]", "L1", 20.0)), short)
    turn = round(math.degrees(math.atan2(10.0, 19.95)))
    assert f"no safe route: its {turn}° turn at NED (19.95, 0.00, -12.00) needs a" in str(
        info.value
    )


def _fields(limits: PlanLimits) -> dict[str, object]:
    return {k: getattr(limits, k) for k in PlanLimits.__dataclass_fields__}


def test_a_walk_past_another_conductor() -> None:
    # An east-west wire ending 1 m east of L1 at north 30: a walk to 35 m passes 1 m from it.
    x = Conductor("X", ((30.0, 1.0, -10.0), (30.0, 30.0, -10.0)))
    crossed = Obstacles((L1, L2, x), ())
    legs = (LandOnLine("leg[1]", "L1", 10.0), Walk("leg[2]", "L1", 10.0, 35.0))
    with pytest.raises(ConfigError) as info:
        plan_mission(mission(*legs, obstacles=crossed), LIMITS)
    assert str(info.value) == (
        "hand.toml: leg[2] (walk L1 to 35 m): no safe route: the walk passes at "
        "NED (30.00, 0.00, -10.00) 1.00 m from conductor X, below safety.min_clearance_m = 1.5"
    )


def test_a_landing_and_a_lift_off_under_a_wire() -> None:
    # An east-west wire 3 m above L1 at north 20.
    x = Conductor("X", ((20.0, -5.0, -13.0), (20.0, 5.0, -13.0)))
    under = Obstacles((L1, x), ())
    with pytest.raises(ConfigError) as info:
        plan_mission(mission(LandOnLine("leg[1]", "L1", 20.0), obstacles=under), LIMITS)
    assert str(info.value) == (
        "hand.toml: leg[1] (land_on_line L1 at 20 m): no safe route: the hover point is "
        "1.00 m from conductor X, below safety.min_clearance_m = 1.5"
    )
    # Walking to 19 m keeps sqrt(1 + 9) m from it; the lift-off's top (19, 0, -12) is
    # sqrt(1 + 1) m from it.
    legs = (LandOnLine("leg[1]", "L1", 10.0), Walk("leg[2]", "L1", 10.0, 19.0))
    legs += (LiftOff("leg[3]", "L1", 19.0),)
    with pytest.raises(ConfigError) as info:
        plan_mission(mission(*legs, obstacles=under), LIMITS)
    assert str(info.value) == (
        "hand.toml: leg[3] (lift_off L1 at 19 m): no safe route: the top of the lift-off is "
        "1.41 m from conductor X, below safety.min_clearance_m = 1.5"
    )


def test_a_fly_leg_is_joined_from_where_the_robot_is() -> None:
    hop = WaypointPath("hop", ((30.0, 5.0, -12.0), (45.0, 5.0, -14.0)), hold_s=(4.0, 0.0))
    legs = (*CYCLE[:3], Fly("leg[4]", "hop.toml", hop), LandOnLine("leg[5]", "L2", 10.0))
    steps = plan_mission(mission(*legs), LIMITS)
    fly = steps[4]
    assert isinstance(fly, PlannedFlight)
    assert fly.kind == "fly"
    # From the lift-off's top (30, 0, -12), a straight join to the path's start; holds kept.
    assert fly.path.waypoints_ned_m == ((30.0, 0.0, -12.0), (30.0, 5.0, -12.0), (45.0, 5.0, -14.0))
    assert fly.path.hold_s == (0.0, 4.0, 0.0)
    assert fly.path.on_done == "hold"
    assert fly.path.speed_m_s == 0.3  # the mission's
    assert fly.clearance.distance_m == pytest.approx(2.0)  # L1, under its first point
    crossing = steps[5]
    assert isinstance(crossing, PlannedFlight)
    assert crossing.kind == "crossing"
    assert crossing.path.waypoints_ned_m[0] == (45.0, 5.0, -14.0)
    assert crossing.path.waypoints_ned_m[-1] == (50.0, 0.0, -12.0)


def test_a_fly_leg_too_close() -> None:
    low = WaypointPath("low", ((30.0, 0.0, -12.0), (30.0, 0.0, -11.0)))
    legs = (*CYCLE[:3], Fly("leg[4]", "low.toml", low))
    with pytest.raises(ConfigError) as info:
        plan_mission(mission(*legs), LIMITS)
    assert str(info.value) == (
        "hand.toml: leg[4] (fly low.toml): no safe route: the path passes at "
        "NED (30.00, 0.00, -11.00) 1.00 m from conductor L1, below safety.min_clearance_m = 1.5"
    )


def test_a_leg_faster_than_the_limit() -> None:
    legs = (LandOnLine("leg[1]", "L1", 20.0, speed_m_s=1.5),)
    with pytest.raises(ConfigError) as info:
        plan_mission(mission(*legs), LIMITS)
    assert str(info.value) == (
        "hand.toml: leg[1].speed_m_s: 1.5 m/s is above safety.max_speed_m_s = 1"
    )


# ---------------------------------------------------------------- the shipped two-spans

# config/conductors/two-spans.toml: A1 from (0, 1, -12) to (60, 1, -12), A2 from (60, 1, -12)
# to (120, 1, -12), each a catenary with 1.5 m sag; towers T0, T1, T2: 2 x 2 x 12 m boxes
# centred at north 0, 60, 120, east 0.
SPAN_M = 60.0
SAG_M = 1.5
TOP_DOWN_M = -12.0
TOWERS = {
    name: (n - 1.0, -1.0, -12.0, n + 1.0, 1.0, 0.0)
    for name, n in (("T0", 0.0), ("T1", 60.0), ("T2", 120.0))
}


def catenary_a_m() -> float:
    """The catenary parameter of a level 60 m span sagging 1.5 m: a (cosh(L/2a) - 1) = sag."""
    lo, hi = 10.0, 1e5
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if mid * (math.cosh(0.5 * SPAN_M / mid) - 1.0) > SAG_M:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


A_M = catenary_a_m()


def span_down_m(u_m: np.ndarray | float) -> np.ndarray | float:
    """Down of a span u m (horizontally) from its first attachment."""
    x = (np.asarray(u_m) - 0.5 * SPAN_M) / A_M
    return TOP_DOWN_M + SAG_M - A_M * (np.cosh(x) - 1.0)


def span_point(start_north_m: float, at_m: float) -> tuple[Vec3, Vec3]:
    """The point at arc length ``at_m`` along a span from its first attachment, and the unit
    tangent there: s(u) = a (sinh((u - L/2)/a) + sinh(L/2a)), inverted."""
    u = 0.5 * SPAN_M + A_M * math.asinh(at_m / A_M - math.sinh(0.5 * SPAN_M / A_M))
    slope = math.sinh((u - 0.5 * SPAN_M) / A_M)  # d(height)/du
    n = math.hypot(1.0, slope)
    return (start_north_m + u, 1.0, float(span_down_m(u))), (1.0 / n, 0.0, -slope / n)


def samples(path: WaypointPath, step_m: float) -> np.ndarray:
    pts = [np.asarray(path.waypoints_ned_m[0])]
    for a, b in zip(path.waypoints_ned_m, path.waypoints_ned_m[1:], strict=False):
        k = max(1, math.ceil(math.dist(a, b) / step_m))
        t = np.linspace(0.0, 1.0, k + 1)[1:, None]
        pts.append(np.asarray(a) + t * (np.asarray(b) - np.asarray(a)))
    return np.vstack(pts)


def brute_clearance(path: WaypointPath, step_m: float = 0.02) -> dict[str, float]:
    """Sampled distance from the path to each span and tower (at most step_m above the truth
    for a tower; for a span at most about step_m)."""
    pts = samples(path, step_m)
    out: dict[str, float] = {}
    u = np.arange(0.0, SPAN_M + step_m, step_m)
    for name, north in (("A1", 0.0), ("A2", SPAN_M)):
        wire = np.column_stack([north + u, np.ones_like(u), span_down_m(u)])
        best = math.inf
        for chunk in np.array_split(pts, max(1, len(pts) // 400)):
            d = np.linalg.norm(chunk[:, None, :] - wire[None, :, :], axis=2)
            best = min(best, float(d.min()))
        out[name] = best
    for name, (ln, le, ld, hn, he, hd) in TOWERS.items():
        lo, hi = np.array([ln, le, ld]), np.array([hn, he, hd])
        gap = np.maximum(np.maximum(lo - pts, 0.0), pts - hi)
        out[name] = float(np.linalg.norm(gap, axis=1).min())
    return out


@pytest.fixture(scope="module")
def planned(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, str]:
    out = tmp_path_factory.mktemp("plan")
    import contextlib
    import io

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = main(["plan", "--mission", str(MISSION), "--out", str(out)])
    assert rc == 0, buf.getvalue()
    return out, buf.getvalue()


def test_the_shipped_mission_plans(planned: tuple[Path, str]) -> None:
    out, text = planned
    assert sorted(p.name for p in out.iterdir()) == ["leg1-approach.toml", "leg4-crossing.toml"]
    lines = text.splitlines()
    assert lines[0].startswith("mission two-spans (")
    assert lines[-1] == f"wrote 2 path files to {out}"
    for key in ("leg[1] land_on_line A1 at 10 m", "leg[4] land_on_line A2 at 5 m"):
        assert key in lines
    approach = next(x for x in lines if x.startswith("  approach: "))
    assert f"{out / 'leg1-approach.toml'}, " in approach
    assert "clearance " in approach and " m at 0.3 m/s" in approach


def test_every_written_path_passes_check(
    planned: tuple[Path, str], capsys: pytest.CaptureFixture[str]
) -> None:
    out, _ = planned
    for f in sorted(out.iterdir()):
        rc = main(
            ["check", "--path", str(f), "--conductors", str(CONDUCTORS), "--config", str(CONFIG)]
        )
        text = capsys.readouterr().out
        assert rc == 0, text
        assert f"{f}: ok: " in text.splitlines()[0]


@pytest.mark.slow
def test_every_flight_keeps_the_clearance(planned: tuple[Path, str]) -> None:
    out, _ = planned
    obstacles = load_conductors(CONDUCTORS)
    for f in sorted(out.iterdir()):
        path = load_path(f)
        d, _, _ = path_clearance(path, obstacles)
        assert d >= MIN_CLEARANCE_M
        sampled = brute_clearance(path)
        # The sampled minimum is at most ~2 cm above the truth.
        assert min(sampled.values()) - 0.03 >= MIN_CLEARANCE_M, sampled
        assert min(sampled.values()) == pytest.approx(d, abs=0.03)


@pytest.mark.parametrize(
    ("file", "span_north_m", "at_m"),
    [("leg1-approach.toml", 0.0, 10.0), ("leg4-crossing.toml", SPAN_M, 5.0)],
)
def test_each_flight_ends_above_its_landing_point_aligned_with_the_line(
    planned: tuple[Path, str], file: str, span_north_m: float, at_m: float
) -> None:
    out, _ = planned
    path = load_path(out / file)
    landing, tangent = span_point(span_north_m, at_m)
    end = path.waypoints_ned_m[-1]
    assert end[0] == pytest.approx(landing[0], abs=1e-6)
    assert end[1] == pytest.approx(landing[1], abs=1e-6)
    assert end[2] == pytest.approx(landing[2] - HOVER_M, abs=1e-6)
    # The last segment runs along the conductor's tangent (a 2 m lead-in), north here.
    last = path.segments[-1]
    assert last.length_m == pytest.approx(2.0)
    assert last.u == pytest.approx(tangent, abs=1e-6)
    assert last.yaw_rad == pytest.approx(0.0)
    # The segment before it is the vertical descent, facing along the conductor too.
    before = path.segments[-2]
    assert before.u == pytest.approx((0.0, 0.0, 1.0))
    assert before.yaw_rad == pytest.approx(0.0)


def test_the_crossing_passes_above_tower_t1(planned: tuple[Path, str]) -> None:
    out, _ = planned
    pts = samples(load_path(out / "leg4-crossing.toml"), 0.01)
    ln, le, top, hn, he, _ = TOWERS["T1"]
    assert pts[:, 0].min() < ln and pts[:, 0].max() > hn  # it does cross T1
    c = MIN_CLEARANCE_M
    over = (
        (pts[:, 0] >= ln - c)
        & (pts[:, 0] <= hn + c)
        & (pts[:, 1] >= le - c)
        & (pts[:, 1] <= he + c)
    )
    assert over.any()
    assert (pts[over, 2] <= top - c).all()


# ---------------------------------------------------------------- refusals, one line, exit 2


def _variant(tmp_path: Path, old: str, new: str, conductors: str | None = None) -> Path:
    text = MISSION.read_text()
    assert old in text
    text = text.replace(old, new)
    target = conductors if conductors is not None else str(CONDUCTORS)
    text = text.replace('"../conductors/two-spans.toml"', f'"{target}"')
    f = tmp_path / "x.toml"
    f.write_text(text)
    return f


def _plan_fails(f: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> str:
    rc = main(["plan", "--mission", str(f), "--out", str(tmp_path / "out")])
    captured = capsys.readouterr()
    assert rc == 2
    return _one_line(captured.err)


def test_a_crossing_onto_a_tower(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    # A2 at 0.5 m lies on T1's top face.
    f = _variant(tmp_path, "at_m = 5.0", "at_m = 0.5")
    line = _plan_fails(f, tmp_path, capsys)
    assert line.startswith(
        f"fplir-companion: {f}: leg[4] (land_on_line A2 at 0.5 m): no safe route: "
    )
    assert "0.00 m from tower T1, below safety.min_clearance_m = 1.5" in line


def test_a_crossing_with_no_safe_route(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    # An east-west wire at north 46, 14.2 m up: the lift-off at A1 45 m still clears it
    # (its top is at (44.94, 1, -12.87)), but the climb to any crossing altitude passes
    # about 1.06 m from it.
    wires = tmp_path / "wires.toml"
    wires.write_text(
        CONDUCTORS.read_text()
        + '\n[[conductor]]\nname = "W"\npoints_ned_m = [[46.0, -30.0, -14.2], [46.0, 30.0, -14.2]]\n'
    )
    f = _variant(tmp_path, 'name = "two-spans"', 'name = "blocked"', str(wires))
    line = _plan_fails(f, tmp_path, capsys)
    assert line.startswith(
        f"fplir-companion: {f}: leg[4] (land_on_line A2 at 5 m): no safe route: "
    )
    assert "m from conductor W, below safety.min_clearance_m = 1.5" in line
    assert not (tmp_path / "out").exists()  # nothing written


def test_landing_on_a_conductor_that_does_not_exist(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    f = _variant(tmp_path, 'conductor = "A2"', 'conductor = "A9"')
    line = _plan_fails(f, tmp_path, capsys)
    assert line == (
        f'fplir-companion: {f}: leg[4].conductor: no conductor "A9" in {CONDUCTORS} (has A1, A2)'
    )


def test_walk_before_any_landing(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    f = _variant(tmp_path, 'kind = "land_on_line"        # the approach', 'kind = "walk"  #')
    f.write_text(f.read_text().replace('conductor = "A1"\nat_m = 10.0', "to_m = 3.0", 1))
    line = _plan_fails(f, tmp_path, capsys)
    assert line.startswith(f"fplir-companion: {f}: leg[1]: walk must follow a landing")


def test_plan_on_a_missing_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    line = _plan_fails(tmp_path / "none.toml", tmp_path, capsys)
    assert (
        line == f"fplir-companion: {tmp_path / 'none.toml'}: cannot read: No such file or directory"
    )


@pytest.mark.slow
def test_plan_into_a_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "taken").write_text("")
    rc = main(["plan", "--mission", str(MISSION), "--out", str(tmp_path / "taken")])
    line = _one_line(capsys.readouterr().err)
    assert rc == 2
    assert line.startswith(f"fplir-companion: --out: cannot create {tmp_path / 'taken'}: ")
