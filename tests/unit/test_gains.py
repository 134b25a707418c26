"""The linearised error system (with the -V/Δ² term) and pole placement."""

from __future__ import annotations

import math

import control
import numpy as np
import pytest

from fplir_companion.errors import GuidanceError
from fplir_companion.guidance.gains import desired_poles, error_system, place_gains

V, DELTA = 0.2, 0.5


def _errors(y_m: float, chi_rad: float) -> np.ndarray:
    """(d_e, ψ_e) of a robot at lateral offset y (east of a path along north), course χ."""
    along = math.sqrt(DELTA**2 - y_m**2)
    psi_los = math.atan2(-y_m, along)  # the LOS point is `along` ahead on the path (y = 0)
    return np.array([-y_m, psi_los - chi_rad])


def _state(e: np.ndarray) -> tuple[float, float]:
    y = -e[0]
    along = math.sqrt(DELTA**2 - y**2)
    return y, math.atan2(-y, along) - e[1]


def _edot(e: np.ndarray, u: float) -> np.ndarray:
    """Nonlinear error dynamics from the geometry: ẏ = V sin χ, χ̇ = ω = -u (numerical chain rule)."""
    y, chi = _state(e)
    h = 1e-7
    de_dy = (_errors(y + h, chi) - _errors(y - h, chi)) / (2 * h)
    de_dchi = (_errors(y, chi + h) - _errors(y, chi - h)) / (2 * h)
    return de_dy * V * math.sin(chi) + de_dchi * (-u)


def _numerical_jacobian() -> tuple[np.ndarray, np.ndarray]:
    h = 1e-5
    a = np.zeros((2, 2))
    for j in range(2):
        dx = np.zeros(2)
        dx[j] = h
        a[:, j] = (_edot(dx, 0.0) - _edot(-dx, 0.0)) / (2 * h)
    b = ((_edot(np.zeros(2), h) - _edot(np.zeros(2), -h)) / (2 * h)).reshape(2, 1)
    return a, b


def test_error_system_matches_numerical_jacobian() -> None:
    a_num, b_num = _numerical_jacobian()
    a, b = error_system(V, DELTA)
    np.testing.assert_allclose(a, a_num, rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(b, b_num, rtol=1e-4, atol=1e-6)
    assert a[1, 0] == pytest.approx(-V / DELTA**2)  # the term the paper's Eq. 16 drops


def test_paper_eq16_is_not_the_linearisation() -> None:
    a_num, _ = _numerical_jacobian()
    a_paper = np.array([[-V / DELTA, V], [0.0, V / DELTA]])
    assert abs(a_paper[1, 0] - a_num[1, 0]) > 0.5


@pytest.mark.parametrize(("damping", "settling_s"), [(0.8, 3.0), (0.7, 2.0), (1.2, 4.0)])
def test_closed_loop_poles_equal_requested(damping: float, settling_s: float) -> None:
    poles = desired_poles(damping, settling_s)
    g = place_gains(V, DELTA, poles)
    k = np.array([[g.k_d_rad_s_m, g.k_angle_1_s]])
    a_num, b_num = _numerical_jacobian()
    got = np.sort_complex(np.linalg.eigvals(a_num - b_num @ k))
    np.testing.assert_allclose(got, np.sort_complex(np.array(poles)), rtol=1e-3, atol=1e-4)


def test_default_poles_hand_computed() -> None:
    # ζ = 0.8, T_s = 3 s: ω_n = 4/(ζ T_s) = 5/3 rad/s; poles -4/3 ± 1j.
    p1, p2 = desired_poles(0.8, 3.0)
    assert p1 == pytest.approx(complex(-4 / 3, 1.0))
    assert p2 == pytest.approx(complex(-4 / 3, -1.0))
    # Characteristic polynomial s² + (k2 - 0) s + ...: with A, B above,
    # det(sI - A + BK) = s² + k2 s + (V/Δ) k2 + V k1 - ... ; check the spin limit instead:
    g = place_gains(V, DELTA, (p1, p2))
    assert g.k_angle_1_s * math.pi / g.k_d_rad_s_m == pytest.approx(0.98, abs=0.01)


@pytest.mark.parametrize("speed_m_s", [0.05, 0.2, 0.5, 1.0, 3.0])
@pytest.mark.parametrize("lookahead_m", [0.2, 0.5, 2.0])
@pytest.mark.parametrize(
    ("damping", "settling_s"), [(0.8, 3.0), (0.8, 1.5), (0.5, 2.0), (1.5, 4.0)]
)
def test_closed_form_equals_control_place(
    speed_m_s: float, lookahead_m: float, damping: float, settling_s: float
) -> None:
    poles = desired_poles(damping, settling_s)
    a, b = error_system(speed_m_s, lookahead_m)
    k = control.place(a, b, list(poles))
    g = place_gains(speed_m_s, lookahead_m, poles)
    assert g.k_d_rad_s_m == pytest.approx(float(k[0, 0]), rel=1e-7, abs=1e-9)
    assert g.k_angle_1_s == pytest.approx(float(k[0, 1]), rel=1e-7, abs=1e-9)


def test_poles_that_no_real_gain_places_are_refused() -> None:
    with pytest.raises(GuidanceError, match="conjugate pair or real"):
        place_gains(V, DELTA, (complex(-1.0, 1.0), complex(-2.0, 0.0)))


def test_bad_design_inputs() -> None:
    with pytest.raises(GuidanceError, match="damping"):
        desired_poles(0.0, 3.0)
    with pytest.raises(GuidanceError, match="speed"):
        place_gains(0.0, 0.5, desired_poles(0.8, 3.0))
