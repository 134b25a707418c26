"""Import paths from mission planners: QGroundControl ``.plan`` and MAVLink ``QGC WPL 110``.

``import_path`` reads any path source the service accepts and returns the same validated
``WaypointPath`` as the TOML loader (``fplir_companion.files.pathfile``), with the list of
conversions it made from the mission's items, the take-off height and what to do at the end
(``ImportedPath``); ``load_any_path`` returns the path alone:

- ``*.toml``: the path schema of docs/architecture.md (``pathfile.load_path``);
- a QGroundControl plan (JSON, ``"fileType": "Plan"``), as QGroundControl saves it;
- a ``QGC WPL 110`` text mission, as Mission Planner and QGroundControl export it.

Other extensions are recognised by their content, so ``mission.txt`` or ``survey.waypoints``
work too.

What each item becomes
----------------------
The mission is imported with the meaning a multicopter's autopilot (ArduCopter, PX4) gives it;
every item that is not a plain waypoint is listed in ``ImportedPath.conversions``
(``mission.items[3] NAV_LOITER_TIME 5 s → hold 5 s at waypoint 2``), which ``check`` prints.

- NAV_WAYPOINT (16): a waypoint; its param1, the hold time, a timed hold there.
- NAV_LOITER_TIME (19): a timed hold of param1 seconds at its position (the radius, a
  fixed-wing circle, is ignored as multicopters ignore it); NAV_DELAY (93) with a delay in
  seconds: a timed hold at the waypoint before it. A waypoint with a hold is reached exactly
  and held (``mission.logic``).
- NAV_TAKEOFF (22): the take-off height (``ImportedPath.takeoff_altitude_m``, the path's
  ``takeoff_altitude_m``), not a waypoint: the vehicle climbs where it is, as the autopilots
  do, and the path starts at the next waypoint, joined from there. Its position, when it has
  one, is where the path says the robot starts (``start_ned_m``, on the ground). Only before
  the first waypoint.
- NAV_LAND (21), the last flying item only: ``on_done = "land"``; with a position of its own it
  first flies there at the previous waypoint's height (the autopilots' LAND descends from
  where it is), its altitude ignored.
- Consecutive items at the same position (within ``MERGE_DISTANCE_M``) are one waypoint: a
  loiter at a waypoint's own position adds its hold to that waypoint, and a repeated waypoint
  is merged, not refused as a zero-length segment.
- A TAKEOFF, LAND or LOITER_TIME without a horizontal position (latitude and longitude both 0,
  or null/NaN: the ArduPilot and PX4 ways of saying "here") is at the previous waypoint (a
  LOITER_TIME with altitude 0 there at its height too); a TAKEOFF's "here" is the home.
- DO_CHANGE_SPEED (178) with a ground or air speed (param1 0 or 1) and param2 > 0 gives the
  path's ``speed_m_s`` when it comes before the second waypoint, so that it applies to the
  whole path; repeating that speed later changes nothing and is accepted. A path has one
  cruise speed, so a different second speed, or a first one after the path's first segment,
  is refused: converting it would fly the segments before it at a speed the file does not
  give them. A climb or descent speed (param1 2, 3), or param2 -1 ("no change"), is skipped.
  The plan's ``cruiseSpeed``/``hoverSpeed`` are QGroundControl defaults for time estimates,
  not commands, and are ignored.
- Items that change neither the geometry, the order nor the timing are skipped (and listed):
  conditions, camera, gimbal, servo, relay and region-of-interest commands
  (``SKIPPED_COMMANDS``).

Anything that would fly another route is refused with the item named
(``mission.items[4]: MAV_CMD_DO_JUMP would fly another route; not supported (…)``), because
dropping or converting it would fly a different mission than the file describes:
LOITER_UNLIM (17, the path would never end), LOITER_TURNS (18, a circle), RTL (20), spline
waypoints (82), DO_JUMP (177), DO_SET_HOME (179), DO_LAND_START (189) (``ROUTE_COMMANDS``);
QGroundControl ComplexItems (surveys, corridor and structure scans: convert them to waypoints
in the planner first); a NAV_LAND before the last flying item; a NAV_TAKEOFF after the first
waypoint; NAV_DELAY until a time of day. Unknown commands are refused too, and frames other
than global AMSL (0, 5) and global relative-altitude (3, 6): the terrain frames (10, 11,
altitude above the terrain) by name, since without a terrain model there is no local down
to give them.

No position may be below the ground, the home's height (``pathfile.GROUND_DOWN_M``): an
altitude that converts to down > 0 is refused at its item's altitude, with its frame. A
waypoint at 3 m in frame 0 (AMSL) over a home at 584 m AMSL is 581 m below the home, a
mistake for frame 3 (above the home), not a path.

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
global frames (minus the home's AMSL: ``plannedHomePosition[2]`` of a plan, row 0's altitude
of a WPL file). Against the exact WGS-84 local tangent plane the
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
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from fplir_companion.errors import PathFileError
from fplir_companion.files.pathfile import (
    GROUND_DOWN_M,
    TAKEOFF_ALTITUDE_MAX_M,
    TAKEOFF_ALTITUDE_MIN_M,
    build_path,
    load_path,
)
from fplir_companion.files.tomlfile import read_text
from fplir_companion.guidance.path import OnDone, WaypointPath
from fplir_companion.guidance.vec import Vec3

#: WGS-84 semi-major axis (m) and first eccentricity squared.
WGS84_A_M = 6378137.0
WGS84_E2 = 6.69437999014e-3

#: Farthest waypoint from home (m) the flat-earth conversion is trusted for (error < 0.3 m
#: below 70° latitude) and beyond which a point is certainly a mistake for this robot.
MAX_RANGE_M = 1000.0

#: Consecutive items closer than this (m, 3-D) are at the same position and merge into one
#: waypoint: above the rounding of planner files (1e-7° of latitude is 1.1 cm, so a position
#: written to 7 decimals is within 0.6 cm of itself) and far below anything the 38 kg robot
#: could fly as a segment of its own (its end radius is 5 cm).
MERGE_DISTANCE_M = 0.01

NAV_WAYPOINT = 16
NAV_LOITER_TIME = 19
NAV_LAND = 21
NAV_TAKEOFF = 22
NAV_DELAY = 93
DO_CHANGE_SPEED = 178

#: Commands converted, by what they mean (module doc).
SUPPORTED_COMMANDS = {
    NAV_WAYPOINT: "NAV_WAYPOINT",
    NAV_LOITER_TIME: "NAV_LOITER_TIME",
    NAV_LAND: "NAV_LAND",
    NAV_TAKEOFF: "NAV_TAKEOFF",
    NAV_DELAY: "NAV_DELAY",
    DO_CHANGE_SPEED: "DO_CHANGE_SPEED",
}

#: Commands skipped because they change neither the geometry, the order nor the timing.
SKIPPED_COMMANDS = {
    112: "CONDITION_DELAY",
    114: "CONDITION_DISTANCE",
    115: "CONDITION_YAW",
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

#: Commands refused because they would fly another route: name, and why.
ROUTE_COMMANDS = {
    17: ("NAV_LOITER_UNLIM", "it holds until someone moves it on: the path would never end"),
    18: ("NAV_LOITER_TURNS", "it circles a radius, not a straight-segment path"),
    20: ("NAV_RETURN_TO_LAUNCH", "it flies back to home, a segment the file does not draw"),
    82: ("NAV_SPLINE_WAYPOINT", "a curve, not a straight segment"),
    177: ("DO_JUMP", "it repeats part of the mission"),
    179: ("DO_SET_HOME", "it moves the home the path is relative to"),
    189: ("DO_LAND_START", "it marks a landing sequence flown instead of the path's end"),
}

#: Items that fly (or wait) in sequence: none may follow a NAV_LAND.
_FLYING_COMMANDS = (NAV_WAYPOINT, NAV_LOITER_TIME, NAV_LAND, NAV_TAKEOFF, NAV_DELAY)

#: MAV_FRAME values: altitude above mean sea level, and above the home.
AMSL_FRAMES = {0: "GLOBAL", 5: "GLOBAL_INT"}
RELATIVE_FRAMES = {3: "GLOBAL_RELATIVE_ALT", 6: "GLOBAL_RELATIVE_ALT_INT"}
#: MAV_FRAME values with the altitude above the terrain: refused (no terrain model).
TERRAIN_FRAMES = {10: "GLOBAL_TERRAIN_ALT", 11: "GLOBAL_TERRAIN_ALT_INT"}

WPL_HEADER = "QGC WPL 110"
_WPL_COLUMNS = "INDEX CURRENT FRAME COMMAND P1 P2 P3 P4 LAT LON ALT AUTOCONTINUE"


@dataclass(frozen=True, slots=True)
class ImportedPath:
    """A path as imported, with what the import made of the mission's items.

    Attributes
    ----------
    path:
        The validated path (local NED about the home), carrying its holds, take-off height
        and ``on_done``.
    conversions:
        One line per item that is not a plain waypoint, in file order: what it became
        (``mission.items[3] NAV_LOITER_TIME 5 s → hold 5 s at waypoint 2``). Empty for TOML.
    takeoff_altitude_m:
        The mission's take-off height (m above the take-off point), or None.
    on_done:
        ``land`` when the mission ends with a NAV_LAND (``hold``/``land`` from a TOML file's
        ``on_done``), or None.
    """

    path: WaypointPath
    conversions: tuple[str, ...] = ()
    takeoff_altitude_m: float | None = None
    on_done: OnDone | None = None


def import_path(
    file: str | Path, *, home_lat_lon_alt: tuple[float, float, float] | None = None
) -> ImportedPath:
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
    ImportedPath
        The path in local NED metres about the home, and the conversions made (module doc).

    Raises
    ------
    PathFileError
        Unreadable file, unknown format or any invalid or refused item; names the file and
        key.
    """
    src = str(file)
    if Path(file).suffix.lower() == ".toml":
        path = load_path(file)
        return ImportedPath(path, (), path.takeoff_altitude_m, path.on_done)
    text = read_text(file, PathFileError, "utf-8-sig")
    head = text.lstrip()
    if head.startswith("QGC WPL"):
        return import_wpl(text, src, home_lat_lon_alt=home_lat_lon_alt)
    if head.startswith("{"):
        return import_plan(text, src, home_lat_lon_alt=home_lat_lon_alt)
    raise PathFileError(
        src,
        "",
        "unknown format: expected a TOML path (.toml), a QGroundControl plan (JSON) "
        f"or a '{WPL_HEADER}' mission",
    )


def load_any_path(
    file: str | Path, *, home_lat_lon_alt: tuple[float, float, float] | None = None
) -> WaypointPath:
    """The path of ``import_path(file, home_lat_lon_alt=...)``, without the conversions.

    Raises
    ------
    PathFileError
        As ``import_path``.
    """
    return import_path(file, home_lat_lon_alt=home_lat_lon_alt).path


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
) -> ImportedPath:
    """The mission's items as a path, item by item (module doc: what each becomes)."""
    b = _Builder(src, home)
    for it in items:
        b.add(it)
    n = len(b.wps)
    if n < 2 and b.takeoff_altitude_m is not None:
        raise PathFileError(
            src,
            list_key,
            f"needs at least 2 waypoints, got {n} (NAV_TAKEOFF sets the take-off height and "
            "is not one)",
        )
    path = build_path(
        src,
        Path(src).stem,
        b.wps,
        b.keys,
        list_key,
        speed_m_s=b.speed_m_s,
        start_ned_m=b.start_ned_m,
        hold_s=b.holds_s,
        takeoff_altitude_m=b.takeoff_altitude_m,
        on_done=b.on_done,
    )
    return ImportedPath(path, tuple(b.conversions), b.takeoff_altitude_m, b.on_done)


@dataclass
class _Builder:
    """The path being built from a mission's items, and the conversions made so far."""

    src: str
    home: tuple[float, float, float]
    wps: list[Vec3] = field(default_factory=list)
    keys: list[str] = field(default_factory=list)
    holds_s: list[float] = field(default_factory=list)
    conversions: list[str] = field(default_factory=list)
    speed_m_s: float | None = None
    takeoff_altitude_m: float | None = None
    start_ned_m: Vec3 | None = None
    on_done: OnDone | None = None
    land: _Item | None = None

    def add(self, it: _Item) -> None:
        """Convert one item (or refuse it, naming it)."""
        if self.land is not None and it.command in _FLYING_COMMANDS:
            name = SUPPORTED_COMMANDS[it.command]
            raise PathFileError(
                self.src,
                self.land.where,
                f"NAV_LAND before {it.where} ({name}) would land mid-mission; only a NAV_LAND "
                "as the last flying item is supported",
            )
        if it.command in ROUTE_COMMANDS:
            name, why = ROUTE_COMMANDS[it.command]
            raise PathFileError(
                self.src, it.where, f"MAV_CMD_{name} would fly another route; not supported ({why})"
            )
        if it.command in SKIPPED_COMMANDS:
            self.note(it, SKIPPED_COMMANDS[it.command], "skipped (no effect on the route)")
            return
        handler = {
            NAV_WAYPOINT: self._waypoint,
            NAV_LOITER_TIME: self._loiter_time,
            NAV_LAND: self._land,
            NAV_TAKEOFF: self._takeoff,
            NAV_DELAY: self._delay,
            DO_CHANGE_SPEED: self._speed,
        }.get(it.command)
        if handler is None:
            supported = ", ".join(f"{k} {v}" for k, v in SUPPORTED_COMMANDS.items())
            raise PathFileError(
                self.src,
                it.command_key,
                f"command {it.command} is not supported: not a position the path can fly "
                f"through (supported: {supported})",
            )
        handler(it)

    def note(self, it: _Item, what: str, became: str) -> None:
        """One line of ``conversions``: the item, what it said, what it became."""
        self.conversions.append(f"{it.where} {what} → {became}")

    # --- the items -----------------------------------------------------------------------

    def _waypoint(self, it: _Item) -> None:
        hold_s = self._hold_param(it, "hold time", nan_is_zero=True)
        p = self._position(it)
        k, merged = self._append(it, p, hold_s)
        if hold_s > 0.0:
            same = " (same position: merged into it)" if merged else ""
            self.note(
                it, f"NAV_WAYPOINT hold {hold_s:g} s", f"hold {hold_s:g} s at waypoint {k}{same}"
            )
        elif merged:
            self.note(
                it, f"NAV_WAYPOINT at the position of waypoint {k}", f"merged into waypoint {k}"
            )

    def _loiter_time(self, it: _Item) -> None:
        hold_s = self._hold_param(it, "loiter time", nan_is_zero=False)
        here = self._horizontal(it)
        if here is None:
            if not self.wps:
                raise PathFileError(
                    self.src,
                    it.where,
                    'NAV_LOITER_TIME without a position ("here") needs a waypoint before it',
                )
            prev = self.wps[-1]
            alt = it.params[6]
            down_m = prev[2] if alt == 0.0 or not math.isfinite(alt) else self._down_m(it)
            p: Vec3 = (prev[0], prev[1], down_m)
        else:
            p = (here[0], here[1], self._down_m(it))
        k, merged = self._append(it, p, hold_s)
        same = " (same position: merged into it)" if merged else ""
        self.note(it, f"NAV_LOITER_TIME {hold_s:g} s", f"hold {hold_s:g} s at waypoint {k}{same}")

    def _delay(self, it: _Item) -> None:
        delay_s = it.params[0]
        if delay_s == -1.0:
            raise PathFileError(
                self.src,
                it.param_key(0),
                "NAV_DELAY until a time of day (param1 = -1) is not supported: a hold is a "
                "duration of vehicle time",
            )
        hold_s = self._hold_param(it, "delay", nan_is_zero=False)
        if not self.wps:
            raise PathFileError(
                self.src,
                it.where,
                "NAV_DELAY before the first waypoint is not supported: the path has no "
                "waypoint to hold at yet",
            )
        self.holds_s[-1] += hold_s
        k = len(self.wps)
        self.note(it, f"NAV_DELAY {hold_s:g} s", f"hold {hold_s:g} s at waypoint {k}")

    def _takeoff(self, it: _Item) -> None:
        if self.wps or self.takeoff_altitude_m is not None:
            after = f"waypoint {len(self.wps)}" if self.wps else "another NAV_TAKEOFF"
            raise PathFileError(
                self.src,
                it.where,
                f"NAV_TAKEOFF after {after} is not supported: the service takes off once, "
                "before the path",
            )
        height_m = -self._down_m(it) + 0.0
        if not TAKEOFF_ALTITUDE_MIN_M <= height_m <= TAKEOFF_ALTITUDE_MAX_M:
            raise PathFileError(
                self.src,
                it.param_key(6),
                f"take-off height {height_m:g} m is out of range "
                f"[{TAKEOFF_ALTITUDE_MIN_M:g}, {TAKEOFF_ALTITUDE_MAX_M:g}] m",
            )
        here = self._horizontal(it)
        self.start_ned_m = (0.0, 0.0, 0.0) if here is None else (here[0], here[1], 0.0)
        self.takeoff_altitude_m = height_m
        self.note(
            it,
            f"NAV_TAKEOFF {height_m:g} m",
            f"take-off height {height_m:g} m (not a waypoint: the path starts at the next one)",
        )

    def _land(self, it: _Item) -> None:
        if not self.wps:
            raise PathFileError(self.src, it.where, "NAV_LAND needs a waypoint before it")
        self._frame(it)
        prev = self.wps[-1]
        here = self._horizontal(it)
        self.land = it
        self.on_done = "land"
        k = len(self.wps)
        if here is None or math.hypot(here[0] - prev[0], here[1] - prev[1]) <= MERGE_DISTANCE_M:
            self.note(it, "NAV_LAND", f"on_done land at waypoint {k}")
            return
        self._append(it, (here[0], here[1], prev[2]), 0.0)
        self.note(
            it,
            "NAV_LAND",
            f"waypoint {k + 1} at the height of waypoint {k}, then on_done land there",
        )

    def _speed(self, it: _Item) -> None:
        kind, value = it.params[0], it.params[1]
        if kind not in (0.0, 1.0) or not (math.isfinite(value) and value > 0.0):
            why = "no speed change" if kind in (0.0, 1.0) else "a climb or descent speed"
            self.note(it, "DO_CHANGE_SPEED", f"skipped ({why}; the path has one cruise speed)")
            return
        if self.speed_m_s is not None:
            if abs(value - self.speed_m_s) > 1e-9:
                raise PathFileError(
                    self.src,
                    it.param_key(1),
                    f"a second cruise speed {value} m/s differs from {self.speed_m_s} m/s; "
                    "a path has one speed",
                )
            self.note(it, f"DO_CHANGE_SPEED {value:g} m/s", "unchanged (already the path speed)")
            return
        if len(self.wps) >= 2:
            n = len(self.wps)
            raise PathFileError(
                self.src,
                it.param_key(1),
                f"DO_CHANGE_SPEED {value} m/s after waypoint {n} would fly waypoints 1 to {n} "
                "at another speed than the rest; a path has one speed: set it before the "
                "second waypoint",
            )
        self.speed_m_s = value
        self.note(it, f"DO_CHANGE_SPEED {value:g} m/s", f"path speed {value:g} m/s")

    # --- parts of an item ----------------------------------------------------------------

    def _append(self, it: _Item, p: Vec3, hold_s: float) -> tuple[int, bool]:
        """Add a waypoint, or merge it into the previous one at the same position.

        Returns its number (from 1) and whether it was merged.
        """
        if self.wps and math.dist(p, self.wps[-1]) <= MERGE_DISTANCE_M:
            self.holds_s[-1] += hold_s
            return len(self.wps), True
        self.wps.append(p)
        self.keys.append(it.where)
        self.holds_s.append(hold_s)
        return len(self.wps), False

    def _hold_param(self, it: _Item, what: str, *, nan_is_zero: bool) -> float:
        hold_s = it.params[0]
        if nan_is_zero and math.isnan(hold_s):
            return 0.0
        if not (math.isfinite(hold_s) and hold_s >= 0.0):
            raise PathFileError(
                self.src, it.param_key(0), f"{what} must be a finite number >= 0 s, got {hold_s}"
            )
        return hold_s

    def _frame(self, it: _Item) -> None:
        if it.frame in TERRAIN_FRAMES:
            raise PathFileError(
                self.src,
                it.frame_key,
                f"frame {it.frame} {TERRAIN_FRAMES[it.frame]} (altitude above the terrain) is "
                "not supported: without a terrain model it has no local down; use frame 3 "
                "GLOBAL_RELATIVE_ALT (above the home) or 0 GLOBAL (above mean sea level)",
            )
        if it.frame not in RELATIVE_FRAMES and it.frame not in AMSL_FRAMES:
            raise PathFileError(
                self.src,
                it.frame_key,
                f"frame {it.frame} is not supported (supported: "
                f"{', '.join(f'{k} {v}' for k, v in (AMSL_FRAMES | RELATIVE_FRAMES).items())})",
            )

    def _down_m(self, it: _Item) -> float:
        """The item's down coordinate about the home (m), from its altitude and frame."""
        alt = it.params[6]
        if not math.isfinite(alt):
            raise PathFileError(self.src, it.param_key(6), f"altitude must be finite, got {alt}")
        self._frame(it)
        if it.frame in RELATIVE_FRAMES:
            down_m = -alt + 0.0  # + 0.0: a ground-level 0 prints as 0.0, not -0.0
            if down_m > GROUND_DOWN_M:
                raise PathFileError(
                    self.src,
                    it.param_key(6),
                    f"altitude {alt:g} m above the home (frame {it.frame} "
                    f"{RELATIVE_FRAMES[it.frame]}) is below the ground",
                )
            return down_m
        down_m = self.home[2] - alt + 0.0
        if down_m > GROUND_DOWN_M:
            raise PathFileError(
                self.src,
                it.param_key(6),
                f"altitude {alt:g} m above mean sea level (frame {it.frame} "
                f"{AMSL_FRAMES[it.frame]}) is {down_m:.2f} m below the home at "
                f"{self.home[2]:g} m AMSL: below the ground (a height above the home is "
                "frame 3 GLOBAL_RELATIVE_ALT)",
            )
        return down_m

    def _horizontal(self, it: _Item) -> tuple[float, float] | None:
        """North and east (m) of an item that may say "here" (None when it does)."""
        lat, lon = it.params[4], it.params[5]
        if not (math.isfinite(lat) and math.isfinite(lon)) or (lat == 0 and lon == 0):
            return None
        return self._north_east(it)

    def _position(self, it: _Item) -> Vec3:
        """The NED position of an item that must have one."""
        down_m = self._down_m(it)
        north_m, east_m = self._north_east(it)
        return (north_m, east_m, down_m)

    def _north_east(self, it: _Item) -> tuple[float, float]:
        lat, lon = it.params[4], it.params[5]
        for k, x in ((4, lat), (5, lon)):
            if not math.isfinite(x):
                raise PathFileError(self.src, it.param_key(k), f"must be finite, got {x}")
        _check_lat_lon(self.src, it.param_key(4), it.param_key(5), lat, lon)
        north_m, east_m, _ = global_to_ned_m(lat, lon, 0.0, self.home)
        range_m = math.hypot(north_m, east_m)
        if range_m > MAX_RANGE_M:
            raise PathFileError(
                self.src,
                it.param_key(4),
                f"({lat}, {lon}) is {range_m:.0f} m from home; the flat-earth conversion "
                f"is only used within {MAX_RANGE_M:.0f} m",
            )
        return north_m, east_m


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
    """The path of ``import_plan``, without the conversions."""
    return import_plan(text, src, home_lat_lon_alt=home_lat_lon_alt).path


def import_plan(
    text: str, src: str, *, home_lat_lon_alt: tuple[float, float, float] | None = None
) -> ImportedPath:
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
    for name in ("command", "frame", "params"):
        if name not in raw:
            raise PathFileError(src, f"{where}.{name}", "missing")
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
    """The path of ``import_wpl``, without the conversions."""
    return import_wpl(text, src, home_lat_lon_alt=home_lat_lon_alt).path


def import_wpl(
    text: str, src: str, *, home_lat_lon_alt: tuple[float, float, float] | None = None
) -> ImportedPath:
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
