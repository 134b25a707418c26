"""``fplir-companion plan --mission FILE [--out DIR] [--config FILE]``: a work cycle, planned.

Reads the mission file (``files.missionfile``), plans it (``mission.plan``) with the limits of
the companion config (``safety.min_clearance_m``, ``safety.max_speed_m_s`` and the guidance
parameters the service flies with), writes every planned flight as a path file (the TOML of
``files.pathfile``, which ``check --conductors`` and ``run --path`` read) and prints one line
per flight (its file, length and clearance) and per landing, walk and lift-off (its points).
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path
from typing import TYPE_CHECKING, Any

from fplir_companion.errors import ConfigError
from fplir_companion.guidance.vec import Vec3

if TYPE_CHECKING:
    from fplir_companion.files.missionfile import Nearest
    from fplir_companion.mission.plan import PlannedFlight, PlannedStep


def add_plan_parser(sub: Any) -> None:
    """Register ``plan`` on the command line's subparsers."""
    p = sub.add_parser("plan", help="plan a mission's legs and write its flights as path files")
    p.add_argument("--mission", required=True, help="mission file (TOML)")
    p.add_argument("--out", help="folder for the path files (default: <mission name>-plan, here)")
    p.add_argument("--config", help="companion config (default: the shipped config/companion.toml)")
    p.set_defaults(func=cmd_plan)


def cmd_plan(args: argparse.Namespace) -> int:
    """Plan the mission, write its flights, print the plan; 0 when every leg has a route."""
    from fplir_companion.cli.progress import console_for, status
    from fplir_companion.files.config import load_config
    from fplir_companion.files.missionfile import load_mission
    from fplir_companion.files.pathfile import config_dir
    from fplir_companion.mission.plan import PlannedFlight, flight_stem, plan_mission
    from fplir_companion.service.planning import plan_limits

    cfg = load_config(args.config if args.config is not None else config_dir() / "companion.toml")
    safety = cfg.safety
    mission = load_mission(args.mission, tower_stop_m=safety.min_clearance_m)
    limits = plan_limits(cfg)
    with status(console_for(False), f"planning {mission.name}: {len(mission.legs)} legs"):
        steps = plan_mission(mission, limits)
    out = Path(args.out) if args.out is not None else Path(f"{mission.name}-plan")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError("--out", "", f"cannot create {out}: {exc.strerror or exc}") from exc
    print(
        f"mission {mission.name} ({mission.source}): {len(mission.legs)} legs, conductors "
        f"{mission.conductors_file}, min clearance {limits.min_clearance_m:.2f} m, "
        f"hover {limits.hover_height_m:.2f} m above the line"
    )
    written = 0
    last_key = ""
    for step in steps:
        if step.key != last_key:
            print(f"{step.key} {step.label}")
            last_key = step.key
        if isinstance(step, PlannedFlight):
            file = out / f"{flight_stem(step.key, step.kind)}.toml"
            _write(file, step, mission.source)
            written += 1
        print(f"  {_describe(step, file if isinstance(step, PlannedFlight) else None)}")
    print(f"wrote {written} path files to {out}")
    return 0


def _describe(step: PlannedStep, file: Path | None) -> str:
    """One line about a planned step."""
    from fplir_companion.mission.plan import PlannedFlight, PlannedLanding, PlannedWalk

    if isinstance(step, PlannedFlight):
        return (
            f"{step.kind}: {file}, {len(step.path.waypoints_ned_m)} waypoints, "
            f"{step.length_m:.2f} m at {step.path.speed_m_s:g} m/s, clearance "
            f"{_near(step.clearance)} (flown, corners cut: >= {step.flown_clearance_m:.2f} m)"
        )
    if isinstance(step, PlannedLanding):
        return (
            f"landing: down {_ned(step.hover_ned_m)} -> {_ned(step.landing_ned_m)}, heading "
            f"{math.degrees(step.heading_rad) % 360.0:.1f}°, other obstacles "
            f"{_near(step.clearance)}"
        )
    if isinstance(step, PlannedWalk):
        return (
            f"walk: {step.length_m:.2f} m {_ned(step.from_ned_m)} -> {_ned(step.to_ned_m)} at "
            f"{step.speed_m_s:g} m/s, other obstacles {_near(step.clearance)}"
        )
    return (
        f"lift-off: up {_ned(step.from_ned_m)} -> {_ned(step.to_ned_m)}, other obstacles "
        f"{_near(step.clearance)}"
    )


def _near(n: Nearest) -> str:
    if not math.isfinite(n.distance_m):
        return "none"
    return f"{n.distance_m:.2f} m to {n.what}"


def _ned(p: Vec3) -> str:
    return f"NED ({p[0]:.2f}, {p[1]:.2f}, {p[2]:.2f})"


def _write(file: Path, flight: PlannedFlight, source: str) -> None:
    """``flight`` as a path file (floats written exactly, so the file is the planned path)."""
    path = flight.path
    lines = [
        f"# Planned by `fplir-companion plan` from {source}: {flight.key} ({flight.label}),",
        f"# the {flight.kind}. Length {flight.length_m:.2f} m, clearance {_near(flight.clearance)}.",
    ]
    if path.on_done == "hold":
        lines.append(
            "# It ends in a hold at the hover point: `demo --mission` flies the landing, walk and"
            "\n# lift-off that follow; `run` flies this file alone and holds there."
        )
    lines += [f"name = {_toml_str(path.name)}", 'frame = "local_ned"']
    if path.speed_m_s is not None:
        lines.append(f"speed_m_s = {path.speed_m_s!r}")
    if path.takeoff_altitude_m is not None:
        lines.append(f"takeoff_altitude_m = {path.takeoff_altitude_m!r}")
    if path.on_done is not None:
        lines.append(f"on_done = {_toml_str(path.on_done)}")
    for (n, e, d), hold in zip(path.waypoints_ned_m, path.hold_s, strict=True):
        lines += ["", "[[waypoint]]", f"north_m = {n!r}", f"east_m = {e!r}", f"down_m = {d!r}"]
        if hold > 0.0:
            lines.append(f"hold_s = {hold!r}")
    try:
        file.write_text("\n".join(lines) + "\n", encoding="utf-8")
    except OSError as exc:
        raise ConfigError(str(file), "", f"cannot write: {exc.strerror or exc}") from exc


def _toml_str(text: str) -> str:
    """A TOML basic string."""
    escaped = text.replace("\\", "\\\\").replace('"', '\\"')
    return f'"{escaped}"'
