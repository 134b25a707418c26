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

from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any

from msgspec import Meta

from fplir_companion.errors import ConfigError, GuidanceError
from fplir_companion.files.schema import Frame, NedPoint, Says, convert
from fplir_companion.files.tomlfile import read_toml
from fplir_companion.guidance.conductors import Conductor


@dataclass(frozen=True, slots=True)
class _Conductor:
    """One ``[[conductor]]`` table."""

    name: Annotated[str, Meta(pattern=r"\S"), Says("must be a non-empty string")]
    points_ned_m: Annotated[
        tuple[NedPoint, ...],
        Meta(min_length=2),
        Says("must be a list of at least 2 points [north, east, down]"),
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
    out: list[Conductor] = []
    seen: dict[str, int] = {}
    for i, c in enumerate(convert(data, _ConductorFile, src).conductor, start=1):
        where = f"conductor[{i}]"
        if c.name in seen:
            # Clearances are reported by name: two wires with one name would be ambiguous.
            raise ConfigError(
                src, f"{where}.name", f"{c.name!r} is already conductor[{seen[c.name]}]"
            )
        seen[c.name] = i
        try:
            out.append(Conductor(name=c.name, points_ned_m=c.points_ned_m))
        except GuidanceError as exc:  # pragma: no cover - the checks above come first
            raise ConfigError(src, where, str(exc)) from exc
    return tuple(out)


def load_conductors(file: str | Path) -> tuple[Conductor, ...]:
    """Read and validate a TOML conductor file.

    Raises
    ------
    ConfigError
        Unreadable file, bad TOML, or any schema violation; the message names file and key.
    """
    src = str(file)
    data = read_toml(file)
    return parse_conductors(data, src)
