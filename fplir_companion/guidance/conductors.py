"""Conductors as 3-D polylines, and the clearance of the robot and of a path to them.

A conductor (a phase wire, an earth wire) is a polyline in local NED metres: enough points to
follow its sag between towers. Clearance is the Euclidean distance to the nearest point of any
conductor, the quantity the ``min_clearance_m`` safety rule is about.

- ``clearance_m``: from one position; O(total conductor segments) with plain floats, cheap
  enough for every telemetry sample.
- ``path_clearance``: the exact minimum distance between the path polyline and the conductors,
  so a path can be refused before it is flown (``fplir-companion check --conductors``).

The segment-segment distance is exact (up to rounding), by the convexity argument in
``segment_distance``, not by sampling.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass, field

from fplir_companion.errors import GuidanceError
from fplir_companion.guidance.path import WaypointPath
from fplir_companion.guidance.vec import Vec3, add_scaled, dist, dot, is_finite, sub

#: Below this, 1 - cos² of the angle between two segments counts as parallel (no unique
#: closest pair inside; the boundary candidates cover that case exactly).
_PARALLEL_EPS = 1e-12


@dataclass(frozen=True, slots=True)
class Conductor:
    """One conductor: a named polyline, local NED (m).

    Attributes
    ----------
    name:
        What the operator calls it (``phase-A``); reported with a clearance.
    points_ned_m:
        At least 2 points, local NED (m). Repeated points are harmless (a zero-length piece
        is a point).
    """

    name: str
    points_ned_m: tuple[Vec3, ...]
    # (start, end, start -> end, |start -> end|²) per segment, computed once for the hot path.
    _segments: tuple[tuple[Vec3, Vec3, Vec3, float], ...] = field(
        init=False, repr=False, compare=False
    )

    def __post_init__(self) -> None:
        if not self.name:
            raise GuidanceError("conductor: needs a name")
        pts = self.points_ned_m
        if len(pts) < 2:
            raise GuidanceError(f"conductor {self.name!r}: needs at least 2 points, got {len(pts)}")
        for i, p in enumerate(pts):
            if not is_finite(p):
                raise GuidanceError(f"conductor {self.name!r}: point {i + 1} is not finite: {p}")
        segs = []
        for a, b in itertools.pairwise(pts):
            d = sub(b, a)
            segs.append((a, b, d, dot(d, d)))
        object.__setattr__(self, "_segments", tuple(segs))


def closest_on_segment(a: Vec3, b: Vec3, p: Vec3) -> Vec3:
    """The point of the closed segment a-b nearest p (a when a = b)."""
    d = sub(b, a)
    dd = dot(d, d)
    t = 0.0 if dd == 0.0 else min(max(dot(sub(p, a), d) / dd, 0.0), 1.0)
    return add_scaled(a, d, t)


def segment_distance(p0: Vec3, p1: Vec3, q0: Vec3, q1: Vec3) -> tuple[float, Vec3, Vec3]:
    """Exact distance between the closed 3-D segments p0-p1 and q0-q1.

    |p(s) - q(t)|² with p(s) = p0 + s(p1 - p0), q(t) = q0 + t(q1 - q0) is a convex quadratic
    on the square [0, 1]². Its minimum is either the stationary point, when that lies inside
    the square, or on one of the four edges; each edge is an end point against the other
    segment, a point-segment distance. Taking the least of these five candidates is exact for
    skew, parallel, intersecting and degenerate (point) segments alike, without the case
    analysis of clamping schemes. Within a microradian of parallel the stationary point is
    ill-conditioned and left out: the result is then exact to about a micrometre per metre of
    segment length, far below any clearance that matters.

    Parameters
    ----------
    p0, p1:
        End points of the first segment (m, any frame; NED here).
    q0, q1:
        End points of the second segment (m, same frame).

    Returns
    -------
    tuple
        (distance m, the nearest point on p0-p1, the nearest point on q0-q1). When the
        minimum is not unique (parallel overlap), one minimising pair.
    """
    d1 = sub(p1, p0)
    d2 = sub(q1, q0)
    r = sub(p0, q0)
    a = dot(d1, d1)
    e = dot(d2, d2)
    b = dot(d1, d2)
    c = dot(d1, r)
    f = dot(d2, r)
    cands: list[tuple[Vec3, Vec3]] = [
        (p0, closest_on_segment(q0, q1, p0)),
        (p1, closest_on_segment(q0, q1, p1)),
        (closest_on_segment(p0, p1, q0), q0),
        (closest_on_segment(p0, p1, q1), q1),
    ]
    denom = a * e - b * b
    if denom > _PARALLEL_EPS * a * e:
        # Stationary point: d/ds = c + a·s - b·t = 0 and d/dt = f + b·s - e·t = 0.
        s = (b * f - c * e) / denom
        t = (a * f - b * c) / denom
        if 0.0 < s < 1.0 and 0.0 < t < 1.0:
            cands.append((add_scaled(p0, d1, s), add_scaled(q0, d2, t)))
    best_d = math.inf
    best = cands[0]
    for pp, qq in cands:
        dd = dist(pp, qq)
        if dd < best_d:
            best_d, best = dd, (pp, qq)
    return best_d, best[0], best[1]


def clearance_m(conductors: Sequence[Conductor], pos_ned_m: Vec3) -> tuple[float, str]:
    """Distance from a position to the nearest conductor.

    Parameters
    ----------
    conductors:
        The conductors (local NED m).
    pos_ned_m:
        The position, local NED (m).

    Returns
    -------
    tuple
        (distance m, name of the nearest conductor); ``(inf, "")`` without conductors.
    """
    best_sq = math.inf
    best_name = ""
    px, py, pz = pos_ned_m
    for cond in conductors:
        for (ax, ay, az), _, (dx, dy, dz), dd in cond._segments:
            wx, wy, wz = px - ax, py - ay, pz - az
            t = 0.0 if dd == 0.0 else min(max((wx * dx + wy * dy + wz * dz) / dd, 0.0), 1.0)
            ex, ey, ez = wx - t * dx, wy - t * dy, wz - t * dz
            sq = ex * ex + ey * ey + ez * ez
            if sq < best_sq:
                best_sq, best_name = sq, cond.name
    return math.sqrt(best_sq), best_name


def path_clearance(path: WaypointPath, conductors: Sequence[Conductor]) -> tuple[float, str, Vec3]:
    """Exact minimum distance between the path polyline and the conductors.

    Parameters
    ----------
    path:
        The waypoint path (local NED m).
    conductors:
        The conductors (local NED m).

    Returns
    -------
    tuple
        (distance m, name of the nearest conductor, the point of the path where it is
        reached, local NED m). ``(inf, "", first waypoint)`` without conductors. Ties keep the
        first pair found, in path order then conductor order.
    """
    best_d = math.inf
    best_name = ""
    best_where = path.waypoints_ned_m[0]
    for seg in path.segments:
        for cond in conductors:
            for a, b, _, _ in cond._segments:
                dd, on_path, _ = segment_distance(seg.start_ned_m, seg.end_ned_m, a, b)
                if dd < best_d:
                    best_d, best_name, best_where = dd, cond.name, on_path
    return best_d, best_name, best_where
