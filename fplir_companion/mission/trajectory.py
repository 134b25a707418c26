"""Trajectory setpoints of a flight (``setpoints = "trajectory"``): the reference of the
guidance being flown, kept across steps (pure).

``MissionLogic`` flies a path as a join leg and pieces cut at holds, each with its own
``Guidance``. ``TrajectorySetpoints`` keeps the reference (``guidance.reference``) of the one
being flown: built when the guidance changes (the join leg to the path, the next piece after a
hold), started again from the vehicle after a pause in the steps (a hand-over, stale
telemetry, a reboot, a ground station's pause), and turned with the law's output into the
position, velocity and acceleration one setpoint sends.
"""

from __future__ import annotations

from fplir_companion.guidance.law import Guidance, GuidanceOutput
from fplir_companion.guidance.reference import (
    ReferencePath,
    ReferenceState,
    reference_path,
    start_reference,
    step_reference,
    trajectory_velocity,
)
from fplir_companion.guidance.vec import Vec3

_ZERO: Vec3 = (0.0, 0.0, 0.0)


class TrajectorySetpoints:
    """The reference of the guidance being flown, and the setpoints it makes."""

    def __init__(self) -> None:
        self._path: ReferencePath | None = None
        self._state: ReferenceState | None = None
        self._last_pos_ned_m: Vec3 | None = None

    def restart(self) -> None:
        """Start the reference again from the vehicle at the next step (the steps paused)."""
        self._state = None
        self._last_pos_ned_m = None

    def output(
        self,
        g: Guidance,
        segment: int,
        out: GuidanceOutput,
        pos_ned_m: Vec3,
        vel_ned_m_s: Vec3,
        dt_s: float,
    ) -> GuidanceOutput:
        """``out`` (the law's step on ``g``, now on ``segment`` of it) as a trajectory
        setpoint: the reference point as the position target, its velocity with the law's
        cross-track correction, its acceleration. ``pos_ned_m`` and ``vel_ned_m_s`` are the
        vehicle's measured position and velocity."""
        rp = self._path
        if rp is None or rp.guidance is not g:
            rp = self._path = reference_path(g)
            # A new guidance (the join leg's end, the next piece): from where the last
            # reference was, so that the position target does not jump back to the vehicle.
            self._state = start_reference(rp, pos_ned_m, vel_ned_m_s, segment, self._last_pos_ned_m)
        elif self._state is None:
            self._state = start_reference(rp, pos_ned_m, vel_ned_m_s, segment)
        self._state, ref = step_reference(rp, self._state, pos_ned_m, dt_s)
        self._last_pos_ned_m = ref.pos_ned_m
        return out._replace(
            vel_ned_m_s=trajectory_velocity(
                ref, out.vel_ned_m_s, g.params.trajectory_cross_track_weight
            ),
            accel_ned_m_s2=ref.accel_ned_m_s2,
            target_ned_m=ref.pos_ned_m,
        )


def held_at(out: GuidanceOutput, point_ned_m: Vec3) -> GuidanceOutput:
    """A hold's output (a hold waypoint, a pause) as a trajectory setpoint: the point itself
    as the position target, at rest; the autopilot's position controller holds it."""
    return out._replace(vel_ned_m_s=_ZERO, accel_ned_m_s2=_ZERO, target_ned_m=point_ned_m)
