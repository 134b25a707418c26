"""The onboard flight log: what the ``mcap`` package reads back from it (channels, schemas,
counts, log times, payloads), rotation under the total cap, the bounded queue with a writer held
up, and the faults (a directory that is a file, a full disk) that turn it off with one line."""

from __future__ import annotations

import errno
import json
import logging
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any, BinaryIO

import pytest

from fplir_companion.guidance.path import WaypointPath
from fplir_companion.telemetry.flightlog import FlightLog, LogOptions
from fplir_companion.telemetry.logchannels import SCHEMAS, plan_payload

mcap_reader = pytest.importorskip("mcap.reader")

VEHICLE = "fl1"
PATH = WaypointPath("square", ((0.0, 0.0, -2.0), (4.0, 0.0, -2.0), (4.0, 4.0, -2.0)))
PLAN = plan_payload("square", [("path", PATH)])
T0_NS = 1_797_000_000_000_000_000  # 2026-12-11T14:40:00Z


class Clock:
    """A UTC clock (ns) that advances 1 ms at every reading."""

    def __init__(self, start_ns: int = T0_NS) -> None:
        self.now_ns = start_ns
        self.lock = threading.Lock()

    def __call__(self) -> int:
        with self.lock:
            self.now_ns += 1_000_000
            return self.now_ns


def state(i: int) -> dict[str, Any]:
    return {
        "t_s": 0.1 * i,
        "pos_ned_m": [0.01 * i, 0.0, -2.0],
        "vel_ned_m_s": [0.2, 0.0, float("nan")],
        "attitude_rad": [0.0, 0.01, 0.5],
        "mode": "GUIDED",
        "armed": True,
        "phase": "FOLLOW",
    }


def guidance(i: int) -> dict[str, Any]:
    return {
        "t_s": 0.1 * i,
        "segment": 1 + i % 2,
        "proj_ned_m": [0.01 * i, 0.0, -2.0],
        "los_ned_m": [0.5, 0.0, -2.0],
        "d_e_m": 0.001 * i,
        "h_e_m": -0.002,
        "psi_e_rad": 0.0,
        "gamma_e_rad": 0.0,
        "acceptance_radius_m": 0.6,
        "dist_to_wp_m": 3.0,
        "vel_sp_ned_m_s": [0.2, 0.01, 0.0],
        "accel_sp_ned_m_s2": [0.0, 0.0, 0.0],
        "yaw_sp_rad": 0.25,
        # Trajectory setpoints' position target on odd samples, velocity setpoints' null on
        # even ones: both shapes go through the log as they are.
        "pos_sp_ned_m": [0.01 * i + 0.05, 0.0, -2.0] if i % 2 else None,
    }


def read(path: Path) -> tuple[Any, list[tuple[str, int, dict[str, Any]]]]:
    with path.open("rb") as f:
        reader = mcap_reader.make_reader(f)
        summary = reader.get_summary()
        # The JSON channels' payloads; the 3-D scene's (protobuf) are checked by topic.
        messages = [
            (ch.topic, m.log_time, json.loads(m.data))
            for _, ch, m in reader.iter_messages()
            if ch.message_encoding == "json"
        ]
    return summary, messages


def mcap_files(directory: Path) -> list[Path]:
    return sorted(directory.glob("*.mcap"))


def test_the_mcap_reader_reads_back_what_was_published(tmp_path: Path) -> None:
    clock = Clock()
    fl = FlightLog(tmp_path, VEHICLE, 10**6, 10**7, plan=PLAN, clock_ns=clock)
    for i in range(50):
        fl.publish_state(state(i))
        fl.publish_guidance(guidance(i))
    fl.publish_event({"t_s": 5.0, "service_t_s": 4.9, "event": "waypoint", "detail": "2 of 3"})
    last_ns = clock.now_ns
    fl.close()
    assert fl.stats() == {
        "written": 101 + 1,
        "dropped": 0,
        "errors": 0,
        "queued": 0,
        "files": 1,
        "on": 1,
    }
    (file,) = mcap_files(tmp_path)
    assert file.name.startswith(f"{VEHICLE}-20261211T14400") and file.name.endswith("-001.mcap")
    summary, messages = read(file)
    topics = {c.id: c.topic for c in summary.channels.values()}
    schema_of = {c.topic: summary.schemas[c.schema_id] for c in summary.channels.values()}
    assert set(topics.values()) >= {
        f"/fplir/{VEHICLE}/path",
        f"/fplir/{VEHICLE}/state",
        f"/fplir/{VEHICLE}/guidance",
        f"/fplir/{VEHICLE}/events",
    }
    for kind, title in (("state", "fplir.State"), ("guidance", "fplir.Guidance")):
        schema = schema_of[f"/fplir/{VEHICLE}/{kind}"]
        assert (schema.name, schema.encoding) == (title, "jsonschema")
        assert json.loads(schema.data) == SCHEMAS[kind]
    json_ids = {k for k, c in summary.channels.items() if c.message_encoding == "json"}
    # Beside the JSON channels, the live view's 3-D scene (protobuf), so its layout replays
    # the log: the robot's pose and the trace with every state.
    scene_topics = {c.topic for k, c in summary.channels.items() if k not in json_ids}
    assert scene_topics >= {f"/fplir/{VEHICLE}/{t}" for t in ("pose", "trace", "live", "tf")}
    all_counts = summary.statistics.channel_message_counts
    pose_id = next(k for k, t in topics.items() if t == f"/fplir/{VEHICLE}/pose")
    assert all_counts[pose_id] == 50
    counts = {topics[k]: n for k, n in all_counts.items() if k in json_ids}
    assert counts == {
        f"/fplir/{VEHICLE}/path": 1,
        f"/fplir/{VEHICLE}/state": 50,
        f"/fplir/{VEHICLE}/guidance": 50,
        f"/fplir/{VEHICLE}/events": 1,
    }
    # Log times are the publishing times: the plan's at the start, 1 ms apart after it.
    assert summary.statistics.message_start_time == T0_NS + 1_000_000
    assert summary.statistics.message_end_time == last_ns
    states = [p for t, _, p in messages if t.endswith("/state")]
    expected = {**state(7), "vehicle_id": VEHICLE}
    expected["vel_ned_m_s"] = [0.2, 0.0, None]  # NaN is not JSON
    assert states[7] == expected
    guid = [p for t, _, p in messages if t.endswith("/guidance")]
    assert guid[49] == {**guidance(49), "vehicle_id": VEHICLE}
    assert guid[49]["vel_sp_ned_m_s"] == [0.2, 0.01, 0.0] and guid[49]["yaw_sp_rad"] == 0.25
    assert guid[49]["pos_sp_ned_m"] == pytest.approx([0.54, 0.0, -2.0])
    assert guid[48]["pos_sp_ned_m"] is None
    (plan,) = [p for t, _, p in messages if t.endswith("/path")]
    assert plan["flights"][0]["waypoints_ned_m"] == [[0, 0, -2], [4, 0, -2], [4, 4, -2]]
    with file.open("rb") as f:
        meta = {m.name: m.metadata for m in mcap_reader.make_reader(f).iter_metadata()}
    assert meta["fplir.flight_log"]["dropped"] == "0"


def test_files_rotate_and_the_oldest_go_to_keep_the_total_under_the_cap(tmp_path: Path) -> None:
    # An earlier run's file, older than anything this run writes: removed first.
    old = tmp_path / f"{VEHICLE}-20200101T000000Z-001.mcap"
    old.write_bytes(b"\0" * 30_000)
    unrelated = tmp_path / "notes.txt"
    unrelated.write_bytes(b"\0" * 50_000)
    max_file, max_total = 16_000, 120_000
    fl = FlightLog(
        tmp_path,
        VEHICLE,
        max_file,
        max_total,
        plan=PLAN,
        clock_ns=Clock(),
        # 6000 states at once, each with its 3-D scene: the writer is given the time it needs
        # (on the robot they come at 10 Hz).
        options=LogOptions(capacity=100_000, flush_period_s=0.05, close_timeout_s=120.0),
    )
    n = 6000
    for i in range(n):
        fl.publish_state(state(i))
    fl.close()
    stats = fl.stats()
    assert (stats["dropped"], stats["errors"], stats["on"]) == (0, 0, 1)
    opened = fl.paths
    assert len(opened) >= 6, opened
    kept = mcap_files(tmp_path)
    assert not old.exists() and unrelated.exists()
    assert opened[0] not in kept  # the oldest of this run went too
    assert kept == opened[-len(kept) :] and len(kept) >= 2
    assert sum(p.stat().st_size for p in kept) <= max_total
    assert all(p.stat().st_size <= 2 * max_file for p in kept)
    # Every file replays on its own: the path first, then its states, none lost between them.
    seen: list[float] = []
    for p in kept:
        _, messages = read(p)
        assert messages[0][0] == f"/fplir/{VEHICLE}/path"
        seen += [m["t_s"] for t, _, m in messages if t.endswith("/state")]
    assert seen == sorted(seen) and seen[-1] == pytest.approx(0.1 * (n - 1))
    assert len(seen) == round(seen[-1] / 0.1) - round(seen[0] / 0.1) + 1


class HeldOpen:
    """Opens files only once released: the writer thread held up, as by a slow disk."""

    def __init__(self) -> None:
        self.release = threading.Event()
        self.waiting = threading.Event()

    def __call__(self, path: Path) -> BinaryIO:
        self.waiting.set()
        assert self.release.wait(10.0)
        return path.open("xb")


def test_a_full_queue_drops_and_counts_while_the_writer_is_held_up(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    opener = HeldOpen()
    fl = FlightLog(
        tmp_path,
        VEHICLE,
        10**6,
        10**7,
        options=LogOptions(capacity=10),
        open_file=opener,
    )
    assert opener.waiting.wait(10.0)
    for i in range(25):
        fl.publish_state(state(i))
    assert fl.stats()["dropped"] == 15
    assert fl.stats()["queued"] == 10
    opener.release.set()
    fl.close()
    assert fl.stats()["written"] == 10 and fl.stats()["dropped"] == 15
    assert [(r.levelno, r.getMessage()) for r in caplog.records] == [
        (
            logging.WARNING,
            f"flight log: 10 messages in 1 file(s) in {tmp_path}; 15 dropped, 0 errors",
        )
    ]
    (file,) = mcap_files(tmp_path)
    _, messages = read(file)
    assert [m["t_s"] for _, _, m in messages] == pytest.approx([0.1 * i for i in range(10)])


def errors_of(caplog: pytest.LogCaptureFixture) -> list[str]:
    return [r.getMessage() for r in caplog.records if r.levelno >= logging.ERROR]


def test_a_log_directory_that_is_a_file_is_one_error_line_and_the_log_turns_off(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    # As root a read-only mode stops nothing: a directory path that is a regular file does.
    taken = tmp_path / "state"
    taken.write_text("not a directory", encoding="utf-8")
    for directory in (taken, taken / "log"):
        caplog.clear()
        fl = FlightLog(directory, VEHICLE, 10**6, 10**7, plan=PLAN)
        fl.publish_state(state(0))
        fl.close()
        fl.publish_state(state(1))  # after close: counted, never raises
        (line,) = errors_of(caplog)
        assert not [r for r in caplog.records if r.levelno == logging.WARNING]
        assert line.startswith(f"flight log off: cannot use {directory} as its directory: ")
        assert "guidance goes on" in line
        stats = fl.stats()
        assert (stats["on"], stats["errors"], stats["written"]) == (0, 1, 0)
        assert stats["dropped"] >= 2
    assert taken.read_text(encoding="utf-8") == "not a directory"


class FillsUp:
    """A file on a disk with ``room`` bytes left: ENOSPC past them."""

    def __init__(self, path: Path, room: int) -> None:
        self._file = path.open("xb")
        self.room = room

    def write(self, data: Any) -> int:
        if len(data) > self.room:
            raise OSError(errno.ENOSPC, "No space left on device")
        self.room -= len(data)
        return self._file.write(data)

    def seek(self, offset: int, whence: int = 0) -> int:
        return self._file.seek(offset, whence)

    def flush(self) -> None:
        self._file.flush()

    def close(self) -> None:
        self._file.close()


def test_a_full_disk_is_one_error_line_and_the_log_turns_off(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    fl = FlightLog(
        tmp_path,
        VEHICLE,
        10**6,
        10**7,
        plan=PLAN,
        options=LogOptions(flush_period_s=0.01),
        open_file=lambda p: FillsUp(p, 3000),  # type: ignore[arg-type,return-value]
    )
    for i in range(2000):
        fl.publish_state(state(i))
    fl.close()
    (line,) = errors_of(caplog)
    (file,) = mcap_files(tmp_path)
    assert line.startswith(f"flight log off: cannot write {file}: No space left on device")
    assert not [r for r in caplog.records if r.name.startswith("foxglove")]
    stats = fl.stats()
    assert (stats["on"], stats["errors"]) == (0, 1)
    assert stats["written"] + stats["dropped"] == 2001
    assert stats["dropped"] > 0
    assert file.stat().st_size <= 3000


def test_the_tlog_beside_holds_the_frames_as_pymavlink_reads_them(tmp_path: Path) -> None:
    from pymavlink import mavutil

    from fplir_companion.mavlink._dialect import mavlink2

    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    frames = [
        mavlink2.MAVLink_heartbeat_message(2, 3, 217, 4, 4, 3).pack(mav),
        mavlink2.MAVLink_local_position_ned_message(1234, 1.5, -2.0, -3.25, 0.1, 0.2, 0.3).pack(
            mav
        ),
    ]
    opener = HeldOpen()  # the file named (the clock read) before the frames come
    fl = FlightLog(
        tmp_path,
        VEHICLE,
        10**6,
        10**7,
        options=LogOptions(tlog=True),
        clock_ns=Clock(),
        open_file=opener,
    )
    assert opener.waiting.wait(10.0)
    for frame in frames:
        fl.on_raw(frame)
    opener.release.set()
    fl.close()
    (mcap_file,) = mcap_files(tmp_path)
    tlog = mcap_file.with_suffix(".tlog")
    data = tlog.read_bytes()
    assert len(data) == sum(8 + len(f) for f in frames)
    assert int.from_bytes(data[:8], "big") == (T0_NS + 2_000_000) // 1000
    assert data[8 : 8 + len(frames[0])] == frames[0]
    conn = mavutil.mavlink_connection(str(tlog))
    try:
        hb = conn.recv_match(type="HEARTBEAT")
        lp = conn.recv_match(type="LOCAL_POSITION_NED")
    finally:
        conn.close()
    assert (hb.type, hb.autopilot, hb.custom_mode) == (2, 3, 4)
    assert (lp.time_boot_ms, lp.x, lp.z) == (1234, 1.5, -3.25)
    assert lp._timestamp == pytest.approx((T0_NS + 3_000_000) / 1e9)


def test_without_tlog_the_frames_are_ignored(tmp_path: Path) -> None:
    fl = FlightLog(tmp_path, VEHICLE, 10**6, 10**7)
    fl.on_raw(b"\xfd\x00")
    fl.close()
    assert not list(tmp_path.glob("*.tlog"))
    assert fl.stats()["dropped"] == 0


def test_sizes_below_twice_the_file_are_refused(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="at least twice"):
        FlightLog(tmp_path, VEHICLE, 1000, 1999)


@pytest.fixture
def flight_mcap(tmp_path: Path) -> Iterator[Path]:
    fl = FlightLog(tmp_path / "log", VEHICLE, 10**6, 10**7, plan=PLAN, clock_ns=Clock())
    for i in range(40):
        fl.publish_state(state(i))
        fl.publish_guidance(guidance(i))
    fl.close()
    (file,) = mcap_files(tmp_path / "log")
    yield file


def test_the_recording_reader_takes_a_flight_log(flight_mcap: Path) -> None:
    from fplir_companion.telemetry.ground import load_recording

    tracks = load_recording(flight_mcap)
    tr = tracks[VEHICLE]
    assert len(tr.pos_ned_m) == 40 and tr.pos_ned_m[39] == pytest.approx((0.39, 0.0, -2.0))
    assert tr.cross_track_m[10] == pytest.approx(0.010)
    assert tr.t_guid_s[-1] == pytest.approx(3.9)


def test_a_flight_log_cut_short_is_read_up_to_its_last_whole_record(
    flight_mcap: Path, tmp_path: Path
) -> None:
    from fplir_companion.telemetry.recordings import mcap_records

    data = flight_mcap.read_bytes()
    # The footer (29 bytes before the closing magic) says where the summary starts: a file
    # never finished ends before it.
    footer = data[-8 - 29 :]
    summary_start = int.from_bytes(footer[9:17], "little")
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[:summary_start])
    records = list(mcap_records(cut))
    assert len(records) == 81 and records[0][0] == f"fplir/{VEHICLE}/path"
    assert records[-1] == (f"fplir/{VEHICLE}/guidance", {**guidance(39), "vehicle_id": VEHICLE})
    cut.write_bytes(data[: summary_start // 2])  # and with its last chunk cut in two
    assert len(list(mcap_records(cut))) < 81


def test_a_file_that_is_not_mcap_is_one_config_error(tmp_path: Path) -> None:
    from fplir_companion.errors import ConfigError
    from fplir_companion.telemetry.ground import load_recording

    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"certainly not an MCAP file at all")
    with pytest.raises(ConfigError, match=rf"{bad}: not an MCAP file"):
        load_recording(bad)


def test_setpoints_as_sent_go_on_their_own_channel(tmp_path: Path) -> None:
    fl = FlightLog(tmp_path, VEHICLE, 10**6, 10**7)
    sp = {"t_s": 2.0, "vel_ned_m_s": [0.0, 0.0, 0.0], "accel_ned_m_s2": None, "yaw_rad": 0.5}
    fl.publish_setpoint({**sp, "brake": True})
    fl.close()
    (file,) = mcap_files(tmp_path)
    summary, messages = read(file)
    (channel,) = [c for c in summary.channels.values() if c.topic.endswith("/setpoint")]
    assert summary.schemas[channel.schema_id].name == "fplir.Setpoint"
    assert messages == [
        (f"/fplir/{VEHICLE}/setpoint", messages[0][1], {**sp, "brake": True, "vehicle_id": VEHICLE})
    ]
