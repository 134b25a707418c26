"""Gain design for the state-feedback law by pole placement (Guo et al. 2023, Eqs. 15-19).

The error system of one plane (horizontal: d_e, ψ_e; vertical: h_e, γ_e), linearised about the
path with lookahead Δ and speed V, is

    d/dt [d_e]   [ -V/Δ    V  ] [d_e]   [0]
         [ψ_e] = [ -V/Δ²  V/Δ ] [ψ_e] + [1] u,      u = -ω (turn rate),

with d_e the signed distance from the robot to P' along the lateral axis and ψ_e = ψ_LOS - ψ.
Derivation: ḋ_e = -V sin ψ, ψ = ψ_LOS - ψ_e and ψ_LOS = asin(d_e/Δ) ≈ d_e/Δ on the LOS sphere,
so ḋ_e ≈ -(V/Δ) d_e + V ψ_e and ψ̇_e = ψ̇_LOS - ω ≈ ḋ_e/Δ - ω = -(V/Δ²) d_e + (V/Δ) ψ_e - ω.

What changes from the paper, and why:
- Eq. 16 has 0 where A[1, 0] = -V/Δ² stands: the term from ψ̇_LOS depending on d_e was dropped.
  Without it, gains placed on Eq. 16 do not give the requested poles on the real system
  (``tests/unit/test_gains.py`` checks A against a numerical Jacobian of the nonlinear error
  dynamics).
- Eqs. 10/14 read a_y = -V(k1 d_e + k2 ψ_e). With u = -Ke and u = -ω, the stabilising law is
  ω = +(k1 d_e + k2 ψ_e), i.e. a_y = +V(k1 d_e + k2 ψ_e): the minus sign turns the robot away
  from the path (a sign slip). Same for Eq. 13 (γ̇ = +k3 γ_e).
- Eq. 13 has one gain for two vertical states and cannot place two poles; the vertical plane
  has the same error system as the horizontal one, so it gets the same two-gain design.
- The adaptive heading of Eq. 6 acts near the path like LOS with lookahead 1/m (its angle is
  atan(m d)), so with Eq. 6 the design uses Δ_eff = 1/m.

The placement itself is done in closed form (Ackermann's formula for this 2×2 system, below):
the same gains as ``control.place`` (``tests/unit/test_gains.py`` checks them against it for
many speeds, lookaheads and poles), without loading python-control and scipy (about a second)
every time the service starts on the robot.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

from fplir_companion.errors import GuidanceError

if TYPE_CHECKING:
    import numpy as np
    from numpy.typing import NDArray


@dataclass(frozen=True, slots=True)
class PlaneGains:
    """State-feedback gains of one plane: ω = k_d · d_e + k_angle · ψ_e.

    Attributes
    ----------
    k_d_rad_s_m:
        Gain on the cross-track (or vertical) distance (rad/s per m); the paper's k1.
    k_angle_1_s:
        Gain on the angle error (1/s); the paper's k2 (k3 in the vertical plane).
    """

    k_d_rad_s_m: float
    k_angle_1_s: float


def error_system(
    speed_m_s: float, lookahead_m: float
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Linearised error system (A, B) of one plane, with the -V/Δ² term (see module doc).

    Parameters
    ----------
    speed_m_s:
        Speed in the plane, V (m/s), > 0.
    lookahead_m:
        Lookahead Δ (m), > 0 (1/m for the adaptive heading of Eq. 6).
    """
    import numpy as np  # only for analysis and tests: the service's gains need no numpy

    v, d = speed_m_s, lookahead_m
    a = np.array([[-v / d, v], [-v / (d * d), v / d]])
    b = np.array([[0.0], [1.0]])
    return a, b


def desired_poles(damping: float, settling_time_s: float) -> tuple[complex, complex]:
    """Two poles with damping ζ and 2 % settling time T_s ≈ 4 / (ζ ω_n).

    Parameters
    ----------
    damping:
        ζ in (0, 1) gives a complex pair; ζ >= 1 gives two real poles.
    settling_time_s:
        T_s (s), > 0.
    """
    if not (damping > 0.0 and settling_time_s > 0.0):
        raise GuidanceError(
            f"poles need damping > 0 and settling time > 0, got {damping}, {settling_time_s}"
        )
    wn = 4.0 / (damping * settling_time_s)
    if damping < 1.0:
        wd = wn * math.sqrt(1.0 - damping * damping)
        return (complex(-damping * wn, wd), complex(-damping * wn, -wd))
    root = wn * math.sqrt(damping * damping - 1.0)
    return (complex(-damping * wn + root, 0.0), complex(-damping * wn - root - 1e-9, 0.0))


def place_gains(speed_m_s: float, lookahead_m: float, poles: tuple[complex, complex]) -> PlaneGains:
    """Place the closed-loop poles of one plane (Eqs. 17-19), in closed form.

    With K = [k1, k2], A - BK = [[-V/Δ, V], [-V/Δ² - k1, V/Δ - k2]], whose characteristic
    polynomial is s² + k2 s + V (k1 + k2/Δ). Matching s² - (p1 + p2) s + p1 p2 gives

        k2 = -(p1 + p2),    k1 = p1 p2 / V - k2 / Δ.

    Returns
    -------
    PlaneGains
        k1 (on d_e) and k2 (on ψ_e) such that eig(A - B K) = poles.

    Raises
    ------
    GuidanceError
        If the speed or lookahead is not positive, or the poles are not a conjugate pair or two
        real poles (no real gains place them).

    References
    ----------
    Guo et al. (2023), Eqs. 15-19; the A matrix corrected as the module docstring explains.
    """
    if not (speed_m_s > 0.0 and lookahead_m > 0.0):
        raise GuidanceError(
            f"gain design needs speed > 0 and lookahead > 0, got {speed_m_s}, {lookahead_m}"
        )
    p1, p2 = poles
    total, product = p1 + p2, p1 * p2
    scale = max(abs(total), abs(product), 1.0)
    if abs(total.imag) > 1e-9 * scale or abs(product.imag) > 1e-9 * scale:
        raise GuidanceError(f"poles must be a conjugate pair or real, got {p1}, {p2}")
    k2 = -total.real
    k1 = product.real / speed_m_s - k2 / lookahead_m
    return PlaneGains(k_d_rad_s_m=k1, k_angle_1_s=k2)
