"""The work-cycle planner: a mission's legs as flights, landings, walks and lift-offs.

Pure: it takes the parsed mission (``files.missionfile``), the limits, and returns the planned
steps; no file is read or written here (``fplir-companion plan`` does that).

The rule of a planned flight (the ``land_on_line`` legs; ``fly`` legs are flown as written):

1. The landing point L is ``at_m`` along the conductor, with unit tangent t. The hover point is
   H = L raised by ``hover_height_m`` = ``safety.min_clearance_m`` + ``hover_margin_m``
   (0.5 m), straight up. H must keep ``min_clearance_m`` from every conductor and tower
   (the one landed on too: on a sloping conductor H is ``hover_height_m`` · cos(slope) from
   it), and the vertical descent H → L from every other one.
2. The flight ends with a lead-in: ``lead_in_m`` (2 m) along the conductor, from
   P = H ∓ lead_in_m · t to H, so it ends at H moving (and facing) along the conductor.
3. Before that it climbs vertically from where the robot is (A) to a crossing altitude, flies
   straight and level to above P, and descends vertically to P. The crossing altitude is the
   lowest one at or above both A and P that passes ``hover_height_m`` above the top of every
   obstacle within ``hover_height_m`` (horizontally) of the straight ground track from A to
   P: every level point is then at least that far from every obstacle. A climb or descent
   that would be shorter than ``min_vertical_m`` (0.5 m) is made that long by raising the
   level flight (a few centimetres' step is no manoeuvre worth two corners, and lowering the
   level flight instead would break the rule); pieces that go straight on are merged, so a
   crossing at the height of both ends is one straight segment.
4. Candidates: both lead-in directions, each at that altitude and raised so that both the
   climb and the descent are at least ``min_vertical_m`` long. A candidate is safe when

   - its polyline keeps ``min_clearance_m`` from every conductor and tower (the exact
     distances of ``guidance.conductors``), and still does after its corner arcs cut the
     corners (polyline clearance minus the largest cut r (1 - sin(θ/2)): the distance to an
     obstacle changes by at most the distance moved);
   - every corner is flown as the guidance sizes it at the leg's speed: its fillet of radius
     max(V_c²/a_lat, t_arc · V_c / β) (``guidance.fillet``) is not shrunk to fit its
     segments, and its v²/R (``guidance.limits.corner_demands``, what ``check`` refuses) is
     within ``safety.max_accel_m_s2``, where the service clips every setpoint. Without
     fillets the acceptance circle must fit its segments instead; a corner that turns
     straight back is never safe.
5. Among the safe candidates: when the next leg is a walk, those that land facing the way
   it walks first; then the shortest, counting each corner as 1 m per radian of turn. None
   safe: the leg has no safe route (``ConfigError`` naming the leg, and why, for the
   candidate that came closest).

Yaw: the guidance yaws to the heading of the segment it flies; a vertical segment takes the
heading of the nearest segment that has one, the next one first (``guidance.path``). So the
climb at A already faces the way of the level flight, the vertical descent to P turns to the
conductor's heading (it borrows from the lead-in after it), and the lead-in ends at H facing
along the conductor; at the end of the path the service holds the last segment's heading,
so the landing starts aligned.

``lift_off`` rises vertically from L to the same hover height (checked like a landing); the
next flight starts there. ``walk`` follows the conductor; it must keep ``min_clearance_m``
from every other conductor and every tower (the mission file has already stopped it short of
towers).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Literal

from fplir_companion.errors import ConfigError
from fplir_companion.files.missionfile import (
    Fly,
    LandOnLine,
    LiftOff,
    Mission,
    Nearest,
    Obstacles,
    Walk,
)
from fplir_companion.guidance.conductors import point_along
from fplir_companion.guidance.fillet import fillet_radius_m
from fplir_companion.guidance.law import acceptance_radius_m
from fplir_companion.guidance.limits import corner_demands
from fplir_companion.guidance.params import GuidanceParams
from fplir_companion.guidance.path import WaypointPath
from fplir_companion.guidance.vec import Vec3, add_scaled, dist

#: Cost of turning, in metres of route per radian of corner (step 5 of the rule).
CORNER_COST_M_PER_RAD = 1.0
#: Points closer than this are one point; corners straighter than this (rad from π) go.
_SAME_M = 1e-6
_STRAIGHT_RAD = 1e-6
#: A corner angle below this (rad) turns back on itself: no arc can round it.
_REVERSAL_RAD = 1e-3
#: A walk's stretch of conductor is checked every this many metres.
_WALK_STEP_M = 0.1
#: A fly leg whose path starts farther than this from the robot gets a straight join to it (m).
_JOIN_GAP_M = 0.01


@dataclass(frozen=True, slots=True)
class PlanLimits:
    """What the planner keeps to.

    Attributes
    ----------
    min_clearance_m:
        ``safety.min_clearance_m``: the least distance of a flight to any conductor or tower.
    guidance:
        The parameters the service flies with (their speed is replaced by each leg's).
    default_speed_m_s:
        The speed of a leg when neither it nor the mission gives one (``guidance.speed_m_s``).
    max_speed_m_s:
        ``safety.max_speed_m_s``: no leg may be faster.
    max_accel_m_s2:
        ``safety.max_accel_m_s2``: no corner arc may need more (the service clips to it).
    hover_margin_m:
        The hover height above the landing point is ``min_clearance_m`` plus this (m).
    lead_in_m:
        Length of the last segment of a flight, along the conductor to the hover point (m).
    min_vertical_m:
        The shortest vertical climb or descent a route has, when it has one (m).
    """

    min_clearance_m: float
    guidance: GuidanceParams
    default_speed_m_s: float
    max_speed_m_s: float
    max_accel_m_s2: float
    hover_margin_m: float = 0.5
    lead_in_m: float = 2.0
    min_vertical_m: float = 0.5

    @property
    def hover_height_m(self) -> float:
        """Height of the hover point above the landing point (m)."""
        return self.min_clearance_m + self.hover_margin_m


FlightKind = Literal["approach", "crossing", "fly"]


@dataclass(frozen=True, slots=True)
class PlannedFlight:
    """A flight the guidance flies: an approach from the ground, a crossing, or a fly leg.

    Attributes
    ----------
    key, label:
        The mission leg it belongs to (``leg[4]``, ``land_on_line A2 at 5 m``).
    kind:
        ``approach`` (from the ground), ``crossing`` (from the air) or ``fly`` (as written).
    path:
        The waypoint path (its speed is the leg's).
    clearance:
        The nearest conductor or tower to the path polyline.
    flown_clearance_m:
        A lower bound of the clearance of the path as flown, its corners cut by their arcs (m).
    """

    key: str
    label: str
    kind: FlightKind
    path: WaypointPath
    clearance: Nearest
    flown_clearance_m: float

    @property
    def length_m(self) -> float:
        """Length of the path polyline (m)."""
        return self.path.length_m


def flight_stem(key: str, kind: FlightKind) -> str:
    """``leg4-crossing``: a planned flight's name without the mission's (and its file's stem)."""
    return f"{key.replace('[', '').replace(']', '')}-{kind}"


@dataclass(frozen=True, slots=True)
class PlannedLanding:
    """The vertical descent from the hover point onto the conductor (not flown yet).

    Attributes
    ----------
    key, label:
        The mission leg.
    conductor, at_m:
        Where it lands.
    hover_ned_m, landing_ned_m:
        Start and end of the descent, local NED (m).
    heading_rad:
        The heading it lands with: along the conductor, the way the lead-in flew (rad).
    clearance:
        The nearest other conductor or tower to the descent.
    speed_m_s:
        The leg's speed (m/s).
    """

    key: str
    label: str
    conductor: str
    at_m: float
    hover_ned_m: Vec3
    landing_ned_m: Vec3
    heading_rad: float
    clearance: Nearest
    speed_m_s: float


@dataclass(frozen=True, slots=True)
class PlannedWalk:
    """A walk along the conductor (not flown yet).

    Attributes
    ----------
    key, label:
        The mission leg.
    conductor, from_m, to_m:
        The conductor and the stretch of it (m of arc length).
    from_ned_m, to_ned_m:
        Its ends, local NED (m).
    clearance:
        The nearest other conductor or tower to the stretch.
    speed_m_s:
        The leg's speed (m/s).
    """

    key: str
    label: str
    conductor: str
    from_m: float
    to_m: float
    from_ned_m: Vec3
    to_ned_m: Vec3
    clearance: Nearest
    speed_m_s: float

    @property
    def length_m(self) -> float:
        """Distance walked along the conductor (m)."""
        return abs(self.to_m - self.from_m)


@dataclass(frozen=True, slots=True)
class PlannedLiftOff:
    """The vertical rise off the conductor to the hover height (not flown yet).

    Attributes
    ----------
    key, label:
        The mission leg.
    conductor, at_m:
        Where it lifts off.
    from_ned_m, to_ned_m:
        On the conductor and straight above it, local NED (m).
    clearance:
        The nearest other conductor or tower to the rise.
    speed_m_s:
        The leg's speed (m/s).
    """

    key: str
    label: str
    conductor: str
    at_m: float
    from_ned_m: Vec3
    to_ned_m: Vec3
    clearance: Nearest
    speed_m_s: float


PlannedStep = PlannedFlight | PlannedLanding | PlannedWalk | PlannedLiftOff


class _NoRoute(Exception):
    """A candidate, or a leg, is not safe: ``reason`` says why; ``clearance_m`` how close."""

    def __init__(self, reason: str, clearance_m: float = -math.inf) -> None:
        super().__init__(reason)
        self.reason = reason
        self.clearance_m = clearance_m


def plan_mission(mission: Mission, limits: PlanLimits) -> tuple[PlannedStep, ...]:
    """Plan every leg of a mission.

    A ``land_on_line`` leg gives a ``PlannedFlight`` and a ``PlannedLanding``; ``walk``,
    ``lift_off`` and ``fly`` one step each.

    Raises
    ------
    ConfigError
        Naming the mission file and the leg (``leg[4] (land_on_line A2 at 0.5 m)``): no safe
        route, or a leg faster than ``safety.max_speed_m_s``.
    """
    obstacles = mission.obstacles
    pos = mission.start_ned_m
    airborne = False
    out: list[PlannedStep] = []
    for i, leg in enumerate(mission.legs):
        speed = _speed(mission, leg, limits)
        try:
            if isinstance(leg, LandOnLine):
                nxt = mission.legs[i + 1] if i + 1 < len(mission.legs) else None
                prefer = 0
                if isinstance(nxt, Walk):
                    prefer = 1 if nxt.to_m > nxt.from_m else -1
                flight, landing = _land(
                    mission, leg, pos, airborne, speed, prefer, obstacles, limits
                )
                out += [flight, landing]
                pos = landing.landing_ned_m
            elif isinstance(leg, Walk):
                walk = _walk(leg, speed, obstacles, limits)
                out.append(walk)
                pos = walk.to_ned_m
            elif isinstance(leg, LiftOff):
                lift = _lift_off(leg, speed, obstacles, limits)
                out.append(lift)
                pos, airborne = lift.to_ned_m, True
            else:
                last = i == len(mission.legs) - 1
                flight = _fly(mission, leg, pos, speed, last, obstacles, limits)
                out.append(flight)
                pos, airborne = flight.path.waypoints_ned_m[-1], True
        except _NoRoute as exc:
            raise ConfigError(
                mission.source, f"{leg.key} ({leg.label})", f"no safe route: {exc.reason}"
            ) from None
    return tuple(out)


def _speed(mission: Mission, leg: LandOnLine | Walk | LiftOff | Fly, limits: PlanLimits) -> float:
    """The leg's speed: its own, the fly leg's path file's, the mission's, the default."""
    if leg.speed_m_s is not None:
        v, key = leg.speed_m_s, f"{leg.key}.speed_m_s"
    elif isinstance(leg, Fly) and leg.path.speed_m_s is not None:
        v, key = leg.path.speed_m_s, f"{leg.key}.path"
    elif mission.speed_m_s is not None:
        v, key = mission.speed_m_s, "speed_m_s"
    else:
        return min(limits.default_speed_m_s, limits.max_speed_m_s)
    if v > limits.max_speed_m_s:
        raise ConfigError(
            mission.source,
            key,
            f"{v:g} m/s is above safety.max_speed_m_s = {limits.max_speed_m_s:g}",
        )
    return v


def _clear(limits: PlanLimits, near: Nearest, what: str) -> None:
    """Refuse (``_NoRoute``) when ``near`` is closer than ``min_clearance_m``, saying ``what`` is.

    Every clearance rule of the planner (hover point, descent, route, walk, lift-off, fly leg)
    refuses with the same words.
    """
    if near.distance_m < limits.min_clearance_m:
        raise _NoRoute(
            f"{what} {near.distance_m:.2f} m from {near.what}, below safety.min_clearance_m = "
            f"{limits.min_clearance_m:g}",
            near.distance_m,
        )


def _passes(what: str, near: Nearest) -> str:
    """``the walk passes at NED (...)``: where a polyline comes nearest ``near``'s obstacle."""
    return f"{what} passes at {_at(near.where_ned_m)}"


def _at(p: Vec3) -> str:
    return f"NED ({p[0]:.2f}, {p[1]:.2f}, {p[2]:.2f})"


def _up(p: Vec3, height_m: float) -> Vec3:
    return (p[0], p[1], p[2] - height_m)


def _land(
    mission: Mission,
    leg: LandOnLine,
    pos: Vec3,
    airborne: bool,
    speed: float,
    prefer: int,
    obstacles: Obstacles,
    limits: PlanLimits,
) -> tuple[PlannedFlight, PlannedLanding]:
    """The flight to the hover point above the landing point, and the descent from it."""
    c = obstacles.conductor(leg.conductor)
    assert c is not None  # the mission file checked the name
    landing, tangent = point_along(c, leg.at_m)
    hover = _up(landing, limits.hover_height_m)
    _clear(limits, obstacles.nearest(hover), "the hover point is")
    near_descent = obstacles.nearest_to_polyline((hover, landing), skip=c.name)
    _clear(
        limits,
        near_descent,
        "the landing point is"
        if dist(near_descent.where_ned_m, landing) < 1e-6
        else _passes("the descent to the line", near_descent),
    )
    if math.hypot(tangent[0], tangent[1]) < 1e-6:
        raise _NoRoute(f"conductor {c.name} is vertical at {leg.at_m:g} m: no heading to land with")
    params = replace(limits.guidance, speed_m_s=speed)
    kind: FlightKind = "crossing" if airborne else "approach"
    name = f"{mission.name}-{flight_stem(leg.key, kind)}"
    best: tuple[tuple[int, float], tuple[Vec3, ...], Nearest, float, int] | None = None
    failed: list[_NoRoute] = []
    for sign in (1, -1):
        lead_start = add_scaled(hover, tangent, -sign * limits.lead_in_m)
        for raised in (False, True):
            wps = _route(pos, lead_start, hover, raised, obstacles, limits)
            try:
                near_route, flown, cost = _judge(wps, params, obstacles, limits)
            except _NoRoute as exc:
                failed.append(exc)
                continue
            rank = (0 if prefer in (0, sign) else 1, cost)
            if best is None or rank < best[0]:
                best = (rank, wps, near_route, flown, sign)
    if best is None:
        # The candidate that came closest to being safe says why there is no route.
        raise max(failed, key=lambda exc: exc.clearance_m)
    _, wps, near_route, flown, sign = best
    path = WaypointPath(name=name, waypoints_ned_m=wps, speed_m_s=speed, on_done="hold")
    heading = math.atan2(sign * tangent[1], sign * tangent[0])
    flight = PlannedFlight(leg.key, leg.label, kind, path, near_route, flown)
    land = PlannedLanding(
        leg.key, leg.label, c.name, leg.at_m, hover, landing, heading, near_descent, speed
    )
    return flight, land


def _route(
    start: Vec3,
    lead_start: Vec3,
    hover: Vec3,
    raised: bool,
    obstacles: Obstacles,
    limits: PlanLimits,
) -> tuple[Vec3, ...]:
    """Step 3 of the rule: climb, level flight, descent, lead-in, as waypoints."""
    band = limits.hover_height_m
    top = obstacles.highest_near(start, lead_start, band)
    cruise = min(start[2], lead_start[2], top - band)
    mv = limits.min_vertical_m
    if raised:
        cruise = min(cruise, start[2] - mv, lead_start[2] - mv)
    for _ in range(3):  # raising for one end can make the other end's piece short, once
        short = [z - mv for z in (start[2], lead_start[2]) if _SAME_M < z - cruise < mv]
        if not short:
            break
        cruise = min(cruise, *short)
    wps: list[Vec3] = [start]
    wps.append((start[0], start[1], cruise))
    wps.append((lead_start[0], lead_start[1], cruise))
    wps += [lead_start, hover]
    return _simplify(wps)


def _simplify(wps: list[Vec3]) -> tuple[Vec3, ...]:
    """Without repeated points, and without points the route goes straight through."""
    out: list[Vec3] = []
    for p in wps:
        if not out or dist(out[-1], p) > _SAME_M:
            out.append(p)
    k = 1
    while k < len(out) - 1:
        a, b, c = out[k - 1], out[k], out[k + 1]
        if _turn_rad(a, b, c) < _STRAIGHT_RAD:
            del out[k]
        else:
            k += 1
    return tuple(out)


def _turn_rad(a: Vec3, b: Vec3, c: Vec3) -> float:
    """The direction change at b of the route a -> b -> c (0 straight on, π back)."""
    u = (b[0] - a[0], b[1] - a[1], b[2] - a[2])
    v = (c[0] - b[0], c[1] - b[1], c[2] - b[2])
    nu, nv = math.dist(a, b), math.dist(b, c)
    cos = (u[0] * v[0] + u[1] * v[1] + u[2] * v[2]) / (nu * nv)
    return math.acos(max(-1.0, min(1.0, cos)))


def _judge(
    wps: tuple[Vec3, ...], params: GuidanceParams, obstacles: Obstacles, limits: PlanLimits
) -> tuple[Nearest, float, float]:
    """Step 4: (nearest obstacle, flown clearance, cost) of a safe route, else ``_NoRoute``."""
    path = WaypointPath(name="candidate", waypoints_ned_m=wps, speed_m_s=params.speed_m_s)
    tight, cut = _corners(path, params, limits)
    if tight is not None:
        raise _NoRoute(tight)
    near = obstacles.nearest_to_polyline(wps)
    _clear(limits, near, _passes("the route", near))
    flown = near.distance_m - cut
    if flown < limits.min_clearance_m:
        raise _NoRoute(
            f"the route's corner arcs cut to {flown:.2f} m from {near.what}, below "
            f"safety.min_clearance_m = {limits.min_clearance_m:g}",
            flown,
        )
    turns = sum(math.pi - a for a in path.corner_angles_rad[1:-1])
    return near, flown, path.length_m + CORNER_COST_M_PER_RAD * turns


def _corners(
    path: WaypointPath, params: GuidanceParams, limits: PlanLimits
) -> tuple[str | None, float]:
    """Whether every corner can be flown as the guidance flies it: (why not, or None; the
    largest distance by which a corner's arc cuts inside its corner, m).

    With fillets (``guidance.fillet``): the arc the guidance sizes for the corner,
    r = max(V_c²/a_lat, t_arc · V_c / β) at the corner speed V_c, must be the arc it gets, not
    one shrunk to fit short segments; and its v²/R (``guidance.limits.corner_demands``, the
    rule ``check`` applies) must be within ``max_accel_m_s2``, where the service clips every
    setpoint. Without fillets the acceptance circle must lie within the 45 % of both segments
    that fillets may use (past it the switch would come before the previous one ends). A
    corner that turns straight back is refused with either.
    """
    for i in range(1, len(path.waypoints_ned_m) - 1):
        if path.corner_angles_rad[i] < _REVERSAL_RAD:
            return f"it turns back on itself at {_at(path.waypoints_ned_m[i])}", 0.0
    cut = 0.0
    if params.fillet:
        demands = {d.waypoint: d for d in corner_demands(path, params)}
        for i in range(1, len(path.waypoints_ned_m) - 1):
            d = demands.get(i)
            if d is None:
                continue
            theta = path.corner_angles_rad[i]
            turn = math.pi - theta
            r = fillet_radius_m(
                d.speed_m_s, params.fillet_lateral_accel_m_s2, params.fillet_min_radius_m
            )
            r = max(r, params.fillet_min_arc_s * d.speed_m_s / turn)
            where = f"its {math.degrees(turn):.0f}° turn at {_at(path.waypoints_ned_m[i])}"
            if d.radius_m < r * (1.0 - 1e-9):
                a, b = path.segments[i - 1].length_m, path.segments[i].length_m
                return (
                    f"{where} needs a {r:.2f} m arc, and its segments ({a:.2f} and {b:.2f} m) "
                    f"only leave room for {d.radius_m:.2f} m"
                ), 0.0
            if d.accel_m_s2 > limits.max_accel_m_s2 * (1.0 + 1e-9):
                return (
                    f"{where} needs {d.accel_m_s2:.2f} m/s² on its arc, above "
                    f"safety.max_accel_m_s2 = {limits.max_accel_m_s2:g}"
                ), 0.0
            cut = max(cut, d.radius_m * (1.0 - math.sin(0.5 * theta)))
        return None, cut
    for i in range(1, len(path.waypoints_ned_m) - 1):
        theta = path.corner_angles_rad[i]
        if math.pi - theta < 1e-4:
            continue
        radius = acceptance_radius_m(params, params.speed_m_s, theta)
        a, b = path.segments[i - 1].length_m, path.segments[i].length_m
        if radius > 0.45 * min(a, b):
            return (
                f"its acceptance circle at {_at(path.waypoints_ned_m[i])} ({radius:.2f} m) "
                f"does not fit its segments ({a:.2f} and {b:.2f} m)"
            ), 0.0
        cut = max(cut, radius)
    return None, cut


def _walk(leg: Walk, speed: float, obstacles: Obstacles, limits: PlanLimits) -> PlannedWalk:
    """The stretch walked, checked against every other conductor and every tower."""
    c = obstacles.conductor(leg.conductor)
    assert c is not None
    n = max(1, math.ceil(abs(leg.to_m - leg.from_m) / _WALK_STEP_M))
    pts = tuple(
        point_along(c, leg.from_m + (leg.to_m - leg.from_m) * k / n)[0] for k in range(n + 1)
    )
    near = obstacles.nearest_to_polyline(pts, skip=c.name)
    _clear(limits, near, _passes("the walk", near))
    return PlannedWalk(
        leg.key, leg.label, c.name, leg.from_m, leg.to_m, pts[0], pts[-1], near, speed
    )


def _lift_off(
    leg: LiftOff, speed: float, obstacles: Obstacles, limits: PlanLimits
) -> PlannedLiftOff:
    """The vertical rise to the hover height, checked like a landing's descent."""
    c = obstacles.conductor(leg.conductor)
    assert c is not None
    start = point_along(c, leg.at_m)[0]
    top = _up(start, limits.hover_height_m)
    _clear(limits, obstacles.nearest(top), "the top of the lift-off is")
    near = obstacles.nearest_to_polyline((start, top), skip=c.name)
    _clear(limits, near, _passes("the lift-off", near))
    return PlannedLiftOff(leg.key, leg.label, c.name, leg.at_m, start, top, near, speed)


def _fly(
    mission: Mission,
    leg: Fly,
    pos: Vec3,
    speed: float,
    last: bool,
    obstacles: Obstacles,
    limits: PlanLimits,
) -> PlannedFlight:
    """A hand-written path, from where the robot is: a straight join to its start if needed.

    Its holds and take-off height are kept; it ends in a hold unless it is the mission's last
    leg (then its own ``on_done``, else the configuration's).
    """
    src = leg.path
    wps, holds = src.waypoints_ned_m, src.hold_s
    if dist(pos, wps[0]) > _JOIN_GAP_M:
        wps, holds = (pos, *wps), (0.0, *holds)
    name = f"{mission.name}-{flight_stem(leg.key, 'fly')}"
    path = WaypointPath(
        name=name,
        waypoints_ned_m=wps,
        speed_m_s=speed,
        hold_s=holds,
        takeoff_altitude_m=src.takeoff_altitude_m,
        on_done=src.on_done if last else "hold",
    )
    near = obstacles.nearest_to_polyline(wps)
    _clear(limits, near, _passes("the path", near))
    _, cut = _corners(path, replace(limits.guidance, speed_m_s=speed), limits)
    return PlannedFlight(leg.key, leg.label, "fly", path, near, near.distance_m - cut)
