"""Path-following metrics: one definition, used by every command and test.

- Following error e(t): distance from the vehicle to the nearest point of the path polyline (3-D),
  with its horizontal and vertical parts (taken at that nearest point).
- Corner i window: from the switch at P_i to the next switch (or the end of the run).
- Per corner: ``max_error_m`` in the window; ``convergence_time_s`` = time from the switch until
  e(t) enters and stays within a band for the rest of the window: 5 % of the window's peak
  (``convergence_time_5pct_s``) and 0.05 m (``convergence_time_5cm_s``); None if never.
- Whole run: ``rms_error_m``, ``max_error_m``, ``duration_s``, ``hold_s``, ``completed``.
- Timed holds at waypoints (``WaypointPath.hold_s``) are not following: the samples inside a
  hold are left out of every error figure, and the metrics run on *flight time*, vehicle time
  with the holds taken out. So ``duration_s`` is the time spent flying, holds excluded, and
  ``hold_s`` beside it the time spent stopped at hold waypoints, from reaching each one to the
  end of its hold (the timed hold, plus in a SITL the settling onto the waypoint before its
  clock starts): the run took ``duration_s + hold_s`` of vehicle time from the first sample
  to the last. A corner window at a hold waypoint starts flying when the hold ends: its
  convergence is not lengthened by the wait. ``switch_time_s`` stays the vehicle time of the
  switch. A run without holds is measured exactly as before, with ``hold_s`` 0.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from fplir_companion.guidance.params import GuidanceParams
from fplir_companion.guidance.path import WaypointPath
from fplir_companion.guidance.vec import Vec3

BAND_5CM_M = 0.05


@dataclass(frozen=True, slots=True)
class ErrorSample:
    """Following error at one instant: total, horizontal and vertical parts (m)."""

    error_m: float
    horizontal_m: float
    vertical_m: float


def following_error(path: WaypointPath, pos_ned_m: Vec3) -> ErrorSample:
    """e(t) and its horizontal/vertical parts, to the nearest point of the polyline."""
    best = math.inf
    best_vec: Vec3 = (0.0, 0.0, 0.0)
    for seg in path.segments:
        s = seg.start_ned_m
        u = seg.u
        t = (
            (pos_ned_m[0] - s[0]) * u[0]
            + (pos_ned_m[1] - s[1]) * u[1]
            + (pos_ned_m[2] - s[2]) * u[2]
        )
        t = min(max(t, 0.0), seg.length_m)
        vec = (
            pos_ned_m[0] - (s[0] + t * u[0]),
            pos_ned_m[1] - (s[1] + t * u[1]),
            pos_ned_m[2] - (s[2] + t * u[2]),
        )
        d = math.sqrt(vec[0] ** 2 + vec[1] ** 2 + vec[2] ** 2)
        if d < best:
            best, best_vec = d, vec
    return ErrorSample(best, math.hypot(best_vec[0], best_vec[1]), abs(best_vec[2]))


@dataclass(frozen=True, slots=True)
class CornerMetrics:
    """Metrics of one corner window (see module doc)."""

    index: int
    angle_deg: float
    acceptance_radius_m: float
    switch_time_s: float | None
    max_error_m: float | None
    convergence_time_5pct_s: float | None
    convergence_time_5cm_s: float | None


@dataclass(frozen=True, slots=True)
class RunMetrics:
    """Metrics of a whole run; ``duration_s`` is flight time, ``hold_s`` the time held."""

    completed: bool
    duration_s: float
    rms_error_m: float
    max_error_m: float
    corners: tuple[CornerMetrics, ...]
    hold_s: float = 0.0


def convergence_time_s(
    times_s: Sequence[float], errors_m: Sequence[float], band_m: float
) -> float | None:
    """Time from ``times_s[0]`` until the error enters and stays within ``band_m`` to the end.

    Returns None when the last sample is outside the band (it never settles in the window).
    """
    if not times_s:
        return None
    last_out = -1
    for k in range(len(errors_m) - 1, -1, -1):
        if errors_m[k] > band_m:
            last_out = k
            break
    if last_out == len(errors_m) - 1:
        return None
    return times_s[last_out + 1] - times_s[0]


def run_metrics(
    path: WaypointPath,
    times_s: Sequence[float],
    errors_m: Sequence[float],
    switch_times_s: dict[int, float],
    radii_m: dict[int, float],
    completed: bool,
    *,
    holds_s: Sequence[tuple[float, float]] = (),
) -> RunMetrics:
    """Whole-run and per-corner metrics from sampled errors.

    Parameters
    ----------
    path:
        The path flown.
    times_s, errors_m:
        Sample times (s, increasing) and following errors e(t) (m), same length.
    switch_times_s:
        Time of the switch at each waypoint index reached (0-based waypoint index).
    radii_m:
        Acceptance radius used at each switch (m).
    completed:
        Whether the last waypoint was reached.
    holds_s:
        (start, end) of each timed hold, in the samples' time: samples with
        start < t < end are holding, not following, and are left out (module doc).
    """
    n = len(times_s)
    if n != len(errors_m):
        raise ValueError("times_s and errors_m differ in length")
    holds = sorted(holds_s)
    keep = [k for k in range(n) if not any(a < times_s[k] < b for a, b in holds)]
    ts_all = [flight_time_s(times_s[k], holds) for k in keep]
    es_all = [errors_m[k] for k in keep]
    m = len(keep)
    rms = math.sqrt(sum(e * e for e in es_all) / m) if m else 0.0
    peak = max(es_all) if m else 0.0
    duration = ts_all[-1] - ts_all[0] if m else 0.0
    held = (
        math.fsum((b if math.isfinite(b) else max(times_s[-1], a)) - a for a, b in holds)
        if n
        else 0.0
    )
    corners = []
    last_wp = len(path.waypoints_ned_m) - 1
    for wp in range(1, last_wp):
        angle = math.degrees(path.corner_angles_rad[wp])
        t0 = switch_times_s.get(wp)
        if t0 is None:
            corners.append(
                CornerMetrics(wp, angle, radii_m.get(wp, math.nan), None, None, None, None)
            )
            continue
        t1 = min((t for k, t in switch_times_s.items() if k > wp), default=math.inf)
        f0 = flight_time_s(t0, holds)
        f1 = flight_time_s(t1, holds)
        idx = [k for k in range(m) if f0 <= ts_all[k] < f1 or (f1 == math.inf and ts_all[k] >= f0)]
        ts = [ts_all[k] for k in idx]
        es = [es_all[k] for k in idx]
        wpeak = max(es) if es else None
        c5 = convergence_time_s(ts, es, 0.05 * wpeak) if wpeak is not None else None
        ccm = convergence_time_s(ts, es, BAND_5CM_M) if es else None
        corners.append(CornerMetrics(wp, angle, radii_m.get(wp, math.nan), t0, wpeak, c5, ccm))
    return RunMetrics(completed, duration, rms, peak, tuple(corners), held)


def flight_time_s(t_s: float, holds_s: Sequence[tuple[float, float]]) -> float:
    """``t_s`` with the holds before it taken out: the time spent flying up to ``t_s`` (s).

    Time within a hold counts up to the hold's start; without holds it is ``t_s`` itself.
    """
    out = t_s
    for a, b in holds_s:
        if t_s > a:
            out -= min(t_s, b) - a
    return out


def _rounded(x: float | None, nd: int = 4) -> float | None:
    return None if x is None or not math.isfinite(x) else round(x, nd)


def summary_of(
    path: WaypointPath, params: GuidanceParams, model: str, m: RunMetrics
) -> dict[str, Any]:
    """The run summary JSON object from metrics (any model: kinematic, a SITL, a vehicle)."""
    return {
        "path": path.name,
        "method": params.method,
        "speed_m_s": params.speed_m_s,
        "model": model,
        "completed": m.completed,
        "duration_s": _rounded(m.duration_s, 2),
        "hold_s": _rounded(m.hold_s, 2),
        "rms_error_m": _rounded(m.rms_error_m),
        "max_error_m": _rounded(m.max_error_m),
        "corners": [
            {
                "index": c.index,
                "angle_deg": _rounded(c.angle_deg, 1),
                "acceptance_radius_m": _rounded(c.acceptance_radius_m),
                "switch_time_s": _rounded(c.switch_time_s, 2),
                "max_error_m": _rounded(c.max_error_m),
                "convergence_time_5pct_s": _rounded(c.convergence_time_5pct_s, 2),
                "convergence_time_5cm_s": _rounded(c.convergence_time_5cm_s, 2),
            }
            for c in m.corners
        ],
    }
