"""Benchmark of the FPLIR SITL (printed, not asserted).

1. Free-running physics + autopilot at 400 Hz in this process: simulated seconds per wall
   second (the real-time factor), hovering after a takeoff.
2. The real ``fplir-sitl`` process at ``--speedup 20`` over loopback TCP: simulated time
   (from time_boot_ms) against wall time while streaming the default telemetry.

Run: ``.venv/bin/python bench/bench_sitl.py``
"""

from __future__ import annotations

import re
import subprocess
import sys
import time

from pymavlink import mavutil

from sitl.autopilot import GuidedTarget, Mode
from sitl.sim import SimConfig, Simulation


def free_running_rtf(sim_s: float = 60.0) -> float:
    """Real-time factor of the pure simulation at 400 Hz (hover, then a velocity leg)."""
    sim = Simulation(SimConfig(rate_hz=400.0))
    ap = sim.autopilot
    ap.set_mode(Mode.GUIDED, 0.0)
    ap.arm(0.0)
    ap.takeoff(3.0, 0.0)
    t0 = time.perf_counter()
    steps = round(sim_s * 400.0)
    for i in range(steps):
        if i == steps // 2:
            ap.set_position_target(GuidedTarget("vel", vel_ned_m_s=(1.0, 0.0, 0.0)), sim.time_s)
        sim.step()
    return sim_s / (time.perf_counter() - t0)


def server_rtf(speedup: float = 20.0, wall_s: float = 10.0) -> float:
    """Simulated / wall time of the fplir-sitl process at ``--speedup``."""
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "sitl.server",
            "--serve",
            "tcpin:127.0.0.1:0",
            "--out",
            "udpout:127.0.0.1:9",
            "--speedup",
            f"{speedup:g}",
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert proc.stdout is not None
        m = re.search(r"serve=tcpin:[\d.]+:(\d+)", proc.stdout.readline())
        assert m, "fplir-sitl did not start"
        conn = mavutil.mavlink_connection(f"tcp:127.0.0.1:{m.group(1)}", source_system=255)
        first = conn.recv_match(type="LOCAL_POSITION_NED", blocking=True, timeout=5)
        w0, s0 = time.perf_counter(), first.time_boot_ms
        last = first
        while time.perf_counter() - w0 < wall_s:
            msg = conn.recv_match(type="LOCAL_POSITION_NED", blocking=True, timeout=1)
            if msg is not None:
                last = msg
        ratio = (last.time_boot_ms - s0) / 1000.0 / (time.perf_counter() - w0)
        conn.close()
        return ratio
    finally:
        proc.terminate()
        proc.wait(10)


def main() -> None:
    rtf = free_running_rtf()
    print(f"free-running physics + autopilot at 400 Hz: {rtf:.1f}x real time (goal >= 50x)")
    ratio = server_rtf()
    print(f"fplir-sitl --speedup 20: simulated/wall = {ratio:.2f}x (goal >= 19x)")


if __name__ == "__main__":
    main()
