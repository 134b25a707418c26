"""Guidance parameters and the named methods (``traditional``, ``adaptive-heading``, ``paper``,
``improved``).

A method is a frozen ``GuidanceParams``; the four named ones differ only where docs/architecture.md says
they do, so a comparison between them measures the paper's two ideas and our refinements one
at a time.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, replace
from typing import Literal

from fplir_companion.errors import GuidanceError

Switcher = Literal["fixed", "adaptive"]
Heading = Literal["los", "adaptive"]
Setpoints = Literal["velocity", "trajectory"]

#: The setpoint modes (``GuidanceParams.setpoints``).
SETPOINT_MODES: tuple[str, ...] = ("velocity", "trajectory")

METHODS: tuple[str, ...] = ("traditional", "adaptive-heading", "paper", "improved")


@dataclass(frozen=True, slots=True)
class GuidanceParams:
    """Everything a guidance step needs besides the path.

    Attributes
    ----------
    method:
        Name of the preset these parameters came from (reported in summaries).
    speed_m_s:
        Cruise speed V (m/s).
    lookahead_m:
        LOS lookahead Δ (m) (paper Table 2: 0.5).
    switcher:
        ``fixed`` (Eq. 3, radius R0) or ``adaptive`` (Eq. 5).
    r0_m, r_min_m, k_m, a_s_m, b_1_rad:
        Eq. 5 parameters R0, R_min, k, a, b (paper Sec. 4: R0 = 0.5, k = 0.2, a = 2, b = 1).
    heading:
        ``los`` (the LOS vector) or ``adaptive`` (Eq. 6 with scaling coefficient ``m_1_m``).
    m_1_m:
        Eq. 6 scaling coefficient m (1/m) (paper: 2.5).
    heading_blend:
        Weight of Eq. 6 in the direction (0 = pure LOS angle, 1 = pure Eq. 6); only used with
        ``heading = "adaptive"``.
    damping, settling_time_s:
        Requested closed-loop poles of each plane.
    max_approach_angle_rad:
        Bound on the desired angle to the path including the cross-track term (< π/2), so the
        robot always makes progress along the path and converges from any offset.
    max_turn_rate_rad_s:
        Bound on the commanded turn rate of the velocity direction (rad/s).
    los_next_segment:
        When the LOS sphere reaches past P_i, put the LOS point on the next segment instead of
        clamping it at P_i (a refinement; the paper keeps it on the current segment).
    corner_speed:
        Slow down towards sharp corners (a refinement for the real vehicle; off in the paper
        comparison).
    corner_speed_min_ratio:
        Speed at a hairpin as a fraction of cruise; gentle corners are slowed less.
    corner_deviation_m:
        With ``corner_speed`` and ``fillet``: a corner is never flown slower than the speed
        whose arc stays within this distance of the two segments (m), so that a corner the
        vehicle can round that closely (at a low cruise speed, or a wide one) is not slowed
        for nothing; None: the linear profile of ``corner_speed_min_ratio`` alone.
    max_accel_m_s2:
        Along-track acceleration used by the corner speed profile (m/s²).
    fillet:
        Switch at, and follow, the arc tangent to both segments of each corner with its turn
        rate fed forward (``fillet``), instead of an acceptance circle.
    fillet_lateral_accel_m_s2:
        Lateral acceleration the arc may need, sets its radius r = V²/a (m/s²).
    fillet_min_radius_m:
        Smallest arc radius (m).
    fillet_min_arc_s:
        Shortest time on an arc at the corner speed (s): at least a few control periods, and
        a few of the vehicle's own time constants on a real vehicle.
    end_radius_m:
        Acceptance radius of the last waypoint (m); None: the switcher's.
    cross_track_integral:
        Integral action on the lateral cross-track error (integral LOS, Børhaug, Pettersen and
        Fossen 2008): the law's cross-track term acts on d_e + κ σ, with
        σ̇ = V d_e / ((d_e + κ σ)² + Δ²), so a steady crosswind (a drift the law must lean
        into) leaves no standing offset on a straight leg. Anti-windup: σ starts at 0 on a
        hand-over, is reset on every segment switch, and frozen on a corner arc and while the
        turn rate is at its bound.
    integral_kappa_m:
        κ (m): the integral's weight in the cross-track term.
    integral_max_m:
        Bound on |κ σ| (m).
    lead_time_s:
        The service steps guidance at the position the vehicle will have this much later
        (from its measured velocity), compensating the autopilot's response lag (s); 0 in the
        kinematic model, which has none.
    setpoints:
        What the service sends the autopilot (the kinematic model flies the law's velocity
        either way). ``velocity``: the law's velocity and acceleration feed-forward, the
        autopilot's velocity loop closing the corner. ``trajectory``: the reference the
        guidance plans (``reference``: the point moving along the filleted path at the speed
        profile) as position, velocity and acceleration together, the velocity corrected by
        the law's cross-track terms, so the autopilot's position controller tracks it as it
        tracks its own AUTO reference. Needs ``fillet`` (a path without arcs has no
        acceleration a vehicle can fly at its corners).
    trajectory_lead_max_m:
        With ``trajectory`` setpoints: the reference is never farther ahead of the vehicle
        along the path than this (m), so a vehicle held back (wind, a limit) is pulled on
        gently instead of chasing a point running away from it.
    trajectory_cross_track_weight:
        With ``trajectory`` setpoints: the share of the law's cross-track correction added to
        the reference's velocity (0: none, the autopilot's position controller alone pulls
        the vehicle onto the path; 1: all of it, on top of that pull). All of it pulls
        twice, and overshoots: on paper-abc at 0.5 m/s under ArduCopter, 8.5 / 10.2 / 7.9 cm
        at the corners against 3.8 / 4.9 / 4.4 cm with half (docs/tuning.md).
    trajectory_accel_lead_s:
        With ``trajectory`` setpoints: the centripetal acceleration sent is the reference's
        this much later along the path (s), so that it reaches the rotors, through the
        autopilot's attitude and thrust lags, as the reference enters the arc, not after.
    """

    method: str = "traditional"
    speed_m_s: float = 0.2
    lookahead_m: float = 0.5
    switcher: Switcher = "fixed"
    r0_m: float = 0.5
    r_min_m: float = 0.2
    k_m: float = 0.2
    a_s_m: float = 2.0
    b_1_rad: float = 1.0
    heading: Heading = "los"
    m_1_m: float = 2.5
    heading_blend: float = 1.0
    damping: float = 0.8
    settling_time_s: float = 3.0
    max_approach_angle_rad: float = math.radians(80.0)
    max_turn_rate_rad_s: float = 2.0
    los_next_segment: bool = False
    corner_speed: bool = False
    corner_speed_min_ratio: float = 0.6
    corner_deviation_m: float | None = None
    max_accel_m_s2: float = 0.5
    fillet: bool = False
    fillet_lateral_accel_m_s2: float = 2.0
    fillet_min_radius_m: float = 0.02
    fillet_min_arc_s: float = 0.5
    end_radius_m: float | None = None
    cross_track_integral: bool = False
    integral_kappa_m: float = 0.5
    integral_max_m: float = 0.3
    lead_time_s: float = 0.0
    setpoints: Setpoints = "velocity"
    trajectory_lead_max_m: float = 0.3
    trajectory_cross_track_weight: float = 0.5
    trajectory_accel_lead_s: float = 0.0

    def validate(self) -> None:
        """Raise ``GuidanceError`` naming the first out-of-range parameter."""
        checks: list[tuple[str, bool]] = [
            ("speed_m_s", 0.0 < self.speed_m_s <= 10.0),
            ("lookahead_m", 0.0 < self.lookahead_m <= 50.0),
            ("r0_m", 0.0 < self.r0_m <= 50.0),
            ("r_min_m", 0.0 < self.r_min_m <= 50.0),
            ("k_m", 0.0 <= self.k_m <= 50.0),
            ("a_s_m", math.isfinite(self.a_s_m)),
            ("b_1_rad", math.isfinite(self.b_1_rad)),
            ("m_1_m", 0.0 < self.m_1_m <= 100.0),
            ("heading_blend", 0.0 <= self.heading_blend <= 1.0),
            ("damping", 0.1 <= self.damping <= 2.0),
            ("settling_time_s", 0.2 <= self.settling_time_s <= 60.0),
            ("max_approach_angle_rad", 0.0 < self.max_approach_angle_rad < math.pi / 2),
            ("max_turn_rate_rad_s", 0.0 < self.max_turn_rate_rad_s <= 10.0),
            ("corner_speed_min_ratio", 0.05 <= self.corner_speed_min_ratio <= 1.0),
            ("max_accel_m_s2", 0.0 < self.max_accel_m_s2 <= 20.0),
            ("fillet_lateral_accel_m_s2", 0.0 < self.fillet_lateral_accel_m_s2 <= 20.0),
            ("fillet_min_radius_m", 0.0 < self.fillet_min_radius_m <= 50.0),
            ("fillet_min_arc_s", 0.0 < self.fillet_min_arc_s <= 60.0),
            ("integral_kappa_m", 0.0 < self.integral_kappa_m <= 10.0),
            ("integral_max_m", 0.0 < self.integral_max_m <= 5.0),
            ("lead_time_s", 0.0 <= self.lead_time_s <= 2.0),
            ("trajectory_lead_max_m", 0.01 <= self.trajectory_lead_max_m <= 5.0),
            ("trajectory_cross_track_weight", 0.0 <= self.trajectory_cross_track_weight <= 1.0),
            ("trajectory_accel_lead_s", 0.0 <= self.trajectory_accel_lead_s <= 2.0),
        ]
        for name, ok in checks:
            if not ok:
                raise GuidanceError(
                    f"guidance parameter {name} = {getattr(self, name)!r} is out of range"
                )
        e = self.corner_deviation_m
        if e is not None and not 0.0 < e <= 5.0:
            raise GuidanceError(f"guidance parameter corner_deviation_m = {e!r} is out of range")
        if self.end_radius_m is not None and not 0.0 < self.end_radius_m <= 50.0:
            raise GuidanceError(
                f"guidance parameter end_radius_m = {self.end_radius_m!r} is out of range"
            )
        if self.switcher not in ("fixed", "adaptive"):
            raise GuidanceError(
                f"guidance parameter switcher = {self.switcher!r}: use fixed or adaptive"
            )
        if self.heading not in ("los", "adaptive"):
            raise GuidanceError(
                f"guidance parameter heading = {self.heading!r}: use los or adaptive"
            )
        if self.setpoints not in SETPOINT_MODES:
            raise GuidanceError(
                f"guidance parameter setpoints = {self.setpoints!r}: use velocity or trajectory"
            )
        if self.setpoints == "trajectory" and not self.fillet:
            raise GuidanceError(
                f"guidance parameter setpoints = 'trajectory' needs corner arcs (fillet = true, "
                f"the improved method); {self.method} flies velocity setpoints"
            )


def method_params(name: str, speed_m_s: float = 0.2, **overrides: object) -> GuidanceParams:
    """The parameters of a named method at a cruise speed.

    ``traditional``
        LOS heading + fixed circle R0 (paper Sec. 3.1).
    ``adaptive-heading``
        Eq. 6 heading + fixed circle (paper Sec. 4.1).
    ``paper``
        Eq. 6 heading + Eq. 5 circle: the paper's improved LOS as written, with only the fixes
        soundness needs (corrected A matrix and law signs, bounded cross-track term, missed-circle
        switch).
    ``improved``
        Our refinement; see ``IMPROVED_CHANGES`` for every change and its reason.
    """
    base = GuidanceParams(method=name, speed_m_s=speed_m_s)
    if name == "traditional":
        p = base
    elif name == "adaptive-heading":
        p = replace(base, heading="adaptive")
    elif name == "paper":
        p = replace(base, heading="adaptive", switcher="adaptive")
    elif name == "improved":
        p = replace(
            base,
            heading="adaptive",
            switcher="adaptive",
            fillet=True,
            settling_time_s=2.0,
            end_radius_m=0.05,
        )
    else:
        raise GuidanceError(f"unknown method {name!r}: use one of {', '.join(METHODS)}")
    if overrides:
        p = replace(p, **overrides)  # type: ignore[arg-type]
    p.validate()
    return p


Autopilot = Literal["builtin", "ardupilot"]

#: The autopilots ``improved`` has a vehicle profile for (``for_vehicle``).
AUTOPILOTS: tuple[str, ...] = ("builtin", "ardupilot")

#: ``improved`` on a real vehicle (the service): values measured against the SITL's autopilot.
#: A value of a vehicle profile: a number, a switch, or a choice (``setpoints``).
ProfileValue = float | bool | str

VEHICLE_PROFILE: dict[str, ProfileValue] = {
    "corner_speed": True,
    "corner_speed_min_ratio": 0.3,
    "max_accel_m_s2": 0.25,
    "fillet_min_arc_s": 1.0,
    "settling_time_s": 1.5,
    "lead_time_s": 0.1,
    # Trajectory setpoints: its position controller pulls hard enough alone (paper-abc at
    # 0.5 m/s: 4.6-5.0 / 4.3-4.6 / 2.9 cm, and 5.5 / 5.3 / 4.5 cm with all the law's
    # correction; docs/tuning.md).
    "trajectory_cross_track_weight": 0.0,
}

#: ``improved`` behind ArduCopter's GUIDED: tuned on the FPLIR model under ArduCopter SITL
#: (``--physics fplir``, 2026-12-17; the measurements are in docs/tuning.md and docs/sitl.md).
#: paper-abc: 2.0-2.1 / 2.3-2.5 / 2.4-2.8 cm in 134.5-134.6 s at 0.2 m/s (AUTO 3.2-3.6 /
#: 4.9-5.0 / 5.4-5.5 cm, 134.8 s), 5.7-5.8 / 5.8 / 4.4-4.7 cm in 55.4 s at 0.5 m/s (AUTO
#: 6.2-6.6 / 8.1 / 8.0-8.2 cm, 55.6 s).
ARDUPILOT_PROFILE: dict[str, ProfileValue] = {
    "corner_speed": True,
    "corner_speed_min_ratio": 0.2,  # was 0.05 (hexa): buys the path time
    "max_accel_m_s2": 0.5,
    "fillet_min_arc_s": 1.4,  # was 0.5 (hexa): the heavy FPLIR needs long arcs
    "fillet_lateral_accel_m_s2": 1.0,
    "corner_deviation_m": 0.03,  # was 0.015 (hexa): keeps 0.2 m/s corners fast with long arcs
    "settling_time_s": 1.5,
    "lead_time_s": 0.2,
    # Trajectory setpoints: the arc's acceleration sent 0.25 s early, through the FPLIR's
    # attitude and rotor lags (paper-abc at 0.5 m/s, with half the law's correction:
    # 3.7 / 5.6 / 3.4 cm; neither: 4.2 / 5.8 / 6.6 cm; docs/tuning.md).
    "trajectory_accel_lead_s": 0.25,
}

#: The vehicle profile of each autopilot.
VEHICLE_PROFILES: dict[str, dict[str, ProfileValue]] = {
    "builtin": VEHICLE_PROFILE,
    "ardupilot": ARDUPILOT_PROFILE,
}


def for_vehicle(
    p: GuidanceParams,
    keep: frozenset[str] = frozenset(),
    autopilot: Autopilot = "builtin",
    values: Mapping[str, ProfileValue] | None = None,
) -> GuidanceParams:
    """``improved`` as the service flies it on a real vehicle (other methods unchanged).

    The kinematic model follows its commands at once; a multicopter behind its autopilot
    answers a velocity setpoint after a few tenths of a second, so the refinements that are off
    in the paper comparison are on here: a corner speed profile, corner arcs that last several
    of the autopilot's time constants, guidance evaluated ahead on the measured velocity
    (latency compensation) and a faster settling time. ``autopilot`` picks the profile measured
    against it: ``builtin`` (``VEHICLE_PROFILE``, fplir-sitl's ArduCopter-like autopilot) or
    ``ardupilot`` (``ARDUPILOT_PROFILE``, ArduCopter's GUIDED, tuned on the FPLIR model under
    ArduCopter SITL). ``values``, when given, is the profile instead (a profile file's, read
    by ``files.profilefile``; ``autopilot`` is then not used). Fields named in ``keep`` stay
    as the user set them.

    How each value was measured and chosen, and what was tried and not kept: docs/tuning.md.

    Parameters
    ----------
    p:
        Parameters of a named method.
    keep:
        Field names the user set explicitly (config overrides), left as they are.
    autopilot:
        Whose profile: ``builtin`` or ``ardupilot``.
    values:
        A profile's values (``GuidanceParams`` fields), used instead of ``autopilot``'s.

    Raises
    ------
    GuidanceError
        An unknown autopilot.
    """
    if values is None and autopilot not in VEHICLE_PROFILES:
        raise GuidanceError(f"unknown autopilot {autopilot!r}: use {', '.join(AUTOPILOTS)}")
    if p.method != "improved":
        return p
    profile = VEHICLE_PROFILES[autopilot] if values is None else values
    changes = {k: v for k, v in profile.items() if k not in keep}
    out = replace(p, **changes)  # type: ignore[arg-type]
    out.validate()
    return out


#: Every change of ``improved`` from ``paper``, and why (also in docs/guidance.md).
IMPROVED_CHANGES: tuple[str, ...] = (
    "Corner fillets replace the acceptance circle (``fillet``): the robot switches at the entry "
    "tangent point of the arc of radius r = V²/a_lat (a_lat = 2 m/s²) tangent to both segments "
    "and follows the arc with its turn rate fed forward. Why: with any circle (Eq. 3 or Eq. 5) "
    "the switch hands the law a step in cross-track and heading error, and the corner peak is "
    "the closed loop's recovery from it (11-23 cm on paper-abc, whatever the radius); on the "
    "arc there is no step. Eq. 5's principle — switch earlier at sharp corners and at higher "
    "speed — becomes exact: T = r / tan(θ/2).",
    "Faster poles (settling 2 s instead of 3 s, damping 0.8 kept): without the switching step "
    "there is no overshoot to fear, and the faster loop halves the residual error on the arc.",
    "A tight end radius (0.05 m): the last waypoint is where the robot lands on the line.",
    "Kept from the paper: the Eq. 6 heading (near the path, with poles placed, it behaves like "
    "LOS with lookahead 1/m — the placed poles, not the heading choice, set the response — and "
    "far from the path it heads straight for it), the state-feedback law with pole placement "
    "(corrected as in ``gains``).",
    "Optional, for the real vehicle (off in the paper comparison): a corner speed profile "
    "(``corner_speed``, down to 60 % of cruise at a hairpin, as the autopilot's own AUTO does) "
    "and the acceleration feed-forward in every setpoint.",
)
