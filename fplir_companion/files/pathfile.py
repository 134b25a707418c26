"""Path files: the TOML schema of docs/architecture.md, validated at load.

::

    name = "paper-abc"
    frame = "local_ned"            # metres from the autopilot's local origin
    speed_m_s = 0.2                # optional cruise speed
    start_ned_m = [0.0, 5.0, 0.0]  # optional start (default: the first waypoint)
    takeoff_altitude_m = 3.0       # optional take-off height (m above the take-off point)
    on_done = "land"               # optional: "hold" or "land" at the end
    [[waypoint]]
    north_m = 0.0
    east_m = 5.0
    down_m = 0.0
    hold_s = 5.0                   # optional: hold here this long (s, >= 0; default 0)

``takeoff_altitude_m`` and ``on_done``, when present, win over the configuration's
``[mission]`` keys of the same names (``service.path_service``); a waypoint with ``hold_s`` > 0 is
reached exactly and held (``mission.logic``).

No waypoint, and no ``start_ned_m``, may be below the ground: down is positive downwards
from the local origin, the autopilot's home on the ground where the robot takes off, so
``down_m > 0`` is underground (a sign slip: a height of 3 m is ``down_m = -3``). Refused at
load by every command, as the configuration's ``safety.min_height_m`` is refused for the
waypoints flown through (``files.limits.check_heights``).

Every mistake raises ``PathFileError`` naming the file and the key (``waypoint[3].east_m``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any

from msgspec import Meta

from fplir_companion.errors import GuidanceError, PathFileError
from fplir_companion.files.schema import Frame, NedPoint, Says, convert
from fplir_companion.files.tomlfile import read_toml
from fplir_companion.guidance.path import OnDone, WaypointPath
from fplir_companion.guidance.vec import Vec3


@dataclass(frozen=True, slots=True)
class _Waypoint:
    """One ``[[waypoint]]`` table (local NED, m)."""

    north_m: float
    east_m: float
    down_m: float
    hold_s: Annotated[float, Meta(ge=0.0)] = 0.0


#: Bounds of a path's take-off height (m), those of the configuration's
#: ``mission.takeoff_altitude_m``: clear of ground effect, below the legal ceiling.
TAKEOFF_ALTITUDE_MIN_M = 0.5
TAKEOFF_ALTITUDE_MAX_M = 120.0

#: The ground's down coordinate (m): the local origin is the home, on the ground, and no
#: terrain model says otherwise, so anything deeper is underground.
GROUND_DOWN_M = 0.0


def below_ground(down_m: float) -> str:
    """Why a local NED ``down_m`` > 0 is refused, in the words of a path file's key."""
    return (
        f"{down_m:g} m is below the ground: down_m > 0 is below the local origin (the "
        f"take-off point, on the ground); {down_m:g} m up is down_m = {-down_m:g}"
    )


@dataclass(frozen=True, slots=True, kw_only=True)
class _PathFile:
    """The schema of a path file (its keys in alphabetical order, as the errors list them)."""

    frame: Frame = "local_ned"
    name: Annotated[str, Meta(min_length=1), Says("must be a non-empty string")] | None = None
    on_done: OnDone | None = None
    speed_m_s: Annotated[float, Meta(gt=0)] | None = None
    start_ned_m: NedPoint | None = None
    takeoff_altitude_m: (
        Annotated[float, Meta(ge=TAKEOFF_ALTITUDE_MIN_M, le=TAKEOFF_ALTITUDE_MAX_M)] | None
    ) = None
    waypoint: Annotated[
        tuple[_Waypoint, ...],
        Says(
            "must be an array of tables ([[waypoint]])",
            missing="missing: give at least 2 [[waypoint]] tables",
        ),
    ]


def parse_path(data: dict[str, Any], src: str) -> WaypointPath:
    """Validate a parsed TOML document and build the path.

    Parameters
    ----------
    data:
        The TOML document as a dict.
    src:
        Where it came from (a file name), used in error messages.
    """
    f = convert(data, _PathFile, src, error=PathFileError)
    for i, w in enumerate(f.waypoint, start=1):
        if w.down_m > GROUND_DOWN_M:
            raise PathFileError(src, f"waypoint[{i}].down_m", below_ground(w.down_m))
    if f.start_ned_m is not None and f.start_ned_m[2] > GROUND_DOWN_M:
        raise PathFileError(src, "start_ned_m", below_ground(f.start_ned_m[2]))
    wps = [(w.north_m, w.east_m, w.down_m) for w in f.waypoint]
    keys = [f"waypoint[{i}]" for i in range(1, len(wps) + 1)]
    name = Path(src).stem if f.name is None else f.name
    return build_path(
        src,
        name,
        wps,
        keys,
        "waypoint",
        speed_m_s=f.speed_m_s,
        start_ned_m=f.start_ned_m,
        hold_s=tuple(w.hold_s for w in f.waypoint),
        takeoff_altitude_m=f.takeoff_altitude_m,
        on_done=f.on_done,
    )


def build_path(
    src: str,
    name: str,
    waypoints_ned_m: Sequence[Vec3],
    keys: Sequence[str],
    list_key: str,
    *,
    speed_m_s: float | None = None,
    start_ned_m: Vec3 | None = None,
    hold_s: Sequence[float] = (),
    takeoff_altitude_m: float | None = None,
    on_done: OnDone | None = None,
) -> WaypointPath:
    """Check the rules every path source shares and build the path.

    One home for the rules (at least 2 waypoints, all finite, no zero-length segment), so a
    TOML file and an imported mission fail with the same words; only the keys differ.

    Parameters
    ----------
    src:
        Where the waypoints came from (a file name), used in error messages.
    name:
        Name of the path.
    waypoints_ned_m:
        P_1..P_n, local NED (m).
    keys:
        ``keys[i]`` names waypoint i in its source (``waypoint[3]``, ``mission.items[5]``).
    list_key:
        The key of the whole waypoint list (``waypoint``, ``mission.items``).
    speed_m_s:
        Cruise speed (m/s), or None.
    start_ned_m:
        Simulation start, local NED (m), or None.
    hold_s:
        Hold at each waypoint (s, >= 0, aligned with ``waypoints_ned_m``), or empty: none.
    takeoff_altitude_m:
        Take-off height (m), or None.
    on_done:
        ``hold`` or ``land`` at the end, or None.

    Raises
    ------
    PathFileError
        A rule is broken; the message names ``src`` and the key.
    """
    if len(waypoints_ned_m) < 2:
        raise PathFileError(
            src, list_key, f"needs at least 2 waypoints, got {len(waypoints_ned_m)}"
        )
    for key, p in zip(keys, waypoints_ned_m, strict=True):
        if not all(math.isfinite(x) for x in p):
            raise PathFileError(src, key, f"must be finite, got {p}")
    for i in range(len(waypoints_ned_m) - 1):
        if math.dist(waypoints_ned_m[i], waypoints_ned_m[i + 1]) <= 1e-9:
            raise PathFileError(src, keys[i + 1], f"repeats {keys[i]} (zero-length segment)")
    try:
        return WaypointPath(
            name=name,
            waypoints_ned_m=tuple(waypoints_ned_m),
            speed_m_s=speed_m_s,
            start_ned_m=start_ned_m,
            hold_s=tuple(hold_s),
            takeoff_altitude_m=takeoff_altitude_m,
            on_done=on_done,
        )
    except GuidanceError as exc:  # pragma: no cover - the checks above come first
        raise PathFileError(src, list_key, str(exc)) from exc


def load_path(file: str | Path) -> WaypointPath:
    """Read and validate a TOML path file.

    Raises
    ------
    PathFileError
        Unreadable file, bad TOML, or any schema violation; the message names file and key.
    """
    src = str(file)
    data = read_toml(file, PathFileError)
    return parse_path(data, src)


def config_dir() -> Path:
    """The project's ``config/`` folder (beside the package in a checkout or editable install)."""
    here = Path(__file__).resolve().parents[2] / "config"
    return here if here.is_dir() else Path.cwd() / "config"


def default_path_file() -> Path:
    """The default scenario: ``config/paths/paper-abc.toml``."""
    return config_dir() / "paths" / "paper-abc.toml"
