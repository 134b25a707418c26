"""Benchmark: the goals table, ``improved`` against ArduCopter's own AUTO on the real
ArduCopter SITL (printed, never asserted).

1. The goals (``fplir_companion.sim.goals``): for each airframe (``--physics``: ``fplir``, the
   FPLIR's JSON physics under ArduCopter, and ``hexa``, ArduPilot's own hexa), each air
   (``--winds``: ``still``, and 5 m/s from N, E, S and W with 1 m/s turbulence), each path
   (``--paths``: paper-abc, zigzag-sharp, gentle-turns) and each speed (``--speeds``: 0.2, 0.5,
   1.0 m/s), ``improved`` flown by the service in GUIDED with the vehicle profile, and the same
   path as a mission in AUTO, each on a fresh ArduCopter from the same take-off, in the same
   air (``sim.flights``: home below the path's start, a ground start lifted 3 m). Printed per
   row as it flies: per-corner peak errors, their ratios to AUTO's, path times (first waypoint
   passed to last reached); at the end the whole table with PASS or FAIL per row against the
   goal: every corner at most 60 % of AUTO's and the path time at most AUTO's. On the FPLIR the
   flights are in lockstep (``--no-lockstep``: paced): ArduCopter's physics waits for the
   service's setpoint after each position, so a loaded host flies as an idle one.
2. The crosswind: a straight 20 m leg north in a 5 m/s steady wind from the east, ``improved``
   alone at each speed on each airframe; the worst error from 5 s after the vehicle is on the
   leg to its end, against 2 cm (``--no-crosswind`` leaves it out).
3. Joins (``--joins``): the ground station takes off and flies to a point 1 m, 5 m and 20 m
   off paper-abc (beside its start), hovers and hands over in GUIDED in still air; the service
   must join the path and complete it without a failsafe.

A flight that fails (ArduCopter did not start, the link dropped, a bound ran out) or that the
default ``[safety]`` limits refuse (a corner arc over ``max_accel_m_s2`` at 1 m/s) is its
row's FAIL, with why; the run goes on. Ctrl-C prints the table of the rows flown so far.

Skipped (one line, exit 0) when ARDUCOPTER_BIN is unset. Every flight is bounded in wall time.
The whole table is 2 × 5 × 3 × 3 = 90 rows of two flights (about an hour here at ×10: 12–25 s
of wall time a flight); a subset:

    bench/bench_ardupilot.py --physics fplir --paths paper-abc --speeds 0.2,0.5 \\
        --winds still --no-crosswind

Options: ``--profile [PHYSICS=]NAME|FILE`` (repeatable: ``--profile ardupilot --profile
hexa=hexa``; a name as ``[guidance] profile`` takes it, from ``config/profiles/``; default
``ardupilot``), ``--setpoints velocity|trajectory`` (``improved``'s setpoint mode over the
profile's), ``--set NAME=VALUE`` (one profile value of ``improved``, for tuning), ``--speedup``,
``--wind-m-s`` and ``--gust-m-s`` (the windy rows' air).
"""

from __future__ import annotations

import argparse
import asyncio
import math
import sys
import time
from collections.abc import Callable
from dataclasses import replace
from typing import Any

from fplir_companion.cli.argtypes import checked_air
from fplir_companion.errors import ConfigError, FplirError, LinkError, MissionError
from fplir_companion.files.config import CompanionConfig
from fplir_companion.files.pathfile import config_dir
from fplir_companion.files.pathimport import load_any_path
from fplir_companion.files.profilefile import resolve_profile
from fplir_companion.guidance.metrics import following_error
from fplir_companion.guidance.params import Autopilot, GuidanceParams, for_vehicle, method_params
from fplir_companion.guidance.path import WaypointPath
from fplir_companion.guidance.vec import Vec3
from fplir_companion.sim.ardupilot_binary import ARDUCOPTER_BIN_ENV, arducopter_from_env
from fplir_companion.sim.experiments import Run
from fplir_companion.sim.flights import (
    ARDUPILOT_PHYSICS,
    ArduPilotSitl,
    ardupilot_path,
    first_on_path_s,
    fly_auto_in_ardupilot,
    fly_in_ardupilot,
    path_time_s,
    report_to_run,
)
from fplir_companion.sim.goals import (
    AIR_NAMES,
    CORNER_RATIO_GOAL,
    GOAL_GUST_M_S,
    GOAL_WIND_M_S,
    AirCase,
    CrosswindRow,
    Flight,
    Row,
    crosswind_error_m,
    crosswind_table,
    failed_flight,
    goal_airs,
    goals_table,
)
from fplir_companion.sim.tuning import Case, Flyer

DEFAULT_PATHS = ("paper-abc", "zigzag-sharp", "gentle-turns")
DEFAULT_SPEEDS = (0.2, 0.5, 1.0)
JOIN_OFFSETS_M = (1.0, 5.0, 20.0)
#: The crosswind leg: 20 m north at 3 m, the wind from the east.
CROSSWIND_LEG = WaypointPath("crosswind-leg", ((0.0, 0.0, -3.0), (20.0, 0.0, -3.0)))

#: The service's parameters of ``improved`` at a speed, on one airframe.
ParamsFor = Callable[[float], GuidanceParams]


def _config() -> CompanionConfig:
    cfg = CompanionConfig()
    return replace(cfg, zenoh=replace(cfg.zenoh, enabled=False))


def _cm(x: float | None) -> str:
    return "  -" if x is None else f"{100.0 * x:4.1f}"


def _s(x: float | None) -> str:
    return "-" if x is None or not math.isfinite(x) else f"{x:.1f}"


def _corners(run: Run) -> list[float | None]:
    """Each corner's peak error (m; None: not reached)."""
    return [c.max_error_m for c in run.metrics.corners]


def _params(speed_m_s: float, overrides: dict[str, Any], profile: Autopilot) -> GuidanceParams:
    """``improved`` with a built-in profile (``bench_fplir_ardupilot`` flies it)."""
    p = for_vehicle(method_params("improved", speed_m_s), autopilot=profile)
    return replace(p, **overrides) if overrides else p


def _flight(run: Run, failsafes: tuple[str, ...] = ()) -> Flight:
    return Flight(tuple(_corners(run)), path_time_s(run), run.metrics.completed, failsafes)


def fly_improved(
    path: WaypointPath, params: GuidanceParams, sitl: ArduPilotSitl
) -> tuple[Flight, Run | None]:
    """The service's flight of ``path`` (as flown: ``ardupilot_path``), or why it failed."""
    try:
        report = asyncio.run(fly_in_ardupilot(_config(), path, params, sitl))
    except (LinkError, MissionError) as exc:
        return failed_flight(str(exc)), None
    run = report_to_run(report, path, params, "ardupilot")
    return _flight(run, tuple(report.failsafes)), run


def fly_auto(path: WaypointPath, speed_m_s: float, sitl: ArduPilotSitl) -> Flight:
    """AUTO's flight of ``path``, or why it failed."""
    try:
        return _flight(asyncio.run(fly_auto_in_ardupilot(path, speed_m_s, sitl)))
    except (LinkError, MissionError) as exc:
        return failed_flight(str(exc))


def fly_row(
    physics: str,
    air: AirCase,
    name: str,
    speed_m_s: float,
    params_for: ParamsFor,
    sitl: ArduPilotSitl,
) -> Row:
    """One row: the path file ``name`` at ``speed_m_s`` in ``air``, the service then AUTO;
    a profile the default safety limits refuse is not flown (its row fails with why)."""
    file = config_dir() / "paths" / f"{name}.toml"
    source = load_any_path(file)
    params = params_for(speed_m_s)
    refused = Flyer("ardupilot", "ardupilot").refused(Case(source, str(file), speed_m_s), params)
    path = ardupilot_path(source)
    if refused is not None:
        imp = failed_flight(f"refused: {refused}")
    else:
        imp, _ = fly_improved(path, params, sitl)
    auto = fly_auto(path, speed_m_s, sitl)
    return Row(physics, air, name, speed_m_s, imp, auto)


def row_lines(row: Row) -> str:
    """A row as it is flown: both flights' corners (cm) and times, the ratios and verdict."""
    v = row.verdict
    head = f"{row.physics:<5} {row.air.label:<28} {row.path:<13} {row.speed_m_s:4.2f}"
    pad = " " * len(head)
    return "\n".join(
        [
            f"{head}  improved corners cm {' '.join(_cm(x) for x in row.improved.corners_m)}"
            f"   path {_s(row.improved.time_s):>6} s",
            f"{pad}  auto     corners cm {' '.join(_cm(x) for x in row.auto.corners_m)}"
            f"   path {_s(row.auto.time_s):>6} s",
            f"{pad}  ratio              "
            + " ".join("   -" if r is None else f"{r:4.2f}" for r in v.ratios)
            + f"   {'PASS' if v.passed else 'FAIL: ' + v.why}",
        ]
    )


def crosswind_row(
    physics: str, speed_m_s: float, params_for: ParamsFor, sitl: ArduPilotSitl, wind_m_s: float
) -> CrosswindRow:
    """The crosswind leg at ``speed_m_s`` (``sitl`` flies the crosswind)."""
    params = params_for(speed_m_s)
    flight, run = fly_improved(CROSSWIND_LEG, params, sitl)
    if run is None or not flight.flown:
        problem = flight.problem or (
            f"failsafes {', '.join(flight.failsafes)}" if flight.failsafes else "did not complete"
        )
        return CrosswindRow(physics, speed_m_s, wind_m_s, None, problem)
    end = run.switch_times_s.get(len(CROSSWIND_LEG.waypoints_ned_m) - 1)
    err = crosswind_error_m(run.times_s, run.errors_m, first_on_path_s(run), end)
    return CrosswindRow(physics, speed_m_s, wind_m_s, err)


def handover_point(path: WaypointPath, offset_m: float) -> Vec3:
    """A point ``offset_m`` from the path beside its start (left or right of the first segment,
    whichever is that far from the whole path), at the start's height."""
    seg = path.segments[0]
    p0 = seg.start_ned_m
    for side in (1.0, -1.0):
        q = (p0[0] + side * offset_m * seg.l[0], p0[1] + side * offset_m * seg.l[1], p0[2])
        if abs(following_error(path, q).error_m - offset_m) < 0.01 * offset_m:
            return q
    raise ValueError(f"no point {offset_m:g} m beside the start of {path.name}")


def join_one(
    path: WaypointPath, offset_m: float, params: GuidanceParams, sitl: ArduPilotSitl
) -> str:
    """Hand over ``offset_m`` off the path; one printed line."""
    q = handover_point(path, offset_m)
    try:
        report = asyncio.run(fly_in_ardupilot(_config(), path, params, sitl, handover_ned_m=q))
    except (LinkError, MissionError) as exc:
        return f"join {offset_m:4.0f} m at {params.speed_m_s:.1f} m/s: FAILED: {exc}"
    run = report_to_run(report, path, params, "ardupilot")
    d0 = run.errors_m[0] if run.errors_m else math.nan
    t_on = first_on_path_s(run)
    join_s = None if t_on is None or not run.times_s else t_on - run.times_s[0]
    after = [
        e for t, e in zip(run.times_s, run.errors_m, strict=True) if t_on is not None and t >= t_on
    ]
    ok = run.metrics.completed and not report.failsafes
    return (
        f"join {offset_m:4.0f} m at {params.speed_m_s:.1f} m/s: hand-over {d0:6.2f} m off, "
        f"joined after {_s(join_s)} s, then max error {_cm(max(after) if after else None)} cm, "
        f"path {_s(path_time_s(run))} s; completed {run.metrics.completed}, failsafes "
        f"{', '.join(report.failsafes) or 'none'} -> {'ok' if ok else 'FAILED'}"
    )


def _overrides(items: list[str]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for item in items:
        name, _, text = item.partition("=")
        out[name] = text == "true" if text in ("true", "false") else float(text)
    return out


def _list(text: str, option: str) -> list[str]:
    items = [x.strip() for x in text.split(",") if x.strip()]
    if not items:
        raise ConfigError(option, "", "nothing given")
    return items


def _speeds(text: str) -> list[float]:
    out = []
    for item in _list(text, "--speeds"):
        try:
            v = float(item)
        except ValueError:
            raise ConfigError("--speeds", item, "not a number") from None
        if not math.isfinite(v) or v <= 0.0:
            raise ConfigError("--speeds", item, "must be a positive speed, m/s")
        out.append(v)
    return out


def _profiles(items: list[str], physics: list[str]) -> dict[str, str]:
    """``--profile [PHYSICS=]VALUE`` per airframe (default ``ardupilot``)."""
    out = dict.fromkeys(physics, "ardupilot")
    for item in items:
        who, sep, value = item.rpartition("=")
        if not sep:
            out = dict.fromkeys(physics, value)
        elif who in ARDUPILOT_PHYSICS:
            if who in out:
                out[who] = value
        else:
            raise ConfigError(
                "--profile", who, f"unknown airframe (use {', '.join(ARDUPILOT_PHYSICS)})"
            )
    return out


def params_for(profile: str, setpoints: str | None, overrides: dict[str, Any]) -> ParamsFor:
    """``improved`` at a speed with ``profile`` (``files.profilefile``, names from
    ``config/profiles/``), ``setpoints`` (None: the profile's) and ``overrides`` on it."""
    values = resolve_profile(profile, config_dir(), "--profile")

    def make(speed_m_s: float) -> GuidanceParams:
        p = for_vehicle(method_params("improved", speed_m_s), values=values)
        if setpoints is not None:
            p = replace(p, setpoints=setpoints)  # type: ignore[arg-type]
        p = replace(p, **overrides) if overrides else p
        p.validate()
        return p

    make(0.5)  # a bad --set or --setpoints is refused before anything flies
    return make


def main() -> int:
    ap = argparse.ArgumentParser(
        description="The goals table: improved against ArduCopter's own AUTO on ArduCopter SITL "
        "(the module's docstring says what each option flies)."
    )
    ap.add_argument("--physics", default=",".join(ARDUPILOT_PHYSICS), help="fplir,hexa")
    ap.add_argument("--paths", default=",".join(DEFAULT_PATHS))
    ap.add_argument("--speeds", default=",".join(f"{v:g}" for v in DEFAULT_SPEEDS))
    ap.add_argument("--winds", default=",".join(AIR_NAMES), help=",".join(AIR_NAMES))
    ap.add_argument("--wind-m-s", type=float, default=GOAL_WIND_M_S)
    ap.add_argument("--gust-m-s", type=float, default=GOAL_GUST_M_S)
    ap.add_argument("--speedup", type=float, default=10.0)
    ap.add_argument("--no-lockstep", action="store_true", help="paced flights on the FPLIR too")
    ap.add_argument("--no-crosswind", action="store_true")
    ap.add_argument("--joins", action="store_true", help="the hand-overs off paper-abc too")
    ap.add_argument("--profile", action="append", default=[], metavar="[PHYSICS=]NAME|FILE")
    ap.add_argument("--setpoints", choices=("velocity", "trajectory"), default=None)
    ap.add_argument("--set", action="append", default=[], metavar="NAME=VALUE")
    args = ap.parse_args()
    try:
        found = arducopter_from_env()
        physics = _list(args.physics, "--physics")
        for ph in physics:
            if ph not in ARDUPILOT_PHYSICS:
                raise ConfigError("--physics", ph, f"unknown (use {', '.join(ARDUPILOT_PHYSICS)})")
        paths = _list(args.paths, "--paths")
        for name in paths:
            if not (config_dir() / "paths" / f"{name}.toml").is_file():
                raise ConfigError("--paths", name, f"no such path in {config_dir() / 'paths'}")
        speeds = _speeds(args.speeds)
        airs = goal_airs(_list(args.winds, "--winds"), args.wind_m_s, args.gust_m_s)
        safety = CompanionConfig().safety
        for a in airs:  # the SITL's range and the safety limit, as compare refuses them
            wind_text = ",".join(repr(x) for x in a.wind_ned_m_s)
            checked_air(wind_text, repr(a.gust_m_s), safety, "--winds")
        checked_air(f"0,{-args.wind_m_s!r},0", None, safety, "--wind-m-s")
        overrides = _overrides(args.set)
        profiles = _profiles(args.profile, physics)
        makers = {ph: params_for(profiles[ph], args.setpoints, overrides) for ph in physics}
    except (FplirError, ValueError) as exc:
        print(f"bench_ardupilot: {exc}", file=sys.stderr)
        return 2
    if found is None:
        print(f"bench_ardupilot: skipped ({ARDUCOPTER_BIN_ENV} is not set)")
        return 0
    binary, defaults = found

    def sitl(ph: str, wind: Vec3 = (0.0, 0.0, 0.0), gust: float = 0.0) -> ArduPilotSitl:
        lockstep = ph == "fplir" and not args.no_lockstep
        return ArduPilotSitl(
            binary, tuple(defaults), speedup=args.speedup, physics=ph,
            wind_ned_m_s=wind, gust_m_s=gust, lockstep=lockstep,
        )  # fmt: skip

    t0 = time.monotonic()
    n_rows = len(physics) * len(airs) * len(paths) * len(speeds)
    print(
        f"goals on ArduCopter SITL at --speedup {args.speedup:g}: {n_rows} rows "
        f"({', '.join(physics)} × {', '.join(a.name for a in airs)} × {', '.join(paths)} × "
        f"{', '.join(f'{v:g}' for v in speeds)} m/s), improved "
        f"({', '.join(f'{ph}: {profiles[ph]}' for ph in physics)} profile"
        f"{', ' + args.setpoints + ' setpoints' if args.setpoints else ''}"
        f"{', ' + str(overrides) if overrides else ''}) against AUTO in the same air; "
        f"goal: every corner ≤ {CORNER_RATIO_GOAL:.0%} of AUTO's, path time ≤ AUTO's",
        flush=True,
    )
    rows: list[Row] = []
    cross: list[CrosswindRow] = []
    interrupted = False
    try:
        for ph in physics:
            for air in airs:
                s = sitl(ph, air.wind_ned_m_s, air.gust_m_s)
                for name in paths:
                    for speed in speeds:
                        row = fly_row(ph, air, name, speed, makers[ph], s)
                        rows.append(row)
                        print(row_lines(row), flush=True)
            if not args.no_crosswind:
                s = sitl(ph, (0.0, -args.wind_m_s, 0.0))
                for speed in speeds:
                    c = crosswind_row(ph, speed, makers[ph], s, args.wind_m_s)
                    cross.append(c)
                    err = "-" if c.error_m is None else f"{100.0 * c.error_m:.1f}"
                    print(
                        f"{ph:<5} crosswind {args.wind_m_s:g} m/s  {speed:4.2f}  worst error "
                        f"after settling {err} cm  {'PASS' if c.passed else 'FAIL'}"
                        f"{' (' + c.problem + ')' if c.problem else ''}",
                        flush=True,
                    )
            if args.joins:
                paper = ardupilot_path(load_any_path(config_dir() / "paths" / "paper-abc.toml"))
                for speed in speeds:
                    for offset in JOIN_OFFSETS_M:
                        print(f"{ph:<5} " + join_one(paper, offset, makers[ph](speed), sitl(ph)))
    except KeyboardInterrupt:
        interrupted = True
        print("\ninterrupted: the rows flown so far", flush=True)
    print()
    print(goals_table(rows))
    passed = sum(1 for r in rows if r.verdict.passed)
    print(f"\ngoals met on {passed} of {len(rows)} rows{' (interrupted)' if interrupted else ''}")
    if cross:
        print()
        print(crosswind_table(cross))
        print(f"\ncrosswind goal met on {sum(c.passed for c in cross)} of {len(cross)} rows")
    print(f"wall time {time.monotonic() - t0:.0f} s", flush=True)
    return 130 if interrupted else 0


if __name__ == "__main__":
    sys.exit(main())
