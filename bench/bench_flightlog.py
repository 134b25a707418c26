"""Benchmark: what the onboard flight log costs the service (printed, never asserted).

1. The caller's side: the time of one ``publish_state`` (the service's thread only stamps and
   queues the message).
2. The event loop beside the log's writer thread: an asyncio loop waking every 2 ms, as the
   control task waits on the link, measured for how late it wakes (p99, max) while a producer
   publishes state and guidance at ``--rate-hz`` pairs per second, without the log and with it
   (MCAP through foxglove-sdk, whose compression of a chunk holds the interpreter lock). The
   two figures side by side: on a shared machine the max is mostly the machine's.

Run: ``.venv/bin/python bench/bench_flightlog.py [--rate-hz 200] [--seconds 5]``
"""

from __future__ import annotations

import argparse
import asyncio
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

from fplir_companion.telemetry.flightlog import FlightLog, LogOptions

STATE: dict[str, Any] = {
    "t_s": 0.0,
    "pos_ned_m": [1.0, 2.0, -3.0],
    "vel_ned_m_s": [0.2, 0.0, 0.0],
    "attitude_rad": [0.0, 0.01, 0.5],
    "mode": "GUIDED",
    "armed": True,
    "phase": "FOLLOW",
}
GUIDANCE: dict[str, Any] = {
    "t_s": 0.0,
    "segment": 2,
    "proj_ned_m": [1.0, 2.0, -3.0],
    "los_ned_m": [1.5, 2.0, -3.0],
    "d_e_m": 0.01,
    "h_e_m": -0.002,
    "psi_e_rad": 0.0,
    "gamma_e_rad": 0.0,
    "acceptance_radius_m": 0.6,
    "dist_to_wp_m": 3.0,
    "vel_sp_ned_m_s": [0.2, 0.0, 0.0],
    "accel_sp_ned_m_s2": [0.0, 0.0, 0.0],
    "yaw_sp_rad": 0.5,
}


def caller_cost_us(directory: Path, n: int = 20000) -> float:
    fl = FlightLog(directory, "bench", 16_000_000, 512_000_000, options=LogOptions(capacity=n))
    t0 = time.perf_counter()
    for _ in range(n):
        fl.publish_state(STATE)
    dt = time.perf_counter() - t0
    fl.close()
    return dt / n * 1e6


async def lateness_ms(fl: FlightLog | None, rate_hz: float, seconds: float) -> list[float]:
    late: list[float] = []
    period_s = 1.0 / rate_hz

    async def producer() -> None:
        t_s = 0.0
        while True:
            if fl is not None:
                fl.publish_state({**STATE, "t_s": t_s})
                fl.publish_guidance({**GUIDANCE, "t_s": t_s})
            t_s += period_s
            await asyncio.sleep(period_s)

    task = asyncio.create_task(producer())
    end = time.perf_counter() + seconds
    while time.perf_counter() < end:
        t0 = time.perf_counter()
        await asyncio.sleep(0.002)
        late.append((time.perf_counter() - t0 - 0.002) * 1e3)
    task.cancel()
    return late


def show(label: str, late: list[float]) -> None:
    late.sort()
    p99 = late[int(0.99 * (len(late) - 1))]
    print(
        f"{label:<22} wake-up lateness median {statistics.median(late):5.2f} ms, "
        f"p99 {p99:5.2f} ms, max {late[-1]:6.2f} ms"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rate-hz", type=float, default=200.0, help="state+guidance pairs per s")
    ap.add_argument("--seconds", type=float, default=5.0, help="length of each measurement")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        print(f"publish_state: {caller_cost_us(Path(tmp) / 'a'):.2f} µs per call (caller)")
        show("without the log", asyncio.run(lateness_ms(None, args.rate_hz, args.seconds)))
        fl = FlightLog(Path(tmp) / "b", "bench", 16_000_000, 512_000_000)
        show("with the log", asyncio.run(lateness_ms(fl, args.rate_hz, args.seconds)))
        fl.close()
        stats = fl.stats()
        size = sum(p.stat().st_size for p in fl.paths)
        print(
            f"log: {stats['written']} messages, {stats['dropped']} dropped, "
            f"{size / max(1, stats['written']):.0f} bytes per message on disk"
        )


if __name__ == "__main__":
    main()
