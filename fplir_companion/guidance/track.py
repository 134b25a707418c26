"""Where the robot is on the path: progress along a segment, the switch, the path frame, the
cross-track errors and the LOS point (Guo et al. 2023, Eqs. 2, 3 and 5).

- Progress (``progress``): the along-track distance t of the robot's projection P' on the
  current segment, P' itself (clamped to the segment), and the switcher's verdict on the
  waypoint P_i ending it: reached inside its acceptance circle, R0 (Eq. 3) or Eq. 5 at the
  robot's speed (``switching.adaptive_radius_m``), or, the project's addition, once t passes
  P_i near the line (a missed circle: the path must never stall).
- The path frame (``Frame``): the segment's own (u along, l lateral, w normal; see ``path``),
  or on a corner arc (``fillet``, the ``improved`` method) the frame turned with the robot's
  angle along the arc, whose reference is the arc's nearest point and whose turn rate is fed
  forward (``arc_frame``).
- The errors (``cross_track_m``): d_e and h_e, the reference point less the robot along l and
  w (the paper's d_e; h_e is its vertical twin).
- The LOS point (``los_point``, Eq. 2): the forward intersection of the sphere of radius Δ
  about the robot with the segment. The paper leaves undefined the robot farther than Δ from
  the line; here P_LOS is then P' (head straight for the path; the law's angle bound keeps it
  moving forward). The point is clamped at P_i, or (``los_next_segment``, a refinement)
  continued onto the next segment.
"""

from __future__ import annotations

import math
from typing import NamedTuple

from fplir_companion.guidance.fillet import Fillet, arc_angle_rad, rotate
from fplir_companion.guidance.params import GuidanceParams
from fplir_companion.guidance.path import Segment
from fplir_companion.guidance.switching import adaptive_radius_m
from fplir_companion.guidance.tables import Corner, Frame
from fplir_companion.guidance.vec import Vec3, add_scaled, dot, sub

#: Below this speed (m/s) the velocity has no usable direction.
MIN_DIRECTION_SPEED_M_S = 1e-3


def acceptance_radius_m(p: GuidanceParams, speed_m_s: float, corner_angle_rad: float) -> float:
    """The switcher's radius for a waypoint: R0 (Eq. 3) or Eq. 5 at ``speed_m_s``."""
    if p.switcher == "fixed":
        return p.r0_m
    return adaptive_radius_m(
        p.r0_m, p.r_min_m, p.k_m, p.a_s_m, p.b_1_rad, speed_m_s, corner_angle_rad
    )


class Progress(NamedTuple):
    """The robot's progress along one segment, and the switcher's verdict on its end."""

    segment: int
    """The segment's index."""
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


def progress(
    p: GuidanceParams,
    seg: Segment,
    segment: int,
    end: Corner,
    pos_ned_m: Vec3,
    speed_m_s: float,
) -> Progress:
    """Where the robot is along ``seg`` (index ``segment``), and whether the waypoint ending
    it (its corner ``end``) is reached.

    Reached: inside its acceptance circle (Eq. 3, or Eq. 5 at ``speed_m_s``), or past it
    along-track (less the fillet's lead) near the line (``near_line``). P' is on the segment
    itself (the paper's projection point): beyond P_i it is P_i, so a robot past the end comes
    back to P_i instead of following the line's extension.
    """
    px, py, pz = pos_ned_m
    sx, sy, sz = seg.start_ned_m
    ux, uy, uz = seg.u
    ex, ey, ez = seg.end_ned_m
    length = seg.length_m
    t = (px - sx) * ux + (py - sy) * uy + (pz - sz) * uz
    dx, dy, dz = px - ex, py - ey, pz - ez
    d_wp = math.sqrt(dx * dx + dy * dy + dz * dz)
    radius = end.fixed_radius_m
    if radius is None:
        radius = acceptance_radius_m(p, speed_m_s, end.angle_rad)
    tp = 0.0 if t < 0.0 else (length if t > length else t)
    reached = d_wp <= radius or (
        t >= length - end.lead_m and near_line(seg, pos_ned_m, t, radius, p.lookahead_m)
    )
    proj = (sx + tp * ux, sy + tp * uy, sz + tp * uz)
    return Progress(segment, t, tp, proj, d_wp, radius, reached)


def near_line(
    seg: Segment, pos_ned_m: Vec3, along_m: float, radius_m: float, lookahead_m: float
) -> bool:
    """Whether the robot is close enough to the segment's line for the missed-circle rule.

    Passing P_i along-track switches only near the line (within twice the larger of the circle
    and the lookahead); a robot far off the path first closes on the current segment, whose
    LOS point is clamped at P_i, so no waypoint is skipped however far away it starts.
    """
    off = add_scaled(sub(pos_ned_m, seg.start_ned_m), seg.u, -along_m)
    gate = 2.0 * max(lookahead_m, radius_m)
    return dot(off, off) <= gate * gate


def arc_frame(
    seg_frame: Frame,
    arc: Fillet,
    pos_ned_m: Vec3,
    vel_ned_m_s: Vec3,
    speed_now_m_s: float,
    cruise_m_s: float,
) -> Frame:
    """On the corner arc at a segment's start (``fillet``): the frame turns with the robot's
    angle φ along it.

    The reference is the arc's nearest point, and the arc's turn rate is fed forward: the frame
    turns at the robot's angular rate, its along-track speed (cruise while it has no velocity)
    over its in-plane radius (at least half the arc's radius). Once φ is past the arc's end,
    the segment's own frame ``seg_frame``.
    """
    phi, rp = arc_angle_rad(arc, pos_ned_m)
    if phi >= arc.turn_rad:
        return seg_frame
    phi = max(phi, 0.0)
    c, s = math.cos(phi), math.sin(phi)
    u = rotate(arc.u_in, arc.axis, c, s)
    v_along = dot(vel_ned_m_s, u) if speed_now_m_s > MIN_DIRECTION_SPEED_M_S else cruise_m_s
    return Frame(
        u=u,
        l=rotate(arc.l_in, arc.axis, c, s),
        w=rotate(arc.w_in, arc.axis, c, s),
        axis=arc.axis,
        rate_rad_s=max(v_along, 0.0) / max(0.5 * arc.radius_m, rp),
        arc_point_ned_m=add_scaled(
            arc.center_ned_m, rotate(arc.rho_entry, arc.axis, c, s), arc.radius_m
        ),
    )


def reference_point(prog: Progress, frame: Frame) -> Vec3:
    """The point the errors are measured from: P', or on an arc the arc's point."""
    return prog.proj_ned_m if frame.arc_point_ned_m is None else frame.arc_point_ned_m


def cross_track_m(frame: Frame, ref_ned_m: Vec3, pos_ned_m: Vec3) -> tuple[float, float]:
    """(d_e, h_e): the reference point less the robot, along l and along w (m).

    d_e > 0: the path is to the robot's right (along l); h_e > 0: below it (along w, down on a
    level segment).
    """
    dx, dy, dz = (
        ref_ned_m[0] - pos_ned_m[0],
        ref_ned_m[1] - pos_ned_m[1],
        ref_ned_m[2] - pos_ned_m[2],
    )
    (lx, ly, lz), (wx, wy, wz) = frame.l, frame.w
    return dx * lx + dy * ly + dz * lz, dx * wx + dy * wy + dz * wz


def los_point(
    p: GuidanceParams,
    seg: Segment,
    next_seg: Segment | None,
    prog: Progress,
    frame: Frame,
    ref_ned_m: Vec3,
    pos_ned_m: Vec3,
) -> Vec3:
    """P_LOS (Eq. 2): sqrt(Δ² - d²) ahead of the reference point ``ref_ned_m``, with its
    fallbacks.

    d is the robot's distance to the reference point; farther than Δ, P_LOS is that point.
    On the arc P_LOS is on the arc's tangent; on the segment it is clamped at P_i, or (with
    ``los_next_segment``, ``next_seg`` not None) continued on the next segment: the forward
    root s >= 0 of |P_i + s·u_next - P| = Δ (P_i is inside the sphere there), at most the next
    segment's length.
    """
    dx, dy, dz = (
        ref_ned_m[0] - pos_ned_m[0],
        ref_ned_m[1] - pos_ned_m[1],
        ref_ned_m[2] - pos_ned_m[2],
    )
    d_sq = dx * dx + dy * dy + dz * dz
    delta_sq = p.lookahead_m * p.lookahead_m
    ahead = math.sqrt(delta_sq - d_sq) if d_sq < delta_sq else 0.0
    if frame.arc_point_ned_m is not None:
        return add_scaled(ref_ned_m, frame.u, ahead)
    t_los = prog.proj_along_m + ahead
    if t_los <= seg.length_m:
        return add_scaled(seg.start_ned_m, seg.u, t_los)
    if next_seg is None:
        return seg.end_ned_m
    o = sub(next_seg.start_ned_m, pos_ned_m)
    b = dot(o, next_seg.u)
    disc = b * b - (dot(o, o) - delta_sq)
    s = -b + math.sqrt(disc) if disc > 0.0 else 0.0
    s = min(max(s, 0.0), next_seg.length_m)
    return add_scaled(next_seg.start_ned_m, next_seg.u, s)
