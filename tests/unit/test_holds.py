"""Timed holds at waypoints: the path's ``hold_s``, its pieces, the mission logic, the metrics.

The mission logic is flown with a perfect vehicle (each setpoint's velocity flown exactly for
one 0.05 s position period, as in test_mission.py), fed positions over vehicle time; the
kinematic comparison (``sim.experiments.simulate_kinematic``) flies the same pieces with the
law alone and stops for each hold as the service does.
"""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import pytest

from fplir_companion.cli.main import main
from fplir_companion.errors import GuidanceError, PathFileError
from fplir_companion.files.config import SafetyConfig
from fplir_companion.files.pathfile import config_dir, load_path
from fplir_companion.files.pathimport import import_path
from fplir_companion.guidance.metrics import RunMetrics, flight_time_s, run_metrics
from fplir_companion.guidance.params import GuidanceParams, for_vehicle, method_params
from fplir_companion.guidance.path import WaypointPath, split_at_holds
from fplir_companion.guidance.vec import Vec3
from fplir_companion.mavlink import constants as c
from fplir_companion.mavlink.flavour import ARDUPILOT
from fplir_companion.mavlink.messages import ExtendedSysState, Heartbeat, LocalPosition
from fplir_companion.mission.logic import (
    HOLD_ARRIVAL_M,
    HOLD_GAIN_1_S,
    Event,
    MissionLogic,
    Phase,
)
from fplir_companion.sim.experiments import simulate_kinematic, summary
from tests.contract import SUMMARY_KEYS

HEIGHT_M = 2.0
DT_S = 0.05
SPEED_M_S = 0.5
#: A Z of three 3 m level segments; waypoint 2 (index 1) is the corner where holds go.
Z_WPS: tuple[Vec3, ...] = (
    (0.0, 0.0, -HEIGHT_M),
    (3.0, 0.0, -HEIGHT_M),
    (3.0, 3.0, -HEIGHT_M),
    (6.0, 3.0, -HEIGHT_M),
)
LOITER_PLAN = config_dir() / "paths" / "loiter-at-waypoint.plan"


def z_path(holds: tuple[float, ...] = ()) -> WaypointPath:
    return WaypointPath("z", Z_WPS, hold_s=holds)


def improved() -> GuidanceParams:
    return for_vehicle(method_params("improved", SPEED_M_S))


def heartbeat() -> Heartbeat:
    return Heartbeat(
        mav_type=13,
        autopilot=c.MAV_AUTOPILOT_ARDUPILOTMEGA,
        flavour="ardupilot",
        armed=True,
        base_mode=c.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | c.MAV_MODE_FLAG_SAFETY_ARMED,
        custom_mode=c.COPTER_MODE_GUIDED,
        mode=ARDUPILOT.mode_name(c.COPTER_MODE_GUIDED),
        system_status=4,
    )


class Flight:
    """A MissionLogic flown by a perfect vehicle from ``start`` until DONE (or a bound)."""

    def __init__(
        self,
        path: WaypointPath,
        params: GuidanceParams | None = None,
        start: Vec3 | None = None,
        max_s: float = 120.0,
    ) -> None:
        self.logic = MissionLogic(path, params or improved(), SafetyConfig(), ARDUPILOT.in_control)
        self.logic.on_heartbeat(0.0, heartbeat())
        self.logic.on_extended_sys_state(ExtendedSysState(0, c.MAV_LANDED_STATE_IN_AIR))
        pos = start if start is not None else path.waypoints_ned_m[0]
        vel: Vec3 = (0.0, 0.0, 0.0)
        self.track: list[tuple[float, Vec3]] = []
        self.events: list[Event] = []
        t = 0.0
        for i in range(round(max_s / DT_S)):
            t = i * DT_S
            sp = self.logic.on_position(t, LocalPosition(round(t * 1000.0), pos, vel))
            self.track.append((t, pos))
            self.events += self.logic.take_events()
            if self.logic.phase == Phase.DONE:
                break
            if sp is not None:
                vel = sp.vel_ned_m_s
            pos = (pos[0] + vel[0] * DT_S, pos[1] + vel[1] * DT_S, pos[2] + vel[2] * DT_S)
        self.end_s = t

    def named(self, name: str) -> list[Event]:
        return [e for e in self.events if e.event == name]

    def metrics(self) -> RunMetrics:
        s = self.logic.samples
        return run_metrics(
            self.logic.path,
            [x.t_s for x in s],
            [x.error_m for x in s],
            self.logic.switch_times_s,
            self.logic.radii_m,
            self.logic.completed,
            holds_s=self.logic.hold_intervals_s,
        )


def vehicle_time(detail: str) -> float:
    """The vehicle time in a hold event's detail (``... at t = 12.345 s (vehicle time) ...``)."""
    m = re.search(r"at t = ([0-9.]+) s \(vehicle time\)", detail)
    assert m is not None, detail
    return float(m.group(1))


# ---------------------------------------------------------------- the path


def test_holds_default_to_zeros_and_compare_equal() -> None:
    assert z_path().hold_s == (0.0, 0.0, 0.0, 0.0)
    assert z_path() == z_path((0.0, 0.0, 0.0, 0.0))
    assert z_path().takeoff_altitude_m is None and z_path().on_done is None
    # The positional constructor of every existing caller still works.
    p = WaypointPath("z", Z_WPS, 0.2, (0.0, 0.0, 0.0))
    assert p.speed_m_s == 0.2 and p.hold_s == (0.0,) * 4


@pytest.mark.parametrize(
    ("holds", "match"),
    [
        ((0.0, -1.0, 0.0, 0.0), "hold at waypoint 2 must be finite and >= 0"),
        ((0.0, math.nan, 0.0, 0.0), "hold at waypoint 2 must be finite and >= 0"),
        ((0.0, math.inf, 0.0, 0.0), "hold at waypoint 2 must be finite and >= 0"),
        ((1.0, 2.0), "2 hold times for 4 waypoints"),
    ],
)
def test_bad_holds_are_refused(holds: tuple[float, ...], match: str) -> None:
    with pytest.raises(GuidanceError, match=match):
        z_path(holds)


def test_split_at_holds() -> None:
    (plain,) = split_at_holds(z_path())
    assert plain.path == z_path()
    (whole,) = split_at_holds(z_path((4.0, 0.0, 0.0, 6.0)))  # first and last are no cut
    assert whole.first_waypoint == 0 and whole.last_waypoint == 3
    assert whole.path.waypoints_ned_m == Z_WPS and whole.path.hold_s == (4.0, 0.0, 0.0, 6.0)
    pieces = split_at_holds(z_path((0.0, 5.0, 2.0, 0.0)))
    assert [(pc.first_waypoint, pc.last_waypoint) for pc in pieces] == [(0, 1), (1, 2), (2, 3)]
    assert [pc.path.waypoints_ned_m for pc in pieces] == [Z_WPS[0:2], Z_WPS[1:3], Z_WPS[2:4]]
    # A hold waypoint ends its piece: guidance reaches it as a path end, never as a corner.
    assert all(a == math.pi for pc in pieces for a in pc.path.corner_angles_rad)


# ---------------------------------------------------------------- the TOML key


def _toml(tmp_path: Path, hold: str, extra: str = "") -> Path:
    f = tmp_path / "held.toml"
    f.write_text(
        f'name = "held"\n{extra}'
        "[[waypoint]]\nnorth_m = 0.0\neast_m = 0.0\ndown_m = -2.0\n"
        f"[[waypoint]]\nnorth_m = 3.0\neast_m = 0.0\ndown_m = -2.0\n{hold}\n"
        "[[waypoint]]\nnorth_m = 3.0\neast_m = 3.0\ndown_m = -2.0\n",
        encoding="utf-8",
    )
    return f


def test_toml_hold_takeoff_and_on_done(tmp_path: Path) -> None:
    f = _toml(tmp_path, "hold_s = 2.5", 'on_done = "land"\ntakeoff_altitude_m = 4.0\n')
    path = load_path(f)
    assert path.hold_s == (0.0, 2.5, 0.0)
    assert path.on_done == "land" and path.takeoff_altitude_m == 4.0
    imported = import_path(f)
    assert imported.path == path and imported.conversions == ()
    assert (imported.on_done, imported.takeoff_altitude_m) == ("land", 4.0)


@pytest.mark.parametrize(
    ("text", "reason"),
    [
        ("hold_s = -1.0", "waypoint[2].hold_s: must be >= 0.0, got -1.0"),
        ("hold_s = -1", "waypoint[2].hold_s: must be >= 0.0, got -1.0"),
        ("hold_s = nan", "waypoint[2].hold_s: must be finite, got nan"),
        ("hold_s = inf", "waypoint[2].hold_s: must be finite, got inf"),
        ('hold_s = "5"', "waypoint[2].hold_s: must be a number, got str '5'"),
    ],
)
def test_bad_toml_hold_exits_2_naming_file_and_key(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], text: str, reason: str
) -> None:
    f = _toml(tmp_path, text)
    assert main(["check", "--path", str(f)]) == 2
    err = capsys.readouterr().err.strip()
    assert err == f"fplir-companion: {f}: {reason}"
    with pytest.raises(PathFileError, match=re.escape(f"{f}: {reason}")):
        load_path(f)


@pytest.mark.parametrize(
    ("extra", "reason"),
    [
        ('on_done = "circle"\n', "on_done: 'circle' is not one of hold, land"),
        ("takeoff_altitude_m = 0.2\n", "takeoff_altitude_m: 0.2 is out of range [0.5, 120.0]"),
        ("takeoff_altitude_m = nan\n", "takeoff_altitude_m: must be finite, got nan"),
    ],
)
def test_bad_toml_mission_keys(tmp_path: Path, extra: str, reason: str) -> None:
    f = _toml(tmp_path, "", extra)
    with pytest.raises(PathFileError, match=re.escape(f"{f}: {reason}")):
        load_path(f)


# ---------------------------------------------------------------- flying a hold


def test_a_hold_adds_its_time_and_nothing_else() -> None:
    # Same pieces (the hold at waypoint 2 cuts the path either way), 3 s more of hold: the
    # flight is the same up to the hold's clock, and the same again once it is over, so the
    # difference is the 3 s, rounded to a position period (0.05 s) at each end of the hold.
    short, long_ = Flight(z_path((0.0, 2.0, 0.0, 0.0))), Flight(z_path((0.0, 5.0, 0.0, 0.0)))
    for f in (short, long_):
        assert f.logic.completed and f.logic.failsafes == []
    assert long_.end_s - short.end_s == pytest.approx(3.0, abs=DT_S + 1e-9)
    ms, ml = short.metrics(), long_.metrics()
    # The metrics leave the hold out: the same flight time and errors, 3 s more held. (The
    # errors agree to 1 mm, not exactly: the longer hold lets the vehicle settle closer onto
    # the waypoint, within HOLD_ARRIVAL_M either way, so the next leg starts from a point a
    # fraction of a millimetre away.)
    assert ml.duration_s == pytest.approx(ms.duration_s, abs=DT_S + 1e-9)
    assert ml.hold_s - ms.hold_s == pytest.approx(3.0, abs=DT_S + 1e-9)
    assert ml.rms_error_m == pytest.approx(ms.rms_error_m, abs=1e-3)
    assert ml.max_error_m == pytest.approx(ms.max_error_m, abs=1e-3)


def test_a_hold_is_not_dropped() -> None:
    # The bug this fixes: a 5 s loiter flew in the same time as no loiter at all. Stopping at
    # the waypoint also costs the deceleration into it and the speed-up out of it, so the
    # hold makes the flight at least 5 s longer, and at most 5 s plus the time of flying the
    # two legs around it at the crawl speed instead of cruise (3 m each at >= 0.1 m/s: well
    # under 60 s; the figure is loose on purpose, the lower bound is the point).
    plain, held = Flight(z_path()), Flight(z_path((0.0, 5.0, 0.0, 0.0)))
    assert plain.named("hold_started") == []
    assert 5.0 <= held.end_s - plain.end_s < 5.0 + 60.0
    # Flight time without the hold: within the stop's cost of the plain flight.
    assert held.metrics().duration_s == pytest.approx(plain.metrics().duration_s, abs=3.0)


def test_hold_events_name_the_waypoint_and_vehicle_times() -> None:
    f = Flight(z_path((0.0, 3.0, 0.0, 0.0)))
    (started,) = f.named("hold_started")
    (done,) = f.named("hold_done")
    assert started.detail.startswith("waypoint 2 at t = ")
    assert started.detail.endswith("holding 3 s")
    assert done.detail.startswith("waypoint 2 at t = ")
    t0, t1 = vehicle_time(started.detail), vehicle_time(done.detail)
    # Positions come every 0.05 s: the hold ends at the first one 3 s after its start.
    assert 3.0 <= round(t1 - t0, 3) < 3.0 + DT_S + 1e-9  # the events give ms
    held = re.search(r"held ([0-9.]+) s", done.detail)
    assert held is not None
    assert float(held.group(1)) == pytest.approx(t1 - t0, abs=1e-3)
    (rec,) = f.logic.holds
    assert rec.waypoint == 1
    assert rec.start_s == pytest.approx(t0) and rec.end_s == pytest.approx(t1)
    # Order: reached, clock started, done, then the next waypoints.
    order = [e.event for e in f.events if e.event in ("waypoint", "hold_started", "hold_done")]
    assert order == ["waypoint", "hold_started", "hold_done", "waypoint", "waypoint"]
    assert f.named("waypoint")[0].detail == "reached waypoint 2"


@pytest.mark.parametrize("method", ["improved", "traditional"])
def test_the_hold_waypoint_is_reached_exactly(method: str) -> None:
    params = improved() if method == "improved" else method_params(method, SPEED_M_S)
    f = Flight(z_path((0.0, 3.0, 0.0, 0.0)), params)
    (rec,) = f.logic.holds
    assert rec.start_s is not None and rec.end_s is not None
    corner = Z_WPS[1]
    during = [p for t, p in f.track if rec.start_s <= t <= rec.end_s]
    assert len(during) >= round(3.0 / DT_S)
    # The clock runs only at the waypoint (within HOLD_ARRIVAL_M, 5 cm), and the position
    # hold keeps it there: the perfect vehicle converges onto the waypoint from there on.
    assert max(math.dist(p, corner) for p in during) <= HOLD_ARRIVAL_M + 1e-9
    assert math.dist(during[-1], corner) < 0.01
    # Without the hold the same corner is cut (a fillet, or a 0.5 m acceptance circle): the
    # vehicle passes it centimetres away.
    plain = Flight(z_path(), params)
    assert min(math.dist(p, corner) for _, p in plain.track) > 0.05


def test_a_hold_at_the_last_waypoint_comes_before_done() -> None:
    f = Flight(z_path((0.0, 0.0, 0.0, 2.0)))
    assert f.logic.completed
    (done,) = f.named("hold_done")
    assert done.detail.startswith("waypoint 4 at t = ")
    phases = [e.detail for e in f.events if e.event == "phase"]
    assert phases[-1] == "FOLLOW -> DONE: last waypoint reached and held"
    assert f.end_s == pytest.approx(vehicle_time(done.detail))
    assert math.dist(f.track[-1][1], Z_WPS[3]) < 0.01


def test_a_hold_at_the_start_after_the_join() -> None:
    # Handed over 1 m behind the start: the join leg ends on waypoint 1 exactly, and holds.
    f = Flight(z_path((2.0, 0.0, 0.0, 0.0)), start=(-1.0, 0.0, -HEIGHT_M))
    assert f.logic.completed
    (started,) = f.named("hold_started")
    assert started.detail.startswith("waypoint 1 at t = ")
    assert [e.event for e in f.events].index("joined") < [e.event for e in f.events].index(
        "hold_started"
    )


def test_holds_behind_the_hand_over_are_not_flown() -> None:
    f = Flight(z_path((0.0, 5.0, 0.0, 0.0)), start=(3.0, 1.5, -HEIGHT_M))  # on segment 2
    assert f.logic.completed and f.named("hold_started") == []


def test_the_loiter_plan_holds_its_5_s(tmp_path: Path) -> None:
    # The shipped QGroundControl plan: TAKEOFF 3 m, a waypoint above it, a waypoint with a
    # NAV_LOITER_TIME of 5 s at its own position, one more, LAND. Flown with its hold of 5 s,
    # and again with the loiter set to 2 s: 3 s apart (one position period at each end).
    plan = json.loads(LOITER_PLAN.read_text())
    plan["mission"]["items"][4]["params"][0] = 2
    short_file = tmp_path / "loiter-2s.plan"
    short_file.write_text(json.dumps(plan))
    runs = []
    for file in (LOITER_PLAN, short_file):
        path = import_path(file).path
        params = for_vehicle(method_params("improved", path.speed_m_s or SPEED_M_S))
        runs.append(Flight(path, params))
    five, two = runs
    assert five.logic.path.hold_s == (0.0, 5.0, 0.0) and two.logic.path.hold_s == (0.0, 2.0, 0.0)
    assert five.logic.completed and two.logic.completed
    assert five.end_s - two.end_s == pytest.approx(3.0, abs=DT_S + 1e-9)


# ---------------------------------------------------------------- the metrics


def test_flight_time_takes_the_holds_out() -> None:
    holds = [(3.0, 6.0), (8.0, 9.0)]
    assert [flight_time_s(t, holds) for t in (0.0, 3.0, 4.5, 6.0, 7.0, 8.5, 10.0)] == [
        0.0,
        3.0,
        3.0,
        3.0,
        4.0,
        5.0,
        6.0,
    ]
    assert flight_time_s(5.0, []) == 5.0


def test_run_metrics_leave_the_hold_out() -> None:
    # An L (0,0) -> (4,0) -> (4,4), samples every second from 0 to 10. Waypoint 1 (the corner)
    # is reached at t = 3, the hold runs to t = 6; the errors inside it (4 and 5) are 9 m, which
    # no figure may show. Outside: 0.1 m, except 0.2 m at t = 7 and 8, after the hold.
    path = WaypointPath("l", ((0.0, 0.0, 0.0), (4.0, 0.0, 0.0), (4.0, 4.0, 0.0)))
    t = [float(k) for k in range(11)]
    e = [0.1, 0.1, 0.1, 0.1, 9.0, 9.0, 0.1, 0.2, 0.2, 0.1, 0.1]
    m = run_metrics(path, t, e, {1: 3.0, 2: 10.0}, {1: 0.0}, True, holds_s=[(3.0, 6.0)])
    assert m.max_error_m == 0.2
    # RMS over the 9 samples outside the hold: seven of 0.1 m and two of 0.2 m.
    assert m.rms_error_m == pytest.approx(math.sqrt((7 * 0.01 + 2 * 0.04) / 9))
    assert m.duration_s == 7.0 and m.hold_s == 3.0
    (corner,) = m.corners
    assert corner.switch_time_s == 3.0  # vehicle time of the switch
    assert corner.max_error_m == 0.2
    # Within 5 cm from flight time 6 (t = 9) on: 3 s of flight after the switch at flight
    # time 3; the 3 s held in between do not count.
    assert corner.convergence_time_5cm_s is None  # the band is 0.05 m and 0.1 > 0.05
    assert corner.convergence_time_5pct_s is None
    m2 = run_metrics(
        path, t, [0.0 if x == 0.1 else x for x in e], {1: 3.0, 2: 10.0}, {}, True, holds_s=[(3, 6)]
    )
    (corner2,) = m2.corners
    assert corner2.convergence_time_5cm_s == 3.0  # from t = 3 (f 3) to t = 9 (f 6)
    # Without the hold the same samples give the run as before: the 9 m are in it.
    plain = run_metrics(path, t, e, {1: 3.0, 2: 10.0}, {1: 0.0}, True)
    assert plain.max_error_m == 9.0 and plain.duration_s == 10.0 and plain.hold_s == 0.0


def test_the_simulated_flights_keep_what_the_path_says_besides_its_geometry() -> None:
    from fplir_companion.files.config import parse_config
    from fplir_companion.sim.fleet import plan_fleet
    from fplir_companion.sim.flights import ardupilot_path

    path = WaypointPath(
        "held",
        ((0.0, 0.0, -2.0), (4.0, 0.0, -2.0), (4.0, 4.0, -2.0)),
        0.2,
        hold_s=(0.0, 3.0, 0.0),
        takeoff_altitude_m=2.5,
        on_done="land",
    )
    cfg = parse_config({"zenoh": {"enabled": False}}, source="test")
    moved = [
        ardupilot_path(path),
        *(v.path for v in plan_fleet(cfg, path, 2, "tcp/127.0.0.1:7447", udp_ports=[1, 2])),
    ]
    for p in moved:
        assert p.hold_s == (0.0, 3.0, 0.0)
        assert p.takeoff_altitude_m == 2.5
        assert p.on_done == "land"
    # The second fleet vehicle flies the lane 5 m east; the geometry really moved.
    assert moved[2].waypoints_ned_m[1] == (4.0, 5.0, -2.0)


# ---------------------------------------------------------------- the kinematic model


@pytest.mark.parametrize(
    ("method", "settle_s"),
    # improved reaches a path end within its 5 cm end radius: the clock starts at once.
    # traditional's end radius is R0 = 0.5 m: settling to 5 cm at 1/s takes ln(10) = 2.3 s.
    [("improved", 0.0), ("traditional", 2.3)],
)
def test_the_kinematic_model_stops_for_a_hold(method: str, settle_s: float) -> None:
    params = method_params(method, SPEED_M_S)
    plain = simulate_kinematic(z_path(), params)
    run = simulate_kinematic(z_path((0.0, 3.0, 0.0, 0.0)), params)
    assert plain.metrics.completed and run.metrics.completed
    s = summary(run)
    assert set(s) == SUMMARY_KEYS
    assert summary(plain)["hold_s"] == 0.0 and isinstance(summary(plain)["hold_s"], float)
    # From the step that reached waypoint 2 to the one that flies on: the settling, then
    # 3 s at the 0.1 s control period (30 periods exactly).
    assert s["hold_s"] == pytest.approx(settle_s + 3.0, abs=0.1 + 1e-9)
    reached_s = run.switch_times_s[1]
    end_s = reached_s + s["hold_s"]
    held = [k for k, t in enumerate(run.times_s) if reached_s < t < end_s - 1e-6]
    assert len(held) == round(s["hold_s"] / 0.1) - 1
    # The clock's 3 s: on waypoint 2, still (settled within HOLD_ARRIVAL_M).
    clock = [k for k in held if run.times_s[k] > end_s - 3.0 + 1e-6]
    assert len(clock) == 29
    assert all(math.dist(run.pos_ned_m[k], Z_WPS[1]) <= HOLD_ARRIVAL_M for k in clock)
    assert max(run.outputs[k].speed_m_s for k in clock) <= HOLD_GAIN_1_S * HOLD_ARRIVAL_M + 1e-9
    # Flies on after it and ends at the last waypoint: the run's vehicle time is its flight
    # time (duration_s) plus the hold.
    assert run.times_s[-1] - run.times_s[0] == pytest.approx(s["duration_s"] + s["hold_s"])
    assert math.dist(run.pos_ned_m[held[-1] + 2], Z_WPS[1]) > HOLD_ARRIVAL_M
    assert math.dist(run.pos_ned_m[-1], Z_WPS[-1]) < 0.6


def test_the_kinematic_model_holds_at_the_last_and_first_waypoints() -> None:
    params = method_params("improved", SPEED_M_S)
    last = simulate_kinematic(z_path((0.0, 0.0, 0.0, 2.0)), params)
    assert last.metrics.completed and last.metrics.hold_s == pytest.approx(2.0)
    # Completed after the hold, not when the waypoint was reached.
    assert last.times_s[-1] == pytest.approx(last.switch_times_s[3] + 2.0)
    assert last.outputs[-1].done and not any(o.done for o in last.outputs[:-1])
    # Starting on waypoint 1 with a hold there: held first, then the path as without it.
    first = simulate_kinematic(z_path((1.5, 0.0, 0.0, 0.0)), params)
    plain = simulate_kinematic(z_path(), params)
    assert first.metrics.hold_s == pytest.approx(1.5)
    assert first.pos_ned_m[:15] == (Z_WPS[0],) * 15
    assert first.metrics.duration_s == pytest.approx(plain.metrics.duration_s, abs=0.2)
    # Started off the first waypoint, the model joins ahead of it: that hold is not flown.
    off = simulate_kinematic(z_path((1.5, 0.0, 0.0, 0.0)), params, start_ned_m=(0.0, 0.5, -2.0))
    assert off.metrics.hold_s == 0.0 and off.metrics.completed


def test_compare_reports_the_kinematic_hold(capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["compare", "--path", str(LOITER_PLAN), "--methods", "improved", "--json"]
    assert main(argv) == 0
    (run,) = json.loads(capsys.readouterr().out.splitlines()[-1])["runs"]
    assert run["model"] == "kinematic" and run["completed"]
    assert run["hold_s"] == 5.0
