"""Pre-flight checks of a path file, for ``fplir-companion check --path FILE [--conductors FILE]``.

A path is refused before it is flown when it passes closer than the minimum clearance to a
conductor; ``check_report`` gives the verdict as one line the command line prints as is.
Given the guidance parameters that would fly the path, the verdict is followed by what the
operator will fly (``flight_report``): the length, the expected flight time, the tightest
corner with its acceptance and fillet radii, the clearance, and a ``warning:`` line for
anything unusual (a leg over ``LONG_LEG_M``, a flight over ``LONG_FLIGHT_S``, a near hairpin
below ``HAIRPIN_ANGLE_RAD``). Limits the vehicle may not exceed are refused by ``limits``.
"""

from __future__ import annotations

import math

from fplir_companion.errors import ConfigError
from fplir_companion.files.conductorfile import load_conductors
from fplir_companion.files.pathimport import import_path
from fplir_companion.guidance.conductors import path_clearance
from fplir_companion.guidance.law import acceptance_radius_m
from fplir_companion.guidance.limits import corner_demands, expected_flight_time
from fplir_companion.guidance.params import GuidanceParams
from fplir_companion.guidance.path import WaypointPath

#: A leg longer than this (m) is reported: far longer than the spans between inspection points.
LONG_LEG_M = 100.0

#: A flight longer than this (s) is reported: a large share of a multicopter's endurance.
LONG_FLIGHT_S = 20.0 * 60.0

#: A corner whose angle θ between its two segments (``WaypointPath.corner_angles_rad``: π
#: straight through, 0 a full reversal) is below this (rad) is reported as a near hairpin.
HAIRPIN_ANGLE_RAD = math.radians(20.0)

#: Corners closer to straight than this (rad from π) are not corners (``guidance.fillet``).
_STRAIGHT_EPS_RAD = 1e-4


def check_report(
    path_file: str,
    conductors_file: str | None,
    min_clearance_m: float,
    params: GuidanceParams | None = None,
) -> tuple[bool, str]:
    """Validate a path file and, given conductors, its clearance to them.

    Parameters
    ----------
    path_file:
        A path: TOML, QGroundControl ``.plan`` or ``QGC WPL 110`` (``load_any_path``).
    conductors_file:
        A conductor TOML file (``load_conductors``), or None to check the path alone.
    min_clearance_m:
        Smallest allowed distance between the path polyline and any conductor (m), >= 0.
    params:
        The guidance parameters that would fly the path (its method at its speed), or None
        for the verdict alone.

    Returns
    -------
    tuple
        (ok, text): ok is False only when the path passes closer than ``min_clearance_m``.
        The text's first line is the verdict: it names the path, and with conductors the
        nearest one, the distance and where on the path (local NED m) it is reached. With
        ``params`` the lines of ``flight_report`` follow it.

    Raises
    ------
    ConfigError
        Either file is invalid (``PathFileError`` for the path), or ``min_clearance_m`` is not
        a finite number >= 0: user mistakes, exit code 2 in the command line.
    """
    if not (math.isfinite(min_clearance_m) and min_clearance_m >= 0.0):
        raise ConfigError(
            "min_clearance_m", "", f"must be a finite number >= 0, got {min_clearance_m}"
        )
    imported = import_path(path_file)
    path = imported.path
    angles = ", ".join(f"{math.degrees(a):.1f}" for a in path.corner_angles_rad[1:-1])
    summary = (
        f"{path.name}, {len(path.waypoints_ned_m)} waypoints, {path.length_m:.2f} m, "
        f"corner angles [{angles}] deg"
    )
    if conductors_file is None:
        ok, line, clearance = True, f"{path_file}: ok: {summary}", None
    else:
        conductors = load_conductors(conductors_file)
        d_m, name, (n, e, d) = path_clearance(path, conductors)
        where = f"{d_m:.2f} m to {name!r} at ({n:.2f}, {e:.2f}, {d:.2f}) NED m"
        clearance = f"{where}, minimum {min_clearance_m:.2f} m"
        ok = d_m >= min_clearance_m
        if ok:
            line = (
                f"{path_file}: ok: {summary}, clearance {where} (minimum {min_clearance_m:.2f} m)"
            )
        else:
            line = (
                f"{path_file}: too close: {where}, below the minimum clearance "
                f"{min_clearance_m:.2f} m"
            )
    lines = [line]
    # What the import made of a mission's items (none for TOML), one line each.
    lines += [f"import: {c}" for c in imported.conversions]
    if params is not None:
        lines += flight_report(path, params, clearance)
    return ok, "\n".join(lines)


def _corner(k: int) -> str:
    return f"corner {k} (waypoint {k + 1})"


def flight_report(
    path: WaypointPath, params: GuidanceParams, clearance: str | None = None
) -> list[str]:
    """What flying ``path`` with ``params`` will be, one fact per line.

    - ``length:`` the polyline's length (m), its number of legs and the longest;
    - ``expected flight time:`` s and min at the cruise speed, from the first waypoint to the
      last (``guidance.limits.expected_flight_time``: the guidance's own speed profile), holds
      included;
    - ``tightest corner:`` the smallest corner angle θ, with the switcher's acceptance radius
      at the cruise speed (``law.acceptance_radius_m``: Eq. 3 or Eq. 5) and, for methods with
      fillets, the arc's radius, the distance before the waypoint where guidance switches onto
      it, its speed and its v²/R (``guidance.limits.corner_demands``);
    - ``clearance:`` the given clearance text (``--conductors``);
    - ``warning:`` a leg over ``LONG_LEG_M``, a flight over ``LONG_FLIGHT_S``, and each corner
      whose θ is below ``HAIRPIN_ANGLE_RAD``.
    """
    v = params.speed_m_s
    legs = [s.length_m for s in path.segments]
    longest = max(range(len(legs)), key=lambda i: legs[i])
    lines = [
        f"length: {path.length_m:.2f} m in {len(legs)} leg{'s' if len(legs) > 1 else ''}, "
        f"longest {legs[longest]:.2f} m (leg {longest + 1}, waypoints {longest + 1} to "
        f"{longest + 2})"
    ]
    ft = expected_flight_time(path, params)
    holds = f", {ft.holds_s:.1f} s of holds included" if ft.holds_s > 0.0 else ""
    lines.append(
        f"expected flight time: {ft.total_s:.1f} s ({ft.total_s / 60.0:.1f} min) at "
        f"{v:.2f} m/s with {params.method}, first waypoint to last{holds}"
    )
    angles = path.corner_angles_rad
    corners = [k for k in range(1, len(angles) - 1) if math.pi - angles[k] >= _STRAIGHT_EPS_RAD]
    if not corners:
        lines.append("tightest corner: none (the path is straight)")
    else:
        k = min(corners, key=lambda i: angles[i])
        eq = "Eq. 5" if params.switcher == "adaptive" else "Eq. 3"
        text = (
            f"tightest corner: {_corner(k)}, {math.degrees(angles[k]):.1f}°: acceptance radius "
            f"{acceptance_radius_m(params, v, angles[k]):.2f} m ({eq} at {v:.2f} m/s)"
        )
        arc = next((d for d in corner_demands(path, params) if d.waypoint == k), None)
        if arc is not None:
            text += (
                f", fillet radius {arc.radius_m:.3f} m (switch {arc.tangent_m:.3f} m before the "
                f"waypoint) flown at {arc.speed_m_s:.2f} m/s: {arc.accel_m_s2:.2f} m/s² on the arc"
            )
        elif path.hold_s[k] > 0.0:
            text += f", no fillet: reached and held {path.hold_s[k]:g} s"
        else:
            text += f", no fillet ({params.method})"
        lines.append(text)
    if clearance is not None:
        lines.append(f"clearance: {clearance}")
    for i, length in enumerate(legs):
        if length > LONG_LEG_M:
            lines.append(
                f"warning: leg {i + 1} (waypoints {i + 1} to {i + 2}) is {length:.1f} m long, "
                f"over {LONG_LEG_M:g} m"
            )
    if ft.total_s > LONG_FLIGHT_S:
        lines.append(
            f"warning: the flight takes {ft.total_s / 60.0:.1f} min, over "
            f"{LONG_FLIGHT_S / 60.0:g} min"
        )
    for k in corners:
        if angles[k] < HAIRPIN_ANGLE_RAD:
            lines.append(
                f"warning: {_corner(k)} is a near hairpin: {math.degrees(angles[k]):.1f}° "
                f"between its legs, below {math.degrees(HAIRPIN_ANGLE_RAD):g}°"
            )
    return lines
