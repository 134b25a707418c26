"""Waypoint paths: straight segments between 3-D waypoints, with the geometry guidance needs.

A path is P_1..P_n in local NED metres joined by straight segments (Guo et al. 2023, Sec. 3.1).
Everything a guidance step needs per segment is computed once here, so a step is O(1) in the
number of waypoints: unit direction, length, the path frame (u along, l lateral, w normal) and
the corner angle θ_i at each inner waypoint.

The path frame of a segment with unit direction u:
- l is horizontal and to the right of u (for u = north, l = east);
- w = u × l (for a level segment, w = down).
A vertical segment (a pure climb, how the robot rises to a line) has no horizontal direction of
its own; its l is borrowed from the nearest segment that has one (east when none has), so the
frame is defined everywhere and guidance has no singularity on a climb.

A path also carries what its file says about the mission around the geometry: a timed hold at
any waypoint (``hold_s``, the QGroundControl NAV_LOITER_TIME), the take-off height and what to
do at the end (``on_done``). The law never looks at them; the mission state machine flies a
path with holds as consecutive pieces (``split_at_holds``), each ending exactly on its hold
waypoint, and holds there.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field
from typing import Literal

from fplir_companion.errors import GuidanceError
from fplir_companion.guidance.vec import Vec3, cross, dist, dot, is_finite, norm, sub

#: Below this horizontal length fraction a segment counts as vertical (its own l is undefined).
_VERTICAL_EPS = 1e-6

#: What the vehicle does once the path is complete: hold (loiter) or land.
OnDone = Literal["hold", "land"]
ON_DONE_CHOICES: tuple[OnDone, ...] = ("hold", "land")


def corner_letter(index: int) -> str:
    """The letter of corner ``index`` (1-based, waypoint ``index`` being the corner): 1 → a,
    26 → z, 27 → aa; the names the figures, the 3-D view and the tables give the corners."""
    letters = ""
    n = index
    while n > 0:
        n, r = divmod(n - 1, 26)
        letters = chr(ord("a") + r) + letters
    return letters


@dataclass(frozen=True, slots=True)
class Segment:
    """One straight segment P_start -> P_end with its path frame.

    Attributes
    ----------
    start_ned_m, end_ned_m:
        End points, local NED (m).
    length_m:
        |P_end - P_start| (m), > 0.
    u, l, w:
        Path frame unit vectors in NED: along, lateral (right, horizontal), normal (u × l).
    yaw_rad:
        Horizontal heading of the segment (rad, from north, clockwise); a vertical segment takes
        the heading of its lateral axis' owner.
    """

    start_ned_m: Vec3
    end_ned_m: Vec3
    length_m: float
    u: Vec3
    l: Vec3
    w: Vec3
    yaw_rad: float


@dataclass(frozen=True, slots=True)
class WaypointPath:
    """A validated waypoint path with per-segment geometry.

    Attributes
    ----------
    name:
        Human name of the path (from the file).
    waypoints_ned_m:
        P_1..P_n, local NED (m); n >= 2, no two consecutive equal.
    speed_m_s:
        Cruise speed from the path file, or None.
    start_ned_m:
        Where the robot starts in simulation, or None (first waypoint).
    hold_s:
        Time to hold at each waypoint before going on (s, vehicle time), aligned with
        ``waypoints_ned_m``; every value finite and >= 0. Given as ``()`` (the default), it
        becomes all zeros, so a path without holds compares equal however it was built.
    takeoff_altitude_m:
        Take-off height the mission asks for (m above the take-off point), or None (the
        service decides; ``service.path_service``).
    on_done:
        ``hold`` or ``land`` once the path is complete, or None (the configuration decides).
    segments:
        ``n - 1`` segments; ``segments[i]`` runs from ``waypoints[i]`` to ``waypoints[i+1]``.
    corner_angles_rad:
        θ at every waypoint (rad): the angle between the two segments meeting there, π when the
        path goes straight through (paper Sec. 3.2.1). The first and last waypoints are π.
    """

    name: str
    waypoints_ned_m: tuple[Vec3, ...]
    speed_m_s: float | None = None
    start_ned_m: Vec3 | None = None
    hold_s: tuple[float, ...] = ()
    takeoff_altitude_m: float | None = None
    on_done: OnDone | None = None
    segments: tuple[Segment, ...] = field(init=False, repr=False)
    corner_angles_rad: tuple[float, ...] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        wps = self.waypoints_ned_m
        if len(wps) < 2:
            raise GuidanceError(f"path {self.name!r}: needs at least 2 waypoints, got {len(wps)}")
        for i, p in enumerate(wps):
            if not is_finite(p):
                raise GuidanceError(f"path {self.name!r}: waypoint {i + 1} is not finite: {p}")
        for i in range(len(wps) - 1):
            if dist(wps[i], wps[i + 1]) <= 1e-9:
                raise GuidanceError(
                    f"path {self.name!r}: waypoints {i + 1} and {i + 2} are the same point "
                    "(zero-length segment)"
                )
        holds = tuple(float(h) for h in self.hold_s) if self.hold_s else (0.0,) * len(wps)
        if len(holds) != len(wps):
            raise GuidanceError(
                f"path {self.name!r}: {len(holds)} hold times for {len(wps)} waypoints"
            )
        for i, h in enumerate(holds):
            if not (math.isfinite(h) and h >= 0.0):
                raise GuidanceError(
                    f"path {self.name!r}: hold at waypoint {i + 1} must be finite and >= 0, got {h}"
                )
        object.__setattr__(self, "hold_s", holds)
        alt = self.takeoff_altitude_m
        if alt is not None and not (math.isfinite(alt) and alt > 0.0):
            raise GuidanceError(
                f"path {self.name!r}: take-off height must be finite and > 0, got {alt}"
            )
        if self.on_done is not None and self.on_done not in ON_DONE_CHOICES:
            raise GuidanceError(
                f"path {self.name!r}: on_done must be one of {', '.join(ON_DONE_CHOICES)}, "
                f"got {self.on_done!r}"
            )
        object.__setattr__(self, "segments", _segments(wps))
        object.__setattr__(self, "corner_angles_rad", _corner_angles(self.segments))

    @property
    def length_m(self) -> float:
        """Total length of the polyline (m)."""
        return sum(s.length_m for s in self.segments)


@dataclass(frozen=True, slots=True)
class PathPiece:
    """One piece of a path split at its hold waypoints (``split_at_holds``).

    Attributes
    ----------
    first_waypoint:
        Index in the whole path of the piece's first waypoint; the piece's segment k is the
        path's segment ``first_waypoint + k``.
    path:
        The piece: the path's waypoints ``first_waypoint`` to its last hold waypoint (or the
        path's end), with their holds, the path's name and speed.
    """

    first_waypoint: int
    path: WaypointPath

    @property
    def last_waypoint(self) -> int:
        """Index in the whole path of the piece's last waypoint."""
        return self.first_waypoint + len(self.path.waypoints_ned_m) - 1


def split_at_holds(path: WaypointPath) -> tuple[PathPiece, ...]:
    """The path cut at every inner waypoint with a hold: consecutive pieces, flown in turn.

    Why: guidance rounds an inner waypoint (a corner arc, an acceptance circle) and reaches
    only a path's last waypoint exactly (its end radius, slowing to a crawl). A hold waypoint
    must be reached, not cut: as the last waypoint of its piece it is. A path without holds is
    one piece, the path itself.
    """
    wps = path.waypoints_ned_m
    cuts = [i for i in range(1, len(wps) - 1) if path.hold_s[i] > 0.0]
    if not cuts:
        return (PathPiece(0, path),)
    bounds = [0, *cuts, len(wps) - 1]
    return tuple(
        PathPiece(
            a,
            WaypointPath(
                path.name,
                wps[a : b + 1],
                path.speed_m_s,
                path.start_ned_m if a == 0 else None,
                path.hold_s[a : b + 1],
            ),
        )
        for a, b in itertools.pairwise(bounds)
    )


def corner_angle_rad(u_in: Vec3, u_out: Vec3) -> float:
    """Angle θ at a waypoint between the incoming and outgoing segments (rad).

    θ is the angle between the vectors P_i -> P_{i-1} and P_i -> P_{i+1}: π when the path goes
    straight through, π/2 for a right angle, → 0 for a hairpin. Works in 3-D.

    Parameters
    ----------
    u_in:
        Unit direction of the incoming segment (towards P_i).
    u_out:
        Unit direction of the outgoing segment (away from P_i).
    """
    c = -dot(u_in, u_out)
    return math.acos(max(-1.0, min(1.0, c)))


def _segments(wps: tuple[Vec3, ...]) -> tuple[Segment, ...]:
    raw: list[tuple[Vec3, Vec3, float, Vec3]] = []
    for a, b in itertools.pairwise(wps):
        d = sub(b, a)
        length = norm(d)
        raw.append((a, b, length, (d[0] / length, d[1] / length, d[2] / length)))
    # Lateral axis: horizontal right of u; vertical segments borrow the nearest owner's heading.
    headings: list[float | None] = []
    for _, _, _, u in raw:
        h = math.hypot(u[0], u[1])
        headings.append(math.atan2(u[1], u[0]) if h > _VERTICAL_EPS else None)
    resolved: list[float] = []
    for i in range(len(raw)):
        found: float | None = None
        for off in range(len(raw)):
            for j in (i + off, i - off):
                if 0 <= j < len(raw) and headings[j] is not None:
                    found = headings[j]
                    break
            if found is not None:
                break
        resolved.append(found if found is not None else 0.0)
    segs = []
    for (a, b, length, u), yaw in zip(raw, resolved, strict=True):
        h = math.hypot(u[0], u[1])
        if h > _VERTICAL_EPS:
            lat: Vec3 = (-u[1] / h, u[0] / h, 0.0)
        else:
            lat = (-math.sin(yaw), math.cos(yaw), 0.0)
        w = cross(u, lat)
        wn = norm(w)
        segs.append(Segment(a, b, length, u, lat, (w[0] / wn, w[1] / wn, w[2] / wn), yaw))
    return tuple(segs)


def _corner_angles(segs: tuple[Segment, ...]) -> tuple[float, ...]:
    inner = [corner_angle_rad(segs[i].u, segs[i + 1].u) for i in range(len(segs) - 1)]
    return (math.pi, *inner, math.pi)


def project(seg: Segment, pos_ned_m: Vec3) -> float:
    """Along-track coordinate of the projection P' of a point on the segment's line (m).

    0 at the segment start, ``length_m`` at its end; not clamped.
    """
    return dot(sub(pos_ned_m, seg.start_ned_m), seg.u)


def distance_to_segment_m(seg: Segment, pos_ned_m: Vec3) -> float:
    """Distance from a point to the closed segment (m)."""
    t = min(max(project(seg, pos_ned_m), 0.0), seg.length_m)
    s = seg.start_ned_m
    u = seg.u
    return dist(pos_ned_m, (s[0] + t * u[0], s[1] + t * u[1], s[2] + t * u[2]))


def nearest_segment(path: WaypointPath, pos_ned_m: Vec3) -> int:
    """Index of the segment nearest a point (ties: the later segment, i.e. further along).

    Used when guidance takes over mid-path; O(n), called once per hand-over, not per step.
    """
    best_i = 0
    best_d = math.inf
    for i, seg in enumerate(path.segments):
        d = distance_to_segment_m(seg, pos_ned_m)
        if d <= best_d + 1e-9:
            best_i, best_d = i, d
    return best_i


def distance_to_path_m(path: WaypointPath, pos_ned_m: Vec3) -> float:
    """Following error e: distance from a point to the nearest point of the polyline (m)."""
    return min(distance_to_segment_m(seg, pos_ned_m) for seg in path.segments)


@dataclass(frozen=True, slots=True)
class PathPoint:
    """The point of a path nearest a position: its segment, where on it, and how far (m)."""

    segment: int
    along_m: float
    point_ned_m: Vec3
    distance_m: float


def closest_point(path: WaypointPath, pos_ned_m: Vec3) -> PathPoint:
    """The nearest point of the polyline to a position (ties: further along the path).

    O(n); used once per hand-over (the join target), not per step.
    """
    best = PathPoint(0, 0.0, path.waypoints_ned_m[0], math.inf)
    for i, seg in enumerate(path.segments):
        t = min(max(project(seg, pos_ned_m), 0.0), seg.length_m)
        s, u = seg.start_ned_m, seg.u
        q = (s[0] + t * u[0], s[1] + t * u[1], s[2] + t * u[2])
        d = dist(pos_ned_m, q)
        if d <= best.distance_m + 1e-9:
            best = PathPoint(i, t, q, d)
    return best
