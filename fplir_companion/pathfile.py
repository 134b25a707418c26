"""Path files: the TOML schema of docs/architecture.md, validated at load.

::

    name = "paper-abc"
    frame = "local_ned"            # metres from the autopilot's local origin
    speed_m_s = 0.2                # optional cruise speed
    start_ned_m = [0.0, 5.0, 0.0]  # optional start (default: the first waypoint)
    [[waypoint]]
    north_m = 0.0
    east_m = 5.0
    down_m = 0.0

Every mistake raises ``PathFileError`` naming the file and the key (``waypoint[3].east_m``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path as FsPath
from typing import Any

from fplir_companion.errors import GuidanceError, PathFileError
from fplir_companion.guidance.path import Path
from fplir_companion.guidance.vec import Vec3
from fplir_companion.tomlfile import number, read_toml

_TOP_KEYS = {"name", "frame", "speed_m_s", "start_ned_m", "waypoint"}
_WP_KEYS = ("north_m", "east_m", "down_m")
FRAMES = ("local_ned",)


def parse_path(data: dict[str, Any], src: str) -> Path:
    """Validate a parsed TOML document and build the path.

    Parameters
    ----------
    data:
        The TOML document as a dict.
    src:
        Where it came from (a file name), used in error messages.
    """
    for key in data:
        if key not in _TOP_KEYS:
            raise PathFileError(src, key, f"unknown key (allowed: {', '.join(sorted(_TOP_KEYS))})")
    name = data.get("name", FsPath(src).stem)
    if not isinstance(name, str) or not name:
        raise PathFileError(src, "name", "must be a non-empty string")
    frame = data.get("frame", "local_ned")
    if frame not in FRAMES:
        raise PathFileError(src, "frame", f"must be one of {', '.join(FRAMES)}, got {frame!r}")
    speed: float | None = None
    if "speed_m_s" in data:
        speed = number(src, "speed_m_s", data["speed_m_s"], PathFileError)
        if speed <= 0.0:
            raise PathFileError(src, "speed_m_s", f"must be > 0, got {speed}")
    start: Vec3 | None = None
    if "start_ned_m" in data:
        raw = data["start_ned_m"]
        if not isinstance(raw, list) or len(raw) != 3:
            raise PathFileError(
                src, "start_ned_m", "must be a list of 3 numbers [north, east, down]"
            )
        n, e, d = (number(src, f"start_ned_m[{k}]", x, PathFileError) for k, x in enumerate(raw))
        start = (n, e, d)
    wps_raw = data.get("waypoint")
    if wps_raw is None:
        raise PathFileError(src, "waypoint", "missing: give at least 2 [[waypoint]] tables")
    if not isinstance(wps_raw, list) or not all(isinstance(w, dict) for w in wps_raw):
        raise PathFileError(src, "waypoint", "must be an array of tables ([[waypoint]])")
    if len(wps_raw) < 2:
        raise PathFileError(src, "waypoint", f"needs at least 2 waypoints, got {len(wps_raw)}")
    wps: list[Vec3] = []
    for i, w in enumerate(wps_raw, start=1):
        for key in w:
            if key not in _WP_KEYS:
                raise PathFileError(
                    src, f"waypoint[{i}].{key}", f"unknown key (allowed: {', '.join(_WP_KEYS)})"
                )
        coords = []
        for key in _WP_KEYS:
            if key not in w:
                raise PathFileError(src, f"waypoint[{i}].{key}", "missing")
            coords.append(number(src, f"waypoint[{i}].{key}", w[key], PathFileError))
        wps.append((coords[0], coords[1], coords[2]))
    keys = [f"waypoint[{i}]" for i in range(1, len(wps) + 1)]
    return build_path(src, name, wps, keys, "waypoint", speed_m_s=speed, start_ned_m=start)


def build_path(
    src: str,
    name: str,
    waypoints_ned_m: Sequence[Vec3],
    keys: Sequence[str],
    list_key: str,
    *,
    speed_m_s: float | None = None,
    start_ned_m: Vec3 | None = None,
) -> Path:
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
        return Path(
            name=name,
            waypoints_ned_m=tuple(waypoints_ned_m),
            speed_m_s=speed_m_s,
            start_ned_m=start_ned_m,
        )
    except GuidanceError as exc:  # pragma: no cover - the checks above come first
        raise PathFileError(src, list_key, str(exc)) from exc


def load_path(file: str | FsPath) -> Path:
    """Read and validate a TOML path file.

    Raises
    ------
    PathFileError
        Unreadable file, bad TOML, or any schema violation; the message names file and key.
    """
    src = str(file)
    data = read_toml(file, PathFileError)
    return parse_path(data, src)


def config_dir() -> FsPath:
    """The project's ``config/`` folder (beside the package in a checkout or editable install)."""
    here = FsPath(__file__).resolve().parent.parent / "config"
    return here if here.is_dir() else FsPath.cwd() / "config"


def default_path_file() -> FsPath:
    """The default scenario: ``config/paths/paper-abc.toml``."""
    return config_dir() / "paths" / "paper-abc.toml"
