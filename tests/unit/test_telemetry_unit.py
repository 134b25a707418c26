"""The telemetry queue, its JSON and the ground-station table, with fake sinks (no sockets)."""

from __future__ import annotations

import json
import math
import threading
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from fplir_companion.cli.format import format_vehicles
from fplir_companion.cli.main import main as cli_main
from fplir_companion.errors import ConfigError
from fplir_companion.files.config import TlsConfig, ZenohConfig
from fplir_companion.telemetry import ground
from fplir_companion.telemetry.publisher import (
    NullTelemetry,
    QueuedTelemetry,
    QueueOptions,
    SinkUnreachable,
    Telemetry,
    encode_payload,
    key_expr,
    zenoh_config,
)

pytestmark = pytest.mark.timeout(20)

FAST = QueueOptions(capacity=8, close_timeout_s=1.0, retry_initial_s=0.01, retry_max_s=0.02)


class FakeSink:
    """Records what the worker delivers; ``gate`` (when given) holds every put until set."""

    def __init__(self, gate: threading.Event | None = None, fail_on: str | None = None) -> None:
        self.gate = gate
        self.fail_on = fail_on
        self.got: list[tuple[str, dict[str, Any]]] = []
        self.in_put = threading.Event()
        self.closed = False
        self.cv = threading.Condition()

    def put(self, channel: str, data: bytes) -> None:
        self.in_put.set()
        if self.gate is not None:
            assert self.gate.wait(5.0), "test gate never opened"
        msg = json.loads(data.decode("utf-8"))
        if self.fail_on is not None and msg.get("tag") == self.fail_on:
            raise RuntimeError("link hiccup")
        with self.cv:
            self.got.append((channel, msg))
            self.cv.notify_all()

    def close(self) -> None:
        self.closed = True

    def wait_for(self, pred: Callable[[], bool], timeout_s: float = 5.0) -> bool:
        with self.cv:
            return self.cv.wait_for(pred, timeout_s)


def _factory(sink: FakeSink) -> Callable[[Callable[[], bytes]], FakeSink]:
    return lambda _status: sink


@pytest.fixture
def sink() -> FakeSink:
    return FakeSink()


@pytest.fixture
def tel(sink: FakeSink) -> Iterator[QueuedTelemetry]:
    t = QueuedTelemetry("v1", _factory(sink), FAST)
    yield t
    t.close()


# ------------------------------------------------------------------------------ encoding


def test_encode_adds_vehicle_id_and_is_utf8_json() -> None:
    data = encode_payload({"t_s": 1.5, "mode": "GUIDÉ", "pos_ned_m": (1.0, 2.0, -3.0)}, "v1")
    assert json.loads(data.decode("utf-8")) == {
        "t_s": 1.5,
        "mode": "GUIDÉ",
        "pos_ned_m": [1.0, 2.0, -3.0],
        "vehicle_id": "v1",
    }


def test_encode_vehicle_id_wins_over_payload() -> None:
    assert json.loads(encode_payload({"t_s": 0.0, "vehicle_id": "other"}, "v1"))["vehicle_id"] == (
        "v1"
    )


def test_encode_non_finite_become_null() -> None:
    msg = json.loads(
        encode_payload({"t_s": 0.0, "vel_sp_ned_m_s": [math.nan, 1.0, math.inf]}, "v1")
    )
    assert msg["vel_sp_ned_m_s"] == [None, 1.0, None]


def test_encode_numpy_values() -> None:
    msg = json.loads(
        encode_payload({"t_s": np.float64(2.0), "pos_ned_m": np.array([1.0, np.nan, 3.0])}, "v1")
    )
    assert msg["t_s"] == 2.0
    assert msg["pos_ned_m"] == [1.0, None, 3.0]


def test_encode_rejects_unknown_objects() -> None:
    with pytest.raises(TypeError, match="object is not JSON serialisable"):
        encode_payload({"t_s": 0.0, "x": object()}, "v1")


# ------------------------------------------------------------------------------ queue


def test_messages_go_to_their_channels_in_order(tel: QueuedTelemetry, sink: FakeSink) -> None:
    tel.publish_state({"t_s": 0.1, "tag": "s"})
    tel.publish_guidance({"t_s": 0.2, "tag": "g"})
    tel.publish_event({"t_s": 0.3, "event": "phase", "detail": "cruise", "tag": "e"})
    assert sink.wait_for(lambda: len(sink.got) == 3)
    assert [(c, m["tag"], m["vehicle_id"]) for c, m in sink.got] == [
        ("state", "s", "v1"),
        ("guidance", "g", "v1"),
        ("events", "e", "v1"),
    ]
    st = tel.stats()
    assert (st["published"], st["dropped"], st["errors"], st["connected"]) == (3, 0, 0, 1)


def test_full_queue_drops_oldest_and_counts() -> None:
    gate = threading.Event()
    sink = FakeSink(gate=gate)
    tel = QueuedTelemetry("v1", _factory(sink), FAST)
    try:
        tel.publish_state({"t_s": 0.0, "i": 0})
        assert sink.in_put.wait(5.0)  # message 0 is held inside the sink
        n_more = FAST.capacity + 5
        for i in range(1, n_more + 1):
            tel.publish_state({"t_s": float(i), "i": i})
        st = tel.stats()
        assert (st["queued"], st["dropped"], st["published"]) == (FAST.capacity, 5, 0)
        gate.set()
        assert sink.wait_for(lambda: len(sink.got) == 1 + FAST.capacity)
        kept = [m["i"] for _, m in sink.got]
        assert kept == [0, *range(n_more - FAST.capacity + 1, n_more + 1)]
        assert tel.stats()["published"] == 1 + FAST.capacity
    finally:
        gate.set()
        tel.close()


def test_bad_payload_is_counted_not_raised(tel: QueuedTelemetry, sink: FakeSink) -> None:
    tel.publish_state({"t_s": 0.0, "x": object()})
    tel.publish_state({"t_s": 1.0, "tag": "ok"})
    assert sink.wait_for(lambda: len(sink.got) == 1)
    assert tel.stats()["errors"] == 1


def test_sink_error_is_counted_and_the_worker_goes_on() -> None:
    sink = FakeSink(fail_on="boom")
    tel = QueuedTelemetry("v1", _factory(sink), FAST)
    try:
        tel.publish_event({"t_s": 0.0, "tag": "boom"})
        tel.publish_event({"t_s": 1.0, "tag": "after"})
        assert sink.wait_for(lambda: len(sink.got) == 1)
        assert sink.got[0][1]["tag"] == "after"
        assert tel.stats()["errors"] == 1
    finally:
        tel.close()


def test_unreachable_sink_is_retried_and_queued_messages_follow() -> None:
    sink = FakeSink()
    attempts: list[int] = []

    def factory(_status: Callable[[], bytes]) -> FakeSink:
        attempts.append(1)
        if len(attempts) < 3:
            raise SinkUnreachable("router down")
        return sink

    tel = QueuedTelemetry("v1", factory, FAST)
    try:
        assert tel.wait_first_attempt(5.0) is None
        for i in range(3):
            tel.publish_state({"t_s": float(i), "i": i})
        assert sink.wait_for(lambda: len(sink.got) == 3)
        assert len(attempts) == 3
        st = tel.stats()
        assert (st["published"], st["errors"], st["connected"]) == (3, 2, 1)
    finally:
        tel.close()


def test_fatal_open_error_is_reported() -> None:
    def factory(_status: Callable[[], bytes]) -> FakeSink:
        raise ConfigError("[zenoh]", "listen", "port in use")

    tel = QueuedTelemetry("v1", factory, FAST)
    err = tel.wait_first_attempt(5.0)
    assert isinstance(err, ConfigError)
    tel.publish_state({"t_s": 0.0})
    tel.close()
    assert tel.stats()["published"] == 0


def test_close_flushes_undeclares_and_is_idempotent(sink: FakeSink) -> None:
    tel = QueuedTelemetry("v1", _factory(sink), FAST)
    for i in range(5):
        tel.publish_event({"t_s": float(i), "event": "x"})
    tel.close()
    tel.close()
    assert len(sink.got) == 5
    assert sink.closed
    tel.publish_state({"t_s": 9.0})  # after close: counted, never raised
    st = tel.stats()
    assert (st["published"], st["dropped"], st["connected"]) == (5, 1, 0)


def test_close_is_bounded_by_a_stuck_sink() -> None:
    gate = threading.Event()  # never opened before close returns
    sink = FakeSink(gate=gate)
    tel = QueuedTelemetry("v1", _factory(sink), QueueOptions(capacity=8, close_timeout_s=0.2))
    tel.publish_state({"t_s": 0.0})
    assert sink.in_put.wait(5.0)
    for i in range(1, 4):
        tel.publish_state({"t_s": float(i)})
    tel.close()  # returns although the worker is stuck in put
    st = tel.stats()
    assert (st["queued"], st["dropped"], st["published"]) == (0, 3, 0)
    gate.set()


def test_status_reply_adds_vehicle_id_time_and_stats() -> None:
    replies: list[Callable[[], bytes]] = []
    sink = FakeSink()

    def factory(status: Callable[[], bytes]) -> FakeSink:
        replies.append(status)
        return sink

    tel = QueuedTelemetry("v1", factory, FAST, clock=lambda: 42.0)
    try:
        assert tel.wait_first_attempt(5.0) is None
        reply = replies[0]
        assert json.loads(reply()) == {
            "t_s": 42.0,
            "vehicle_id": "v1",
            "telemetry": {"published": 0, "dropped": 0, "errors": 0, "queued": 0, "connected": 1},
        }
        status = {"t_s": 3.5, "phase": "cruise", "segment": 2, "d_e_m": 0.01}
        tel.set_status(status)
        status["phase"] = "mutated later"  # the telemetry kept its own copy
        body = json.loads(reply())
        assert (body["t_s"], body["phase"], body["segment"]) == (3.5, "cruise", 2)
        assert body["vehicle_id"] == "v1"
        assert set(body["telemetry"]) >= {"published", "dropped", "errors"}
    finally:
        tel.close()


def test_null_telemetry_counts_and_sends_nothing() -> None:
    t: Telemetry = NullTelemetry()
    t.publish_state({"t_s": 0.0})
    t.publish_guidance({"t_s": 0.0})
    t.publish_event({"t_s": 0.0, "event": "x", "detail": ""})
    t.set_status({"phase": "idle"})
    assert t.stats() == {"published": 3, "dropped": 0, "errors": 0}
    t.close()


def test_capacity_must_be_positive(sink: FakeSink) -> None:
    with pytest.raises(ValueError, match="capacity"):
        QueuedTelemetry("v1", _factory(sink), QueueOptions(capacity=0))


# ------------------------------------------------------------------------------ zenoh config


def test_key_expressions() -> None:
    assert key_expr("fplir7", "state") == "fplir/fplir7/state"


def test_zenoh_config_passes_the_section_through() -> None:
    conf = zenoh_config(
        ZenohConfig(
            mode="client",
            listen=(),
            connect=("tcp/127.0.0.1:7447",),
            multicast_scouting=False,
            tls=TlsConfig(
                ca=Path("/etc/fplir/ca.pem"),
                certificate=Path("/etc/fplir/v.pem"),
                key=Path("/etc/fplir/v-key.pem"),
            ),
        )
    )
    assert json.loads(conf.get_json("mode")) == "client"
    assert json.loads(conf.get_json("connect/endpoints")) == ["tcp/127.0.0.1:7447"]
    assert json.loads(conf.get_json("scouting/multicast/enabled")) is False
    assert json.loads(conf.get_json("transport/link/tls/root_ca_certificate")) == (
        "/etc/fplir/ca.pem"
    )
    assert json.loads(conf.get_json("transport/link/tls/enable_mtls")) is True


@pytest.mark.parametrize(
    ("cfg", "match"),
    [
        (ZenohConfig(listen=("tcp/127.0.0.1:notaport",)), r"\[zenoh\]: listen\[0\]: .*port"),
        (ZenohConfig(connect=("tcp/127.0.0.1:99999",)), r"\[zenoh\]: connect\[0\]: .*0\.\.65535"),
        (ZenohConfig(listen=("tcp/7447",)), r"listen\[0\]: .*HOST:PORT"),
    ],
)
def test_zenoh_config_errors_name_the_key(cfg: ZenohConfig, match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        zenoh_config(cfg)


# ------------------------------------------------------------------------------ ground table


STATE = {
    "t_s": 12.0,
    "pos_ned_m": [1.0, 5.0, -2.0],
    "vel_ned_m_s": [0.3, 0.4, 0.0],
    "attitude_rad": [0.0, 0.0, 1.0],
    "mode": "GUIDED",
    "armed": True,
    "phase": "cruise",
    "vehicle_id": "a",
}
GUIDANCE = {"t_s": 12.0, "segment": 1, "d_e_m": 0.12, "h_e_m": -0.03, "proj_ned_m": [1, 5, -2]}


def test_split_key() -> None:
    assert ground.split_key("fplir/a/state") == ("a", "state")
    assert ground.split_key("other/a/state") is None
    assert ground.split_key("fplir//state") is None


def test_table_rows_from_samples() -> None:
    t = ground.VehicleTable()
    t.set_alive("a", True)
    assert not t.ready()
    t.update("a", "state", STATE, rx_s=100.0)
    t.update("a", "guidance", GUIDANCE, rx_s=100.5)
    t.update("a", "events", {"t_s": 12.1, "event": "waypoint", "detail": "P2"}, rx_s=100.6)
    assert t.ready()
    row = t.snapshot(now_s=101.0)["vehicles"]["a"]
    assert row["alive"] is True
    assert (row["phase"], row["mode"], row["armed"], row["segment"]) == (
        "cruise",
        "GUIDED",
        True,
        1,
    )
    assert row["speed_m_s"] == pytest.approx(0.5)
    assert row["cross_track_m"] == pytest.approx(0.12)
    assert row["vertical_error_m"] == pytest.approx(-0.03)
    assert row["link_age_s"] == pytest.approx(0.4)
    assert row["last_event"] == "waypoint: P2"
    assert row["samples"] == {"state": 1, "guidance": 1, "events": 1}
    text = format_vehicles(t.snapshot(now_s=101.0))
    assert "cruise" in text and "GUIDED" in text and "0.120" in text
    t.set_alive("a", False)
    assert "GONE" in format_vehicles(t.snapshot(now_s=101.0))


def test_table_waits_for_every_live_vehicle() -> None:
    t = ground.VehicleTable()
    t.update("a", "state", STATE, rx_s=0.0)
    t.set_alive("b", True)
    assert not t.ready()
    assert not t.wait_ready(0.01)
    t.update("b", "state", STATE, rx_s=0.0)
    assert t.wait_ready(0.01)


def test_table_vehicle_filter_and_junk() -> None:
    t = ground.VehicleTable(vehicle="a")
    t.update("b", "state", STATE, rx_s=0.0)
    t.update("a", "state", {"t_s": "late", "pos_ned_m": "here", "armed": "yes"}, rx_s=0.0)
    snap = t.snapshot(0.0)["vehicles"]
    assert list(snap) == ["a"]
    assert (snap["a"]["pos_ned_m"], snap["a"]["armed"], snap["a"]["t_s"]) == (None, None, None)


# ------------------------------------------------------------------------------ plot


def _write_recording(path: Path, n: int = 30) -> None:
    with path.open("w", encoding="utf-8") as f:
        f.write(json.dumps({"t_rx_s": 0.0, "key": "fplir/a/alive", "payload": {"alive": True}}))
        f.write("\n")
        for i in range(n):
            t_s = 0.1 * i
            state = {**STATE, "t_s": t_s, "pos_ned_m": [0.02 * i, 5.0 + 0.01 * i, -1.0]}
            guid = {**GUIDANCE, "t_s": t_s, "d_e_m": 0.1 * math.exp(-i / 10)}
            for kind, payload in (("state", state), ("guidance", guid)):
                f.write(json.dumps({"t_rx_s": t_s, "key": f"fplir/a/{kind}", "payload": payload}))
                f.write("\n")


def test_load_recording(tmp_path: Path) -> None:
    rec = tmp_path / "flight.jsonl"
    _write_recording(rec)
    tracks = ground.load_recording(rec)
    assert list(tracks) == ["a"]
    tr = tracks["a"]
    assert len(tr.pos_ned_m) == 30 and len(tr.cross_track_m) == 30
    assert tr.pos_ned_m[1] == pytest.approx((0.02, 5.01, -1.0))
    assert tr.cross_track_m[0] == pytest.approx(0.1)


@pytest.mark.slow
def test_plot_writes_pngs(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rec = tmp_path / "flight.jsonl"
    _write_recording(rec)
    out = tmp_path / "figs"
    assert cli_main(["plot", str(rec), "--out", str(out)]) == 0
    png = out / "flight-a.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "wrote 1 figure" in capsys.readouterr().out


@pytest.mark.slow
def test_plot_with_the_path_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """``plot --path`` draws the path flown (its waypoints, corners a, b ...) as the reference."""
    rec = tmp_path / "flight.jsonl"
    _write_recording(rec)
    flown = tmp_path / "flown.toml"
    flown.write_text(
        'name = "flown"\nframe = "local_ned"\n'
        + "".join(
            f"[[waypoint]]\nnorth_m = {n}\neast_m = {e}\ndown_m = -1.0\n"
            for n, e in ((0.0, 5.0), (0.3, 5.2), (0.6, 5.0))
        ),
        encoding="utf-8",
    )
    out = tmp_path / "figs"
    assert cli_main(["plot", str(rec), "--out", str(out), "--path", str(flown)]) == 0
    assert (out / "flight-a.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "wrote 1 figure" in capsys.readouterr().out


def test_plot_with_a_bad_path_file_is_one_line_and_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    rec = tmp_path / "flight.jsonl"
    _write_recording(rec)
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "bad"\nframe = "local_ned"\n', encoding="utf-8")
    assert cli_main(["plot", str(rec), "--out", str(tmp_path), "--path", str(bad)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "bad.toml" in err[0]
    assert not list(tmp_path.glob("*.png"))


@pytest.mark.parametrize(
    ("content", "match"),
    [
        ('{"key": "fplir/a/state", "payload": {}}\nnot json\n', r"line 2: not JSON"),
        ('["a list"]\n', r"line 1: expected"),
        ('{"key": "fplir/a/guidance", "payload": {"t_s": 0, "d_e_m": 0.1}}\n', "no fplir/"),
        ("", "no fplir/"),
    ],
)
def test_bad_recordings(tmp_path: Path, content: str, match: str) -> None:
    rec = tmp_path / "bad.jsonl"
    rec.write_text(content, encoding="utf-8")
    with pytest.raises(ConfigError, match=match):
        ground.load_recording(rec)


def test_bad_recording_is_one_line_and_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert cli_main(["plot", str(tmp_path / "missing.jsonl")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1
    assert "missing.jsonl" in err[0] and "cannot read" in err[0]


def test_binary_recording(tmp_path: Path) -> None:
    rec = tmp_path / "bin.jsonl"
    rec.write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(ConfigError, match="not UTF-8"):
        ground.load_recording(rec)
