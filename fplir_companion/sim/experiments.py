"""Closed-loop runs of the guidance on the paper's kinematic model, and their summaries.

This is where ``compare`` gets its numbers: guidance (pure) and the Eq. 1 point-mass model
(``sitl.kinematic``, pure) stepped together at the paper's control period of 0.1 s, then the
metrics of ``guidance.metrics``. Simulated time only; no clock, no I/O.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from fplir_companion.guidance.law import GuidanceOutput, initial_state, make_guidance, step
from fplir_companion.guidance.metrics import RunMetrics, following_error, run_metrics, summary_of
from fplir_companion.guidance.params import GuidanceParams
from fplir_companion.guidance.path import WaypointPath
from fplir_companion.guidance.vec import Vec3
from sitl import kinematic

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
) -> Run:
    """Fly ``path`` with ``params`` on the kinematic model from ``start_ned_m``.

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
        plus a margin for the approach from the start).
    dt_s:
        Control period (s).
    """
    g = make_guidance(path, params)
    start = start_ned_m or path.start_ned_m or path.waypoints_ned_m[0]
    if max_duration_s is None:
        approach = min(math.dist(start, w) for w in path.waypoints_ned_m)
        max_duration_s = 3.0 * (path.length_m + 2.0 * approach) / params.speed_m_s + 30.0
    # The paper starts at cruise speed with χ = γ = 0 (facing north, level).
    ks = kinematic.initial_state(start, params.speed_m_s, 0.0, 0.0)
    gs = initial_state(g)
    t = 0.0
    times: list[float] = []
    poses: list[Vec3] = []
    errs: list[float] = []
    outs: list[GuidanceOutput] = []
    switches: dict[int, float] = {}
    radii: dict[int, float] = {}
    completed = False
    n_steps = int(max_duration_s / dt_s) + 1
    for _ in range(n_steps):
        gs, out = step(g, gs, ks.pos_ned_m, ks.vel_ned_m_s, dt_s)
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
        ks = kinematic.step(ks, out.accel_ned_m_s2, dt_s)
        t += dt_s
    metrics = run_metrics(path, times, errs, switches, radii, completed)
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


def summary(run: Run) -> dict[str, Any]:
    """The run summary JSON object (docs/architecture.md)."""
    return summary_of(run.path, run.params, run.model, run.metrics)
