"""``compare --model ardupilot`` without ArduCopter: pure helpers, profiles, CLI errors."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import pytest

from fplir_companion.cli import main as cli_main
from fplir_companion.cli.main import _ardupilot_sitl, build_parser, main
from fplir_companion.errors import ConfigError, GuidanceError
from fplir_companion.files.pathfile import config_dir
from fplir_companion.files.pathimport import load_any_path
from fplir_companion.guidance.law import corner_speed_m_s, make_guidance
from fplir_companion.guidance.metrics import run_metrics
from fplir_companion.guidance.params import (
    ARDUPILOT_PROFILE,
    VEHICLE_PROFILE,
    GuidanceParams,
    for_vehicle,
    method_params,
)
from fplir_companion.guidance.path import WaypointPath
from fplir_companion.sim.experiments import Run, simulate_kinematic
from fplir_companion.sim.flights import (
    ARDUPILOT_LIFT_M,
    ARDUPILOT_PHYSICS,
    ArduPilotSitl,
    ardupilot_path,
    auto_switch_times,
    first_on_path_s,
    path_time_s,
)

pytestmark = pytest.mark.timeout(30)

L_PATH = WaypointPath("l", ((0.0, 0.0, -2.0), (4.0, 0.0, -2.0), (4.0, 4.0, -2.0)), 0.5)


def _shipped(name: str) -> WaypointPath:
    return load_any_path(config_dir() / "paths" / f"{name}.toml")


# --- the path as flown on ArduCopter ---


def test_a_ground_start_is_shifted_above_home_and_lifted() -> None:
    paper = _shipped("paper-abc")  # starts on the ground at (0, 5, 0)
    flown = ardupilot_path(paper)
    assert flown.waypoints_ned_m[0] == (0.0, 0.0, -ARDUPILOT_LIFT_M)
    assert flown.start_ned_m == (0.0, 0.0, 0.0)
    for a, b in zip(paper.waypoints_ned_m, flown.waypoints_ned_m, strict=True):
        assert b == pytest.approx((a[0], a[1] - 5.0, a[2] - ARDUPILOT_LIFT_M))
    # Only a translation: the geometry every metric depends on is the path's own.
    assert flown.length_m == pytest.approx(paper.length_m)
    assert flown.corner_angles_rad == pytest.approx(paper.corner_angles_rad)
    assert flown.name == paper.name and flown.speed_m_s == paper.speed_m_s


def test_an_airborne_start_keeps_its_height() -> None:
    gentle = _shipped("gentle-turns")  # first waypoint (0, 0, -2): already above home
    flown = ardupilot_path(gentle)
    assert flown.waypoints_ned_m == gentle.waypoints_ned_m
    shifted = ardupilot_path(WaypointPath("s", ((3.0, -1.0, -2.0), (6.0, -1.0, -2.0))))
    assert shifted.waypoints_ned_m == ((0.0, 0.0, -2.0), (3.0, 0.0, -2.0))


# --- AUTO's switch times from MISSION_CURRENT ---


def test_switch_times_follow_mission_current() -> None:
    # Item 0 is home; seq k in flight means items 1..k-1 (waypoints 0..k-2) are behind.
    samples = [(9.0, 0), (10.0, 1), (10.05, 1), (12.0, 2), (12.05, 2), (20.0, 3), (30.0, 4)]
    got = auto_switch_times(samples, 5, 40.0)
    assert got == {0: 12.0, 1: 20.0, 2: 30.0, 3: 40.0, 4: 40.0}


def test_a_jump_switches_every_waypoint_passed_at_once() -> None:
    got = auto_switch_times([(1.0, 1), (5.0, 2), (8.0, 4)], 4, None)
    assert got == {0: 5.0, 1: 8.0, 2: 8.0}


def test_no_completion_no_last_switch() -> None:
    got = auto_switch_times([(1.0, 1), (5.0, 2), (8.0, 3)], 3, None)
    assert got == {0: 5.0, 1: 8.0}
    assert 2 not in got
    assert auto_switch_times([], 3, None) == {}


def test_switch_times_give_corner_windows() -> None:
    # Errors measured in the corner window: from the switch at waypoint 1 to the end.
    times = [0.0, 1.0, 2.0, 3.0, 4.0]
    errors = [0.01, 0.02, 0.05, 0.03, 0.01]
    sw = auto_switch_times([(0.0, 1), (0.5, 2), (2.0, 3)], 3, 4.0)
    m = run_metrics(L_PATH, times, errors, sw, {}, True)
    assert m.corners[0].switch_time_s == 2.0
    assert m.corners[0].max_error_m == 0.05


# --- path time ---


def test_path_time_of_a_run_from_its_start() -> None:
    run = simulate_kinematic(L_PATH, method_params("improved", 0.5))
    assert run.metrics.completed
    assert first_on_path_s(run) == 0.0
    t = path_time_s(run)
    assert t is not None
    assert t == run.switch_times_s[2]
    # About the length at cruise speed (the fillet cuts a little).
    assert L_PATH.length_m / 0.5 - 1.0 < t < L_PATH.length_m / 0.5 + 1.0


def test_path_time_starts_where_a_join_leg_ends() -> None:
    run = simulate_kinematic(L_PATH, method_params("improved", 0.5))
    off = (0.0, -1.0, -2.0)  # a join leg's projection: not on the path
    outs = tuple(
        o._replace(proj_ned_m=off) if t < 3.0 else o
        for t, o in zip(run.times_s, run.outputs, strict=True)
    )
    joined = replace(run, outputs=outs)
    t0 = first_on_path_s(joined)
    assert t0 is not None
    assert t0 == pytest.approx(3.0, abs=0.11)
    assert path_time_s(joined) == pytest.approx(run.switch_times_s[2] - t0)


def test_path_time_uses_the_switch_at_the_first_waypoint() -> None:
    run = _auto_like_run({0: 2.5, 1: 6.0, 2: 11.0})
    assert first_on_path_s(run) == 2.5
    assert path_time_s(run) == 8.5
    assert path_time_s(_auto_like_run({0: 2.5, 1: 6.0})) is None


def _auto_like_run(switches: dict[int, float]) -> Run:
    times = tuple(0.5 * k for k in range(25))
    pos = tuple((0.0, 0.0, -2.0) for _ in times)
    errors = tuple(0.0 for _ in times)
    metrics = run_metrics(L_PATH, times, errors, switches, {}, 2 in switches)
    params = replace(method_params("traditional", 0.5), method="auto")
    return Run(L_PATH, params, "ardupilot", times, pos, errors, (), switches, {}, metrics)


# --- vehicle profiles ---


def test_each_autopilot_has_its_profile() -> None:
    base = method_params("improved", 0.5)
    builtin = for_vehicle(base)
    assert builtin == for_vehicle(base, autopilot="builtin")
    ardupilot = for_vehicle(base, autopilot="ardupilot")
    for name, value in VEHICLE_PROFILE.items():
        assert getattr(builtin, name) == value
    for name, value in ARDUPILOT_PROFILE.items():
        assert getattr(ardupilot, name) == value
    assert ardupilot.corner_speed and ardupilot.lead_time_s > 0.0
    # The safety-relevant shape is unchanged: same method, speed and approach bound.
    assert (ardupilot.method, ardupilot.speed_m_s) == ("improved", 0.5)
    assert ardupilot.max_approach_angle_rad == base.max_approach_angle_rad


def test_profiles_leave_other_methods_and_kept_fields() -> None:
    trad = method_params("traditional", 0.5)
    assert for_vehicle(trad, autopilot="ardupilot") is trad
    kept = for_vehicle(
        method_params("improved", 0.5, lead_time_s=0.0),
        keep=frozenset({"lead_time_s"}),
        autopilot="ardupilot",
    )
    assert kept.lead_time_s == 0.0
    with pytest.raises(GuidanceError, match="unknown autopilot 'px5'"):
        for_vehicle(trad, autopilot="px5")  # type: ignore[arg-type]


# --- the command line ---


def test_auto_needs_the_ardupilot_model(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["compare", "--methods", "improved,auto"]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err
    assert err == (
        "fplir-companion: --methods: auto: is ArduCopter's own AUTO mode: "
        "use it with --model ardupilot"
    )


def test_no_arducopter_binary_is_one_line_exit_2(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.delenv("ARDUCOPTER_BIN", raising=False)
    assert main(["compare", "--model", "ardupilot", "--methods", "improved,auto"]) == 2
    out = capsys.readouterr()
    assert out.out == ""
    assert out.err.count("\n") == 1
    assert out.err.startswith("fplir-companion: ARDUCOPTER_BIN: not set")


def test_a_bad_arducopter_binary_is_named(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setenv("ARDUCOPTER_BIN", "/nonexistent/arducopter")
    assert main(["compare", "--model", "ardupilot"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1
    assert "ARDUCOPTER_BIN" in err and "/nonexistent/arducopter" in err


def test_unknown_method_is_still_a_usage_error(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["compare", "--model", "ardupilot", "--methods", "autopilot"])
    assert exc.value.code == 2
    assert "unknown method 'autopilot'" in capsys.readouterr().err


# --- what ArduCopter flies: --physics ---


def test_physics_is_parsed_and_defaults_to_none() -> None:
    parser = build_parser()
    assert parser.parse_args(["compare", "--model", "ardupilot"]).physics is None
    for physics in ("fplir", "hexa"):
        args = parser.parse_args(["compare", "--model", "ardupilot", "--physics", physics])
        assert args.physics == physics
    assert cli_main.ARDUPILOT_PHYSICS == ARDUPILOT_PHYSICS


def test_an_unknown_physics_is_a_usage_error(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["compare", "--model", "ardupilot", "--physics", "quad"])
    assert exc.value.code == 2
    assert "invalid choice: 'quad'" in capsys.readouterr().err


@pytest.mark.parametrize("model", ["kinematic", "sitl"])
def test_physics_needs_the_ardupilot_model(model: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["compare", "--model", model, "--physics", "fplir"]) == 2
    out = capsys.readouterr()
    assert out.out == ""
    assert out.err == (
        "fplir-companion: --physics: chooses what ArduCopter flies: use it with --model ardupilot\n"
    )


def _fake_arducopter(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    binary = tmp_path / "bin" / "arducopter"
    binary.parent.mkdir()
    binary.write_text("#!/bin/sh\nexit 1\n", encoding="ascii")
    binary.chmod(0o755)
    parm = tmp_path / "copter.parm"
    parm.write_text("", encoding="ascii")
    monkeypatch.setenv("ARDUCOPTER_BIN", str(binary))
    monkeypatch.setenv("ARDUPILOT_DEFAULTS", str(parm))


def test_the_default_physics_is_the_fplir_model(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    _fake_arducopter(tmp_path, monkeypatch)
    fplir = _ardupilot_sitl("ardupilot", 5.0, None)
    assert fplir is not None and fplir.physics == "fplir" and fplir.speedup == 5.0
    hexa = _ardupilot_sitl("ardupilot", 10.0, "hexa")
    assert hexa is not None and hexa.physics == "hexa"
    assert _ardupilot_sitl("sitl", 10.0, None) is None
    # The library's default keeps what its callers had: ArduPilot's own hexa.
    assert ArduPilotSitl(fplir.binary, fplir.defaults).physics == "hexa"


def test_a_bad_physics_or_its_parameters_are_refused(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="physics: unknown 'quad'"):
        ArduPilotSitl(tmp_path / "arducopter", (), physics="quad")
    with pytest.raises(ConfigError, match="extra_params: only with physics hexa"):
        ArduPilotSitl(
            tmp_path / "arducopter", (), extra_params={"GUID_TIMEOUT": 2.0}, physics="fplir"
        )


# --- corner speed from the allowed deviation (the ardupilot profile's corner_deviation_m) ---


def _deviation_m(p: GuidanceParams, path: WaypointPath) -> list[float]:
    """How far each corner's fillet strays from the two segments (m): r (1 - sin(θ/2))."""
    g = make_guidance(path, p)
    return [
        f.radius_m * (1.0 - math.sin(0.5 * path.corner_angles_rad[f.waypoint]))
        for f in g.fillets
        if f is not None
    ]


def test_corner_deviation_speeds_up_corners_it_can_round() -> None:
    paper = ardupilot_path(_shipped("paper-abc"))
    for v in (0.2, 0.5):
        base = method_params("improved", v, corner_speed=True, corner_speed_min_ratio=0.05)
        with_e = replace(base, corner_deviation_m=0.015)
        for theta in paper.corner_angles_rad[1:-1]:
            linear = corner_speed_m_s(base, theta)
            got = corner_speed_m_s(with_e, theta)
            assert linear <= got <= v
    # At 0.2 m/s the sharp corners a and b are flown at 0.133 and 0.148 m/s instead of the
    # linear profile's 0.082 and 0.096; at 0.5 m/s the linear profile is the faster and stays.
    p02 = method_params(
        "improved", 0.2, corner_speed=True, corner_speed_min_ratio=0.05, corner_deviation_m=0.015
    )
    p02 = replace(p02, fillet_lateral_accel_m_s2=1.0)
    speeds = [corner_speed_m_s(p02, th) for th in paper.corner_angles_rad[1:-1]]
    assert speeds == pytest.approx([0.1333, 0.1483, 0.2], abs=5e-4)
    # Where the deviation sets the speed, the fillet stays within it.
    assert all(d <= 0.015 + 1e-9 for d in _deviation_m(p02, paper)[:2])


def test_corner_deviation_off_is_the_linear_profile() -> None:
    p = method_params("improved", 0.5, corner_speed=True, corner_speed_min_ratio=0.3)
    assert p.corner_deviation_m is None
    assert corner_speed_m_s(p, math.pi / 2) == pytest.approx(0.5 * (0.3 + 0.7 * 0.5))
    # Straight through: cruise, whatever the deviation.
    assert corner_speed_m_s(replace(p, corner_deviation_m=0.01), math.pi) == 0.5
    with pytest.raises(GuidanceError, match="corner_deviation_m"):
        replace(p, corner_deviation_m=0.0).validate()
