"""What a path asks of the vehicle when guidance flies it: corner accelerations and flight time.

Pure functions over a path and the guidance parameters that would fly it, for the pre-flight
refusal of ``files.limits`` and the report of ``check``. Every number comes from the guidance
itself, so that what is checked is what is flown:

- **Corner demand.** On a corner arc (``fillet``) the guidance feeds forward the centripetal
  acceleration v²/R, with R the arc's radius (``make_guidance``'s fillets: V_c²/a_lat, at least
  ``fillet_min_arc_s`` long, shrunk on short segments) and v the speed it flies the arc at,
  ``law.corner_speed_m_s`` (cruise, or slowed for the corner by the ``corner_speed``
  profile; the profile never exceeds it on the arc). The service clips every setpoint's
  acceleration to ``safety.max_accel_m_s2``: an arc needing more would not be flown as planned.
- **Join demand.** A hand-over off the path is flown as a straight leg merging onto the path at
  45° (``mission.logic``), a corner of θ = 135° with the same fillet and corner speed as any
  other. ``join_demand`` is that corner on legs long enough for its full fillet.
- **Flight time.** ``expected_flight_time`` walks the nominal track (the segments, and the arcs
  where there are fillets) from the first waypoint, at the speed ``law.step`` commands at each
  point, until guidance reports the last waypoint reached: the guidance's own speed profile,
  corner slow-downs and the final approach included, and adds the timed holds.

A path with timed holds is flown as pieces ending at its hold waypoints
(``path.split_at_holds``, ``mission.logic``): each piece has its own guidance, so a hold
waypoint gets no arc (it is reached exactly and held) and each piece ends with its own final
approach. Demands and times here are per piece, like the flight.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from fplir_companion.guidance.fillet import Fillet, rotate
from fplir_companion.guidance.law import corner_speed_m_s, initial_state, make_guidance, step
from fplir_companion.guidance.params import GuidanceParams
from fplir_companion.guidance.path import WaypointPath, split_at_holds
from fplir_companion.guidance.vec import Vec3, add_scaled

#: Interior angle θ of the join's merge onto the path (rad): a 45° turn.
JOIN_MERGE_ANGLE_RAD = 0.75 * math.pi

#: Leg length of the nominal join (m): long enough that no fillet is shrunk by it.
_JOIN_LEG_M = 1000.0

#: Time step of the flight-time walk (s): 2 % of the shortest corner arc the presets allow.
_WALK_DT_S = 0.01

#: Time step of the walk where the commanded speed is cruise on both ends of a straight stretch.
_WALK_CRUISE_DT_S = 1.0

#: Bound on the walk (s of flight time) for a path guidance would never finish.
_WALK_MAX_S = 30.0 * 24.0 * 3600.0


@dataclass(frozen=True, slots=True)
class CornerDemand:
    """The centripetal acceleration one corner arc needs, and where it comes from.

    Attributes
    ----------
    waypoint:
        Index of the corner's waypoint (0-based: the corner index of run summaries).
    angle_rad:
        Corner angle θ (rad): π straight through, → 0 for a hairpin (``WaypointPath``).
    speed_m_s:
        Speed guidance flies the arc at (m/s), ``law.corner_speed_m_s``.
    radius_m:
        Arc radius R (m).
    tangent_m:
        Distance T from the waypoint to the arc's tangent points (m), where guidance switches.
    accel_m_s2:
        v² / R (m/s²).
    """

    waypoint: int
    angle_rad: float
    speed_m_s: float
    radius_m: float
    tangent_m: float
    accel_m_s2: float


def _demand(p: GuidanceParams, f: Fillet, angle_rad: float) -> CornerDemand:
    v = corner_speed_m_s(p, angle_rad)
    return CornerDemand(f.waypoint, angle_rad, v, f.radius_m, f.tangent_m, v * v / f.radius_m)


def corner_demands(path: WaypointPath, params: GuidanceParams) -> tuple[CornerDemand, ...]:
    """The demand of every corner arc of ``path`` flown with ``params``, in path order.

    Empty for a method without fillets (an acceptance circle has no planned arc: the turn is
    the law's, bounded by ``max_turn_rate_rad_s``) and for a path without corners; a hold
    waypoint has no arc either (it ends a piece, ``split_at_holds``).
    """
    if not params.fillet:
        return ()
    out: list[CornerDemand] = []
    for piece in split_at_holds(path):
        g = make_guidance(piece.path, params)
        first = piece.first_waypoint
        for f in g.fillets:
            if f is not None:
                d = _demand(params, f, piece.path.corner_angles_rad[f.waypoint])
                out.append(replace(d, waypoint=d.waypoint + first))
    return tuple(out)


def join_demand(params: GuidanceParams) -> CornerDemand | None:
    """The demand of the join's 45° merge onto a path (legs long enough for the full fillet).

    None for a method without fillets. A hand-over nearer the path than about two thirds of
    the fillet's radius has legs too short for it: the fillet is shrunk and needs more, and the
    service's clipping of the acceleration then shows as a deviation smaller than the
    hand-over's own distance from the path.
    """
    if not params.fillet:
        return None
    leg = _JOIN_LEG_M
    turn = math.pi - JOIN_MERGE_ANGLE_RAD
    start = (-leg * math.cos(turn), -leg * math.sin(turn), 0.0)
    merge = WaypointPath("join", (start, (0.0, 0.0, 0.0), (leg, 0.0, 0.0)))
    demands = corner_demands(merge, params)
    return demands[0] if demands else None


@dataclass(frozen=True, slots=True)
class _Stretch:
    """One stretch of the nominal track: straight, or a corner arc."""

    length_m: float
    start_ned_m: Vec3
    u: Vec3
    arc: Fillet | None = None


def _track(path: WaypointPath, fillets: tuple[Fillet | None, ...]) -> tuple[_Stretch, ...]:
    """The nominal track: each segment between its fillets' tangent points, then the arc."""
    stretches: list[_Stretch] = []
    for i, seg in enumerate(path.segments):
        before = fillets[i] if fillets else None
        after = fillets[i + 1] if fillets else None
        t0 = before.tangent_m if before is not None else 0.0
        t1 = after.tangent_m if after is not None else 0.0
        stretches.append(
            _Stretch(seg.length_m - t0 - t1, add_scaled(seg.start_ned_m, seg.u, t0), seg.u)
        )
        if after is not None:
            stretches.append(
                _Stretch(after.radius_m * after.turn_rad, (0.0, 0.0, 0.0), seg.u, after)
            )
    return tuple(stretches)


def _point(part: _Stretch, x_m: float) -> tuple[Vec3, Vec3]:
    """Position and unit direction ``x_m`` along a stretch."""
    f = part.arc
    if f is None:
        return add_scaled(part.start_ned_m, part.u, x_m), part.u
    phi = x_m / f.radius_m
    c, s = math.cos(phi), math.sin(phi)
    rho = rotate(f.rho_entry, f.axis, c, s)
    return add_scaled(f.center_ned_m, rho, f.radius_m), rotate(f.u_in, f.axis, c, s)


@dataclass(frozen=True, slots=True)
class FlightTime:
    """How long a path takes to fly (s).

    Attributes
    ----------
    moving_s:
        From the first waypoint until guidance reports the last one reached, at the speed
        guidance commands along the nominal track.
    holds_s:
        Time held at waypoints (``hold_times_s``).
    """

    moving_s: float
    holds_s: float

    @property
    def total_s(self) -> float:
        """Moving and holding (s)."""
        return self.moving_s + self.holds_s


def hold_times_s(path: WaypointPath) -> tuple[float, ...]:
    """The timed hold at each waypoint (s): ``WaypointPath.hold_s``, every one of them flown
    (the first waypoint's when the join reaches the start, ``mission.logic``)."""
    return path.hold_s


def expected_flight_time(path: WaypointPath, params: GuidanceParams) -> FlightTime:
    """The flight time of ``path`` with ``params``: the guidance's own speed profile, walked.

    The walk moves a point along the nominal track (segments and, with fillets, arcs) by the
    speed ``law.step`` commands there, with the point's velocity along the track as the
    velocity guidance acts on, until ``step`` reports the path done (the last waypoint within
    its end radius); a path with holds is walked piece by piece (``split_at_holds``), each
    from its first waypoint at cruise. Without ``corner_speed`` that is the track's length
    over the cruise speed. For methods without fillets the track is the polyline, a little
    longer than the flown cut through each acceptance circle. Take-off, the join, the
    acceleration from rest after a hold and landing are not included; holds are added
    (``hold_times_s``).

    Where the commanded speed is cruise at both ends of a stretch of one segment it is cruise
    throughout (the profile only slows towards the next corner and speeds up after the last),
    so such stretches are walked in long steps.
    """
    moving_s = sum(_walk_s(piece.path, params) for piece in split_at_holds(path))
    return FlightTime(moving_s, sum(hold_times_s(path)))


def _walk_s(path: WaypointPath, params: GuidanceParams) -> float:
    """``expected_flight_time`` of one piece, holds aside (s)."""
    g = make_guidance(path, params)
    stretches = _track(path, g.fillets)
    cruise = params.speed_m_s
    state = initial_state(g)
    k, x_m, t_s, v = 0, 0.0, 0.0, cruise
    while t_s < _WALK_MAX_S:
        part = stretches[k]
        pos, u = _point(part, x_m)
        vel = (v * u[0], v * u[1], v * u[2])
        if part.arc is None and v == cruise and x_m + cruise * _WALK_CRUISE_DT_S < part.length_m:
            ahead, _ = _point(part, x_m + cruise * _WALK_CRUISE_DT_S)
            st, out = step(g, state, ahead, vel, _WALK_CRUISE_DT_S)
            if not out.done and out.switched_at < 0 and out.speed_m_s == cruise:
                state, x_m, t_s = st, x_m + cruise * _WALK_CRUISE_DT_S, t_s + _WALK_CRUISE_DT_S
                continue
        state, out = step(g, state, pos, vel, _WALK_DT_S)
        if out.done:
            break
        v = out.speed_m_s
        x_m += v * _WALK_DT_S
        t_s += _WALK_DT_S
        while x_m > stretches[k].length_m and k + 1 < len(stretches):
            x_m -= stretches[k].length_m
            k += 1
        if x_m > stretches[k].length_m:  # past the last waypoint without its end radius
            t_s -= (x_m - stretches[k].length_m) / v
            break
    return t_s
