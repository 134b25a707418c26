"""The heading reference: the LOS angle, the adaptive heading of Eq. 6, or a blend of the two
(Guo et al. 2023, Sec. 3.1 and Eq. 6).

Each plane of the path frame (``track.Frame``) has a reference angle: ψ_ref in the lateral
plane (u, l), measured from u towards l, and γ_ref in the normal plane, measured from the
horizontal of the path frame towards w. The state-feedback law (``law``) turns the robot
towards them.

- ``los``: the direction of the LOS vector P_LOS - P (the traditional LOS of Sec. 3.1).
- ``adaptive``: Eq. 6, n = (m d n_perp + n_par)/(1 + m d), with n_perp the unit vector from
  the robot to P' and n_par = u. Since P' - P is perpendicular to u, n ∝ m (P' - P) + u, whose
  path-frame components are (1, m d_e, m h_e): ψ_6 = atan(m d_e), γ_6 = atan2(m h_e,
  sqrt(1 + (m d_e)²)). Near the path it acts like LOS with lookahead 1/m; far from it, it heads
  straight for the path. It is blended with the LOS angle, b ψ_6 + (1 - b) ψ_LOS (and the same
  for γ), by ``heading_blend`` = b; b = 1 (the default) is Eq. 6 as written.
"""

from __future__ import annotations

import math

from fplir_companion.guidance.params import GuidanceParams
from fplir_companion.guidance.tables import Frame
from fplir_companion.guidance.vec import Vec3


def direction_angle_rad(side: float, along: float) -> float:
    """atan2(``side``, ``along``): the angle of a direction in a plane; 0 for no direction
    (both components zero, e.g. the robot exactly at P_LOS), whatever the zeros' signs."""
    if side == 0.0 and along == 0.0:
        return 0.0
    return math.atan2(side, along)


def los_angles_rad(frame: Frame, los_ned_m: Vec3, pos_ned_m: Vec3) -> tuple[float, float]:
    """(ψ_LOS, γ_LOS): the LOS vector's angles in the path frame (rad)."""
    vx, vy, vz = (
        los_ned_m[0] - pos_ned_m[0],
        los_ned_m[1] - pos_ned_m[1],
        los_ned_m[2] - pos_ned_m[2],
    )
    (ux, uy, uz), (lx, ly, lz), (wx, wy, wz) = frame.u, frame.l, frame.w
    a_u = vx * ux + vy * uy + vz * uz
    a_l = vx * lx + vy * ly + vz * lz
    a_w = vx * wx + vy * wy + vz * wz
    return direction_angle_rad(a_l, a_u), math.atan2(a_w, math.hypot(a_u, a_l))


def eq6_angles_rad(m_1_m: float, d_e_m: float, h_e_m: float) -> tuple[float, float]:
    """(ψ_6, γ_6): the angles of Eq. 6's direction (1, m d_e, m h_e) in the path frame (rad)."""
    md = m_1_m * d_e_m
    return math.atan2(md, 1.0), math.atan2(m_1_m * h_e_m, math.hypot(1.0, md))


def reference_angles_rad(
    p: GuidanceParams, frame: Frame, los_ned_m: Vec3, pos_ned_m: Vec3, d_e_m: float, h_e_m: float
) -> tuple[float, float]:
    """(ψ_ref, γ_ref) for the method's ``heading``: LOS, or Eq. 6 blended with it (rad).

    Eq. 6 as written (b = 1) does not look at the LOS vector at all.
    """
    if p.heading != "adaptive":
        return los_angles_rad(frame, los_ned_m, pos_ned_m)
    psi_6, gamma_6 = eq6_angles_rad(p.m_1_m, d_e_m, h_e_m)
    b = p.heading_blend
    if b == 1.0:
        return psi_6, gamma_6
    psi_los, gamma_los = los_angles_rad(frame, los_ned_m, pos_ned_m)
    return b * psi_6 + (1.0 - b) * psi_los, b * gamma_6 + (1.0 - b) * gamma_los
