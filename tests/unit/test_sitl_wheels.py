"""The walking motor's deadman in the SITL (sitl/wheels.py, sitl/sim.py) and its agreement with
the service's refresh (fplir_companion/mission/wheels.py), on simulated time.

The rule: a nonzero wheel command is held only while it is refreshed; with no command for
``WALK_DEADMAN_S`` the wheels are braked, once, with a STATUSTEXT; a new command walks again.
"""

from __future__ import annotations

import math

import pytest

from fplir_companion.files.conductorfile import load_conductors
from fplir_companion.guidance.conductors import Conductor, Tower
from fplir_companion.mission.wheels import (
    DEADMAN_TEXT_PREFIX,
    WALK_DEADMAN_S,
    WALK_REFRESH_S,
    WheelRefresh,
    deadman_text,
)
from sitl.cli import parse_args
from sitl.line import LineModel, hanging_state
from sitl.sim import SEVERITY_WARNING, SimConfig, Simulation
from sitl.wheels import WheelController

CONDUCTORS = "config/conductors/two-spans.toml"


@pytest.fixture(scope="module")
def line() -> LineModel:
    obstacles = load_conductors(CONDUCTORS)
    return LineModel(
        [o for o in obstacles if isinstance(o, Conductor)],
        [o for o in obstacles if isinstance(o, Tower)],
    )


def _walking(line: LineModel) -> Simulation:
    """Hanging on A1 (north along it) at 10 m, then 1 s at full speed, refreshed as the
    service refreshes it: at 0.5 m/s, the last command just sent."""
    sim = Simulation(SimConfig(line=line))
    sim.state = hanging_state(line, "A1", 10.0)
    sim.run_for(0.5)
    for _ in range(round(1.0 / WALK_REFRESH_S)):
        sim.command_walk(1.0)
        sim.run_for(WALK_REFRESH_S)
    sim.command_walk(1.0)
    return sim


# --- the rule, both sides -----------------------------------------------------------------------


def test_the_sitl_and_the_service_share_one_deadman() -> None:
    assert WheelController().deadman_s == WALK_DEADMAN_S
    assert SimConfig().walk_deadman_s == WALK_DEADMAN_S
    cfg = parse_args(["--conductors", CONDUCTORS])
    assert cfg.sim.walk_deadman_s == WALK_DEADMAN_S
    # Three refreshes per deadman: two may be lost or late and the wheels keep turning.
    assert WALK_REFRESH_S * 3 <= WALK_DEADMAN_S + 1e-12
    # The goal: at the full 0.5 m/s, at most 0.25 m after the last command, the brake and
    # ArduCopter's own delays included (0.4 s measured up to 0.252 m there): 0.15 m.
    assert 0.5 * WALK_DEADMAN_S <= 0.15 + 1e-12


def test_the_deadman_option_is_checked() -> None:
    assert (
        parse_args(["--conductors", CONDUCTORS, "--walk-deadman-s", "1.5"]).sim.walk_deadman_s
        == 1.5
    )
    assert math.isinf(
        parse_args(["--conductors", CONDUCTORS, "--walk-deadman-s", "inf"]).sim.walk_deadman_s
    )
    for bad in ("0", "-1", "nan", "soon"):
        with pytest.raises(ValueError, match="walk-deadman-s"):
            parse_args(["--conductors", CONDUCTORS, "--walk-deadman-s", bad])
    with pytest.raises(ValueError, match="--walk-deadman-s needs --conductors"):
        parse_args(["--walk-deadman-s", "1"])


def test_the_statustext_fits_and_names_the_deadman() -> None:
    text = deadman_text(WALK_DEADMAN_S)
    assert text == "walk deadman: no command for 0.30 s, braked"
    assert text.startswith(DEADMAN_TEXT_PREFIX) and len(text) <= 50


# --- the motor controller (pure) ----------------------------------------------------------------


def test_the_controller_holds_a_refreshed_command_and_brakes_an_unrefreshed_one() -> None:
    w = WheelController(0.4)
    w.command(0.6, 10.0)
    assert w.update(10.39) == "" and w.cmd == 0.6
    w.command(0.6, 10.3)  # refreshed: the deadman counts from here
    assert w.update(10.69) == "" and w.cmd == 0.6
    assert w.update(10.7) == deadman_text(0.4) and w.cmd == 0.0
    assert w.update(10.8) == "" and w.update(20.0) == ""  # said once
    assert w.trips == 1
    w.command(-0.3, 21.0)  # a new command walks again
    assert w.update(21.1) == "" and w.cmd == -0.3


def test_a_zero_command_never_trips_and_inf_never_brakes() -> None:
    w = WheelController(0.4)
    w.command(0.0, 1.0)
    assert w.update(100.0) == "" and w.trips == 0
    forever = WheelController(math.inf)
    forever.command(1.0, 0.0)
    assert forever.update(1e6) == "" and forever.cmd == 1.0


# --- in the simulation, on simulated time -------------------------------------------------------


def test_a_refreshed_walk_keeps_walking_at_the_commanded_speed(line: LineModel) -> None:
    sim = _walking(line)
    at0, t0 = sim.contact.at_m, sim.time_s
    for _ in range(round(2.0 / WALK_REFRESH_S)):
        sim.command_walk(1.0)
        sim.run_for(WALK_REFRESH_S)
    assert sim.walk_cmd == 1.0
    assert (sim.contact.at_m - at0) / (sim.time_s - t0) == pytest.approx(0.5, abs=0.01)
    assert not any(DEADMAN_TEXT_PREFIX in t for _, t in sim.pop_statustexts())


def test_no_refresh_brakes_after_the_deadman_and_the_robot_stops_within_the_goal(
    line: LineModel,
) -> None:
    sim = _walking(line)
    sim.pop_statustexts()
    t_cmd = sim.time_s
    p0 = sim.state.pos_ned_m
    assert sim.state.vel_ned_m_s[0] == pytest.approx(0.5, abs=0.01)  # A1 runs north
    while sim.walk_cmd != 0.0:
        sim.step()
        assert sim.time_s - t_cmd < 1.0
    # The step that braked started at t_cmd + 0.3 s (to one step).
    braked_s = sim.time_s - sim.dt_s - t_cmd
    assert braked_s == pytest.approx(WALK_DEADMAN_S, abs=sim.dt_s)
    assert sim.pop_statustexts() == [(SEVERITY_WARNING, deadman_text(WALK_DEADMAN_S))]
    # At rest (along the line, the hanging body's swing included) within the brake's time.
    while abs(sim.state.vel_ned_m_s[0]) >= 0.01:
        sim.step()
        assert sim.time_s - t_cmd < WALK_DEADMAN_S + 0.25
    walked_m = math.dist(p0[:2], sim.state.pos_ned_m[:2])
    # 0.5 m/s for 0.3 s, and the brake's 2.5 cm: well within 0.25 m after the last command.
    assert 0.15 <= walked_m <= 0.20
    sim.run_for(1.0)
    assert sim.pop_statustexts() == []  # said once
    assert math.dist(p0[:2], sim.state.pos_ned_m[:2]) <= 0.25


def test_a_new_command_after_the_deadman_walks_again(line: LineModel) -> None:
    sim = _walking(line)
    sim.run_for(WALK_DEADMAN_S + 0.5)
    assert sim.walk_cmd == 0.0 and sim.wheels.trips == 1
    at0 = sim.contact.at_m
    sim.command_walk(-1.0)
    sim.run_for(WALK_REFRESH_S)
    assert sim.walk_cmd == -1.0
    sim.command_walk(-1.0)
    sim.run_for(WALK_REFRESH_S)
    assert sim.contact.at_m < at0 - 0.05  # walking back toward T0


# --- the service's refresh schedule (pure) --------------------------------------------------


def test_the_refresh_resends_the_command_in_force_every_period() -> None:
    r = WheelRefresh(0.1)
    assert r.due(5.0) is None  # nothing commanded: nothing to refresh
    r.commanded(0.6, 10.0)
    assert r.due(10.05) is None
    assert r.due(10.1) == 0.6 and r.due_s == pytest.approx(10.2)
    assert r.due(10.15) is None
    # A late wake-up sends once, the next one a period after it: no burst.
    assert r.due(10.43) == 0.6 and r.due_s == pytest.approx(10.53)
    assert r.due(10.45) is None
    r.commanded(0.3, 10.5)  # a change: its refreshes a period after it was sent
    assert r.due(10.53) is None and r.due(10.6) == 0.3
    assert r.sent == 3


def test_the_refresh_never_restarts_braked_wheels() -> None:
    r = WheelRefresh(0.1)
    r.commanded(1.0, 0.0)
    r.braked()  # stale positions, a stop, a pause: the wheels commanded to 0
    assert r.cmd == 0.0 and all(r.due(t) is None for t in (0.1, 1.0, 100.0))
    r.commanded(0.0, 2.0)  # a walk's own stop at its end: 0 is never refreshed
    assert r.due(50.0) is None
    r.commanded(0.5, math.nan)  # commanded before the vehicle clock: due at its first time
    assert r.due(math.nan) is None and r.due(3.0) == 0.5
    assert r.sent == 1
