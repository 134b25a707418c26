"""Around the flight log: the ``[log]`` config section, where ``run`` and ``demo`` open the log
(``cli.session``), the tee to zenoh and the log, and ``watch``'s MCAP recorder read back by
``plot``."""

from __future__ import annotations

import logging
import re
from pathlib import Path

import pytest

from fplir_companion.cli.session import open_flight_log, telemetry
from fplir_companion.errors import ConfigError
from fplir_companion.files.config import CompanionConfig, LogConfig, load_config, parse_config
from fplir_companion.files.pathfile import config_dir
from fplir_companion.telemetry.flightlog import FlightLog
from fplir_companion.telemetry.publisher import NullTelemetry
from fplir_companion.telemetry.tee import TeeTelemetry

STATE = {"t_s": 1.5, "pos_ned_m": [1.0, 2.0, -3.0], "vel_ned_m_s": [0.1, 0.0, 0.0]}


def test_the_log_section_defaults_and_the_shipped_file() -> None:
    d = CompanionConfig().log
    assert (d.enabled, d.max_file_mb, d.max_total_mb, d.tlog) == (True, 16.0, 512.0, False)
    assert (d.max_file_bytes, d.max_total_bytes) == (16_000_000, 512_000_000)
    assert load_config(config_dir() / "companion.toml").log == d


def test_the_log_section_is_read() -> None:
    cfg = parse_config(
        {"log": {"enabled": False, "max_file_mb": 2, "max_total_mb": 4.5, "tlog": True}}
    )
    assert cfg.log == LogConfig(enabled=False, max_file_mb=2.0, max_total_mb=4.5, tlog=True)


@pytest.mark.parametrize(
    ("table", "key"),
    [
        ({"max_file_mb": 0.0}, "log.max_file_mb"),
        ({"max_file_mb": 5000.0}, "log.max_file_mb"),
        ({"max_total_mb": 0.1}, "log.max_total_mb"),
        ({"max_file_mb": 10.0, "max_total_mb": 19.0}, "log.max_total_mb"),
        ({"tlog": "yes"}, "log.tlog"),
        ({"directory": "/var/log"}, "log.directory"),
    ],
)
def test_a_bad_log_key_names_the_file_and_key(table: dict[str, object], key: str) -> None:
    with pytest.raises(ConfigError, match=rf"^c\.toml: {re.escape(key)}: "):
        parse_config({"log": table}, source="c.toml")


def test_no_state_directory_is_one_info_line_and_no_log(
    caplog: pytest.LogCaptureFixture,
) -> None:
    caplog.set_level(logging.INFO)
    assert open_flight_log(CompanionConfig(), None) is None
    (line,) = [r.getMessage() for r in caplog.records]
    assert line.startswith("flight log off: no state directory (STATE_DIRECTORY is not set")


def test_a_log_turned_off_in_the_config_is_one_info_line(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    caplog.set_level(logging.INFO)
    cfg = parse_config({"log": {"enabled": False}}, source="c.toml")
    assert open_flight_log(cfg, tmp_path) is None
    assert [r.getMessage() for r in caplog.records] == [
        "flight log off: log.enabled = false in c.toml"
    ]
    assert list(tmp_path.iterdir()) == []


def test_the_session_telemetry_tees_into_the_log_in_the_state_directory(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from dataclasses import replace

    from fplir_companion.telemetry.ground import load_recording

    monkeypatch.setenv("STATE_DIRECTORY", str(tmp_path))
    cfg = CompanionConfig()
    cfg = replace(cfg, zenoh=replace(cfg.zenoh, enabled=False))
    with telemetry(cfg, {"name": "p", "flights": []}) as tel:
        assert isinstance(tel, TeeTelemetry)
        tel.publish_state(STATE)
    (file,) = tmp_path.glob("fplir1-*-001.mcap")
    assert load_recording(file)["fplir1"].pos_ned_m == [(1.0, 2.0, -3.0)]


def test_the_tee_feeds_both_and_the_status_carries_the_log_counters(tmp_path: Path) -> None:
    primary = NullTelemetry()
    fl = FlightLog(tmp_path, "t1", 10**6, 10**7)
    tee = TeeTelemetry(primary, fl)
    tee.publish_state(STATE)
    tee.publish_guidance({"t_s": 1.5, "d_e_m": 0.1})
    tee.publish_event({"t_s": 1.5, "event": "join", "detail": ""})
    tee.set_status({"phase": "FOLLOW", "setpoints_sent": 12})
    assert primary.status["phase"] == "FOLLOW"
    assert set(primary.status["flight_log"]) == {
        "written",
        "dropped",
        "errors",
        "queued",
        "files",
        "on",
    }
    tee.close()
    stats = tee.stats()
    assert stats["published"] == 3
    assert (stats["log_written"], stats["log_dropped"], stats["log_on"]) == (3, 0, 1)


def test_watch_s_mcap_recorder_is_read_back_by_plot(tmp_path: Path) -> None:
    pytest.importorskip("mcap")
    pytest.importorskip("matplotlib")
    from fplir_companion.cli.main import main as cli_main
    from fplir_companion.telemetry.recordings import McapRecorder, mcap_records

    clock = iter(range(10**18, 10**18 + 10**9, 1000))
    file = tmp_path / "flight.mcap"
    rec = McapRecorder(file, clock_ns=lambda: next(clock))
    rec.write("fplir/v7/alive", {"alive": True})
    for i in range(30):
        rec.write("fplir/v7/state", {**STATE, "t_s": 0.1 * i, "vehicle_id": "v7"})
        rec.write("fplir/v7/guidance", {"t_s": 0.1 * i, "d_e_m": 0.01, "h_e_m": 0.0})
    rec.write("other/key", {"x": 1})  # not a vehicle's: left out
    rec.flush()
    rec.close()
    assert rec.lines == 61
    records = list(mcap_records(file))
    assert records[0] == ("fplir/v7/alive", {"alive": True, "vehicle_id": "v7"})
    assert records[1] == ("fplir/v7/state", {**STATE, "t_s": 0.0, "vehicle_id": "v7"})
    assert len(records) == 61
    with pytest.raises(ConfigError, match="exists: an MCAP file cannot be appended to"):
        McapRecorder(file)
    assert cli_main(["plot", str(file), "--out", str(tmp_path / "figs")]) == 0
    assert (tmp_path / "figs" / "flight-v7.png").stat().st_size > 0


def test_plot_of_a_missing_mcap_is_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from fplir_companion.cli.main import main as cli_main

    missing = tmp_path / "none.mcap"
    assert cli_main(["plot", str(missing)]) == 2
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert str(missing) in line and "cannot read the file" in line


def test_a_mission_s_log_plan_holds_every_flight_of_its_cycle() -> None:
    from fplir_companion.cli.mission_demo import log_plan
    from fplir_companion.mission.plan import PlannedFlight
    from fplir_companion.service.planning import plan_mission_file

    cfg = load_config(config_dir() / "companion.toml")
    mission, plan = plan_mission_file(cfg, config_dir() / "missions" / "two-spans.toml")
    flights = [s for s in plan if isinstance(s, PlannedFlight)]
    payload = log_plan(mission.name, plan)
    assert payload["name"] == mission.name
    assert [f["label"] for f in payload["flights"]] == [s.label for s in flights]
    assert payload["flights"][0]["waypoints_ned_m"] == [
        list(w) for w in flights[0].path.waypoints_ned_m
    ]
    assert len(flights) >= 2 and len(plan) > len(flights)  # landings, walks: not flights


def test_watch_s_mcap_recording_where_it_cannot_be_written_is_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from fplir_companion.cli.main import main as cli_main

    blocker = tmp_path / "file"
    blocker.write_text("x", encoding="utf-8")
    target = blocker / "flight.mcap"
    # Refused before any zenoh session: the endpoint is never dialled.
    assert cli_main(["watch", "--once", "--record", str(target)]) == 2
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert line.startswith(f"fplir-companion: --record: cannot write {target}: ")
