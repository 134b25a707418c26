"""Import paths from mission planners: QGroundControl ``.plan`` and MAVLink ``QGC WPL 110``.

``load_any_path`` reads any path source the service accepts and returns the same validated
``WaypointPath`` as the TOML loader (``fplir_companion.files.pathfile``):

- ``*.toml``: the path schema of docs/architecture.md (``pathfile.load_path``);
- a QGroundControl plan (JSON, ``"fileType": "Plan"``), as QGroundControl saves it;
- a ``QGC WPL 110`` text mission, as Mission Planner and QGroundControl export it.

Other extensions are recognised by their content, so ``mission.txt`` or ``survey.waypoints``
work too.

Which items become waypoints
----------------------------
Only commands that name a position the vehicle flies through become waypoints, in file order:
NAV_WAYPOINT (16), NAV_LOITER_UNLIM (17), NAV_LOITER_TIME (19), NAV_LAND (21) and
NAV_TAKEOFF (22). The hold of a loiter is not kept: the path goes through its position.
A TAKEOFF or LAND without a horizontal position (latitude and longitude both 0, or null/NaN:
the ArduPilot and PX4 ways of saying "here") takes the previous waypoint's north and east
(the home's when it is the first item).

Items that change neither the geometry nor the order are skipped: delays, conditions, camera,
gimbal, servo, relay and region-of-interest commands (``SKIPPED_COMMANDS``). DO_CHANGE_SPEED
(178) with a ground or air speed (param1 0 or 1) and param2 > 0 gives the path's
``speed_m_s``; a path has one cruise speed, so a second, different speed is refused rather than
flown at the wrong one. The plan's ``cruiseSpeed``/``hoverSpeed`` are QGroundControl defaults
for time estimates, not commands, and are ignored.

Everything else is refused with an error naming the item, because dropping it would fly a
different mission than the file describes: RTL (20), LOITER_TURNS (18, a circle), spline
waypoints (82), DO_JUMP (177), DO_SET_HOME (179), QGroundControl ComplexItems (surveys,
corridor and structure scans: convert them to waypoints in the planner first), and frames
other than global AMSL (0, 5) and global relative-altitude (3, 6).

Global -> local NED
-------------------
The local frame is NED about the home position: the plan's ``mission.plannedHomePosition``,
row 0 of a WPL file, or ``home_lat_lon_alt`` when given (it wins: the autopilot's real home,
e.g. from HOME_POSITION, is what its local frame and relative altitudes refer to). The
vehicle's local origin (EKF origin) must coincide with that home for the setpoints to land
where the planner meant; ArduPilot and PX4 set both at the first GPS fix unless moved.

The conversion is equirectangular with the WGS-84 meridian radius M and prime-vertical radius
N at the home latitude φ0::

    north = M(φ0)·Δφ,   east = N(φ0)·cos φ0·Δλ,   down = -(alt - alt_home)

with ``alt`` above the home for relative-altitude frames (so down = -alt) and AMSL for the
global frame (minus the home's AMSL). Against the exact WGS-84 local tangent plane the
horizontal error is at most d²·tan(φ0)/R_E for a point d metres from home (numerically
≈ 0.6 of that): 1.0 mm at 100 m and 0.1 m at 1 km at 47° N. Points farther than
``MAX_RANGE_M`` from home are refused. The vertical is the height difference, as the
autopilots compute local down, not the tangent-plane drop (d²/2R_E, 0.8 mm at 100 m).
ArduPilot and PX4 themselves convert GPS to local with spheres (6378.1 km and 6371 km);
against those frames the scale differs by up to 0.2 % of the distance from home.

Every mistake raises ``PathFileError`` naming the file and a key: ``mission.items[3].params[4]``
for a plan (JSON indices, 0-based), ``line 5: column 9`` for a WPL file (1-based).
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from fplir_companion.errors import PathFileError
from fplir_companion.files.pathfile import build_path, load_path
from fplir_companion.guidance.path import WaypointPath
from fplir_companion.guidance.vec import Vec3

#: WGS-84 semi-major axis (m) and first eccentricity squared.
WGS84_A_M = 6378137.0
WGS84_E2 = 6.69437999014e-3

#: Farthest waypoint from home (m) the flat-earth conversion is trusted for (error < 0.3 m
#: below 70° latitude) and beyond which a point is certainly a mistake for this robot.
MAX_RANGE_M = 1000.0

NAV_WAYPOINT = 16
NAV_LOITER_UNLIM = 17
NAV_LOITER_TIME = 19
NAV_LAND = 21
NAV_TAKEOFF = 22
DO_CHANGE_SPEED = 178

#: Commands whose position becomes a waypoint.
POSITION_COMMANDS = {
    NAV_WAYPOINT: "NAV_WAYPOINT",
    NAV_LOITER_UNLIM: "NAV_LOITER_UNLIM",
    NAV_LOITER_TIME: "NAV_LOITER_TIME",
    NAV_LAND: "NAV_LAND",
    NAV_TAKEOFF: "NAV_TAKEOFF",
}

#: Commands skipped because they change neither the geometry nor the order of the path.
SKIPPED_COMMANDS = {
    93: "NAV_DELAY",
    112: "CONDITION_DELAY",
    114: "CONDITION_DISTANCE",
    115: "CONDITION_YAW",
    DO_CHANGE_SPEED: "DO_CHANGE_SPEED",
    181: "DO_SET_RELAY",
    183: "DO_SET_SERVO",
    184: "DO_REPEAT_SERVO",
    195: "DO_SET_ROI_LOCATION",
    197: "DO_SET_ROI_NONE",
    201: "DO_SET_ROI",
    202: "DO_DIGICAM_CONFIGURE",
    203: "DO_DIGICAM_CONTROL",
    205: "DO_MOUNT_CONTROL",
    206: "DO_SET_CAM_TRIGG_DIST",
    214: "DO_SET_CAM_TRIGG_INTERVAL",
    1000: "DO_GIMBAL_MANAGER_PITCHYAW",
    2000: "IMAGE_START_CAPTURE",
    2001: "IMAGE_STOP_CAPTURE",
    2500: "VIDEO_START_CAPTURE",
    2501: "VIDEO_STOP_CAPTURE",
}

#: Refused commands worth a specific reason.
_REFUSED = {
    18: "NAV_LOITER_TURNS circles a radius, not a straight-segment path",
    20: "NAV_RETURN_TO_LAUNCH flies back to home, a segment the file does not draw",
    82: "NAV_SPLINE_WAYPOINT is a curve, not a straight segment",
    177: "DO_JUMP repeats part of the mission",
    179: "DO_SET_HOME moves the home the path is relative to",
    189: "DO_LAND_START marks a landing sequence",
}

#: MAV_FRAME values: altitude above mean sea level, and above the home.
AMSL_FRAMES = {0: "GLOBAL", 5: "GLOBAL_INT"}
RELATIVE_FRAMES = {3: "GLOBAL_RELATIVE_ALT", 6: "GLOBAL_RELATIVE_ALT_INT"}

WPL_HEADER = "QGC WPL 110"
_WPL_COLUMNS = "INDEX CURRENT FRAME COMMAND P1 P2 P3 P4 LAT LON ALT AUTOCONTINUE"


def load_any_path(
    file: str | Path, *, home_lat_lon_alt: tuple[float, float, float] | None = None
) -> WaypointPath:
    """Read a path from a TOML path file, a QGroundControl plan or a QGC WPL 110 mission.

    Parameters
    ----------
    file:
        The file. ``*.toml`` is read as the path schema; anything else by its content (JSON
        -> ``.plan``, first line ``QGC WPL 110`` -> WPL).
    home_lat_lon_alt:
        Home as (latitude deg, longitude deg, altitude AMSL m), overriding the file's home;
        ignored for TOML, whose waypoints are already local NED.

    Returns
    -------
    WaypointPath
        Waypoints in local NED metres about the home (see the module docstring).

    Raises
    ------
    PathFileError
        Unreadable file, unknown format or any invalid item; names the file and key.
    """
    src = str(file)
    if Path(file).suffix.lower() == ".toml":
        return load_path(file)
    try:
        text = Path(file).read_bytes().decode("utf-8-sig")
    except OSError as exc:
        raise PathFileError(src, "", f"cannot read: {exc.strerror or exc}") from exc
    except UnicodeDecodeError as exc:
        raise PathFileError(src, "", "not UTF-8 text") from exc
    head = text.lstrip()
    if head.startswith("QGC WPL"):
        return parse_wpl(text, src, home_lat_lon_alt=home_lat_lon_alt)
    if head.startswith("{"):
        return parse_plan(text, src, home_lat_lon_alt=home_lat_lon_alt)
    raise PathFileError(
        src,
        "",
        "unknown format: expected a TOML path (.toml), a QGroundControl plan (JSON) "
        f"or a '{WPL_HEADER}' mission",
    )


def global_to_ned_m(
    lat_deg: float, lon_deg: float, down_m: float, home_lat_lon_alt: tuple[float, float, float]
) -> Vec3:
    """Local NED of a global position about the home, equirectangular on WGS-84.

    Parameters
    ----------
    lat_deg, lon_deg:
        Latitude and longitude of the point (deg, WGS-84).
    down_m:
        Its down coordinate (m), already relative to the home (the caller knows the frame).
    home_lat_lon_alt:
        Home (latitude deg, longitude deg, altitude AMSL m); only the first two are used.

    Returns
    -------
    Vec3
        (north, east, down) in metres. See the module docstring for the error bound.
    """
    lat0_rad = math.radians(home_lat_lon_alt[0])
    s2 = math.sin(lat0_rad) ** 2
    w = 1.0 - WGS84_E2 * s2
    meridian_m = WGS84_A_M * (1.0 - WGS84_E2) / w**1.5
    prime_vertical_m = WGS84_A_M / math.sqrt(w)
    # Longitudes differ by at most a few thousandths of a degree here, except across ±180°.
    dlon_deg = (lon_deg - home_lat_lon_alt[1] + 180.0) % 360.0 - 180.0
    north_m = meridian_m * math.radians(lat_deg - home_lat_lon_alt[0])
    east_m = prime_vertical_m * math.cos(lat0_rad) * math.radians(dlon_deg)
    return (north_m, east_m, down_m)


@dataclass(frozen=True, slots=True)
class _Item:
    """One mission item, whatever file it came from, with the keys that name its parts."""

    command: int
    frame: int
    params: tuple[float, ...]  # param1..param7 (lat, lon, alt are 4, 5, 6); NaN for null
    where: str  # the item: "mission.items[3]" or "line 5"
    command_key: str
    frame_key: str
    param_key: Callable[[int], str]


def _home_arg(src: str, home: tuple[float, float, float]) -> tuple[float, float, float]:
    key = "home_lat_lon_alt"
    if len(home) != 3 or not all(math.isfinite(x) for x in home):
        raise PathFileError(
            src, key, f"must be 3 finite numbers (lat deg, lon deg, alt m), got {home}"
        )
    _check_lat_lon(src, key, key, home[0], home[1])
    return (float(home[0]), float(home[1]), float(home[2]))


def _check_lat_lon(src: str, lat_key: str, lon_key: str, lat_deg: float, lon_deg: float) -> None:
    # Near the poles cos φ0 -> 0 and the east scale blows up; no power line is there.
    if not -85.0 <= lat_deg <= 85.0:
        raise PathFileError(src, lat_key, f"latitude must be within ±85 deg, got {lat_deg}")
    if not -180.0 <= lon_deg <= 180.0:
        raise PathFileError(src, lon_key, f"longitude must be within ±180 deg, got {lon_deg}")


def _items_to_path(
    src: str, items: list[_Item], home: tuple[float, float, float], list_key: str
) -> WaypointPath:
    speed: float | None = None
    wps: list[Vec3] = []
    keys: list[str] = []
    for it in items:
        if it.command == DO_CHANGE_SPEED:
            kind, value = it.params[0], it.params[1]
            if kind in (0.0, 1.0) and math.isfinite(value) and value > 0.0:
                if speed is None:
                    speed = value
                elif abs(value - speed) > 1e-9:
                    raise PathFileError(
                        src,
                        it.param_key(1),
                        f"a second cruise speed {value} m/s differs from {speed} m/s; "
                        "a path has one speed",
                    )
            continue
        if it.command in SKIPPED_COMMANDS:
            continue
        if it.command not in POSITION_COMMANDS:
            why = _REFUSED.get(it.command, "not a position the path can fly through")
            raise PathFileError(
                src,
                it.command_key,
                f"command {it.command} is not supported: {why} "
                f"(supported: {', '.join(f'{k} {v}' for k, v in POSITION_COMMANDS.items())})",
            )
        lat, lon, alt = it.params[4], it.params[5], it.params[6]
        if not math.isfinite(alt):
            raise PathFileError(src, it.param_key(6), f"altitude must be finite, got {alt}")
        if it.frame in RELATIVE_FRAMES:
            down_m = -alt + 0.0  # + 0.0: a ground-level 0 prints as 0.0, not -0.0
        elif it.frame in AMSL_FRAMES:
            down_m = home[2] - alt + 0.0
        else:
            raise PathFileError(
                src,
                it.frame_key,
                f"frame {it.frame} is not supported (supported: "
                f"{', '.join(f'{k} {v}' for k, v in (AMSL_FRAMES | RELATIVE_FRAMES).items())})",
            )
        no_position = not (math.isfinite(lat) and math.isfinite(lon)) or (lat == 0 and lon == 0)
        if no_position and it.command in (NAV_TAKEOFF, NAV_LAND):
            north_m, east_m = (wps[-1][0], wps[-1][1]) if wps else (0.0, 0.0)
        else:
            for k, x in ((4, lat), (5, lon)):
                if not math.isfinite(x):
                    raise PathFileError(src, it.param_key(k), f"must be finite, got {x}")
            _check_lat_lon(src, it.param_key(4), it.param_key(5), lat, lon)
            north_m, east_m, _ = global_to_ned_m(lat, lon, down_m, home)
            range_m = math.hypot(north_m, east_m)
            if range_m > MAX_RANGE_M:
                raise PathFileError(
                    src,
                    it.param_key(4),
                    f"({lat}, {lon}) is {range_m:.0f} m from home; the flat-earth conversion "
                    f"is only used within {MAX_RANGE_M:.0f} m",
                )
        wps.append((north_m, east_m, down_m))
        keys.append(it.where)
    return build_path(src, Path(src).stem, wps, keys, list_key, speed_m_s=speed)


# ---------------------------------------------------------------- QGroundControl .plan (JSON)


def _json_int(src: str, key: str, value: Any) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise PathFileError(src, key, f"must be an integer, got {value!r}")
    return value


def _json_float(src: str, key: str, value: Any) -> float:
    if value is None:  # QGroundControl writes NaN ("unchanged") as null
        return math.nan
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise PathFileError(src, key, f"must be a number or null, got {value!r}")
    return float(value)


def parse_plan(
    text: str, src: str, *, home_lat_lon_alt: tuple[float, float, float] | None = None
) -> WaypointPath:
    """Build a path from the text of a QGroundControl ``.plan`` file.

    Parameters
    ----------
    text:
        The JSON document.
    src:
        Where it came from (a file name), for error messages and the path's name.
    home_lat_lon_alt:
        Home (lat deg, lon deg, alt AMSL m) overriding ``mission.plannedHomePosition``.

    Raises
    ------
    PathFileError
        Bad JSON or any invalid item; the key is the JSON path (``mission.items[3].params[4]``).
    """
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise PathFileError(
            src, "", f"bad JSON: line {exc.lineno} column {exc.colno}: {exc.msg}"
        ) from exc
    if not isinstance(data, dict):
        raise PathFileError(src, "", "must be a JSON object (a QGroundControl plan)")
    if data.get("fileType") != "Plan":
        raise PathFileError(src, "fileType", f'must be "Plan", got {data.get("fileType")!r}')
    mission = data.get("mission")
    if not isinstance(mission, dict):
        raise PathFileError(src, "mission", "missing or not an object")
    if mission.get("version") != 2:
        raise PathFileError(
            src,
            "mission.version",
            f"unsupported mission version {mission.get('version')!r} (expected 2)",
        )
    raw_items = mission.get("items")
    if not isinstance(raw_items, list):
        raise PathFileError(src, "mission.items", "missing or not a list")
    if home_lat_lon_alt is not None:
        home = _home_arg(src, home_lat_lon_alt)
    else:
        raw_home = mission.get("plannedHomePosition")
        key = "mission.plannedHomePosition"
        if not isinstance(raw_home, list) or len(raw_home) != 3:
            raise PathFileError(src, key, "must be [latitude deg, longitude deg, altitude AMSL m]")
        lat0, lon0, alt0 = (_json_float(src, f"{key}[{k}]", x) for k, x in enumerate(raw_home))
        for k, x in enumerate((lat0, lon0, alt0)):
            if not math.isfinite(x):
                raise PathFileError(src, f"{key}[{k}]", f"must be finite, got {raw_home[k]!r}")
        _check_lat_lon(src, f"{key}[0]", f"{key}[1]", lat0, lon0)
        home = (lat0, lon0, alt0)
    items = [_plan_item(src, i, raw) for i, raw in enumerate(raw_items)]
    return _items_to_path(src, items, home, "mission.items")


def _plan_item(src: str, i: int, raw: Any) -> _Item:
    where = f"mission.items[{i}]"
    if not isinstance(raw, dict):
        raise PathFileError(src, where, "must be an object")
    kind = raw.get("type")
    if kind == "ComplexItem":
        raise PathFileError(
            src,
            where,
            f"ComplexItem {raw.get('complexItemType', '?')!r} cannot be imported: only "
            "SimpleItem waypoints can (convert it to waypoints in the planner first)",
        )
    if kind != "SimpleItem":
        raise PathFileError(src, f"{where}.type", f'must be "SimpleItem", got {kind!r}')
    for field in ("command", "frame", "params"):
        if field not in raw:
            raise PathFileError(src, f"{where}.{field}", "missing")
    command = _json_int(src, f"{where}.command", raw["command"])
    frame = _json_int(src, f"{where}.frame", raw["frame"])
    params = raw["params"]
    if not isinstance(params, list) or len(params) != 7:
        raise PathFileError(src, f"{where}.params", "must be a list of 7 numbers or nulls")
    values = tuple(_json_float(src, f"{where}.params[{k}]", x) for k, x in enumerate(params))
    return _Item(
        command=command,
        frame=frame,
        params=values,
        where=where,
        command_key=f"{where}.command",
        frame_key=f"{where}.frame",
        param_key=lambda k: f"{where}.params[{k}]",
    )


# ---------------------------------------------------------------- QGC WPL 110 (text)


def parse_wpl(
    text: str, src: str, *, home_lat_lon_alt: tuple[float, float, float] | None = None
) -> WaypointPath:
    """Build a path from the text of a ``QGC WPL 110`` mission.

    One item per line after the header, tab-separated (runs of spaces are accepted too)::

        INDEX CURRENT FRAME COMMAND P1 P2 P3 P4 LAT LON ALT AUTOCONTINUE

    Row 0 is the home (its altitude AMSL) and is not a waypoint; indices must run 0, 1, 2, ...

    Parameters
    ----------
    text:
        The file's text.
    src:
        Where it came from (a file name), for error messages and the path's name.
    home_lat_lon_alt:
        Home (lat deg, lon deg, alt AMSL m) overriding row 0.

    Raises
    ------
    PathFileError
        Any invalid line; the key is ``line N`` or ``line N: column C`` (both 1-based).
    """
    lines = text.splitlines()
    if not lines or lines[0].strip() != WPL_HEADER:
        first = lines[0].strip() if lines else ""
        raise PathFileError(src, "line 1", f"expected the header {WPL_HEADER!r}, got {first!r}")
    rows: list[tuple[int, list[str]]] = []
    for n, line in enumerate(lines[1:], start=2):
        if not line.strip():
            continue
        fields = line.strip().split("\t")
        if len(fields) != 12:
            fields = line.split()
        if len(fields) != 12:
            raise PathFileError(
                src, f"line {n}", f"has {len(fields)} columns, expected 12 ({_WPL_COLUMNS})"
            )
        rows.append((n, [f.strip() for f in fields]))
    items: list[_Item] = []
    home_row: _Item | None = None
    for expected, (n, fields) in enumerate(rows):
        index = _wpl_int(src, n, 1, fields[0])
        if index != expected:
            raise PathFileError(
                src, f"line {n}: column 1", f"index {index} out of sequence, expected {expected}"
            )
        item = _Item(
            command=_wpl_int(src, n, 4, fields[3]),
            frame=_wpl_int(src, n, 3, fields[2]),
            params=tuple(_wpl_float(src, n, c, fields[c - 1]) for c in range(5, 12)),
            where=f"line {n}",
            command_key=f"line {n}: column 4",
            frame_key=f"line {n}: column 3",
            param_key=_wpl_param_key(n),
        )
        if index == 0:
            home_row = item
        else:
            items.append(item)
    if home_lat_lon_alt is not None:
        home = _home_arg(src, home_lat_lon_alt)
    else:
        if home_row is None:
            raise PathFileError(src, "line 2", "missing: row 0 (the home position)")
        home = _wpl_home(src, home_row)
    # The whole file is the list of waypoints: no key narrower than the file names it.
    return _items_to_path(src, items, home, "")


def _wpl_home(src: str, row: _Item) -> tuple[float, float, float]:
    if row.frame not in AMSL_FRAMES:
        raise PathFileError(
            src, row.frame_key, f"the home row must be in frame 0 (altitude AMSL), got {row.frame}"
        )
    lat, lon, alt = row.params[4], row.params[5], row.params[6]
    for k, x in ((4, lat), (5, lon), (6, alt)):
        if not math.isfinite(x):
            raise PathFileError(src, row.param_key(k), f"must be finite, got {x}")
    _check_lat_lon(src, row.param_key(4), row.param_key(5), lat, lon)
    return (lat, lon, alt)


def _wpl_param_key(line: int) -> Callable[[int], str]:
    # param1..param7 (index 0..6) are columns 5..11.
    return lambda k: f"line {line}: column {k + 5}"


def _wpl_int(src: str, line: int, column: int, text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise PathFileError(
            src, f"line {line}: column {column}", f"must be an integer, got {text!r}"
        ) from None


def _wpl_float(src: str, line: int, column: int, text: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise PathFileError(
            src, f"line {line}: column {column}", f"must be a number, got {text!r}"
        ) from None
