"""One guidance step: the state-feedback law of Guo et al. (2023), Eq. 14, corrected and bounded.

``step`` is a pure function of the guidance (path, parameters, gains), its small state (the
current segment) and the vehicle's position and velocity; ``dt_s`` is an argument. It returns
the new state and a ``GuidanceOutput``: a velocity setpoint (NED), the acceleration
feed-forward, a yaw, and the diagnostics that telemetry publishes. O(1) in the number of waypoints.

A step, stage by stage (each module's docstring has its equations and what was changed):

1. ``track``: the robot's progress along the current segment and the switcher's verdict on its
   end (Eq. 3 / Eq. 5 from ``switching``, plus the missed-circle rule), one waypoint per step;
   after a switch, the same for the next segment. Then the path frame (u along, l lateral,
   w normal; see ``path``): the segment's own, or on a corner arc (``fillet``, the ``improved``
   method) the frame turned with the robot along the arc, with the arc's turn rate fed forward;
   the errors d_e, h_e from the reference point; and the LOS point (Eq. 2). Working in the
   path frame, a vertical climb has no singularity.
2. ``heading``: each plane's reference angle, ψ_ref and γ_ref: the LOS angle, or Eq. 6 blended
   with it by ``heading_blend``.
3. This module: the law (Eq. 14, below) turns the velocity's direction towards the desired one.
4. ``speed``: cruise, or (``corner_speed``) a profile slowing into and speeding out of corners
   at ``max_accel_m_s2``; the along-track acceleration is part of the feed-forward.

The law (Eq. 14, signs corrected, see ``gains``): ω = k1 d_e + k2 ψ_e, written as
ω = k2 (ψ_des - ψ) with ψ_des = atan(tan ψ_ref + (k1/k2) d_e) (linearised: ψ_ref + (k1/k2) d_e,
the placed law; far off, the reference dominates, see ``desired_angle_rad``), and the two planes'
turns applied as one rotation of the direction (``turn``). ψ_des is bounded to
±``max_approach_angle_rad`` (< 90°) and ω to ±``max_turn_rate_rad_s``. Literally, once
|k1 d_e| > k2 π no heading zeroes ω and the robot circles in place; bounded, it always closes on
the path while moving forward, from any offset. Near the path (the linear region) the law is
exactly the placed one. The vertical plane is the same with (h_e, γ_e).

Not in the paper, optional (``cross_track_integral``, off by default): integral action on d_e as
in integral LOS (Børhaug, Pettersen and Fossen 2008), so a steady crosswind leaves no standing
offset on a straight leg; its σ is the one value of ``GuidanceState`` besides the segment, reset
on a switch and frozen on an arc and while the turn is at its bound (``_integrated_sigma``).

What is derived once, when the ``Guidance`` is built: the gains (pole placement, ``gains``), the
corner arcs (``fillet``) and each waypoint's switching radius and corner speed
(``tables.corner_table``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple

from fplir_companion.errors import GuidanceError
from fplir_companion.guidance.fillet import Fillet, make_fillets, rotate
from fplir_companion.guidance.gains import PlaneGains, desired_poles, place_gains
from fplir_companion.guidance.heading import direction_angle_rad, reference_angles_rad
from fplir_companion.guidance.params import GuidanceParams
from fplir_companion.guidance.path import WaypointPath, nearest_segment
from fplir_companion.guidance.speed import (
    along_track_accel_m_s2,
    corner_speed_m_s,
    end_crawl_m_s,
    profile_speed_m_s,
)
from fplir_companion.guidance.tables import Corner, Frame, corner_table, segment_frames
from fplir_companion.guidance.track import (
    MIN_DIRECTION_SPEED_M_S,
    Progress,
    acceptance_radius_m,
    arc_frame,
    cross_track_m,
    los_point,
    progress,
    reference_point,
)
from fplir_companion.guidance.vec import Vec3, add_scaled, dist, is_finite, norm

__all__ = [
    "Guidance",
    "GuidanceOutput",
    "GuidanceState",
    "acceptance_radius_m",
    "commanded_speed_m_s",
    "corner_speed_m_s",
    "desired_angle_rad",
    "initial_state",
    "make_guidance",
    "step",
    "turn",
]

_ZERO: Vec3 = (0.0, 0.0, 0.0)

_HALF_PI = 0.5 * math.pi

#: Below this sine of the angle between n and n_des the two count as parallel (no turn axis).
_PARALLEL_SIN = 1e-9


class GuidanceState(NamedTuple):
    """What guidance remembers between steps.

    Attributes
    ----------
    segment:
        Index of the current segment (0-based; segment i runs from waypoint i to i + 1).
    done:
        True once the last waypoint is reached.
    integral_sigma:
        σ of the cross-track integral (``cross_track_integral``); 0 when it is off, at the
        start, after a hand-over (a new state) and after every switch.
    """

    segment: int
    done: bool = False
    integral_sigma: float = 0.0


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
    """P': projection of the robot on the current segment's line (on an arc, the arc's point)."""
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
    target_ned_m: Vec3 | None = None
    """With ``trajectory`` setpoints, the position target sent with the velocity (the
    reference point of ``reference``, or the point a hold holds at); None: velocity only."""


def held_output(
    pos_ned_m: Vec3,
    point_ned_m: Vec3,
    vel_ned_m_s: Vec3,
    yaw_rad: float,
    segment: int,
    *,
    switched_at: int = -1,
    done: bool = False,
) -> GuidanceOutput:
    """The output of a step that holds the robot at ``point_ned_m`` rather than following the
    path (the end of the path, a timed hold at a waypoint, an operator's pause): ``vel_ned_m_s``
    towards the point, no turn, the point as P' and P_LOS, no error terms."""
    return GuidanceOutput(
        vel_ned_m_s=vel_ned_m_s,
        accel_ned_m_s2=_ZERO,
        yaw_rad=yaw_rad,
        speed_m_s=math.sqrt(sum(v * v for v in vel_ned_m_s)),
        segment=segment,
        switched_at=switched_at,
        done=done,
        proj_ned_m=point_ned_m,
        los_ned_m=point_ned_m,
        d_e_m=0.0,
        h_e_m=0.0,
        psi_e_rad=0.0,
        gamma_e_rad=0.0,
        acceptance_radius_m=0.0,
        dist_to_wp_m=dist(pos_ned_m, point_ned_m),
    )


@dataclass(frozen=True, slots=True)
class Guidance:
    """A path with its parameters and designed gains; build it with ``make_guidance``.

    ``corners`` (``tables.corner_table``) and ``frames`` (``tables.segment_frames``) are derived
    from the rest when it is built.
    """

    path: WaypointPath
    params: GuidanceParams
    horizontal: PlaneGains
    vertical: PlaneGains
    fillets: tuple[Fillet | None, ...]
    corners: tuple[Corner, ...] = field(init=False, repr=False, compare=False)
    frames: tuple[Frame, ...] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "corners", corner_table(self.path, self.params, self.fillets))
        object.__setattr__(self, "frames", segment_frames(self.path))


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


def initial_state(g: Guidance, pos_ned_m: Vec3 | None = None) -> GuidanceState:
    """State at the start: segment 0, or the segment nearest ``pos_ned_m`` (a hand-over)."""
    if pos_ned_m is None:
        return GuidanceState(segment=0)
    return GuidanceState(segment=nearest_segment(g.path, pos_ned_m))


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
        Non-finite position or velocity, or a non-positive ``dt_s``.

    References
    ----------
    Guo et al. (2023), Eqs. 2, 3, 5, 6, 14; corrections in ``gains`` and this module's doc.
    """
    if not (is_finite(pos_ned_m) and is_finite(vel_ned_m_s)):
        raise GuidanceError(f"guidance input is not finite: pos {pos_ned_m}, vel {vel_ned_m_s}")
    if not dt_s > 0.0:
        raise GuidanceError(f"guidance dt_s must be > 0, got {dt_s}")
    if state.done:
        return _hold(g, state.segment, pos_ned_m, -1)
    p = g.params
    segments = g.path.segments
    speed_now = norm(vel_ned_m_s)
    # Eq. 5's speed: the robot's, or cruise while it has none.
    v_for_radius = speed_now if speed_now > MIN_DIRECTION_SPEED_M_S else p.speed_m_s

    # Switcher (Eq. 3 / Eq. 5, plus the missed-circle rule), one waypoint per step.
    prog = _progress(g, state.segment, pos_ned_m, v_for_radius)
    switched_at = -1
    if prog.reached:
        switched_at = prog.segment + 1
        if switched_at >= len(segments):
            return _hold(g, state.segment, pos_ned_m, switched_at)
        prog = _progress(g, switched_at, pos_ned_m, v_for_radius)
    i = prog.segment
    seg = segments[i]

    # The path frame: the segment's, or on the corner arc at its start, turned along it.
    frame = g.frames[i]
    arc = g.corners[i].fillet
    if arc is not None and prog.along_m < arc.tangent_m:
        frame = arc_frame(frame, arc, pos_ned_m, vel_ned_m_s, speed_now, p.speed_m_s)

    ref_ned_m = reference_point(prog, frame)
    d_e, h_e = cross_track_m(frame, ref_ned_m, pos_ned_m)
    next_seg = segments[i + 1] if p.los_next_segment and i + 1 < len(segments) else None
    los_ned_m = los_point(p, seg, next_seg, prog, frame, ref_ned_m, pos_ned_m)
    psi_ref, gamma_ref = reference_angles_rad(p, frame, los_ned_m, pos_ned_m, d_e, h_e)
    # Integral LOS: κ σ is added to d_e as a LOS offset (σ reset on a switch).
    sigma = state.integral_sigma if switched_at < 0 else 0.0
    integral_m = p.integral_kappa_m * sigma if p.cross_track_integral else 0.0
    n_des = desired_direction(g, frame, psi_ref, gamma_ref, d_e, h_e, integral_m)

    # n: the current direction (n_des while the robot has none).
    moving = speed_now > MIN_DIRECTION_SPEED_M_S
    n = (
        (vel_ned_m_s[0] / speed_now, vel_ned_m_s[1] / speed_now, vel_ned_m_s[2] / speed_now)
        if moving
        else n_des
    )
    v = commanded_speed_m_s(g, prog.segment, prog.along_m)
    n_new, accel, saturated = turn(g, frame, v, dt_s, n, n_des)
    if p.cross_track_integral and frame.arc_point_ned_m is None and not saturated:
        sigma = _integrated_sigma(p, sigma, d_e, d_e + integral_m, v, dt_s)
    if moving and v != speed_now:
        # The speed profile's along-track acceleration, along the current direction n = v/|v|.
        a_x = along_track_accel_m_s2(p, v, speed_now, dt_s)
        accel = add_scaled(accel, vel_ned_m_s, a_x / speed_now)
    psi_e, gamma_e = _angle_errors_rad(frame, n, psi_ref, gamma_ref)
    out = GuidanceOutput(
        vel_ned_m_s=(v * n_new[0], v * n_new[1], v * n_new[2]),
        accel_ned_m_s2=accel,
        yaw_rad=seg.yaw_rad,
        speed_m_s=v,
        segment=i,
        switched_at=switched_at,
        done=False,
        proj_ned_m=ref_ned_m,
        los_ned_m=los_ned_m,
        d_e_m=d_e,
        h_e_m=h_e,
        psi_e_rad=psi_e,
        gamma_e_rad=gamma_e,
        acceptance_radius_m=prog.acceptance_radius_m,
        dist_to_wp_m=prog.dist_to_wp_m,
    )
    if switched_at < 0 and sigma == state.integral_sigma:
        return state, out
    return GuidanceState(segment=i, integral_sigma=sigma), out


def _integrated_sigma(
    p: GuidanceParams, sigma: float, d_e_m: float, d_law_m: float, v_m_s: float, dt_s: float
) -> float:
    """σ after ``dt_s``: σ̇ = V d_e / ((d_e + κ σ)² + Δ²) (integral LOS, Børhaug, Pettersen and
    Fossen 2008), the denominator slowing the integration far from the path; |κ σ| bounded
    by ``integral_max_m``."""
    delta = p.lookahead_m
    sigma += dt_s * v_m_s * d_e_m / (d_law_m * d_law_m + delta * delta)
    bound = p.integral_max_m / p.integral_kappa_m
    return max(-bound, min(bound, sigma))


def _progress(g: Guidance, segment: int, pos_ned_m: Vec3, speed_m_s: float) -> Progress:
    """``track.progress`` on the guidance's segment ``segment``, with the corner ending it."""
    return progress(
        g.params, g.path.segments[segment], segment, g.corners[segment + 1], pos_ned_m, speed_m_s
    )


def _hold(
    g: Guidance, segment: int, pos_ned_m: Vec3, switched_at: int
) -> tuple[GuidanceState, GuidanceOutput]:
    """The path is complete: zero velocity at the last waypoint, and ``done`` from now on."""
    seg = g.path.segments[segment]
    out = held_output(
        pos_ned_m, seg.end_ned_m, _ZERO, seg.yaw_rad, segment, switched_at=switched_at, done=True
    )
    return GuidanceState(segment=segment, done=True), out


def desired_angle_rad(
    ref_rad: float, cross_track_rad: float, dist_m: float, max_angle_rad: float
) -> float:
    """ψ_des = atan(tan ψ_ref + (k1/k2) d_e): Eq. 14's cross-track term, bounded.

    ``cross_track_rad`` is (k1/k2) d_e, ``dist_m`` is d_e. The linearisation of ψ_des is
    ψ_ref + (k1/k2) d_e, the placed law. Far from the path tan ψ_ref grows without bound (the
    reference points at the path), so the cross-track term can never turn the robot away from
    the path nor make it circle in place; a reference at or beyond ±90° (pointing back along
    the path) is the bound itself.
    k1 is negative for slow poles at high speed; then the sum is kept on the path's side
    (``dist_m``'s sign): near the path the placed design already is (1/Δ + k1/k2 > 0), far off
    this stops the term from steering away. The angle is bounded to ±``max_angle_rad``
    (``max_approach_angle_rad``, < 90°). The same serves γ_des with (h_e, γ_ref).
    """
    if not -_HALF_PI < ref_rad < _HALF_PI:
        return max_angle_rad if ref_rad > 0.0 else -max_angle_rad
    x = math.tan(ref_rad) + cross_track_rad
    if x * dist_m < 0.0:
        return 0.0
    a = math.atan(x)
    return max_angle_rad if a > max_angle_rad else (-max_angle_rad if a < -max_angle_rad else a)


def desired_direction(
    g: Guidance,
    frame: Frame,
    psi_ref_rad: float,
    gamma_ref_rad: float,
    d_e_m: float,
    h_e_m: float,
    integral_m: float = 0.0,
) -> Vec3:
    """n_des: the unit direction at ψ_des in the lateral plane and γ_des in the normal one (NED).

    n_des = cos γ_des (cos ψ_des u + sin ψ_des l) + sin γ_des w, with each angle from
    ``desired_angle_rad`` and its plane's k1/k2 (``gains``: the vertical plane has the same
    two-gain design as the lateral one, where the paper's Eq. 13 has one gain). With the
    cross-track integral, κ σ = ``integral_m`` offsets the lateral error as in integral LOS,
    atan((d_e + κ σ)/Δ): κ σ/Δ is added to tan ψ_des, and the side the sum is kept on is that
    of d_e + κ σ.
    """
    max_angle = g.params.max_approach_angle_rad
    lateral = g.horizontal.k_d_rad_s_m / g.horizontal.k_angle_1_s
    normal = g.vertical.k_d_rad_s_m / g.vertical.k_angle_1_s
    if integral_m == 0.0:
        psi = desired_angle_rad(psi_ref_rad, lateral * d_e_m, d_e_m, max_angle)
    else:
        term = lateral * d_e_m + integral_m / g.params.lookahead_m
        psi = desired_angle_rad(psi_ref_rad, term, d_e_m + integral_m, max_angle)
    gamma = desired_angle_rad(gamma_ref_rad, normal * h_e_m, h_e_m, max_angle)
    cg = math.cos(gamma)
    a_u, a_l, a_w = cg * math.cos(psi), cg * math.sin(psi), math.sin(gamma)
    u, l, w = frame.u, frame.l, frame.w
    return (
        a_u * u[0] + a_l * l[0] + a_w * w[0],
        a_u * u[1] + a_l * l[1] + a_w * w[1],
        a_u * u[2] + a_l * l[2] + a_w * w[2],
    )


def turn(
    g: Guidance, frame: Frame, v_m_s: float, dt_s: float, n: Vec3, n_des: Vec3
) -> tuple[Vec3, Vec3, bool]:
    """The two planes' laws as one turn of the direction n towards n_des: the new direction
    after ``dt_s``, the acceleration of the velocity V·n, V (Ω × n), and whether the law's
    rate was at its bound.

    The rate is k2 times the angle between them, bounded to ``max_turn_rate_rad_s``, about
    n × n_des. Near the path this is exactly ω = k2 (ψ_des - ψ) in the lateral plane and
    k3 (γ_des - γ) in the normal one; far from it, it has no pole (no singularity when the
    robot flies along ±w) and always turns the short way. Exactly backwards, it turns about the
    frame's w. On an arc the frame's own rate is added about the arc's axis (feed-forward;
    zero on a segment). n is turned by |Ω|·dt about Ω/|Ω| (Rodrigues, ``fillet.rotate``).
    """
    nx, ny, nz = n
    dx, dy, dz = n_des
    cos_a = nx * dx + ny * dy + nz * dz
    cx, cy, cz = ny * dz - nz * dy, nz * dx - nx * dz, nx * dy - ny * dx  # n × n_des
    sin_a = math.sqrt(cx * cx + cy * cy + cz * cz)
    rate = g.horizontal.k_angle_1_s * math.atan2(sin_a, cos_a)
    max_rate = g.params.max_turn_rate_rad_s
    saturated = rate >= max_rate
    rate = max_rate if saturated else rate
    if sin_a > _PARALLEL_SIN:
        kx, ky, kz = cx / sin_a, cy / sin_a, cz / sin_a
    elif cos_a < 0.0:
        kx, ky, kz = frame.w
    else:
        kx = ky = kz = 0.0
    # Ω: the law's rate about k, plus the frame's own about its axis.
    fr = frame.rate_rad_s
    fx, fy, fz = frame.axis
    ox, oy, oz = rate * kx + fr * fx, rate * ky + fr * fy, rate * kz + fr * fz
    accel = (v_m_s * (oy * nz - oz * ny), v_m_s * (oz * nx - ox * nz), v_m_s * (ox * ny - oy * nx))
    om = math.sqrt(ox * ox + oy * oy + oz * oz)
    if om == 0.0:
        return n, accel, saturated
    turned = rotate(n, (ox / om, oy / om, oz / om), math.cos(om * dt_s), math.sin(om * dt_s))
    return turned, accel, saturated


def _angle_errors_rad(
    frame: Frame, n: Vec3, psi_ref_rad: float, gamma_ref_rad: float
) -> tuple[float, float]:
    """(ψ_e, γ_e): the references less the robot's own angles ψ, γ in the path frame (rad).

    ψ_e is wrapped to (-π, π]; flying along ±w, ψ is 0.
    """
    nx, ny, nz = n
    (ux, uy, uz), (lx, ly, lz), (wx, wy, wz) = frame.u, frame.l, frame.w
    n_u = nx * ux + ny * uy + nz * uz
    n_l = nx * lx + ny * ly + nz * lz
    n_w = nx * wx + ny * wy + nz * wz
    psi = direction_angle_rad(n_l, n_u)
    gamma = math.atan2(n_w, math.hypot(n_u, n_l))
    # Both angles are in (-π, π], so one turn of 2π brings their difference there too.
    e = psi_ref_rad - psi
    if e > math.pi:
        e -= 2.0 * math.pi
    elif e <= -math.pi:
        e += 2.0 * math.pi
    return e, gamma_ref_rad - gamma


def commanded_speed_m_s(g: Guidance, segment: int, along_m: float) -> float:
    """Cruise, or with ``corner_speed`` the profile (``speed.profile_speed_m_s``) between the
    corners at the segment's two ends, at ``along_m`` from the start of ``segment``: braking
    to the next corner's speed by its arc's entry (a crawl at the last waypoint) and speeding
    up from the previous one's after its arc. The law's speed, and the trajectory
    reference's (``reference``)."""
    p = g.params
    if not p.corner_speed:
        return p.speed_m_s
    i = segment
    start, end = g.corners[i], g.corners[i + 1]
    last = i + 1 == len(g.path.segments)
    return profile_speed_m_s(
        p,
        along_m=along_m,
        brake_along_m=g.path.segments[i].length_m - end.tangent_m,
        end_speed_m_s=end_crawl_m_s(p) if last else end.speed_m_s,
        start_tangent_m=start.tangent_m,
        start_speed_m_s=start.speed_m_s if i > 0 else None,
    )
