"""Benchmark of the ground station's abort on loopback (printed, not asserted): acknowledged,
and the vehicle braking, within 0.3 s (issue goal: p99 over 100 aborts).

The real pieces: ``fplir-sitl`` (the built-in ArduPilot-like autopilot) at ``--speedup``
(default 1: real time, so that the wall-clock figures are those of a flight), the service as
``fplir-companion run`` over MAVLink (``auto_start``: it arms, takes off and flies a 500 m
straight line at 1 m/s) with zenoh on a free loopback port, and ``telemetry.commander``
(``send_command``, what ``fplir-companion command abort`` calls) sending each abort. This
process also plays the pilot: a second MAVLink client on the SITL's TCP server, reading the
vehicle's positions and modes, and after each abort switching the mode back to GUIDED once
the service has handed over (the hold mode reached, its ``handover_lost`` event), so that the
service takes the vehicle again, joins the line and the next sample starts from cruise.

Per abort, sent once the vehicle cruises steadily (the last 10 positions within 0.02 m/s of
the path speed):

- **acknowledged**: wall-clock time from the call of ``send_command`` to the vehicle's
  accepting answer, the opening of the zenoh session included (``command`` opens one per
  command);
- **braking after arrival**: vehicle time (the autopilot's ``time_boot_ms``) from the
  position the service applied the abort with (the ``t_s`` of its ``command`` event: the first
  position after the query arrived, so the arrival is at most one position period, 50 ms at
  20 Hz, before it) to the first position whose speed is 0.02 m/s below the speed at that
  position: the brake setpoint sent and the autopilot's velocity loop answering it;
- **braking after the send**: the same end, from the newest position this process had when
  it called ``send_command`` (at most one period plus loopback behind the true vehicle time:
  the figure errs long), so it covers the whole chain from the operator's key press.

PASS when the p99 of "acknowledged" and of "braking after arrival" are both ≤ 0.3 s.

Run: ``.venv/bin/python bench/bench_commands.py [--count N] [--speedup K]`` (default 100
aborts, about 5 minutes at real time).
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import os
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pymavlink import mavutil

from fplir_companion.mavlink import constants as c
from fplir_companion.mission.commands import CommandName, request_body
from fplir_companion.sim.sitl_process import free_tcp_port, free_udp_port, start_sitl
from fplir_companion.telemetry.commander import send_command

VEHICLE = "bench1"
OPERATOR = "bench"
HEIGHT_M = 2.0
SPEED_M_S = 1.0
LINE_M = 500.0
#: The line's end kept clear of the samples: a vehicle this close stops the bench.
END_MARGIN_M = 20.0
#: Braking: this much below the speed at the reference position (m/s), as the SITL test.
BRAKE_DROP_M_S = 0.02
#: Cruising: the last this many positions within this of the path speed.
STEADY_N = 10
STEADY_TOL_M_S = 0.02
GOAL_S = 0.3
#: Bounds on the waits of one sample (wall-clock s at speed-up 1; divided by the speed-up).
TAKEOFF_WAIT_S = 120.0
SAMPLE_WAIT_S = 30.0


@dataclass
class Position:
    t_ms: int
    north_m: float
    speed_m_s: float


class Vehicle:
    """What the pilot's link and the service's events tell: positions, mode, events."""

    def __init__(self) -> None:
        self.lock = threading.Condition()
        self.positions: list[Position] = []
        self.mode: int | None = None
        self.events: list[dict[str, Any]] = []

    def wait(self, what: Callable[[], bool], timeout_s: float, why: str) -> None:
        end_s = time.monotonic() + timeout_s
        with self.lock:
            while not what():
                left_s = end_s - time.monotonic()
                if left_s <= 0.0:
                    raise SystemExit(f"bench_commands: no {why} within {timeout_s:g} s")
                self.lock.wait(min(left_s, 0.1))

    def steady(self) -> bool:
        last = self.positions[-STEADY_N:]
        return len(last) == STEADY_N and all(
            abs(p.speed_m_s - SPEED_M_S) < STEADY_TOL_M_S for p in last
        )

    def count(self, event: str, word: str = "") -> int:
        return sum(1 for e in self.events if e["event"] == event and word in e["detail"])


def _read_pilot_link(link: Any, vehicle: Vehicle, stop: threading.Event) -> None:
    while not stop.is_set():
        msg = link.recv_match(type=["LOCAL_POSITION_NED", "HEARTBEAT"], blocking=True, timeout=0.2)
        if msg is None:
            continue
        with vehicle.lock:
            if msg.get_type() == "LOCAL_POSITION_NED":
                speed = math.sqrt(msg.vx**2 + msg.vy**2 + msg.vz**2)
                vehicle.positions.append(Position(msg.time_boot_ms, msg.x, speed))
            elif msg.get_srcComponent() == 1:
                vehicle.mode = msg.custom_mode
            vehicle.lock.notify_all()


def _subscribe_events(endpoint: str, vehicle: Vehicle, timeout_s: float) -> Any:
    import zenoh

    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    end_s = time.monotonic() + timeout_s
    while True:
        try:
            session = zenoh.open(conf)
            break
        except zenoh.ZError:
            if time.monotonic() > end_s:
                raise
            time.sleep(0.2)

    def on_event(sample: Any) -> None:
        with vehicle.lock:
            vehicle.events.append(json.loads(sample.payload.to_bytes()))
            vehicle.lock.notify_all()

    session.declare_subscriber(f"fplir/{VEHICLE}/events", on_event)
    return session


def _files(folder: Path, udp: int, endpoint: str) -> tuple[Path, Path]:
    config = folder / "companion.toml"
    config.write_text(
        f'vehicle_id = "{VEHICLE}"\n'
        f'[mavlink]\nconnection = "udpin:127.0.0.1:{udp}"\n'
        f"[mission]\nauto_start = true\ntakeoff_altitude_m = {HEIGHT_M}\n"
        f'[zenoh]\nmode = "peer"\nlisten = ["{endpoint}"]\nmulticast_scouting = false\n'
    )
    path = folder / "line.toml"
    path.write_text(
        f'name = "abort-line"\nframe = "local_ned"\nspeed_m_s = {SPEED_M_S}\n\n'
        f"[[waypoint]]\nnorth_m = 0.0\neast_m = 0.0\ndown_m = {-HEIGHT_M}\n\n"
        f"[[waypoint]]\nnorth_m = {LINE_M}\neast_m = 0.0\ndown_m = {-HEIGHT_M}\n"
    )
    return config, path


def _percentile(values: list[float], q: float) -> float:
    """The ``q`` quantile (nearest rank: a value that was measured)."""
    ordered = sorted(values)
    return ordered[max(0, math.ceil(q * len(ordered)) - 1)]


def _line(name: str, values_s: list[float], clock: str) -> str:
    ms = [1000.0 * v for v in values_s]
    return (
        f"{name:<24} ({clock}): p50 {_percentile(ms, 0.5):6.1f} ms  p95 "
        f"{_percentile(ms, 0.95):6.1f} ms  p99 {_percentile(ms, 0.99):6.1f} ms  max "
        f"{max(ms):6.1f} ms"
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--count", type=int, default=100, help="aborts to send (default 100)")
    parser.add_argument(
        "--speedup", type=float, default=1.0, help="the SITL's speed-up (default 1: real time)"
    )
    args = parser.parse_args(argv)
    udp = free_udp_port()
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    k = args.speedup
    sitl = start_sitl(speedup=k, udp_ports=[udp], serve_tcp=True)
    stop = threading.Event()
    with tempfile.TemporaryDirectory() as tmp:
        config, path = _files(Path(tmp), udp, endpoint)
        log = open(Path(tmp) / "service.log", "wb")  # noqa: SIM115 - closed below
        service = subprocess.Popen(
            [sys.executable, "-m", "fplir_companion", "run", "--config", str(config),
             "--path", str(path)],
            stdout=log, stderr=subprocess.STDOUT, env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )  # fmt: skip
        vehicle = Vehicle()
        pilot = mavutil.mavlink_connection(sitl.tcp_url, source_system=255, source_component=190)
        reader = threading.Thread(target=_read_pilot_link, args=(pilot, vehicle, stop))
        reader.start()
        session = None
        try:
            session = _subscribe_events(endpoint, vehicle, 30.0)
            samples = _run(args.count, k, endpoint, vehicle, pilot)
        except SystemExit as exc:
            log.flush()
            tail = (Path(tmp) / "service.log").read_text(errors="replace").splitlines()[-5:]
            print(f"{exc}; the service's last lines:\n  " + "\n  ".join(tail), file=sys.stderr)
            return 1
        finally:
            stop.set()
            reader.join(5.0)
            if session is not None:
                session.close()
            service.terminate()
            try:
                service.wait(15.0)
            except subprocess.TimeoutExpired:
                service.kill()
                service.wait(5.0)
            log.close()
            pilot.close()
            sitl.stop()
    steps = sorted(b.t_ms - a.t_ms for a, b in itertools.pairwise(vehicle.positions))
    return _report(samples, args.count, k, steps[len(steps) // 2] if steps else 0)


@dataclass
class Sample:
    ack_s: float
    arrival_to_brake_s: float
    send_to_brake_s: float


def _run(count: int, k: float, endpoint: str, vehicle: Vehicle, pilot: Any) -> list[Sample]:
    v = vehicle
    v.wait(
        lambda: v.mode == c.COPTER_MODE_GUIDED and v.steady(),
        TAKEOFF_WAIT_S / k,
        "cruise along the line after take-off",
    )
    samples: list[Sample] = []
    for i in range(count):
        with v.lock:
            if v.positions[-1].north_m > LINE_M - END_MARGIN_M:
                print(f"the line's end reached after {i} aborts", file=sys.stderr)
                break
        samples.append(_abort(i, k, endpoint, v))
        _hand_back(pilot, v, k)
        if (i + 1) % 10 == 0:
            print(f"  {i + 1} aborts", file=sys.stderr, flush=True)
    return samples


def _abort(i: int, k: float, endpoint: str, v: Vehicle) -> Sample:
    """Abort once, cruising; the sample's three figures."""
    with v.lock:
        sent_at = v.positions[-1]
        aborts = v.count("command", f"abort by {OPERATOR}")
    body = request_body(CommandName.ABORT, OPERATOR)
    t0 = time.perf_counter()
    answer = send_command([endpoint], "client", VEHICLE, OPERATOR, body, 5.0)
    ack_s = time.perf_counter() - t0
    if answer.reply is None or not answer.reply["ok"]:
        raise SystemExit(f"bench_commands: abort {i + 1} not accepted: {answer}")
    v.wait(lambda: v.count("command", f"abort by {OPERATOR}") > aborts, 5.0, "abort event")
    with v.lock:
        applied = [e for e in v.events if e["event"] == "command"][-1]
    applied_ms = round(1000.0 * applied["t_s"])

    def braked(ref_ms: int) -> Position | None:
        """The first position slower than the one at ``ref_ms`` by ``BRAKE_DROP_M_S``."""
        ref = next((p for p in v.positions if p.t_ms >= ref_ms), None)
        if ref is None:
            return None
        return next(
            (p for p in v.positions if p.t_ms > ref.t_ms
             and p.speed_m_s < ref.speed_m_s - BRAKE_DROP_M_S),
            None,
        )  # fmt: skip

    v.wait(lambda: braked(applied_ms) is not None, 5.0 / k, "braking")
    with v.lock:
        at_arrival = braked(applied_ms)
        at_send = braked(sent_at.t_ms)
    assert at_arrival is not None and at_send is not None
    return Sample(
        ack_s, (at_arrival.t_ms - applied_ms) / 1000.0, (at_send.t_ms - sent_at.t_ms) / 1000.0
    )


def _hand_back(pilot: Any, v: Vehicle, k: float) -> None:
    """The hand-over: the hold mode reached and the service let go; then the pilot gives the
    vehicle back (GUIDED), the service joins the line, and cruise comes again."""
    v.wait(
        lambda: v.mode == c.COPTER_MODE_LOITER and v.count("handover_lost") > 0,
        10.0 / k,
        "hand-over to LOITER",
    )
    with v.lock:
        v.events.clear()
    _guided(pilot, v, k)
    with v.lock:
        n = len(v.positions)
    v.wait(
        lambda: len(v.positions) >= n + STEADY_N and v.steady(),
        SAMPLE_WAIT_S / k,
        "cruise again after GUIDED",
    )


def _guided(pilot: Any, v: Vehicle, k: float) -> None:
    """The pilot's switch back to GUIDED, sent again until a HEARTBEAT shows it."""
    end_s = time.monotonic() + 10.0 / k
    while True:
        pilot.mav.set_mode_send(
            1,  # the SITL's sysid (start_sitl's default)
            mavutil.mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
            c.COPTER_MODE_GUIDED,
        )
        try:
            v.wait(lambda: v.mode == c.COPTER_MODE_GUIDED, 1.5 / k, "GUIDED")
            return
        except SystemExit:
            if time.monotonic() > end_s:
                raise


def _report(samples: list[Sample], count: int, k: float, period_ms: int) -> int:
    if not samples:
        print("bench_commands: no sample")
        return 1
    print(
        f"abort on loopback: {len(samples)} of {count} aborts (fplir-sitl at speed-up {k:g}, "
        f"fplir-companion run over MAVLink, zenoh tcp, telemetry.commander.send_command; "
        f"positions every {period_ms} ms of vehicle time, the resolution of the braking figures)"
    )
    print(_line("acknowledged", [s.ack_s for s in samples], "wall, session opened"))
    print(_line("braking after arrival", [s.arrival_to_brake_s for s in samples], "vehicle"))
    print(_line("braking after the send", [s.send_to_brake_s for s in samples], "vehicle"))
    ack99 = _percentile([s.ack_s for s in samples], 0.99)
    brake99 = _percentile([s.arrival_to_brake_s for s in samples], 0.99)
    ok = ack99 <= GOAL_S and brake99 <= GOAL_S
    print(
        f"goal: p99 acknowledged {1000 * ack99:.0f} ms and braking {1000 * brake99:.0f} ms "
        f"after arrival, each <= {1000 * GOAL_S:.0f} ms: {'PASS' if ok else 'FAIL'} "
        f"(braking: speed {1000 * BRAKE_DROP_M_S:.0f} mm/s below the speed at the reference "
        "position)"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
