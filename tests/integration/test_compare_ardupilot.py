"""``fplir-companion compare --model ardupilot``: the service and ArduCopter's own AUTO on the
real ArduCopter SITL, one short path, one summary each, with ArduCopter flying its own
built-in hexa (``--physics hexa``) and the FPLIR model (``--physics fplir``,
``fplir-sitl --autopilot ardupilot``).

Skipped unless ``ARDUCOPTER_BIN`` names an ArduCopter SITL binary (a variable that is set but
wrong fails with its one-line error). Each method flies on a fresh ArduCopter at
``--speedup 10``; every wait inside ``compare`` is bounded, and so is the test.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from fplir_companion.cli.main import main
from fplir_companion.errors import ConfigError
from fplir_companion.sim.ardupilot_binary import ARDUCOPTER_BIN_ENV, arducopter_from_env
from tests.contract import CORNER_KEYS, SUMMARY_KEYS
from tests.integration.sitl_helpers import SHORT_L_TOML

try:
    FOUND = arducopter_from_env()
    FOUND_ERROR: ConfigError | None = None
except ConfigError as exc:  # set but wrong: the test fails with this line
    FOUND, FOUND_ERROR = None, exc
if FOUND is None and FOUND_ERROR is None:
    pytest.skip(
        f"{ARDUCOPTER_BIN_ENV} is not set (point it at an ArduCopter SITL binary)",
        allow_module_level=True,
    )

pytestmark = [pytest.mark.integration, pytest.mark.timeout(150)]

SHORT = SHORT_L_TOML

#: Per corner on this path (three runs each at --speedup 10, 2026-12-17), by what ArduCopter
#: flies, with the ``ardupilot`` profile tuned on the FPLIR: on the FPLIR model improved
#: 5.9-6.3 / 5.1-5.3 cm, AUTO 6.5-6.7 / 8.7-8.8 cm; on ArduPilot's built-in hexa improved
#: 7.1-7.8 / 7.9-8.2 cm, AUTO 4.9-5.3 cm (the hexa-tuned profile held 1.7-3.0 cm there, and the
#: FPLIR 6.8-7.3 / 7.5-7.9 cm: the profile now fits the FPLIR, and the light hexa pays for it).
#: The bounds leave room for run-to-run spread, not for a regression.
IMPROVED_CORNER_MAX_M = {"hexa": 0.10, "fplir": 0.08}
AUTO_CORNER_MAX_M = {"hexa": 0.08, "fplir": 0.10}
#: Either method's corners in a 5 m/s crosswind with 1 m/s gusts (see the test).
WINDY_CORNER_MAX_M = {"hexa": 0.15, "fplir": 0.6}


def _lockstep(physics: str) -> list[str]:
    """``--lockstep`` for the FPLIR physics (our JSON physics holds for the service's setpoint,
    so the flight is the same on a loaded host; AUTO is never held); ArduPilot's hexa keeps its
    own pace."""
    return ["--lockstep"] if physics == "fplir" else []


@pytest.mark.parametrize("physics", ["hexa", "fplir"])
def test_improved_and_auto_fly_the_same_path(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], physics: str
) -> None:
    if FOUND_ERROR is not None:
        pytest.fail(str(FOUND_ERROR), pytrace=False)
    path_file = tmp_path / "short-l.toml"
    path_file.write_text(SHORT, encoding="utf-8")
    rc = main(
        [
            "compare",
            "--model",
            "ardupilot",
            "--methods",
            "improved,auto",
            "--path",
            str(path_file),
            "--speedup",
            "10",
            "--physics",
            physics,
            *_lockstep(physics),
            "--json",
        ]
    )
    out = capsys.readouterr().out
    assert rc == 0, out
    lines = out.strip().splitlines()
    assert lines[0].startswith(f"path short-l: 4 waypoints, model ardupilot ({physics} physics;")
    assert any(ln.startswith("path time (first waypoint passed to last reached): ") for ln in lines)
    runs = json.loads(lines[-1])["runs"]
    assert [r["method"] for r in runs] == ["improved", "auto"]
    for r in runs:
        assert set(r) == SUMMARY_KEYS
        assert r["model"] == "ardupilot"
        assert r["path"] == "short-l"
        assert r["speed_m_s"] == 0.5
        assert r["completed"] is True
        # 10 m at 0.5 m/s: about 20 s of vehicle time, never much longer.
        assert 18.0 < r["duration_s"] < 35.0
        assert [c["index"] for c in r["corners"]] == [1, 2]
        assert [c["angle_deg"] for c in r["corners"]] == [90.0, pytest.approx(90.0, abs=6.0)]
        for c in r["corners"]:
            assert set(c) == CORNER_KEYS
            assert c["switch_time_s"] is not None
            assert c["max_error_m"] is not None
    imp, auto = runs
    assert all(c["max_error_m"] <= IMPROVED_CORNER_MAX_M[physics] for c in imp["corners"]), imp
    assert all(c["max_error_m"] <= AUTO_CORNER_MAX_M[physics] for c in auto["corners"]), auto
    if physics == "fplir":
        # On the FPLIR, which the ``ardupilot`` profile is tuned for, improved's worst corner is
        # tighter than AUTO's (6.3 against 8.7 cm at worst). On the light hexa it is not (7.8
        # against 5.3 cm): the hexa-tuned values (``fillet_min_arc_s`` 0.5) suit it instead.
        assert max(c["max_error_m"] for c in imp["corners"]) < max(
            c["max_error_m"] for c in auto["corners"]
        )
    # Switch times increase along the path in both.
    for r in runs:
        times = [c["switch_time_s"] for c in r["corners"]]
        assert times == sorted(times)


@pytest.mark.parametrize("physics", ["hexa", "fplir"])
def test_improved_and_auto_fly_in_the_same_wind(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], physics: str
) -> None:
    # A 5 m/s crosswind on the first leg with 1 m/s gusts (MIL-F-8785C's intensity for it):
    # ArduCopter's SIM_WIND_* on the hexa, fplir-sitl's Dryden air on the FPLIR, the same for
    # both methods (the parameters themselves: tests/unit/test_cli_wind.py). Measured, one run
    # each (2026-12-21), corners 1 / 2: on the hexa improved 5.9 / 9.4 cm, AUTO 6.5 / 8.2 cm
    # (still air: 7-8 / 5 cm); on the 38 kg FPLIR improved 5.8 / 12.9 cm, AUTO 12.1 / 38.9 cm:
    # Dryden's horizontal gusts change over T = 8.8 s in a 5 m/s wind, slow pushes that a
    # heavy vehicle's position loop rejects late. The bounds are about 1.5 times those.
    if FOUND_ERROR is not None:
        pytest.fail(str(FOUND_ERROR), pytrace=False)
    path_file = tmp_path / "short-l.toml"
    path_file.write_text(SHORT, encoding="utf-8")
    argv = ["compare", "--model", "ardupilot", "--physics", physics, "--methods", "improved,auto"]
    argv += _lockstep(physics)
    rc = main([*argv, "--path", str(path_file), "--wind", "0,5,0", "--gust", "1", "--json"])
    out = capsys.readouterr().out
    assert rc == 0, out
    lines = out.strip().splitlines()
    assert lines[0].endswith("wind N 0 E 5 D 0 m/s, gust 1 m/s")
    runs = json.loads(lines[-1])["runs"]
    assert [r["method"] for r in runs] == ["improved", "auto"]
    for r in runs:
        assert r["completed"] is True
        assert 18.0 < r["duration_s"] < 40.0
        bound_m = WINDY_CORNER_MAX_M[physics]
        assert all(c["max_error_m"] <= bound_m for c in r["corners"]), r["corners"]


@pytest.mark.timeout(240)
@pytest.mark.parametrize("speed", [0.2, 0.5])
def test_improved_follows_paper_abc_tighter_than_auto_in_no_more_time(
    capsys: pytest.CaptureFixture[str], speed: float
) -> None:
    # The bar the service is flown against: ArduCopter's own AUTO on the same path, the same
    # physics and the same air, flown in this test, not a figure measured once.
    if FOUND_ERROR is not None:
        pytest.fail(str(FOUND_ERROR), pytrace=False)
    rc = main(
        [
            "compare",
            "--model",
            "ardupilot",
            "--physics",
            "fplir",
            "--methods",
            "improved,auto",
            "--path",
            str(Path(__file__).resolve().parents[2] / "config" / "paths" / "paper-abc.toml"),
            "--speed",
            str(speed),
            "--speedup",
            "10",
            # The service's setpoints answer ArduCopter's positions in the same vehicle
            # instant, however loaded the host: AUTO, onboard, never waits on the host either.
            "--lockstep",
            "--json",
        ]
    )
    out = capsys.readouterr().out
    assert rc == 0, out
    imp, auto = json.loads(out.strip().splitlines()[-1])["runs"]
    assert (imp["method"], auto["method"]) == ("improved", "auto")
    for r in (imp, auto):
        assert r["completed"] is True and r["speed_m_s"] == speed
        assert [c["index"] for c in r["corners"]] == [1, 2, 3]
    worst_imp = max(c["max_error_m"] for c in imp["corners"])
    worst_auto = max(c["max_error_m"] for c in auto["corners"])
    assert worst_imp < worst_auto, (imp["corners"], auto["corners"])
    # In no more time: the path's duration within one position period per corner of AUTO's.
    assert imp["duration_s"] <= auto["duration_s"] + 0.15, (imp["duration_s"], auto["duration_s"])


#: paper-abc at 0.5 m/s on the FPLIR under ArduCopter (2026-12-21, docs/benchmarks.md): AUTO's
#: worst corner 7.9-8.1 cm in 55.6 s of path time; improved with trajectory setpoints and the
#: ``ardupilot`` profile 5.6 cm at worst (3.7 / 5.6 / 3.4) in 54.0 s, 4.4-5.9 cm with the values
#: tried around it. The bound is AUTO's worst: a trajectory flight that loses to it fails.
TRAJECTORY_CORNER_MAX_M = 0.08


@pytest.mark.timeout(120)
def test_improved_flies_paper_abc_with_trajectory_setpoints(
    capsys: pytest.CaptureFixture[str],
) -> None:
    # ArduCopter's GUIDED takes position + velocity + acceleration (type_mask 0x800) as
    # set_destination_posvelaccel: its position controller tracks the planned reference.
    if FOUND_ERROR is not None:
        pytest.fail(str(FOUND_ERROR), pytrace=False)
    paper_abc = Path(__file__).resolve().parents[2] / "config" / "paths" / "paper-abc.toml"
    argv = ["compare", "--model", "ardupilot", "--physics", "fplir", "--methods", "improved"]
    rc = main([*argv, "--setpoints", "trajectory", "--path", str(paper_abc), "--speed", "0.5",
               "--lockstep", "--json"])  # fmt: skip
    out = capsys.readouterr().out
    assert rc == 0, out
    (r,) = json.loads(out.strip().splitlines()[-1])["runs"]
    assert r["completed"] is True and r["method"] == "improved"
    assert [c["index"] for c in r["corners"]] == [1, 2, 3]
    assert all(c["switch_time_s"] is not None for c in r["corners"])
    worst = max(c["max_error_m"] for c in r["corners"])
    assert worst < TRAJECTORY_CORNER_MAX_M, r["corners"]
    # 26.4 m of filleted path at 0.5 m/s with the corners slowed: about 54 s, never much more.
    assert r["duration_s"] < 60.0, r["duration_s"]
