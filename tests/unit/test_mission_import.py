"""Mission import keeps the mission's meaning: loiters, take-off, land, merges, refusals.

Geometry as in test_pathimport.py: at 47° N, 1e-5° of latitude is 1.111708 m north and 1e-5° of
longitude 0.760560 m east (WGS-84, hand-computed there). Every plan here is built from
items with home (47°, 8°, 488 m AMSL) and relative altitudes unless said otherwise.
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

import pytest

from fplir_companion.cli.main import main
from fplir_companion.errors import PathFileError
from fplir_companion.files.pathfile import config_dir, load_path
from fplir_companion.files.pathimport import MERGE_DISTANCE_M, import_path, load_any_path

N1 = 1.111708  # 1e-5° of latitude at 47° (m)
E1 = 0.760560  # 1e-5° of longitude at 47° (m)
HOME = (47.0, 8.0, 488.0)
DATA = Path(__file__).resolve().parents[1] / "data"
LOITER_PLAN = config_dir() / "paths" / "loiter-at-waypoint.plan"


def item(command: int, lat: float | None, lon: float | None, alt: float, p1: float = 0.0) -> Any:
    """A SimpleItem in the relative-altitude frame (3), as QGroundControl writes it."""
    return {
        "type": "SimpleItem",
        "command": command,
        "frame": 3,
        "params": [p1, 0, 0, None, lat, lon, alt],
        "autoContinue": True,
    }


def do(command: int, *params: float) -> Any:
    """A DO_/CONDITION_ item (frame 2, MAV_FRAME_MISSION)."""
    full = [*params, *([0.0] * (7 - len(params)))]
    return {"type": "SimpleItem", "command": command, "frame": 2, "params": full}


def wp(dn: float, de: float, alt: float = 3.0, hold_s: float = 0.0) -> Any:
    """NAV_WAYPOINT ``dn`` × 1e-5° north and ``de`` × 1e-5° east of home."""
    return item(16, 47.0 + dn * 1e-5, 8.0 + de * 1e-5, alt, hold_s)


def takeoff(alt: float = 3.0) -> Any:
    return item(22, 47.0, 8.0, alt)


def loiter(dn: float, de: float, seconds: float, alt: float = 3.0) -> Any:
    return item(19, 47.0 + dn * 1e-5, 8.0 + de * 1e-5, alt, seconds)


def land(lat: float = 0.0, lon: float = 0.0) -> Any:
    return item(21, lat, lon, 0.0)


def write_plan(tmp_path: Path, items: list[Any], name: str = "m.plan") -> Path:
    plan = {
        "fileType": "Plan",
        "version": 1,
        "mission": {"version": 2, "plannedHomePosition": list(HOME), "items": items},
    }
    f = tmp_path / name
    f.write_text(json.dumps(plan, indent=2), encoding="utf-8")
    return f


def ned(dn: float, de: float, alt: float = 3.0) -> tuple[float, float, float]:
    return (dn * N1, de * E1, -alt)


def assert_waypoints(got: Any, expected: list[tuple[float, float, float]]) -> None:
    assert len(got) == len(expected)
    for g, e in zip(got, expected, strict=True):
        assert g == pytest.approx(e, abs=2e-6)


def refused(tmp_path: Path, items: list[Any], expected: str) -> PathFileError:
    """The import of ``items`` refused with ``expected`` after the file's name; the error."""
    f = write_plan(tmp_path, items)
    with pytest.raises(PathFileError, match=re.escape(f"{f}: {expected}")) as info:
        import_path(f)
    return info.value


# ---------------------------------------------------------------- loiters become holds


def test_loiter_at_a_waypoints_own_position_merges_into_it_with_its_hold(tmp_path: Path) -> None:
    f = write_plan(tmp_path, [takeoff(), wp(0, 0), wp(3, 0), loiter(3, 0, 5), wp(3, 3), land()])
    imp = import_path(f)
    assert_waypoints(imp.path.waypoints_ned_m, [ned(0, 0), ned(3, 0), ned(3, 3)])
    assert imp.path.hold_s == (0.0, 5.0, 0.0)
    assert imp.conversions == (
        "mission.items[0] NAV_TAKEOFF 3 m → take-off height 3 m "
        "(not a waypoint: the path starts at the next one)",
        "mission.items[3] NAV_LOITER_TIME 5 s → hold 5 s at waypoint 2 "
        "(same position: merged into it)",
        "mission.items[5] NAV_LAND → on_done land at waypoint 3",
    )


def test_loiter_at_its_own_position_is_a_waypoint_with_a_hold(tmp_path: Path) -> None:
    f = write_plan(tmp_path, [wp(0, 0), loiter(3, 0, 2.5), wp(3, 3)])
    imp = import_path(f)
    assert_waypoints(imp.path.waypoints_ned_m, [ned(0, 0), ned(3, 0), ned(3, 3)])
    assert imp.path.hold_s == (0.0, 2.5, 0.0)
    assert imp.conversions == ("mission.items[1] NAV_LOITER_TIME 2.5 s → hold 2.5 s at waypoint 2",)
    assert imp.takeoff_altitude_m is None and imp.on_done is None


def test_loiter_here_and_waypoint_hold_and_delay_add_up(tmp_path: Path) -> None:
    # A waypoint's own param1 (hold time), then a loiter "here" (lat/lon 0, altitude 0: the
    # previous waypoint, at its height), then a NAV_DELAY of 1 s: one waypoint held 2+3+1 s.
    f = write_plan(
        tmp_path,
        [wp(0, 0), wp(3, 0, hold_s=2.0), item(19, 0, 0, 0, 3.0), do(93, 1.0), wp(3, 3)],
    )
    imp = import_path(f)
    assert_waypoints(imp.path.waypoints_ned_m, [ned(0, 0), ned(3, 0), ned(3, 3)])
    assert imp.path.hold_s == (0.0, 6.0, 0.0)
    assert imp.conversions == (
        "mission.items[1] NAV_WAYPOINT hold 2 s → hold 2 s at waypoint 2",
        "mission.items[2] NAV_LOITER_TIME 3 s → hold 3 s at waypoint 2 "
        "(same position: merged into it)",
        "mission.items[3] NAV_DELAY 1 s → hold 1 s at waypoint 2",
    )


def test_repeated_waypoint_is_merged_not_refused(tmp_path: Path) -> None:
    # Formerly "mission.items[2]: repeats mission.items[1] (zero-length segment)".
    f = write_plan(tmp_path, [wp(0, 0), wp(3, 0), wp(3, 0), wp(3, 3)])
    imp = import_path(f)
    assert_waypoints(imp.path.waypoints_ned_m, [ned(0, 0), ned(3, 0), ned(3, 3)])
    assert imp.conversions == (
        "mission.items[2] NAV_WAYPOINT at the position of waypoint 2 → merged into waypoint 2",
    )


def test_merge_distance(tmp_path: Path) -> None:
    # 0.8 cm apart (within MERGE_DISTANCE_M, 1 cm) merge; 1.5 cm apart are two waypoints.
    assert MERGE_DISTANCE_M == 0.01
    f = write_plan(tmp_path, [wp(0, 0), wp(3, 0, alt=3.0), wp(3, 0, alt=3.008), wp(3, 3)])
    assert len(import_path(f).path.waypoints_ned_m) == 3
    f = write_plan(tmp_path, [wp(0, 0), wp(3, 0, alt=3.0), wp(3, 0, alt=3.015), wp(3, 3)])
    assert len(import_path(f).path.waypoints_ned_m) == 4


def test_wpl_loiter(tmp_path: Path) -> None:
    f = tmp_path / "m.waypoints"
    rows = [
        "0\t1\t0\t16\t0\t0\t0\t0\t47.0\t8.0\t488.0\t1",
        "1\t0\t3\t22\t0\t0\t0\t0\t0\t0\t3.0\t1",
        "2\t0\t3\t16\t0\t0\t0\t0\t47.0\t8.0\t3.0\t1",
        "3\t0\t3\t16\t0\t0\t0\t0\t47.00003\t8.0\t3.0\t1",
        "4\t0\t3\t19\t5\t0\t0\t0\t47.00003\t8.0\t3.0\t1",
        "5\t0\t3\t16\t0\t0\t0\t0\t47.00003\t8.00003\t3.0\t1",
        "6\t0\t3\t21\t0\t0\t0\t0\t0\t0\t0\t1",
    ]
    f.write_text("QGC WPL 110\n" + "\n".join(rows) + "\n")
    imp = import_path(f)
    assert_waypoints(imp.path.waypoints_ned_m, [ned(0, 0), ned(3, 0), ned(3, 3)])
    assert imp.path.hold_s == (0.0, 5.0, 0.0)
    assert imp.takeoff_altitude_m == 3.0 and imp.on_done == "land"
    assert imp.conversions[1] == (
        "line 6 NAV_LOITER_TIME 5 s → hold 5 s at waypoint 2 (same position: merged into it)"
    )


# ---------------------------------------------------------------- take-off and land


def test_takeoff_then_a_waypoint_above_it(tmp_path: Path) -> None:
    # The most common QGroundControl shape: formerly refused as a zero-length segment.
    f = write_plan(tmp_path, [takeoff(3.0), wp(0, 0, 3.0), wp(4, 0, 3.0), wp(4, 4, 3.0)])
    imp = import_path(f)
    assert imp.takeoff_altitude_m == 3.0
    assert imp.path.takeoff_altitude_m == 3.0
    assert imp.path.start_ned_m == (0.0, 0.0, 0.0)  # on the ground where it takes off
    assert_waypoints(imp.path.waypoints_ned_m, [ned(0, 0), ned(4, 0), ned(4, 4)])
    assert imp.on_done is None and imp.path.on_done is None


def test_takeoff_in_amsl_and_at_its_own_position(tmp_path: Path) -> None:
    # AMSL 492.5 m over a home at 488 m: 4.5 m up; 2e-5° east of home.
    to = {**takeoff(), "frame": 0, "params": [0, 0, 0, None, 47.0, 8.00002, 492.5]}
    f = write_plan(tmp_path, [to, wp(0, 2, 4.5), wp(4, 2, 4.5)])
    imp = import_path(f)
    assert imp.takeoff_altitude_m == pytest.approx(4.5)
    assert imp.path.start_ned_m == pytest.approx((0.0, 2 * E1, 0.0), abs=2e-6)


@pytest.mark.parametrize(
    ("items", "expected"),
    [
        (
            [takeoff(0.2), wp(0, 0), wp(3, 0)],
            "mission.items[0].params[6]: take-off height 0.2 m is out of range [0.5, 120] m",
        ),
        (
            [wp(0, 0), takeoff(), wp(3, 0)],
            "mission.items[1]: NAV_TAKEOFF after waypoint 1 is not supported",
        ),
        (
            [takeoff(), wp(0, 0)],
            "mission.items: needs at least 2 waypoints, got 1 (NAV_TAKEOFF sets the take-off "
            "height and is not one)",
        ),
    ],
    ids=["height", "after_a_waypoint", "takeoff_and_one_waypoint"],
)
def test_takeoff_mistakes(tmp_path: Path, items: list[Any], expected: str) -> None:
    refused(tmp_path, items, expected)


def test_land_last_means_on_done_land(tmp_path: Path) -> None:
    f = write_plan(tmp_path, [takeoff(), wp(0, 0), wp(3, 0), land()])
    imp = import_path(f)
    assert imp.on_done == "land" and imp.path.on_done == "land"
    assert len(imp.path.waypoints_ned_m) == 2  # "here": no waypoint of its own
    assert imp.conversions[-1] == "mission.items[3] NAV_LAND → on_done land at waypoint 2"


def test_land_elsewhere_flies_there_first_at_the_same_height(tmp_path: Path) -> None:
    # LAND 3e-5° east of the last waypoint, altitude 0: fly there at 3 m, then land.
    f = write_plan(tmp_path, [wp(0, 0), wp(3, 0), land(47.00003, 8.00003)])
    imp = import_path(f)
    assert_waypoints(imp.path.waypoints_ned_m, [ned(0, 0), ned(3, 0), ned(3, 3)])
    assert imp.on_done == "land"
    assert imp.conversions == (
        "mission.items[2] NAV_LAND → waypoint 3 at the height of waypoint 2, "
        "then on_done land there",
    )


def test_land_before_the_end_is_refused(tmp_path: Path) -> None:
    err = refused(
        tmp_path,
        [wp(0, 0), wp(3, 0), land(), wp(3, 3)],
        "mission.items[2]: NAV_LAND before mission.items[3] (NAV_WAYPOINT) would land mid-mission",
    )
    assert "\n" not in str(err)  # one line for the user


def test_items_after_a_last_land_that_do_not_fly_are_fine(tmp_path: Path) -> None:
    f = write_plan(tmp_path, [wp(0, 0), wp(3, 0), land(), do(206, 0.0)])
    imp = import_path(f)
    assert imp.on_done == "land"
    assert imp.conversions[-1] == (
        "mission.items[3] DO_SET_CAM_TRIGG_DIST → skipped (no effect on the route)"
    )


# ---------------------------------------------------------------- another route: refused


@pytest.mark.parametrize(
    ("command", "name"),
    [
        (177, "DO_JUMP"),
        (17, "NAV_LOITER_UNLIM"),
        (18, "NAV_LOITER_TURNS"),
        (20, "NAV_RETURN_TO_LAUNCH"),
        (82, "NAV_SPLINE_WAYPOINT"),
        (179, "DO_SET_HOME"),
        (189, "DO_LAND_START"),
    ],
)
def test_another_route_is_refused_naming_the_item(tmp_path: Path, command: int, name: str) -> None:
    other = {**wp(3, 3), "command": command}
    err = refused(
        tmp_path,
        [takeoff(), wp(0, 0), wp(3, 0), wp(0, 3), other, wp(6, 0)],
        f"mission.items[4]: MAV_CMD_{name} would fly another route; not supported",
    )
    assert "\n" not in str(err)  # one line for the user


def test_do_jump_refused_in_wpl(tmp_path: Path) -> None:
    f = tmp_path / "m.waypoints"
    f.write_text(
        "QGC WPL 110\n"
        "0\t1\t0\t16\t0\t0\t0\t0\t47.0\t8.0\t488.0\t1\n"
        "1\t0\t3\t16\t0\t0\t0\t0\t47.0\t8.0\t3.0\t1\n"
        "2\t0\t3\t16\t0\t0\t0\t0\t47.00003\t8.0\t3.0\t1\n"
        "3\t0\t0\t177\t1\t3\t0\t0\t0\t0\t0\t1\n"
    )
    with pytest.raises(
        PathFileError,
        match=re.escape(f"{f}: line 5: MAV_CMD_DO_JUMP would fly another route; not supported"),
    ):
        import_path(f)


# ---------------------------------------------------------------- speed, delays, bad values


def test_speed_before_the_second_waypoint_is_the_path_speed(tmp_path: Path) -> None:
    # QGroundControl writes a waypoint's "flight speed" as a DO_CHANGE_SPEED right after it.
    f = write_plan(tmp_path, [takeoff(), wp(0, 0), do(178, 1, 0.4, -1), wp(3, 0), wp(3, 3)])
    imp = import_path(f)
    assert imp.path.speed_m_s == 0.4
    assert "mission.items[2] DO_CHANGE_SPEED 0.4 m/s → path speed 0.4 m/s" in imp.conversions


def test_speed_changed_mid_path_is_refused(tmp_path: Path) -> None:
    # Converting it would fly waypoints 1 to 2 at 0.4 m/s too, which the file does not say.
    err = refused(
        tmp_path,
        [wp(0, 0), wp(3, 0), do(178, 1, 0.4, -1), wp(3, 3)],
        "mission.items[2].params[1]: DO_CHANGE_SPEED 0.4 m/s after waypoint 2 would fly "
        "waypoints 1 to 2 at another speed than the rest",
    )
    assert "\n" not in str(err)  # one line for the user


def test_climb_speed_and_no_change_are_skipped_and_listed(tmp_path: Path) -> None:
    f = write_plan(tmp_path, [wp(0, 0), do(178, 2, 0.4), do(178, 1, -1), wp(3, 0)])
    imp = import_path(f)
    assert imp.path.speed_m_s is None
    assert imp.conversions == (
        "mission.items[1] DO_CHANGE_SPEED → skipped (a climb or descent speed; "
        "the path has one cruise speed)",
        "mission.items[2] DO_CHANGE_SPEED → skipped (no speed change; "
        "the path has one cruise speed)",
    )


@pytest.mark.parametrize(
    ("items", "expected"),
    [
        (
            [wp(0, 0), loiter(3, 0, -5), wp(3, 3)],
            "mission.items[1].params[0]: loiter time must be a finite number >= 0 s, got -5.0",
        ),
        (
            [wp(0, 0), {**loiter(3, 0, 0), "params": [None, 0, 0, None, 47.00003, 8.0, 3]}],
            "mission.items[1].params[0]: loiter time must be a finite number >= 0 s, got nan",
        ),
        (
            [wp(0, 0), wp(3, 0, hold_s=-1.0), wp(3, 3)],
            "mission.items[1].params[0]: hold time must be a finite number >= 0 s, got -1.0",
        ),
        (
            [wp(0, 0), do(93, -1.0, 12, 30), wp(3, 3)],
            "mission.items[1].params[0]: NAV_DELAY until a time of day (param1 = -1) is not "
            "supported",
        ),
        (
            [takeoff(), do(93, 2.0), wp(0, 0), wp(3, 3)],
            "mission.items[1]: NAV_DELAY before the first waypoint is not supported",
        ),
        (
            [takeoff(), item(19, 0, 0, 0, 2.0), wp(0, 0), wp(3, 3)],
            'mission.items[1]: NAV_LOITER_TIME without a position ("here") needs a waypoint',
        ),
    ],
    ids=["negative", "null", "waypoint_hold", "time_of_day", "delay_first", "loiter_here_first"],
)
def test_hold_mistakes_name_the_item(tmp_path: Path, items: list[Any], expected: str) -> None:
    refused(tmp_path, items, expected)


# ---------------------------------------------------------------- the API and check


def test_load_any_path_is_the_path_of_import_path(tmp_path: Path) -> None:
    for f in (LOITER_PLAN, DATA / "line-approach.plan", DATA / "line-approach.waypoints"):
        assert load_any_path(f) == import_path(f).path
    toml = config_dir() / "paths" / "paper-abc.toml"
    assert import_path(toml).path == load_path(toml)
    assert import_path(toml).conversions == ()


def test_the_shipped_loiter_plan() -> None:
    imp = import_path(LOITER_PLAN)
    assert imp.takeoff_altitude_m == 3.0 and imp.on_done == "land"
    assert imp.path.speed_m_s == 0.3
    assert imp.path.hold_s == (0.0, 5.0, 0.0)
    assert_waypoints(imp.path.waypoints_ned_m, [ned(0, 0), ned(3, 0), ned(3, 3)])
    assert len(imp.conversions) == 4


def test_check_lists_every_conversion(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["check", "--path", str(LOITER_PLAN)]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].startswith(f"{LOITER_PLAN}: ok: loiter-at-waypoint, 3 waypoints, ")
    # Right after the verdict, one line per conversion, in the file's order.
    assert lines[1:5] == [
        "import: mission.items[0] NAV_TAKEOFF 3 m → take-off height 3 m "
        "(not a waypoint: the path starts at the next one)",
        "import: mission.items[1] DO_CHANGE_SPEED 0.3 m/s → path speed 0.3 m/s",
        "import: mission.items[4] NAV_LOITER_TIME 5 s → hold 5 s at waypoint 2 "
        "(same position: merged into it)",
        "import: mission.items[6] NAV_LAND → on_done land at waypoint 3",
    ]


def test_check_of_a_toml_lists_no_conversion(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["check", "--path", str(config_dir() / "paths" / "paper-abc.toml")]) == 0
    assert not any(x.startswith("import:") for x in capsys.readouterr().out.splitlines())
