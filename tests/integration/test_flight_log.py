"""The onboard flight log end to end: a ``demo`` flight in the SITL writes an MCAP file into
``$STATE_DIRECTORY`` that ``plot`` draws; a log directory that cannot be used is one line and
the flight completes; ``watch --record FILE.mcap`` records a vehicle over zenoh."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import threading
from pathlib import Path

import pytest

from fplir_companion.cli.main import main as cli_main
from fplir_companion.telemetry.publisher import ZenohTelemetry
from tests.integration.sitl_helpers import write_path
from tests.integration.zenoh_helpers import free_endpoint, peer_config, publish_until

pytestmark = pytest.mark.integration

mcap_reader = pytest.importorskip("mcap.reader")

#: A short L: two legs of 1.5 m at 2 m height.
WAYPOINTS = [(0.0, 0.0, -2.0), (1.5, 0.0, -2.0), (1.5, 1.5, -2.0)]


def demo(
    tmp_path: Path, state_directory: Path, config: Path | None = None
) -> subprocess.CompletedProcess[str]:
    path = write_path(tmp_path, WAYPOINTS, 0.5, name="short-l")
    env = {**os.environ, "STATE_DIRECTORY": str(state_directory)}
    argv = ["demo", "--path", str(path), "--json", "--speedup", "20"]
    if config is not None:
        argv += ["--config", str(config)]
    return subprocess.run(
        [sys.executable, "-m", "fplir_companion", *argv],
        capture_output=True,
        text=True,
        timeout=150,
        env=env,
    )


@pytest.mark.timeout(180)
def test_a_demo_flight_leaves_a_log_that_plot_draws(tmp_path: Path) -> None:
    logs = tmp_path / "state"
    proc = demo(tmp_path, logs)
    assert proc.returncode == 0, proc.stderr[-2000:]
    summary = json.loads(proc.stdout.strip().splitlines()[-1])
    assert summary["completed"] is True
    assert "flight log off" not in proc.stderr
    (file,) = sorted(logs.glob("fplir1-*-001.mcap"))
    with file.open("rb") as f:
        reader = mcap_reader.make_reader(f)
        stats = reader.get_summary().statistics
        every = [(ch, m) for _, ch, m in reader.iter_messages()]
    messages = [(ch.topic, json.loads(m.data)) for ch, m in every if ch.message_encoding == "json"]
    # Beside them the live view's 3-D scene: the plan the service published (its path drawn)
    # and a pose per state.
    scene = [ch.topic for ch, _ in every if ch.message_encoding != "json"]
    assert scene.count("/fplir/fplir1/scene") >= 1
    topics = {t for t, _ in messages}
    assert topics >= {"/fplir/fplir1/path", "/fplir/fplir1/state", "/fplir/fplir1/guidance"}
    assert "/fplir/fplir1/events" in topics
    (plan,) = [p for t, p in messages if t == "/fplir/fplir1/path"]
    assert plan["flights"][0]["waypoints_ned_m"] == [list(w) for w in WAYPOINTS]
    states = [p for t, p in messages if t == "/fplir/fplir1/state"]
    # At telemetry_rate_hz (10) of vehicle time over the whole flight, take-off included.
    assert len(states) >= 10 * summary["duration_s"]
    assert states[-1]["pos_ned_m"] == pytest.approx([1.5, 1.5, -2.0], abs=0.15)
    events = [p["event"] for t, p in messages if t == "/fplir/fplir1/events"]
    assert {"phase", "waypoint"} <= set(events)
    guid = [p for t, p in messages if t == "/fplir/fplir1/guidance"]
    assert all(len(g["vel_sp_ned_m_s"]) == 3 for g in guid)
    assert scene.count("/fplir/fplir1/pose") == len(states)
    assert stats.message_count == len(every)
    assert stats.message_start_time <= stats.message_end_time
    out = tmp_path / "figs"
    assert cli_main(["plot", str(file), "--out", str(out)]) == 0
    (png,) = out.glob("*.png")
    assert png.name == f"{file.stem}-fplir1.png" and png.stat().st_size > 10_000


@pytest.mark.timeout(180)
def test_a_log_directory_under_a_file_is_one_line_and_the_flight_completes(
    tmp_path: Path,
) -> None:
    # As root no file mode stops a write; a directory path under a regular file does.
    blocker = tmp_path / "not-a-dir"
    blocker.write_text("x", encoding="utf-8")
    proc = demo(tmp_path, blocker / "log")
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert json.loads(proc.stdout.strip().splitlines()[-1])["completed"] is True
    (line,) = [x for x in proc.stderr.splitlines() if "flight log" in x]
    assert line.startswith(f"flight log off: cannot use {blocker / 'log'} as its directory")
    assert "guidance goes on" in line
    assert "Traceback" not in proc.stderr


@pytest.mark.timeout(60)
def test_watch_records_a_vehicle_as_mcap(tmp_path: Path) -> None:
    endpoint = free_endpoint()
    tel = ZenohTelemetry.open(peer_config(endpoint), "rec1")
    state = {"pos_ned_m": [0.5, 1.0, -2.0], "vel_ned_m_s": [0.2, 0.0, 0.0], "mode": "GUIDED"}
    state |= {"attitude_rad": [0.0, 0.0, 0.1], "armed": True, "phase": "FOLLOW"}
    guidance = {"segment": 1, "d_e_m": 0.03, "h_e_m": -0.01, "proj_ned_m": [0.5, 1.0, -2.0]}
    stop = threading.Event()
    flyer = publish_until(tel, stop, state, guidance)
    record = tmp_path / "ground.mcap"
    try:
        argv = ["watch", "--connect", endpoint, "--once", "--json", "--timeout", "10"]
        rc = cli_main([*argv, "--record", str(record)])
    finally:
        stop.set()
        flyer.join(5.0)
        tel.close()
    assert rc == 0
    with record.open("rb") as f:
        reader = mcap_reader.make_reader(f)
        summary = reader.get_summary()
        messages = [
            (ch.topic, json.loads(m.data))
            for _, ch, m in reader.iter_messages()
            if ch.message_encoding == "json"
        ]
    names = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}
    assert names["/fplir/rec1/state"] == "fplir.State"
    assert names["/fplir/rec1/alive"] == "fplir.Alive"
    assert ("/fplir/rec1/alive", {"alive": True, "vehicle_id": "rec1"}) in messages
    states = [p for t, p in messages if t == "/fplir/rec1/state"]
    assert states and states[0]["pos_ned_m"] == [0.5, 1.0, -2.0]
    assert states[0]["vehicle_id"] == "rec1" and states[0]["mode"] == "GUIDED"
    # Recorded again into the same file: refused, one line, exit 2.
    assert cli_main(["watch", "--connect", endpoint, "--once", "--record", str(record)]) == 2
    assert cli_main(["plot", str(record), "--out", str(tmp_path)]) == 0
    assert (tmp_path / "ground-rec1.png").stat().st_size > 0


@pytest.mark.timeout(180)
def test_with_tlog_the_raw_mavlink_traffic_is_kept_beside_the_log(tmp_path: Path) -> None:
    from pymavlink import mavutil

    config = tmp_path / "companion.toml"
    config.write_text("[zenoh]\nenabled = false\n\n[log]\ntlog = true\n", encoding="utf-8")
    logs = tmp_path / "state"
    proc = demo(tmp_path, logs, config)
    assert proc.returncode == 0, proc.stderr[-2000:]
    duration_s = json.loads(proc.stdout.strip().splitlines()[-1])["duration_s"]
    (tlog,) = sorted(logs.glob("fplir1-*-001.tlog"))
    mlog = mavutil.mavlink_connection(str(tlog))
    types: dict[str, int] = {}
    sources: set[tuple[int, int]] = set()
    try:
        while (m := mlog.recv_match()) is not None:
            types[m.get_type()] = types.get(m.get_type(), 0) + 1
            sources.add((m.get_srcSystem(), m.get_srcComponent()))
    finally:
        mlog.close()
    # Both ways: the autopilot's stream in, the service's setpoints and heartbeat out.
    assert types.get("LOCAL_POSITION_NED", 0) >= 10 * duration_s
    assert types.get("SET_POSITION_TARGET_LOCAL_NED", 0) >= 5 * duration_s
    assert (1, 1) in sources and (1, 191) in sources
    assert "BAD_DATA" not in types


@pytest.mark.timeout(180)
def test_trajectory_setpoints_leave_their_position_targets_in_the_log(tmp_path: Path) -> None:
    config = tmp_path / "companion.toml"
    config.write_text(
        '[zenoh]\nenabled = false\n\n[guidance]\nsetpoints = "trajectory"\n', encoding="utf-8"
    )
    logs = tmp_path / "state"
    proc = demo(tmp_path, logs, config)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert json.loads(proc.stdout.strip().splitlines()[-1])["completed"] is True
    (file,) = sorted(logs.glob("fplir1-*-001.mcap"))
    with file.open("rb") as f:
        every = [(ch, m) for _, ch, m in mcap_reader.make_reader(f).iter_messages()]
    messages = [(ch.topic, json.loads(m.data)) for ch, m in every if ch.message_encoding == "json"]
    states = {p["t_s"]: p for t, p in messages if t == "/fplir/fplir1/state"}
    guid = [p for t, p in messages if t == "/fplir/fplir1/guidance"]
    assert len(guid) >= 20
    # Every step sent a position target; the reference runs at most trajectory_lead_max_m
    # (0.3 m) from the vehicle, and it is on the path (the L's legs, or the corner's arc
    # inside them), or joining it from just below (the take-off stops short of 2 m).
    for g in guid:
        target = g["pos_sp_ned_m"]
        assert target is not None and len(target) == 3
        assert -2.05 <= target[2] <= -1.9
        assert -0.05 <= target[0] <= 1.55 and -0.05 <= target[1] <= 1.55
        assert min(abs(target[1]), abs(target[0] - 1.5)) <= 0.3
        state = states.get(g["t_s"])
        if state is not None:
            gap_m = math.dist(target, state["pos_ned_m"])
            assert gap_m <= 0.35
    assert sum(1 for g in guid if g["t_s"] in states) >= 0.9 * len(guid)
