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

import os
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")

from bench_latency import _send, fake_autopilot
from pymavlink.dialects.v20 import ardupilotmega as mav

ROOT = Path(__file__).resolve().parents[1]
RATE_HZ = 20.0
GOAL_STARTUP_S = 0.5
GOAL_RSS_MB = 90.0
GOAL_CPU_PCT = 2.0


def _free_port(kind: int) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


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
    port = _free_port(socket.SOCK_DGRAM)
    sock, enc, dec = fake_autopilot()
    with tempfile.TemporaryDirectory() as tmp:
        cfg = Path(tmp) / "companion.toml"
        cfg.write_text(
            f'[mavlink]\nconnection = "udpin:127.0.0.1:{port}"\n'
            f'[mission]\npath = "{ROOT / "config" / "paths" / "paper-abc.toml"}"\n'
            f'[zenoh]\nmode = "peer"\nlisten = ["tcp/127.0.0.1:{_free_port(socket.SOCK_STREAM)}"]\n'
            "multicast_scouting = false\n"
        )
        t_start = time.perf_counter()
        proc = subprocess.Popen(
            [sys.executable, "-m", "fplir_companion", "run", "--config", str(cfg)],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        try:
            startup_s, cpu_pct, sent = _drive(proc, sock, port, enc, dec, t_start, duration_s)
            rss_mb = _proc_status_kb(proc.pid, "VmRSS") / 1024.0
            hwm_mb = _proc_status_kb(proc.pid, "VmHWM") / 1024.0
        finally:
            proc.terminate()
            proc.wait(10)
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


def _drive(
    proc: subprocess.Popen[bytes],
    sock: socket.socket,
    port: int,
    enc: mav.MAVLink,
    dec: mav.MAVLink,
    t_start: float,
    duration_s: float,
) -> tuple[float, float, int]:
    base = mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mav.MAV_MODE_FLAG_SAFETY_ARMED
    period_s = 1.0 / RATE_HZ
    startup_s = float("nan")
    next_hb = next_pos = time.perf_counter()
    n, e, boot_ms = 0.0, 5.0, 0
    sent = 0
    cpu0 = wall0 = None
    warmup_s = 10.0
    while time.perf_counter() - t_start < duration_s:
        now = time.perf_counter()
        if cpu0 is None and now - t_start > warmup_s:
            cpu0, wall0 = _cpu_s(proc.pid), now
        if now >= next_hb:
            hb = mav.MAVLink_heartbeat_message(
                mav.MAV_TYPE_HEXAROTOR, mav.MAV_AUTOPILOT_ARDUPILOTMEGA, base, 4, 4, 3
            )
            _send(sock, port, hb, enc)
            ess = mav.MAVLink_extended_sys_state_message(0, mav.MAV_LANDED_STATE_IN_AIR)
            _send(sock, port, ess, enc)
            next_hb = now + (0.1 if startup_s != startup_s else 1.0)
        if now >= next_pos:
            boot_ms += int(period_s * 1000)
            # Along paper-abc's first segment at 0.2 m/s, 1.5 m up.
            n += 0.2 * 0.873 * period_s
            e += 0.2 * 0.437 * period_s
            pos = mav.MAVLink_local_position_ned_message(boot_ms, n, e, -1.5, 0.175, 0.087, 0.0)
            _send(sock, port, pos, enc)
            next_pos = now + period_s
        try:
            data, _ = sock.recvfrom(4096)
        except BlockingIOError:
            time.sleep(0.001)
            continue
        for m in dec.parse_buffer(data) or []:
            t = m.get_type()
            if t == "HEARTBEAT" and startup_s != startup_s:
                startup_s = time.perf_counter() - t_start
            elif t == "COMMAND_LONG":
                ack = mav.MAVLink_command_ack_message(
                    m.command,
                    mav.MAV_RESULT_ACCEPTED,
                    0,
                    0,
                    m.get_srcSystem(),
                    m.get_srcComponent(),
                )
                _send(sock, port, ack, enc)
            elif t == "SET_POSITION_TARGET_LOCAL_NED":
                sent += 1
    if cpu0 is None or wall0 is None:
        return startup_s, float("nan"), sent
    cpu_pct = 100.0 * (_cpu_s(proc.pid) - cpu0) / (time.perf_counter() - wall0)
    return startup_s, cpu_pct, sent


if __name__ == "__main__":
    main(float(sys.argv[1]) if len(sys.argv) > 1 else 60.0)
