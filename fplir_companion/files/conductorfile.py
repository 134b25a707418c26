"""Conductor files: where the wires and the towers are, in TOML, validated at load.

::

    frame = "local_ned"            # metres from the autopilot's local origin (the default)
    [[conductor]]                  # a polyline: >= 2 points; add some to follow the sag
    name = "phase-A"
    points_ned_m = [[0.0, -1.0, -6.0], [30.0, -1.0, -6.5]]
    [[conductor]]                  # a catenary span: exactly 2 attachment points and its sag
    name = "A1"
    points_ned_m = [[0.0, 1.0, -12.0], [60.0, 1.0, -12.0]]
    sag_m = 1.5                    # >= 0; vertical, chord to curve at the horizontal mid-point
    [[tower]]                      # optional: an axis-aligned box standing on its base
    name = "T1"
    base_ned_m = [60.0, 0.0, 0.0]  # centre of the base
    size_m = [2.0, 2.0, 12.0]      # north extent, east extent, height; each > 0

Names are unique over conductors and towers (a clearance is reported by name). A conductor's
points may touch a tower (it attaches there) but not lie inside one. Towers are obstacles for
the vehicle only; conductors are never checked against them.

Every mistake raises ``ConfigError`` naming the file and the key, numbered like the path files:
tables from 1 (``conductor[2]``), arrays from 0 (``conductor[2].points_ned_m[1][0]``).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any

from msgspec import Meta

from fplir_companion.errors import ConfigError, GuidanceError
from fplir_companion.files.schema import Frame, NedPoint, Says, convert
from fplir_companion.files.tomlfile import read_toml
from fplir_companion.guidance.conductors import Conductor, Obstacle, Tower


@dataclass(frozen=True, slots=True)
class _Conductor:
    """One ``[[conductor]]`` table."""

    name: Annotated[str, Meta(pattern=r"\S"), Says("must be a non-empty string")]
    points_ned_m: Annotated[
        tuple[NedPoint, ...],
        Meta(min_length=2),
        Says("must be a list of at least 2 points [north, east, down]"),
    ]
    sag_m: Annotated[float, Meta(ge=0.0)] = 0.0


#: A tower's extent along one axis (m).
_Extent = Annotated[float, Meta(gt=0.0)]


@dataclass(frozen=True, slots=True)
class _Tower:
    """One ``[[tower]]`` table."""

    name: Annotated[str, Meta(pattern=r"\S"), Says("must be a non-empty string")]
    base_ned_m: NedPoint
    size_m: Annotated[
        tuple[_Extent, _Extent, _Extent],
        Says("must be a list of 3 numbers [north extent, east extent, height]"),
    ]


@dataclass(frozen=True, slots=True, kw_only=True)
class _ConductorFile:
    """The schema of a conductor file (its keys in alphabetical order, as the errors list them)."""

    conductor: Annotated[
        tuple[_Conductor, ...],
        Meta(min_length=1),
        Says(
            "must be a non-empty array of tables ([[conductor]])",
            missing="missing: give at least 1 [[conductor]] table",
        ),
    ]
    frame: Frame = "local_ned"
    tower: Annotated[tuple[_Tower, ...], Says("must be an array of tables ([[tower]])")] = ()


def parse_conductors(data: dict[str, Any], src: str) -> tuple[Obstacle, ...]:
    """Validate a parsed TOML document and build the conductors and towers.

    Parameters
    ----------
    data:
        The TOML document as a dict.
    src:
        Where it came from (a file name), used in error messages.

    Returns
    -------
    tuple
        The conductors in file order, then the towers in file order: every obstacle
        of the file, for ``clearance_m`` and ``path_clearance``.

    Raises
    ------
    ConfigError
        Any schema violation; the message names ``src`` and the key.
    """
    doc = convert(data, _ConductorFile, src)
    seen: dict[str, str] = {}

    def unique(name: str, where: str) -> None:
        # Clearances are reported by name: two obstacles with one name would be ambiguous.
        if name in seen:
            raise ConfigError(src, f"{where}.name", f"{name!r} is already {seen[name]}")
        seen[name] = where

    conductors: list[Conductor] = []
    for i, c in enumerate(doc.conductor, start=1):
        where = f"conductor[{i}]"
        unique(c.name, where)
        if c.sag_m > 0.0:
            if len(c.points_ned_m) != 2:
                raise ConfigError(
                    src,
                    f"{where}.sag_m",
                    f"a sagging span needs exactly 2 points_ned_m (its attachments), "
                    f"got {len(c.points_ned_m)}",
                )
            (n0, e0, _), (n1, e1, _) = c.points_ned_m
            if n0 == n1 and e0 == e1:
                raise ConfigError(
                    src, f"{where}.sag_m", "a sagging span needs its 2 points apart horizontally"
                )
        try:
            conductors.append(Conductor(name=c.name, points_ned_m=c.points_ned_m, sag_m=c.sag_m))
        except GuidanceError as exc:  # pragma: no cover - the checks above come first
            raise ConfigError(src, where, str(exc)) from exc
    towers: list[Tower] = []
    for i, t in enumerate(doc.tower, start=1):
        unique(t.name, f"tower[{i}]")
        towers.append(Tower(name=t.name, base_ned_m=t.base_ned_m, size_m=t.size_m))
    for i, c in enumerate(doc.conductor, start=1):
        for j, p in enumerate(c.points_ned_m):
            for k, tower in enumerate(towers, start=1):
                if tower.contains(p):
                    raise ConfigError(
                        src,
                        f"conductor[{i}].points_ned_m[{j}]",
                        f"is inside tower[{k}] {tower.name!r}: a conductor attaches at a face "
                        "of its tower, not within it",
                    )
    return (*conductors, *towers)


def load_conductors(file: str | Path) -> tuple[Obstacle, ...]:
    """Read and validate a TOML conductor file: its conductors, then its towers.

    Raises
    ------
    ConfigError
        Unreadable file, bad TOML, or any schema violation; the message names file and key.
    """
    src = str(file)
    data = read_toml(file)
    return parse_conductors(data, src)
