"""The commanded speed: cruise, or a profile slowing into corners and speeding out of them.

The paper (Guo et al. 2023) flies at a constant speed V (its Eq. 1 model). A multicopter behind
its autopilot cannot turn a sharp corner at cruise within a few centimetres, so with
``corner_speed`` (a refinement, off in the paper comparison) the speed drops towards each
corner and comes back after it, at most ``max_accel_m_s2`` either way, as the autopilot's own
AUTO mode does. The along-track acceleration towards the commanded speed is part of the
step's feed-forward (``along_track_accel_m_s2``).
"""

from __future__ import annotations

import math

from fplir_companion.guidance.params import GuidanceParams

#: The speed at the last waypoint, as a fraction of ``corner_speed_min_ratio`` × cruise: a crawl,
#: so the robot arrives on its end radius instead of running through it.
END_CRAWL_FRACTION = 0.25

#: The along-track acceleration reaches the commanded speed over at least this long (s), so a
#: short control period does not turn a speed step into a spike.
MIN_SPEED_RESPONSE_S = 0.2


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


def end_crawl_m_s(p: GuidanceParams) -> float:
    """The speed the profile brakes to at the last waypoint (m/s)."""
    return p.corner_speed_min_ratio * END_CRAWL_FRACTION * p.speed_m_s


def profile_speed_m_s(
    p: GuidanceParams,
    *,
    along_m: float,
    brake_along_m: float,
    end_speed_m_s: float,
    start_tangent_m: float,
    start_speed_m_s: float | None,
) -> float:
    """The ``corner_speed`` profile on one segment, at ``along_m`` from its start.

    v = min(V, sqrt(v_next² + 2 a_max s_to_go), sqrt(v_prev² + 2 a_max s_gone)): braking to
    the next corner's speed ``end_speed_m_s`` by ``brake_along_m`` (its arc's entry; a crawl at
    the last waypoint), and speeding up from the previous corner's ``start_speed_m_s`` after its
    arc ends at ``start_tangent_m`` (that speed on the arc itself, where s_gone is 0). None: the
    first segment, no corner behind it. Each distance counts from 0 once passed.
    """
    a = p.max_accel_m_s2
    to_go = max(brake_along_m - along_m, 0.0)
    v = min(p.speed_m_s, math.sqrt(end_speed_m_s * end_speed_m_s + 2.0 * a * to_go))
    if start_speed_m_s is not None:
        gone = max(along_m - start_tangent_m, 0.0)
        v = min(v, math.sqrt(start_speed_m_s * start_speed_m_s + 2.0 * a * gone))
    return v


def along_track_accel_m_s2(
    p: GuidanceParams, commanded_m_s: float, speed_now_m_s: float, dt_s: float
) -> float:
    """The along-track acceleration towards the commanded speed (the profile's a_x, m/s²).

    The speed difference over the control period (at least ``MIN_SPEED_RESPONSE_S``), bounded
    to ±``max_accel_m_s2``.
    """
    a = (commanded_m_s - speed_now_m_s) / (
        dt_s if dt_s > MIN_SPEED_RESPONSE_S else MIN_SPEED_RESPONSE_S
    )
    a_max = p.max_accel_m_s2
    return a_max if a > a_max else (-a_max if a < -a_max else a)
