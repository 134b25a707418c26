"""Corner fillets of the ``improved`` method: the arc the robot can fly through a corner.

At an inner waypoint P_i with corner angle θ_i (π = straight) the two segments are joined by a
circular arc of radius r tangent to both. The tangent points lie T = r / tan(θ_i / 2) before and
after P_i; the arc's largest distance from the polyline is r (1 - sin(θ_i / 2)), at its middle.

Why: a switcher (Eq. 3 or Eq. 5) hands the law a step in cross-track and heading error at the
switch, and the peak corner error is then set by how the closed loop recovers from that step
(≈ 11-17 cm on paper-abc for every circle radius we tried). Switching at the arc's entry tangent
point and following the arc with its turn rate fed forward removes the step: the acceptance
"circle" becomes the exact distance T, larger for sharp corners and for higher speed, which is
the paper's own principle for Eq. 5 made geometric.

r comes from the lateral acceleration the robot may use: r = V_c² / a_lat at the corner speed
V_c (never below ``min_radius_m``), and at least long enough that the arc lasts
``min_arc_s`` (a gentle corner's arc would otherwise be shorter than one control step and act
like a hard switch, and a real vehicle needs a few of its own time constants to enter a turn);
then shrunk so that T stays within ``max_tangent_fraction`` of
both adjacent segments (short segments, hairpins).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from fplir_companion.guidance.path import WaypointPath
from fplir_companion.guidance.vec import Vec3, add_scaled, cross, norm, sub, unit

#: Corners closer to straight than this (rad from π) get no fillet: nothing to round.
_STRAIGHT_EPS_RAD = 1e-4


@dataclass(frozen=True, slots=True)
class Fillet:
    """The arc through one corner, with what a guidance step needs of it.

    Attributes
    ----------
    waypoint:
        Index of the corner's waypoint.
    radius_m:
        Arc radius r (m).
    tangent_m:
        T, distance from P_i to each tangent point along the segments (m).
    center_ned_m:
        Arc centre (NED, m).
    axis:
        Unit rotation axis n_c = u_in × u_out / |...| (the arc turns about it).
    rho_entry:
        Unit vector from the centre to the entry tangent point.
    u_in, l_in, w_in:
        Path frame of the incoming segment (rotated about ``axis`` along the arc).
    turn_rad:
        β = π - θ_i, the direction change through the arc (rad).
    """

    waypoint: int
    radius_m: float
    tangent_m: float
    center_ned_m: Vec3
    axis: Vec3
    rho_entry: Vec3
    u_in: Vec3
    l_in: Vec3
    w_in: Vec3
    turn_rad: float


def fillet_radius_m(speed_m_s: float, lateral_accel_m_s2: float, min_radius_m: float) -> float:
    """r = V² / a_lat, at least ``min_radius_m``."""
    return max(speed_m_s * speed_m_s / lateral_accel_m_s2, min_radius_m)


def make_fillets(
    path: WaypointPath,
    corner_speeds_m_s: tuple[float, ...],
    lateral_accel_m_s2: float,
    min_radius_m: float,
    max_tangent_fraction: float = 0.45,
    min_arc_s: float = 0.5,
) -> tuple[Fillet | None, ...]:
    """A fillet per waypoint (None at the ends, at straight-through waypoints and at reversals).

    Parameters
    ----------
    path:
        The path.
    corner_speeds_m_s:
        Speed through each waypoint's corner (m/s), one per waypoint.
    lateral_accel_m_s2:
        Lateral acceleration allowed on the arc (m/s²).
    min_radius_m:
        Smallest radius used (m).
    max_tangent_fraction:
        T never exceeds this fraction of either adjacent segment.
    min_arc_s:
        The arc lasts at least this long at the corner speed (s).
    """
    out: list[Fillet | None] = [None]
    segs = path.segments
    for i in range(1, len(path.waypoints_ned_m) - 1):
        theta = path.corner_angles_rad[i]
        turn = math.pi - theta
        if turn < _STRAIGHT_EPS_RAD or theta < _STRAIGHT_EPS_RAD:
            # Straight through, or straight back: a reversal has no arc (its radius and the
            # distance of its centre are 0/0); the vehicle stops at the waypoint and turns.
            out.append(None)
            continue
        s_in, s_out = segs[i - 1], segs[i]
        v_c = corner_speeds_m_s[i]
        r = fillet_radius_m(v_c, lateral_accel_m_s2, min_radius_m)
        r = max(r, min_arc_s * v_c / turn)
        half_tan = math.tan(theta / 2.0)
        t_max = max_tangent_fraction * min(s_in.length_m, s_out.length_m)
        tangent = r / half_tan if half_tan > 1e-9 else math.inf
        if tangent > t_max:
            tangent = t_max
            r = tangent * half_tan
        pi_ = path.waypoints_ned_m[i]
        entry = add_scaled(pi_, s_in.u, -tangent)
        bis = unit(sub(s_out.u, s_in.u))  # points into the corner, towards the centre
        center = add_scaled(pi_, bis, r / math.sin(theta / 2.0))
        axis_raw = cross(s_in.u, s_out.u)
        axis = unit(axis_raw) if norm(axis_raw) > 1e-12 else s_in.l
        out.append(
            Fillet(
                i, r, tangent, center, axis, unit(sub(entry, center)), s_in.u, s_in.l, s_in.w, turn
            )
        )
    out.append(None)
    return tuple(out)


def rotate(v: Vec3, axis: Vec3, c: float, s: float) -> Vec3:
    """Rodrigues rotation of ``v`` about unit ``axis`` by the angle with cosine c, sine s."""
    kx, ky, kz = axis
    vx, vy, vz = v
    kv = kx * vx + ky * vy + kz * vz
    cx, cy, cz = ky * vz - kz * vy, kz * vx - kx * vz, kx * vy - ky * vx
    k1 = kv * (1.0 - c)
    return (vx * c + cx * s + kx * k1, vy * c + cy * s + ky * k1, vz * c + cz * s + kz * k1)


def arc_angle_rad(f: Fillet, pos_ned_m: Vec3) -> tuple[float, float]:
    """Angle φ of the robot along the arc from the entry point, and its in-plane radius (m).

    φ is measured about ``axis`` (0 at entry, β at exit); not clamped. Written out in components
    (the products and sums of ``vec``'s ``sub``, ``dot``, ``cross`` and ``norm``, in their
    order), as every guidance step on an arc calls it.
    """
    px, py, pz = pos_ned_m
    cx, cy, cz = f.center_ned_m
    ax, ay, az = f.axis
    # ρ = P - C, and its part in the arc's plane, ρ - (ρ·a) a.
    rx, ry, rz = px - cx, py - cy, pz - cz
    off = rx * ax + ry * ay + rz * az
    qx, qy, qz = rx - off * ax, ry - off * ay, rz - off * az
    rpn = math.sqrt(qx * qx + qy * qy + qz * qz)
    if rpn < 1e-9:
        return 0.0, 0.0
    ex, ey, ez = f.rho_entry
    # atan2(a·(e × ρ_p), e·ρ_p)
    sin_phi = ax * (ey * qz - ez * qy) + ay * (ez * qx - ex * qz) + az * (ex * qy - ey * qx)
    return math.atan2(sin_phi, ex * qx + ey * qy + ez * qz), rpn
