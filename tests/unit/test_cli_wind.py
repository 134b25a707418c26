"""``demo --wind N,E,D``: the SITL's steady wind for ``demo`` and ``demo --mission``; a bad
value is one line on stderr naming ``--wind``, exit 2, before any simulator starts."""

from __future__ import annotations

import pytest

from fplir_companion.cli.argtypes import wind_ned_m_s
from fplir_companion.cli.main import build_parser, main
from fplir_companion.files.pathfile import config_dir
from fplir_companion.sim.flights import wind_args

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
