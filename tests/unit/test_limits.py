"""Safety limits are refused before a flight, not flown: speeds, corner arcs, the join.

The demands are hand-computed from the fillet geometry (guidance/fillet.py): an arc through a
corner of turn β = π - θ at corner speed V_c has radius max(V_c²/a_lat, r_min, t_arc V_c / β),
so with long legs and t_arc V_c / β the largest of the three its v²/R is V_c β / t_arc. The
corner speed (law.corner_speed_m_s) is V (k + (1 - k) θ/π) with the profile, V without it.
"""

from __future__ import annotations

import math
import re
import socket
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import pytest

from fplir_companion.cli.main import main
from fplir_companion.errors import ConfigError
from fplir_companion.files.config import SafetyConfig
from fplir_companion.files.limits import SpeedOrigin, check_accel, check_speed, flight_speed
from fplir_companion.guidance.limits import (
    JOIN_MERGE_ANGLE_RAD,
    corner_demands,
    expected_flight_time,
    join_demand,
)
from fplir_companion.guidance.params import method_params
from fplir_companion.guidance.path import WaypointPath
from fplir_companion.sim.experiments import simulate_kinematic

Waypoints = Sequence[tuple[float, float, float]]

#: 5 m legs, level: a 150° corner (waypoint 2), then a 90° corner (waypoint 3).
GENTLE_THEN_RIGHT: Waypoints = (
    (0.0, 0.0, -2.0),
    (5.0, 0.0, -2.0),
    (5.0 + 5.0 * math.cos(math.radians(30.0)), 5.0 * math.sin(math.radians(30.0)), -2.0),
    (
        5.0 + 5.0 * math.cos(math.radians(30.0)) - 5.0 * math.sin(math.radians(30.0)),
        5.0 * math.sin(math.radians(30.0)) + 5.0 * math.cos(math.radians(30.0)),
        -2.0,
    ),
)
#: 5 m legs, level: one 30° corner.
SHARP: Waypoints = (
    (0.0, 0.0, -2.0),
    (5.0, 0.0, -2.0),
    (5.0 - 5.0 * math.cos(math.radians(30.0)), 5.0 * math.sin(math.radians(30.0)), -2.0),
)
STRAIGHT: Waypoints = ((0.0, 0.0, -2.0), (10.0, 0.0, -2.0))


def _path_file(tmp_path: Path, waypoints: Waypoints, speed_m_s: float | None) -> Path:
    lines = ['name = "limits"', 'frame = "local_ned"']
    if speed_m_s is not None:
        lines.append(f"speed_m_s = {speed_m_s}")
    for n, e, d in waypoints:
        lines += ["[[waypoint]]", f"north_m = {n!r}", f"east_m = {e!r}", f"down_m = {d!r}"]
    f = tmp_path / "limits.toml"
    f.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return f


def _config(tmp_path: Path, max_speed_m_s: float = 1.0, max_accel_m_s2: float = 1.0) -> Path:
    """A config that could fly (a link URL nobody listens on, no zenoh) with these limits."""
    f = tmp_path / "companion.toml"
    f.write_text(
        '[mavlink]\nconnection = "udpin:127.0.0.1:9"\n[zenoh]\nenabled = false\n'
        f"[safety]\nmax_speed_m_s = {max_speed_m_s}\nmax_accel_m_s2 = {max_accel_m_s2}\n",
        encoding="utf-8",
    )
    return f


def _one_line(err: str) -> str:
    lines = [x for x in err.splitlines() if x.strip()]
    assert len(lines) == 1, err
    assert "Traceback" not in err
    return lines[0]


def _refused(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[str, str]:
    """Run a command that must refuse (exit 2): what it printed, and its one error line."""
    assert main(argv) == 2
    out = capsys.readouterr()
    return out.out, _one_line(out.err)


@pytest.fixture
def nothing_starts(monkeypatch: pytest.MonkeyPatch) -> None:
    """Fail the test if a command opens a socket, starts a SITL flight, the service or zenoh."""

    def refuse(*_: Any, **__: Any) -> Any:
        raise AssertionError("started something before refusing")

    import fplir_companion.service.path_service as path_service
    import fplir_companion.sim.flights as flights
    import fplir_companion.telemetry.publisher as publisher

    monkeypatch.setattr(socket, "socket", refuse)
    monkeypatch.setattr(path_service, "run_service", refuse)
    monkeypatch.setattr(flights, "fly_in_sitl", refuse)
    monkeypatch.setattr(flights, "fly_in_ardupilot", refuse)
    monkeypatch.setattr(publisher, "open_telemetry", refuse)


# --------------------------------------------------------------- the demands (pure guidance)


def test_corner_demand_without_the_speed_profile() -> None:
    # improved, 0.5 m/s, no profile: a_lat 2, t_arc 0.5. 90° corner: β = π/2,
    # r = max(0.25/2, 0.02, 0.5·0.5/(π/2) = 0.1592) = 0.1592 m, T = r/tan(45°) = r,
    # v²/R = 0.5·(π/2)/0.5 = π/2.
    path = WaypointPath("l", ((0.0, 0.0, 0.0), (5.0, 0.0, 0.0), (5.0, 5.0, 0.0)))
    (d,) = corner_demands(path, method_params("improved", 0.5))
    assert d.waypoint == 1
    assert d.angle_rad == pytest.approx(math.pi / 2)
    assert d.speed_m_s == pytest.approx(0.5)
    assert d.radius_m == pytest.approx(0.5 / math.pi)
    assert d.tangent_m == pytest.approx(0.5 / math.pi)
    assert d.accel_m_s2 == pytest.approx(math.pi / 2)


def test_corner_demand_at_the_profiles_corner_speed() -> None:
    # Profile k = 0.3, t_arc 1 s, 0.4 m/s: 150° corner V_c = 0.4·(0.3 + 0.7·5/6) = 0.35333,
    # β = π/6: a = V_c·β = 0.18500; 90° corner V_c = 0.4·0.65 = 0.26, a = 0.26·π/2 = 0.40841,
    # R = 0.26/(π/2) = 0.16552.
    p = method_params(
        "improved", 0.4, corner_speed=True, corner_speed_min_ratio=0.3, fillet_min_arc_s=1.0
    )
    gentle, right = corner_demands(WaypointPath("g", tuple(GENTLE_THEN_RIGHT)), p)
    assert (gentle.waypoint, right.waypoint) == (1, 2)
    assert gentle.angle_rad == pytest.approx(math.radians(150.0))
    assert gentle.speed_m_s == pytest.approx(0.4 * (0.3 + 0.7 * 5.0 / 6.0))
    assert gentle.accel_m_s2 == pytest.approx(0.4 * (0.3 + 0.7 * 5.0 / 6.0) * math.pi / 6)
    assert right.speed_m_s == pytest.approx(0.26)
    assert right.radius_m == pytest.approx(0.26 / (math.pi / 2))
    assert right.accel_m_s2 == pytest.approx(0.26 * math.pi / 2)


def test_no_fillet_no_demand() -> None:
    path = WaypointPath("l", ((0.0, 0.0, 0.0), (5.0, 0.0, 0.0), (5.0, 5.0, 0.0)))
    assert corner_demands(path, method_params("traditional", 0.5)) == ()
    assert join_demand(method_params("paper", 0.5)) is None


def test_join_demand_is_the_45_degree_merge() -> None:
    # improved at 0.8 m/s: β = π/4, r = max(0.32, 0.5·0.8/(π/4) = 0.5093) -> a = 0.8·(π/4)/0.5.
    d = join_demand(method_params("improved", 0.8))
    assert d is not None
    assert math.degrees(JOIN_MERGE_ANGLE_RAD) == pytest.approx(135.0)
    assert d.angle_rad == pytest.approx(math.radians(135.0))
    assert d.radius_m == pytest.approx(0.5 * 0.8 / (math.pi / 4))
    assert d.accel_m_s2 == pytest.approx(0.8 * (math.pi / 4) / 0.5)


# --------------------------------------------------------------- the flight time


def test_flight_time_of_a_straight_line_is_length_over_speed() -> None:
    # No profile: 10 m at 0.5 m/s, done within the end radius 0.05 m: 9.95 / 0.5 = 19.9 s
    # (to the walk's 0.01 s step).
    ft = expected_flight_time(WaypointPath("s", tuple(STRAIGHT)), method_params("improved", 0.5))
    assert ft.moving_s == pytest.approx(19.9, abs=0.011)
    assert ft.holds_s == 0.0
    assert ft.total_s == ft.moving_s


def test_flight_time_follows_the_fillet() -> None:
    # No profile, the 90° corner of 5 m legs at 0.5 m/s: R = T = 0.5/π, so the track is
    # 10 - 2T + R·π/2 - 0.05 (end radius) long.
    path = WaypointPath("l", ((0.0, 0.0, 0.0), (5.0, 0.0, 0.0), (5.0, 5.0, 0.0)))
    r = 0.5 / math.pi
    track = 10.0 - 2.0 * r + r * math.pi / 2 - 0.05
    ft = expected_flight_time(path, method_params("improved", 0.5))
    assert ft.moving_s == pytest.approx(track / 0.5, abs=0.011)


def test_holds_split_the_walk_and_add_their_time() -> None:
    # A hold at the middle waypoint: two pieces of 10 m, each flown to within its end radius,
    # (10 - 0.05)/0.5 = 19.9 s each, plus 5 s of hold and 2 s at the end.
    path = WaypointPath(
        "h",
        ((0.0, 0.0, -2.0), (10.0, 0.0, -2.0), (20.0, 0.0, -2.0)),
        hold_s=(0.0, 5.0, 2.0),
    )
    ft = expected_flight_time(path, method_params("improved", 0.5))
    assert ft.moving_s == pytest.approx(2 * 19.9, abs=0.021)
    assert ft.holds_s == 7.0
    assert ft.total_s == pytest.approx(ft.moving_s + 7.0)


def test_a_hold_waypoint_has_no_arc() -> None:
    # The 90° corner is reached exactly and held: no fillet, no demand; the next one has one.
    wps = ((0.0, 0.0, 0.0), (5.0, 0.0, 0.0), (5.0, 5.0, 0.0), (0.0, 5.0, 0.0))
    held = WaypointPath("h", wps, hold_s=(0.0, 3.0, 0.0, 0.0))
    (d,) = corner_demands(held, method_params("improved", 0.5))
    assert d.waypoint == 2
    assert d.accel_m_s2 == pytest.approx(math.pi / 2)


#: Level, first leg north (the kinematic model starts facing north at cruise speed): corners of
#: 90°, 53.1° and 53.1°, legs of 4-7 m.
KINEMATIC_PATH = WaypointPath(
    "k",
    ((0.0, 0.0, -2.0), (6.0, 0.0, -2.0), (6.0, 5.0, -2.0), (2.0, 2.0, -2.0), (2.0, 9.0, -2.0)),
)


@pytest.mark.parametrize(
    "params",
    [
        method_params("improved", 0.5),
        method_params("improved", 0.2),
        method_params(
            "improved", 0.5, corner_speed=True, corner_speed_min_ratio=0.3, fillet_min_arc_s=1.0
        ),
        method_params(
            "improved", 0.5, corner_speed=True, corner_speed_min_ratio=0.05, max_accel_m_s2=0.5
        ),
    ],
    ids=["cruise-0.5", "cruise-0.2", "profile-builtin", "profile-ardupilot-like"],
)
def test_flight_time_matches_a_kinematic_run(params: Any) -> None:
    """The walk against the paper's kinematic model flying the same guidance (Eq. 1, RK4).

    Tolerance 0.1 s + 0.1 s per corner. The run's time is known to its 0.1 s control period.
    The walk moves at the commanded speed; the model's speed follows it through the law's
    first-order lag (a_x = Δv / 0.2 s, clipped to ``max_accel_m_s2``), so it is a little
    ahead of the profile where the profile slows (into a corner, the final approach) and behind
    where it speeds up, which nearly cancels: measured here 0.01-0.10 s in all. Where the
    model cannot brake as fast as the profile asks it runs past the arc and loses more (0.6 s
    on this path at 1 m/s with the builtin profile; 0.4 s a hairpin on zigzag-sharp at
    0.5 m/s with the ardupilot profile's 0.05 corner ratio), so the cases stay where the
    profile is within the model's reach.
    """
    run = simulate_kinematic(KINEMATIC_PATH, params)
    assert run.metrics.completed
    ft = expected_flight_time(KINEMATIC_PATH, params)
    assert ft.moving_s == pytest.approx(run.metrics.duration_s, abs=0.1 + 0.1 * 3)


# --------------------------------------------------------------- files.limits


def test_speed_origin_order() -> None:
    path = WaypointPath("p", tuple(STRAIGHT), speed_m_s=0.3)
    bare = WaypointPath("p", tuple(STRAIGHT))
    assert flight_speed(0.7, path, "p.toml", 0.2, "c.toml") == SpeedOrigin(0.7, "--speed", "")
    assert flight_speed(None, path, "p.toml", 0.2, "c.toml") == SpeedOrigin(
        0.3, "p.toml", "speed_m_s"
    )
    assert flight_speed(None, bare, "p.toml", 0.2, "c.toml") == SpeedOrigin(
        0.2, "c.toml", "guidance.speed_m_s"
    )


def test_check_speed_accepts_the_limit_and_refuses_above() -> None:
    safety = SafetyConfig(max_speed_m_s=1.0)
    check_speed(SpeedOrigin(1.0, "--speed", ""), safety, "c.toml")
    with pytest.raises(ConfigError) as exc:
        check_speed(SpeedOrigin(1.5, "p.toml", "speed_m_s"), safety, "<defaults>")
    assert str(exc.value) == (
        "p.toml: speed_m_s: 1.5 m/s exceeds safety.max_speed_m_s = 1.0 m/s (built-in default)"
    )
    assert (exc.value.source, exc.value.key) == ("p.toml", "speed_m_s")


def test_check_accel_accepts_a_demand_equal_to_the_limit() -> None:
    # improved at 0.8 m/s, no profile: the join needs 0.8·(π/4)/0.5 m/s² (as above).
    p = method_params("improved", 0.8)
    limit = 0.8 * (math.pi / 4) / 0.5
    origin = SpeedOrigin(0.8, "--speed", "")
    check_accel(
        WaypointPath("s", tuple(STRAIGHT)),
        "s.toml",
        p,
        origin,
        SafetyConfig(max_accel_m_s2=limit),
        "c",
    )
    with pytest.raises(
        ConfigError, match=re.escape("the join's 45° merge onto the path at 0.8 m/s needs")
    ):
        check_accel(
            WaypointPath("s", tuple(STRAIGHT)),
            "s.toml",
            p,
            origin,
            SafetyConfig(max_accel_m_s2=0.99 * limit),
            "c",
        )
    check_accel(
        WaypointPath("s", tuple(STRAIGHT)),
        "s.toml",
        p,
        origin,
        SafetyConfig(max_accel_m_s2=0.99 * limit),
        "c",
        join=False,
    )


# --------------------------------------------------------------- the commands


@pytest.mark.parametrize(
    "argv",
    [
        ["check", "--speed", "5"],
        ["compare", "--speed", "5"],
        ["compare", "--speed", "5", "--model", "sitl"],
        ["demo", "--speed", "5"],
    ],
    ids=["check", "compare", "compare-sitl", "demo"],
)
def test_a_speed_request_above_the_limit_is_refused(
    argv: list[str],
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    nothing_starts: None,
) -> None:
    f = _path_file(tmp_path, STRAIGHT, 0.3)
    out, err = _refused([*argv, "--path", str(f)], capsys)
    assert out == ""
    assert err == (
        "fplir-companion: --speed: 5.0 m/s exceeds safety.max_speed_m_s = 1.0 m/s "
        "(built-in default)"
    )


@pytest.mark.parametrize("command", ["check", "demo"])
def test_a_speed_request_names_the_config_its_limit_came_from(
    command: str, tmp_path: Path, capsys: pytest.CaptureFixture[str], nothing_starts: None
) -> None:
    cfg = _config(tmp_path, max_speed_m_s=1.0)
    f = _path_file(tmp_path, STRAIGHT, 0.3)
    _, err = _refused([command, "--config", str(cfg), "--path", str(f), "--speed", "5"], capsys)
    assert err == (
        f"fplir-companion: --speed: 5.0 m/s exceeds safety.max_speed_m_s = 1.0 m/s ({cfg})"
    )


@pytest.mark.parametrize("command", ["check", "demo", "run"])
def test_a_path_speed_above_the_limit_is_refused(
    command: str, tmp_path: Path, capsys: pytest.CaptureFixture[str], nothing_starts: None
) -> None:
    cfg = _config(tmp_path, max_speed_m_s=1.0)
    f = _path_file(tmp_path, STRAIGHT, 2.0)
    out, err = _refused([command, "--config", str(cfg), "--path", str(f)], capsys)
    assert out == ""
    assert err == (
        f"fplir-companion: {f}: speed_m_s: 2.0 m/s exceeds safety.max_speed_m_s = 1.0 m/s ({cfg})"
    )


def test_compare_refuses_a_path_speed_above_the_default_limit(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], nothing_starts: None
) -> None:
    f = _path_file(tmp_path, STRAIGHT, 2.0)
    _, err = _refused(["compare", "--path", str(f)], capsys)
    assert err == (
        f"fplir-companion: {f}: speed_m_s: 2.0 m/s exceeds safety.max_speed_m_s = 1.0 m/s "
        "(built-in default)"
    )


@pytest.mark.parametrize("command", ["check", "demo", "run"])
def test_a_corner_above_max_accel_is_refused_by_name(
    command: str, tmp_path: Path, capsys: pytest.CaptureFixture[str], nothing_starts: None
) -> None:
    # The config's improved with the builtin profile (k = 0.3, t_arc 1 s) at 0.4 m/s: the 150°
    # corner needs 0.185 m/s² (within 0.3), the 90° one 0.26·π/2 = 0.408 m/s² at
    # V_c = 0.26 m/s, R = 0.26/(π/2) = 0.1655 m; the join 0.33·(π/4) = 0.259 m/s².
    cfg = _config(tmp_path, max_accel_m_s2=0.3)
    f = _path_file(tmp_path, GENTLE_THEN_RIGHT, 0.4)
    out, err = _refused([command, "--config", str(cfg), "--path", str(f)], capsys)
    assert out == ""
    assert err == (
        f"fplir-companion: {f}: waypoint[3]: corner 2 (90.0°) needs 0.41 m/s² at 0.26 m/s "
        f"with fillet radius R = 0.166 m (improved), above safety.max_accel_m_s2 = 0.3 m/s² "
        f"({cfg})"
    )


def test_the_join_above_max_accel_is_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], nothing_starts: None
) -> None:
    # A straight path has no corner; its join at 0.4 m/s (V_c = 0.4·(0.3 + 0.7·0.75) = 0.33,
    # R = 0.33/(π/4) = 0.4202 m) needs 0.33·π/4 = 0.259 m/s².
    cfg = _config(tmp_path, max_accel_m_s2=0.2)
    f = _path_file(tmp_path, STRAIGHT, 0.4)
    _, err = _refused(["run", "--config", str(cfg), "--path", str(f)], capsys)
    assert err == (
        f"fplir-companion: {f}: speed_m_s: the join's 45° merge onto the path at 0.4 m/s needs "
        f"0.26 m/s² at 0.33 m/s with fillet radius R = 0.420 m (improved), above "
        f"safety.max_accel_m_s2 = 0.2 m/s² ({cfg})"
    )


def test_compare_in_the_sitl_refuses_a_corner_above_the_default_limit(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], nothing_starts: None
) -> None:
    # Builtin profile at 1.0 m/s, the 30° corner: V_c = 0.3 + 0.7/6 = 0.41667, β = 5π/6,
    # R = V_c/β = 0.1592 m, v²/R = V_c·β = 1.091 m/s² > 1.0.
    f = _path_file(tmp_path, SHARP, 1.0)
    _, err = _refused(
        ["compare", "--model", "sitl", "--methods", "improved", "--path", str(f)], capsys
    )
    assert err == (
        f"fplir-companion: {f}: waypoint[2]: corner 1 (30.0°) needs 1.09 m/s² at 0.42 m/s "
        "with fillet radius R = 0.159 m (improved), above safety.max_accel_m_s2 = 1.0 m/s² "
        "(built-in default)"
    )


def test_the_kinematic_compare_flies_its_own_arcs(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # The same path on the kinematic model: nothing clips its acceleration (2 m/s² arcs).
    f = _path_file(tmp_path, SHARP, 1.0)
    assert main(["compare", "--methods", "improved", "--path", str(f)]) == 0
    assert "path limits: 3 waypoints, model kinematic" in capsys.readouterr().out
