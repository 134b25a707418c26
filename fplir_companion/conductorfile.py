"""Conductor files: where the wires are, in TOML, validated at load.

::

    frame = "local_ned"            # metres from the autopilot's local origin (the default)
    [[conductor]]
    name = "phase-A"
    points_ned_m = [[0.0, -1.0, -6.0], [30.0, -1.0, -6.5]]   # >= 2 points; add some for sag

Every mistake raises ``ConfigError`` naming the file and the key, numbered like the path files:
tables from 1 (``conductor[2]``), arrays from 0 (``conductor[2].points_ned_m[1][0]``).
"""

from __future__ import annotations

from pathlib import Path as FsPath
from typing import Any

from fplir_companion.errors import ConfigError, GuidanceError
from fplir_companion.guidance.conductors import Conductor
from fplir_companion.guidance.vec import Vec3
from fplir_companion.tomlfile import number, read_toml

_TOP_KEYS = ("conductor", "frame")
_CONDUCTOR_KEYS = ("name", "points_ned_m")
FRAMES = ("local_ned",)


def parse_conductors(data: dict[str, Any], src: str) -> tuple[Conductor, ...]:
    """Validate a parsed TOML document and build the conductors.

    Parameters
    ----------
    data:
        The TOML document as a dict.
    src:
        Where it came from (a file name), used in error messages.

    Raises
    ------
    ConfigError
        Any schema violation; the message names ``src`` and the key.
    """
    for key in data:
        if key not in _TOP_KEYS:
            raise ConfigError(src, key, f"unknown key (allowed: {', '.join(_TOP_KEYS)})")
    frame = data.get("frame", "local_ned")
    if frame not in FRAMES:
        raise ConfigError(src, "frame", f"must be one of {', '.join(FRAMES)}, got {frame!r}")
    raw = data.get("conductor")
    if raw is None:
        raise ConfigError(src, "conductor", "missing: give at least 1 [[conductor]] table")
    if not isinstance(raw, list) or not all(isinstance(c, dict) for c in raw) or not raw:
        raise ConfigError(src, "conductor", "must be a non-empty array of tables ([[conductor]])")
    out: list[Conductor] = []
    seen: dict[str, int] = {}
    for i, c in enumerate(raw, start=1):
        where = f"conductor[{i}]"
        for key in c:
            if key not in _CONDUCTOR_KEYS:
                raise ConfigError(
                    src, f"{where}.{key}", f"unknown key (allowed: {', '.join(_CONDUCTOR_KEYS)})"
                )
        for key in _CONDUCTOR_KEYS:
            if key not in c:
                raise ConfigError(src, f"{where}.{key}", "missing")
        name = c["name"]
        if not isinstance(name, str) or not name.strip():
            raise ConfigError(src, f"{where}.name", "must be a non-empty string")
        if name in seen:
            # Clearances are reported by name: two wires with one name would be ambiguous.
            raise ConfigError(src, f"{where}.name", f"{name!r} is already conductor[{seen[name]}]")
        seen[name] = i
        pts_raw = c["points_ned_m"]
        key = f"{where}.points_ned_m"
        if not isinstance(pts_raw, list) or len(pts_raw) < 2:
            raise ConfigError(src, key, "must be a list of at least 2 points [north, east, down]")
        pts: list[Vec3] = []
        for j, p in enumerate(pts_raw):
            if not isinstance(p, list) or len(p) != 3:
                raise ConfigError(
                    src, f"{key}[{j}]", "must be a list of 3 numbers [north, east, down]"
                )
            n, e, d = (number(src, f"{key}[{j}][{k}]", x) for k, x in enumerate(p))
            pts.append((n, e, d))
        try:
            out.append(Conductor(name=name, points_ned_m=tuple(pts)))
        except GuidanceError as exc:  # pragma: no cover - the checks above come first
            raise ConfigError(src, where, str(exc)) from exc
    return tuple(out)


def load_conductors(file: str | FsPath) -> tuple[Conductor, ...]:
    """Read and validate a TOML conductor file.

    Raises
    ------
    ConfigError
        Unreadable file, bad TOML, or any schema violation; the message names file and key.
    """
    src = str(file)
    data = read_toml(file)
    return parse_conductors(data, src)
