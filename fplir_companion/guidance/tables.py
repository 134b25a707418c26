"""What guidance derives once per path: each waypoint's corner (switching rule, arc, speed) and
each segment's path frame.

A step needs, at the waypoint ending its segment and at the one starting it, the switcher's
acceptance radius (Guo et al. 2023, Eq. 3 or Eq. 5), the corner's fillet if the method rounds
corners (``fillet``, the ``improved`` method's replacement for the acceptance circle) and the
corner's speed (``speed.corner_speed_m_s``). None of these changes during a flight except Eq. 5's
radius, which depends on the robot's speed; so they are derived once, when the guidance is built
(``corner_table``), one ``Corner`` per waypoint. The path frame a step works in (``Frame``) is
the segment's own, fixed (``segment_frames``), except on a corner arc, where ``track.arc_frame``
turns it with the robot.
"""

from __future__ import annotations

from typing import NamedTuple

from fplir_companion.guidance.fillet import Fillet
from fplir_companion.guidance.params import GuidanceParams
from fplir_companion.guidance.path import WaypointPath
from fplir_companion.guidance.speed import corner_speed_m_s
from fplir_companion.guidance.vec import Vec3

_ZERO: Vec3 = (0.0, 0.0, 0.0)


class Frame(NamedTuple):
    """The path frame the law works in (see ``path``), and how it turns."""

    u: Vec3
    """Along the path (unit, NED)."""
    l: Vec3
    """Lateral, to the right (unit, NED)."""
    w: Vec3
    """Normal, u × l (unit, NED)."""
    axis: Vec3 = _ZERO
    """The axis the frame turns about: the arc's; zero on a segment."""
    rate_rad_s: float = 0.0
    """The frame's turn rate about ``axis`` (rad/s), fed forward; 0 on a segment."""
    arc_point_ned_m: Vec3 | None = None
    """On an arc, its point at the robot's angle (the reference); None on a segment."""


def segment_frames(path: WaypointPath) -> tuple[Frame, ...]:
    """Each segment's own path frame: fixed, no turn."""
    return tuple(Frame(u=s.u, l=s.l, w=s.w) for s in path.segments)


class Corner(NamedTuple):
    """What the switcher and the speed profile use at one waypoint."""

    angle_rad: float
    """θ: the angle between the segments meeting there, π straight through (Eq. 5)."""
    fillet: Fillet | None
    """The arc rounding the corner (``fillet``), or None: no arc (an acceptance circle)."""
    fixed_radius_m: float | None
    """The acceptance radius where it does not depend on speed (m): the end radius at the last
    waypoint, the fillet's tangent distance T, or R0 (Eq. 3); None: Eq. 5 at the robot's speed."""
    lead_m: float
    """How far before the waypoint, along-track, passing it counts (m): T with a fillet, else 0
    (the switch comes at the arc's entry tangent point)."""
    speed_m_s: float
    """The speed through the corner (``speed.corner_speed_m_s``)."""

    @property
    def tangent_m(self) -> float:
        """The fillet's tangent distance T (m), 0 without one: where the corner's arc begins
        on the incoming segment, and ends on the outgoing one."""
        return self.fillet.tangent_m if self.fillet is not None else 0.0


def corner_table(
    path: WaypointPath, p: GuidanceParams, fillets: tuple[Fillet | None, ...]
) -> tuple[Corner, ...]:
    """Each waypoint's corner: its switching radius, arc and speed.

    The radius is ``end_radius_m`` at the last waypoint if set, else the fillet's tangent
    distance T with the lead T too (the switch comes at the arc's entry), else the switcher's:
    R0 (Eq. 3), or Eq. 5, which depends on the speed (None here; ``track.acceptance_radius_m``).
    ``fillets`` is one per waypoint, or empty when the method has none.
    """
    last = len(path.waypoints_ned_m) - 1
    out: list[Corner] = []
    for wp, angle in enumerate(path.corner_angles_rad):
        f = fillets[wp] if fillets else None
        radius: float | None = None
        lead = 0.0
        if wp >= last and p.end_radius_m is not None:
            radius = p.end_radius_m
        elif f is not None:
            radius = lead = f.tangent_m
        elif p.switcher == "fixed":
            radius = p.r0_m
        out.append(
            Corner(
                angle_rad=angle,
                fillet=f,
                fixed_radius_m=radius,
                lead_m=lead,
                speed_m_s=corner_speed_m_s(p, angle),
            )
        )
    return tuple(out)
