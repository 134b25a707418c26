"""The command line: bad input -> one line on stderr naming file and key, exit 2."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from fplir_companion.cli.main import main
from fplir_companion.files.pathfile import config_dir
from tests.contract import CORNER_KEYS, SUMMARY_KEYS

GOOD = """name = "t"
frame = "local_ned"
speed_m_s = 0.3
[[waypoint]]
north_m = 0.0
east_m = 0.0
down_m = -2.0
[[waypoint]]
north_m = 5.0
east_m = 0.0
down_m = -2.0
[[waypoint]]
north_m = 5.0
east_m = 5.0
down_m = -2.0
"""

BAD = {
    "bad_toml": ("name = [", "bad TOML"),
    "nan": (GOOD.replace("east_m = 5.0", "east_m = nan"), "waypoint[3].east_m: must be finite"),
    "one_waypoint": (GOOD.split("[[waypoint]]\nnorth_m = 5.0")[0], "waypoint: needs at least 2"),
    "zero_length": (
        GOOD.replace("east_m = 5.0", "east_m = 0.0").replace(
            "north_m = 5.0\neast_m = 0.0\ndown_m = -2.0\n[[waypoint]]\nnorth_m = 5.0",
            "north_m = 5.0\neast_m = 0.0\ndown_m = -2.0\n[[waypoint]]\nnorth_m = 5.0",
            1,
        ),
        "waypoint[3]: repeats waypoint[2]",
    ),
    "unknown_key": (
        GOOD.replace('frame = "local_ned"', 'frame = "local_ned"\ncolour = 3'),
        "colour: unknown key",
    ),
    "unknown_wp_key": (
        GOOD.replace("down_m = -2.0\n", "down_m = -2.0\nalt = 1\n", 1),
        "waypoint[1].alt: unknown key",
    ),
    "wrong_frame": (GOOD.replace("local_ned", "global"), "frame: must be one of local_ned"),
    "missing_coord": (GOOD.replace("down_m = -2.0\n", "", 1), "waypoint[1].down_m: missing"),
    "non_numeric": (
        GOOD.replace("north_m = 5.0", 'north_m = "5"', 1),
        "waypoint[2].north_m: must be a number",
    ),
    "bool_coord": (
        GOOD.replace("north_m = 5.0", "north_m = true", 1),
        "waypoint[2].north_m: must be a number",
    ),
    "zero_speed": (GOOD.replace("speed_m_s = 0.3", "speed_m_s = 0.0"), "speed_m_s: must be > 0"),
    "bad_start": (
        GOOD.replace('frame = "local_ned"', 'frame = "local_ned"\nstart_ned_m = [1, 2]'),
        "start_ned_m: must be a list of 3",
    ),
}


def _one_line(err: str) -> str:
    lines = [x for x in err.splitlines() if x.strip()]
    assert len(lines) == 1, err
    assert "Traceback" not in err
    return lines[0]


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_path_file_exits_2_with_one_line(
    case: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    text, expected = BAD[case]
    f = tmp_path / f"{case}.toml"
    f.write_text(text)
    assert main(["check", "--path", str(f)]) == 2
    line = _one_line(capsys.readouterr().err)
    assert str(f) in line
    assert expected in line


def test_unreadable_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    missing = tmp_path / "nope.toml"
    assert main(["check", "--path", str(missing)]) == 2
    line = _one_line(capsys.readouterr().err)
    assert str(missing) in line and "cannot read" in line


def test_check_good_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    f = tmp_path / "good.toml"
    f.write_text(GOOD)
    assert main(["check", "--path", str(f)]) == 0
    out = capsys.readouterr().out
    assert "ok" in out and "3 waypoints" in out and "[90.0]" in out


def test_every_shipped_path_checks(capsys: pytest.CaptureFixture[str]) -> None:
    from fplir_companion.files.pathfile import config_dir

    files = sorted((config_dir() / "paths").glob("*.toml"))
    assert len(files) >= 5
    for f in files:
        assert main(["check", "--path", str(f)]) == 0, f


def test_trajectory_setpoints_are_refused_on_the_kinematic_model(
    capsys: pytest.CaptureFixture[str],
) -> None:
    assert main(["compare", "--setpoints", "trajectory"]) == 2
    line = _one_line(capsys.readouterr().err)
    assert "--setpoints" in line and "use --model sitl or ardupilot" in line
    with pytest.raises(SystemExit) as exc:
        main(["compare", "--model", "sitl", "--setpoints", "position"])
    assert exc.value.code == 2


def test_nan_speed_is_a_usage_error(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["compare", "--speed", "nan"])
    assert exc.value.code == 2
    assert "--speed: must be a finite number > 0 m/s" in capsys.readouterr().err


@pytest.mark.slow
def test_compare_json_last_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    f = tmp_path / "good.toml"
    f.write_text(GOOD)
    assert (
        main(
            [
                "compare",
                "--path",
                str(f),
                "--methods",
                "traditional,improved",
                "--json",
                "--out",
                str(tmp_path / "fig"),
            ]
        )
        == 0
    )
    last = capsys.readouterr().out.strip().splitlines()[-1]
    runs = json.loads(last)["runs"]
    assert [r["method"] for r in runs] == ["traditional", "improved"]
    assert all(set(r) == SUMMARY_KEYS for r in runs)
    assert runs[0]["speed_m_s"] == 0.3  # the path's speed
    corner = runs[1]["corners"][0]
    assert set(corner) == CORNER_KEYS
    assert corner["angle_deg"] == 90.0
    assert sorted(p.name for p in (tmp_path / "fig").iterdir()) == [
        "t-0.3ms-corner-a.png",
        "t-0.3ms-overview.png",
    ]


def test_run_without_a_path_is_refused_before_any_link(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    cfg = tmp_path / "companion.toml"
    cfg.write_text('[mavlink]\nconnection = "udpin:127.0.0.1:9"\n[zenoh]\nenabled = false\n')
    assert main(["run", "--config", str(cfg)]) == 2
    line = _one_line(capsys.readouterr().err)
    assert f"{cfg}: mission.path: no path to fly" in line


#: ``run --mission`` refusals: config text, the mission (a shipped one, or a bad one written
#: to ``m.toml``), extra arguments, and what the one line must say ({cfg}: the config file).
TWO_SPANS = "two-spans"
RUN_MISSION_REFUSALS = {
    "no_auto_start": (
        '[mavlink]\nconnection = "udpin:127.0.0.1:9"\n[zenoh]\nenabled = false\n',
        TWO_SPANS,
        (),
        "{cfg}: mission.auto_start: must be true to fly a mission",
    ),
    "with_a_path": (
        "[mission]\nauto_start = true\n[zenoh]\nenabled = false\n",
        TWO_SPANS,
        ("--path", str(config_dir() / "paths" / "paper-abc.toml")),
        "--path: not with --mission",
    ),
    "bad_mission": (
        "[mission]\nauto_start = true\n[zenoh]\nenabled = false\n",
        'name = "m"\nconductors = "nowhere.toml"\n[[leg]]\nkind = "lift_off"\n',
        (),
        "nowhere.toml",
    ),
}


@pytest.mark.parametrize("case", sorted(RUN_MISSION_REFUSALS))
def test_run_mission_refusals_are_one_line_and_exit_2(
    case: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    config_text, mission_text, extra, expected = RUN_MISSION_REFUSALS[case]
    cfg = tmp_path / "companion.toml"
    cfg.write_text(config_text)
    if mission_text == TWO_SPANS:
        mission = config_dir() / "missions" / "two-spans.toml"
    else:
        mission = tmp_path / "m.toml"
        mission.write_text(mission_text)
    assert main(["run", "--config", str(cfg), "--mission", str(mission), *extra]) == 2
    line = _one_line(capsys.readouterr().err)
    assert expected.format(cfg=cfg) in line


def test_run_with_a_bad_config_key(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    cfg = tmp_path / "companion.toml"
    cfg.write_text("[safety]\nmax_speed_m_s = nan\n")
    assert main(["run", "--config", str(cfg)]) == 2
    line = _one_line(capsys.readouterr().err)
    assert str(cfg) in line and "safety.max_speed_m_s" in line


def test_the_command_line_of_run_loads_no_simulator_nor_plotting() -> None:
    # A fresh interpreter: what importing the command line and building its parser loads, as
    # ``fplir-companion run`` does on the robot before it opens the link.
    code = (
        "import sys\n"
        "import fplir_companion.cli.main as m\n"
        "m.build_parser()\n"
        "import fplir_companion.service.cycle_runner\n"
        "print(' '.join(sorted(sys.modules)))\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=60
    ).stdout.split()
    loaded = [
        m for m in out if m.split(".")[0] in ("sitl", "matplotlib", "control", "scipy", "optuna")
    ]
    loaded += [m for m in out if m.startswith("fplir_companion.sim")]
    assert loaded == []


def test_bench_prints_each_method_best_and_median(capsys: pytest.CaptureFixture[str]) -> None:
    """``bench`` names the interpreter and gives, per method, a best no slower than its median
    (the figures themselves are printed, never asserted)."""
    import re

    from fplir_companion.guidance.params import METHODS

    assert main(["bench", "--steps", "400"]) == 0
    out = capsys.readouterr().out
    assert f"interpreter: CPython {sys.version.split()[0]}, {sys.executable}" in out
    assert re.search(r"interpreter reference: sum\(range\(100\)\) \d+\.\d\d µs best of 100", out)
    for name in METHODS:
        m = re.search(
            rf"guidance step {name} +(\d+\.\d\d) µs/step best of 100, median (\d+\.\d\d)", out
        )
        assert m, f"no line for {name} in:\n{out}"
        best, median = float(m.group(1)), float(m.group(2))
        assert 0.0 < best <= median


@pytest.mark.parametrize("steps", ["0", "-5", "many"])
def test_bench_refuses_a_step_count_that_is_not_a_whole_number_above_zero(
    steps: str, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["bench", "--steps", steps])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert "--steps" in err[-1] and repr(steps) in err[-1]
