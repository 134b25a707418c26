"""Restart and resume: the progress file (``service.progress``) and the decisions taken from it
(``mission.resume``, ``MissionLogic.resume_segment``, ``WorkCycle.resume``)."""

from __future__ import annotations

import asyncio
import json
import logging
import os
from dataclasses import replace
from pathlib import Path
from typing import Any, cast

import pytest

from fplir_companion.files.config import SafetyConfig, parse_config
from fplir_companion.guidance.conductors import Conductor
from fplir_companion.guidance.params import for_vehicle, method_params
from fplir_companion.guidance.path import WaypointPath, closest_point
from fplir_companion.guidance.vec import Vec3
from fplir_companion.mavlink import constants as c
from fplir_companion.mavlink.flavour import ARDUPILOT
from fplir_companion.mavlink.messages import ExtendedSysState, Heartbeat, LocalPosition
from fplir_companion.mission.cycle import Command, CyclePhase, LegResult, WorkCycle
from fplir_companion.mission.logic import MissionLogic, Phase
from fplir_companion.mission.plan import PlannedLiftOff, PlannedStep, PlannedWalk
from fplir_companion.mission.resume import (
    BOOT_SLACK_S,
    SCHEMA_VERSION,
    CyclePoint,
    Progress,
    ProgressError,
    cycle_point,
    mismatch,
    older_than_boot,
    parse_progress,
    path_segment,
)
from fplir_companion.service import progress as progress_mod
from fplir_companion.service.planning import plan_mission_file
from fplir_companion.service.progress import (
    PROGRESS_FILE,
    ProgressStore,
    ProgressTracker,
    file_digest,
    open_tracker,
    state_directory,
)
from tests.unit.autopilot_messages import heartbeat

HEIGHT_M = 2.0
#: A path passing near itself: its fourth segment runs back south and ends 0.6 m from the first.
NEAR_ITSELF = WaypointPath(
    "near-itself",
    (
        (0.0, 0.0, -HEIGHT_M),
        (6.0, 0.0, -HEIGHT_M),
        (6.0, 4.0, -HEIGHT_M),
        (3.0, 4.0, -HEIGHT_M),
        (3.0, 0.6, -HEIGHT_M),
        (0.0, 0.6, -HEIGHT_M),
    ),
)
SHORT = str(Path(__file__).parents[1] / "integration" / "data" / "short-cycle.toml")


def progress(**kw: Any) -> Progress:
    base = Progress("path", "near-itself", "d1", boot_ms=100_000, wall_s=1_000.0, segment=3)
    return replace(base, **kw)


class StubLink:
    """What ``ProgressTracker.begin`` reads of a link: the latest messages and the flavour."""

    def __init__(self, hb: Heartbeat | None, lp: LocalPosition | None) -> None:
        self.flavour = ARDUPILOT if hb is not None else None
        self._msgs: dict[type, object] = {Heartbeat: hb, LocalPosition: lp}

    def latest(self, kind: type) -> object:
        return self._msgs.get(kind)


class Pings:
    def __init__(self) -> None:
        self.n = 0

    def watchdog(self) -> None:
        self.n += 1


# --- the store -----------------------------------------------------------------------------


def test_round_trip(tmp_path: Path) -> None:
    store = ProgressStore(tmp_path / "state")  # created on the first write
    p = progress(
        kind="mission",
        step=2,
        step_key="leg[2]",
        phase="WALK",
        done=("leg[1]", "leg[1]"),
        results=(LegResult("leg[1]", "land A1", "lateral_error_m", 0.012, 0.05),),
        hover_accel_ne_m_s2=(0.25, -0.5),
        segment=None,
    )
    store.write(p)
    assert store.read() == p
    assert json.loads((tmp_path / "state" / PROGRESS_FILE).read_text())["schema"] == SCHEMA_VERSION
    store.remove()
    assert store.read() is None
    store.remove()  # nothing there: nothing to do


@pytest.mark.parametrize("fail_in", ["fsync", "replace"])
def test_a_crash_mid_write_leaves_the_old_file(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, fail_in: str
) -> None:
    store = ProgressStore(tmp_path)
    old = progress(segment=1)
    store.write(old)
    before = store.path.read_bytes()

    def crash(*_a: object) -> None:
        raise KeyboardInterrupt  # the process is interrupted here, not a handled error

    monkeypatch.setattr(progress_mod.os, fail_in, crash)
    with pytest.raises(KeyboardInterrupt):
        store.write(progress(segment=2))
    monkeypatch.undo()
    assert store.path.read_bytes() == before
    assert store.read() == old
    # The half-written temporary file is gone too.
    assert sorted(os.listdir(tmp_path)) == [PROGRESS_FILE]


def test_a_process_killed_before_the_rename_leaves_only_a_stray_temporary(tmp_path: Path) -> None:
    """A SIGKILL cannot run the clean-up: the temporary file stays, and is never read."""
    store = ProgressStore(tmp_path)
    store.write(progress(segment=1))
    (tmp_path / ".progress.abc.tmp").write_text('{"schema": 1, "kind": "pa')  # cut short
    assert store.read() == progress(segment=1)


def run_begin(tracker: ProgressTracker, link: StubLink) -> Progress | None:
    return asyncio.run(tracker.begin(cast(Any, link), Pings()))


def lp_at(boot_ms: int) -> LocalPosition:
    return LocalPosition(boot_ms, (3.0, 0.2, -HEIGHT_M), (0.0, 0.0, 0.0))


def tracker_in(tmp_path: Path, digest: str = "d1") -> ProgressTracker:
    return ProgressTracker(ProgressStore(tmp_path), "path", "near-itself", digest)


def warnings_of(caplog: pytest.LogCaptureFixture) -> list[str]:
    return [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]


@pytest.mark.parametrize(
    ("content", "reason"),
    [
        ("{not json", "is not JSON"),
        ("[1, 2]", "not a JSON object"),
        (json.dumps({**progress().to_json(), "schema": SCHEMA_VERSION + 1}), "is newer than"),
        (json.dumps({**progress().to_json(), "segment": "four"}), "segment 'four'"),
        (json.dumps({k: v for k, v in progress().to_json().items() if k != "digest"}), "'digest'"),
        (json.dumps({**progress().to_json(), "digest": "other"}), "has changed since"),
        (json.dumps({**progress().to_json(), "name": "other"}), "not of 'near-itself'"),
        (json.dumps({**progress().to_json(), "kind": "mission"}), "progress of a mission"),
    ],
)
def test_a_file_that_does_not_apply_is_ignored_with_one_warning(
    tmp_path: Path, caplog: pytest.LogCaptureFixture, content: str, reason: str
) -> None:
    (tmp_path / PROGRESS_FILE).write_text(content)
    tracker = tracker_in(tmp_path)
    with caplog.at_level(logging.INFO):
        got = run_begin(tracker, StubLink(heartbeat(), lp_at(200_000)))
    tracker.close()
    assert got is None
    (line,) = warnings_of(caplog)
    assert str(tmp_path / PROGRESS_FILE) in line and reason in line, line
    # And nothing of it reaches the flight.
    logic = make_logic()
    asyncio.run(tracker.resume_flight(cast(Any, StubLink(heartbeat(), None)), Pings(), logic))
    assert logic.resume_segment is None


@pytest.mark.parametrize(
    ("boot_ms", "wall_s", "reason"),
    [
        (50_000, 1_010.0, "its clock is at 50.0 s, 100.0 s at the save"),
        (120_000, 1_100.0, "its clock advanced 20.0 s since the save, the wall clock 100.0 s"),
    ],
)
def test_a_progress_older_than_the_autopilot_boot_is_ignored(
    tmp_path: Path,
    caplog: pytest.LogCaptureFixture,
    monkeypatch: pytest.MonkeyPatch,
    boot_ms: int,
    wall_s: float,
    reason: str,
) -> None:
    ProgressStore(tmp_path).write(progress())
    monkeypatch.setattr(progress_mod.time, "time", lambda: wall_s)
    tracker = tracker_in(tmp_path)
    with caplog.at_level(logging.INFO):
        assert run_begin(tracker, StubLink(heartbeat(), lp_at(boot_ms))) is None
    tracker.close()
    (line,) = warnings_of(caplog)
    assert str(tmp_path / PROGRESS_FILE) in line and reason in line, line


def test_no_autopilot_clock_within_the_bound_ignores_the_progress(
    tmp_path: Path, caplog: pytest.LogCaptureFixture, monkeypatch: pytest.MonkeyPatch
) -> None:
    ProgressStore(tmp_path).write(progress())
    monkeypatch.setattr(progress_mod, "BEGIN_TIMEOUT_S", 0.0)
    tracker = tracker_in(tmp_path)
    with caplog.at_level(logging.INFO):
        assert run_begin(tracker, StubLink(None, None)) is None
    tracker.close()
    (line,) = warnings_of(caplog)
    assert "no autopilot HEARTBEAT and LOCAL_POSITION_NED" in line


def test_the_same_boot_resumes_the_saved_segment_once(
    tmp_path: Path, caplog: pytest.LogCaptureFixture, monkeypatch: pytest.MonkeyPatch
) -> None:
    ProgressStore(tmp_path).write(progress())
    monkeypatch.setattr(progress_mod.time, "time", lambda: 1_012.0)
    tracker = tracker_in(tmp_path)
    link = StubLink(heartbeat(), lp_at(113_000))  # 13 s later on both clocks
    with caplog.at_level(logging.INFO):
        assert run_begin(tracker, link) == progress()
        logic = handed_over()
        asyncio.run(tracker.resume_flight(cast(Any, link), Pings(), logic))
    assert logic.resume_segment == 3
    assert not warnings_of(caplog)
    again = handed_over()
    asyncio.run(tracker.resume_flight(cast(Any, link), Pings(), again))
    assert again.resume_segment is None  # once: a later flight of the process starts as usual
    tracker.close()


def test_saved_on_a_segment_change_only_and_removed_when_done(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    writes: list[Progress] = []
    store = ProgressStore(tmp_path)
    real = store.write

    def counted(p: Progress) -> None:
        writes.append(p)
        real(p)

    monkeypatch.setattr(store, "write", counted)
    tracker = ProgressTracker(store, "path", "near-itself", "d1")
    link = StubLink(heartbeat(), lp_at(1_000))
    assert run_begin(tracker, link) is None  # no file: nothing to resume
    logic = handed_over()
    steps = 0
    for t, _pos, _sp in fly(logic, (0.0, 0.0, -HEIGHT_M), 0.1, 2000):
        tracker.on_flight(logic, round(t * 1000.0))
        steps += 1
        if logic.phase == Phase.DONE:
            break
    tracker.close()
    assert logic.phase == Phase.DONE and steps > 500
    assert [w.segment for w in writes] == [0, 1, 2, 3, 4]
    assert all(w.boot_ms > 0 for w in writes)
    assert not (tmp_path / PROGRESS_FILE).exists()


# --- where the state lives -------------------------------------------------------------------


def test_state_directory_from_systemd_else_the_config(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    cfg = parse_config({"service": {"state_directory": "/var/lib/fplir-x"}})
    env = {"STATE_DIRECTORY": "/var/lib/fplir-companion:/var/lib/other"}
    assert state_directory(cfg, env) == Path("/var/lib/fplir-companion")
    assert state_directory(cfg, {}) == Path("/var/lib/fplir-x")
    assert state_directory(parse_config({}), {"STATE_DIRECTORY": ""}) is None
    f = tmp_path / "p.toml"
    f.write_text("x")
    with caplog.at_level(logging.INFO, logger="fplir_companion.service.progress"):
        assert open_tracker(parse_config({}, source="c.toml"), {}, "path", "p", (f,)) is None
    (line,) = [r.getMessage() for r in caplog.records]
    assert "no state directory" in line and "c.toml" in line
    t = open_tracker(cfg, {"STATE_DIRECTORY": str(tmp_path)}, "path", "p", (f,))
    assert t is not None and t.store.path == tmp_path / PROGRESS_FILE
    assert t.digest == file_digest(f)
    t.close()


def test_a_relative_state_directory_is_refused() -> None:
    from fplir_companion.errors import ConfigError

    with pytest.raises(ConfigError, match=r"service.state_directory: 'state': use an absolute"):
        parse_config({"service": {"state_directory": "state"}}, source="c.toml")


# --- the pure decisions ----------------------------------------------------------------------


def test_reboot_and_mismatch_reasons() -> None:
    p = progress()
    assert older_than_boot(p, 100_000 + 10_000, 1_010.0) is None
    assert older_than_boot(p, 100_000 + 60_000, 1_010.0) is None  # a SITL faster than real time
    assert older_than_boot(p, 99_999, 1_000.0) is not None
    slow = older_than_boot(p, 110_000, 1_010.0 + BOOT_SLACK_S + 0.1)
    assert slow is not None and "rebooted" in slow
    assert mismatch(p, "path", "near-itself", "d1") is None
    assert mismatch(p, "path", "near-itself", "d2") is not None


def test_parse_refuses_what_it_cannot_trust() -> None:
    doc = progress().to_json()
    assert parse_progress(doc) == progress()
    for bad in (
        {**doc, "schema": True},
        {**doc, "step": -1},
        {**doc, "done": [1]},
        {**doc, "hover_accel_ne_m_s2": [1.0]},
        {**doc, "results": [{"key": "k"}]},
        {**doc, "autopilot_time_boot_ms": 1.5},
    ):
        with pytest.raises(ProgressError):
            parse_progress(bad)


def test_a_path_resumes_only_armed_in_the_control_mode() -> None:
    assert path_segment(progress(), True, True)[0] == 3
    assert path_segment(progress(), False, True)[0] is None
    assert path_segment(progress(), True, False)[0] is None
    assert path_segment(progress(segment=None), True, True)[0] is None


def make_logic(safety: SafetyConfig | None = None) -> MissionLogic:
    params = for_vehicle(method_params("improved", 0.5))
    return MissionLogic(NEAR_ITSELF, params, safety or SafetyConfig(), ARDUPILOT.in_control)


def handed_over(safety: SafetyConfig | None = None) -> MissionLogic:
    logic = make_logic(safety)
    logic.on_heartbeat(0.0, heartbeat())
    logic.on_extended_sys_state(ExtendedSysState(0, c.MAV_LANDED_STATE_IN_AIR))
    return logic


def fly(logic: MissionLogic, start: Vec3, t0_s: float, steps: int) -> Any:
    """A perfect vehicle flying each setpoint for 50 ms."""
    pos, vel = start, (0.0, 0.0, 0.0)
    for i in range(steps):
        t = t0_s + i * 0.05
        sp = logic.on_position(t, LocalPosition(round(t * 1000.0), pos, vel))
        yield t, pos, sp
        if sp is not None:
            vel = sp.vel_ned_m_s
        pos = (pos[0] + vel[0] * 0.05, pos[1] + vel[1] * 0.05, pos[2] + vel[2] * 0.05)


#: Past the end of segment 4, drifted on toward the first segment: nearest is the first.
DRIFTED: Vec3 = (3.0, 0.2, -HEIGHT_M)


def test_a_resumed_hand_over_joins_the_saved_segment_not_the_nearest() -> None:
    assert closest_point(NEAR_ITSELF, DRIFTED).segment == 0  # the trap
    fresh = handed_over()
    fresh.on_position(0.1, LocalPosition(100, DRIFTED, (0.0, 0.0, 0.0)))
    assert fresh.current_segment == 0
    logic = handed_over()
    logic.resume_segment = 3
    logic.on_position(0.1, LocalPosition(100, DRIFTED, (0.0, 0.0, 0.0)))
    events = logic.take_events()
    (resumed,) = [e for e in events if e.event == "resumed"]
    assert "segment 4" in resumed.detail and "0.40 m from it" in resumed.detail
    # Its end is a waypoint: the join goes there and on along segment 5.
    assert logic.phase == Phase.JOIN and logic.current_segment == 4
    reached: list[str] = []
    for _t, _pos, _sp in fly(logic, DRIFTED, 0.15, 600):
        reached += [e.detail for e in logic.take_events() if e.event == "waypoint"]
        if logic.phase == Phase.DONE:
            break
    assert logic.phase == Phase.DONE and not logic.failsafes
    assert all(d == "reached waypoint 6" for d in reached), reached
    assert logic.resume_segment is None


def test_a_resume_too_far_from_its_segment_joins_as_today() -> None:
    logic = handed_over(SafetyConfig(max_join_distance_m=0.3))
    logic.resume_segment = 3
    logic.on_position(0.1, LocalPosition(100, DRIFTED, (0.0, 0.0, 0.0)))
    names = [e.event for e in logic.take_events()]
    assert "resume_skipped" in names and "resumed" not in names
    assert logic.current_segment == 0


def short_cycle() -> tuple[WorkCycle, tuple[PlannedStep, ...], Conductor]:
    cfg = parse_config({})
    mission, steps = plan_mission_file(cfg, SHORT)
    conductors = {w.name: w for w in mission.obstacles.conductors}
    walk = next(s for s in steps if isinstance(s, PlannedWalk))
    return WorkCycle(steps, conductors), steps, conductors[walk.conductor]


def test_cycle_point_by_step() -> None:
    _cyc, steps, _c = short_cycle()
    keys = [s.key for s in steps]
    on_line = c.MAV_LANDED_STATE_ON_GROUND
    walk = Progress(
        "mission", "short-cycle", "d", 1, 1.0, None, 2, keys[2], "WALK", tuple(keys[:2])
    )
    point = cycle_point(walk, steps, False, True, on_line)
    assert isinstance(point, CyclePoint) and (point.step, point.phase) == (2, CyclePhase.WALK)
    # Not on the line, disarmed: no walk.
    armed = cycle_point(walk, steps, True, True, c.MAV_LANDED_STATE_IN_AIR)
    assert isinstance(armed, str) and "disarmed on the line" in armed
    landed = replace(walk, step=1, step_key=keys[1], phase="ON_LINE", done=tuple(keys[:1]))
    p2 = cycle_point(landed, steps, False, True, on_line)
    assert isinstance(p2, CyclePoint) and p2.phase == CyclePhase.ON_LINE
    fly1 = replace(walk, step=0, step_key=keys[0], phase="FLY", done=(), segment=1)
    p3 = cycle_point(fly1, steps, True, True, c.MAV_LANDED_STATE_IN_AIR)
    assert isinstance(p3, CyclePoint) and p3.segment == 1
    p4 = cycle_point(fly1, steps, False, False, c.MAV_LANDED_STATE_ON_GROUND)
    assert isinstance(p4, CyclePoint) and p4.segment is None
    assert isinstance(cycle_point(replace(walk, step_key="other"), steps, False, True, 1), str)
    assert isinstance(cycle_point(replace(walk, done=()), steps, False, True, on_line), str)
    assert isinstance(cycle_point(replace(walk, step=9), steps, False, True, on_line), str)


def wheel_cg(conductor: Conductor, at_m: float) -> Vec3:
    """The CG of a robot hanging level with its wheels on the conductor at ``at_m``."""
    from fplir_companion.guidance.conductors import point_along

    q, _t = point_along(conductor, at_m)
    return (q[0], q[1], q[2] + 0.35)


def test_a_resumed_walk_carried_past_its_end_walks_back() -> None:
    cyc, steps, wire = short_cycle()
    walk = next(s for s in steps if isinstance(s, PlannedWalk))
    results = (LegResult(steps[1].key, "land", "lateral_error_m", 0.01, 0.05),)
    cyc.resume(50.0, steps.index(walk), CyclePhase.WALK, results, (0.1, 0.0))
    assert cyc.phase == CyclePhase.WALK and cyc.results == list(results)
    assert cyc.hover_accel_ne_m_s2 == (0.1, 0.0)
    out = cyc.on_state(
        50.1, wheel_cg(wire, walk.to_m + 0.8), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 1, False
    )
    (cmd,) = out.commands
    assert cmd.kind == "walk" and cmd.value < 0.0  # back toward to_m
    # A walk flown from its start brakes where it overshoots instead (its end error).
    fresh, _s, _w = short_cycle()
    fresh.resume(50.0, steps.index(walk) - 1, CyclePhase.ON_LINE, (), None)
    fresh.on_state(50.05, wheel_cg(wire, walk.from_m), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 1, False)
    assert fresh.phase == CyclePhase.WALK  # entered from ON_LINE, as the cycle itself does
    out2 = fresh.on_state(
        50.1, wheel_cg(wire, walk.to_m + 0.01), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 1, False
    )
    assert out2.commands == (Command("walk", 0.0),)


def test_a_resumed_lift_off_armed_on_the_line_sends_only_the_take_off() -> None:
    cyc, steps, wire = short_cycle()
    lift = next(s for s in steps if isinstance(s, PlannedLiftOff))
    cyc.resume(80.0, steps.index(lift), CyclePhase.LIFT_OFF, (), None)
    pos = wheel_cg(wire, lift.at_m)
    out = cyc.on_state(80.1, pos, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 1, True)
    assert [x.kind for x in out.commands] == ["takeoff"]
    disarmed, _s, _w = short_cycle()
    disarmed.resume(80.0, steps.index(lift), CyclePhase.LIFT_OFF, (), None)
    # Disarmed on the line: the arm once it has stood still for lift_still_s.
    out2 = disarmed.on_state(80.1, pos, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 1, False)
    assert out2.commands == ()
    t_s = 80.1 + disarmed.params.lift_still_s
    out2 = disarmed.on_state(t_s, pos, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 1, False)
    assert [x.kind for x in out2.commands] == ["arm", "takeoff"]


def test_a_landing_resumed_on_the_line_measures_no_second_touchdown() -> None:
    cyc, _steps, wire = short_cycle()
    cyc.resume(40.0, 1, CyclePhase.ON_LINE, (), None)
    assert cyc.phase == CyclePhase.ON_LINE
    cyc.on_state(40.1, wheel_cg(wire, 20.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 1, False)
    assert cyc.phase == CyclePhase.WALK and cyc.results == []
    assert not [e for e in cyc.take_events() if e.event == "touchdown"]
