"""Benchmark: ``improved`` against ArduCopter's own AUTO on the real ArduCopter SITL (printed,
never asserted).

1. For each path at each speed (default 0.2 and 0.5 m/s): ``improved`` flown by the service
   in GUIDED with the ``ardupilot`` vehicle profile, and the same path as a mission in AUTO,
   each on a fresh ArduCopter from the same take-off (``sim.flights``: home below the path's
   start, a ground start lifted 3 m). Printed: per-corner max errors, path times (first
   waypoint passed to last reached), and whether the goals are met — every corner's max error
   at most 60 % of AUTO's, and the path time at most AUTO's. The default paths are the goal's
   three: paper-abc, and the two extremes of corner sharpness, zigzag-sharp (28° hairpins) and
   gentle-turns (163-169°), both level or nearly so (on a steep climb the path time compares
   speed semantics: AUTO's WPNAV_SPEED is horizontal).
2. Joins: the ground station takes off and flies to a point 1 m, 5 m and 20 m off paper-abc
   (beside its start), hovers and hands over in GUIDED; the service must join the path and
   complete it without a failsafe.

Skipped (one line, exit 0) when ARDUCOPTER_BIN is unset. Every flight is bounded in wall time.

Run: ``.venv/bin/python bench/bench_ardupilot.py [--paths a,b] [--speeds 0.2,0.5]
[--speedup 10] [--no-joins] [--profile ardupilot|builtin] [--set name=value ...]
[--physics hexa|fplir]``
(``--profile builtin`` flies the profile tuned on fplir-sitl, as before tuning; ``--set``
overrides one profile value of ``improved``, for tuning).
"""

from __future__ import annotations

import argparse
import asyncio
import math
import sys
import time
from dataclasses import replace
from typing import Any

from fplir_companion.errors import FplirError
from fplir_companion.files.config import CompanionConfig
from fplir_companion.files.pathfile import config_dir
from fplir_companion.files.pathimport import load_any_path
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

#: The goals: each corner's max error at most this fraction of AUTO's; path time at most AUTO's.
CORNER_RATIO_GOAL = 0.6
DEFAULT_PATHS = ("paper-abc", "zigzag-sharp", "gentle-turns")
JOIN_OFFSETS_M = (1.0, 5.0, 20.0)


def _config() -> CompanionConfig:
    cfg = CompanionConfig()
    return replace(cfg, zenoh=replace(cfg.zenoh, enabled=False))


def _params(speed_m_s: float, overrides: dict[str, Any], profile: Autopilot) -> GuidanceParams:
    p = for_vehicle(method_params("improved", speed_m_s), autopilot=profile)
    return replace(p, **overrides) if overrides else p


def _corners(run: Run) -> list[float | None]:
    return [c.max_error_m for c in run.metrics.corners]


def _cm(x: float | None) -> str:
    return "  -" if x is None else f"{100.0 * x:4.1f}"


def _s(x: float | None) -> str:
    return "-" if x is None else f"{x:.1f}"


def compare_one(
    path: WaypointPath,
    speed_m_s: float,
    sitl: ArduPilotSitl,
    overrides: dict[str, Any],
    profile: Autopilot = "ardupilot",
) -> tuple[bool, str]:
    """Fly improved and AUTO on ``path``; whether both goals are met, and the printed lines."""
    params = _params(speed_m_s, overrides, profile)
    report = asyncio.run(fly_in_ardupilot(_config(), path, params, sitl))
    imp = report_to_run(report, path, params, "ardupilot")
    auto = asyncio.run(fly_auto_in_ardupilot(path, speed_m_s, sitl))
    ci, ca = _corners(imp), _corners(auto)
    ratios = [
        None if i is None or a is None or a <= 0.0 else i / a for i, a in zip(ci, ca, strict=True)
    ]
    corners_ok = all(r is not None and r <= CORNER_RATIO_GOAL for r in ratios)
    ti, ta = path_time_s(imp), path_time_s(auto)
    time_ok = ti is not None and ta is not None and ti <= ta
    flown_ok = imp.metrics.completed and auto.metrics.completed and not report.failsafes
    ok = corners_ok and time_ok and flown_ok
    lines = [
        f"{path.name:<14} {speed_m_s:4.2f}  improved corners cm {' '.join(_cm(x) for x in ci)}"
        f"   path {_s(ti):>6} s",
        f"{'':<14} {'':4}  auto     corners cm {' '.join(_cm(x) for x in ca)}"
        f"   path {_s(ta):>6} s",
        f"{'':<14} {'':4}  ratio              "
        + " ".join("   -" if r is None else f"{r:4.2f}" for r in ratios)
        + f"   corners ≤ {CORNER_RATIO_GOAL:.0%}: {'met' if corners_ok else 'NOT met'}, "
        f"time ≤ AUTO: {'met' if time_ok else 'NOT met'}"
        + ("" if flown_ok else f"  (completed: improved {imp.metrics.completed}, auto "
           f"{auto.metrics.completed}; failsafes {report.failsafes or 'none'})"),
    ]  # fmt: skip
    return ok, "\n".join(lines)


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


def join_one(path: WaypointPath, offset_m: float, speed_m_s: float, sitl: ArduPilotSitl) -> str:
    """Hand over ``offset_m`` off the path; one printed line."""
    q = handover_point(path, offset_m)
    params = _params(speed_m_s, {}, "ardupilot")
    report = asyncio.run(fly_in_ardupilot(_config(), path, params, sitl, handover_ned_m=q))
    run = report_to_run(report, path, params, "ardupilot")
    d0 = run.errors_m[0] if run.errors_m else math.nan
    t_on = first_on_path_s(run)
    join_s = None if t_on is None or not run.times_s else t_on - run.times_s[0]
    after = [
        e for t, e in zip(run.times_s, run.errors_m, strict=True) if t_on is not None and t >= t_on
    ]
    ok = run.metrics.completed and not report.failsafes
    return (
        f"join {offset_m:4.0f} m at {speed_m_s:.1f} m/s: hand-over {d0:6.2f} m off, joined after "
        f"{_s(join_s)} s, then max error {_cm(max(after) if after else None)} cm, path "
        f"{_s(path_time_s(run))} s; completed {run.metrics.completed}, failsafes "
        f"{', '.join(report.failsafes) or 'none'} -> {'ok' if ok else 'FAILED'}"
    )


def _overrides(items: list[str]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for item in items:
        name, _, text = item.partition("=")
        out[name] = text == "true" if text in ("true", "false") else float(text)
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--paths", default=",".join(DEFAULT_PATHS))
    ap.add_argument("--speeds", default="0.2,0.5")
    ap.add_argument("--speedup", type=float, default=10.0)
    ap.add_argument("--no-joins", action="store_true")
    ap.add_argument(
        "--profile",
        choices=("ardupilot", "builtin"),
        default="ardupilot",
        help="vehicle profile of improved (builtin: the one tuned on fplir-sitl, for comparison)",
    )
    ap.add_argument("--set", action="append", default=[], metavar="NAME=VALUE")
    ap.add_argument(
        "--physics",
        choices=ARDUPILOT_PHYSICS,
        default="hexa",
        help="what ArduCopter flies: hexa, its built-in hexarotor (default), or fplir, the FPLIR "
        "model (fplir-sitl --autopilot ardupilot)",
    )
    args = ap.parse_args()
    try:
        found = arducopter_from_env()
    except FplirError as exc:
        print(f"bench_ardupilot: {exc}", file=sys.stderr)
        return 2
    if found is None:
        print(f"bench_ardupilot: skipped ({ARDUCOPTER_BIN_ENV} is not set)")
        return 0
    binary, defaults = found
    sitl = ArduPilotSitl(binary, tuple(defaults), speedup=args.speedup, physics=args.physics)
    overrides = _overrides(args.set)
    t0 = time.monotonic()
    print(
        f"improved ({args.profile} profile{', ' + str(overrides) if overrides else ''}) vs AUTO on "
        f"ArduCopter SITL ({args.physics} physics) at --speedup {args.speedup:g}; goals: every corner ≤ "
        f"{CORNER_RATIO_GOAL:.0%} of AUTO's, path time ≤ AUTO's",
        flush=True,
    )
    met = 0
    total = 0
    for name in args.paths.split(","):
        path = ardupilot_path(load_any_path(config_dir() / "paths" / f"{name}.toml"))
        for speed in (float(v) for v in args.speeds.split(",")):
            ok, text = compare_one(path, speed, sitl, overrides, args.profile)
            met += ok
            total += 1
            print(text, flush=True)
    print(f"goals met on {met} of {total} path/speed pairs", flush=True)
    if not args.no_joins:
        paper = ardupilot_path(load_any_path(config_dir() / "paths" / "paper-abc.toml"))
        for speed in (float(v) for v in args.speeds.split(",")):
            for offset in JOIN_OFFSETS_M:
                print(join_one(paper, offset, speed, sitl), flush=True)
    print(f"wall time {time.monotonic() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
