"""The work cycle's goals on both autopilots, side by side (printed, never asserted).

For each autopilot (the built-in SITL's, and the real ArduCopter SITL flying the same FPLIR
physics and line: ``fplir-sitl --autopilot ardupilot``), each mission (two-spans, and a
geometry nothing else flies, ``bench/data/diagonal-cycle.toml``: one sloped span running
north-east) and each air (still; 5 m/s along the line; 5 m/s across it), one cycle flown as
``demo --mission --lockstep`` flies it, and printed against the goals:

- every leg completed, no collision;
- touchdown ≤ 5 cm lateral and ≤ 3° of yaw; lift-off drift ≤ 5 cm; the lift-off's hover
  height reached within 10 cm (the CG's height when the next step starts);
- walking within 1 cm/s of the commanded speed: the wheels' mean speed along the conductor over
  the middle half of each walk, from the CG's positions (the ends accelerate and slow down);
- clearance ≥ ``safety.min_clearance_m`` to every conductor while flying (the line phases,
  landing on one conductor and lifting off it, are the landing's and lift-off's goals).

Then the walk nobody stops, on each autopilot: ``run --mission`` on the short cycle, SIGKILLed
1 s of vehicle time into its walk (at 0.5 m/s); the distance the robot walks after the kill
(goal ≤ 0.25 m) and when it stands (horizontal speed under 1 cm/s), seen by a ground station.

ArduCopter's rows need ARDUCOPTER_BIN (and ARDUPILOT_DEFAULTS); without it only the built-in
autopilot's are flown. Each flight is bounded in wall time.

Run: ``.venv/bin/python bench/bench_cycle_autopilots.py [--autopilots builtin,ardupilot]
[--missions two-spans,diagonal] [--airs still,along,across] [--no-kill] [--speedup 10]``
"""

from __future__ import annotations

import argparse
import asyncio
import math
import os
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from fplir_companion.errors import FplirError
from fplir_companion.files.config import load_config
from fplir_companion.files.pathfile import config_dir
from fplir_companion.guidance.conductors import Conductor, arc_length_at
from fplir_companion.mavlink.groundstation import GroundStation
from fplir_companion.mission.cycle import CycleParams
from fplir_companion.mission.plan import PlannedLanding, PlannedLiftOff, PlannedWalk
from fplir_companion.service.contracts import CycleReport
from fplir_companion.service.planning import plan_mission_file
from fplir_companion.sim.ardupilot_binary import arducopter_from_env
from fplir_companion.sim.flights import fly_cycle_in_sitl, start_sim

ROOT = Path(__file__).resolve().parents[1]
MISSIONS = {
    "two-spans": ROOT / "config" / "missions" / "two-spans.toml",
    "diagonal": ROOT / "bench" / "data" / "diagonal-cycle.toml",
}
SHORT = ROOT / "tests" / "integration" / "data" / "short-cycle.toml"
WIND_M_S = 5.0
#: The goals.
TOUCHDOWN_M, YAW_DEG, DRIFT_M, HOVER_M, WALK_M_S, KILL_WALK_M = 0.05, 3.0, 0.05, 0.10, 0.01, 0.25
#: The kill: this long into the walk (vehicle time), then watched this long (s).
KILL_AFTER_S, WATCH_S = 1.0, 3.0
#: The wheels' contact point above the CG (m; ``mission.cycle.CycleParams.wheel_offset_m``).
WHEEL_OFFSET_M = CycleParams().wheel_offset_m
#: The robot stands once its CG moves less than this (m) in ``STILL_S`` of vehicle time (from
#: positions: an EKF's velocity reads a few cm/s at rest).
STILL_M, STILL_S = 0.005, 0.5
#: The path service's phases of a flown path (``mission.logic.Phase``).
FLYING = frozenset({"JOIN", "FOLLOW"})


@dataclass
class Recorder:
    """A telemetry sink that keeps the state samples (vehicle time, position, velocity, phase)."""

    states: list[dict[str, Any]] = field(default_factory=list)

    def publish_state(self, payload: dict[str, Any]) -> None:
        self.states.append(payload)

    def publish_guidance(self, payload: dict[str, Any]) -> None:
        del payload

    def publish_event(self, payload: dict[str, Any]) -> None:
        del payload

    def set_status(self, status: dict[str, Any]) -> None:
        del status

    def set_plan(self, plan: dict[str, Any]) -> None:
        del plan

    def set_command_handler(self, handler: Callable[[Any], None] | None) -> None:
        del handler


def _air(name: str, heading_rad: float) -> tuple[float, float, float]:
    """Still, or 5 m/s along or across a line of ``heading_rad``."""
    if name == "still":
        return (0.0, 0.0, 0.0)
    h = heading_rad if name == "along" else heading_rad + math.pi / 2.0
    return (WIND_M_S * math.cos(h), WIND_M_S * math.sin(h), 0.0)


def _segments(states: list[dict[str, Any]], phase: str) -> list[list[dict[str, Any]]]:
    """The runs of consecutive samples in ``phase``."""
    out: list[list[dict[str, Any]]] = []
    prev = None
    for s in states:
        if s["phase"] == phase:
            if prev != phase:
                out.append([])
            out[-1].append(s)
        prev = s["phase"]
    return out


def _arc_m(c: Conductor, pos_ned_m: list[float], guess_m: float) -> float:
    """Arc length along ``c`` of the wheels above the CG at ``pos_ned_m`` (Newton steps on
    ``point_along``, as the cycle measures its walk)."""
    wheel = (pos_ned_m[0], pos_ned_m[1], pos_ned_m[2] - WHEEL_OFFSET_M)
    return arc_length_at(c, wheel, guess_m, steps=4)


def _walk_speed_errors(
    states: list[dict[str, Any]], walks: list[PlannedWalk], conductors: dict[str, Conductor]
) -> list[float]:
    """Per walk: |the wheels' mean speed along the conductor over the middle half of the walk
    - the commanded speed| (m/s), from the CG's positions (an EKF's velocity reads a few cm/s
    off at rest; its positions drift far less in seconds), the wheels above them."""
    errs = []
    for seg, w in zip(_segments(states, "WALK"), walks, strict=False):
        n = len(seg)
        mid = seg[n // 4 : max(n // 4 + 2, 3 * n // 4)]
        dt = mid[-1]["t_s"] - mid[0]["t_s"] if len(mid) >= 2 else 0.0
        if dt <= 0.0:
            errs.append(math.inf)
            continue
        c = conductors[w.conductor]
        a0 = _arc_m(c, mid[0]["pos_ned_m"], w.from_m)
        a1 = _arc_m(c, mid[-1]["pos_ned_m"], w.to_m)
        errs.append(abs(abs(a1 - a0) / dt - w.speed_m_s))
    return errs


def _hover_errors(states: list[dict[str, Any]], lifts: list[PlannedLiftOff]) -> list[float]:
    """Per lift-off: |the CG's height where the phase ends - the planned hover height| (the
    first sample after it, or its last when the cycle ends there)."""
    ends = []
    for i, s in enumerate(states):
        if s["phase"] != "LIFT_OFF":
            continue
        if i + 1 == len(states) or states[i + 1]["phase"] != "LIFT_OFF":
            after = states[i + 1] if i + 1 < len(states) else s
            ends.append(after["pos_ned_m"][2])
    return [abs(z - lift.to_ned_m[2]) for z, lift in zip(ends, lifts, strict=False)]


def _min_clearance_m(states: list[dict[str, Any]], conductors: list[Conductor]) -> float:
    """The least distance of the CG to any conductor while a path is flown (JOIN, FOLLOW:
    the line phases, landing on a conductor and lifting off it, have their own goals)."""
    flying = [s for s in states if s["phase"] in FLYING and s["armed"]]
    if not flying or not conductors:
        return math.inf
    return min(c.distance_m(tuple(s["pos_ned_m"])) for s in flying for c in conductors)


def fly_row(autopilot: str, mission_name: str, air: str, speedup: float) -> str:
    cfg = load_config(config_dir() / "companion.toml")
    cfg = replace(cfg, zenoh=replace(cfg.zenoh, enabled=False))
    path = MISSIONS[mission_name]
    mission, plan = plan_mission_file(cfg, path)
    conductors = list(mission.obstacles.conductors)
    heading = next(s.heading_rad for s in plan if isinstance(s, PlannedLanding))
    wind = _air(air, heading)
    rec = Recorder()
    t0 = time.monotonic()
    try:
        report: CycleReport = asyncio.run(
            fly_cycle_in_sitl(
                cfg,
                plan,
                (*mission.obstacles.conductors, *mission.obstacles.towers),
                path.parent / mission.conductors_file,
                mission.start_ned_m,
                speedup=speedup,
                telemetry=rec,
                wind_ned_m_s=wind,
                lockstep=True,
                autopilot=autopilot,
            )
        )
    except FplirError as exc:
        return f"| {autopilot} | {mission_name} | {air} | did not fly: {exc} |"
    wall = time.monotonic() - t0
    res = {(r.key, r.name): r.value for r in report.results}
    lat = [v for (_, n), v in res.items() if n == "lateral_error_m"]
    yaw = [v for (_, n), v in res.items() if n == "yaw_error_deg"]
    drift = [v for (_, n), v in res.items() if n == "lift_off_drift_m"]
    walk = _walk_speed_errors(
        rec.states,
        [s for s in plan if isinstance(s, PlannedWalk)],
        {c.name: c for c in conductors},
    )
    hover = _hover_errors(rec.states, [s for s in plan if isinstance(s, PlannedLiftOff)])
    clear = _min_clearance_m(rec.states, conductors)
    met = (
        report.completed
        and not report.collision
        and all(v <= TOUCHDOWN_M for v in lat)
        and all(v <= YAW_DEG for v in yaw)
        and all(v <= DRIFT_M for v in drift)
        and all(v <= HOVER_M for v in hover)
        and all(v <= WALK_M_S for v in walk)
        and clear >= cfg.safety.min_clearance_m
    )

    def worst(xs: list[float], scale: float, fmt: str) -> str:
        return format(max(xs) * scale, fmt) if xs else "-"

    return (
        f"| {autopilot} | {mission_name} | {air} | {'yes' if report.completed else 'NO'} "
        f"| {worst(lat, 100, '.1f')} | {worst(yaw, 1, '.2f')} | {worst(walk, 100, '.2f')} "
        f"| {worst(drift, 100, '.1f')} | {worst(hover, 100, '.1f')} | {clear:.2f} "
        f"| {report.collision or 'none'} | {'PASS' if met else 'FAIL'} | {wall:.0f} |"
    )


def kill_mid_walk(autopilot: str, speedup: float) -> str:
    """``run --mission`` on the short cycle, SIGKILLed 1 s into its walk: how far the robot
    walks after it, and when it stands (vehicle time after the kill)."""
    cfg = load_config(config_dir() / "companion.toml")
    mission, _ = plan_mission_file(cfg, SHORT)
    sitl = asyncio.run(
        start_sim(
            cfg,
            autopilot,
            speedup,
            mission.start_ned_m,
            conductors=SHORT.parent / mission.conductors_file,
            serve_tcp=True,
        )
    )
    proc: subprocess.Popen[bytes] | None = None
    gs: GroundStation | None = None
    try:
        with tempfile.TemporaryDirectory() as tmp:
            cfg_file = Path(tmp) / "companion.toml"
            cfg_file.write_text(
                f'[mavlink]\nconnection = "{sitl.service_url}"\n'
                "[mission]\nauto_start = true\n[zenoh]\nenabled = false\n",
                encoding="utf-8",
            )
            gs = GroundStation(sitl.tcp_url)
            gs.request_streams({32: 20.0})
            proc = subprocess.Popen(
                [
                    *(sys.executable, "-m", "fplir_companion", "run"),
                    *("--config", str(cfg_file), "--mission", str(SHORT)),
                ],
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
                env=dict(os.environ, STATE_DIRECTORY=tmp),
            )
            deadline = time.monotonic() + 600.0
            walking = None
            while time.monotonic() < deadline:
                m = gs.recv("LOCAL_POSITION_NED", 5.0)
                if m is None:
                    continue
                # Walking: on the wire (high up, barely climbing) and moving along it.
                if m.z < -5.0 and abs(m.vz) < 0.05 and math.hypot(m.vx, m.vy) > 0.45:
                    walking = m
                    break
            if walking is None:
                return f"| {autopilot} | the walk never started |"
            at_kill = walking
            while at_kill.time_boot_ms - walking.time_boot_ms < KILL_AFTER_S * 1000:
                got = gs.recv("LOCAL_POSITION_NED", 5.0)
                at_kill = got if got is not None else at_kill
            proc.send_signal(signal.SIGKILL)
            proc.wait(10.0)
            after = [at_kill]
            while after[-1].time_boot_ms - at_kill.time_boot_ms < WATCH_S * 1000:
                got = gs.recv("LOCAL_POSITION_NED", 5.0)
                if got is None:
                    break
                after.append(got)
            last = after[-1]
            stood_s = math.nan
            for i, m in enumerate(after):
                later = [x for x in after[i:] if x.time_boot_ms - m.time_boot_ms <= STILL_S * 1000]
                if later[-1].time_boot_ms - m.time_boot_ms >= STILL_S * 1000 - 60 and all(
                    math.hypot(x.x - m.x, x.y - m.y) < STILL_M for x in later
                ):
                    stood_s = (m.time_boot_ms - at_kill.time_boot_ms) / 1000.0
                    break
            # From the last position before the kill: up to one period (50 ms) of walking
            # before it counts too.
            walked = math.hypot(last.x - at_kill.x, last.y - at_kill.y)
            ok = walked <= KILL_WALK_M and not math.isnan(stood_s)
            return (
                f"| {autopilot} | {math.hypot(at_kill.vx, at_kill.vy):.3f} | {walked:.3f} "
                f"| {stood_s:.2f} | {'PASS' if ok else 'FAIL'} |"
            )
    finally:
        if proc is not None and proc.poll() is None:
            proc.kill()
            proc.wait(10.0)
        if gs is not None:
            gs.close()
        sitl.stop()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--autopilots", default="builtin,ardupilot")
    ap.add_argument("--missions", default="two-spans,diagonal")
    ap.add_argument("--airs", default="still,along,across")
    ap.add_argument("--speedup", type=float, default=10.0)
    ap.add_argument("--no-kill", action="store_true", help="no service killed mid-walk")
    ap.add_argument("--kill-only", action="store_true", help="only the service killed mid-walk")
    args = ap.parse_args()
    autopilots = args.autopilots.split(",")
    if "ardupilot" in autopilots and arducopter_from_env() is None:
        print("ARDUCOPTER_BIN is not set: ArduCopter's rows skipped")
        autopilots = [a for a in autopilots if a != "ardupilot"]
    if not args.kill_only:
        print_cycles(autopilots, args)
    if not args.no_kill:
        print()
        print("| autopilot | walking at kill m/s | walked after kill m | stands after s | goal |")
        print("|---|---|---|---|---|")
        for a in autopilots:
            print(kill_mid_walk(a, 2.0), flush=True)
        print(f"goal: walked <= {KILL_WALK_M:g} m after the kill, standing still")
    return 0


def print_cycles(autopilots: list[str], args: argparse.Namespace) -> None:
    print(
        "| autopilot | mission | air | completed | touchdown cm | yaw ° | walk speed err cm/s "
        "| lift-off drift cm | hover height err cm | min clearance m | collision | goals | wall s |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for a in autopilots:
        for mname in args.missions.split(","):
            for air in args.airs.split(","):
                print(fly_row(a, mname, air, args.speedup), flush=True)
    print(
        f"goals: touchdown <= {TOUCHDOWN_M * 100:g} cm, yaw <= {YAW_DEG:g}°, walk within "
        f"{WALK_M_S * 100:g} cm/s, drift <= {DRIFT_M * 100:g} cm, hover within "
        f"{HOVER_M * 100:g} cm, clearance >= safety.min_clearance_m, no collision"
    )


if __name__ == "__main__":
    sys.exit(main())
