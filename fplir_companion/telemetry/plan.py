"""The ``plan`` payload: what a vehicle flies through, for a ground station to draw.

The vehicle answers it on the queryable ``fplir/<vehicle_id>/plan`` (``Telemetry.set_plan``):
the path's waypoints with their labels, every conductor as points to draw (a catenary sampled
along its arc) and as its definition (so that a ground station computes the exact clearance
with ``guidance.conductors``), and every tower. Local NED metres, like every payload::

    {"t_s", "vehicle_id",
     "path": {"name", "waypoints_ned_m": [[n, e, d], ...], "labels": ["start", "a", ..., "end"],
              "corner_angles_deg": [...], "hold_s": [...]},
     "conductors": [{"name", "points_ned_m": [...], "attachments_ned_m": [...], "sag_m"}],
     "towers": [{"name", "base_ned_m", "size_m"}]}

Corners are lettered a, b, c ... in path order, as in the figures; the first waypoint is
``start`` and the last ``end``. Pure: time is an argument.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

from fplir_companion.guidance.conductors import Conductor, Obstacle, Tower, point_along
from fplir_companion.guidance.path import WaypointPath, corner_letter
from fplir_companion.guidance.vec import Vec3

#: Largest distance between two drawn points of a catenary, along its arc (m).
CATENARY_STEP_M = 0.5
#: Fewest points a catenary is drawn with, however short.
CATENARY_MIN_POINTS = 16


def waypoint_labels(n_waypoints: int) -> list[str]:
    """``start``, then a, b, c ... for the corners, then ``end``."""
    inner = [corner_letter(i) for i in range(1, n_waypoints - 1)]
    return ["start", *inner, "end"]


def conductor_points(conductor: Conductor, step_m: float = CATENARY_STEP_M) -> list[Vec3]:
    """Points to draw ``conductor`` with: a polyline's own points, or its catenary sampled at
    equal arc lengths, at most ``step_m`` apart and at least ``CATENARY_MIN_POINTS``."""
    if not conductor.is_catenary:
        return list(conductor.points_ned_m)
    length = conductor.length_m
    n = max(CATENARY_MIN_POINTS, math.ceil(length / step_m) + 1)
    return [point_along(conductor, length * i / (n - 1))[0] for i in range(n)]


def plan_payload(
    path: WaypointPath, obstacles: Sequence[Obstacle], vehicle_id: str, t_s: float
) -> dict[str, Any]:
    """The ``plan`` payload of ``path`` among ``obstacles`` (conductors and towers), at
    vehicle time ``t_s`` (s). Obstacles of another kind are left out."""
    conductors = []
    towers = []
    for ob in obstacles:
        if isinstance(ob, Conductor):
            conductors.append(
                {
                    "name": ob.name,
                    "points_ned_m": [list(p) for p in conductor_points(ob)],
                    "attachments_ned_m": [list(p) for p in ob.points_ned_m],
                    "sag_m": ob.sag_m,
                }
            )
        elif isinstance(ob, Tower):
            towers.append(
                {"name": ob.name, "base_ned_m": list(ob.base_ned_m), "size_m": list(ob.size_m)}
            )
    wps = path.waypoints_ned_m
    return {
        "t_s": t_s,
        "vehicle_id": vehicle_id,
        "path": {
            "name": path.name,
            "waypoints_ned_m": [list(p) for p in wps],
            "labels": waypoint_labels(len(wps)),
            "corner_angles_deg": [math.degrees(a) for a in path.corner_angles_rad],
            "hold_s": list(path.hold_s),
        },
        "conductors": conductors,
        "towers": towers,
    }


def _vec3(x: Any) -> Vec3 | None:
    if not (isinstance(x, list | tuple) and len(x) == 3):
        return None
    if not all(isinstance(v, int | float) and not isinstance(v, bool) for v in x):
        return None
    a, b, c = (float(v) for v in x)
    return (a, b, c) if math.isfinite(a) and math.isfinite(b) and math.isfinite(c) else None


def _points(x: Any) -> list[Vec3]:
    if not isinstance(x, list):
        return []
    pts = [_vec3(p) for p in x]
    return [p for p in pts if p is not None]


def plan_obstacles(plan: Mapping[str, Any]) -> tuple[Obstacle, ...]:
    """The conductors and towers of a ``plan`` payload as ``guidance.conductors`` objects.

    An entry that does not make a valid obstacle is left out: a ground station draws what it
    can of a plan it did not write.
    """
    out: list[Obstacle] = []
    for c in plan.get("conductors") or []:
        if not isinstance(c, Mapping):
            continue
        pts = _points(c.get("attachments_ned_m")) or _points(c.get("points_ned_m"))
        sag = c.get("sag_m", 0.0)
        try:
            out.append(
                Conductor(
                    str(c.get("name") or "conductor"),
                    tuple(pts),
                    float(sag) if isinstance(sag, int | float) else 0.0,
                )
            )
        except ValueError:
            continue
    for t in plan.get("towers") or []:
        if not isinstance(t, Mapping):
            continue
        base, size = _vec3(t.get("base_ned_m")), _vec3(t.get("size_m"))
        if base is None or size is None:
            continue
        try:
            out.append(Tower(str(t.get("name") or "tower"), base, size))
        except ValueError:
            continue
    return tuple(out)


def plan_waypoints(plan: Mapping[str, Any]) -> list[Vec3]:
    """The path's waypoints of a ``plan`` payload (local NED m); ``[]`` without a path."""
    path = plan.get("path")
    return _points(path.get("waypoints_ned_m")) if isinstance(path, Mapping) else []
