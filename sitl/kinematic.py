"""The paper's point-mass kinematic model (Guo et al. 2023, Eq. 1), for fast experiments.

Eq. 1 drives speed V, course χ and flight-path angle γ with along-track, lateral and vertical
accelerations:

    ẋ = V cosγ cosχ,  ẏ = V cosγ sinχ,  ż = V sinγ,
    V̇ = a_x,  χ̇ = a_y / (V cosγ),  γ̇ = a_z / V.

It is integrated here in its equivalent vector form, ṗ = V n, V̇ = a·n, ṅ = (a - (a·n) n)/V,
with n the unit velocity direction: the same model, without the singularity of χ at γ = ±90°
(a pure vertical climb, which our paths contain). The acceleration is held over the control
period (zero-order hold, 0.1 s in the paper) and integrated with classical RK4 on sub-steps.
Pure: no clock, no I/O; ``dt_s`` is an argument. NED frame, SI units.

Wind. Eq. 1 is the vehicle's motion through the air; the air itself moves (``sitl.wind``: the
steady wind and its Dryden gusts). As in the paper's Eq. 1 with a wind term, the ground
velocity is the commanded one plus the wind: ṗ = V n + w(t). :func:`drift` adds the air's
displacement ∫ w dt over a step (exact for the wind's held samples), and
:func:`ground_velocity` is what a position sensor sees. With zero command the point mass moves
with the air: a wind of w for a time T carries it by w·T.
"""

from __future__ import annotations

import math
from typing import NamedTuple

from sitl.dynamics import Vec3
from sitl.wind import Wind


class KinematicState(NamedTuple):
    """State of the point-mass model.

    Attributes
    ----------
    pos_ned_m:
        Position, local NED (m).
    speed_m_s:
        Speed V (m/s), >= 0.
    dir_ned:
        Unit velocity direction n in NED.
    """

    pos_ned_m: Vec3
    speed_m_s: float
    dir_ned: Vec3

    @property
    def vel_ned_m_s(self) -> Vec3:
        """Velocity V·n (m/s)."""
        v = self.speed_m_s
        n = self.dir_ned
        return (v * n[0], v * n[1], v * n[2])


def initial_state(
    pos_ned_m: Vec3, speed_m_s: float, course_rad: float = 0.0, climb_rad: float = 0.0
) -> KinematicState:
    """A state from position, speed, course χ (from north, clockwise) and climb angle γ (up > 0)."""
    cg = math.cos(climb_rad)
    return KinematicState(
        pos_ned_m,
        speed_m_s,
        (cg * math.cos(course_rad), cg * math.sin(course_rad), -math.sin(climb_rad)),
    )


def _deriv(v: float, n: Vec3, a: Vec3, speed_floor: float) -> tuple[Vec3, float, Vec3]:
    an = a[0] * n[0] + a[1] * n[1] + a[2] * n[2]
    vv = v if v > speed_floor else speed_floor
    return (
        (v * n[0], v * n[1], v * n[2]),
        an,
        ((a[0] - an * n[0]) / vv, (a[1] - an * n[1]) / vv, (a[2] - an * n[2]) / vv),
    )


def step(
    state: KinematicState, accel_ned_m_s2: Vec3, dt_s: float, substeps: int = 4
) -> KinematicState:
    """Integrate Eq. 1 for ``dt_s`` with the acceleration held constant (RK4, ``substeps``).

    Parameters
    ----------
    state:
        Current state.
    accel_ned_m_s2:
        Commanded acceleration (m/s², NED): its component along n changes the speed (a_x),
        the rest turns the velocity (a_y, a_z of Eq. 1).
    dt_s:
        Control period (s), > 0.
    substeps:
        RK4 sub-steps per period.
    """
    if not dt_s > 0.0:
        raise ValueError(f"dt_s must be > 0, got {dt_s}")
    h = dt_s / substeps
    p, v, n = state
    a = accel_ned_m_s2
    floor = 1e-3
    for _ in range(substeps):
        k1p, k1v, k1n = _deriv(v, n, a, floor)
        n2 = (n[0] + 0.5 * h * k1n[0], n[1] + 0.5 * h * k1n[1], n[2] + 0.5 * h * k1n[2])
        k2p, k2v, k2n = _deriv(v + 0.5 * h * k1v, n2, a, floor)
        n3 = (n[0] + 0.5 * h * k2n[0], n[1] + 0.5 * h * k2n[1], n[2] + 0.5 * h * k2n[2])
        k3p, k3v, k3n = _deriv(v + 0.5 * h * k2v, n3, a, floor)
        n4 = (n[0] + h * k3n[0], n[1] + h * k3n[1], n[2] + h * k3n[2])
        k4p, k4v, k4n = _deriv(v + h * k3v, n4, a, floor)
        c = h / 6.0
        p = (
            p[0] + c * (k1p[0] + 2 * k2p[0] + 2 * k3p[0] + k4p[0]),
            p[1] + c * (k1p[1] + 2 * k2p[1] + 2 * k3p[1] + k4p[1]),
            p[2] + c * (k1p[2] + 2 * k2p[2] + 2 * k3p[2] + k4p[2]),
        )
        v = max(v + c * (k1v + 2 * k2v + 2 * k3v + k4v), 0.0)
        nn = (
            n[0] + c * (k1n[0] + 2 * k2n[0] + 2 * k3n[0] + k4n[0]),
            n[1] + c * (k1n[1] + 2 * k2n[1] + 2 * k3n[1] + k4n[1]),
            n[2] + c * (k1n[2] + 2 * k2n[2] + 2 * k3n[2] + k4n[2]),
        )
        norm = math.sqrt(nn[0] ** 2 + nn[1] ** 2 + nn[2] ** 2)
        n = (nn[0] / norm, nn[1] / norm, nn[2] / norm)
    return KinematicState(p, v, n)


def drift(state: KinematicState, wind: Wind, t_s: float, dt_s: float) -> KinematicState:
    """``state`` carried by the air from ``t_s`` for ``dt_s``: its position plus ∫ w dt (speed
    and direction, which are relative to the air, unchanged)."""
    d = wind.displacement_m(t_s, t_s + dt_s)
    p = state.pos_ned_m
    return KinematicState((p[0] + d[0], p[1] + d[1], p[2] + d[2]), state.speed_m_s, state.dir_ned)


def ground_velocity(state: KinematicState, wind: Wind, t_s: float) -> Vec3:
    """Velocity over the ground at ``t_s``: V·n (through the air) plus the wind, NED, m/s."""
    v = state.vel_ned_m_s
    w = wind.at(t_s)
    return (v[0] + w[0], v[1] + w[1], v[2] + w[2])
