"""Mission files: the work cycle of the robot as a sequence of legs, validated at load.

::

    name = "two-spans"
    conductors = "../conductors/two-spans.toml"   # relative to this file
    speed_m_s = 0.3                               # optional: every leg's default speed
    start_ned_m = [0.0, 20.0, 0.0]                # optional: on the ground at the start
    [[leg]]
    kind = "land_on_line"     # fly from where the robot is and land on a conductor
    conductor = "A1"
    at_m = 10.0               # arc length along the conductor from its first point
    [[leg]]
    kind = "walk"             # along the conductor it is on
    to_m = 45.0
    speed_m_s = 0.5
    [[leg]]
    kind = "lift_off"         # straight up off the line
    [[leg]]
    kind = "fly"              # a hand-written path file, relative to this file
    path = "../paths/over-the-tower.toml"

``start_ned_m`` defaults to the local origin, [0, 0, 0]: the autopilot sets its local NED
origin where it gets its first fix, which is where the robot stands before its first flight.

Rules between legs (the robot is on the ground, in the air, or on a conductor):

- ``land_on_line`` and ``fly`` start from the ground (the first leg) or the air (after a
  ``lift_off`` or a ``fly``), never from a line: lift off first;
- ``walk`` and ``lift_off`` start on a line (after a ``land_on_line`` or a ``walk``);
- ``at_m`` and ``to_m`` lie on the conductor (0 to its length);
- a walk never comes closer than the stop distance to a tower (``tower_stop_m`` of
  ``load_mission``, the command line passes ``safety.min_clearance_m``): the robot lifts off
  where it stops, and that lift-off must keep the clearance. A walk that starts inside that
  distance (a landing next to a tower, refused by the planner) may walk out of it.

Every mistake is one ``ConfigError`` naming the mission file and the key, tables counted from
1 like the other files (``leg[2].conductor``).

The conductor file is ``files.conductorfile``'s (polylines, catenary spans, towers); the
mission keeps it as ``Obstacles``, which the planner (``mission.plan``) asks for distances
that can leave out the conductor the robot is on.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Literal

from msgspec import Meta

from fplir_companion.errors import ConfigError
from fplir_companion.files.conductorfile import load_conductors
from fplir_companion.files.config import SafetyConfig
from fplir_companion.files.pathimport import load_any_path
from fplir_companion.files.schema import Frame, NedPoint, Says, convert
from fplir_companion.files.tomlfile import read_toml
from fplir_companion.guidance.conductors import (
    Conductor,
    Obstacle,
    Tower,
    point_along,
    segment_distance,
)
from fplir_companion.guidance.path import WaypointPath
from fplir_companion.guidance.vec import Vec3

LegKind = Literal["land_on_line", "walk", "lift_off", "fly"]

#: The keys each kind of leg takes, and those it needs.
_LEG_KEYS: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {
    "land_on_line": (("conductor", "at_m", "speed_m_s"), ("conductor", "at_m")),
    "walk": (("to_m", "speed_m_s"), ("to_m",)),
    "lift_off": (("speed_m_s",), ()),
    "fly": (("path", "speed_m_s"), ("path",)),
}

#: Along a walk, the tower distance is looked at every this many metres of conductor.
_WALK_STEP_M = 0.01
#: The stop distance before towers when the caller gives none: the default
#: ``safety.min_clearance_m``.
_DEFAULT_STOP_M = SafetyConfig().min_clearance_m
#: Conductors are looked at every this many metres for the highest point near a ground track.
_TRACK_STEP_M = 0.05


# --------------------------------------------------------------------------------------------
# the schema


@dataclass(frozen=True, slots=True, kw_only=True)
class _Leg:
    """One ``[[leg]]`` table: every key any kind takes; which ones a kind takes is checked after."""

    at_m: Annotated[float, Meta(ge=0.0)] | None = None
    conductor: Annotated[str, Meta(pattern=r"\S"), Says("must be a non-empty string")] | None = None
    kind: Annotated[
        LegKind,
        Says(
            "must be one of {choices}, got {value!r}",
            missing="missing: one of land_on_line, walk, lift_off, fly",
        ),
    ]
    path: Annotated[str, Meta(pattern=r"\S"), Says("must be a non-empty string")] | None = None
    speed_m_s: Annotated[float, Meta(gt=0.0, le=10.0)] | None = None
    to_m: Annotated[float, Meta(ge=0.0)] | None = None


@dataclass(frozen=True, slots=True, kw_only=True)
class _MissionFile:
    """The schema of a mission file (its keys in alphabetical order, as the errors list them)."""

    conductors: Annotated[
        str,
        Meta(pattern=r"\S"),
        Says(
            "must be a conductor file name (relative to the mission file)",
            missing="missing: name the conductor file (relative to the mission file)",
        ),
    ]
    frame: Frame = "local_ned"
    leg: Annotated[
        tuple[_Leg, ...],
        Meta(min_length=1),
        Says(
            "must be a non-empty array of tables ([[leg]])",
            missing="missing: give at least 1 [[leg]] table",
        ),
    ]
    name: Annotated[str, Meta(pattern=r"\S"), Says("must be a non-empty string")] | None = None
    speed_m_s: Annotated[float, Meta(gt=0.0, le=10.0)] | None = None
    start_ned_m: NedPoint | None = None


# --------------------------------------------------------------------------------------------
# the parsed mission


@dataclass(frozen=True, slots=True)
class LandOnLine:
    """Fly from where the robot is to above ``at_m`` on ``conductor``, and land there.

    Attributes
    ----------
    key:
        The leg's key in its file (``leg[4]``).
    conductor:
        The conductor's name.
    at_m:
        Arc length along the conductor from its first point (m).
    speed_m_s:
        The leg's own speed (m/s), or None (the mission's).
    """

    key: str
    conductor: str
    at_m: float
    speed_m_s: float | None = None

    @property
    def label(self) -> str:
        """``land_on_line A2 at 5.0 m``: how messages name the leg."""
        return f"land_on_line {self.conductor} at {self.at_m:g} m"


@dataclass(frozen=True, slots=True)
class Walk:
    """Walk along the conductor the robot is on, from ``from_m`` to ``to_m``.

    Attributes
    ----------
    key:
        The leg's key in its file.
    conductor:
        The conductor it walks on (the one of the landing before).
    from_m, to_m:
        Arc lengths along it (m): where the walk starts (where the robot is) and ends.
    speed_m_s:
        The leg's own speed (m/s), or None (the mission's).
    """

    key: str
    conductor: str
    from_m: float
    to_m: float
    speed_m_s: float | None = None

    @property
    def label(self) -> str:
        """``walk A1 to 45.0 m``."""
        return f"walk {self.conductor} to {self.to_m:g} m"


@dataclass(frozen=True, slots=True)
class LiftOff:
    """Rise straight up off the conductor at ``at_m`` (where the robot is).

    Attributes
    ----------
    key:
        The leg's key in its file.
    conductor:
        The conductor it lifts off.
    at_m:
        Where on it (m of arc length).
    speed_m_s:
        The leg's own speed (m/s), or None (the mission's).
    """

    key: str
    conductor: str
    at_m: float
    speed_m_s: float | None = None

    @property
    def label(self) -> str:
        """``lift_off A1 at 45.0 m``."""
        return f"lift_off {self.conductor} at {self.at_m:g} m"


@dataclass(frozen=True, slots=True)
class Fly:
    """Fly a hand-written path file.

    Attributes
    ----------
    key:
        The leg's key in its file.
    file:
        The path file, as the mission file names it (relative to the mission file).
    path:
        Its validated path.
    speed_m_s:
        The leg's own speed (m/s), or None (the path file's, else the mission's).
    """

    key: str
    file: str
    path: WaypointPath
    speed_m_s: float | None = None

    @property
    def label(self) -> str:
        """``fly ../paths/x.toml``."""
        return f"fly {self.file}"


Leg = LandOnLine | Walk | LiftOff | Fly


@dataclass(frozen=True, slots=True)
class Mission:
    """A validated mission file.

    Attributes
    ----------
    name:
        The mission's name (the file's stem when it gives none).
    source:
        The mission file, for messages.
    conductors_file:
        The conductor file as the mission names it (relative to the mission file).
    obstacles:
        Its conductors and towers.
    speed_m_s:
        Every leg's default speed (m/s), or None (the companion config's guidance speed).
    start_ned_m:
        Where the robot stands on the ground at the start, local NED (m).
    legs:
        The legs, in order.
    """

    name: str
    source: str
    conductors_file: str
    obstacles: Obstacles
    speed_m_s: float | None
    start_ned_m: Vec3
    legs: tuple[Leg, ...]


# --------------------------------------------------------------------------------------------
# conductors and towers


@dataclass(frozen=True, slots=True)
class Nearest:
    """The nearest obstacle to a point or a polyline.

    Attributes
    ----------
    distance_m:
        The distance (m); ``inf`` when there is nothing to be near.
    name:
        The conductor's or tower's name.
    kind:
        ``conductor`` or ``tower`` (``""`` with nothing near).
    where_ned_m:
        The point of the polyline (or the point itself) where it is reached.
    """

    distance_m: float
    name: str
    kind: str
    where_ned_m: Vec3

    @property
    def what(self) -> str:
        """``tower T1``, ``conductor A2``: how messages name it."""
        return f"{self.kind} {self.name}"


@dataclass(frozen=True, slots=True)
class Obstacles:
    """The conductors and towers of one conductor file, as a mission looks at them.

    Distances are those of ``guidance.conductors`` (exact for polylines and towers, within
    ``SEGMENT_TOL_M`` of a catenary, never below the truth); here they can leave out the
    conductor the robot is on, and say which kind of obstacle is nearest.

    Attributes
    ----------
    conductors:
        The conductors, in file order.
    towers:
        The towers, in file order.
    """

    conductors: tuple[Conductor, ...]
    towers: tuple[Tower, ...] = ()

    @staticmethod
    def of(obstacles: Sequence[Obstacle]) -> Obstacles:
        """The conductors and the towers of ``load_conductors``'s answer."""
        return Obstacles(
            tuple(o for o in obstacles if isinstance(o, Conductor)),
            tuple(o for o in obstacles if isinstance(o, Tower)),
        )

    @property
    def all(self) -> tuple[Obstacle, ...]:
        """Every obstacle: the conductors, then the towers (``load_conductors``'s order)."""
        return (*self.conductors, *self.towers)

    def names(self) -> tuple[str, ...]:
        """The conductors' names, in file order."""
        return tuple(c.name for c in self.conductors)

    def conductor(self, name: str) -> Conductor | None:
        """The conductor called ``name``, or None."""
        return next((c for c in self.conductors if c.name == name), None)

    def nearest(self, pos_ned_m: Vec3, *, skip: str | None = None) -> Nearest:
        """The obstacle nearest a point; ``skip`` leaves out the conductor the robot is on."""
        best = Nearest(math.inf, "", "", pos_ned_m)
        for ob in self.all:
            if ob.name != skip and (d := ob.distance_m(pos_ned_m)) < best.distance_m:
                best = Nearest(d, ob.name, _kind(ob), pos_ned_m)
        return best

    def nearest_to_polyline(
        self, points_ned_m: Sequence[Vec3], *, skip: str | None = None
    ) -> Nearest:
        """The obstacle nearest a polyline of at least 2 points, ``skip`` as ``nearest``.

        Ties keep the first pair found, in polyline order then obstacle order, like
        ``guidance.conductors.path_clearance``.
        """
        best = Nearest(math.inf, "", "", points_ned_m[0])
        for a, b in itertools.pairwise(points_ned_m):
            for ob in self.all:
                if ob.name == skip:
                    continue
                d, on_path = ob.segment_distance_m(a, b)
                if d < best.distance_m:
                    best = Nearest(d, ob.name, _kind(ob), on_path)
        return best

    def tower_distance(self, pos_ned_m: Vec3) -> Nearest:
        """The tower nearest a point (``inf`` without towers)."""
        return Obstacles((), self.towers).nearest(pos_ned_m)

    def highest_near(self, a_ned_m: Vec3, b_ned_m: Vec3, band_m: float) -> float:
        """The down of the highest obstacle point within ``band_m`` of the ground track a-b.

        Horizontal distances only: the track is a-b seen from above. Conductors are looked at
        every ``_TRACK_STEP_M`` of arc length (a point counts within ``band_m`` plus that
        step, so none is missed between two looks); a tower counts with its top when its
        footprint does. ``inf`` when nothing is that near.
        """
        a2, b2 = (a_ned_m[0], a_ned_m[1], 0.0), (b_ned_m[0], b_ned_m[1], 0.0)
        top = math.inf
        for c in self.conductors:
            n = max(1, math.ceil(c.length_m / _TRACK_STEP_M))
            for k in range(n + 1):
                x = point_along(c, c.length_m * k / n)[0]
                if x[2] < top:
                    d, _, _ = segment_distance(a2, b2, (x[0], x[1], 0.0), (x[0], x[1], 0.0))
                    if d <= band_m + _TRACK_STEP_M:
                        top = x[2]
        for t in self.towers:
            if _footprint_distance_m(a_ned_m, b_ned_m, t) <= band_m:
                top = min(top, t.box_ned_m[0][2])
        return top


def _kind(ob: Obstacle) -> str:
    return "tower" if isinstance(ob, Tower) else "conductor"


def _footprint_distance_m(a: Vec3, b: Vec3, tower: Tower) -> float:
    """Horizontal distance from the ground track a-b (its north and east) to a tower's footprint.

    0 when the track enters the footprint; else the least distance between the track and the
    footprint's four edges (exact: ``segment_distance`` in the plane down = 0).
    """
    (ln, le, _), (hn, he, _) = tower.box_ned_m
    a2, b2 = (a[0], a[1], 0.0), (b[0], b[1], 0.0)
    if ln <= a[0] <= hn and le <= a[1] <= he:
        return 0.0
    corners = [(ln, le, 0.0), (hn, le, 0.0), (hn, he, 0.0), (ln, he, 0.0)]
    return min(segment_distance(a2, b2, corners[k], corners[(k + 1) % 4])[0] for k in range(4))


# --------------------------------------------------------------------------------------------
# loading a mission


def load_mission(file: str | Path, *, tower_stop_m: float = _DEFAULT_STOP_M) -> Mission:
    """Read and validate a mission file, its conductor file and the path files of its legs.

    Parameters
    ----------
    file:
        The mission file; ``conductors`` and the legs' ``path`` are relative to its folder.
    tower_stop_m:
        The stop distance: a walk keeps at least this far from every tower (m); the command
        line passes ``safety.min_clearance_m`` (the default is its default).

    Raises
    ------
    ConfigError
        Naming the file and the key: unreadable file, bad TOML, a schema violation, a leg that
        cannot follow the one before, a distance off the conductor, a walk past a tower. An
        invalid conductor or path file is named as itself.
    """
    src = str(file)
    return parse_mission(read_toml(file), src, Path(file).parent, tower_stop_m=tower_stop_m)


def parse_mission(
    data: dict[str, Any], src: str, base_dir: Path, *, tower_stop_m: float = _DEFAULT_STOP_M
) -> Mission:
    """Validate a parsed mission document (see ``load_mission``).

    Parameters
    ----------
    data:
        The TOML document as a dict.
    src:
        Where it came from (a file name), used in error messages.
    base_dir:
        The folder its file names are relative to.
    tower_stop_m:
        The stop distance of walks before a tower (m).
    """
    f = convert(data, _MissionFile, src)
    cond_file = _named_file(src, "conductors", base_dir / f.conductors)
    obstacles = Obstacles.of(load_conductors(cond_file))
    raw_legs: list[Any] = data["leg"]
    legs = tuple(_legs(f, raw_legs, src, base_dir, obstacles, tower_stop_m))
    return Mission(
        name=Path(src).stem if f.name is None else f.name,
        source=src,
        conductors_file=f.conductors,
        obstacles=obstacles,
        speed_m_s=f.speed_m_s,
        start_ned_m=f.start_ned_m if f.start_ned_m is not None else (0.0, 0.0, 0.0),
        legs=legs,
    )


def _legs(
    f: _MissionFile,
    raw: list[Any],
    src: str,
    base_dir: Path,
    obstacles: Obstacles,
    tower_stop_m: float,
) -> Iterator[Leg]:
    """The legs, each checked against where the one before left the robot."""
    on: tuple[str, float] | None = None  # (conductor, at_m) while on a line
    where = "on the ground (at the start)"
    for i, (leg, table) in enumerate(zip(f.leg, raw, strict=True), start=1):
        key = f"leg[{i}]"
        allowed, needed = _LEG_KEYS[leg.kind]
        for name in table:
            if name != "kind" and name not in allowed:
                raise ConfigError(
                    src,
                    f"{key}.{name}",
                    f"not a key of a {leg.kind} leg (it takes {', '.join(('kind', *allowed))})",
                )
        for name in needed:
            if name not in table:
                raise ConfigError(
                    src, f"{key}.{name}", f"missing: a {leg.kind} leg needs {' and '.join(needed)}"
                )
        if leg.kind in ("land_on_line", "fly") and on is not None:
            raise ConfigError(
                src,
                key,
                f"{leg.kind} must start from the ground or the air (the start, or after "
                f"lift_off or fly), but the robot is {where}: lift off first",
            )
        if leg.kind in ("walk", "lift_off") and on is None:
            raise ConfigError(
                src,
                key,
                f"{leg.kind} must follow a landing (land_on_line) or a walk on a conductor, "
                f"but the robot is {where}",
            )
        if leg.kind == "land_on_line":
            assert leg.conductor is not None and leg.at_m is not None
            c = obstacles.conductor(leg.conductor)
            if c is None:
                raise ConfigError(
                    src,
                    f"{key}.conductor",
                    f'no conductor "{leg.conductor}" in {f.conductors} '
                    f"(has {', '.join(obstacles.names())})",
                )
            _on_conductor(src, f"{key}.at_m", c, leg.at_m)
            on = (leg.conductor, leg.at_m)
            where = f"on conductor {leg.conductor} at {leg.at_m:g} m (after {key})"
            yield LandOnLine(key, leg.conductor, leg.at_m, leg.speed_m_s)
        elif leg.kind == "walk":
            assert on is not None and leg.to_m is not None
            c = obstacles.conductor(on[0])
            assert c is not None
            _on_conductor(src, f"{key}.to_m", c, leg.to_m)
            if abs(leg.to_m - on[1]) < 1e-9:
                raise ConfigError(
                    src, f"{key}.to_m", f"{leg.to_m:g} is where the robot already is (walk nowhere)"
                )
            _walk_clear_of_towers(src, key, obstacles, c, on[1], leg.to_m, tower_stop_m)
            yield Walk(key, on[0], on[1], leg.to_m, leg.speed_m_s)
            on = (on[0], leg.to_m)
            where = f"on conductor {on[0]} at {leg.to_m:g} m (after {key})"
        elif leg.kind == "lift_off":
            assert on is not None
            yield LiftOff(key, on[0], on[1], leg.speed_m_s)
            on = None
            where = f"in the air (after {key})"
        else:
            assert leg.path is not None
            path_file = _named_file(src, f"{key}.path", base_dir / leg.path)
            yield Fly(key, leg.path, load_any_path(path_file), leg.speed_m_s)
            where = f"in the air (after {key})"


def _named_file(src: str, key: str, file: Path) -> Path:
    """``file``, which the mission names at ``key``: refused before it is read if it is missing."""
    if not file.is_file():
        raise ConfigError(src, key, f"no such file: {file}")
    return file


def _on_conductor(src: str, key: str, c: Conductor, at_m: float) -> None:
    """Refuse a distance along ``c`` beyond its end."""
    length = c.length_m
    if at_m > length + 1e-9:
        raise ConfigError(
            src, key, f"{at_m:g} is beyond the end of conductor {c.name} ({length:.2f} m long)"
        )


def _walk_clear_of_towers(
    src: str,
    key: str,
    obstacles: Obstacles,
    c: Conductor,
    from_m: float,
    to_m: float,
    stop_m: float,
) -> None:
    """Refuse a walk that comes closer than ``stop_m`` to a tower.

    Walked every ``_WALK_STEP_M`` from ``from_m``: once the robot has been at least ``stop_m``
    from every tower (at once, unless it landed closer), every later point must be too. The
    message says where the walk must stop instead.
    """
    if not obstacles.towers:
        return
    step = _WALK_STEP_M if to_m > from_m else -_WALK_STEP_M
    n = max(1, math.ceil(abs(to_m - from_m) / _WALK_STEP_M))
    clear = False
    last_ok = from_m
    for k in range(n + 1):
        at = to_m if k == n else from_m + k * step
        near = obstacles.tower_distance(point_along(c, at)[0])
        if near.distance_m >= stop_m:
            clear, last_ok = True, at
        elif clear:
            raise ConfigError(
                src,
                f"{key}.to_m",
                f"{to_m:g} is past the stop before tower {near.name}: a walk stops "
                f"{stop_m:g} m (safety.min_clearance_m) from a tower, here at "
                f"{last_ok:.2f} m at most",
            )
