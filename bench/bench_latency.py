"""Benchmark of the service's MAVLink path (printed, not asserted).

A fake ArduPilot autopilot in this process (pymavlink over loopback UDP) streams HEARTBEAT
(GUIDED, armed), EXTENDED_SYS_STATE (IN_AIR) and LOCAL_POSITION_NED at 50 Hz along paper-abc;
the real service runs as a child process (``fplir-companion run``). For every position sent we
time the first SET_POSITION_TARGET_LOCAL_NED that comes back: telemetry-in -> setpoint-out
latency on loopback (goal p99 < 2 ms), and the period jitter of the setpoint stream.

Run: ``.venv/bin/python bench/bench_latency.py [seconds]``
"""

from __future__ import annotations

import itertools
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from fake_autopilot import PAPER_ABC, FakeAutopilot, free_port, service

RATE_HZ = 50.0
WARMUP_S = 3.0


def _percentile(xs: list[float], q: float) -> float:
    ys = sorted(xs)
    return ys[min(len(ys) - 1, int(q * len(ys)))]


def main(duration_s: float = 20.0) -> None:
    port = free_port()
    autopilot = FakeAutopilot(port, RATE_HZ, heartbeat_period_s=0.5)
    config = (
        f'[mavlink]\nconnection = "udpin:127.0.0.1:{port}"\n[zenoh]\nenabled = false\n'
        f'[mission]\npath = "{PAPER_ABC}"\n'
    )
    with tempfile.TemporaryDirectory() as tmp, service(config, Path(tmp)):
        _measure(autopilot, duration_s)


def _measure(autopilot: FakeAutopilot, duration_s: float) -> None:
    t0 = time.perf_counter()
    latencies_ms: list[float] = []
    setpoint_times: list[float] = []
    pending: list[float] = []

    def on_position(now: float) -> None:
        if not pending and now - t0 > WARMUP_S:
            pending.append(now)

    def on_message(msg: Any, now: float) -> None:
        if msg.get_type() != "SET_POSITION_TARGET_LOCAL_NED":
            return
        if now - t0 > WARMUP_S:
            setpoint_times.append(now)
        if pending:
            latencies_ms.append((now - pending.pop()) * 1000.0)

    autopilot.drive(lambda now: now - t0 >= duration_s + WARMUP_S, on_position, on_message)
    if not latencies_ms:
        print("no setpoint came back: the service did not take over")
        return
    periods = [b - a for a, b in itertools.pairwise(setpoint_times)]
    print(
        f"telemetry-in -> setpoint-out latency over {len(latencies_ms)} samples: "
        f"p50 {statistics.median(latencies_ms):.3f} ms, p99 {_percentile(latencies_ms, 0.99):.3f} ms, "
        f"max {max(latencies_ms):.3f} ms (goal p99 < 2 ms)"
    )
    if periods:
        mean = statistics.fmean(periods)
        print(
            f"setpoint period: mean {mean * 1000:.2f} ms ({1 / mean:.1f} Hz), "
            f"jitter (std) {statistics.pstdev(periods) * 1000:.3f} ms, "
            f"p99 {_percentile(periods, 0.99) * 1000:.2f} ms"
        )


if __name__ == "__main__":
    main(float(sys.argv[1]) if len(sys.argv) > 1 else 20.0)
