"""The goals table's verdicts from given figures (``sim.goals``): every corner at most 60 % of
AUTO's and the path time at most AUTO's for PASS, a failed or refused flight a FAIL that says
why, the airs by name, and the crosswind leg's error after its settling time."""

from __future__ import annotations

import math

import pytest

from fplir_companion.errors import ConfigError
from fplir_companion.sim.goals import (
    AirCase,
    CrosswindRow,
    Flight,
    Row,
    corner_ratio,
    crosswind_error_m,
    crosswind_table,
    failed_flight,
    goal_airs,
    goals_table,
    verdict,
)

AUTO = Flight((0.065, 0.079, 0.081), 55.6, True)


def test_every_corner_within_60_percent_and_no_slower_passes() -> None:
    v = verdict(Flight((0.039, 0.04, 0.02), 55.6, True), AUTO)
    assert v.passed and v.corners_ok and v.time_ok and v.why == ""
    assert v.ratios == pytest.approx((0.6, 0.506, 0.247), abs=1e-3)
    assert v.worst_ratio == pytest.approx(0.6)


def test_one_corner_over_fails_naming_it() -> None:
    # The measured 0.5 m/s trajectory row of paper-abc on the FPLIR: 3.7 / 5.6 / 3.4 cm.
    v = verdict(Flight((0.037, 0.056, 0.034), 54.0, True), AUTO)
    assert not v.passed and v.time_ok and not v.corners_ok
    assert v.why == "corner 2 > 60%"
    assert v.ratios == pytest.approx((0.569, 0.709, 0.420), abs=1e-3)


def test_slower_than_auto_fails_however_tight() -> None:
    v = verdict(Flight((0.01, 0.01, 0.01), 55.7, True), AUTO)
    assert not v.passed and v.corners_ok and not v.time_ok
    assert v.why == "slower than AUTO"


def test_a_failsafe_or_an_incomplete_flight_fails() -> None:
    v = verdict(Flight((0.01, 0.01, 0.01), 50.0, True, ("join_diverging",)), AUTO)
    assert not v.passed and "improved failsafes join_diverging" in v.why
    v = verdict(Flight((0.01, 0.01, None), None, False), AUTO)
    assert not v.passed and "improved did not complete" in v.why
    assert v.ratios[2] is None and v.worst_ratio is None


def test_a_refused_or_failed_flight_fails_with_why() -> None:
    v = verdict(failed_flight("refused: corner 2 needs 1.3 m/s²"), AUTO)
    assert not v.passed and v.why == "improved: refused: corner 2 needs 1.3 m/s²"
    assert v.ratios == ()
    v = verdict(Flight((0.01, 0.01, 0.01), 50.0, True), failed_flight("link dropped"))
    assert not v.passed and v.why == "AUTO: link dropped"


def test_a_zero_auto_corner_is_an_infinite_ratio() -> None:
    assert corner_ratio(0.01, 0.0) == math.inf
    assert corner_ratio(0.0, 0.0) == 0.0
    assert corner_ratio(None, 0.05) is None


def test_the_airs_by_name_blow_from_that_direction() -> None:
    still, north, east, south, west = goal_airs(["still", "N", "E", "S", "W"])
    assert still == AirCase("still")
    # From the north: the air moves south.
    assert north.wind_ned_m_s == (-5.0, 0.0, 0.0) and north.gust_m_s == 1.0
    assert east.wind_ned_m_s == (0.0, -5.0, 0.0)
    assert south.wind_ned_m_s == (5.0, 0.0, 0.0)
    assert west.wind_ned_m_s == (0.0, 5.0, 0.0)
    assert north.label == "5 m/s from N + 1 m/s turb." and still.label == "still"
    with pytest.raises(ConfigError, match="--winds: NE: unknown air"):
        goal_airs(["NE"])


def test_the_table_shows_each_row_with_its_verdict() -> None:
    rows = [
        Row("fplir", AirCase("still"), "paper-abc", 0.2, Flight((0.02, 0.022, 0.027), 134.5, True),
            Flight((0.033, 0.051, 0.054), 134.7, True)),
        Row("hexa", goal_airs(["E"])[0], "paper-abc", 0.5, Flight((0.037, 0.056, 0.034), 54.0, True),
            AUTO),
    ]  # fmt: skip
    lines = goals_table(rows).splitlines()
    assert len(lines) == 4 and lines[1].startswith("|---")
    assert lines[2] == (
        "| FPLIR (JSON physics) | still | paper-abc | 0.2 m/s | 2.0 / 2.2 / 2.7 | 3.3 / 5.1 / 5.4 "
        "| 61 / 43 / 50 | 134.5 / 134.7 | FAIL (corner 1 > 60%) |"
    )
    assert "| ArduPilot's hexa | 5 m/s from E + 1 m/s turb. |" in lines[3]
    assert lines[3].endswith("| 54.0 / 55.6 | FAIL (corner 2 > 60%) |")


def test_the_crosswind_error_is_the_worst_after_the_settling_time() -> None:
    times = [0.1 * k for k in range(200)]
    # 10 cm on joining the leg at 2 s, decaying to 1 cm; a 3 cm spike at 7.5 s counts, a
    # 5 cm one at 6.5 s (before 2 + 5 s) does not.
    errors = [0.01 + 0.09 * math.exp(-(t - 2.0)) if t >= 2.0 else 0.2 for t in times]
    errors[65] = 0.05
    errors[75] = 0.03
    assert crosswind_error_m(times, errors, 2.0, 19.0) == pytest.approx(0.03)
    errors[75] = 0.01
    assert crosswind_error_m(times, errors, 2.0, 19.0) == pytest.approx(
        0.01 + 0.09 * math.exp(-5.0), abs=1e-9
    )
    assert crosswind_error_m(times, errors, None, 19.0) is None
    assert crosswind_error_m(times, errors, 2.0, 6.0) is None  # the leg ended before


def test_the_crosswind_rows_pass_at_2_cm() -> None:
    rows = [
        CrosswindRow("fplir", 0.5, 5.0, 0.015),
        CrosswindRow("hexa", 0.5, 5.0, 0.025),
        CrosswindRow("hexa", 1.0, 5.0, None, "link dropped"),
    ]
    assert [r.passed for r in rows] == [True, False, False]
    lines = crosswind_table(rows).splitlines()
    assert lines[2] == "| FPLIR (JSON physics) | 5 m/s steady | 0.5 m/s | 1.5 | PASS |"
    assert lines[3].endswith("| 2.5 | FAIL (> 2 cm) |")
    assert lines[4].endswith("| - | FAIL (link dropped) |")
