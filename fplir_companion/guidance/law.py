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
  d_e, the placed law; far off, the reference dominates, see ``_with_cross_track``), and the
  two planes' turns applied as one rotation of the direction. ψ_des is bounded to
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
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

from fplir_companion.errors import GuidanceError
from fplir_companion.guidance.fillet import Fillet, arc_angle_rad, make_fillets, rotate
from fplir_companion.guidance.gains import PlaneGains, desired_poles, place_gains
from fplir_companion.guidance.params import GuidanceParams
from fplir_companion.guidance.path import Segment, WaypointPath, nearest_segment
from fplir_companion.guidance.switching import adaptive_radius_m
from fplir_companion.guidance.vec import Vec3, wrap_pi

_HALF_PI = 0.5 * math.pi - 1e-9
#: Below this speed (m/s) the velocity has no usable direction; the law then aligns at once.
_MIN_DIRECTION_SPEED_M_S = 1e-3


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
    """ψ_e = ψ_ref - ψ in the path frame (rad)."""
    gamma_e_rad: float
    """γ_e = γ_ref - γ in the path frame (rad)."""
    acceptance_radius_m: float
    """Acceptance radius of the waypoint ending the current segment (m)."""
    dist_to_wp_m: float
    """Distance from the robot to that waypoint (m)."""


@dataclass(frozen=True, slots=True)
class Guidance:
    """A path with its parameters and designed gains; build it with ``make_guidance``."""

    path: WaypointPath
    params: GuidanceParams
    horizontal: PlaneGains
    vertical: PlaneGains
    fillets: tuple[Fillet | None, ...]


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
        return GuidanceState(0)
    return GuidanceState(nearest_segment(g.path, pos_ned_m))


def acceptance_radius_m(p: GuidanceParams, speed_m_s: float, corner_angle_rad: float) -> float:
    """The switcher's radius for a waypoint: R0 (Eq. 3) or Eq. 5."""
    if p.switcher == "fixed":
        return p.r0_m
    return adaptive_radius_m(
        p.r0_m, p.r_min_m, p.k_m, p.a_s_m, p.b_1_rad, speed_m_s, corner_angle_rad
    )


def _with_cross_track(ref_rad: float, term_rad: float, dist_m: float) -> float:
    """ψ_des = atan(tan ψ_ref + (k1/k2) d_e): the law's cross-track term, bounded.

    Its linearisation is ψ_ref + (k1/k2) d_e, the placed law. Far from the path tan ψ_ref grows
    without bound (the reference points at the path), so the cross-track term can never turn
    the robot away from the path nor make it circle in place. k1 is negative for slow poles at
    high speed; then the sum is kept on the path's side (``dist_m``'s sign): near the path the
    placed design already is (1/Δ + k1/k2 > 0), far off this stops the term from steering away.
    """
    if ref_rad >= _HALF_PI or ref_rad <= -_HALF_PI:
        return ref_rad
    x = math.tan(ref_rad) + term_rad
    if x * dist_m < 0.0:
        x = 0.0
    return math.atan(x)


def _hold(
    state: GuidanceState, g: Guidance, pos: Vec3, switched_at: int
) -> tuple[GuidanceState, GuidanceOutput]:
    seg = g.path.segments[state.segment]
    zero = (0.0, 0.0, 0.0)
    end = seg.end_ned_m
    d_end = math.sqrt((pos[0] - end[0]) ** 2 + (pos[1] - end[1]) ** 2 + (pos[2] - end[2]) ** 2)
    out = GuidanceOutput(
        zero,
        zero,
        seg.yaw_rad,
        0.0,
        state.segment,
        switched_at,
        True,
        end,
        end,
        0.0,
        0.0,
        0.0,
        0.0,
        0.0,
        d_end,
    )
    return GuidanceState(state.segment, True), out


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
    px, py, pz = pos_ned_m
    vx, vy, vz = vel_ned_m_s
    if not (
        math.isfinite(px)
        and math.isfinite(py)
        and math.isfinite(pz)
        and math.isfinite(vx)
        and math.isfinite(vy)
        and math.isfinite(vz)
    ):
        raise GuidanceError(f"guidance input is not finite: pos {pos_ned_m}, vel {vel_ned_m_s}")
    if not dt_s > 0.0:
        raise GuidanceError(f"guidance dt_s must be > 0, got {dt_s}")
    if state.done:
        return _hold(state, g, pos_ned_m, -1)
    p = g.params
    path = g.path
    segs = path.segments
    i = state.segment
    speed_now = math.sqrt(vx * vx + vy * vy + vz * vz)
    v_for_radius = speed_now if speed_now > _MIN_DIRECTION_SPEED_M_S else p.speed_m_s

    # --- switcher (Eq. 3 / Eq. 5, plus the missed-circle rule), one waypoint per step ---
    seg = segs[i]
    sx, sy, sz = seg.start_ned_m
    ux, uy, uz = seg.u
    rx, ry, rz = px - sx, py - sy, pz - sz
    t = rx * ux + ry * uy + rz * uz
    ex, ey, ez = seg.end_ned_m
    d_wp = math.sqrt((px - ex) ** 2 + (py - ey) ** 2 + (pz - ez) ** 2)
    radius, lead = _switch_radius(g, i + 1, v_for_radius)
    switched_at = -1
    if d_wp <= radius or (t >= seg.length_m - lead and _near_line(seg, rx, ry, rz, t, radius, p)):
        switched_at = i + 1
        if i + 1 >= len(segs):
            return _hold(state, g, pos_ned_m, switched_at)
        i += 1
        seg = segs[i]
        sx, sy, sz = seg.start_ned_m
        ux, uy, uz = seg.u
        rx, ry, rz = px - sx, py - sy, pz - sz
        t = rx * ux + ry * uy + rz * uz
        ex, ey, ez = seg.end_ned_m
        d_wp = math.sqrt((px - ex) ** 2 + (py - ey) ** 2 + (pz - ez) ** 2)
        radius, lead = _switch_radius(g, i + 1, v_for_radius)
    lx, ly, lz = seg.l
    wx, wy, wz = seg.w
    length = seg.length_m
    delta = p.lookahead_m
    d2 = delta * delta
    frame_rate = 0.0
    ax: Vec3 = (0.0, 0.0, 0.0)
    r = rp = 0.0
    on_arc = False
    arc = g.fillets[i] if g.fillets else None
    if arc is not None and t < arc.tangent_m:
        phi, rp = arc_angle_rad(arc, pos_ned_m)
        if phi < arc.turn_rad:
            # --- on the corner arc: the frame turns with the robot's angle along it ---
            on_arc = True
            phi = phi if phi > 0.0 else 0.0
            c, s_ = math.cos(phi), math.sin(phi)
            ax = arc.axis
            ux, uy, uz = rotate(arc.u_in, ax, c, s_)
            lx, ly, lz = rotate(arc.l_in, ax, c, s_)
            wx, wy, wz = rotate(arc.w_in, ax, c, s_)
            rho = rotate(arc.rho_entry, ax, c, s_)
            cx, cy, cz = arc.center_ned_m
            r = arc.radius_m
            # The reference: the nearest point of the arc.
            qx, qy, qz = cx + r * rho[0], cy + r * rho[1], cz + r * rho[2]
    if not on_arc:
        # P' on the segment itself (the paper's projection point): beyond P_i it is P_i, so a
        # robot past the end comes back to P_i instead of following the line's extension.
        tp = t if t > 0.0 else 0.0
        tp = tp if tp < length else length
        qx, qy, qz = sx + tp * ux, sy + tp * uy, sz + tp * uz

    # --- errors in the path frame ---
    dx, dy, dz = qx - px, qy - py, qz - pz
    d_e = dx * lx + dy * ly + dz * lz
    h_e = dx * wx + dy * wy + dz * wz
    d_sq = dx * dx + dy * dy + dz * dz
    along = math.sqrt(d2 - d_sq) if d_sq < d2 else 0.0

    # --- LOS point (Eq. 2) with fallback: on the arc's tangent, clamped at P_i, or continued
    # on the next segment ---
    if on_arc:
        lpx, lpy, lpz = qx + along * ux, qy + along * uy, qz + along * uz
        v_along = (
            vx * ux + vy * uy + vz * uz if speed_now > _MIN_DIRECTION_SPEED_M_S else p.speed_m_s
        )
        # The arc's turn rate, fed forward: the frame turns at the robot's angular rate.
        frame_rate = max(v_along, 0.0) / max(rp, 0.5 * r)
    elif tp + along <= length:
        t_los = tp + along
        lpx, lpy, lpz = sx + t_los * ux, sy + t_los * uy, sz + t_los * uz
    elif p.los_next_segment and i + 1 < len(segs):
        nxt = segs[i + 1]
        nsx, nsy, nsz = nxt.start_ned_m
        nux, nuy, nuz = nxt.u
        # Sphere |P_i + s·u_next - P| = Δ, forward root s >= 0 (P_i is inside the sphere here).
        ox, oy, oz = nsx - px, nsy - py, nsz - pz
        bq = ox * nux + oy * nuy + oz * nuz
        cq = ox * ox + oy * oy + oz * oz - d2
        disc = bq * bq - cq
        s = -bq + math.sqrt(disc) if disc > 0.0 else 0.0
        s = min(max(s, 0.0), nxt.length_m)
        lpx, lpy, lpz = nsx + s * nux, nsy + s * nuy, nsz + s * nuz
    else:
        lpx, lpy, lpz = ex, ey, ez
    out = _law(
        g,
        i,
        switched_at,
        pos_ned_m,
        vel_ned_m_s,
        speed_now,
        dt_s,
        t,
        radius,
        d_wp,
        (ux, uy, uz),
        (lx, ly, lz),
        (wx, wy, wz),
        (qx, qy, qz),
        (lpx, lpy, lpz),
        d_e,
        h_e,
        ax,
        frame_rate,
    )
    # The same segment: the state is unchanged (and immutable), no new object needed.
    return (state if state.segment == i else GuidanceState(i)), out


def _near_line(
    seg: Segment, rx: float, ry: float, rz: float, t: float, radius: float, p: GuidanceParams
) -> bool:
    """Whether the robot is close enough to the segment's line for the missed-circle rule.

    Passing P_i along-track switches only near the line (within twice the larger of the circle
    and the lookahead); a robot far off the path first closes on the current segment, whose
    LOS point is clamped at P_i, so no waypoint is skipped however far away it starts.
    """
    ox, oy, oz = rx - t * seg.u[0], ry - t * seg.u[1], rz - t * seg.u[2]
    gate = 2.0 * max(radius, p.lookahead_m)
    return ox * ox + oy * oy + oz * oz <= gate * gate


def _switch_radius(g: Guidance, wp: int, speed_m_s: float) -> tuple[float, float]:
    """(acceptance radius, along-track lead) for the waypoint ending the current segment.

    The lead is the fillet's tangent distance T (switch at the arc entry) or 0.
    """
    p = g.params
    last = wp >= len(g.path.waypoints_ned_m) - 1
    if last and p.end_radius_m is not None:
        return p.end_radius_m, 0.0
    if g.fillets:
        f = g.fillets[wp]
        if f is not None:
            return f.tangent_m, f.tangent_m
    return acceptance_radius_m(p, speed_m_s, g.path.corner_angles_rad[wp]), 0.0


def _law(
    g: Guidance,
    i: int,
    switched_at: int,
    pos: Vec3,
    vel: Vec3,
    speed_now: float,
    dt_s: float,
    t: float,
    radius: float,
    d_wp: float,
    u: Vec3,
    l: Vec3,
    w: Vec3,
    q: Vec3,
    los: Vec3,
    d_e: float,
    h_e: float,
    axis: Vec3,
    frame_rate: float,
) -> GuidanceOutput:
    """The heading reference and the state-feedback law, in the frame (u, l, w)."""
    p = g.params
    path = g.path
    segs = path.segments
    seg = segs[i]
    length = seg.length_m
    px, py, pz = pos
    vx, vy, vz = vel
    ux, uy, uz = u
    lx, ly, lz = l
    wx, wy, wz = w
    lpx, lpy, lpz = los
    # LOS vector in the path frame.
    lvx, lvy, lvz = lpx - px, lpy - py, lpz - pz
    r_u = lvx * ux + lvy * uy + lvz * uz
    r_l = lvx * lx + lvy * ly + lvz * lz
    r_w = lvx * wx + lvy * wy + lvz * wz

    # --- reference angles: LOS vector, Eq. 6, or a blend ---
    psi_ref = math.atan2(r_l, r_u)
    gam_ref = math.atan2(r_w, math.hypot(r_u, r_l))
    if p.heading == "adaptive":
        m = p.m_1_m
        # Eq. 6: n ∝ m·(P' - P) + u (P' - P is perpendicular to u), so its angles are:
        psi_6 = math.atan2(m * d_e, 1.0)
        gam_6 = math.atan2(m * h_e, math.hypot(1.0, m * d_e))
        b = p.heading_blend
        psi_ref = b * psi_6 + (1.0 - b) * psi_ref
        gam_ref = b * gam_6 + (1.0 - b) * gam_ref

    # --- state-feedback law (Eq. 14, corrected and bounded) ---
    kh = g.horizontal
    kv = g.vertical
    amax = p.max_approach_angle_rad
    psi_des = _with_cross_track(psi_ref, (kh.k_d_rad_s_m / kh.k_angle_1_s) * d_e, d_e)
    psi_des = amax if psi_des > amax else (-amax if psi_des < -amax else psi_des)
    gam_des = _with_cross_track(gam_ref, (kv.k_d_rad_s_m / kv.k_angle_1_s) * h_e, h_e)
    gam_des = amax if gam_des > amax else (-amax if gam_des < -amax else gam_des)
    cgd = math.cos(gam_des)
    sgd = math.sin(gam_des)
    cpd = cgd * math.cos(psi_des)
    spd = cgd * math.sin(psi_des)
    dnx = cpd * ux + spd * lx + sgd * wx
    dny = cpd * uy + spd * ly + sgd * wy
    dnz = cpd * uz + spd * lz + sgd * wz
    if speed_now > _MIN_DIRECTION_SPEED_M_S:
        nx, ny, nz = vx / speed_now, vy / speed_now, vz / speed_now
    else:
        nx, ny, nz = dnx, dny, dnz
    n_u = nx * ux + ny * uy + nz * uz
    n_l = nx * lx + ny * ly + nz * lz
    n_w = nx * wx + ny * wy + nz * wz
    psi = math.atan2(n_l, n_u)
    gam = math.atan2(n_w, math.hypot(n_u, n_l))
    # The two planes' laws as one rotation of n towards n_des, at k2 times the angle between
    # them (about n × n_des). Near the path this is exactly ω = k2 (ψ_des - ψ) in the lateral
    # plane and k3 (γ_des - γ) in the normal one; far from it, it has no pole (no singularity
    # when the robot flies along ±w) and always turns the short way.
    crx, cry, crz = ny * dnz - nz * dny, nz * dnx - nx * dnz, nx * dny - ny * dnx
    sin_a = math.sqrt(crx * crx + cry * cry + crz * crz)
    cos_a = nx * dnx + ny * dny + nz * dnz
    ang = math.atan2(sin_a, cos_a)
    if sin_a > 1e-9:
        ox, oy, oz = crx / sin_a, cry / sin_a, crz / sin_a
    elif cos_a < 0.0:
        # Exactly backwards: turn about the frame's normal axis.
        ox, oy, oz = wx, wy, wz
    else:
        ox = oy = oz = 0.0
    rate = g.horizontal.k_angle_1_s * ang
    wmax = p.max_turn_rate_rad_s
    rate = wmax if rate > wmax else rate
    ox, oy, oz = rate * ox, rate * oy, rate * oz
    if frame_rate != 0.0:
        # On an arc the frame turns about its axis; the direction turns with it (feed-forward).
        ox, oy, oz = ox + frame_rate * axis[0], oy + frame_rate * axis[1], oz + frame_rate * axis[2]

    # --- speed (optional corner profile) and outputs ---
    v = p.speed_m_s
    if p.corner_speed:
        last = i + 1 >= len(segs)
        # Slow to the corner speed by the next arc's entry; to a crawl at the final waypoint.
        v_next = (
            p.corner_speed_min_ratio * 0.25 * v
            if last
            else corner_speed_m_s(p, path.corner_angles_rad[i + 1])
        )
        lead = 0.0
        if g.fillets and not last:
            f_next = g.fillets[i + 1]
            lead = f_next.tangent_m if f_next is not None else 0.0
        to_go = max(length - lead - t, 0.0)
        v = min(v, math.sqrt(v_next * v_next + 2.0 * p.max_accel_m_s2 * to_go))
        if i > 0:
            # Out of the previous corner, speed up at the same acceleration, no faster.
            v_prev = corner_speed_m_s(p, path.corner_angles_rad[i])
            f_prev = g.fillets[i] if g.fillets else None
            gone = t - (f_prev.tangent_m if f_prev is not None else 0.0)
            if frame_rate != 0.0 or gone < 0.0:
                v = min(v, v_prev)
            else:
                v = min(v, math.sqrt(v_prev * v_prev + 2.0 * p.max_accel_m_s2 * gone))
    # Acceleration of V·n turning at Ω: V (Ω × n); the new direction is n turned by Ω·dt.
    acc = (
        v * (oy * nz - oz * ny),
        v * (oz * nx - ox * nz),
        v * (ox * ny - oy * nx),
    )
    om = math.sqrt(ox * ox + oy * oy + oz * oz)
    if om > 0.0:
        turn = om * dt_s
        nx, ny, nz = rotate(
            (nx, ny, nz), (ox / om, oy / om, oz / om), math.cos(turn), math.sin(turn)
        )
    if speed_now > _MIN_DIRECTION_SPEED_M_S and v != speed_now:
        # Along-track acceleration towards the commanded speed (the speed profile's a_x).
        a_x = (v - speed_now) / max(dt_s, 0.2)
        amx = p.max_accel_m_s2
        a_x = amx if a_x > amx else (-amx if a_x < -amx else a_x)
        nv = speed_now
        acc = (acc[0] + a_x * vx / nv, acc[1] + a_x * vy / nv, acc[2] + a_x * vz / nv)
    vel_sp = (v * nx, v * ny, v * nz)
    out = GuidanceOutput(
        vel_sp,
        acc,
        seg.yaw_rad,
        v,
        i,
        switched_at,
        False,
        q,
        (lpx, lpy, lpz),
        d_e,
        h_e,
        wrap_pi(psi_ref - psi),
        gam_ref - gam,
        radius,
        d_wp,
    )
    return out
