"""A fleet run's verdict: it fails when a vehicle's setpoints were too slow or paused too long.

ArduPilot GUIDED needs setpoints at 10 Hz or more; a vehicle of ``demo --vehicles N`` that
reached the end of its path with setpoints at 8.2 Hz and a 1.85 s pause in guidance (vehicle
time) is a fleet that does not work on this computer, and the run says so: exit 1 and one line
per failed vehicle. Here the verdict is judged on rows written by hand (no SITL, no socket); a
real fleet that falls short is flown in tests/integration/test_fleet_verdict.py.
"""

from __future__ import annotations

import argparse
import json
from typing import Any, cast

import pytest

from fplir_companion.cli import fleet as cli_fleet
from fplir_companion.cli.format import format_fleet_table
from fplir_companion.cli.main import main
from fplir_companion.guidance.path import WaypointPath
from fplir_companion.mission.logic import Sample
from fplir_companion.service.contracts import ServiceReport
from fplir_companion.sim import fleet as sim_fleet
from fplir_companion.sim.fleet import (
    MAX_STEP_GAP_S,
    MIN_SETPOINT_RATE_HZ,
    fleet_failures,
    fleet_ok,
    setpoint_figures,
    vehicle_problems,
)

PATH = WaypointPath("t", ((0.0, 0.0, -1.0), (4.0, 0.0, -1.0)), speed_m_s=0.5)


def row(vehicle_id: str = "fplir1", **over: Any) -> dict[str, Any]:
    """One vehicle's row of ``run_fleet``, a good run unless ``over`` says otherwise."""
    base: dict[str, Any] = {
        "vehicle_id": vehicle_id,
        "sysid": int(vehicle_id.removeprefix("fplir")),
        "east_offset_m": 0.0,
        "path": "t",
        "method": "improved",
        "speed_m_s": 0.5,
        "model": "sitl",
        "completed": True,
        "duration_s": 16.2,
        "rms_error_m": 0.012,
        "max_error_m": 0.041,
        "corners": [],
        "failsafes": [],
        "setpoints_sent": 330,
        "setpoint_rate_hz": 20.37,
        "max_step_gap_s": 0.061,
        "wall_s": 4.3,
        "telemetry": {"published": 300, "dropped": 0, "errors": 0},
    }
    base.update(over)
    return base


def test_the_issue_s_vehicle_fails_with_both_reasons() -> None:
    slow = row("fplir3", setpoint_rate_hz=8.2, max_step_gap_s=1.85)
    assert vehicle_problems(slow) == [
        "setpoint rate 8.2 Hz below 10 Hz",
        "longest gap 1.85 s above 0.5 s",
    ]
    rows = [row("fplir1"), row("fplir2"), slow]
    assert fleet_failures(rows) == [
        "fplir3: setpoint rate 8.2 Hz below 10 Hz; longest gap 1.85 s above 0.5 s"
    ]
    assert fleet_ok(rows) is False


def test_a_good_fleet_passes_and_the_limits_themselves_pass() -> None:
    assert (MIN_SETPOINT_RATE_HZ, MAX_STEP_GAP_S) == (10.0, 0.5)
    rows = [row("fplir1"), row("fplir2", setpoint_rate_hz=10.0, max_step_gap_s=0.5)]
    assert [vehicle_problems(r) for r in rows] == [[], []]
    assert fleet_failures(rows) == []
    assert fleet_ok(rows) is True


@pytest.mark.parametrize(
    ("over", "problems"),
    [
        ({"setpoint_rate_hz": 9.96}, ["setpoint rate 9.96 Hz below 10 Hz"]),
        ({"max_step_gap_s": 0.503}, ["longest gap 0.503 s above 0.5 s"]),
        ({"max_step_gap_s": 0.51}, ["longest gap 0.51 s above 0.5 s"]),
        (
            {"setpoint_rate_hz": None, "max_step_gap_s": None},
            ["no setpoint rate: fewer than two guidance steps"],
        ),
        ({"completed": False}, ["path not completed"]),
        (
            {"completed": False, "failsafes": ["following_error"], "setpoint_rate_hz": 4.0},
            [
                "path not completed",
                "failsafes following_error",
                "setpoint rate 4.0 Hz below 10 Hz",
            ],
        ),
    ],
)
def test_each_problem_is_named(over: dict[str, Any], problems: list[str]) -> None:
    assert vehicle_problems(row("fplir2", **over)) == problems
    assert fleet_failures([row("fplir2", **over)]) == [f"fplir2: {'; '.join(problems)}"]


def test_no_vehicle_is_no_fleet() -> None:
    assert fleet_ok([]) is False


def _report(times_s: list[float], sent: int) -> ServiceReport:
    samples = [Sample(t, (0.0, 0.0, -1.0), 0.0, cast(Any, None)) for t in times_s]
    return ServiceReport(True, [], {}, sent, [], samples)


def test_setpoint_figures_are_in_vehicle_time() -> None:
    # Guidance steps at 10.0 .. 14.0 s of vehicle time with one 1.5 s pause; 41 setpoints.
    times = [10.0, 10.5, 11.0, 12.5, 13.0, 13.5, 14.0]
    figures = setpoint_figures(_report(times, 41))
    assert figures == {"setpoint_rate_hz": pytest.approx(41 / 4.0), "max_step_gap_s": 1.5}
    assert setpoint_figures(_report([3.0], 5)) == {
        "setpoint_rate_hz": None,
        "max_step_gap_s": None,
    }


@pytest.mark.parametrize("value", ["0", "-1", "256", "two", "1.5"])
def test_vehicles_below_1_or_not_a_count_is_exit_2_with_one_line(
    value: str, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["demo", "--vehicles", value])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    errors = [line for line in err.splitlines() if "error:" in line]
    assert len(errors) == 1, err
    assert "argument --vehicles:" in errors[0] and repr(value) in errors[0]
    assert "Traceback" not in err


def _args(**over: Any) -> argparse.Namespace:
    # A router endpoint is given so that nothing binds a port to pick one.
    base = {"vehicles": 3, "speedup": 4.0, "json": True, "router": "tcp/127.0.0.1:7447"}
    base.update(over)
    return argparse.Namespace(**base)


def _fake_fleet(
    monkeypatch: pytest.MonkeyPatch, rows: list[dict[str, Any]]
) -> list[dict[str, Any]]:
    calls: list[dict[str, Any]] = []

    async def run_fleet(*args: Any, **kwargs: Any) -> list[dict[str, Any]]:
        calls.append(kwargs)
        return rows

    monkeypatch.setattr(sim_fleet, "run_fleet", run_fleet)
    return calls


def test_an_overloaded_fleet_exits_1_with_a_line_per_failed_vehicle(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    rows = [
        row("fplir1"),
        row("fplir2", setpoint_rate_hz=9.4),
        row("fplir3", setpoint_rate_hz=8.2, max_step_gap_s=1.85),
    ]
    calls = _fake_fleet(monkeypatch, rows)
    rc = cli_fleet.cmd_fleet_demo(_args(), cast(Any, None), PATH, cast(Any, None))
    out = capsys.readouterr().out.splitlines()
    assert rc == 1
    assert calls[0]["vehicles"] == 3
    assert "fleet FAILED: 2 of 3 vehicles" in out
    assert "fplir2: setpoint rate 9.4 Hz below 10 Hz" in out
    assert "fplir3: setpoint rate 8.2 Hz below 10 Hz; longest gap 1.85 s above 0.5 s" in out
    assert not any(line.startswith("fplir1:") for line in out)
    last = json.loads(out[-1])
    assert last["ok"] is False
    assert last["failures"] == [
        "fplir2: setpoint rate 9.4 Hz below 10 Hz",
        "fplir3: setpoint rate 8.2 Hz below 10 Hz; longest gap 1.85 s above 0.5 s",
    ]
    assert [v["problems"] for v in last["vehicles"]] == [
        [],
        ["setpoint rate 9.4 Hz below 10 Hz"],
        ["setpoint rate 8.2 Hz below 10 Hz", "longest gap 1.85 s above 0.5 s"],
    ]
    # The table's verdict column: yes, NO, NO, while all three "done" say yes.
    table = [line.split() for line in out if line.startswith("fplir") and ":" not in line]
    assert [(t[0], t[3], t[4]) for t in table] == [
        ("fplir1", "yes", "yes"),
        ("fplir2", "NO", "yes"),
        ("fplir3", "NO", "yes"),
    ]


def test_a_fleet_that_kept_the_rates_exits_0(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    _fake_fleet(monkeypatch, [row("fplir1"), row("fplir2")])
    rc = cli_fleet.cmd_fleet_demo(_args(vehicles=2), cast(Any, None), PATH, cast(Any, None))
    out = capsys.readouterr().out.splitlines()
    assert rc == 0
    assert not any("FAILED" in line for line in out)
    assert any(line.startswith("fleet ok: 2 vehicles") for line in out)
    assert json.loads(out[-1])["ok"] is True


def test_fleet_table_without_a_verdict_shows_a_dash() -> None:
    lines = format_fleet_table([row("fplir1")]).splitlines()
    assert lines[0].split()[:5] == ["vehicle", "sysid", "east", "m", "ok"]
    assert lines[1].split()[:5] == ["fplir1", "1", "0.0", "-", "yes"]
