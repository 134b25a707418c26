"""Benchmark of the service's MAVLink path (printed, not asserted).

A fake ArduPilot autopilot in this process (pymavlink over loopback UDP) streams HEARTBEAT
(GUIDED, armed), EXTENDED_SYS_STATE (IN_AIR) and LOCAL_POSITION_NED at 50 Hz along paper-abc;
the real service runs as a child process (``fplir-companion run``). For every position sent we
time the first SET_POSITION_TARGET_LOCAL_NED that comes back: telemetry-in -> setpoint-out
latency on loopback (goal p99 < 2 ms), and the period jitter of the setpoint stream.

Run: ``.venv/bin/python bench/bench_latency.py [seconds]``
"""

from __future__ import annotations

import os
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")
import itertools

from pymavlink.dialects.v20 import ardupilotmega as mav

ROOT = Path(__file__).resolve().parents[1]


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _percentile(xs: list[float], q: float) -> float:
    ys = sorted(xs)
    return ys[min(len(ys) - 1, int(q * len(ys)))]


def fake_autopilot() -> tuple[socket.socket, mav.MAVLink, mav.MAVLink]:
    """A non-blocking loopback socket with a MAVLink 2 encoder (sysid 1, compid 1) and parser."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.setblocking(False)
    enc = mav.MAVLink(None, srcSystem=1, srcComponent=1)
    dec = mav.MAVLink(None)
    dec.robust_parsing = True
    return sock, enc, dec


def main(duration_s: float = 20.0) -> None:
    port = _free_udp_port()
    sock, enc, dec = fake_autopilot()
    with tempfile.TemporaryDirectory() as tmp:
        cfg = Path(tmp) / "companion.toml"
        cfg.write_text(
            f'[mavlink]\nconnection = "udpin:127.0.0.1:{port}"\n[zenoh]\nenabled = false\n'
            f'[mission]\npath = "{ROOT / "config" / "paths" / "paper-abc.toml"}"\n'
        )
        proc = subprocess.Popen(
            [sys.executable, "-m", "fplir_companion", "run", "--config", str(cfg)],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        try:
            _drive(sock, port, enc, dec, duration_s)
        finally:
            proc.terminate()
            proc.wait(10)


def _send(sock: socket.socket, port: int, msg: object, enc: mav.MAVLink) -> None:
    sock.sendto(msg.pack(enc), ("127.0.0.1", port))  # type: ignore[attr-defined]


def _drive(
    sock: socket.socket, port: int, enc: mav.MAVLink, dec: mav.MAVLink, duration_s: float
) -> None:
    guided = 4
    base = mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mav.MAV_MODE_FLAG_SAFETY_ARMED
    period_s = 1.0 / 50.0
    t0 = time.perf_counter()
    next_hb = next_pos = t0
    latencies_ms: list[float] = []
    setpoint_times: list[float] = []
    pending: float | None = None
    n = e = 5.0
    boot_ms = 0
    while time.perf_counter() - t0 < duration_s + 3.0:
        now = time.perf_counter()
        if now >= next_hb:
            _send(
                sock,
                port,
                mav.MAVLink_heartbeat_message(
                    mav.MAV_TYPE_HEXAROTOR,
                    mav.MAV_AUTOPILOT_ARDUPILOTMEGA,
                    base,
                    guided,
                    mav.MAV_STATE_ACTIVE,
                    3,
                ),
                enc,
            )
            _send(
                sock,
                port,
                mav.MAVLink_extended_sys_state_message(0, mav.MAV_LANDED_STATE_IN_AIR),
                enc,
            )
            next_hb = now + 0.5
        if now >= next_pos:
            boot_ms += 20
            n += 0.2 * 0.873 * period_s
            e += 0.2 * 0.437 * period_s
            _send(
                sock,
                port,
                mav.MAVLink_local_position_ned_message(
                    boot_ms, n - 5.0, e, -0.1, 0.175, 0.087, -0.044
                ),
                enc,
            )
            if pending is None and now - t0 > 3.0:
                pending = time.perf_counter()
            next_pos = now + period_s
        try:
            data, _ = sock.recvfrom(4096)
        except BlockingIOError:
            time.sleep(0.0002)
            continue
        for m in dec.parse_buffer(data) or []:
            t = m.get_type()
            if t == "COMMAND_LONG":
                _send(
                    sock,
                    port,
                    mav.MAVLink_command_ack_message(
                        m.command,
                        mav.MAV_RESULT_ACCEPTED,
                        0,
                        0,
                        m.get_srcSystem(),
                        m.get_srcComponent(),
                    ),
                    enc,
                )
            elif t == "SET_POSITION_TARGET_LOCAL_NED":
                ts = time.perf_counter()
                if ts - t0 > 3.0:
                    setpoint_times.append(ts)
                if pending is not None:
                    latencies_ms.append((ts - pending) * 1000.0)
                    pending = None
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
