"""``demo --vehicles N``: the fleet of ``sim.fleet`` flown from the command line, and its table."""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import signal
import time
from typing import Any

from fplir_companion.cli.argtypes import whole_number
from fplir_companion.cli.format import fmt, format_fleet_table
from fplir_companion.files.config import CompanionConfig
from fplir_companion.guidance.params import GuidanceParams
from fplir_companion.guidance.path import WaypointPath

#: Most vehicles of a fleet: one MAVLink sysid each.
MAX_VEHICLES = 255


vehicle_count = whole_number(1, MAX_VEHICLES, "one MAVLink sysid each")
"""An argparse ``type`` for ``--vehicles``: a whole number 1..255."""


def add_fleet_args(parser: argparse.ArgumentParser) -> None:
    """``--vehicles N`` and ``--router ENDPOINT`` for ``demo``."""
    parser.add_argument(
        "--vehicles",
        type=vehicle_count,
        default=1,
        metavar="N",
        help="fly N SITL vehicles at once through a zenoh router (1..255, default 1)",
    )
    parser.add_argument(
        "--router",
        metavar="ENDPOINT",
        help="with --vehicles: where the zenoh router listens (default tcp/127.0.0.1:<free>)",
    )


def cmd_fleet_demo(
    args: argparse.Namespace, cfg: CompanionConfig, path: WaypointPath, params: GuidanceParams
) -> int:
    """``demo --vehicles N``: fly the fleet, print a table per vehicle, the setpoint rates and
    the verdict.

    Reads ``args.vehicles``, ``args.speedup``, ``args.json`` and (optionally) ``args.router``.
    Exit 0 only if every vehicle completed with no failsafe, kept at least
    ``MIN_SETPOINT_RATE_HZ`` of setpoints and paused guidance for at most ``MAX_STEP_GAP_S``
    (vehicle time, ``sim.fleet.vehicle_problems``); otherwise exit 1, with one line per failed
    vehicle (``fplir3: setpoint rate 8.2 Hz below 10 Hz; longest gap 1.85 s above 0.5 s``).
    With ``--json`` the last stdout line is ``{"speedup", "router", "wall_s", "ok",
    "failures", "vehicles": [row...]}``, each row with its ``problems``.
    """
    # Imported here: every command builds the parser with ``add_fleet_args``, and ``run`` (the
    # service on the robot) must not load the simulators.
    from fplir_companion.cli.progress import FlightProgress, console_for, path_plan
    from fplir_companion.sim.fleet import (
        MAX_STEP_GAP_S,
        MIN_SETPOINT_RATE_HZ,
        fleet_failures,
        free_tcp_endpoint,
        run_fleet,
        vehicle_problems,
    )

    as_json = bool(getattr(args, "json", False))
    endpoint = getattr(args, "router", None) or free_tcp_endpoint()

    shown = FlightProgress(
        path.name, lambda: path_plan(path, params), args.speedup, console_for(as_json)
    )

    async def main() -> list[dict[str, Any]]:
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, stop.set)
        try:
            with shown:
                rows = await run_fleet(
                    cfg,
                    path,
                    params,
                    vehicles=args.vehicles,
                    speedup=args.speedup,
                    router_endpoint=endpoint,
                    progress=shown.line,
                    stop=stop,
                )
                shown.finish(all(r["completed"] for r in rows))
            return rows
        finally:
            for sig in (signal.SIGINT, signal.SIGTERM):
                with contextlib.suppress(ValueError, RuntimeError):
                    loop.remove_signal_handler(sig)

    print(
        f"fleet: {args.vehicles} vehicles on {path.name}, zenoh router {endpoint} "
        f"(fplir-companion watch --connect {endpoint})",
        flush=True,
    )
    t0 = time.monotonic()
    flown = asyncio.run(main())
    wall_s = time.monotonic() - t0
    rows = [{**r, "problems": vehicle_problems(r)} for r in flown]
    failures = fleet_failures(rows)
    print(format_fleet_table(rows))
    print(
        "setpoint rates (Hz of vehicle time): "
        + ", ".join(f"{r['vehicle_id']} {fmt(r['setpoint_rate_hz'], 1)}" for r in rows)
        + f"; speed-up {args.speedup:g}, wall {wall_s:.1f} s"
    )
    if failures or not rows:
        print(f"fleet FAILED: {len(failures)} of {len(rows)} vehicles")
        for line in failures:
            print(line)
    else:
        print(
            f"fleet ok: {len(rows)} vehicles completed with no failsafe, setpoints at least "
            f"{MIN_SETPOINT_RATE_HZ:g} Hz, guidance gaps at most {MAX_STEP_GAP_S:g} s "
            "(vehicle time)"
        )
    ok = bool(rows) and not failures
    if as_json:
        print(
            json.dumps(
                {
                    "speedup": args.speedup,
                    "router": endpoint,
                    "wall_s": round(wall_s, 2),
                    "ok": ok,
                    "failures": failures,
                    "vehicles": rows,
                }
            )
        )
    return 0 if ok else 1
