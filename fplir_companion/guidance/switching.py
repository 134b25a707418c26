"""Acceptance-circle switchers (Guo et al. 2023, Eqs. 3 and 5).

The robot switches from segment P_{i-1}P_i to P_iP_{i+1} when it is within the acceptance
radius R_i of P_i (Eq. 3). The fixed switcher uses R_i = R0; the adaptive one (Eq. 5) uses

    R_i = max(R0 + k · sig(a·V + b·θ_it), R_min),   sig(x) = 2/(1 + e^-x) - 1,   θ_it = π - 2θ_i,

θ_i the corner angle at P_i (π = straight through). A sharp corner (θ_i < π/2) gets a larger
circle (switch earlier), a gentle one a smaller circle. The paper's text after Eq. 5 writes
sig(a·V + b·θ_i) in one place; Eq. 5 itself (θ_it) is implemented.

A circle can be missed (a large offset, a short segment, a fast robot). The path must never stall
or skip a waypoint silently, so a switch also happens when the along-track projection passes P_i;
one switch per step at most, so every waypoint is reached in order.
"""

from __future__ import annotations

import math


def sig(x: float) -> float:
    """The paper's sigmoid, 2/(1 + e^-x) - 1, in (-1, 1) (Eq. 5)."""
    if x < -60.0:
        return -1.0
    return 2.0 / (1.0 + math.exp(-x)) - 1.0


def adaptive_radius_m(
    r0_m: float,
    r_min_m: float,
    k_m: float,
    a_s_m: float,
    b_1_rad: float,
    speed_m_s: float,
    corner_angle_rad: float,
) -> float:
    """Acceptance radius of Eq. 5 (m).

    Parameters
    ----------
    r0_m:
        Standard radius R0 (m) (straight flight).
    r_min_m:
        Minimum radius R_min (m).
    k_m:
        Scale k (m).
    a_s_m:
        Speed weight a (s/m).
    b_1_rad:
        Angle weight b (1/rad).
    speed_m_s:
        Current speed V (m/s).
    corner_angle_rad:
        θ_i at P_i (rad), π = straight through.

    References
    ----------
    Guo et al. (2023), Eq. 5.
    """
    theta_it = math.pi - 2.0 * corner_angle_rad
    return max(r0_m + k_m * sig(a_s_m * speed_m_s + b_1_rad * theta_it), r_min_m)
