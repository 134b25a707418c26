"""Progress of the long commands (``cli.progress``): the plain lines off a terminal and their
cadence, the ETA from the expected flight time against the vehicle time flown, the bar on a
terminal (a rich console forced to be one), and where ``demo`` says its telemetry goes."""

from __future__ import annotations

import io
import itertools
import json
import re
from dataclasses import replace

import pytest
from rich.console import Console

from fplir_companion.cli import progress as prog
from fplir_companion.cli.main import main
from fplir_companion.cli.progress import (
    PLAIN_PERIOD_S,
    CountProgress,
    FlightProgress,
    FlightSample,
    Pace,
    PlainCadence,
    Remaining,
    StepTime,
    clock_text,
    parse_line,
    path_plan,
)
from fplir_companion.cli.session import telemetry_line
from fplir_companion.files.config import CompanionConfig, ZenohConfig
from fplir_companion.guidance.limits import expected_flight_time
from fplir_companion.guidance.params import method_params
from fplir_companion.guidance.path import WaypointPath

#: m:ss as the bar writes an ETA.
ETA = re.compile(r"ETA \d+:\d\d")
_ANSI = re.compile(r"\x1b\[[0-9;?]*[A-Za-z]")


def plain(text: str) -> str:
    """A terminal's output without its escape sequences."""
    return _ANSI.sub("", text)


def service_line(t_s: float, phase: str, segment: str, vehicle: str = "") -> str:
    """A line as ``service.path_service`` writes it (its ``_progress_line``)."""
    line = f"t={t_s:6.1f} s  {phase:<13} mode=GUIDED   segment={segment:<5} error=0.001 m"
    return f"{vehicle:<7} {line}" if vehicle else line


def read(line: str) -> FlightSample:
    """``line`` read, which must be a flight's progress line."""
    s = parse_line(line)
    assert s is not None, line
    return s


def cycle_line(t_s: float, phase: str, key: str, label: str) -> str:
    """A line as ``service.cycle_runner`` writes it."""
    return f"t={t_s:6.1f} s  {phase:<13} {key} {label}  NED (1.00, 2.00, -3.00)"


def paper_like_flight() -> list[str]:
    """What the service gives for a 4-segment flight of 140 s: a line every 2 s of vehicle
    time (the 82 lines of paper-abc the issue counted, here 71)."""
    lines = [service_line(0.9, "WAIT_HANDOVER", "-")]
    t = 2.9
    while t < 140.0:
        phase = "JOIN" if t < 7.0 else "FOLLOW"
        lines.append(service_line(t, phase, f"{min(4, 1 + int(t // 35))}/4"))
        t += 2.0
    lines.append(service_line(t, "DONE", "4/4"))
    return lines


def test_a_service_line_reads_as_its_vehicle_time_phase_and_segment() -> None:
    s = parse_line(service_line(40.1, "FOLLOW", "2/4"))
    assert s is not None
    assert (s.vehicle, s.t_s, s.phase, s.where, s.step) == (
        "",
        40.1,
        "FOLLOW",
        "segment 2/4",
        "flight",
    )
    s = parse_line(service_line(0.9, "WAIT_HANDOVER", "-"))
    assert s is not None and (s.where, s.step) == ("", "flight")
    s = parse_line(service_line(3.0, "FOLLOW", "1/2", vehicle="fplir3"))
    assert s is not None and (s.vehicle, s.where) == ("fplir3", "segment 1/2")


def test_a_cycle_line_reads_as_its_leg_and_step() -> None:
    s = parse_line(cycle_line(437.2, "WALK", "leg[5]", "walk A2 to 50 m"))
    assert s is not None
    assert (s.t_s, s.phase, s.where, s.detail, s.step) == (
        437.2,
        "WALK",
        "leg[5]",
        "leg[5] walk A2 to 50 m",
        "walk",
    )
    assert parse_line("zenoh router at tcp/127.0.0.1:1; 2 SITLs at speed-up 10") is None


def test_plain_lines_are_the_changes_and_one_every_10_s_of_vehicle_time() -> None:
    lines = paper_like_flight()
    cadence = PlainCadence()
    kept = [x for x in lines if cadence.due(read(x)) is not None]
    print(f"{len(lines)} lines in, {len(kept)} out")
    # Every phase and every segment is announced by its first line.
    firsts: dict[tuple[str, str], str] = {}
    for x in lines:
        s = parse_line(x)
        assert s is not None
        firsts.setdefault((s.phase, s.where), x)
    assert set(firsts.values()) <= set(kept)
    # Otherwise at least PLAIN_PERIOD_S apart, so at most the changes and one per period.
    assert len(kept) <= len(firsts) + 140.0 / PLAIN_PERIOD_S + 1
    assert len(kept) < len(lines) / 3
    times = [read(x).t_s for x in kept]
    assert all(b > a for a, b in itertools.pairwise(times))
    assert kept[-1] == lines[-1]  # DONE


def test_each_vehicle_of_a_fleet_has_its_own_cadence() -> None:
    cadence = PlainCadence()
    a1 = parse_line(service_line(10.0, "FOLLOW", "1/2", "fplir1"))
    a2 = parse_line(service_line(12.0, "FOLLOW", "1/2", "fplir1"))
    b1 = parse_line(service_line(12.0, "FOLLOW", "1/2", "fplir2"))
    assert a1 and a2 and b1
    assert [cadence.due(a1), cadence.due(a2), cadence.due(b1)] == ["change", None, "change"]


def test_off_a_terminal_the_lines_are_the_services_own_and_fewer() -> None:
    out = io.StringIO()
    console = Console(file=out)
    assert not prog.is_live(console)
    lines = paper_like_flight()
    with FlightProgress(
        "paper-abc", lambda: (StepTime("flight", "", 130.0),), 10.0, console
    ) as shown:
        shown.line("zenoh router at tcp/127.0.0.1:7447")
        for x in lines:
            shown.line(x)
        shown.finish(True)
    written = out.getvalue().splitlines()
    assert written[0] == "zenoh router at tcp/127.0.0.1:7447"  # not a flight line: as it is
    assert set(written[1:]) <= set(lines)
    assert 10 <= len(written) - 1 <= 25
    assert "ETA" not in out.getvalue() and "\x1b" not in out.getvalue()


def test_the_eta_is_the_expected_flight_time_less_the_vehicle_time_followed() -> None:
    left = Remaining((StepTime("flight", "", 100.0),))
    assert left.total_s == 100.0
    assert left.update(read(service_line(1.0, "WAIT_HANDOVER", "-"))) == 100.0
    assert left.update(read(service_line(5.0, "JOIN", "1/2"))) == 100.0
    # The path's time runs from the first FOLLOW line, in vehicle time.
    assert left.update(read(service_line(8.0, "FOLLOW", "1/2"))) == 100.0
    assert left.update(read(service_line(48.0, "FOLLOW", "2/2"))) == pytest.approx(60.0)
    assert left.update(read(service_line(130.0, "FOLLOW", "2/2"))) == 0.0
    assert left.update(read(service_line(131.0, "DONE", "2/2"))) == 0.0


def test_a_cycle_eta_follows_its_steps_by_kind_and_leg() -> None:
    plan = (
        StepTime("flight", "leg[1]", 100.0),
        StepTime("landing", "leg[1]", 10.0),
        StepTime("walk", "leg[2]", 50.0),
        StepTime("lift_off", "leg[3]", 5.0),
        StepTime("flight", "leg[4]", 70.0),
    )
    left = Remaining(plan)
    assert left.update(read(service_line(1.0, "WAIT_HANDOVER", "-"))) == 235.0
    assert left.update(read(service_line(3.0, "FOLLOW", "1/4"))) == 235.0
    assert left.update(read(service_line(103.0, "DONE", "4/4"))) == 135.0
    assert left.update(read(cycle_line(104.0, "LAND", "leg[1]", "land A1"))) == 135.0
    assert left.update(read(cycle_line(110.0, "LAND", "leg[1]", "land A1"))) == 129.0
    # The walk of leg[2] starts: the landing's overrun or remainder no longer counts.
    assert left.update(read(cycle_line(120.0, "WALK", "leg[2]", "walk A1"))) == 125.0
    assert left.update(read(cycle_line(170.0, "LIFT_OFF", "leg[3]", "lift A1"))) == 75.0
    # The next flight's lines move it to that flight, not back to the first.
    assert left.update(read(service_line(176.0, "WAIT_HANDOVER", "-"))) == 70.0
    assert left.update(read(service_line(178.0, "FOLLOW", "1/4"))) == 70.0
    assert left.update(read(service_line(208.0, "FOLLOW", "2/4"))) == 40.0
    assert left.update(read(service_line(250.0, "DONE", "4/4"))) == 0.0


def test_a_path_plan_is_checks_expected_flight_time() -> None:
    path = WaypointPath(
        "l", ((0.0, 0.0, -1.0), (10.0, 0.0, -1.0), (10.0, 5.0, -1.0)), speed_m_s=0.5
    )
    params = method_params("improved", 0.5)
    (step,) = path_plan(path, params)
    assert step.expected_s == expected_flight_time(path, params).total_s
    assert 25.0 < step.expected_s < 35.0  # 15 m at 0.5 m/s, corner and final approach


def test_the_pace_is_measured_in_vehicle_seconds_per_wall_second() -> None:
    now = [100.0]
    pace = Pace(20.0, clock=lambda: now[0])
    assert pace.update(5.0) == 20.0  # nothing measured yet: the speed-up
    now[0] = 102.0
    assert pace.update(25.0) == pytest.approx(10.0)  # 20 s of vehicle time in 2 s


def test_clock_text() -> None:
    assert [clock_text(x) for x in (0.0, 4.4, 59.6, 61.0, 3725.0, -3.0)] == [
        "0:00",
        "0:04",
        "1:00",
        "1:01",
        "1:02:05",
        "0:00",
    ]


def test_on_a_terminal_a_bar_with_the_phase_and_an_eta() -> None:
    out = io.StringIO()
    console = Console(file=out, force_terminal=True, width=120)
    assert prog.is_live(console)
    now = [0.0]

    def clock() -> float:
        now[0] += 0.1  # 0.1 s of wall time between lines: 2 s of vehicle time each, x20
        return now[0]

    lines = paper_like_flight()
    with FlightProgress(
        "paper-abc", lambda: (StepTime("flight", "", 130.0),), 20.0, console, clock
    ) as shown:
        for x in lines[:40]:
            shown.line(x)
        shown.refresh()
        mid = plain(out.getvalue())
        for x in lines[40:]:
            shown.line(x)
        shown.finish(True)
    text = plain(out.getvalue())
    assert "paper-abc  FOLLOW        segment 3/4" in mid
    etas = ETA.findall(mid)
    assert etas and etas[-1] != "ETA 0:00", etas
    # Half-way through the path (t = 78.9 s, following since 8.9 s): 60 s of vehicle time left
    # of 130, at the measured pace of 20 s per s: 0:03.
    assert "ETA 0:03" in mid
    assert "DONE" in text and "100%" in text and "ETA 0:00" in text
    # The changes are printed above the bar, the periodic lines are not.
    assert service_line(36.9, "FOLLOW", "2/4") in text
    assert service_line(18.9, "FOLLOW", "1/4") not in text


def test_count_progress_on_a_terminal_and_off() -> None:
    out = io.StringIO()
    with CountProgress("compare x (sitl)", 2, Console(file=out, force_terminal=True)) as c:
        for m in ("traditional", "improved"):
            c.doing(m)
            c.advance()
    assert "compare x (sitl)  improved" in out.getvalue() and "2/2" in out.getvalue()
    assert ETA.search(out.getvalue())
    plain = io.StringIO()
    with CountProgress("compare x (sitl)", 2, Console(file=plain), plain=True) as c:
        for m in ("traditional", "improved"):
            c.doing(m)
            c.advance()
    assert plain.getvalue().splitlines() == [
        "compare x (sitl): traditional (1/2)",
        "compare x (sitl): improved (2/2)",
    ]
    quiet = io.StringIO()
    with CountProgress("bench", 3, Console(file=quiet)) as c:
        c.doing("rounds")
        c.advance()
    assert quiet.getvalue() == ""


def test_compare_off_a_terminal_prints_what_it_printed(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["compare", "--methods", "improved", "--json"]) == 0
    captured = capsys.readouterr()
    lines = captured.out.strip().splitlines()
    assert lines[0] == "path paper-abc: 5 waypoints, model kinematic"
    assert json.loads(lines[-1])["runs"][0]["method"] == "improved"
    assert captured.err == ""


def test_compare_json_puts_its_bar_on_stderr_never_in_the_json(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    bar = io.StringIO()
    streams: list[bool] = []

    def console_for(json_output: bool) -> Console:
        streams.append(json_output)
        return Console(file=bar, force_terminal=True, width=100)

    monkeypatch.setattr(prog, "console_for", console_for)
    assert main(["compare", "--methods", "traditional,improved", "--json"]) == 0
    out = capsys.readouterr().out
    assert streams == [True]  # --json: the progress console is standard error's
    assert "compare paper-abc (kinematic)" in bar.getvalue() and "2/2" in bar.getvalue()
    assert "━" not in out and "ETA" not in out
    assert [r["method"] for r in json.loads(out.strip().splitlines()[-1])["runs"]] == [
        "traditional",
        "improved",
    ]


def test_demo_says_telemetry_is_off_and_how_to_turn_it_on() -> None:
    cfg = CompanionConfig()
    off = replace(cfg, zenoh=replace(cfg.zenoh, enabled=False))
    line = telemetry_line(off, None)
    assert line.startswith("telemetry: off") and "--config" in line
    assert "[zenoh] enabled = true" in line
    line = telemetry_line(off, "my.toml")
    assert line.startswith("telemetry: off") and "my.toml" in line


def test_demo_says_where_its_telemetry_is_published() -> None:
    cfg = replace(
        CompanionConfig(),
        vehicle_id="fplir7",
        zenoh=ZenohConfig(listen=("tcp/127.0.0.1:17447",)),
    )
    line = telemetry_line(cfg, "c.toml")
    assert "tcp/127.0.0.1:17447" in line and "fplir/fplir7/" in line
    assert "watch --connect tcp/127.0.0.1:17447" in line
    client = replace(
        cfg, zenoh=ZenohConfig(mode="client", listen=(), connect=("tcp/10.0.0.2:7447",))
    )
    assert "connected to tcp/10.0.0.2:7447" in telemetry_line(client, "c.toml")
