"""The PX4 double's mode rules on simulated time (``tests.px4_double``; no socket, no clock).

Expected values are worked out by hand from the rules in the double's module doc.
"""

from __future__ import annotations

import math

import pytest

from fplir_companion.mavlink import constants as c
from tests.px4_double import STREAM_LEAD_S, Px4Double, mode_of_params

HOME_MSL_M = 488.0
UP_1_M_S = (0.0, 0.0, -1.0)
STILL = (0.0, 0.0, 0.0)


def stream(d: Px4Double, t0_s: float, t1_s: float, vel: tuple[float, float, float] = STILL) -> None:
    """Setpoints at 10 Hz from ``t0_s`` to ``t1_s`` inclusive."""
    n = round((t1_s - t0_s) * 10.0)
    for k in range(n + 1):
        d.on_setpoint(t0_s + k * 0.1, vel)


def airborne_in_hold() -> Px4Double:
    """Armed, taken off to 2 m, in Hold at t = 3 s."""
    d = Px4Double(home_alt_msl_m=HOME_MSL_M, mis_takeoff_alt_m=1.0)
    assert d.arm(0.0, True).result == c.MAV_RESULT_ACCEPTED
    assert d.takeoff(0.0, HOME_MSL_M + 2.0).result == c.MAV_RESULT_ACCEPTED
    d.step(3.0)
    assert d.mode == "AUTO_LOITER"
    return d


def test_it_starts_on_the_ground_disarmed() -> None:
    d = Px4Double()
    d.step(5.0)
    assert (d.armed, d.height_m, d.landed_state) == (False, 0.0, c.MAV_LANDED_STATE_ON_GROUND)
    assert d.custom_mode == c.PX4_MAIN_MODE_POSCTL << 16


def test_takeoff_climbs_in_takeoff_mode_then_holds_at_param7_above_home() -> None:
    d = Px4Double(home_alt_msl_m=HOME_MSL_M, mis_takeoff_alt_m=1.0)
    d.arm(0.0, True)
    d.takeoff(0.0, HOME_MSL_M + 2.0)
    # MPC_TKO_SPEED 1.5 m/s: 1.5 m after 1 s, still in Takeoff (landed_state TAKEOFF).
    d.step(1.0)
    assert d.mode == "AUTO_TAKEOFF"
    assert d.custom_mode == (c.PX4_MAIN_MODE_AUTO << 16) | (c.PX4_AUTO_SUB_MODE_TAKEOFF << 24)
    assert d.height_m == pytest.approx(1.5, abs=0.01)
    assert d.landed_state == c.MAV_LANDED_STATE_TAKEOFF
    # Full speed to 0.3 m short (1.13 s), then err/0.2 s down to 0.05 m (0.2 ln 6 = 0.36 s):
    # Hold from about 1.49 s, within 5 cm of 2 m, and it stays there.
    d.step(1.4)
    assert d.mode == "AUTO_TAKEOFF"
    d.step(1.6)
    assert d.mode == "AUTO_LOITER"
    assert d.custom_mode == (c.PX4_MAIN_MODE_AUTO << 16) | (c.PX4_AUTO_SUB_MODE_LOITER << 24)
    d.step(10.0)
    assert d.height_m == pytest.approx(2.0, abs=0.05)
    assert d.landed_state == c.MAV_LANDED_STATE_IN_AIR


@pytest.mark.parametrize(("param7", "height_m"), [(HOME_MSL_M + 1.0, 2.5), (math.nan, 2.5)])
def test_takeoff_below_mis_takeoff_alt_or_without_param7_goes_to_mis_takeoff_alt(
    param7: float, height_m: float
) -> None:
    d = Px4Double(home_alt_msl_m=HOME_MSL_M)  # MIS_TAKEOFF_ALT 2.5 m
    d.arm(0.0, True)
    d.takeoff(0.0, param7)
    d.step(10.0)
    assert d.mode == "AUTO_LOITER"
    assert d.height_m == pytest.approx(height_m, abs=0.05)


def test_takeoff_disarmed_waits_on_the_ground_in_takeoff_mode() -> None:
    d = Px4Double(home_alt_msl_m=HOME_MSL_M)
    d.takeoff(0.0, HOME_MSL_M + 3.0)
    d.step(5.0)
    assert (d.mode, d.height_m, d.landed_state) == (
        "AUTO_TAKEOFF",
        0.0,
        c.MAV_LANDED_STATE_ON_GROUND,
    )


def test_offboard_is_refused_without_a_stream_and_the_mode_stays() -> None:
    d = airborne_in_hold()
    answer = d.set_mode(3.0, "OFFBOARD")
    assert answer.result == c.MAV_RESULT_TEMPORARILY_REJECTED
    assert d.mode == "AUTO_LOITER"


def test_offboard_needs_a_stream_of_2_hz_for_one_second() -> None:
    d = airborne_in_hold()
    stream(d, 3.0, 3.9)  # 0.9 s of stream: not yet
    assert d.set_mode(3.9, "OFFBOARD").result == c.MAV_RESULT_TEMPORARILY_REJECTED
    stream(d, 4.0, 4.0)  # 1.0 s
    assert d.set_mode(3.0 + STREAM_LEAD_S, "OFFBOARD").result == c.MAV_RESULT_ACCEPTED
    assert d.mode == "OFFBOARD"


def test_a_1_hz_trickle_is_no_stream() -> None:
    d = airborne_in_hold()
    for k in range(5):
        d.on_setpoint(3.0 + k, STILL)  # gaps of 1 s > 0.5 s
    assert d.set_mode(7.0, "OFFBOARD").result == c.MAV_RESULT_TEMPORARILY_REJECTED


def test_offboard_loss_after_com_of_loss_t_fails_safe_to_hold_where_it_was() -> None:
    d = airborne_in_hold()
    stream(d, 3.0, 5.0)
    assert d.set_mode(5.0, "OFFBOARD").result == c.MAV_RESULT_ACCEPTED
    held = d.pos_ned_m
    d.step(5.9)  # 0.9 s without a setpoint: still OFFBOARD
    assert d.mode == "OFFBOARD"
    d.step(7.0)
    assert d.mode == "AUTO_LOITER"
    assert (6.0, "offboard lost: failsafe to AUTO_LOITER") in d.log
    # Zero-velocity setpoints: it held still, and Hold keeps it there.
    assert d.pos_ned_m == pytest.approx(held, abs=1e-9)


def test_offboard_loss_mode_follows_com_obl_rc_act() -> None:
    d = airborne_in_hold()
    d.offboard_loss_mode = "AUTO_LAND"
    stream(d, 3.0, 5.0)
    d.set_mode(5.0, "OFFBOARD")
    d.step(6.5)
    assert d.mode == "AUTO_LAND"
    assert d.landed_state == c.MAV_LANDED_STATE_LANDING


def test_offboard_follows_velocity_setpoints() -> None:
    d = airborne_in_hold()
    stream(d, 3.0, 4.0)
    d.set_mode(4.0, "OFFBOARD")
    z0 = d.pos_ned_m[2]
    stream(d, 4.1, 5.0, (0.5, 0.0, 0.0))  # 0.5 m/s north, from 4.1 s to 5.0 s, then on
    d.step(5.1)
    assert d.pos_ned_m[0] == pytest.approx(0.5, abs=1e-6)  # 1.0 s at 0.5 m/s
    assert d.pos_ned_m[2] == pytest.approx(z0, abs=1e-9)


def test_arming_follows_px4s_mode_rules() -> None:
    # Land prevents arming.
    d = Px4Double()
    d.set_mode(0.0, "AUTO_LAND")
    assert d.arm(0.0, True).result == c.MAV_RESULT_DENIED
    assert not d.armed
    # Hold allows it.
    d.set_mode(0.0, "AUTO_LOITER")
    assert d.arm(0.0, True).result == c.MAV_RESULT_ACCEPTED
    # OFFBOARD only with a live stream: 0.6 s after the last setpoint it is not live.
    d = Px4Double()
    stream(d, 0.0, 1.0)
    assert d.set_mode(1.0, "OFFBOARD").result == c.MAV_RESULT_ACCEPTED
    assert d.arm(1.6, True).result == c.MAV_RESULT_TEMPORARILY_REJECTED
    assert not d.armed


def test_arm_in_offboard_and_climb_by_setpoints() -> None:
    d = Px4Double()
    stream(d, 0.0, 1.0)
    d.set_mode(1.0, "OFFBOARD")
    assert d.arm(1.0, True).result == c.MAV_RESULT_ACCEPTED
    stream(d, 1.1, 2.0, UP_1_M_S)  # 1 m/s up from 1.1 s
    d.step(2.1)
    assert d.height_m == pytest.approx(1.0, abs=1e-6)
    assert d.landed_state == c.MAV_LANDED_STATE_IN_AIR


def test_land_descends_and_disarms_on_touchdown() -> None:
    d = airborne_in_hold()
    d.step(10.0)
    h = d.height_m
    d.set_mode(10.0, "AUTO_LAND")
    d.step(10.0 + h / 0.7 - 0.1)  # MPC_LAND_SPEED 0.7 m/s
    assert d.armed and d.landed_state == c.MAV_LANDED_STATE_LANDING
    d.step(10.0 + h / 0.7 + 0.1)
    assert not d.armed and d.height_m == 0.0
    assert d.landed_state == c.MAV_LANDED_STATE_ON_GROUND


def test_mode_of_set_mode_params() -> None:
    assert mode_of_params(c.PX4_MAIN_MODE_OFFBOARD, 0) == "OFFBOARD"
    assert mode_of_params(c.PX4_MAIN_MODE_AUTO, c.PX4_AUTO_SUB_MODE_LOITER) == "AUTO_LOITER"
    assert mode_of_params(42, 0) is None


# --- the line: resting on a conductor, walking it, home where it arms -------------------------


def _on_a_wire() -> tuple[Px4Double, float]:
    """Descending in OFFBOARD onto a level wire 10 m up along north (wheels 0.35 m above the
    CG): resting on it, disarmed, at t (returned)."""
    from fplir_companion.guidance.conductors import Conductor

    wire = Conductor("A", ((0.0, 0.0, -10.0), (50.0, 0.0, -10.0)))
    d = Px4Double(home_alt_msl_m=HOME_MSL_M, conductors=(wire,), pos_ned_m=(10.0, 0.02, -9.85))
    d.mode, d.armed = "OFFBOARD", True
    stream(d, 0.0, 3.0, (0.0, 0.0, 0.1))  # 0.3 m down: the wheels meet the wire at 0.2 m
    assert d.on_wire == "A" and d.landed_state == c.MAV_LANDED_STATE_ON_GROUND
    assert d.pos_ned_m[2] == pytest.approx(-10.0 + 0.35)
    assert d.arm(3.0, False).result == c.MAV_RESULT_ACCEPTED
    return d, 3.0


def test_the_wheels_rest_on_a_wire_under_them_and_miss_one_beside_them() -> None:
    _on_a_wire()
    from fplir_companion.guidance.conductors import Conductor

    wire = Conductor("A", ((0.0, 0.0, -10.0), (50.0, 0.0, -10.0)))
    d = Px4Double(conductors=(wire,), pos_ned_m=(10.0, 0.1, -9.85))  # 10 cm off: no groove
    d.mode, d.armed = "OFFBOARD", True
    stream(d, 0.0, 3.0, (0.0, 0.0, 0.1))
    assert d.on_wire is None and d.pos_ned_m[2] == pytest.approx(-9.55, abs=0.01)


def test_it_walks_the_wire_at_the_actuator_s_speed_until_its_deadman() -> None:
    d, t = _on_a_wire()
    # 0.6 of 0.5 m/s, refreshed every 0.2 s for 2 s: 0.6 m north, on the wire.
    for k in range(11):
        assert d.set_actuator(t + 0.2 * k, 0.6).result == c.MAV_RESULT_ACCEPTED
    d.step(t + 2.0)
    assert d.pos_ned_m[0] == pytest.approx(10.0 + 0.6, abs=0.01)
    assert d.pos_ned_m[2] == pytest.approx(-9.65) and d.on_wire == "A"
    # Not refreshed: it walks on for the deadman's 0.3 s, then stands.
    d.step(t + 5.0)
    assert d.pos_ned_m[0] == pytest.approx(10.0 + 0.6 + 0.3 * d.walk_deadman_s, abs=0.01)
    assert d.walk_deadman_s == 0.3
    assert d.set_actuator(t + 5.0, 1.5).result == c.MAV_RESULT_DENIED


def test_home_moves_where_it_arms_and_the_take_off_height_counts_from_there() -> None:
    d, t = _on_a_wire()
    assert d.home_ned_m == (0.0, 0.0, 0.0)
    # In OFFBOARD a second after the stream ended: refused, as PX4 refuses it without one.
    assert d.arm(t + 1.0, True).result == c.MAV_RESULT_TEMPORARILY_REJECTED
    assert d.set_mode(t + 1.0, "AUTO_LOITER").result == c.MAV_RESULT_ACCEPTED
    assert d.arm(t + 1.0, True).result == c.MAV_RESULT_ACCEPTED
    assert d.home_ned_m == pytest.approx(d.pos_ned_m)
    assert d.home_alt_msl == pytest.approx(HOME_MSL_M + 9.65)
    # 0.5 m above the wire's home: under MIS_TAKEOFF_ALT (2.5 m above home), raised to it.
    d.takeoff(t + 1.0, HOME_MSL_M + 9.65 + 0.5)
    d.step(t + 10.0)
    assert d.mode == "AUTO_LOITER" and d.height_m == pytest.approx(9.65 + 2.5, abs=0.05)
    assert d.on_wire is None
