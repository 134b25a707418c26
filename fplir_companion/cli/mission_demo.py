"""``fplir-companion demo --mission FILE``: a whole work cycle flown in the built-in SITL.

Plans the mission as ``plan`` does (same config, same one-line errors, exit 2), starts
``fplir-sitl`` with the mission's conductors, the robot on the ground at its ``start_ned_m``
and the air of ``--wind`` (N,E,D m/s) and ``--gust`` (m/s; a bad value is one line, exit 2),
flies the cycle with ``service.cycle_runner.run_cycle`` over loopback, and prints every landing's, walk's and
lift-off's measured value against its goal (touchdown lateral error ≤ 5 cm, yaw error ≤ 3°,
walk end error ≤ 5 cm, lift-off drift ≤ 5 cm) and every flight's following error. Exit 0 only
when the cycle completed with every goal met, no collision, no failsafe and the cycle's own
setpoints at ≥ 10 Hz of vehicle time; otherwise 1, with one line per reason. ``--json`` prints
the report as the last line.

``fplir-companion run --config FILE --mission FILE`` flies the same planned cycle on the robot,
over the config's connection (``cmd_mission_run``). The cycle arms, takes off and, after each
landing on the line (disarmed there), arms and lifts off again by itself, so it flies only when
the config says the service may do that: ``[mission] auto_start = true``; otherwise one line
naming the config file and that key, exit 2, nothing sent. It ends at DONE (exit 0), at a stop
(SIGTERM/SIGINT: braked, hold mode, exit 0), at a ground station's abort on the line (as a
stop; the report's ``aborted`` line names the operator, exit 0) or at a failure (collision,
failsafe, a goal missed: one line per reason, exit 1).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import os
from collections.abc import Awaitable, Callable
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

from fplir_companion.cli.session import install_stop, service_logging, telemetry, telemetry_line
from fplir_companion.errors import ConfigError

if TYPE_CHECKING:
    from fplir_companion.files.config import CompanionConfig
    from fplir_companion.files.missionfile import Mission
    from fplir_companion.guidance.conductors import Obstacle
    from fplir_companion.mission.cycle import LegResult
    from fplir_companion.mission.plan import PlannedStep
    from fplir_companion.service.contracts import CycleReport, TelemetrySink

#: The cycle's setpoints while in control: at least this rate, no longer gap (vehicle time).
MIN_SETPOINT_RATE_HZ = 10.0
MAX_SETPOINT_GAP_S = 0.5


def cmd_mission_demo(args: argparse.Namespace) -> int:
    """Plan, fly and judge the mission of ``--mission``; the exit code."""
    from fplir_companion.cli.argtypes import air_of, air_text, check_autopilot_binary, checked_air
    from fplir_companion.cli.progress import FlightProgress, console_for, cycle_plan
    from fplir_companion.files.config import load_config
    from fplir_companion.files.pathfile import config_dir
    from fplir_companion.service.planning import plan_mission_file, service_params
    from fplir_companion.sim.flights import fly_cycle_in_sitl

    air_of(args.wind, args.gust)  # a malformed value first, before any file is read
    for flag, given in (
        ("--path", args.path is not None),
        ("--vehicles", args.vehicles != 1),
        ("--speed", args.speed is not None),
    ):
        if given:
            raise ConfigError(flag, "", "not with --mission: the mission file sets the legs")
    check_autopilot_binary(args.autopilot)
    cfg_file = args.config if args.config is not None else config_dir() / "companion.toml"
    cfg = load_config(cfg_file)
    wind, gust = checked_air(args.wind, args.gust, cfg.safety, cfg.source)
    if args.config is None:
        # The built-in demo needs no zenoh router and must not collide with a running service.
        cfg = replace(cfg, zenoh=replace(cfg.zenoh, enabled=False))
    mission, plan = plan_mission_file(cfg, args.mission)
    conductors_file = Path(args.mission).parent / mission.conductors_file
    obstacles: tuple[Obstacle, ...] = (*mission.obstacles.conductors, *mission.obstacles.towers)

    shown = FlightProgress(
        mission.name,
        lambda: cycle_plan(plan, lambda path: service_params(cfg, None, path.speed_m_s)),
        args.speedup,
        console_for(args.json),
    )

    calm = air_text(wind, gust)

    async def fly(stop: asyncio.Event, tel: TelemetrySink) -> CycleReport:
        print(telemetry_line(cfg, args.config), flush=True)
        with shown:
            report = await fly_cycle_in_sitl(
                cfg,
                plan,
                obstacles,
                conductors_file,
                mission.start_ned_m,
                speedup=args.speedup,
                stop=stop,
                telemetry=tel,
                progress=shown.line,
                wind_ned_m_s=wind,
                gust_m_s=gust,
                lockstep=args.lockstep,
                autopilot=args.autopilot,
            )
            shown.finish(report.completed)
        return report

    stop = asyncio.Event()
    lockstep = ", lockstep" if args.lockstep else ""
    on = ", on ArduCopter" if args.autopilot == "ardupilot" else ""
    where = f"in the SITL (x{args.speedup:g}{lockstep}{on}{calm}) "
    report = asyncio.run(_fly(cfg, mission, plan, where, stop, fly))
    print(_table(report))
    failed = _judged(report, plan)
    if args.json:
        print(json.dumps(as_json(mission.name, report, failed)))
    return 0 if not failed else 1


def cmd_mission_run(args: argparse.Namespace) -> int:
    """``run --mission``: plan the mission and fly its cycle on the robot (module doc)."""
    from fplir_companion.files.config import load_config
    from fplir_companion.service.contracts import ServiceOptions
    from fplir_companion.service.cycle_runner import run_cycle
    from fplir_companion.service.notify import SystemdNotifier
    from fplir_companion.service.planning import plan_mission_file
    from fplir_companion.service.progress import open_tracker

    if args.path is not None:
        raise ConfigError("--path", "", "not with --mission: the mission file sets the legs")
    notifier = SystemdNotifier.from_env()
    notifier.check()  # a NOTIFY_SOCKET that is not a socket: one line, nothing flies
    cfg = load_config(args.config)
    if not cfg.mission.auto_start:
        raise ConfigError(
            str(args.config),
            "mission.auto_start",
            "must be true to fly a mission: the work cycle arms, takes off and lifts off the "
            "line by itself",
        )
    mission, plan = plan_mission_file(cfg, args.mission)
    obstacles: tuple[Obstacle, ...] = (*mission.obstacles.conductors, *mission.obstacles.towers)
    service_logging()
    # The plan is the mission file's and its conductor file's: the progress is of both.
    files = (args.mission, Path(args.mission).parent / mission.conductors_file)
    tracker = open_tracker(cfg, os.environ, "mission", mission.name, files)

    async def fly(stop: asyncio.Event, tel: TelemetrySink) -> CycleReport:
        return await run_cycle(
            cfg,
            plan,
            obstacles,
            stop=stop,
            telemetry=tel,
            notifier=notifier,
            connection=args.connection,
            # A mission is bounded: its flights keep their steps, so the table below shows
            # each one's measured following error (``run`` of a path keeps none).
            options=ServiceOptions(record=True, tracker=tracker),
        )

    stop = asyncio.Event()
    try:
        report = asyncio.run(_fly(cfg, mission, plan, "", stop, fly))
    finally:
        if tracker is not None:
            tracker.close()
        # Once, as the process exits: never between the flights of the cycle.
        notifier.stopping()
    print(_table(report))
    return run_exit(report, plan, stop.is_set())


def run_exit(report: CycleReport, plan: tuple[PlannedStep, ...], stopped: bool) -> int:
    """``run --mission``'s last lines and exit code: 0 at DONE with every goal met, at a stop
    (``stopped``) and at an operator's abort, 1 otherwise.

    An abort is a stop an operator asked for, not a failure: with exit 1 systemd's
    ``Restart=on-failure`` would start the service again, which resumes the cycle at the step
    it was aborted in (``service.progress``) and flies on, or lifts the robot off the line.
    """
    if stopped and not report.completed:
        print(f"stopped in phase {report.phase}")
        return 0
    if report.aborted:
        print(report.aborted)
        return 0
    return 0 if not _judged(report, plan) else 1


async def _fly(
    cfg: CompanionConfig,
    mission: Mission,
    plan: tuple[PlannedStep, ...],
    where: str,
    stop: asyncio.Event,
    fly: Callable[[asyncio.Event, TelemetrySink], Awaitable[CycleReport]],
) -> CycleReport:
    """Announce the cycle, stop on SIGINT/SIGTERM, and ``fly`` it with zenoh telemetry open."""
    install_stop(stop)
    print(
        f"flying the work cycle of {mission.name} ({len(mission.legs)} legs, "
        f"{len(plan)} steps) {where}on {mission.conductors_file}",
        flush=True,
    )
    with telemetry(cfg, log_plan(mission.name, plan)) as tel:
        return await fly(stop, tel)


def log_plan(name: str, plan: tuple[PlannedStep, ...]) -> dict[str, Any]:
    """The flight log's ``path`` message of a planned cycle: every flight's path, by its leg's
    label (the landings, walks and lift-offs between them are not flown by guidance)."""
    from fplir_companion.mission.plan import PlannedFlight
    from fplir_companion.telemetry.logchannels import plan_payload

    return plan_payload(name, [(s.label, s.path) for s in plan if isinstance(s, PlannedFlight)])


def _judged(report: CycleReport, plan: tuple[PlannedStep, ...]) -> list[str]:
    """Print why the cycle failed, one line each, or that it is complete; the reasons."""
    failed = verdict(report, plan)
    for line in failed:
        print(f"failed: {line}")
    if not failed:
        print("work cycle complete: every goal met")
    return failed


def _expected(plan: tuple[PlannedStep, ...] | list[PlannedStep]) -> list[tuple[str, str]]:
    """(leg key, result name) that a completed cycle of ``plan`` measures."""
    from fplir_companion.mission.plan import PlannedLanding, PlannedLiftOff, PlannedWalk

    out: list[tuple[str, str]] = []
    for s in plan:
        if isinstance(s, PlannedLanding):
            out += [(s.key, "lateral_error_m"), (s.key, "yaw_error_deg")]
        elif isinstance(s, PlannedWalk):
            out.append((s.key, "walk_end_error_m"))
        elif isinstance(s, PlannedLiftOff):
            out.append((s.key, "lift_off_drift_m"))
    return out


def verdict(report: CycleReport, plan: Any) -> list[str]:
    """Why the cycle is not a success (one line each); empty when it is."""
    out: list[str] = []
    if report.collision:
        out.append(f"collision: {report.collision}")
    elif report.failure:
        out.append(f"cycle failed: {report.failure}")
    elif not report.completed:
        out.append(f"cycle not completed (phase {report.phase})")
    if report.failsafes:
        out.append(f"failsafes: {', '.join(report.failsafes)}")
    got = {(r.key, r.name) for r in report.results}
    if report.completed:
        missing = [f"{k} {n}" for k, n in _expected(plan) if (k, n) not in got]
        if missing:
            out.append(f"not measured: {', '.join(missing)}")
    for r in report.results:
        if not r.met:
            out.append(f"{r.key} {r.label}: {_value(r)} above the goal {_goal(r)}")
    if report.setpoints_sent and report.setpoint_rate_hz < MIN_SETPOINT_RATE_HZ:
        out.append(
            f"cycle setpoint rate {report.setpoint_rate_hz:.1f} Hz below "
            f"{MIN_SETPOINT_RATE_HZ:g} Hz"
        )
    if report.longest_gap_s > MAX_SETPOINT_GAP_S:
        out.append(
            f"longest cycle setpoint gap {report.longest_gap_s:.2f} s above {MAX_SETPOINT_GAP_S:g} s"
        )
    return out


def _value(r: LegResult) -> str:
    if r.name.endswith("_deg"):
        return f"{r.name.removesuffix('_deg')} {r.value:.2f}°"
    return f"{r.name.removesuffix('_m')} {r.value * 100.0:.1f} cm"


def _goal(r: LegResult) -> str:
    if r.name.endswith("_deg"):
        return f"{r.goal:g}°"
    return f"{r.goal * 100.0:g} cm"


def _table(report: CycleReport) -> str:
    """Per flight its following error, per landing, walk and lift-off its values and goals."""
    lines: list[str] = []
    for f in report.flights:
        s = f.summary
        lines.append(
            f"flight {s.get('path', '?')}: completed {f.completed}, "
            f"{_num(s.get('duration_s'), 1)} s, rms {_num(s.get('rms_error_m'), 3)} m, "
            f"max {_num(s.get('max_error_m'), 3)} m"
        )
    last = ""
    for r in report.results:
        if r.key != last:
            lines.append(f"{r.key} {r.label}")
            last = r.key
        mark = "ok" if r.met else "FAILED"
        lines.append(f"  {_value(r):<28} goal <= {_goal(r):<8} {mark}")
    rate = report.setpoint_rate_hz
    lines.append(
        f"cycle setpoints: {report.setpoints_sent}, "
        f"{'-' if math.isinf(rate) else f'{rate:.1f}'} Hz, longest gap "
        f"{report.longest_gap_s:.2f} s (vehicle time); phase {report.phase}"
    )
    return "\n".join(lines)


def _num(x: Any, digits: int) -> str:
    return "-" if x is None else f"{x:.{digits}f}"


def as_json(name: str, report: CycleReport, failed: list[str]) -> dict[str, Any]:
    """The report as the last line of ``--json``."""
    rate = report.setpoint_rate_hz
    return {
        "mission": name,
        "ok": not failed,
        "completed": report.completed,
        "phase": report.phase,
        "failure": report.failure,
        "collision": report.collision,
        "aborted": report.aborted,
        "failsafes": report.failsafes,
        "failed": failed,
        "legs": [
            {
                "key": r.key,
                "label": r.label,
                "name": r.name,
                "value": r.value,
                "goal": r.goal,
                "met": r.met,
            }
            for r in report.results
        ],
        "flights": [
            {
                "path": f.summary.get("path"),
                "completed": f.completed,
                "duration_s": f.summary.get("duration_s"),
                "rms_error_m": f.summary.get("rms_error_m"),
                "max_error_m": f.summary.get("max_error_m"),
                "setpoints": f.setpoints_sent,
            }
            for f in report.flights
        ],
        "setpoints_sent": report.setpoints_sent,
        "setpoint_rate_hz": None if math.isinf(rate) else rate,
        "longest_gap_s": report.longest_gap_s,
    }
