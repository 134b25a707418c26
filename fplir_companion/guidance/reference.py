"""The trajectory reference: the point moving along the filleted path at the speed profile.

With ``setpoints = "trajectory"`` the service sends the autopilot what its own AUTO mode hands
its position controller: a position, velocity and acceleration together (one
SET_POSITION_TARGET_LOCAL_NED), instead of a velocity alone. A velocity setpoint at 20 Hz leaves
the corner to the autopilot's velocity loop, which sees the turn only as it happens; a position
moving along the arc, with the arc's centripetal acceleration fed forward, lets the position
controller lean into the turn as it begins and pull back any error on the way.

What is planned (pure: the time step ``dt_s`` is an argument):

- **The path** (``reference_path``): the waypoint path with each corner's arc (``fillet``, the
  ``improved`` method's), as a chain of pieces parameterised by arc length s: the straight part
  of each segment between its arcs' tangent points, and each arc (length r β).
- **The reference** (``ReferenceState``): its arc length s and speed V. Each step V moves
  towards the law's own speed profile at s (``law.commanded_speed_m_s``: cruise, braking into
  corners and speeding out of them at ``max_accel_m_s2``), at most ``max_accel_m_s2`` faster
  per second (a hand-over, a hold or a pause starts from the vehicle's own speed along the
  path), and s advances by V dt.
- **Bounded by the vehicle** (``step_reference``): s is kept between the vehicle's own
  arc length s_v (its nearest point of the path, searched among the pieces next to the
  reference's, so a path passing near itself never jumps) and s_v + ``trajectory_lead_max_m``.
  A vehicle that lags (wind, a limit, a slow start) is never chased by a point running away
  from it: the position error the autopilot sees stays bounded, and once it catches up the
  reference goes on at its planned speed. A vehicle ahead of the reference pulls it forward
  (the path, not the clock, is what is followed). At the path's end s stops at its length,
  with zero speed: the position target is the last waypoint.
- **Its setpoint** (``Reference``): the point at s; its velocity V t (t the path's tangent
  at s); its acceleration, tangential dV/dt (the profile's, bounded to ``max_accel_m_s2``)
  plus, on an arc, the centripetal V²/r towards the arc's centre.
- **Corrected by the law** (``trajectory_velocity``): the improved law's velocity less its
  component along the path's tangent at the vehicle is added to V t: the law's cross-track
  terms (Eq. 14 with the placed gains) steer the vehicle back onto the path as in velocity
  mode, while the along-track motion is the reference's.

A hand-over, a join, a new piece after a hold: the reference starts again (``start_reference``)
from the vehicle's nearest point, or from where the previous reference was (a hand-over from
the join leg to the path keeps the position target continuous), at the vehicle's speed along
the path.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

from fplir_companion.guidance.fillet import Fillet, arc_angle_rad, rotate
from fplir_companion.guidance.law import Guidance, commanded_speed_m_s
from fplir_companion.guidance.vec import Vec3, add_scaled, dist, dot, sub

_ZERO: Vec3 = (0.0, 0.0, 0.0)


class Piece(NamedTuple):
    """One piece of the reference path: a straight part of a segment, or a corner's arc."""

    s0_m: float
    """Arc length of the piece's start along the whole path (m)."""
    length_m: float
    """Its length (m): a straight part's, or r β for an arc."""
    segment: int
    """The segment it belongs to (an arc: the segment it leads onto, as in the law)."""
    start_ned_m: Vec3
    """A straight part's start (an arc: its entry point)."""
    u: Vec3
    """A straight part's direction (an arc: its entry direction)."""
    fillet: Fillet | None
    """The arc, or None for a straight part."""


@dataclass(frozen=True, slots=True)
class ReferencePath:
    """A guidance's path as the reference flies it: pieces in order, by arc length."""

    guidance: Guidance
    pieces: tuple[Piece, ...]
    length_m: float


class ReferenceState(NamedTuple):
    """What the reference remembers between steps."""

    s_m: float
    """Its arc length along the path (m)."""
    speed_m_s: float
    """Its speed along the path (m/s)."""
    piece: int
    """The piece it is on (a hint for the next step's searches)."""


class Reference(NamedTuple):
    """One step's reference (NED, SI)."""

    pos_ned_m: Vec3
    """The reference point: the position target."""
    vel_ned_m_s: Vec3
    """Its velocity, V t (m/s)."""
    accel_ned_m_s2: Vec3
    """Its acceleration: tangential dV/dt, plus V²/r towards the centre on an arc (m/s²)."""
    s_m: float
    """Its arc length (m)."""
    speed_m_s: float
    """V (m/s)."""
    vehicle_s_m: float
    """The vehicle's arc length: its nearest point of the path (m)."""
    vehicle_tangent: Vec3
    """The path's tangent at the vehicle's nearest point (unit)."""


def reference_path(g: Guidance) -> ReferencePath:
    """The pieces of ``g``'s path: for each segment, the arc at its start (if its first
    waypoint has one) and the straight part between its arcs' tangent points."""
    pieces: list[Piece] = []
    s = 0.0
    corners = g.corners
    for i, seg in enumerate(g.path.segments):
        f = corners[i].fillet
        if f is not None:
            length = f.radius_m * f.turn_rad
            entry = add_scaled(f.center_ned_m, f.rho_entry, f.radius_m)
            pieces.append(Piece(s, length, i, entry, f.u_in, f))
            s += length
        t0 = corners[i].tangent_m
        t1 = corners[i + 1].tangent_m
        length = max(seg.length_m - t0 - t1, 0.0)
        pieces.append(Piece(s, length, i, add_scaled(seg.start_ned_m, seg.u, t0), seg.u, None))
        s += length
    return ReferencePath(g, tuple(pieces), s)


def _geometry(pc: Piece, x_m: float) -> tuple[Vec3, Vec3, Vec3, float]:
    """The point ``x_m`` along a piece: (point, unit tangent, unit normal towards the centre,
    curvature 1/r; zero normal and curvature on a straight part)."""
    f = pc.fillet
    if f is None:
        return add_scaled(pc.start_ned_m, pc.u, x_m), pc.u, _ZERO, 0.0
    phi = x_m / f.radius_m
    c, s = math.cos(phi), math.sin(phi)
    rho = rotate(f.rho_entry, f.axis, c, s)
    point = add_scaled(f.center_ned_m, rho, f.radius_m)
    return point, rotate(f.u_in, f.axis, c, s), (-rho[0], -rho[1], -rho[2]), 1.0 / f.radius_m


def _project(pc: Piece, pos_ned_m: Vec3) -> tuple[float, float]:
    """The vehicle's nearest point of one piece: (x along it, distance to it)."""
    f = pc.fillet
    if f is None:
        x = min(max(dot(sub(pos_ned_m, pc.start_ned_m), pc.u), 0.0), pc.length_m)
    else:
        phi, _ = arc_angle_rad(f, pos_ned_m)
        x = min(max(phi, 0.0), f.turn_rad) * f.radius_m
    return x, dist(pos_ned_m, _geometry(pc, x)[0])


def _nearest(rp: ReferencePath, pos_ned_m: Vec3, candidates: range) -> tuple[float, int]:
    """The vehicle's arc length on the nearest of ``candidates`` pieces, and that piece."""
    best_d, best_s, best_k = math.inf, 0.0, candidates.start
    for k in candidates:
        pc = rp.pieces[k]
        x, d = _project(pc, pos_ned_m)
        if d < best_d - 1e-12:
            best_d, best_s, best_k = d, pc.s0_m + x, k
    return best_s, best_k


def _piece_at(rp: ReferencePath, s_m: float, hint: int) -> int:
    """The piece holding arc length ``s_m``, searched from ``hint``."""
    k = min(max(hint, 0), len(rp.pieces) - 1)
    pieces = rp.pieces
    while k > 0 and s_m < pieces[k].s0_m:
        k -= 1
    while k + 1 < len(pieces) and s_m > pieces[k].s0_m + pieces[k].length_m:
        k += 1
    return k


def planned_speed_m_s(rp: ReferencePath, s_m: float, piece: int) -> float:
    """The law's speed profile at arc length ``s_m`` (on ``piece``): the speed it commands
    at the projection of that point on the piece's segment."""
    pc = rp.pieces[piece]
    point = _geometry(pc, min(max(s_m - pc.s0_m, 0.0), pc.length_m))[0]
    seg = rp.guidance.path.segments[pc.segment]
    return commanded_speed_m_s(rp.guidance, pc.segment, dot(sub(point, seg.start_ned_m), seg.u))


def start_reference(
    rp: ReferencePath,
    pos_ned_m: Vec3,
    vel_ned_m_s: Vec3,
    segment: int,
    from_ned_m: Vec3 | None = None,
) -> ReferenceState:
    """Where the reference starts: at the vehicle's nearest point of the path (or, given
    ``from_ned_m``, the previous reference's point, kept within the lead bound of the
    vehicle's), at the vehicle's speed along the path (at most the planned speed).

    ``segment`` is the segment guidance is on: only the pieces of it and its neighbours are
    searched (a path passing near itself)."""
    pieces = rp.pieces
    ks = [k for k, pc in enumerate(pieces) if abs(pc.segment - segment) <= 1]
    span = range(ks[0], ks[-1] + 1) if ks else range(len(pieces))
    s_v, k = _nearest(rp, pos_ned_m, span)
    s = s_v
    if from_ned_m is not None:
        s_from, _ = _nearest(rp, from_ned_m, span)
        s = min(max(s_from, s_v), s_v + rp.guidance.params.trajectory_lead_max_m)
    s = min(s, rp.length_m)
    k = _piece_at(rp, s, k)
    pc = pieces[k]
    tangent = _geometry(pc, min(max(s - pc.s0_m, 0.0), pc.length_m))[1]
    speed = min(max(dot(vel_ned_m_s, tangent), 0.0), planned_speed_m_s(rp, s, k))
    return ReferenceState(s, speed, k)


def step_reference(
    rp: ReferencePath, state: ReferenceState, pos_ned_m: Vec3, dt_s: float
) -> tuple[ReferenceState, Reference]:
    """Advance the reference by ``dt_s`` (s, > 0) with the vehicle at ``pos_ned_m``.

    See the module doc: V towards the planned speed at most ``max_accel_m_s2`` faster, s by
    V dt, s within [s_v, s_v + ``trajectory_lead_max_m``] and the path's length.
    """
    p = rp.guidance.params
    pieces = rp.pieces
    n = len(pieces)
    lo, hi = max(state.piece - 3, 0), min(state.piece + 4, n)
    s_v, k_v = _nearest(rp, pos_ned_m, range(lo, hi))
    speed = state.speed_m_s
    s = state.s_m + speed * dt_s
    s = min(max(s, s_v), s_v + p.trajectory_lead_max_m, rp.length_m)
    k = _piece_at(rp, s, state.piece)
    a_max = p.max_accel_m_s2
    at_end = s >= rp.length_m - 1e-9
    new_speed = 0.0 if at_end else min(planned_speed_m_s(rp, s, k), speed + a_max * dt_s)
    a_t = min(max((new_speed - speed) / dt_s, -a_max), a_max)
    pc = pieces[k]
    point, tangent, normal, curvature = _geometry(pc, min(max(s - pc.s0_m, 0.0), pc.length_m))
    lead_s = p.trajectory_accel_lead_s
    if lead_s > 0.0:
        # The centripetal term of the point ``lead_s`` on: the vehicle's lags absorbed.
        s_ahead = min(s + new_speed * lead_s, rp.length_m)
        ka = _piece_at(rp, s_ahead, k)
        pa = pieces[ka]
        _, _, normal, curvature = _geometry(pa, min(max(s_ahead - pa.s0_m, 0.0), pa.length_m))
    a_c = new_speed * new_speed * curvature
    accel = (
        a_t * tangent[0] + a_c * normal[0],
        a_t * tangent[1] + a_c * normal[1],
        a_t * tangent[2] + a_c * normal[2],
    )
    pv = pieces[k_v]
    t_v = _geometry(pv, min(max(s_v - pv.s0_m, 0.0), pv.length_m))[1]
    vel = (new_speed * tangent[0], new_speed * tangent[1], new_speed * tangent[2])
    ref = Reference(point, vel, accel, s, new_speed, s_v, t_v)
    return ReferenceState(s, new_speed, k), ref


def trajectory_velocity(ref: Reference, law_vel_ned_m_s: Vec3, weight: float = 1.0) -> Vec3:
    """The velocity sent with the reference: V t plus ``weight`` times the law's cross-track
    correction, the law's velocity less its component along the path's tangent at the
    vehicle (``trajectory_cross_track_weight``)."""
    t = ref.vehicle_tangent
    along = dot(law_vel_ned_m_s, t)
    return (
        ref.vel_ned_m_s[0] + weight * (law_vel_ned_m_s[0] - along * t[0]),
        ref.vel_ned_m_s[1] + weight * (law_vel_ned_m_s[1] - along * t[1]),
        ref.vel_ned_m_s[2] + weight * (law_vel_ned_m_s[2] - along * t[2]),
    )
