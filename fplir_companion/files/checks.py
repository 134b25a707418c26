"""Pre-flight checks of a path file, for ``fplir-companion check --path FILE [--conductors FILE]``.

A path is refused before it is flown when it passes closer than the minimum clearance to a
conductor; ``check_report`` gives the verdict as one line the command line prints as is.
"""

from __future__ import annotations

import math

from fplir_companion.errors import ConfigError
from fplir_companion.files.conductorfile import load_conductors
from fplir_companion.files.pathimport import load_any_path
from fplir_companion.guidance.conductors import path_clearance


def check_report(
    path_file: str, conductors_file: str | None, min_clearance_m: float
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

    Returns
    -------
    tuple
        (ok, one line): ok is False only when the path passes closer than
        ``min_clearance_m``; the line names the path, and with conductors the nearest one,
        the distance and where on the path (local NED m) it is reached.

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
    path = load_any_path(path_file)
    angles = ", ".join(f"{math.degrees(a):.1f}" for a in path.corner_angles_rad[1:-1])
    summary = (
        f"{path.name}, {len(path.waypoints_ned_m)} waypoints, {path.length_m:.2f} m, "
        f"corner angles [{angles}] deg"
    )
    if conductors_file is None:
        return True, f"{path_file}: ok: {summary}"
    conductors = load_conductors(conductors_file)
    d_m, name, (n, e, d) = path_clearance(path, conductors)
    where = f"{d_m:.2f} m to {name!r} at ({n:.2f}, {e:.2f}, {d:.2f}) NED m"
    if d_m < min_clearance_m:
        return False, (
            f"{path_file}: too close: {where}, below the minimum clearance {min_clearance_m:.2f} m"
        )
    return True, f"{path_file}: ok: {summary}, clearance {where} (minimum {min_clearance_m:.2f} m)"
