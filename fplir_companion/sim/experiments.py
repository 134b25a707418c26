"""Closed-loop runs of the guidance on the paper's kinematic model, and their summaries.

This is where ``compare`` gets its numbers: guidance (pure) and the Eq. 1 point-mass model
(``sitl.kinematic``, pure) stepped together at the paper's control period of 0.1 s, then the
metrics of ``guidance.metrics``. Simulated time only; no clock, no I/O.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from fplir_companion.guidance.law import (
    GuidanceOutput,
    held_output,
    initial_state,
    make_guidance,
    step,
)
from fplir_companion.guidance.metrics import RunMetrics, following_error, run_metrics, summary_of
from fplir_companion.guidance.params import GuidanceParams
from fplir_companion.guidance.path import WaypointPath, split_at_holds
from fplir_companion.guidance.vec import Vec3
from fplir_companion.mission.logic import HOLD_APPROACH_MAX_S, HOLD_ARRIVAL_M, HOLD_GAIN_1_S
from sitl import kinematic
from sitl.wind import Wind

CONTROL_PERIOD_S = 0.1


@dataclass(frozen=True, slots=True)
class Run:
    """One closed-loop run: samples, switch events and metrics."""

    path: WaypointPath
    params: GuidanceParams
    model: str
    times_s: tuple[float, ...]
    pos_ned_m: tuple[Vec3, ...]
    errors_m: tuple[float, ...]
    outputs: tuple[GuidanceOutput, ...]
    switch_times_s: dict[int, float]
    radii_m: dict[int, float]
    metrics: RunMetrics


def simulate_kinematic(
    path: WaypointPath,
    params: GuidanceParams,
    start_ned_m: Vec3 | None = None,
    max_duration_s: float | None = None,
    dt_s: float = CONTROL_PERIOD_S,
    wind: Wind | None = None,
) -> Run:
    """Fly ``path`` with ``params`` on the kinematic model from ``start_ned_m``.

    Timed holds (``WaypointPath.hold_s``) are flown as the service flies them
    (``mission.logic``): the path is cut at its hold waypoints (``guidance.path.split_at_holds``)
    and each piece flown by its own guidance, so a hold waypoint is reached as a piece's end
    (its end radius), not rounded as a corner. There the point mass stops, settles onto the
    waypoint with the service's hold velocity (``HOLD_GAIN_1_S`` × the distance, at most the
    cruise speed, flown as a velocity), starts the hold's clock within ``HOLD_ARRIVAL_M`` of it
    (or after ``HOLD_APPROACH_MAX_S``), holds ``hold_s`` (to the first control period at or
    after it), and flies on with the next piece. Eq. 1 has no thrust limit to brake or speed
    up with, and the law turns a velocity, not a standstill (its acceleration is zero at zero
    speed): the model stops at once and resumes at once with the first setpoint's velocity,
    where the SITL's vehicle brakes and accelerates for about a second. A hold at the last
    waypoint comes before the run completes; one at the first waypoint is held when the run
    starts on it (within ``HOLD_ARRIVAL_M``), as a join onto it is in the service. The
    samples inside a hold are left out of the metrics, as the SITL's are, and the summary's
    ``hold_s`` is the span from reaching each hold waypoint to the end of its hold.

    Parameters
    ----------
    path:
        The path.
    params:
        Guidance parameters (a named method's).
    start_ned_m:
        Start position (default: the path's start, else its first waypoint).
    max_duration_s:
        Give up after this much simulated time (default: 3× the path length at cruise speed
        plus a margin for the approach from the start, plus the holds).
    dt_s:
        Control period (s).
    wind:
        The air (``sitl.wind``: steady wind and seeded gusts), or None for still air. The
        point mass drifts with it (``sitl.kinematic.drift``: ground velocity = commanded +
        wind), during holds too, and guidance sees the ground velocity.
    """
    # Calm air is no air: the still-air run is the same computation as before.
    air = wind if wind is not None and (any(wind.steady_ned_m_s) or wind.gust_std_m_s) else None
    pieces = split_at_holds(path)
    guides = [make_guidance(pc.path, params) for pc in pieces]
    wps = path.waypoints_ned_m
    last_wp = len(wps) - 1
    start = start_ned_m or path.start_ned_m or wps[0]
    if max_duration_s is None:
        approach = min(math.dist(start, w) for w in wps)
        max_duration_s = (
            3.0 * (path.length_m + 2.0 * approach) / params.speed_m_s + 30.0 + sum(path.hold_s)
        )
    # The paper starts at cruise speed with χ = γ = 0 (facing north, level).
    ks = kinematic.initial_state(start, params.speed_m_s, 0.0, 0.0)
    piece = 0
    gs = initial_state(guides[0])
    t = 0.0
    times: list[float] = []
    poses: list[Vec3] = []
    errs: list[float] = []
    outs: list[GuidanceOutput] = []
    switches: dict[int, float] = {}
    radii: dict[int, float] = {}
    holds: list[tuple[float, float]] = []
    hold: _Hold | None = None
    if path.hold_s[0] > 0.0 and math.dist(start, wps[0]) <= HOLD_ARRIVAL_M:
        hold = _Hold(0, t, t)
    completed = False
    n_steps = int(max_duration_s / dt_s) + 1
    for _ in range(n_steps):
        if hold is not None:
            q = wps[hold.waypoint]
            pos = ks.pos_ned_m
            if hold.clock_s is None and (
                math.dist(pos, q) <= HOLD_ARRIVAL_M or t - hold.reached_s >= HOLD_APPROACH_MAX_S
            ):
                hold.clock_s = t
            over = hold.clock_s is not None and t >= hold.clock_s + path.hold_s[hold.waypoint] - (
                _TIME_EPS_S
            )
            if not over or hold.waypoint == last_wp:
                vel = (0.0, 0.0, 0.0) if over else _settle_vel(pos, q, params.speed_m_s)
                times.append(t)
                poses.append(pos)
                errs.append(following_error(path, pos).error_m)
                outs.append(_held_output(path, hold.waypoint, pos, vel, done=over))
                if over:
                    # The last waypoint's hold is over: the run ends with this sample.
                    holds.append((hold.reached_s, t))
                    completed = True
                    break
                ks = kinematic.KinematicState(
                    (pos[0] + vel[0] * dt_s, pos[1] + vel[1] * dt_s, pos[2] + vel[2] * dt_s),
                    0.0,
                    ks.dir_ned,
                )
                if air is not None:
                    ks = kinematic.drift(ks, air, t, dt_s)
                t += dt_s
                continue
            holds.append((hold.reached_s, t))
            # The next piece starts at the hold waypoint (the first piece at a start hold).
            piece = next(k for k, pc in enumerate(pieces) if pc.first_waypoint == hold.waypoint)
            hold = None
            gs = initial_state(guides[piece])
            # From rest: the first setpoint's velocity at once (see the docstring).
            _, first = step(guides[piece], gs, ks.pos_ned_m, (0.0, 0.0, 0.0), dt_s)
            ks = _moving(ks, first.vel_ned_m_s)
        vel_ground = ks.vel_ned_m_s if air is None else kinematic.ground_velocity(ks, air, t)
        gs, out = step(guides[piece], gs, ks.pos_ned_m, vel_ground, dt_s)
        out = _in_path(out, pieces[piece].first_waypoint)
        if out.done and path.hold_s[pieces[piece].last_waypoint] > 0.0:
            # Reached a hold waypoint: stop here; the next steps settle onto it and hold.
            out = out._replace(done=False)
            wp = pieces[piece].last_waypoint
            # The clock starts at once when it stopped close enough (as ``mission.logic``'s).
            close = math.dist(ks.pos_ned_m, wps[wp]) <= HOLD_ARRIVAL_M
            hold = _Hold(wp, t, t if close else None)
        times.append(t)
        poses.append(ks.pos_ned_m)
        errs.append(following_error(path, ks.pos_ned_m).error_m)
        outs.append(out)
        if out.switched_at >= 0:
            switches[out.switched_at] = t
            # The radius of the waypoint just reached is the one the previous step reported.
            radii[out.switched_at] = outs[-2].acceptance_radius_m if len(outs) > 1 else math.nan
        if out.done:
            completed = True
            break
        # At a hold waypoint it stops there; otherwise Eq. 1 flies the acceleration.
        ks = _stopped(ks) if hold is not None else kinematic.step(ks, out.accel_ned_m_s2, dt_s)
        if air is not None:
            ks = kinematic.drift(ks, air, t, dt_s)
        t += dt_s
    if hold is not None and not completed:
        holds.append((hold.reached_s, math.inf))  # still holding when the time ran out
    metrics = run_metrics(path, times, errs, switches, radii, completed, holds_s=holds)
    return Run(
        path,
        params,
        "kinematic",
        tuple(times),
        tuple(poses),
        tuple(errs),
        tuple(outs),
        switches,
        radii,
        metrics,
    )


#: Slack (s) on comparing sample times with a hold's end: sums of 0.1 s steps round.
_TIME_EPS_S = 1e-9


@dataclass(slots=True)
class _Hold:
    """The hold being flown: its waypoint (0-based), when guidance reached it and when its
    clock started (None while the model settles onto the waypoint), vehicle time (s)."""

    waypoint: int
    reached_s: float
    clock_s: float | None = None


def _settle_vel(pos_ned_m: Vec3, q_ned_m: Vec3, speed_m_s: float) -> Vec3:
    """The service's hold velocity (``mission.logic``): ``HOLD_GAIN_1_S`` × the distance to the
    waypoint, at most the cruise speed."""
    k = HOLD_GAIN_1_S
    vel = (
        k * (q_ned_m[0] - pos_ned_m[0]),
        k * (q_ned_m[1] - pos_ned_m[1]),
        k * (q_ned_m[2] - pos_ned_m[2]),
    )
    v = math.sqrt(vel[0] ** 2 + vel[1] ** 2 + vel[2] ** 2)
    if v <= speed_m_s:
        return vel
    return (vel[0] * speed_m_s / v, vel[1] * speed_m_s / v, vel[2] * speed_m_s / v)


def _stopped(ks: kinematic.KinematicState) -> kinematic.KinematicState:
    """The point mass at rest where it is, still facing its way."""
    return kinematic.KinematicState(ks.pos_ned_m, 0.0, ks.dir_ned)


def _moving(ks: kinematic.KinematicState, vel_ned_m_s: Vec3) -> kinematic.KinematicState:
    """The point mass where it is, at ``vel_ned_m_s`` (unchanged when that is zero)."""
    v = math.sqrt(sum(x * x for x in vel_ned_m_s))
    if v <= 0.0:
        return ks
    return kinematic.KinematicState(
        ks.pos_ned_m,
        v,
        (
            vel_ned_m_s[0] / v,
            vel_ned_m_s[1] / v,
            vel_ned_m_s[2] / v,
        ),
    )


def _in_path(out: GuidanceOutput, first_waypoint: int) -> GuidanceOutput:
    """A piece's output in the whole path's indices (as ``mission.logic`` reports them)."""
    if not first_waypoint:
        return out
    switched = out.switched_at + first_waypoint if out.switched_at >= 0 else -1
    return out._replace(segment=out.segment + first_waypoint, switched_at=switched)


def _held_output(
    path: WaypointPath, waypoint: int, pos_ned_m: Vec3, vel_ned_m_s: Vec3, *, done: bool
) -> GuidanceOutput:
    """The output of a sample held at ``waypoint`` (0-based), as the service's hold: the
    settling velocity, the yaw and segment of the segment arriving (the first at the path's
    start); ``done`` at the end of a hold at the last waypoint."""
    q = path.waypoints_ned_m[waypoint]
    seg = max(waypoint - 1, 0)
    return held_output(pos_ned_m, q, vel_ned_m_s, path.segments[seg].yaw_rad, seg, done=done)


def summary(run: Run) -> dict[str, Any]:
    """The run summary JSON object (docs/architecture.md)."""
    return summary_of(run.path, run.params, run.model, run.metrics)
