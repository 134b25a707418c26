"""Command line of fplir-companion: run, demo, compare, tune, check, watch, command, plot,
router, plan, signing and bench.

User mistakes (bad file, bad key, NaN, unknown method, unreachable link) end with one line on
stderr naming the file and key, and exit code 2, never a traceback.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import os
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from fplir_companion.cli.argtypes import (
    add_air_args,
    air_of,
    air_text,
    checked_air,
    positive,
    whole_number,
)
from fplir_companion.cli.format import fmt, format_table
from fplir_companion.cli.session import (
    install_stop,
    service_logging,
    telemetry,
    telemetry_line,
)
from fplir_companion.errors import FplirError
from fplir_companion.guidance.params import METHODS, SETPOINT_MODES, Setpoints, method_params
from fplir_companion.guidance.path import WaypointPath

if TYPE_CHECKING:
    from fplir_companion.cli.progress import CountProgress
    from fplir_companion.guidance.law import Guidance, GuidanceState
    from fplir_companion.sim.flights import ArduPilotSitl

EXIT_USAGE = 2


_speed = positive("m/s")
_factor = positive()
_metres = positive("m")


#: ArduCopter's own AUTO mode as a method of ``compare --model ardupilot``.
AUTO_METHOD = "auto"
#: What ArduCopter flies in ``compare --model ardupilot --physics`` (as ``sim.flights``'s
#: ARDUPILOT_PHYSICS, which the parser does not import).
ARDUPILOT_PHYSICS = ("fplir", "hexa")


def _methods(text: str) -> list[str]:
    names = [m.strip() for m in text.split(",") if m.strip()]
    known = (*METHODS, AUTO_METHOD)
    for m in names:
        if m not in known:
            raise argparse.ArgumentTypeError(f"unknown method {m!r} (use {', '.join(known)})")
    if not names:
        raise argparse.ArgumentTypeError("no method given")
    return names


def _path_file(path_arg: str | None) -> str:
    """The path file given, default paper-abc's."""
    from fplir_companion.files.pathfile import default_path_file

    return path_arg if path_arg is not None else str(default_path_file())


def _load(path_arg: str | None) -> WaypointPath:
    """A path file of any supported format (TOML, QGC .plan, QGC WPL), default paper-abc."""
    from fplir_companion.files.pathimport import load_any_path

    return load_any_path(_path_file(path_arg))


def _compare(path: WaypointPath, speed: float | None, methods: Sequence[str]) -> list[Any]:
    from fplir_companion.sim.experiments import simulate_kinematic

    v = speed if speed is not None else (path.speed_m_s or 0.2)
    return [simulate_kinematic(path, method_params(m, v)) for m in methods]


def cmd_compare(args: argparse.Namespace) -> int:
    from fplir_companion.errors import ConfigError
    from fplir_companion.sim.experiments import simulate_kinematic, summary

    methods = args.methods
    if methods is None:
        methods = [*METHODS, AUTO_METHOD] if args.model == "ardupilot" else list(METHODS)
    if AUTO_METHOD in methods and args.model != "ardupilot":
        raise ConfigError(
            "--methods", AUTO_METHOD, "is ArduCopter's own AUTO mode: use it with --model ardupilot"
        )
    if args.setpoints is not None and args.model == "kinematic":
        raise ConfigError(
            "--setpoints",
            args.setpoints,
            "the kinematic model flies the law's velocity itself: use --model sitl or ardupilot",
        )
    wind, gust = _air(args, None)
    if args.lockstep and args.model == "kinematic":
        raise ConfigError(
            "--lockstep", "", "the kinematic model has no simulator to hold: use --model sitl"
        )
    sitl = _ardupilot_sitl(args.model, args.speedup, args.physics, wind, gust, args.lockstep)
    path_file = _path_file(args.path)
    path = _load(path_file)
    v, flown_params = _compare_params(
        args.model, path, path_file, args.speed, methods, args.setpoints
    )
    if sitl is not None:
        from fplir_companion.sim.flights import ardupilot_path

        flown = ardupilot_path(path)
        shift = [
            b - a for a, b in zip(path.waypoints_ned_m[0], flown.waypoints_ned_m[0], strict=True)
        ]
        print(
            f"path {path.name}: {len(path.waypoints_ned_m)} waypoints, model ardupilot "
            f"({sitl.physics} physics; flown shifted by NED ({', '.join(f'{x:.2f}' for x in shift)}) m: "
            f"take-off at home below its start){air_text(wind, gust)}",
            flush=True,
        )
        with _runs_progress(args, path, len(methods)) as counter:
            runs = _compare_ardupilot(flown, v, methods, flown_params, sitl, counter)
    else:
        known = [p for p in flown_params if p is not None]
        with _runs_progress(args, path, len(known)) as counter:
            if args.model == "sitl":
                runs = _compare_sitl(path, known, args.speedup, counter, wind, gust, args.lockstep)
            else:
                from sitl.wind import Wind

                air = Wind(wind, gust)
                runs = []
                for p in known:
                    counter.doing(p.method)
                    runs.append(simulate_kinematic(path, p, wind=air))
                    counter.advance()
        print(
            f"path {path.name}: {len(path.waypoints_ned_m)} waypoints, model {args.model}"
            f"{air_text(wind, gust)}"
        )
    summaries = [summary(r) for r in runs]
    print(format_table(summaries))
    if sitl is not None:
        from fplir_companion.sim.flights import path_time_s

        times = ", ".join(f"{r.params.method} {fmt(path_time_s(r), 1)} s" for r in runs)
        print(f"\npath time (first waypoint passed to last reached): {times}")
    if args.out is not None:
        from fplir_companion.plotting.figures import plot_runs

        files = plot_runs(runs, Path(args.out))
        print(f"wrote {len(files)} figures to {args.out}")
    if args.json:
        print(json.dumps({"runs": summaries}))
    return 0 if all(s["completed"] for s in summaries) else 1


def _runs_progress(args: argparse.Namespace, path: WaypointPath, runs: int) -> CountProgress:
    """``compare``'s runs done out of all; off a terminal a line per SITL run (module
    ``cli.progress``), on standard error with ``--json``."""
    from fplir_companion.cli.progress import CountProgress, console_for

    label = f"compare {path.name} ({args.model})"
    return CountProgress(label, runs, console_for(args.json), plain=args.model != "kinematic")


def _air(args: argparse.Namespace, cfg: Any) -> tuple[tuple[float, float, float], float]:
    """``--wind`` and ``--gust`` (calm when absent), refused (one line) when malformed or
    stronger than ``cfg``'s ``safety.max_wind_m_s`` (None: the built-in defaults')."""
    from fplir_companion.files.config import CompanionConfig

    cfg = cfg if cfg is not None else CompanionConfig()
    return checked_air(args.wind, args.gust, cfg.safety, cfg.source)


def _compare_params(
    model: str,
    path: WaypointPath,
    path_file: str,
    speed: float | None,
    methods: Sequence[str],
    setpoints: Setpoints | None = None,
) -> tuple[float, list[Any]]:
    """The cruise speed and the parameters each method flies with on ``model`` (None: AUTO),
    refused (``files.limits``) when beyond the built-in safety limits. ``setpoints`` (None:
    the profile's) is the setpoint mode of the methods with corner arcs (``improved``); the
    paper's methods fly velocity setpoints.

    The kinematic model is checked for speed only: nothing clips its acceleration, so it flies
    the arcs it plans (the paper comparison's ``improved`` uses 2 m/s² on its arcs); the SITL
    models fly the service, whose setpoints are clipped, and are checked for corners and join.
    """
    from dataclasses import replace

    from fplir_companion.files.config import CompanionConfig
    from fplir_companion.files.limits import (
        check_accel,
        check_heights,
        check_speed,
        flight_speed,
    )
    from fplir_companion.guidance.params import for_vehicle
    from fplir_companion.service.planning import service_params

    cfg = CompanionConfig()
    check_heights(path, path_file, cfg.safety, cfg.source)
    origin = flight_speed(speed, path, path_file, cfg.guidance.speed_m_s, cfg.source)
    check_speed(origin, cfg.safety, cfg.source)
    v = origin.speed_m_s
    out: list[Any] = []
    for m in methods:
        if m == AUTO_METHOD:
            out.append(None)
            continue
        if model == "kinematic":
            out.append(method_params(m, v))
            continue
        if model == "sitl":
            params = service_params(cfg, m, v)
        else:
            keep = frozenset(cfg.guidance.overrides)
            params = for_vehicle(cfg.guidance.params_for(m, v), keep, autopilot="ardupilot")
        if setpoints is not None and params.fillet:
            params = replace(params, setpoints=setpoints)
        check_accel(path, path_file, params, origin, cfg.safety, cfg.source)
        out.append(params)
    return v, out


def _compare_sitl(
    path: WaypointPath,
    flown_params: Sequence[Any],
    speedup: float,
    counter: CountProgress,
    wind: tuple[float, float, float],
    gust: float,
    lockstep: bool = False,
) -> list[Any]:
    from dataclasses import replace

    from fplir_companion.files.config import CompanionConfig
    from fplir_companion.sim.flights import fly_in_sitl, lockstep_args, report_to_run, wind_args

    cfg = CompanionConfig()
    cfg = replace(cfg, zenoh=replace(cfg.zenoh, enabled=False))

    async def fly(params: Any) -> Any:
        stop = asyncio.Event()
        install_stop(stop)
        air = wind_args(wind, gust) + lockstep_args(lockstep)
        return await fly_in_sitl(cfg, path, params, speedup=speedup, stop=stop, sitl_args=air)

    runs = []
    for p in flown_params:
        counter.doing(p.method)
        runs.append(report_to_run(asyncio.run(fly(p)), path, p))
        counter.advance()
    return runs


def _ardupilot_sitl(
    model: str,
    speedup: float,
    physics: str | None,
    wind: tuple[float, float, float] = (0.0, 0.0, 0.0),
    gust: float = 0.0,
    lockstep: bool = False,
) -> ArduPilotSitl | None:
    """For ``--model ardupilot``: the ArduCopter SITL named by ARDUCOPTER_BIN, flying
    ``physics`` (default ``fplir``: the FPLIR model under ArduCopter; ``hexa``: ArduPilot's
    built-in hexa) in the air of ``wind`` and ``gust`` (every method, AUTO too); None for the
    other models. ConfigError (one line) when ARDUCOPTER_BIN is unset or bad, or ``--physics``
    is given without ``--model ardupilot``."""
    from fplir_companion.errors import ConfigError
    from fplir_companion.sim.ardupilot_binary import ARDUCOPTER_BIN_ENV, arducopter_from_env
    from fplir_companion.sim.flights import ArduPilotSitl

    if model != "ardupilot":
        if physics is not None:
            raise ConfigError(
                "--physics", "", "chooses what ArduCopter flies: use it with --model ardupilot"
            )
        return None
    found = arducopter_from_env()
    if found is None:
        raise ConfigError(
            ARDUCOPTER_BIN_ENV,
            "",
            "not set: point it at an ArduCopter SITL binary to use --model ardupilot",
        )
    binary, defaults = found
    return ArduPilotSitl(
        binary,
        tuple(defaults),
        speedup=speedup,
        physics=physics or "fplir",
        wind_ned_m_s=wind,
        gust_m_s=gust,
        lockstep=lockstep,
    )


def _compare_ardupilot(
    path: WaypointPath,
    speed_m_s: float,
    methods: Sequence[str],
    flown_params: Sequence[Any],
    sitl: ArduPilotSitl,
    counter: CountProgress,
) -> list[Any]:
    """Each method flown on a fresh ArduCopter SITL: the service (GUIDED) or AUTO."""
    from dataclasses import replace

    from fplir_companion.files.config import CompanionConfig
    from fplir_companion.sim.flights import fly_auto_in_ardupilot, fly_in_ardupilot, report_to_run

    cfg = CompanionConfig()
    cfg = replace(cfg, zenoh=replace(cfg.zenoh, enabled=False))

    async def fly(method: str, params: Any) -> Any:
        stop = asyncio.Event()
        install_stop(stop)
        if method == AUTO_METHOD:
            return await fly_auto_in_ardupilot(path, speed_m_s, sitl, stop=stop)
        report = await fly_in_ardupilot(cfg, path, params, sitl, stop=stop)
        return report_to_run(report, path, params, "ardupilot")

    runs = []
    for m, p in zip(methods, flown_params, strict=True):
        counter.doing(m)
        runs.append(asyncio.run(fly(m, p)))
        counter.advance()
    return runs


def _load_config(arg: str | None) -> Any:
    from fplir_companion.files.config import CompanionConfig, load_config

    return load_config(arg) if arg is not None else CompanionConfig()


def _service_path(args: argparse.Namespace, cfg: Any, *, default: bool) -> tuple[WaypointPath, str]:
    """The path to fly and its file: ``--path``, else ``[mission] path``, else (``default``)
    paper-abc.

    ``run`` has no default: a real robot flies only a path someone chose.
    """
    from fplir_companion.files.pathimport import load_any_path

    if args.path is not None:
        return load_any_path(args.path), str(args.path)
    if cfg.mission.path is not None:
        return load_any_path(cfg.mission.path), str(cfg.mission.path)
    if not default:
        from fplir_companion.errors import ConfigError

        raise ConfigError(cfg.source, "mission.path", "no path to fly: set it or give --path")
    return _load(None), _path_file(None)


def _plan(path: WaypointPath) -> dict[str, Any]:
    """The flight log's ``path`` message for one path."""
    from fplir_companion.telemetry.logchannels import plan_payload

    return plan_payload(path.name, [("path", path)])


def _limited_params(
    cfg: Any, path: WaypointPath, path_file: str, speed: float | None, method: str | None
) -> Any:
    """The parameters the service flies ``path`` with, refused (``ConfigError``, nothing
    started) when a waypoint is too low, or its speed, a corner arc or the join exceeds the
    config's safety limits."""
    from fplir_companion.files.limits import (
        check_accel,
        check_heights,
        check_speed,
        flight_speed,
    )
    from fplir_companion.service.planning import service_params

    check_heights(path, path_file, cfg.safety, cfg.source)
    origin = flight_speed(speed, path, path_file, cfg.guidance.speed_m_s, cfg.source)
    check_speed(origin, cfg.safety, cfg.source)
    params = service_params(cfg, method, origin.speed_m_s)
    check_accel(path, path_file, params, origin, cfg.safety, cfg.source)
    return params


def _clearance(cfg: Any, path: WaypointPath) -> Any:
    """Pre-flight clearance check of the path; the conductors to watch in flight (maybe none).

    Raises
    ------
    ConfigError
        If the path passes closer to a conductor than ``safety.min_clearance_m``.
    """
    if cfg.mission.conductors is None:
        return ()
    from fplir_companion.errors import ConfigError
    from fplir_companion.files.conductorfile import load_conductors
    from fplir_companion.guidance.conductors import path_clearance

    wires = load_conductors(cfg.mission.conductors)
    limit = cfg.safety.min_clearance_m
    d, name, where = path_clearance(path, wires)
    if d < limit:
        at = ", ".join(f"{x:.2f}" for x in where)
        raise ConfigError(
            str(cfg.mission.conductors),
            name,
            f"path {path.name} passes {d:.2f} m from it at NED ({at}); "
            f"safety.min_clearance_m is {limit:g} m",
        )
    return tuple(wires)


def cmd_run(args: argparse.Namespace) -> int:
    if args.mission is not None:
        from fplir_companion.cli.mission_demo import cmd_mission_run

        return cmd_mission_run(args)

    from fplir_companion.service.contracts import ServiceOptions
    from fplir_companion.service.notify import SystemdNotifier
    from fplir_companion.service.path_service import run_service
    from fplir_companion.service.progress import open_tracker

    notifier = SystemdNotifier.from_env()
    notifier.check()  # a NOTIFY_SOCKET that is not a socket: one line, nothing flies
    cfg = _load_config(args.config)
    path, path_file = _service_path(args, cfg, default=False)
    params = _limited_params(cfg, path, path_file, None, None)
    conductors = _clearance(cfg, path)
    service_logging()
    tracker = open_tracker(cfg, os.environ, "path", path.name, (path_file,))

    async def main() -> int:
        stop = asyncio.Event()
        install_stop(stop)
        with telemetry(cfg, _plan(path)) as tel:
            await run_service(
                cfg,
                path,
                params,
                stop=stop,
                telemetry=tel,
                notifier=notifier,
                connection=args.connection,
                conductors=conductors,
                options=ServiceOptions(record=False, tracker=tracker),
            )
        return 0

    try:
        return asyncio.run(main())
    finally:
        if tracker is not None:
            tracker.close()
        # Once, as the process exits: the command owns the process, not the flight.
        notifier.stopping()


def cmd_demo(args: argparse.Namespace) -> int:
    from dataclasses import replace

    if args.mission is not None:
        from fplir_companion.cli.mission_demo import cmd_mission_demo

        return cmd_mission_demo(args)

    from fplir_companion.errors import ConfigError
    from fplir_companion.sim.flights import fly_in_sitl, lockstep_args, wind_args

    air_of(args.wind, args.gust)  # a malformed value first, before any file is read
    for option, given in (
        ("--wind", args.wind),
        ("--gust", args.gust),
        ("--lockstep", args.lockstep or None),
        ("--autopilot", None if args.autopilot == "builtin" else args.autopilot),
    ):
        if given is not None and args.vehicles > 1:
            raise ConfigError(option, "", "not with --vehicles: one vehicle's SITL only")
    from fplir_companion.cli.argtypes import check_autopilot_binary

    check_autopilot_binary(args.autopilot)
    cfg = _load_config(args.config)
    wind, gust = _air(args, cfg)
    path, path_file = _service_path(args, cfg, default=True)
    if args.config is None:
        # The built-in demo needs no zenoh router and must not collide with a running service.
        cfg = replace(cfg, zenoh=replace(cfg.zenoh, enabled=False))
    params = _limited_params(cfg, path, path_file, args.speed, args.method)
    if args.vehicles > 1:
        from fplir_companion.cli.fleet import cmd_fleet_demo

        return cmd_fleet_demo(
            args, replace(cfg, mission=replace(cfg.mission, auto_start=True)), path, params
        )

    from fplir_companion.cli.progress import FlightProgress, console_for, path_plan

    shown = FlightProgress(
        path.name, lambda: path_plan(path, params), args.speedup, console_for(args.json)
    )

    async def main() -> Any:
        stop = asyncio.Event()
        install_stop(stop)
        print(
            f"flying {path.name} with {params.method} in the SITL (x{args.speedup:g}"
            f"{', lockstep' if args.lockstep else ''}{_on_autopilot(args.autopilot)})"
            f"{air_text(wind, gust)}",
            flush=True,
        )
        print(telemetry_line(cfg, args.config), flush=True)
        with telemetry(cfg, _plan(path)) as tel, shown:
            report = await fly_in_sitl(
                cfg,
                path,
                params,
                speedup=args.speedup,
                stop=stop,
                telemetry=tel,
                progress=shown.line,
                sitl_args=wind_args(wind, gust) + lockstep_args(args.lockstep),
                autopilot=args.autopilot,
            )
            shown.finish(report.completed)
            return report

    report = asyncio.run(main())
    s = report.summary
    print(format_table([s]))
    if report.failsafes:
        print(f"failsafes: {', '.join(report.failsafes)}")
    if args.json:
        print(json.dumps(s))
    return 0 if s["completed"] and not report.failsafes else 1


def _on_autopilot(autopilot: str) -> str:
    """How the demo's first line names the SITL's autopilot ("" for the built-in one)."""
    return ", on ArduCopter" if autopilot == "ardupilot" else ""


def cmd_check(args: argparse.Namespace) -> int:
    from fplir_companion.files.checks import check_report
    from fplir_companion.files.pathimport import load_any_path

    cfg = _load_config(args.config)
    min_clearance = args.min_clearance
    if min_clearance is None:
        min_clearance = cfg.safety.min_clearance_m
    params = _limited_params(cfg, load_any_path(args.path), args.path, args.speed, None)
    ok, text = check_report(args.path, args.conductors, min_clearance, params)
    print(text)
    return 0 if ok else 1


#: ``bench`` times the reference and each method's guidance step in this many rounds, one batch
#: of each per round, and prints the best and the median batch. A shared machine's pace swings
#: from second to second: interleaved, every figure has had the same chances at a quiet moment,
#: and the best of each is taken under the same conditions as the others'.
BENCH_ROUNDS = 100


def _interpreter() -> str:
    """Which Python runs the figures: builds of one version differ by a fifth or more in pace
    (link-time and profile-guided optimisation, a static or a shared libpython)."""
    import platform

    return f"{platform.python_implementation()} {platform.python_version()}, {sys.executable}"


def _bench_round(
    guidances: dict[str, tuple[Guidance, GuidanceState]],
    n: int,
    ref_us: list[float],
    step_us: dict[str, list[float]],
) -> None:
    """One round of ``bench``: a batch of ``n`` of the reference, then of each method's step."""
    from fplir_companion.guidance.law import step

    pos = (0.3, 5.2, -0.1)
    vel = (0.19, 0.05, -0.02)
    # The interpreter's own pace on this machine, to scale the figures below by: one
    # ``sum(range(100))`` (about 0.5 µs on a quiet modern laptop).
    t0 = time.perf_counter()
    for _ in range(n):
        sum(range(100))
    ref_us.append((time.perf_counter() - t0) / n * 1e6)
    for name, (g, st) in guidances.items():
        t0 = time.perf_counter()
        for _ in range(n):
            step(g, st, pos, vel, 0.1)
        step_us[name].append((time.perf_counter() - t0) / n * 1e6)


def cmd_bench(args: argparse.Namespace) -> int:
    from fplir_companion.cli.progress import CountProgress, console_for
    from fplir_companion.guidance.law import initial_state, make_guidance

    path = _load(args.path)
    guidances: dict[str, tuple[Guidance, GuidanceState]] = {}
    for name in METHODS:
        g = make_guidance(path, method_params(name, path.speed_m_s or 0.2))
        guidances[name] = (g, initial_state(g))
    n = max(1, args.steps // BENCH_ROUNDS)
    ref_us: list[float] = []
    step_us: dict[str, list[float]] = {name: [] for name in guidances}
    # Redrawn between rounds only: a refresh thread would run inside the timed batches.
    counter = CountProgress(f"bench {path.name}", BENCH_ROUNDS, console_for(False), refresh_s=None)
    with counter:
        counter.doing("guidance steps")
        for _ in range(BENCH_ROUNDS):
            _bench_round(guidances, n, ref_us, step_us)
            counter.advance()
    mid = BENCH_ROUNDS // 2
    ref_us.sort()
    print(f"interpreter: {_interpreter()}")
    print(
        f"interpreter reference: sum(range(100)) {ref_us[0]:.2f} µs best of {BENCH_ROUNDS}, "
        f"median {ref_us[mid]:.2f}"
    )
    for name, b in step_us.items():
        b.sort()
        print(
            f"guidance step {name:<17} {b[0]:6.2f} µs/step best of {BENCH_ROUNDS}, "
            f"median {b[mid]:.2f}; best {b[0] / ref_us[0]:.1f} x the reference (target <= 10 µs)"
        )
    t0 = time.perf_counter()
    _compare(path, None, METHODS)
    print(f"compare, 4 methods on {path.name}: {time.perf_counter() - t0:.3f} s wall (target < 2)")
    return 0


def build_parser() -> argparse.ArgumentParser:
    # The module docstring is the top-level --help: plain text, no reST markup.
    ap = argparse.ArgumentParser(prog="fplir-companion", description=__doc__)
    sub = ap.add_subparsers(dest="command", required=True)

    p = sub.add_parser("compare", help="fly several methods on one path and compare")
    p.add_argument("--path", help="path file (default: config/paths/paper-abc.toml)")
    p.add_argument("--speed", type=_speed, help="cruise speed, m/s (default: the path's)")
    p.add_argument(
        "--methods",
        type=_methods,
        help="comma-separated (default: all four; with --model ardupilot also auto, "
        "ArduCopter's own AUTO mode)",
    )
    p.add_argument(
        "--model",
        choices=("kinematic", "sitl", "ardupilot"),
        default="kinematic",
        help="kinematic: the paper's Eq. 1 model (default); sitl: the service against "
        "fplir-sitl; ardupilot: the service against the ArduCopter SITL named by "
        "ARDUCOPTER_BIN",
    )
    p.add_argument(
        "--speedup",
        type=_factor,
        default=10.0,
        help="SITL speed-up (--model sitl, ardupilot; default 10)",
    )
    p.add_argument(
        "--physics",
        choices=ARDUPILOT_PHYSICS,
        default=None,
        help="what ArduCopter flies (--model ardupilot): fplir, the FPLIR model through "
        "fplir-sitl --autopilot ardupilot (default), or hexa, ArduPilot's built-in hexarotor",
    )
    add_air_args(
        p,
        "every method on every model: a drift on the kinematic model; AUTO flies in the same air",
    )
    p.add_argument(
        "--setpoints",
        choices=SETPOINT_MODES,
        default=None,
        help="what the service sends the autopilot (--model sitl, ardupilot), for the methods "
        "with corner arcs (improved): velocity, or trajectory (position + velocity + "
        "acceleration of the planned reference); default: the vehicle profile's",
    )
    p.add_argument(
        "--lockstep",
        action="store_true",
        help="--model sitl, or ardupilot with --physics fplir: the simulator waits after each "
        "position for the service's setpoint (fplir-sitl --lockstep; AUTO is never held): "
        "the same flights however loaded the machine",
    )
    p.add_argument("--out", help="folder for PNG figures")
    p.add_argument("--json", action="store_true", help="print {'runs': [...]} as the last line")
    p.set_defaults(func=cmd_compare)

    from fplir_companion.cli.tune import add_tune_parser

    add_tune_parser(sub)

    p = sub.add_parser("run", help="the companion service")
    p.add_argument("--config", required=True, help="companion config file (TOML)")
    p.add_argument("--path", help="path file (default: the config's mission.path)")
    p.add_argument(
        "--mission",
        help="mission file: fly its whole work cycle (needs mission.auto_start = true)",
    )
    p.add_argument("--connection", help="pymavlink URL (default: the config's)")
    p.set_defaults(func=cmd_run)

    p = sub.add_parser("demo", help="fly a path in the built-in SITL and print a summary")
    p.add_argument("--config", help="companion config file (default: built-in defaults)")
    p.add_argument("--path", help="path file (default: config/paths/paper-abc.toml)")
    p.add_argument(
        "--mission", help="mission file: fly its whole work cycle (land, walk, lift off)"
    )
    p.add_argument(
        "--speed",
        type=_speed,
        help="cruise speed, m/s (default: the path's, else the config's guidance.speed_m_s)",
    )
    p.add_argument(
        "--method", choices=METHODS, default="improved", help="guidance method (default improved)"
    )
    p.add_argument("--speedup", type=_factor, default=10.0, help="SITL speed-up (default 10)")
    p.add_argument(
        "--lockstep",
        action="store_true",
        help="the SITL waits after each position for the service's setpoint (fplir-sitl "
        "--lockstep; --speedup is then at most): the same flight however loaded the machine",
    )
    p.add_argument(
        "--autopilot",
        choices=("builtin", "ardupilot"),
        default="builtin",
        help="the SITL's autopilot: builtin (default), or ardupilot, the real ArduCopter SITL "
        "(ARDUCOPTER_BIN) flying the same physics (fplir-sitl --autopilot ardupilot)",
    )
    add_air_args(p, "the SITL")
    from fplir_companion.cli.fleet import add_fleet_args

    add_fleet_args(p)
    p.add_argument("--json", action="store_true", help="print the run summary as the last line")
    p.set_defaults(func=cmd_demo)

    p = sub.add_parser("check", help="validate a path file (and its clearance to conductors)")
    p.add_argument("--path", required=True, help="TOML, QGroundControl .plan or QGC WPL 110")
    p.add_argument("--conductors", help="conductor file (TOML)")
    p.add_argument(
        "--config",
        help="companion config: the method, profile and speed to check, and the [safety] limits",
    )
    p.add_argument("--min-clearance", type=_metres, help="clearance limit, m (default: config's)")
    p.add_argument(
        "--speed",
        type=_speed,
        help="cruise speed to check, m/s (default: the path's, else config's)",
    )
    p.set_defaults(func=cmd_check)

    from fplir_companion.cli.ground import add_plot_parser, add_watch_parser

    add_watch_parser(sub)
    add_plot_parser(sub)

    from fplir_companion.cli.command import add_command_parser

    add_command_parser(sub)

    from fplir_companion.cli.router import add_router_parser

    add_router_parser(sub)

    from fplir_companion.cli.plan import add_plan_parser

    add_plan_parser(sub)

    from fplir_companion.cli.signing import add_signing_parser

    add_signing_parser(sub)

    p = sub.add_parser("bench", help="print guidance speed figures")
    p.add_argument("--path", help="path file (default: config/paths/paper-abc.toml)")
    p.add_argument("--steps", type=whole_number(1), default=50000, help="guidance steps per method")
    p.set_defaults(func=cmd_bench)
    return ap


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``fplir-companion``; returns the exit code."""
    args = build_parser().parse_args(argv)
    try:
        rc: int = args.func(args)
    except FplirError as exc:
        print(f"fplir-companion: {exc}", file=sys.stderr)
        rc = EXIT_USAGE
    except BrokenPipeError:
        # Output piped into a reader that left (`| head`): not an error of ours.
        with contextlib.suppress(OSError):
            sys.stdout = open(os.devnull, "w")  # noqa: SIM115 - replaces the closed stdout
        rc = 0
    # A zenoh close still running would abort the interpreter's finalization (telemetry.closing).
    from fplir_companion.telemetry.closing import exit_code

    return exit_code(rc)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
