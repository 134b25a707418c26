"""One guidance step: LOS point, switcher, heading, state-feedback law (Guo et al. 2023).

``step`` is a pure function of the guidance (path, parameters, gains), its small state (the
current segment) and the vehicle's position and velocity; ``dt_s`` is an argument. It returns
the new state and a ``GuidanceOutput``: a velocity setpoint (NED), the acceleration
feed-forward, a yaw, and the diagnostics that telemetry publishes. O(1) in the number of waypoints.

The law works in the path frame of the current segment (u along, l lateral, w normal; see
``path``), so a vertical climb has no singularity. In each plane:

- LOS point (Eq. 2): the forward intersection of the sphere of radius Δ about the robot with the
  segment: along-track sqrt(Δ² - d²) ahead of the projection P'. Fallback when the robot is
  farther than Δ from the segment line: P_LOS = P' (head straight for the path); the angle bound
  below keeps it moving forward. The point is clamped at P_i, or (``los_next_segment``)
  continued onto the next segment.
- Heading: ``los`` aims at P_LOS; ``adaptive`` is Eq. 6, n = (m d n_perp + n_par)/(1 + m d),
  blended with the LOS angle by ``heading_blend``.
- Law (Eq. 14, signs corrected, see ``gains``): ω = k1 d_e + k2 ψ_e, written as
  ω = k2 (ψ_des - ψ) with ψ_des = atan(tan ψ_ref + (k1/k2) d_e) (linearised: ψ_ref + (k1/k2)
  d_e, the placed law; far off, the reference dominates, see ``_desired_slope``), and the
  two planes' turns applied as one rotation of the direction (``_turn``). ψ_des is bounded to
  ±``max_approach_angle_rad`` (< 90°) and ω to ±``max_turn_rate_rad_s``. Literally, once
  |k1 d_e| > k2 π no heading zeroes ω and the robot circles in place; bounded, it always closes
  on the path while moving forward, from any offset. Near the path (the linear region) the law
  is exactly the placed one. The vertical plane is the same with (h_e, γ_e).
- Corner arcs (``fillet``, the ``improved`` method; see ``fillet``): the switch comes at the arc's
  entry tangent point, and on the arc the frame (u, l, w) turns with the robot's angle along it:
  the reference is the nearest arc point and the arc's turn rate is fed forward.
- Switching (Eq. 3 / Eq. 5, see ``switching``) happens before the errors are formed, one
  waypoint per step; passing P_i along-track near the line also switches (a missed circle).
- Speed: cruise, or (``corner_speed``) a profile slowing into and speeding out of corners at
  ``max_accel_m_s2``; the along-track acceleration is part of the feed-forward.

How ``step`` is laid out, stage by stage (each with its equations in its docstring):

1. ``_track``: the robot's progress along the current segment and the switcher's verdict on
   its end (Eq. 3 / Eq. 5, missed circle); after a switch, the same for the next segment.
2. The path frame: the segment's own (built once, ``_Leg.frame``), or on a corner arc
   ``_arc_frame``.
3. ``_law``: the errors from the reference point, ``_los_point`` (Eq. 2), the heading reference
   (LOS, Eq. 6), the state-feedback law (Eq. 14: ``_desired_slope``, ``_turn``), the
   speed (``_profile_speed_m_s``) and the setpoint.

Everything fixed for a path is derived once, when the ``Guidance`` is built: the gains and
bounds (``_Limits``), each waypoint's switching circle and corner speed (``_Corner``), and per
segment one record of all a step reads of it and of the corners at its ends (``_Leg``, with
its frame and its arc, ``_Arc``), so a step looks its segment up once. Each derived value is
computed with the operations a step used for it before it was derived, so deriving it changed no
float. The records read in every step are slots dataclasses: their fields read about three
times faster than a NamedTuple's in CPython 3.11.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple

from fplir_companion.errors import GuidanceError
from fplir_companion.guidance.fillet import Fillet, arc_angle_rad, make_fillets
from fplir_companion.guidance.gains import PlaneGains, desired_poles, place_gains
from fplir_companion.guidance.params import GuidanceParams
from fplir_companion.guidance.path import Segment, WaypointPath, nearest_segment
from fplir_companion.guidance.switching import adaptive_radius_m
from fplir_companion.guidance.vec import Vec3

#: Below this speed (m/s) the velocity has no usable direction; the law then aligns at once.
_MIN_DIRECTION_SPEED_M_S = 1e-3
_ZERO: Vec3 = (0.0, 0.0, 0.0)
# Looked up once: reading ``__new__`` off ``tuple`` or ``object`` costs 0.4 % of a step a time.
_tuple_new = tuple.__new__
_object_new = object.__new__
# The math functions a step calls, looked up once too: a step then runs 1.4 % fewer machine
# instructions than through ``math.`` (callgrind, CPython 3.11).
_sqrt = math.sqrt
_atan2 = math.atan2
_hypot = math.hypot
_cos = math.cos
_sin = math.sin
_exp = math.exp
_isfinite = math.isfinite


class GuidanceState(NamedTuple):
    """What guidance remembers between steps.

    Attributes
    ----------
    segment:
        Index of the current segment (0-based; segment i runs from waypoint i to i + 1).
    done:
        True once the last waypoint is reached.
    """

    segment: int
    done: bool = False


class GuidanceOutput(NamedTuple):
    """One step's setpoint and diagnostics (NED, SI)."""

    vel_ned_m_s: Vec3
    """Velocity setpoint (m/s)."""
    accel_ned_m_s2: Vec3
    """Acceleration command: the state-feedback law's turn, usable as feed-forward (m/s²)."""
    yaw_rad: float
    """Yaw setpoint: the heading of the current segment (rad)."""
    speed_m_s: float
    """Commanded speed (m/s)."""
    segment: int
    """Current segment after this step's switch decision."""
    switched_at: int
    """Waypoint index reached at this step (a switch, or the end), else -1."""
    done: bool
    """The path is complete; the setpoint is zero velocity (hold)."""
    proj_ned_m: Vec3
    """P': projection of the robot on the current segment's line."""
    los_ned_m: Vec3
    """P_LOS: the LOS point."""
    d_e_m: float
    """Signed lateral error, robot to P' along l (m)."""
    h_e_m: float
    """Signed normal error, robot to P' along w (m); w = down on a level segment."""
    psi_e_rad: float
    """ψ_e = ψ_ref - ψ in the path frame, wrapped to (-π, π] (rad)."""
    gamma_e_rad: float
    """γ_e = γ_ref - γ in the path frame (rad)."""
    acceptance_radius_m: float
    """Acceptance radius of the waypoint ending the current segment (m)."""
    dist_to_wp_m: float
    """Distance from the robot to that waypoint (m)."""


def _new_output(
    *,
    vel_ned_m_s: Vec3,
    accel_ned_m_s2: Vec3,
    yaw_rad: float,
    speed_m_s: float,
    segment: int,
    switched_at: int,
    done: bool,
    proj_ned_m: Vec3,
    los_ned_m: Vec3,
    d_e_m: float,
    h_e_m: float,
    psi_e_rad: float,
    gamma_e_rad: float,
    acceptance_radius_m: float,
    dist_to_wp_m: float,
) -> GuidanceOutput:
    """A ``GuidanceOutput`` by keyword, at the cost of building it positionally.

    Calling the class with keywords costs about 10 % of a step more: CPython packs them into a
    dict first, while a function's keyword-only parameters take them as they are. The tuple
    below lists the fields in the class's order (``tests/unit/test_law_structure.py``).
    """
    return _tuple_new(
        GuidanceOutput,
        (
            vel_ned_m_s,
            accel_ned_m_s2,
            yaw_rad,
            speed_m_s,
            segment,
            switched_at,
            done,
            proj_ned_m,
            los_ned_m,
            d_e_m,
            h_e_m,
            psi_e_rad,
            gamma_e_rad,
            acceptance_radius_m,
            dist_to_wp_m,
        ),
    )


@dataclass(frozen=True, slots=True)
class Guidance:
    """A path with its parameters and designed gains; build it with ``make_guidance``.

    ``_limits``, ``_corners`` and ``_legs`` are derived from the rest when it is built.
    """

    path: WaypointPath
    params: GuidanceParams
    horizontal: PlaneGains
    vertical: PlaneGains
    fillets: tuple[Fillet | None, ...]
    _limits: _Limits = field(init=False, repr=False, compare=False)
    _corners: tuple[_Corner, ...] = field(init=False, repr=False, compare=False)
    _legs: tuple[_Leg, ...] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "_limits", _limits(self.params, self.horizontal, self.vertical))
        object.__setattr__(self, "_corners", _corners(self.path, self.params, self.fillets))
        object.__setattr__(
            self, "_legs", _legs(self.path, self.params, self._corners, self.fillets)
        )


def make_guidance(path: WaypointPath, params: GuidanceParams) -> Guidance:
    """Validate the parameters and design the gains (pole placement) for a path.

    The lookahead of the design is Δ for the LOS heading and 1/m for Eq. 6 (``gains``).
    """
    params.validate()
    delta = params.lookahead_m
    if params.heading == "adaptive":
        b = params.heading_blend
        # Blend of the two headings near the path: angle ≈ ((1 - b)/Δ + b·m) · d.
        delta = 1.0 / ((1.0 - b) / params.lookahead_m + b * params.m_1_m)
    poles = desired_poles(params.damping, params.settling_time_s)
    gains = place_gains(params.speed_m_s, delta, poles)
    fillets: tuple[Fillet | None, ...] = ()
    if params.fillet:
        speeds = tuple(corner_speed_m_s(params, a) for a in path.corner_angles_rad)
        fillets = make_fillets(
            path,
            speeds,
            params.fillet_lateral_accel_m_s2,
            params.fillet_min_radius_m,
            min_arc_s=params.fillet_min_arc_s,
        )
    return Guidance(path=path, params=params, horizontal=gains, vertical=gains, fillets=fillets)


def corner_speed_m_s(p: GuidanceParams, corner_angle_rad: float) -> float:
    """Speed through a corner: cruise, or with ``corner_speed`` slowed for sharp corners.

    Linear in θ from ``corner_speed_min_ratio`` × cruise at a hairpin (θ = 0) to cruise when
    straight (θ = π). With ``corner_deviation_m`` = e, never slower than the fastest speed whose
    fillet stays within e of both segments: the arc of radius r deviates r (1 - sin(θ/2)), and
    its radius is max(V²/a_lat, t_arc V / β) (``fillet``), so that speed is
    min(sqrt(a_lat R), R β / t_arc) with R = e / (1 - sin(θ/2)); at most cruise. At a low
    cruise speed a corner the vehicle can round within e is then not slowed at all.
    """
    if not p.corner_speed:
        return p.speed_m_s
    k = p.corner_speed_min_ratio
    v = p.speed_m_s * (k + (1.0 - k) * corner_angle_rad / math.pi)
    e = p.corner_deviation_m
    turn = math.pi - corner_angle_rad
    cut = 1.0 - math.sin(0.5 * corner_angle_rad)
    if e is None or turn <= 1e-4 or cut <= 1e-9:
        return v
    r_max = e / cut
    v_e = min(math.sqrt(p.fillet_lateral_accel_m_s2 * r_max), r_max * turn / p.fillet_min_arc_s)
    return min(p.speed_m_s, max(v, v_e))


def initial_state(g: Guidance, pos_ned_m: Vec3 | None = None) -> GuidanceState:
    """State at the start: segment 0, or the segment nearest ``pos_ned_m`` (a hand-over)."""
    if pos_ned_m is None:
        return GuidanceState(segment=0)
    return GuidanceState(segment=nearest_segment(g.path, pos_ned_m))


def acceptance_radius_m(p: GuidanceParams, speed_m_s: float, corner_angle_rad: float) -> float:
    """The switcher's radius for a waypoint: R0 (Eq. 3) or Eq. 5."""
    if p.switcher == "fixed":
        return p.r0_m
    return adaptive_radius_m(
        p.r0_m, p.r_min_m, p.k_m, p.a_s_m, p.b_1_rad, speed_m_s, corner_angle_rad
    )


# --- derived once per Guidance ---


@dataclass(frozen=True, slots=True)
class _Limits:
    """The law's gains and bounds, from the parameters and the designed gains."""

    speed_m_s: float
    """Cruise speed V (m/s)."""
    lookahead_m: float
    """Δ: radius of the LOS sphere (m)."""
    lookahead_sq_m2: float
    """Δ² (m²)."""
    eq6_heading: bool
    """``heading = "adaptive"``: Eq. 6 is blended into the LOS angle."""
    eq6_alone: bool
    """Eq. 6 with b = 1: the LOS angle weighs 0 in the blend, so none is formed (``_law``)."""
    m_1_m: float
    """m of Eq. 6 (1/m)."""
    heading_blend: float
    """b: the weight of Eq. 6 in the blend."""
    los_blend: float
    """1 - b: the weight of the LOS angle in it."""
    lateral_cross_track_rad_m: float
    """k1/k2 of the lateral plane: ψ_des's cross-track term per metre of d_e (rad/m)."""
    normal_cross_track_rad_m: float
    """k1/k2 of the normal plane, per metre of h_e (rad/m)."""
    turn_gain_1_s: float
    """k2: turn rate per radian from the direction to the desired one (1/s)."""
    max_approach_slope: float
    """Bound on tan ψ_des and tan γ_des: the tangent of ``max_approach_angle_rad`` (< 90°)."""
    max_turn_rate_rad_s: float
    """Bound on the turn rate ω (rad/s)."""
    corner_speed: bool
    """The speed profile into and out of corners is on."""
    max_accel_m_s2: float
    """Bound on the along-track acceleration, and the profile's (m/s²)."""
    r0_m: float
    """R0 of Eq. 5 (m)."""
    r_min_m: float
    """R_min of Eq. 5 (m)."""
    k_m: float
    """k of Eq. 5 (m)."""
    a_s_m: float
    """a of Eq. 5 (s/m)."""


def _limits(p: GuidanceParams, horizontal: PlaneGains, vertical: PlaneGains) -> _Limits:
    return _Limits(
        speed_m_s=p.speed_m_s,
        lookahead_m=p.lookahead_m,
        lookahead_sq_m2=p.lookahead_m * p.lookahead_m,
        eq6_heading=p.heading == "adaptive",
        eq6_alone=p.heading == "adaptive" and p.heading_blend == 1.0,
        m_1_m=p.m_1_m,
        heading_blend=p.heading_blend,
        los_blend=1.0 - p.heading_blend,
        lateral_cross_track_rad_m=horizontal.k_d_rad_s_m / horizontal.k_angle_1_s,
        normal_cross_track_rad_m=vertical.k_d_rad_s_m / vertical.k_angle_1_s,
        turn_gain_1_s=horizontal.k_angle_1_s,
        max_approach_slope=math.tan(p.max_approach_angle_rad),
        max_turn_rate_rad_s=p.max_turn_rate_rad_s,
        corner_speed=p.corner_speed,
        max_accel_m_s2=p.max_accel_m_s2,
        r0_m=p.r0_m,
        r_min_m=p.r_min_m,
        k_m=p.k_m,
        a_s_m=p.a_s_m,
    )


@dataclass(frozen=True, slots=True)
class _Corner:
    """What the switcher and the speed profile use at one waypoint."""

    angle_rad: float
    """θ: the angle between the segments meeting there, π straight through (Eq. 5)."""
    fixed_radius_m: float | None
    """The acceptance radius where it does not depend on speed (m); None: Eq. 5 at the
    robot's speed."""
    lead_m: float
    """How far before the waypoint, along-track, passing it counts (m): T with a fillet, else 0."""
    tangent_m: float
    """The fillet's tangent distance T (m), 0 without one: where the corner's arc begins."""
    speed_m_s: float
    """The speed through the corner (``corner_speed_m_s``)."""


def _corners(
    path: WaypointPath, p: GuidanceParams, fillets: tuple[Fillet | None, ...]
) -> tuple[_Corner, ...]:
    """Each waypoint's switching circle and corner speed.

    The radius is ``end_radius_m`` at the last waypoint if set, else the fillet's tangent
    distance T with the lead T too (the switch comes at the arc's entry), else the switcher's:
    R0 (Eq. 3), or Eq. 5, which depends on the speed (``acceptance_radius_m``).
    """
    last = len(path.waypoints_ned_m) - 1
    out: list[_Corner] = []
    for wp, angle in enumerate(path.corner_angles_rad):
        f = fillets[wp] if fillets else None
        radius: float | None = None
        lead = 0.0
        if wp >= last and p.end_radius_m is not None:
            radius = p.end_radius_m
        elif f is not None:
            radius = lead = f.tangent_m
        elif p.switcher == "fixed":
            radius = p.r0_m
        out.append(
            _Corner(
                angle_rad=angle,
                fixed_radius_m=radius,
                lead_m=lead,
                tangent_m=f.tangent_m if f is not None else 0.0,
                speed_m_s=corner_speed_m_s(p, angle),
            )
        )
    return tuple(out)


@dataclass(slots=True)
class _Frame:
    """The path frame the law works in (see ``path``), and how it turns.

    A segment's is its own and fixed (``_Leg.frame``); on a corner arc it turns with the robot's
    angle along the arc (``_arc_frame``, which fills one in field by field, as ``_track`` does
    its record; nothing changes a frame after).
    """

    u: Vec3
    """Along the path (unit, NED)."""
    l: Vec3
    """Lateral, to the right (unit, NED)."""
    w: Vec3
    """Normal, u × l (unit, NED)."""
    axis: Vec3
    """The axis the frame turns about: the arc's; zero on a segment."""
    rate_rad_s: float
    """The frame's turn rate about ``axis`` (rad/s), fed forward; 0 on a segment."""
    arc_point_ned_m: Vec3 | None
    """On an arc, its point at the robot's angle (the reference); None on a segment."""


#: A vector the arc's frame turns, with what Rodrigues' formula needs of it besides the angle:
#: (v, k × v, k·v) for the arc's unit axis k (``_turned``).
_Turning = tuple[Vec3, Vec3, float]


def _turning(v: Vec3, axis: Vec3) -> _Turning:
    """(v, k × v, k·v), each as ``fillet.rotate`` computes it."""
    kx, ky, kz = axis
    vx, vy, vz = v
    kv = kx * vx + ky * vy + kz * vz
    return (v, (ky * vz - kz * vy, kz * vx - kx * vz, kx * vy - ky * vx), kv)


@dataclass(frozen=True, slots=True)
class _Arc:
    """A corner's fillet as a step on its arc reads it (``_arc_frame``), derived once."""

    fillet: Fillet
    """The fillet (``fillet``)."""
    tangent_m: float
    """T: the arc is flown while the along-track distance on the outgoing segment is below it."""
    turn_rad: float
    """β: the direction change through the arc (rad)."""
    center_ned_m: Vec3
    """The arc's centre (NED, m)."""
    radius_m: float
    """r (m)."""
    half_radius_m: float
    """r / 2 (m): the smallest radius the fed-forward rate is divided by."""
    axis: Vec3
    """The unit axis the arc turns about."""
    u_in: _Turning
    """The incoming segment's u, turned along the arc to the frame's u."""
    l_in: _Turning
    """Its l, turned to the frame's l."""
    w_in: _Turning
    """Its w, turned to the frame's w."""
    rho_entry: _Turning
    """From the centre to the entry tangent point (unit), turned towards the arc's point."""


def _arc(f: Fillet) -> _Arc:
    ax = f.axis
    return _Arc(
        fillet=f,
        tangent_m=f.tangent_m,
        turn_rad=f.turn_rad,
        center_ned_m=f.center_ned_m,
        radius_m=f.radius_m,
        half_radius_m=0.5 * f.radius_m,
        axis=ax,
        u_in=_turning(f.u_in, ax),
        l_in=_turning(f.l_in, ax),
        w_in=_turning(f.w_in, ax),
        rho_entry=_turning(f.rho_entry, ax),
    )


@dataclass(frozen=True, slots=True)
class _Leg:
    """One segment with the corners at its two ends: all a step reads of them, in one record.

    A step looks its segment's leg up once and reads plain fields, instead of going through
    the path's segments, the corner table and the parameters each time. Every value is
    computed here with the operations, in the order, a step used, so its floats are the same.
    """

    start_ned_m: Vec3
    """The segment's start (NED, m)."""
    end_ned_m: Vec3
    """The waypoint ending it, P_i (NED, m)."""
    length_m: float
    """The segment's length (m)."""
    u: Vec3
    """The segment's direction (unit, NED)."""
    yaw_rad: float
    """The segment's heading (rad): the yaw setpoint."""
    frame: _Frame
    """The segment's own path frame."""
    arc: _Arc | None
    """The fillet rounding the corner at the segment's start (flown while t < its T), or None."""
    end_radius_m: float | None
    """The end waypoint's acceptance radius where it does not depend on speed (m); None: Eq. 5
    at the robot's speed."""
    eq5_angle_term: float
    """b·θ_it of Eq. 5 at the end waypoint, θ_it = π - 2θ_i (``switching``); 0 unless
    ``end_radius_m`` is None."""
    switch_along_m: float
    """Passing this along-track distance near the line reaches the end waypoint: the length,
    less the fillet's lead (m)."""
    next_segment: Segment | None
    """With ``los_next_segment``, the next segment, where the LOS point continues; else None."""
    brake_along_m: float
    """The speed profile's point of arrival at ``end_speed_m_s``: the length less the next
    arc's tangent distance T (m)."""
    end_speed_m_s: float
    """The speed there: the next corner's, or a crawl at the last waypoint (m/s)."""
    start_tangent_m: float
    """The tangent distance T of the corner at the segment's start (m), 0 without a fillet."""
    start_speed_m_s: float | None
    """That corner's speed (m/s); None on the first segment (no corner behind it)."""


def _legs(
    path: WaypointPath,
    p: GuidanceParams,
    corners: tuple[_Corner, ...],
    fillets: tuple[Fillet | None, ...],
) -> tuple[_Leg, ...]:
    """Each segment's leg, from the path, the parameters and the corner table."""
    segs = path.segments
    out: list[_Leg] = []
    for i, seg in enumerate(segs):
        end = corners[i + 1]
        start = corners[i]
        last = i + 1 >= len(segs)
        f = fillets[i] if fillets else None
        out.append(
            _Leg(
                start_ned_m=seg.start_ned_m,
                end_ned_m=seg.end_ned_m,
                length_m=seg.length_m,
                u=seg.u,
                yaw_rad=seg.yaw_rad,
                frame=_Frame(
                    u=seg.u, l=seg.l, w=seg.w, axis=_ZERO, rate_rad_s=0.0, arc_point_ned_m=None
                ),
                arc=_arc(f) if f is not None else None,
                end_radius_m=end.fixed_radius_m,
                eq5_angle_term=(
                    p.b_1_rad * (math.pi - 2.0 * end.angle_rad)
                    if end.fixed_radius_m is None
                    else 0.0
                ),
                switch_along_m=seg.length_m - end.lead_m,
                next_segment=segs[i + 1] if p.los_next_segment and not last else None,
                brake_along_m=seg.length_m - end.tangent_m,
                end_speed_m_s=(
                    p.corner_speed_min_ratio * 0.25 * p.speed_m_s if last else end.speed_m_s
                ),
                start_tangent_m=start.tangent_m,
                start_speed_m_s=start.speed_m_s if i > 0 else None,
            )
        )
    return tuple(out)


# --- one step ---


def step(
    g: Guidance, state: GuidanceState, pos_ned_m: Vec3, vel_ned_m_s: Vec3, dt_s: float
) -> tuple[GuidanceState, GuidanceOutput]:
    """Advance guidance by one control period.

    Parameters
    ----------
    g:
        The guidance (path, parameters, gains).
    state:
        The previous state (``initial_state`` at the start).
    pos_ned_m:
        Robot position P, local NED (m).
    vel_ned_m_s:
        The velocity the law acts on (m/s): the vehicle's velocity in the kinematic model; in
        the service, the last commanded velocity (a reference model, since a multicopter's
        measured velocity is noisy and near zero at hover). Zero means "no direction yet".
    dt_s:
        Control period (s), > 0: the new direction is the current one turned for ``dt_s``.

    Returns
    -------
    (GuidanceState, GuidanceOutput)

    Raises
    ------
    GuidanceError
        Non-finite position or velocity (or components that sum beyond the float range), or
        a non-positive ``dt_s``.

    References
    ----------
    Guo et al. (2023), Eqs. 2, 3, 5, 6, 14; corrections in ``gains`` and this module's doc.
    """
    px, py, pz = pos_ned_m
    vx, vy, vz = vel_ned_m_s
    # The sum is NaN or ±inf if any of the six is: one test covers all (it also refuses
    # values that add up beyond the float range, 1.8e308, which no vehicle's are).
    if not _isfinite(px + py + pz + vx + vy + vz):
        raise GuidanceError(
            f"guidance input is not finite (or beyond 1e308): pos {pos_ned_m}, vel {vel_ned_m_s}"
        )
    if not dt_s > 0.0:
        raise GuidanceError(f"guidance dt_s must be > 0, got {dt_s}")
    if state.done:
        return _hold(state, g, pos_ned_m, -1)
    speed_now = _sqrt(vx * vx + vy * vy + vz * vz)
    # Eq. 5's speed: the robot's, or cruise while it has none.
    v_for_radius = speed_now if speed_now > _MIN_DIRECTION_SPEED_M_S else g._limits.speed_m_s

    # --- switcher (Eq. 3 / Eq. 5, plus the missed-circle rule), one waypoint per step ---
    track = _track(g, state.segment, pos_ned_m, v_for_radius)
    switched_at = -1
    if track.reached:
        switched_at = track.segment + 1
        if switched_at >= len(g._legs):
            return _hold(state, g, pos_ned_m, switched_at)
        track = _track(g, switched_at, pos_ned_m, v_for_radius)

    # --- the path frame: the segment's, or on the corner arc at its start, turned along it ---
    leg = track.leg
    frame = leg.frame
    arc = leg.arc
    if arc is not None and track.along_m < arc.tangent_m:
        frame = _arc_frame(frame, arc, pos_ned_m, vel_ned_m_s, speed_now, g._limits.speed_m_s)

    out = _law(
        g._limits,
        track,
        frame,
        pos_ned_m=pos_ned_m,
        vel_ned_m_s=vel_ned_m_s,
        speed_now_m_s=speed_now,
        dt_s=dt_s,
        switched_at=switched_at,
    )
    # No switch: the state is unchanged (and immutable), no new object needed.
    return (state if switched_at < 0 else GuidanceState(segment=track.segment)), out


def _hold(
    state: GuidanceState, g: Guidance, pos: Vec3, switched_at: int
) -> tuple[GuidanceState, GuidanceOutput]:
    """The path is complete: zero velocity at the last waypoint, and ``done`` from now on."""
    leg = g._legs[state.segment]
    end = leg.end_ned_m
    d_end = _sqrt((pos[0] - end[0]) ** 2 + (pos[1] - end[1]) ** 2 + (pos[2] - end[2]) ** 2)
    out = _new_output(
        vel_ned_m_s=_ZERO,
        accel_ned_m_s2=_ZERO,
        yaw_rad=leg.yaw_rad,
        speed_m_s=0.0,
        segment=state.segment,
        switched_at=switched_at,
        done=True,
        proj_ned_m=end,
        los_ned_m=end,
        d_e_m=0.0,
        h_e_m=0.0,
        psi_e_rad=0.0,
        gamma_e_rad=0.0,
        acceptance_radius_m=0.0,
        dist_to_wp_m=d_end,
    )
    return GuidanceState(segment=state.segment, done=True), out


@dataclass(slots=True)
class _Track:
    """The robot's progress along one segment, and the switcher's verdict on the segment's end.

    ``_track`` fills one in, field by field, and nothing changes it after. Calling the class
    with keywords would cost about 7 % of a step more (CPython packs them into a dict first),
    and a frozen one about 20 % (its ``__init__`` sets each field through
    ``object.__setattr__``).
    """

    segment: int
    """The segment's index."""
    leg: _Leg
    """The segment's record."""
    along_m: float
    """t: along-track distance from the segment's start to the robot's projection (m)."""
    proj_along_m: float
    """t clamped to the segment, [0, length] (m)."""
    proj_ned_m: Vec3
    """P', the segment's point at ``proj_along_m``."""
    dist_to_wp_m: float
    """Distance from the robot to the waypoint ending the segment (m)."""
    acceptance_radius_m: float
    """That waypoint's acceptance radius (m)."""
    reached: bool
    """That waypoint is reached: the robot is in its circle, or past it near the line."""


def _track(g: Guidance, segment: int, pos_ned_m: Vec3, speed_m_s: float) -> _Track:
    """Where the robot is along ``segment``, and whether the waypoint ending it is reached.

    Reached: inside its acceptance circle (Eq. 3, or Eq. 5 at ``speed_m_s``), or past it
    along-track (less the fillet's lead) near the line (``_near_line``).
    """
    leg = g._legs[segment]
    px, py, pz = pos_ned_m
    sx, sy, sz = leg.start_ned_m
    ux, uy, uz = leg.u
    ex, ey, ez = leg.end_ned_m
    length = leg.length_m
    rx, ry, rz = px - sx, py - sy, pz - sz
    t = rx * ux + ry * uy + rz * uz
    dx, dy, dz = px - ex, py - ey, pz - ez
    d_wp = _sqrt(dx * dx + dy * dy + dz * dz)  # x * x: pow(x, 2) to the bit, without the call
    radius = leg.end_radius_m
    if radius is None:
        # Eq. 5 (``switching.adaptive_radius_m``), written out: R0 + k sig(a V + b θ_it),
        # at least R_min, with sig(x) = 2/(1 + e^-x) - 1 (-1 below x = -60).
        k = g._limits
        x = k.a_s_m * speed_m_s + leg.eq5_angle_term
        radius = k.r0_m + k.k_m * (-1.0 if x < -60.0 else 2.0 / (1.0 + _exp(-x)) - 1.0)
        r_min = k.r_min_m
        radius = r_min if r_min > radius else radius
    # P' on the segment itself (the paper's projection point): beyond P_i it is P_i, so a
    # robot past the end comes back to P_i instead of following the line's extension.
    tp = t if t > 0.0 else 0.0
    tp = tp if tp < length else length
    track = _object_new(_Track)
    track.segment = segment
    track.leg = leg
    track.along_m = t
    track.proj_along_m = tp
    track.proj_ned_m = (sx + tp * ux, sy + tp * uy, sz + tp * uz)
    track.dist_to_wp_m = d_wp
    track.acceptance_radius_m = radius
    track.reached = d_wp <= radius or (
        t >= leg.switch_along_m and _near_line(leg.u, rx, ry, rz, t, radius, g._limits.lookahead_m)
    )
    return track


def _near_line(
    u: Vec3, rx: float, ry: float, rz: float, t: float, radius: float, lookahead_m: float
) -> bool:
    """Whether the robot is close enough to the segment's line for the missed-circle rule.

    Passing P_i along-track switches only near the line (within twice the larger of the circle
    and the lookahead); a robot far off the path first closes on the current segment, whose
    LOS point is clamped at P_i, so no waypoint is skipped however far away it starts.
    """
    ox, oy, oz = rx - t * u[0], ry - t * u[1], rz - t * u[2]
    gate = 2.0 * (lookahead_m if lookahead_m > radius else radius)
    return ox * ox + oy * oy + oz * oz <= gate * gate


def _arc_frame(
    segment_frame: _Frame,
    arc: _Arc,
    pos_ned_m: Vec3,
    vel_ned_m_s: Vec3,
    speed_now_m_s: float,
    cruise_m_s: float,
) -> _Frame:
    """On the corner arc (``fillet``): the frame turns with the robot's angle φ along it.

    The reference is the arc's nearest point, and the arc's turn rate is fed forward: the frame
    turns at the robot's angular rate, its along-track speed over its in-plane radius (at
    least half the arc's radius). Once φ is past the arc's end, the segment's own frame.
    """
    phi, rp = arc_angle_rad(arc.fillet, pos_ned_m)
    if phi >= arc.turn_rad:
        return segment_frame
    phi = phi if phi > 0.0 else 0.0
    c, s_ = _cos(phi), _sin(phi)
    one_minus_c = 1.0 - c
    ax = arc.axis
    u = _turned(arc.u_in, ax, c, s_, one_minus_c)
    rho = _turned(arc.rho_entry, ax, c, s_, one_minus_c)
    cx, cy, cz = arc.center_ned_m
    r = arc.radius_m
    vx, vy, vz = vel_ned_m_s
    ux, uy, uz = u
    v_along = (
        vx * ux + vy * uy + vz * uz if speed_now_m_s > _MIN_DIRECTION_SPEED_M_S else cruise_m_s
    )
    half_r = arc.half_radius_m
    frame = _object_new(_Frame)
    frame.u = u
    frame.l = _turned(arc.l_in, ax, c, s_, one_minus_c)
    frame.w = _turned(arc.w_in, ax, c, s_, one_minus_c)
    frame.axis = ax
    frame.rate_rad_s = (0.0 if v_along < 0.0 else v_along) / (half_r if half_r > rp else rp)
    frame.arc_point_ned_m = (cx + r * rho[0], cy + r * rho[1], cz + r * rho[2])
    return frame


def _turned(v: _Turning, axis: Vec3, c: float, s: float, one_minus_c: float) -> Vec3:
    """v turned about the unit ``axis`` by the angle of cosine c, sine s: Rodrigues' formula
    v c + (k × v) s + k (k·v)(1 - c), with k × v and k·v from the table (``_turning``)."""
    (vx, vy, vz), (cx, cy, cz), kv = v
    kx, ky, kz = axis
    k1 = kv * one_minus_c
    return (vx * c + cx * s + kx * k1, vy * c + cy * s + ky * k1, vz * c + cz * s + kz * k1)


def _law(
    k: _Limits,
    track: _Track,
    frame: _Frame,
    *,
    pos_ned_m: Vec3,
    vel_ned_m_s: Vec3,
    speed_now_m_s: float,
    dt_s: float,
    switched_at: int,
) -> GuidanceOutput:
    """The heading reference and the state-feedback law, in the frame (u, l, w).

    Each plane's reference angle is carried as a direction in that plane, (cos, sin) up to a
    positive factor: ψ_ref = atan2(a_l, a_u) and γ_ref = atan2(b_w, b_h) with b_h >= 0. The law
    needs only the reference's slope (``_desired_slope``), the direction n_des only the cosine
    and sine of ψ_des and γ_des, and ψ_e, γ_e are the angles between the reference and the
    robot's direction: so no angle is formed and turned back into a tangent, a cosine or a
    sine. The values are the angle formulation's to rounding.
    """
    px, py, pz = pos_ned_m
    ux, uy, uz = frame.u
    lx, ly, lz = frame.l
    wx, wy, wz = frame.w

    # --- errors in the path frame, from the reference point: P', or the arc's point ---
    ref_ned_m = frame.arc_point_ned_m
    if ref_ned_m is None:
        ref_ned_m = track.proj_ned_m
    qx, qy, qz = ref_ned_m
    dx, dy, dz = qx - px, qy - py, qz - pz
    d_e = dx * lx + dy * ly + dz * lz
    h_e = dx * wx + dy * wy + dz * wz
    los_ned_m = _los_point(k, track, frame, ref_ned_m, pos_ned_m, dx * dx + dy * dy + dz * dz)

    # --- reference directions: Eq. 6, the LOS vector's, or a blend of their angles ---
    if k.eq6_alone:
        # Eq. 6: n ∝ m·(P' - P) + u (P' - P is perpendicular to u), so in the two planes:
        md_e = k.m_1_m * d_e
        a_u, a_l = 1.0, md_e
        b_h, b_w = _hypot(1.0, md_e), k.m_1_m * h_e
    else:
        lpx, lpy, lpz = los_ned_m
        # LOS vector in the path frame.
        lvx, lvy, lvz = lpx - px, lpy - py, lpz - pz
        a_u = lvx * ux + lvy * uy + lvz * uz
        a_l = lvx * lx + lvy * ly + lvz * lz
        b_w = lvx * wx + lvy * wy + lvz * wz
        b_h = _hypot(a_u, a_l)
        if k.eq6_heading:
            # b·ψ_6 + (1 - b)·ψ_LOS, and the same for γ: a blend of angles.
            m = k.m_1_m
            md_e = m * d_e
            b = k.heading_blend
            b_los = k.los_blend
            psi_ref = b * _atan2(md_e, 1.0) + b_los * _atan2(a_l, a_u)
            gam_ref = b * _atan2(m * h_e, _hypot(1.0, md_e)) + b_los * _atan2(b_w, b_h)
            a_u, a_l = _cos(psi_ref), _sin(psi_ref)
            b_h, b_w = _cos(gam_ref), _sin(gam_ref)

    # --- state-feedback law (Eq. 14, corrected and bounded): n_des ---
    smax = k.max_approach_slope
    tan_psi = _desired_slope(a_u, a_l, k.lateral_cross_track_rad_m * d_e, d_e, smax)
    tan_gam = _desired_slope(b_h, b_w, k.normal_cross_track_rad_m * h_e, h_e, smax)
    cgd = 1.0 / _sqrt(1.0 + tan_gam * tan_gam)
    sgd = tan_gam * cgd
    cpd = cgd / _sqrt(1.0 + tan_psi * tan_psi)
    spd = tan_psi * cpd
    # n_des: the desired direction; n: the current one (n_des while the robot has none).
    dnx = cpd * ux + spd * lx + sgd * wx
    dny = cpd * uy + spd * ly + sgd * wy
    dnz = cpd * uz + spd * lz + sgd * wz
    if speed_now_m_s > _MIN_DIRECTION_SPEED_M_S:
        vx, vy, vz = vel_ned_m_s
        nx, ny, nz = vx / speed_now_m_s, vy / speed_now_m_s, vz / speed_now_m_s
    else:
        nx, ny, nz = dnx, dny, dnz
    n_u = nx * ux + ny * uy + nz * uz
    n_l = nx * lx + ny * ly + nz * lz
    n_w = nx * wx + ny * wy + nz * wz

    # --- speed (optional corner profile), the turn, and outputs ---
    v = _profile_speed_m_s(k, track, frame) if k.corner_speed else k.speed_m_s
    nx, ny, nz, ax, ay, az = _turn(k, frame, v, dt_s, nx, ny, nz, dnx, dny, dnz)
    if speed_now_m_s > _MIN_DIRECTION_SPEED_M_S and v != speed_now_m_s:
        # Along-track acceleration towards the commanded speed (the speed profile's a_x),
        # over at least 0.2 s, bounded to ±a_max.
        a_x = (v - speed_now_m_s) / (0.2 if dt_s < 0.2 else dt_s)
        amx = k.max_accel_m_s2
        a_x = amx if a_x > amx else (-amx if a_x < -amx else a_x)
        a_n = a_x / speed_now_m_s  # a_x along the current direction n = v / |v|
        vx, vy, vz = vel_ned_m_s
        ax, ay, az = ax + a_n * vx, ay + a_n * vy, az + a_n * vz
    # ψ_e = ψ_ref - ψ, wrapped to (-π, π], and γ_e = γ_ref - γ: the angles from the robot's
    # direction (n_u, n_l) and (|n_u, n_l|, n_w) to the references.
    n_h = _hypot(n_u, n_l)
    return _new_output(
        vel_ned_m_s=(v * nx, v * ny, v * nz),
        accel_ned_m_s2=(ax, ay, az),
        yaw_rad=track.leg.yaw_rad,
        speed_m_s=v,
        segment=track.segment,
        switched_at=switched_at,
        done=False,
        proj_ned_m=ref_ned_m,
        los_ned_m=los_ned_m,
        d_e_m=d_e,
        h_e_m=h_e,
        psi_e_rad=(
            _atan2(a_l * n_u - a_u * n_l, a_u * n_u + a_l * n_l)
            if n_h > 0.0
            else _atan2(a_l, a_u)  # flying along w: ψ is 0
        ),
        gamma_e_rad=_atan2(b_w * n_h - b_h * n_w, b_h * n_h + b_w * n_w),
        acceptance_radius_m=track.acceptance_radius_m,
        dist_to_wp_m=track.dist_to_wp_m,
    )


def _los_point(
    k: _Limits, track: _Track, frame: _Frame, ref_ned_m: Vec3, pos_ned_m: Vec3, d_sq_m2: float
) -> Vec3:
    """P_LOS (Eq. 2): sqrt(Δ² - d²) ahead of the reference point, with its fallbacks.

    d is the robot's distance to the reference point (``d_sq_m2`` = d²); farther than Δ,
    P_LOS is that point. On the arc P_LOS is on the arc's tangent; on the segment it is
    clamped at P_i, or (with ``los_next_segment``) continued on the next segment.
    """
    d2 = k.lookahead_sq_m2
    along = _sqrt(d2 - d_sq_m2) if d_sq_m2 < d2 else 0.0
    ux, uy, uz = frame.u
    if frame.arc_point_ned_m is not None:
        qx, qy, qz = ref_ned_m
        return (qx + along * ux, qy + along * uy, qz + along * uz)
    leg = track.leg
    t_los = track.proj_along_m + along
    if t_los <= leg.length_m:
        sx, sy, sz = leg.start_ned_m
        return (sx + t_los * ux, sy + t_los * uy, sz + t_los * uz)
    nxt = leg.next_segment
    if nxt is not None:
        px, py, pz = pos_ned_m
        nsx, nsy, nsz = nxt.start_ned_m
        nux, nuy, nuz = nxt.u
        # Sphere |P_i + s·u_next - P| = Δ, forward root s >= 0 (P_i is inside the sphere here),
        # at most the next segment's length.
        ox, oy, oz = nsx - px, nsy - py, nsz - pz
        bq = ox * nux + oy * nuy + oz * nuz
        cq = ox * ox + oy * oy + oz * oz - d2
        disc = bq * bq - cq
        s = -bq + _sqrt(disc) if disc > 0.0 else 0.0
        s = 0.0 if s < 0.0 else s
        n_len = nxt.length_m
        s = n_len if n_len < s else s
        return (nsx + s * nux, nsy + s * nuy, nsz + s * nuz)
    return leg.end_ned_m


def _desired_slope(
    ref_along: float, ref_side: float, term_rad: float, dist_m: float, max_slope: float
) -> float:
    """tan ψ_des = tan ψ_ref + (k1/k2) d_e: the law's cross-track term, bounded.

    ψ_ref = atan2(``ref_side``, ``ref_along``). The linearisation of ψ_des is ψ_ref + (k1/k2)
    d_e, the placed law. Far from the path tan ψ_ref grows without bound (the reference points
    at the path), so the cross-track term can never turn the robot away from the path nor make
    it circle in place; a reference at or beyond ±90° (pointing back along the path) is the
    bound itself.
    k1 is negative for slow poles at high speed; then the sum is kept on the path's side
    (``dist_m``'s sign): near the path the placed design already is (1/Δ + k1/k2 > 0), far off
    this stops the term from steering away. The slope is bounded to ±``max_slope``, the tangent
    of ``max_approach_angle_rad``. The same serves γ_des with (h_e, γ_ref).
    """
    if ref_along > 0.0:
        x = ref_side / ref_along + term_rad
    elif ref_along < 0.0 or ref_side != 0.0:
        return max_slope if ref_side >= 0.0 else -max_slope
    else:
        x = term_rad  # no reference direction (the robot at P_LOS): its angle is 0
    if x * dist_m < 0.0:
        return 0.0
    return max_slope if x > max_slope else (-max_slope if x < -max_slope else x)


def _turn(
    k: _Limits,
    frame: _Frame,
    v: float,
    dt_s: float,
    nx: float,
    ny: float,
    nz: float,
    dnx: float,
    dny: float,
    dnz: float,
) -> tuple[float, float, float, float, float, float]:
    """The two planes' laws as one turn of the direction n towards n_des: the new direction
    after ``dt_s`` and the acceleration of the velocity V·n, V (Ω × n).

    The rate is k2 times the angle between them, bounded to ``max_turn_rate_rad_s``, about
    n × n_des. Near the path this is exactly ω = k2 (ψ_des - ψ) in the lateral plane and
    k3 (γ_des - γ) in the normal one; far from it, it has no pole (no singularity when the
    robot flies along ±w) and always turns the short way. On a segment the turn is in the plane
    of n and n_des: with e the unit vector of that plane normal to n (n_des less its part along
    n), Ω × n = rate·e and n turns to n cos(rate·dt) + e sin(rate·dt). On an arc the frame's
    own rate is added about the arc's axis, and n is turned by Rodrigues' formula.
    """
    cos_a = nx * dnx + ny * dny + nz * dnz
    ex, ey, ez = dnx - cos_a * nx, dny - cos_a * ny, dnz - cos_a * nz
    sin_a = _sqrt(ex * ex + ey * ey + ez * ez)
    rate = k.turn_gain_1_s * _atan2(sin_a, cos_a)
    wmax = k.max_turn_rate_rad_s
    rate = wmax if rate > wmax else rate
    fr = frame.rate_rad_s
    if sin_a > 1e-9:
        ex, ey, ez = ex / sin_a, ey / sin_a, ez / sin_a
        if fr == 0.0:
            turn = rate * dt_s
            c = _cos(turn)
            s_ = _sin(turn)
            vr = v * rate
            return (nx * c + ex * s_, ny * c + ey * s_, nz * c + ez * s_, vr * ex, vr * ey, vr * ez)
        # The turn's unit axis, n × e (= n × n_des / sin a).
        kx, ky, kz = ny * ez - nz * ey, nz * ex - nx * ez, nx * ey - ny * ex
    elif cos_a < 0.0:
        # Exactly backwards: turn about the frame's normal axis.
        kx, ky, kz = frame.w
    else:
        kx = ky = kz = 0.0
    # Ω = rate·k; on an arc the frame turns about its axis too, and the direction with it
    # (feed-forward; the axis is zero on a segment).
    fx, fy, fz = frame.axis
    ox, oy, oz = rate * kx + fr * fx, rate * ky + fr * fy, rate * kz + fr * fz
    ax, ay, az = v * (oy * nz - oz * ny), v * (oz * nx - ox * nz), v * (ox * ny - oy * nx)
    om = _sqrt(ox * ox + oy * oy + oz * oz)
    if om > 0.0:
        # n turned by |Ω|·dt about Ω/|Ω|: Rodrigues' formula (``fillet.rotate``, written out).
        turn = om * dt_s
        c = _cos(turn)
        s_ = _sin(turn)
        kx, ky, kz = ox / om, oy / om, oz / om
        k1 = (kx * nx + ky * ny + kz * nz) * (1.0 - c)
        nx, ny, nz = (
            nx * c + (ky * nz - kz * ny) * s_ + kx * k1,
            ny * c + (kz * nx - kx * nz) * s_ + ky * k1,
            nz * c + (kx * ny - ky * nx) * s_ + kz * k1,
        )
    return (nx, ny, nz, ax, ay, az)


def _profile_speed_m_s(k: _Limits, track: _Track, frame: _Frame) -> float:
    """The ``corner_speed`` profile: slow into a corner and speed up out of it, at a_max.

    v = min(V, sqrt(v_next² + 2 a_max s_to_go), sqrt(v_prev² + 2 a_max s_gone)): braking to
    the next corner's speed by its arc's entry (a crawl at the last waypoint), and speeding up
    from the previous corner's after its arc (that speed on the arc itself).
    """
    leg = track.leg
    amax = k.max_accel_m_s2
    v = k.speed_m_s
    t = track.along_m
    v_next = leg.end_speed_m_s
    to_go = leg.brake_along_m - t
    to_go = 0.0 if to_go < 0.0 else to_go
    v_brake = _sqrt(v_next * v_next + 2.0 * amax * to_go)
    v = v_brake if v_brake < v else v
    v_prev = leg.start_speed_m_s
    if v_prev is not None:
        gone = t - leg.start_tangent_m
        if frame.rate_rad_s != 0.0 or gone < 0.0:
            v = v_prev if v_prev < v else v
        else:
            v_out = _sqrt(v_prev * v_prev + 2.0 * amax * gone)
            v = v_out if v_out < v else v
    return v
