"""``--wind N,E,D`` and ``--gust SIGMA_M_S`` on ``demo``, ``demo --mission`` and ``compare``
(every model): the same parser and the same refusals (one line on stderr naming the option,
exit 2, before any simulator starts), and the same air in every model: a drift on the kinematic
model, ``fplir-sitl --wind --gust``, ArduCopter's SIM_WIND_* for its own hexa, AUTO included."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import pytest

from fplir_companion.cli.argtypes import wind_ned_m_s
from fplir_companion.cli.main import build_parser, main
from fplir_companion.errors import ConfigError, LinkError
from fplir_companion.files.config import CompanionConfig
from fplir_companion.files.pathfile import config_dir
from fplir_companion.sim import ardupilot_process, flights
from fplir_companion.sim.ardupilot_params import ardupilot_wind_params
from fplir_companion.sim.flights import ArduPilotSitl, wind_args
from sitl import kinematic
from sitl.wind import SAMPLE_S, Wind

TWO_SPANS = str(config_dir() / "missions" / "two-spans.toml")


def _one_line(err: str) -> str:
    lines = [x for x in err.splitlines() if x.strip()]
    assert len(lines) == 1, err
    assert "Traceback" not in err
    return lines[0]


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("5,0", "--wind: expected N,E,D: three comma-separated m/s, got '5,0'"),
        ("5,x,0", "--wind: not a number in '5,x,0'"),
        ("nan,0,0", "--wind: non-finite value in 'nan,0,0'"),
        ("0,31,0", "--wind: '0,31,0' outside the SITL's wind range"),
        ("0,0,-11", "--wind: '0,0,-11' outside the SITL's wind range"),
    ],
)
@pytest.mark.parametrize("with_mission", [True, False], ids=["mission", "path"])
def test_a_bad_wind_is_one_line_and_exit_2(
    text: str, expected: str, with_mission: bool, capsys: pytest.CaptureFixture[str]
) -> None:
    argv = ["demo", f"--wind={text}"] + (["--mission", TWO_SPANS] if with_mission else [])
    assert main(argv) == 2
    line = _one_line(capsys.readouterr().err)
    assert expected in line


def test_wind_is_refused_with_a_fleet(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["demo", "--wind", "0,5,0", "--vehicles", "2"]) == 2
    assert "--wind: not with --vehicles" in _one_line(capsys.readouterr().err)


def test_a_wind_from_the_north_is_written_with_equals() -> None:
    ns = build_parser().parse_args(["demo", "--mission", TWO_SPANS, "--wind=-5,0,0"])
    assert wind_ned_m_s(ns.wind) == (-5.0, 0.0, 0.0)
    assert wind_ned_m_s(" 0, 5 ,0") == (0.0, 5.0, 0.0)


def test_the_sitl_gets_the_wind_as_one_argument() -> None:
    assert wind_args((0.0, 0.0, 0.0)) == ()
    assert wind_args((-5.0, 0.0, 0.5)) == ("--wind=-5.0,0.0,0.5",)
    assert wind_args((0.0, 5.0, 0.0), 1.0) == ("--wind=0.0,5.0,0.0", "--gust=1.0")
    assert wind_args((0.0, 0.0, 0.0), 0.5) == ("--gust=0.5",)


# ---------------------------------------------------------------- refusals, every command

COMMANDS = {
    "demo": ["demo"],
    "demo-mission": ["demo", "--mission", TWO_SPANS],
    "compare": ["compare"],
    "compare-sitl": ["compare", "--model", "sitl"],
}


@pytest.mark.parametrize(
    ("air", "expected"),
    [
        (["--gust", "-1"], "--gust: must be a finite number from 0 to 10 m/s, got '-1'"),
        (["--gust", "nan"], "--gust: must be a finite number from 0 to 10 m/s, got 'nan'"),
        (["--gust", "x"], "--gust: not a number: 'x'"),
        (["--wind", "1,2"], "--wind: expected N,E,D: three comma-separated m/s, got '1,2'"),
        (["--wind", "nan,0,0"], "--wind: non-finite value in 'nan,0,0'"),
        (
            ["--wind", "0,9,0", "--gust", "1"],
            "--wind: 0,9,0 is 9 m/s + 3 × 1 m/s gust = 12 m/s, above safety.max_wind_m_s = "
            "10 m/s (",
        ),
        (
            # |(-8, 6, 0)| = 10 m/s is at the limit (accepted): a small gust takes it over.
            ["--wind=-8,6,0", "--gust=0.1"],
            "--wind: -8,6,0 is 10 m/s + 3 × 0.1 m/s gust = 10.3 m/s, above",
        ),
        (
            ["--wind", "0,10.5,0"],
            "--wind: 0,10.5,0 is 10.5 m/s, above safety.max_wind_m_s = 10 m/s (",
        ),
    ],
)
@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_bad_or_too_strong_air_is_one_line_and_exit_2(
    command: str, air: list[str], expected: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(COMMANDS[command] + air) == 2
    line = _one_line(capsys.readouterr().err)
    assert expected in line
    if "safety.max_wind_m_s" in expected:
        # Where the limit came from: the mission demo reads the shipped config, the others the
        # built-in defaults (the same value).
        shipped = command == "demo-mission"
        assert line.endswith("companion.toml)" if shipped else "(built-in default)")


def test_the_limit_is_the_configs(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    cfg = tmp_path / "c.toml"
    cfg.write_text("[safety]\nmax_wind_m_s = 4.0\n[zenoh]\nenabled = false\n", encoding="utf-8")
    assert main(["demo", "--config", str(cfg), "--wind", "0,3,0", "--gust", "0.5"]) == 2
    line = _one_line(capsys.readouterr().err)
    assert line == (
        f"fplir-companion: --wind: 0,3,0 is 3 m/s + 3 × 0.5 m/s gust = 4.5 m/s, above "
        f"safety.max_wind_m_s = 4 m/s ({cfg})"
    )
    # The key is checked when the file is read.
    cfg.write_text("[safety]\nmax_wind_m_s = 31\n", encoding="utf-8")
    assert main(["demo", "--config", str(cfg)]) == 2
    assert "safety.max_wind_m_s" in _one_line(capsys.readouterr().err)
    assert CompanionConfig().safety.max_wind_m_s == 10.0


def test_gust_is_refused_with_a_fleet(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["demo", "--gust", "0.5", "--vehicles", "2"]) == 2
    assert "--gust: not with --vehicles" in _one_line(capsys.readouterr().err)


# ---------------------------------------------------------------- the kinematic model: a drift


def test_with_no_command_the_point_mass_drifts_by_wind_times_time() -> None:
    # Zero speed, zero acceleration, 2 m/s towards the east for 10 s: 20 m east, by hand.
    wind = Wind((0.0, 2.0, 0.0))
    ks = kinematic.initial_state((1.0, 0.0, -3.0), 0.0)
    t = 0.0
    for _ in range(100):
        ks = kinematic.drift(kinematic.step(ks, (0.0, 0.0, 0.0), 0.1), wind, t, 0.1)
        t += 0.1
    assert ks.pos_ned_m == pytest.approx((1.0, 20.0, -3.0), abs=1e-9)
    assert kinematic.ground_velocity(ks, wind, t) == (0.0, 2.0, 0.0)
    # With gusts it drifts by the integral of the air's samples: the steady part plus the
    # gust's own, which averages out (Dryden's mean is zero) but not in 10 s.
    gusty = Wind((0.0, 2.0, 0.0), 1.0, seed=9)
    ks = kinematic.initial_state((0.0, 0.0, 0.0), 0.0)
    for k in range(100):
        ks = kinematic.drift(ks, gusty, 0.1 * k, 0.1)
    by_sample = [gusty.at((k + 0.5) * SAMPLE_S) for k in range(1000)]
    assert ks.pos_ned_m == pytest.approx(
        tuple(sum(w[i] for w in by_sample) * SAMPLE_S for i in range(3)), abs=1e-9
    )
    assert ks.pos_ned_m != pytest.approx((0.0, 20.0, 0.0), abs=0.05)


def _kinematic_json(capsys: pytest.CaptureFixture[str], *air: str) -> list[dict[str, Any]]:
    assert main(["compare", "--methods", "improved,traditional", "--json", *air]) == 0
    out = capsys.readouterr().out
    runs: list[dict[str, Any]] = json.loads(out.splitlines()[-1])["runs"]
    return runs


def test_compare_kinematic_flies_in_the_wind_deterministically(
    capsys: pytest.CaptureFixture[str],
) -> None:
    still = _kinematic_json(capsys)
    windy = _kinematic_json(capsys, "--wind", "0,2,0")
    assert _kinematic_json(capsys, "--wind", "0,2,0") == windy
    gusty = _kinematic_json(capsys, "--wind", "0,2,0", "--gust", "0.5")
    assert _kinematic_json(capsys, "--wind", "0,2,0", "--gust", "0.5") == gusty
    for a, b, c in zip(still, windy, gusty, strict=True):
        assert a["method"] == b["method"] == c["method"]
        assert a["completed"] and b["completed"] and c["completed"]
        assert a["max_error_m"] != b["max_error_m"] != c["max_error_m"]
        assert b["rms_error_m"] > a["rms_error_m"]


def test_compare_names_the_air_on_its_first_line(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["compare", "--methods", "improved", "--wind=-1,2,0", "--gust", "0.3"]) == 0
    first = capsys.readouterr().out.splitlines()[0]
    assert first.endswith("model kinematic, wind N -1 E 2 D 0 m/s, gust 0.3 m/s")


# ---------------------------------------------------------------- ArduCopter: SIM_WIND_*


def test_the_wind_as_arducopters_parameters() -> None:
    assert ardupilot_wind_params((0.0, 0.0, 0.0), 0.0) == {}
    # Blowing towards the east: from the west, 270 deg.
    got = ardupilot_wind_params((0.0, 5.0, 0.0), 1.0)
    assert got == pytest.approx(
        {
            "SIM_WIND_SPD": 5.0,
            "SIM_WIND_DIR": 270.0,
            "SIM_WIND_DIR_Z": 0.0,
            "SIM_WIND_TURB": 1.0,
            "SIM_WIND_TC": 1.0,
            "SIM_WIND_T": 1.0,
        }
    )
    # Towards the south-west and down 1 m/s: from the north-east (45 deg), |w| = 3, the
    # air sinking (DIR_Z < 0: 90 is an updraft).
    got = ardupilot_wind_params((-2.0, -2.0, 1.0), 0.0)
    assert got["SIM_WIND_SPD"] == pytest.approx(3.0)
    assert got["SIM_WIND_DIR"] == pytest.approx(45.0)
    assert got["SIM_WIND_DIR_Z"] == pytest.approx(math.degrees(math.asin(-1.0 / 3.0)))
    # Towards the north: from the south, 180 deg (ArduPilot's default direction).
    assert ardupilot_wind_params((4.0, 0.0, 0.0), 0.0)["SIM_WIND_DIR"] == pytest.approx(180.0)


def _fake_arducopter(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    binary = tmp_path / "bin" / "arducopter"
    binary.parent.mkdir()
    binary.write_text("#!/bin/sh\nexit 1\n", encoding="ascii")
    binary.chmod(0o755)
    parm = tmp_path / "copter.parm"
    parm.write_text("", encoding="ascii")
    monkeypatch.setenv("ARDUCOPTER_BIN", str(binary))
    monkeypatch.setenv("ARDUPILOT_DEFAULTS", str(parm))


class _Recorded(LinkError):
    """Raised by the recording start functions once they have what was passed."""


@pytest.mark.parametrize("method", ["improved", "auto"])
def test_compare_hexa_starts_arducopter_with_the_same_sim_wind_for_every_method(
    method: str,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    """What reaches ``start_arducopter`` (its ``extra_params`` become the .parm file ArduCopter
    loads at start): the service's flight and AUTO's get the same SIM_WIND_*."""
    _fake_arducopter(tmp_path, monkeypatch)
    seen: list[dict[str, float]] = []

    def record(**kwargs: Any) -> Any:
        seen.append(dict(kwargs["extra_params"]))
        raise _Recorded("recorded")

    monkeypatch.setattr(ardupilot_process, "start_arducopter", record)
    argv = ["compare", "--model", "ardupilot", "--physics", "hexa", "--methods", method]
    assert main([*argv, "--wind", "0,5,0", "--gust", "1"]) == 2
    assert "recorded" in capsys.readouterr().err
    assert seen == [ardupilot_wind_params((0.0, 5.0, 0.0), 1.0)]
    assert seen[0]["SIM_WIND_T"] == 1.0 and seen[0]["SIM_WIND_SPD"] == 5.0


@pytest.mark.parametrize("method", ["improved", "auto"])
def test_compare_fplir_starts_fplir_sitl_with_the_same_wind_and_gust(
    method: str,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    _fake_arducopter(tmp_path, monkeypatch)
    seen: list[tuple[str, ...]] = []

    def record(**kwargs: Any) -> Any:
        seen.append(tuple(kwargs["extra_args"]))
        raise _Recorded("recorded")

    monkeypatch.setattr(flights, "start_sitl", record)
    argv = ["compare", "--model", "ardupilot", "--methods", method, "--wind=-3,1,0"]
    assert main([*argv, "--gust", "0.5"]) == 2
    assert "recorded" in capsys.readouterr().err
    assert len(seen) == 1
    assert seen[0][:2] == ("--autopilot", "ardupilot")
    assert seen[0][-2:] == ("--wind=-3.0,1.0,0.0", "--gust=0.5")


def test_a_wind_parameter_given_twice_is_refused(tmp_path: Path) -> None:
    sitl = ArduPilotSitl(
        tmp_path / "arducopter",
        (),
        extra_params={"SIM_WIND_SPD": 2.0, "GUID_TIMEOUT": 2.0},
        wind_ned_m_s=(0.0, 5.0, 0.0),
    )
    with pytest.raises(ConfigError, match="extra_params: SIM_WIND_SPD: is set by the wind"):
        sitl.hexa_params()
    calm = ArduPilotSitl(tmp_path / "arducopter", (), extra_params={"GUID_TIMEOUT": 2.0})
    assert calm.hexa_params() == {"GUID_TIMEOUT": 2.0}
