"""``demo --vehicles N``: the fleet of ``sim.fleet`` flown from the command line, and its table."""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import signal
import time
from typing import Any

from fplir_companion.cli.format import fmt, format_fleet_table
from fplir_companion.files.config import CompanionConfig
from fplir_companion.guidance.params import GuidanceParams
from fplir_companion.guidance.path import WaypointPath
from fplir_companion.sim.fleet import MIN_SETPOINT_RATE_HZ, fleet_ok, free_tcp_endpoint, run_fleet


def add_fleet_args(parser: argparse.ArgumentParser) -> None:
    """``--vehicles N`` and ``--router ENDPOINT`` for ``demo``."""
    parser.add_argument(
        "--vehicles",
        type=int,
        default=1,
        metavar="N",
        help="fly N SITL vehicles at once through a zenoh router (default 1)",
    )
    parser.add_argument(
        "--router",
        metavar="ENDPOINT",
        help="with --vehicles: where the zenoh router listens (default tcp/127.0.0.1:<free>)",
    )


def cmd_fleet_demo(
    args: argparse.Namespace, cfg: CompanionConfig, path: WaypointPath, params: GuidanceParams
) -> int:
    """``demo --vehicles N``: fly the fleet, print a table per vehicle and the setpoint rates.

    Reads ``args.vehicles``, ``args.speedup``, ``args.json`` and (optionally) ``args.router``.
    With ``--json`` the last stdout line is ``{"speedup", "router", "wall_s", "vehicles":
    [row...]}``. Exit 0 only if every vehicle completed with no failsafe.
    """
    as_json = bool(getattr(args, "json", False))
    endpoint = getattr(args, "router", None) or free_tcp_endpoint()

    def progress(line: str) -> None:
        if not as_json:
            print(line, flush=True)

    async def main() -> list[dict[str, Any]]:
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, stop.set)
        try:
            return await run_fleet(
                cfg,
                path,
                params,
                vehicles=args.vehicles,
                speedup=args.speedup,
                router_endpoint=endpoint,
                progress=progress,
                stop=stop,
            )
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
    rows = asyncio.run(main())
    wall_s = time.monotonic() - t0
    print(format_fleet_table(rows))
    rates = [r["setpoint_rate_hz"] for r in rows]
    print(
        "setpoint rates (Hz of vehicle time): "
        + ", ".join(f"{r['vehicle_id']} {fmt(r['setpoint_rate_hz'], 1)}" for r in rows)
        + f"; speed-up {args.speedup:g}, wall {wall_s:.1f} s"
    )
    if any(x is None or x < MIN_SETPOINT_RATE_HZ for x in rates):
        print(f"warning: a vehicle kept less than {MIN_SETPOINT_RATE_HZ:g} Hz of setpoints")
    if as_json:
        print(
            json.dumps(
                {
                    "speedup": args.speedup,
                    "router": endpoint,
                    "wall_s": round(wall_s, 2),
                    "vehicles": rows,
                }
            )
        )
    return 0 if fleet_ok(rows) else 1
