"""Benchmark of what zenoh's mutual TLS costs the vehicle at 20 Hz (printed, not asserted), and
with MAVLink signing (``bench_signing``) the issue's goal: both together ≤ 0.3 % of a core.

The vehicle is ``ZenohTelemetry`` (the service's publisher) in a child process of its own, in
peer mode listening on a free loopback port, publishing ``state`` and ``guidance`` at 20 Hz
each (the service sends state at 20 Hz and guidance at most at that rate); this process is the
ground station, subscribed to ``fplir/*/state`` and counting what arrives. Once plain TCP,
once mutual TLS with certificates made by the openssl command in a temporary folder (a CA, the
vehicle's, the ground station's, as docs/deploy.md makes them), the same number of rounds of
each, alternated so that a change in the host's load falls on both. The figure is the
child's CPU time (user + system of every thread, ``time.process_time``) over the measured
seconds, after a warm-up that holds the connection and the TLS handshake: the added fraction
of a core is the TLS run's share minus the plain run's. At 20 Hz that difference is smaller
than the host's noise (it is printed per round), so the same runs at 400 Hz give TLS's CPU per
state + guidance pair, scaled back to 20 Hz; the goal is judged on the largest TLS cost
any round showed (0 when none showed any).

Run: ``.venv/bin/python bench/bench_tls.py [--seconds S] [--rounds N]`` (default 3 rounds
of 20 s each way at 20 Hz, and 3 of 10 s at 400 Hz: about 3 minutes).
"""

from __future__ import annotations

import argparse
import json
import shutil
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import bench_signing

from fplir_companion.files.config import TlsConfig, ZenohConfig
from fplir_companion.telemetry.publisher import ZenohTelemetry

RATE_HZ = 20.0
#: A rate high enough for TLS's cost per sample to stand above the host's noise, and its run.
FAST_HZ = 400.0
FAST_S = 10.0
WARMUP_S = 3.0
GOAL_PCT = 0.3
VEHICLE = "fplir1"
STATE = {
    "pos_ned_m": [12.345678, -3.210987, -2.000123],
    "vel_ned_m_s": [0.987654, 0.012345, -0.001234],
    "attitude_rad": [0.012345, -0.023456, 1.570796],
    "mode": "GUIDED",
    "armed": True,
    "phase": "FOLLOW",
}
GUIDANCE = {
    "segment": 2,
    "proj_ned_m": [12.3, -3.2, -2.0],
    "los_ned_m": [14.3, -3.1, -2.0],
    "d_e_m": 0.0123,
    "h_e_m": -0.0045,
    "psi_e_rad": 0.0061,
    "gamma_e_rad": -0.0012,
    "acceptance_radius_m": 0.5,
    "dist_to_wp_m": 17.65,
    "vel_sp_ned_m_s": [0.99, 0.01, 0.0],
    "accel_sp_ned_m_s2": [0.01, -0.02, 0.0],
}


def _openssl(folder: Path, *args: str) -> None:
    subprocess.run(["openssl", *args], cwd=folder, check=True, capture_output=True, timeout=30)


def make_certificates(folder: Path) -> dict[str, tuple[Path, Path]]:
    """A CA and the certificates of ``fplir1`` and ``ground`` (EC P-256, as docs/deploy.md)."""
    ec = ["-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:P-256", "-nodes"]
    _openssl(
        folder, "req", "-x509", *ec, "-keyout", "ca-key.pem", "-out", "ca.pem", "-days", "1",
        "-subj", "/CN=bench-ca", "-addext", "basicConstraints=critical,CA:TRUE",
        "-addext", "keyUsage=critical,keyCertSign,cRLSign",
    )  # fmt: skip
    out = {"ca": (folder / "ca.pem", folder / "ca-key.pem")}
    for cn in (VEHICLE, "ground"):
        (folder / f"{cn}.ext").write_text(
            "subjectAltName=DNS:localhost,IP:127.0.0.1\nbasicConstraints=CA:FALSE\n"
            "extendedKeyUsage=serverAuth,clientAuth\n"
        )
        _openssl(folder, "req", *ec, "-keyout", f"{cn}-key.pem", "-out", f"{cn}.csr",
                 "-subj", f"/CN={cn}")  # fmt: skip
        _openssl(
            folder, "x509", "-req", "-in", f"{cn}.csr", "-CA", "ca.pem", "-CAkey", "ca-key.pem",
            "-CAcreateserial", "-out", f"{cn}.pem", "-days", "1", "-extfile", f"{cn}.ext",
        )  # fmt: skip
        (folder / f"{cn}-key.pem").chmod(0o600)
        out[cn] = (folder / f"{cn}.pem", folder / f"{cn}-key.pem")
    return out


def _tls(folder: Path, cn: str) -> TlsConfig:
    return TlsConfig(ca=folder / "ca.pem", certificate=folder / f"{cn}.pem",
                     key=folder / f"{cn}-key.pem")  # fmt: skip


# --- the vehicle (child process) ----------------------------------------------------------------


def publish(endpoint: str, certs: str | None, seconds: float, rate_hz: float) -> None:
    """Publish at ``rate_hz`` for ``WARMUP_S`` + ``seconds``; print the measured window's CPU
    time, wall time and samples as one JSON line."""
    tls = None if certs is None else _tls(Path(certs), VEHICLE)
    cfg = ZenohConfig(mode="peer", listen=(endpoint,), multicast_scouting=False, tls=tls)
    tel = ZenohTelemetry.open(cfg, VEHICLE)
    period_s = 1.0 / rate_hz
    t0 = time.monotonic()
    n, t_s = 0, 0.0
    cpu0 = wall0 = None
    sent0 = 0
    while True:
        now = time.monotonic()
        if cpu0 is None and now - t0 >= WARMUP_S:
            cpu0, wall0, sent0 = time.process_time(), now, n
        if wall0 is not None and now - wall0 >= seconds:
            break
        tel.publish_state({"t_s": t_s, **STATE})
        tel.publish_guidance({"t_s": t_s, **GUIDANCE})
        n += 1
        t_s += period_s
        time.sleep(max(0.0, t0 + n * period_s - time.monotonic()))
    cpu_s = time.process_time() - (cpu0 or 0.0)
    wall_s = time.monotonic() - (wall0 or t0)
    print(json.dumps({"cpu_s": cpu_s, "wall_s": wall_s, "published": n - sent0}), flush=True)
    tel.close()


# --- the ground station (this process) ----------------------------------------------------------


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _ground_session(endpoint: str, certs: Path | None, timeout_s: float) -> Any:
    import zenoh

    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    if certs is not None:
        tls = {
            "root_ca_certificate": str(certs / "ca.pem"),
            "connect_certificate": str(certs / "ground.pem"),
            "connect_private_key": str(certs / "ground-key.pem"),
            "enable_mtls": True,
        }
        conf.insert_json5("transport/link/tls", json.dumps(tls))
    end_s = time.monotonic() + timeout_s
    while True:
        try:
            return zenoh.open(conf)
        except zenoh.ZError:
            if time.monotonic() > end_s:
                raise
            time.sleep(0.1)


def run_once(certs: Path | None, seconds: float, rate_hz: float) -> tuple[float, float, int, int]:
    """One run of the vehicle, plain (``certs`` None) or over TLS: (CPU s, wall s, samples
    published in the window, state samples the ground station received in all)."""
    proto = "tcp" if certs is None else "tls"
    host = "127.0.0.1" if certs is None else "localhost"
    endpoint = f"{proto}/{host}:{_free_port()}"
    argv = [sys.executable, __file__, "--publish", endpoint, "--seconds", f"{seconds:g}",
            "--rate-hz", f"{rate_hz:g}"]  # fmt: skip
    if certs is not None:
        argv += ["--certs", str(certs)]
    child = subprocess.Popen(argv, stdout=subprocess.PIPE, text=True)
    received = [0]
    lock = threading.Lock()

    def on_state(_sample: Any) -> None:
        with lock:
            received[0] += 1

    try:
        session = _ground_session(endpoint, certs, WARMUP_S)
        try:
            session.declare_subscriber("fplir/*/state", on_state)
            out, _ = child.communicate(timeout=seconds + WARMUP_S + 30.0)
        finally:
            session.close()
    finally:
        if child.poll() is None:
            child.kill()
            child.wait(10)
    if child.returncode != 0:
        raise SystemExit(f"bench_tls: the {proto} publisher exited {child.returncode}")
    got = json.loads(out.strip().splitlines()[-1])
    return got["cpu_s"], got["wall_s"], got["published"], received[0]


def measure(certs: Path, rate_hz: float, seconds: float, rounds: int) -> list[tuple[float, ...]]:
    """``rounds`` alternated runs each way at ``rate_hz``: per round (plain %, TLS %, plain
    pairs published, TLS pairs published, plain samples received, TLS samples received)."""
    out: list[tuple[float, ...]] = []
    for _ in range(rounds):
        row: dict[str, tuple[float, float, int, int]] = {}
        for name, where in (("plain", None), ("tls", certs)):
            row[name] = run_once(where, seconds, rate_hz)
        out.append(
            (
                100.0 * row["plain"][0] / row["plain"][1],
                100.0 * row["tls"][0] / row["tls"][1],
                row["plain"][2],
                row["tls"][2],
                row["plain"][3],
                row["tls"][3],
            )
        )
    return out


def _mean(values: list[float]) -> float:
    return sum(values) / len(values)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=20.0, help="measured s per run")
    parser.add_argument("--rounds", type=int, default=3, help="runs each way (default 3)")
    parser.add_argument("--publish", metavar="ENDPOINT", help=argparse.SUPPRESS)
    parser.add_argument("--certs", metavar="DIR", help=argparse.SUPPRESS)
    parser.add_argument("--rate-hz", type=float, default=RATE_HZ, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.publish is not None:
        publish(args.publish, args.certs, args.seconds, args.rate_hz)
        return 0
    if shutil.which("openssl") is None:
        print("bench_tls: the openssl command makes the certificates: install it")
        return 1
    with tempfile.TemporaryDirectory() as tmp:
        certs = Path(tmp)
        make_certificates(certs)
        at_rate = measure(certs, RATE_HZ, args.seconds, args.rounds)
        fast = measure(certs, FAST_HZ, FAST_S, args.rounds)
    plain = [r[0] for r in at_rate]
    tls = [r[1] for r in at_rate]
    added = [t - p for p, t in zip(plain, tls, strict=True)]
    pairs = int(sum(r[2] + r[3] for r in at_rate))
    received = int(sum(r[4] + r[5] for r in at_rate))
    print(
        f"zenoh publisher at {RATE_HZ:g} Hz (state + guidance), {args.rounds} x {args.seconds:g} "
        f"s each way: plain tcp {_mean(plain):.3f} %, mutual TLS {_mean(tls):.3f} % of a core "
        f"({pairs} pairs published, {received} state samples received, warm-ups included)"
    )
    print(
        f"mutual TLS adds {_mean(added):.3f} % of a core at {RATE_HZ:g} Hz (per round "
        f"{', '.join(f'{a:+.3f}' for a in added)}: the host's noise is of that size)"
    )
    fast_rounds = [t - p for p, t, *_ in fast]
    per_pair_us = _mean(fast_rounds) / 100.0 / FAST_HZ * 1e6
    scaled = per_pair_us * RATE_HZ / 1e6 * 100.0
    print(
        f"at {FAST_HZ:g} Hz, to see it above the noise: plain {_mean([r[0] for r in fast]):.3f} "
        f"%, TLS {_mean([r[1] for r in fast]):.3f} % (per round "
        f"{', '.join(f'{a:+.3f}' for a in fast_rounds)}): {per_pair_us:+.1f} µs of CPU per "
        f"pair, {scaled:+.4f} % of a core at {RATE_HZ:g} Hz"
    )
    signing = bench_signing.main()
    # The goal on the worst that any measurement showed (0 when none showed a cost): a
    # difference below the noise is no proof of a cost below it.
    tls_pct = max(*added, *(d * RATE_HZ / FAST_HZ for d in fast_rounds), 0.0)
    total = signing + tls_pct
    ok = "PASS" if total <= GOAL_PCT else "FAIL"
    print(
        f"signing + TLS (TLS: the largest cost any round showed): {signing:.4f} % + "
        f"{tls_pct:.4f} % = {total:.4f} % of a core (goal <= {GOAL_PCT:g} %: {ok})"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
