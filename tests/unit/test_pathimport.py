"""Mission import: QGroundControl .plan and QGC WPL 110 -> local NED about the home.

Hand computation used throughout (WGS-84, a = 6 378 137 m, e² = 0.00669438):

at φ0 = 47°: sin²φ0 = 0.5348782, w = 1 - e²·sin²φ0 = 0.9964193,
  M = a(1 - e²)/w^1.5 = 6 335 439.3 / 0.9946338 = 6 369 620 m   (meridian radius)
  N = a/√w = 6 378 137 / 0.9982080 = 6 389 587 m                 (prime vertical)
  1e-5° = 1.745329e-7 rad, so 1e-5° of latitude  = M·1.745329e-7 = 1.111708 m north,
  1e-5° of longitude = N·cos 47°·1.745329e-7 = 6 389 587·0.6819984·1.745329e-7 = 0.760560 m east.
  (Meridian-arc tables give 111 170 m per degree of latitude at 47°: the same 1.11170 m.)
at φ0 = 0°: M = a(1 - e²) = 6 335 439.3 m -> 1.105742 m north; N = a -> 1.113195 m east.

The samples in tests/data are the same mission written by QGroundControl (.plan) and by
Mission Planner (.waypoints): home (47°, 8°, 488 m AMSL); TAKEOFF to 3 m above home; speed
0.3 m/s; waypoints 2e-5° north at 6 m, then 3e-5° east at 6.5 m, then 4e-5° north at 494.5 m
AMSL (= 6.5 m above home); LAND there. The TAKEOFF is the take-off height (3 m), not a
waypoint, and the LAND is ``on_done = "land"`` at the last waypoint (tests/unit/
test_mission_import.py has the conversions themselves).
"""

from __future__ import annotations

import copy
import json
import re
import shutil
from pathlib import Path
from typing import Any

import pytest

from fplir_companion.errors import PathFileError
from fplir_companion.files.pathfile import config_dir, load_path
from fplir_companion.files.pathimport import global_to_ned_m, load_any_path

DATA = Path(__file__).resolve().parents[1] / "data"
PLAN = DATA / "line-approach.plan"
WPL = DATA / "line-approach.waypoints"

NORTH_1E5_47_M = 1.111708
EAST_1E5_47_M = 0.760560
N2 = 2 * NORTH_1E5_47_M  # 2e-5° of latitude at 47° (m)
N4 = 4 * NORTH_1E5_47_M
E3 = 3 * EAST_1E5_47_M

SAMPLE_NED_M = [
    (N2, 0.0, -6.0),
    (N2, E3, -6.5),
    (N4, E3, -6.5),
]


def _assert_waypoints(got: tuple[tuple[float, float, float], ...], expected: Any) -> None:
    assert len(got) == len(expected)
    for g, e in zip(got, expected, strict=True):
        assert g == pytest.approx(e, abs=2e-6)


# ---------------------------------------------------------------- the conversion


def test_one_e5_degree_at_47_north() -> None:
    home = (47.0, 8.0, 488.0)
    assert global_to_ned_m(47.00001, 8.0, 0.0, home) == pytest.approx(
        (NORTH_1E5_47_M, 0.0, 0.0), abs=1e-6
    )
    assert global_to_ned_m(47.0, 8.00001, 0.0, home) == pytest.approx(
        (0.0, EAST_1E5_47_M, 0.0), abs=1e-6
    )
    assert global_to_ned_m(46.99999, 7.99999, -2.0, home) == pytest.approx(
        (-NORTH_1E5_47_M, -EAST_1E5_47_M, -2.0), abs=1e-6
    )


def test_one_e5_degree_at_the_equator() -> None:
    home = (0.0, 0.0, 0.0)
    assert global_to_ned_m(0.00001, 0.00001, 0.0, home) == pytest.approx(
        (1.105742, 1.113195, 0.0), abs=1e-6
    )


def test_longitude_wraps_at_the_antimeridian() -> None:
    # 179.99999° E to 179.99999° W is 2e-5° east, not 359.99998° west.
    got = global_to_ned_m(0.0, -179.99999, 0.0, (0.0, 179.99999, 0.0))
    assert got == pytest.approx((0.0, 2 * 1.113195, 0.0), abs=1e-5)


# ---------------------------------------------------------------- the real-format samples


@pytest.mark.parametrize("file", [PLAN, WPL], ids=["plan", "wpl"])
def test_sample_files(file: Path) -> None:
    path = load_any_path(file)
    assert path.name == "line-approach"
    assert path.speed_m_s == pytest.approx(0.3)
    _assert_waypoints(path.waypoints_ned_m, SAMPLE_NED_M)
    assert path.takeoff_altitude_m == 3.0
    assert path.on_done == "land"
    assert path.start_ned_m == (0.0, 0.0, 0.0)  # the TAKEOFF's position: home, on the ground


@pytest.mark.parametrize("file", [PLAN, WPL], ids=["plan", "wpl"])
def test_home_from_the_argument_wins(file: Path) -> None:
    # Home moved 2e-5° north and 2 m up: north shifts by -N2; relative altitudes keep their
    # down; the AMSL waypoint (494.5 m) is now 4.5 m above home. The TAKEOFF at the old home
    # (plan) or at "here" = the new home (WPL, lat/lon 0) differ, as each file says.
    path = load_any_path(file, home_lat_lon_alt=(47.00002, 8.0, 490.0))
    start = (-N2, 0.0, 0.0) if file == PLAN else (0.0, 0.0, 0.0)
    assert path.start_ned_m == pytest.approx(start, abs=2e-6)
    _assert_waypoints(path.waypoints_ned_m, [(0.0, 0.0, -6.0), (0.0, E3, -6.5), (N2, E3, -4.5)])


def test_toml_goes_to_the_toml_loader() -> None:
    f = config_dir() / "paths" / "line-approach.toml"
    assert load_any_path(f) == load_path(f)


def test_format_is_found_by_content(tmp_path: Path) -> None:
    for sample, name in ((PLAN, "mission.txt"), (WPL, "mission.dat")):
        f = tmp_path / name
        shutil.copy(sample, f)
        _assert_waypoints(load_any_path(f).waypoints_ned_m, SAMPLE_NED_M)


def test_wpl_with_spaces_and_lf(tmp_path: Path) -> None:
    f = tmp_path / "m.waypoints"
    f.write_text(WPL.read_text().replace("\t", "  ").replace("\r\n", "\n"))
    _assert_waypoints(load_any_path(f).waypoints_ned_m, SAMPLE_NED_M)


def test_skipped_commands_and_nan_takeoff_position(tmp_path: Path) -> None:
    plan = _plan()
    # PX4 style: TAKEOFF with NaN (null) latitude/longitude means "here" (the home).
    plan["mission"]["items"][0]["params"][4:6] = [None, None]
    camera = {"command": 206, "frame": 2, "params": [5, 0, 1, 0, 0, 0, 0], "type": "SimpleItem"}
    plan["mission"]["items"].insert(3, camera)
    _assert_waypoints(_load_plan(tmp_path, plan).waypoints_ned_m, SAMPLE_NED_M)


def test_same_speed_twice_is_fine(tmp_path: Path) -> None:
    plan = _plan()
    plan["mission"]["items"].insert(4, copy.deepcopy(plan["mission"]["items"][1]))
    assert _load_plan(tmp_path, plan).speed_m_s == pytest.approx(0.3)


def test_climb_speed_is_not_the_cruise_speed(tmp_path: Path) -> None:
    plan = _plan()
    plan["mission"]["items"][1]["params"][0] = 2  # speed type 2: climb speed
    assert _load_plan(tmp_path, plan).speed_m_s is None


# ---------------------------------------------------------------- every mistake, named


def _plan() -> Any:
    return json.loads(PLAN.read_text())


def _load_plan(tmp_path: Path, plan: Any) -> Any:
    f = tmp_path / "bad.plan"
    f.write_text(json.dumps(plan, indent=4))
    return load_any_path(f)


def _items(plan: Any) -> Any:
    return plan["mission"]["items"]


def _set(obj: Any, *keys_value: Any) -> Any:
    *keys, value = keys_value
    for k in keys[:-1]:
        obj = obj[k]
    obj[keys[-1]] = value
    return None


PLAN_BAD: dict[str, tuple[Any, str]] = {
    "file_type": (lambda p: _set(p, "fileType", "Mission"), 'fileType: must be "Plan"'),
    "version": (
        lambda p: _set(p, "mission", "version", 1),
        "mission.version: unsupported mission version 1",
    ),
    "no_items": (lambda p: p["mission"].pop("items"), "mission.items: missing"),
    "no_home": (
        lambda p: p["mission"].pop("plannedHomePosition"),
        "mission.plannedHomePosition: must be [latitude deg",
    ),
    "home_null": (
        lambda p: _set(p, "mission", "plannedHomePosition", 2, None),
        "mission.plannedHomePosition[2]: must be finite",
    ),
    "complex": (
        lambda p: _items(p).insert(
            2, {"type": "ComplexItem", "complexItemType": "survey", "version": 5}
        ),
        "mission.items[2]: ComplexItem 'survey' cannot be imported",
    ),
    "item_type": (
        lambda p: _set(_items(p), 2, "type", "Fancy"),
        'mission.items[2].type: must be "SimpleItem"',
    ),
    "lat_string": (
        lambda p: _set(_items(p), 2, "params", 4, "47.1"),
        "mission.items[2].params[4]: must be a number or null",
    ),
    "lat_null": (
        lambda p: _set(_items(p), 2, "params", 4, None),
        "mission.items[2].params[4]: must be finite",
    ),
    "alt_null": (
        lambda p: _set(_items(p), 3, "params", 6, None),
        "mission.items[3].params[6]: altitude must be finite",
    ),
    "params_short": (
        lambda p: _set(_items(p), 2, "params", [0, 0, 0]),
        "mission.items[2].params: must be a list of 7",
    ),
    "command_missing": (lambda p: _items(p)[2].pop("command"), "mission.items[2].command: missing"),
    "command_bool": (
        lambda p: _set(_items(p), 2, "command", True),
        "mission.items[2].command: must be an integer",
    ),
    "rtl": (
        lambda p: _set(_items(p), 5, "command", 20),
        "mission.items[5]: MAV_CMD_NAV_RETURN_TO_LAUNCH would fly another route; not supported",
    ),
    "unknown_command": (
        lambda p: _set(_items(p), 2, "command", 31000),
        "mission.items[2].command: command 31000 is not supported",
    ),
    "terrain_frame": (
        lambda p: _set(_items(p), 2, "frame", 10),
        "mission.items[2].frame: frame 10 GLOBAL_TERRAIN_ALT (altitude above the terrain) is "
        "not supported: without a terrain model it has no local down; use frame 3 "
        "GLOBAL_RELATIVE_ALT (above the home) or 0 GLOBAL (above mean sea level)",
    ),
    "amsl_below_home": (
        # 3 m in frame 0 is 3 m above sea level: 584 - 3 = 581 m below a home at 584 m AMSL,
        # not 3 m above it (the slip of a relative altitude written in the AMSL frame).
        lambda p: (
            _set(p, "mission", "plannedHomePosition", 2, 584.0),
            _set(_items(p), 2, "frame", 0),
            _set(_items(p), 2, "params", 6, 3),
        ),
        "mission.items[2].params[6]: altitude 3 m above mean sea level (frame 0 GLOBAL) is "
        "581.00 m below the home at 584 m AMSL: below the ground (a height above the home is "
        "frame 3 GLOBAL_RELATIVE_ALT)",
    ),
    "relative_below_home": (
        lambda p: _set(_items(p), 3, "params", 6, -3),
        "mission.items[3].params[6]: altitude -3 m above the home (frame 3 "
        "GLOBAL_RELATIVE_ALT) is below the ground",
    ),
    "latitude_range": (
        lambda p: _set(_items(p), 2, "params", 4, 91.0),
        "mission.items[2].params[4]: latitude must be within ±85 deg",
    ),
    "far": (
        # 0.01° of latitude at 47° = 1000 × 1.111708 m = 1112 m.
        lambda p: _set(_items(p), 2, "params", 4, 47.01),
        "mission.items[2].params[4]: (47.01, 8.0) is 1112 m from home",
    ),
    "second_speed": (
        lambda p: _items(p).insert(
            4,
            {"command": 178, "frame": 2, "params": [1, 0.5, -1, 0, 0, 0, 0], "type": "SimpleItem"},
        ),
        "mission.items[4].params[1]: a second cruise speed 0.5 m/s differs from 0.3 m/s",
    ),
    "one_waypoint": (
        lambda p: _set(p, "mission", "items", _items(p)[:3]),
        "mission.items: needs at least 2 waypoints, got 1",
    ),
}


@pytest.mark.parametrize("case", sorted(PLAN_BAD))
def test_bad_plan(case: str, tmp_path: Path) -> None:
    edit, expected = PLAN_BAD[case]
    plan = _plan()
    edit(plan)
    with pytest.raises(PathFileError, match=re.escape(f"{tmp_path / 'bad.plan'}: {expected}")):
        _load_plan(tmp_path, plan)


def test_bad_json(tmp_path: Path) -> None:
    f = tmp_path / "broken.plan"
    f.write_text('{\n  "fileType": "Plan",\n  oops\n}\n')
    with pytest.raises(PathFileError, match=re.escape(f"{f}: bad JSON: line 3 column 3")):
        load_any_path(f)


def _wpl_lines() -> list[str]:
    return WPL.read_text().splitlines()


def _load_wpl(tmp_path: Path, lines: list[str]) -> Any:
    f = tmp_path / "bad.waypoints"
    f.write_text("\r\n".join(lines) + "\r\n")
    return load_any_path(f)


def _cell(lines: list[str], line: int, column: int, value: str) -> list[str]:
    """Replace the cell at 1-based line and column."""
    fields = lines[line - 1].split("\t")
    fields[column - 1] = value
    lines[line - 1] = "\t".join(fields)
    return lines


WPL_BAD: dict[str, tuple[Any, str]] = {
    "header": (lambda ls: ["QGC WPL 120", *ls[1:]], "line 1: expected the header 'QGC WPL 110'"),
    "columns": (
        lambda ls: [*ls[:4], ls[4].rsplit("\t", 1)[0], *ls[5:]],
        "line 5: has 11 columns, expected 12",
    ),
    "lat_text": (lambda ls: _cell(ls, 5, 9, "north"), "line 5: column 9: must be a number"),
    "lat_nan": (lambda ls: _cell(ls, 5, 9, "nan"), "line 5: column 9: must be finite"),
    "alt_inf": (lambda ls: _cell(ls, 5, 11, "inf"), "line 5: column 11: altitude must be finite"),
    "command_float": (lambda ls: _cell(ls, 5, 4, "16.0"), "line 5: column 4: must be an integer"),
    "sequence": (
        lambda ls: _cell(ls, 6, 1, "7"),
        "line 6: column 1: index 7 out of sequence, expected 4",
    ),
    "rtl": (
        lambda ls: _cell(ls, 9, 4, "20"),
        "line 9: MAV_CMD_NAV_RETURN_TO_LAUNCH would fly another route; not supported",
    ),
    "frame": (
        lambda ls: _cell(ls, 5, 3, "11"),
        "line 5: column 3: frame 11 GLOBAL_TERRAIN_ALT_INT (altitude above the terrain) is not "
        "supported: without a terrain model it has no local down; use frame 3 "
        "GLOBAL_RELATIVE_ALT (above the home) or 0 GLOBAL (above mean sea level)",
    ),
    "unknown_frame": (
        lambda ls: _cell(ls, 5, 3, "2"),
        "line 5: column 3: frame 2 is not supported (supported: 0 GLOBAL, 5 GLOBAL_INT, "
        "3 GLOBAL_RELATIVE_ALT, 6 GLOBAL_RELATIVE_ALT_INT)",
    ),
    "amsl_below_home": (
        # Row 0 is the home at 488 m AMSL: 3 m AMSL (frame 0) is 485 m below it.
        lambda ls: _cell(_cell(ls, 5, 3, "0"), 5, 11, "3.0"),
        "line 5: column 11: altitude 3 m above mean sea level (frame 0 GLOBAL) is 485.00 m "
        "below the home at 488 m AMSL: below the ground (a height above the home is frame 3 "
        "GLOBAL_RELATIVE_ALT)",
    ),
    "amsl_int_below_home": (
        lambda ls: _cell(_cell(ls, 7, 3, "5"), 7, 11, "487.5"),
        "line 7: column 11: altitude 487.5 m above mean sea level (frame 5 GLOBAL_INT) is "
        "0.50 m below the home at 488 m AMSL: below the ground",
    ),
    "home_frame": (
        lambda ls: _cell(ls, 2, 3, "3"),
        "line 2: column 3: the home row must be in frame 0",
    ),
    "home_lat": (lambda ls: _cell(ls, 2, 9, "nan"), "line 2: column 9: must be finite"),
    "no_home": (lambda ls: ls[:1], "line 2: missing: row 0 (the home position)"),
    "one_waypoint": (lambda ls: ls[:5], "needs at least 2 waypoints, got 1"),
}


@pytest.mark.parametrize("case", sorted(WPL_BAD))
def test_bad_wpl(case: str, tmp_path: Path) -> None:
    edit, expected = WPL_BAD[case]
    with pytest.raises(PathFileError, match=re.escape(f"{tmp_path / 'bad.waypoints'}: {expected}")):
        _load_wpl(tmp_path, edit(_wpl_lines()))


def test_amsl_altitudes_are_about_the_home_of_the_file(tmp_path: Path) -> None:
    # Frame 0 is above mean sea level, converted with the file's own home altitude: the
    # sample's last waypoint, 494.5 m AMSL over a home at 488 m, is 6.5 m up, whichever
    # format; with the home at 490 m (the plan's plannedHomePosition, the WPL's row 0) it is
    # 4.5 m up, and the relative altitudes keep their down.
    plan = _plan()
    _set(plan, "mission", "plannedHomePosition", 2, 490.0)
    lines = _cell(_wpl_lines(), 2, 11, "490.0")
    for path in (_load_plan(tmp_path, plan), _load_wpl(tmp_path, lines)):
        _assert_waypoints(path.waypoints_ned_m, [*SAMPLE_NED_M[:2], (N4, E3, -4.5)])
    # An AMSL waypoint at the home's own altitude is on the ground: accepted by the import
    # (the height rule of ``check`` judges it, ``files.limits.check_heights``).
    _set(plan, "mission", "plannedHomePosition", 2, 494.5)
    assert _load_plan(tmp_path, plan).waypoints_ned_m[-1][2] == 0.0


def test_bad_home_argument() -> None:
    with pytest.raises(
        PathFileError, match=re.escape(f"{PLAN}: home_lat_lon_alt: must be 3 finite numbers")
    ):
        load_any_path(PLAN, home_lat_lon_alt=(47.0, float("nan"), 488.0))
    with pytest.raises(PathFileError, match=re.escape(f"{WPL}: home_lat_lon_alt: latitude")):
        load_any_path(WPL, home_lat_lon_alt=(89.0, 8.0, 488.0))


def test_unknown_format(tmp_path: Path) -> None:
    f = tmp_path / "notes.txt"
    f.write_text("waypoints: north then east\n")
    with pytest.raises(PathFileError, match=re.escape(f"{f}: unknown format")):
        load_any_path(f)


def test_unreadable(tmp_path: Path) -> None:
    f = tmp_path / "missing.plan"
    with pytest.raises(PathFileError, match=re.escape(f"{f}: cannot read")):
        load_any_path(f)


def test_not_utf8(tmp_path: Path) -> None:
    f = tmp_path / "binary.plan"
    f.write_bytes(b"\xff\xfe\x00{")
    with pytest.raises(PathFileError, match=re.escape(f"{f}: not UTF-8 text")):
        load_any_path(f)
