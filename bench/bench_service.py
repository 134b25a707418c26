"""Benchmark of the running service's footprint on the onboard computer (printed, not asserted).

``fplir-companion run`` runs as a child process, zenoh on (peer, loopback), against a fake
ArduPilot autopilot in this process that streams HEARTBEAT (GUIDED, armed), EXTENDED_SYS_STATE
(IN_AIR) and LOCAL_POSITION_NED at 20 Hz along paper-abc, as a flight would. Figures:

- start-up: from the start of the process to its first HEARTBEAT (goal ≤ 0.5 s);
- memory: resident set (VmRSS) and its peak (VmHWM) after the run (goal ≤ 90 MB);
- CPU: user + system time over the steady part of the run, as a share of one core at 20 Hz
  (goal ≤ 2 %).

Run: ``.venv/bin/python bench/bench_service.py [seconds]`` (default 60).
"""

from __future__ import annotations

import math
import os
import socket
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from fake_autopilot import PAPER_ABC, FakeAutopilot, free_port, service

RATE_HZ = 20.0
WARMUP_S = 10.0
GOAL_STARTUP_S = 0.5
GOAL_RSS_MB = 90.0
GOAL_CPU_PCT = 2.0


def _proc_status_kb(pid: int, key: str) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith(key + ":"):
            return float(line.split()[1])
    return float("nan")


def _cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    ticks = os.sysconf("SC_CLK_TCK")
    return (int(fields[11]) + int(fields[12])) / ticks  # utime + stime


def main(duration_s: float = 60.0) -> None:
    port = free_port()
    # Heartbeats every 0.1 s until the service answers, so start-up is not rounded up to 1 s.
    autopilot = FakeAutopilot(port, RATE_HZ, heartbeat_period_s=0.1)
    config = (
        f'[mavlink]\nconnection = "udpin:127.0.0.1:{port}"\n'
        f'[mission]\npath = "{PAPER_ABC}"\n'
        f'[zenoh]\nmode = "peer"\nlisten = ["tcp/127.0.0.1:{free_port(socket.SOCK_STREAM)}"]\n'
        "multicast_scouting = false\n"
    )
    with tempfile.TemporaryDirectory() as tmp:
        t_start = time.perf_counter()
        with service(config, Path(tmp)) as proc:
            startup_s, cpu_pct, sent = _measure(proc.pid, autopilot, t_start, duration_s)
            rss_mb = _proc_status_kb(proc.pid, "VmRSS") / 1024.0
            hwm_mb = _proc_status_kb(proc.pid, "VmHWM") / 1024.0
    ok = "ok" if startup_s <= GOAL_STARTUP_S else "ABOVE GOAL"
    print(
        f"service start-up to its first HEARTBEAT: {startup_s:.3f} s (goal ≤ {GOAL_STARTUP_S} s: {ok})"
    )
    ok = "ok" if rss_mb <= GOAL_RSS_MB else "ABOVE GOAL"
    print(
        f"service memory: {rss_mb:.1f} MB resident, peak {hwm_mb:.1f} MB (goal ≤ {GOAL_RSS_MB:g} MB: {ok})"
    )
    ok = "ok" if cpu_pct <= GOAL_CPU_PCT else "ABOVE GOAL"
    print(
        f"service CPU at {RATE_HZ:g} Hz: {cpu_pct:.2f} % of one core "
        f"({sent} setpoints; goal ≤ {GOAL_CPU_PCT:g} %: {ok})"
    )


def _measure(
    pid: int, autopilot: FakeAutopilot, t_start: float, duration_s: float
) -> tuple[float, float, int]:
    startup_s = math.nan
    sent = 0
    cpu0: list[float] = []

    def on_position(now: float) -> None:
        if not cpu0 and now - t_start > WARMUP_S:
            cpu0.extend((_cpu_s(pid), now))

    def on_message(msg: Any, now: float) -> None:
        nonlocal startup_s, sent
        t = msg.get_type()
        if t == "HEARTBEAT" and math.isnan(startup_s):
            startup_s = now - t_start
            autopilot.heartbeat_period_s = 1.0
        elif t == "SET_POSITION_TARGET_LOCAL_NED":
            sent += 1

    autopilot.drive(lambda now: now - t_start >= duration_s, on_position, on_message)
    if not cpu0:
        return startup_s, math.nan, sent
    cpu_pct = 100.0 * (_cpu_s(pid) - cpu0[0]) / (time.perf_counter() - cpu0[1])
    return startup_s, cpu_pct, sent


if __name__ == "__main__":
    main(float(sys.argv[1]) if len(sys.argv) > 1 else 60.0)
