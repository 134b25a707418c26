"""Benchmark: our built-in autopilot against ArduCopter, both flying the same FPLIR physics
(printed, never asserted).

The two columns are ``fplir-sitl`` (its built-in ArduCopter-like autopilot) and
``fplir-sitl --autopilot ardupilot`` (the real ArduCopter SITL firmware flying the same 6-DOF
model over its JSON interface), so every difference is the autopilot's. Measured:

1. **Hover.** GUIDED take-off to 3 m in still air (``bench_response.Flight.take_off``), then
   SETTLE_S of vehicle time, then HOVER_S: the band of altitude (LOCAL_POSITION_NED) and of
   roll and pitch (ATTITUDE, 50 Hz) over it.
2. **Velocity step.** A 0.5 m/s north step in GUIDED (velocity + yaw setpoints at 20 Hz of
   vehicle time, ``bench_response``'s flying and ``step_metrics``): dead time (5 %), rise
   10-90 %, overshoot, settling to ±5 %.
3. **paper-abc**, as ``compare --model ardupilot`` flies it (``sim.flights.ardupilot_path``:
   take-off at home, lifted 3 m): ``improved`` by the service in GUIDED (the ``builtin``
   profile on the built-in autopilot, the ``ardupilot`` profile on ArduCopter, as ``compare``
   chooses them) and ArduCopter's own AUTO (the built-in autopilot has no AUTO): per-corner
   max error and path time (``sim.flights.path_time_s``).
4. **Lock-stepped speed**: vehicle seconds per wall second from LOCAL_POSITION_NED's
   time_boot_ms over SPEED_WALL_S of wall time at ``--speedup 1000``, on the ground after
   start-up (ArduCopter paces itself to its physics backend; ours to its own loop).

Skipped (one line, exit 0) when ARDUCOPTER_BIN is unset. Every wait is bounded.

Run: ``ARDUCOPTER_BIN=... .venv/bin/python bench/bench_fplir_ardupilot.py [--speedup 10]
[--speeds 0.2,0.5] [--only hover,paper,speed]``.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import math
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import bench_ardupilot
import bench_response

from fplir_companion.errors import FplirError
from fplir_companion.files.config import CompanionConfig
from fplir_companion.files.pathfile import config_dir
from fplir_companion.files.pathimport import load_any_path
from fplir_companion.mavlink.groundstation import GroundStation
from fplir_companion.service.planning import service_params
from fplir_companion.sim.ardupilot_binary import ARDUCOPTER_BIN_ENV, arducopter_from_env
from fplir_companion.sim.experiments import Run
from fplir_companion.sim.flights import (
    ArduPilotSitl,
    ardupilot_path,
    fly_auto_in_ardupilot,
    fly_in_ardupilot,
    fly_in_sitl,
    path_time_s,
    report_to_run,
    start_fplir_arducopter,
)
from fplir_companion.sim.sitl_process import start_sitl

AUTOPILOTS = ("builtin", "ardupilot")
TAKEOFF_M = 3.0
SETTLE_S = 10.0
HOVER_S = 30.0
STEP_M_S = 0.5
ATTITUDE_HZ = 50.0
SPEED_PROBE_SPEEDUP = 1000.0
SPEED_WALL_S = 8.0
SECTIONS = ("hover", "paper", "speed")


@dataclass
class Column:
    """What one autopilot measured (None: not measured, or not available)."""

    hover: dict[str, tuple[float, float]] = field(default_factory=dict)
    step: dict[str, float] = field(default_factory=dict)
    paper: dict[float, dict[str, tuple[list[float | None], float | None] | None]] = field(
        default_factory=dict
    )
    speed_x: float | None = None


@contextlib.contextmanager
def ground_station(autopilot: str, speedup: float, sitl: ArduPilotSitl) -> Iterator[GroundStation]:
    """A ground station on a fresh ``fplir-sitl`` (``--autopilot`` ``autopilot``), the robot on
    the ground at the origin; the SITL is stopped on every exit path."""
    if autopilot == "builtin":
        builtin = start_sitl(speedup=speedup, serve_tcp=True, start_ned_m=(0.0, 0.0, 0.0))
        try:
            with GroundStation(builtin.tcp_url, heartbeat_timeout_s=15.0) as gs:
                yield gs
        finally:
            builtin.stop()
        return
    ac = start_fplir_arducopter(replace(sitl, speedup=speedup))
    try:
        with GroundStation(ac.gcs_url, heartbeat_timeout_s=60.0) as gs:
            yield gs
    finally:
        ac.stop()


def _band(values: list[float]) -> tuple[float, float]:
    return (min(values), max(values)) if values else (math.nan, math.nan)


def hover_and_step(autopilot: str, speedup: float, sitl: ArduPilotSitl) -> Column:
    """Take off, hover (altitude, roll and pitch bands), then a 0.5 m/s velocity step."""
    col = Column()
    with ground_station(autopilot, speedup, sitl) as gs:
        flight = bench_response.Flight(gs)
        flight.take_off(TAKEOFF_M, wait_ekf=autopilot == "ardupilot")
        gs.request_streams({bench_response.ATTITUDE_ID: ATTITUDE_HZ})
        first = gs.recv("LOCAL_POSITION_NED", 10.0)
        if first is None:
            raise TimeoutError("no LOCAL_POSITION_NED after the take-off")
        start_ms = first.time_boot_ms + round(1000.0 * SETTLE_S)
        end_ms = start_ms + round(1000.0 * HOVER_S)
        alts: list[float] = []
        rolls: list[float] = []
        pitches: list[float] = []
        deadline = time.monotonic() + (SETTLE_S + HOVER_S) / speedup + 60.0
        last_ms = first.time_boot_ms
        while last_ms < end_ms:
            m = gs.recv(("LOCAL_POSITION_NED", "ATTITUDE"), 10.0)
            if m is None or time.monotonic() > deadline:
                raise TimeoutError("the hover did not end in time")
            last_ms = m.time_boot_ms
            if last_ms < start_ms:
                continue
            if m.get_type() == "LOCAL_POSITION_NED":
                alts.append(-m.z)
            else:
                rolls.append(math.degrees(m.roll))
                pitches.append(math.degrees(m.pitch))
        col.hover = {"alt": _band(alts), "roll": _band(rolls), "pitch": _band(pitches)}
        flight.segment(bench_response.SETTLE_S, bench_response.hover())
        trace = flight.segment(10.0, bench_response.constant((STEP_M_S, 0.0, 0.0)))
        col.step = bench_response.step_metrics(trace, STEP_M_S)
    return col


def _config() -> CompanionConfig:
    cfg = CompanionConfig()
    return replace(cfg, zenoh=replace(cfg.zenoh, enabled=False))


def _result(run: Run) -> tuple[list[float | None], float | None]:
    return bench_ardupilot._corners(run), path_time_s(run)


def paper(
    autopilot: str, speed_m_s: float, speedup: float, sitl: ArduPilotSitl
) -> dict[str, tuple[list[float | None], float | None] | None]:
    """paper-abc flown by ``improved`` (GUIDED) and, on ArduCopter, by AUTO."""
    path = ardupilot_path(load_any_path(config_dir() / "paths" / "paper-abc.toml"))
    cfg = _config()
    if autopilot == "builtin":
        params = service_params(cfg, "improved", speed_m_s)
        report = asyncio.run(fly_in_sitl(cfg, path, params, speedup=speedup))
        return {"guided": _result(report_to_run(report, path, params)), "auto": None}
    fplir = replace(sitl, speedup=speedup)
    params = bench_ardupilot._params(speed_m_s, {}, "ardupilot")
    report = asyncio.run(fly_in_ardupilot(cfg, path, params, fplir))
    guided = _result(report_to_run(report, path, params, "ardupilot"))
    auto = _result(asyncio.run(fly_auto_in_ardupilot(path, speed_m_s, fplir)))
    return {"guided": guided, "auto": auto}


def lockstep_speed(autopilot: str, sitl: ArduPilotSitl) -> float:
    """Vehicle s per wall s at ``--speedup`` SPEED_PROBE_SPEEDUP, on the ground."""
    with ground_station(autopilot, SPEED_PROBE_SPEEDUP, sitl) as gs:
        gs.request_streams({bench_response.LOCAL_POSITION_NED_ID: 10.0})
        m0 = gs.recv("LOCAL_POSITION_NED", 30.0)
        if m0 is None:
            raise TimeoutError("no LOCAL_POSITION_NED")
        w0 = time.monotonic()
        m = m0
        while time.monotonic() - w0 < SPEED_WALL_S:
            got = gs.recv("LOCAL_POSITION_NED", 10.0)
            if got is None:
                raise TimeoutError("LOCAL_POSITION_NED stopped")
            m = got
        return (m.time_boot_ms - m0.time_boot_ms) / 1000.0 / (time.monotonic() - w0)


def _f(x: float | None, digits: int = 2) -> str:
    if x is None or math.isnan(x):
        return "-"
    return f"{round(x, digits) + 0.0:.{digits}f}"  # + 0.0: no "-0.00"


def print_table(cols: dict[str, Column], speeds: list[float], speedup: float) -> None:
    names = {
        "builtin": f"builtin (fplir-sitl, x{speedup:g})",
        "ardupilot": f"ArduCopter (--autopilot ardupilot, x{speedup:g})",
    }
    print("| measure | " + " | ".join(names[a] for a in cols) + " |")
    print("|---|" + "---|" * len(cols))

    def row(label: str, cells: list[str]) -> None:
        print(f"| {label} | " + " | ".join(cells) + " |")

    def band(c: Column, key: str, scale: float, digits: int, unit: str) -> str:
        if key not in c.hover:
            return "-"
        lo, hi = c.hover[key]
        return f"{_f(scale * lo, digits)} to {_f(scale * hi, digits)} {unit}"

    hover = f"hover {SETTLE_S:g}-{SETTLE_S + HOVER_S:g} s after reaching {TAKEOFF_M:g} m"
    row(f"{hover}: altitude", [band(c, "alt", 1.0, 3, "m") for c in cols.values()])
    row(f"{hover}: roll", [band(c, "roll", 1.0, 2, "°") for c in cols.values()])
    row(f"{hover}: pitch", [band(c, "pitch", 1.0, 2, "°") for c in cols.values()])
    for key, label, unit in (
        ("dead", "dead time (5 %)", "s"),
        ("rise", "rise 10-90 %", "s"),
        ("overshoot", "overshoot", "%"),
        ("settle", "settling ±5 %", "s"),
    ):
        cells = [f"{_f(c.step.get(key))} {unit}" if c.step else "-" for c in cols.values()]
        row(f"{STEP_M_S:g} m/s GUIDED step: {label}", cells)
    for v in speeds:
        for mode in ("guided", "auto"):
            cells = []
            for c in cols.values():
                got = c.paper.get(v, {}).get(mode)
                if got is None:
                    cells.append("-")
                    continue
                corners, t = got
                cm = " / ".join(bench_ardupilot._cm(x).strip() for x in corners)
                cells.append(f"{cm} cm, {_f(t, 1)} s")
            what = "improved (GUIDED)" if mode == "guided" else "AUTO"
            row(f"paper-abc {v:g} m/s, {what}: corners, path time", cells)
    row(
        f"lock-stepped speed (vehicle s / wall s, --speedup {SPEED_PROBE_SPEEDUP:g})",
        [f"{_f(c.speed_x, 1)} ×" for c in cols.values()],
    )


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--speedup", type=float, default=10.0)
    ap.add_argument("--speeds", default="0.2,0.5", help="paper-abc speeds, m/s")
    ap.add_argument("--only", default=",".join(SECTIONS), help="hover,paper,speed")
    args = ap.parse_args(argv)
    try:
        found = arducopter_from_env()
    except FplirError as exc:
        print(f"bench_fplir_ardupilot: {exc}", file=sys.stderr)
        return 2
    if found is None:
        print(f"bench_fplir_ardupilot: skipped ({ARDUCOPTER_BIN_ENV} is not set)")
        return 0
    binary, defaults = found
    sitl = ArduPilotSitl(binary, tuple(defaults), speedup=args.speedup, physics="fplir")
    sections = set(args.only.split(","))
    speeds = [float(v) for v in args.speeds.split(",")] if "paper" in sections else []
    cols = {a: Column() for a in AUTOPILOTS}
    t0 = time.monotonic()
    for a in AUTOPILOTS:
        if "hover" in sections:
            got = hover_and_step(a, args.speedup, sitl)
            cols[a].hover, cols[a].step = got.hover, got.step
            print(f"{a}: hover {got.hover}, step {got.step}", file=sys.stderr, flush=True)
        for v in speeds:
            cols[a].paper[v] = paper(a, v, args.speedup, sitl)
            print(f"{a}: paper-abc {v:g} m/s {cols[a].paper[v]}", file=sys.stderr, flush=True)
        if "speed" in sections:
            cols[a].speed_x = lockstep_speed(a, sitl)
            print(f"{a}: {cols[a].speed_x:.1f} x", file=sys.stderr, flush=True)
    print_table(cols, speeds, args.speedup)
    print(f"wall time {time.monotonic() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
