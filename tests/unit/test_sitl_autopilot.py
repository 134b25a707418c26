"""Unit tests of the ArduCopter-like autopilot on the pure simulation (no sockets, no clock)."""

from __future__ import annotations

import itertools
import math

import pytest

from sitl.autopilot import (
    FRAME_BODY_NED,
    FRAME_BODY_OFFSET_NED,
    FRAME_LOCAL_NED,
    FRAME_LOCAL_OFFSET_NED,
    GuidedTarget,
    LandedState,
    Mode,
    decode_position_target,
    sqrt_controller,
    wrap_pi,
)
from sitl.dynamics import RigidBodyState, euler_from_quat, quat_from_yaw
from sitl.sim import SimConfig, Simulation
from sitl.wind import Wind

Z3 = (0.0, 0.0, 0.0)
POS_ONLY = 0x0FF8  # ignore vel, accel, force, yaw, yaw rate
VEL_ONLY = 0x09C7  # ignore pos, accel, yaw rate (yaw used)


def _airborne(alt_m: float = 3.0, **cfg: object) -> Simulation:
    sim = Simulation(SimConfig(**cfg))  # type: ignore[arg-type]
    ap = sim.autopilot
    assert ap.set_mode(Mode.GUIDED, 0.0).accepted
    assert ap.arm(0.0).accepted
    assert ap.takeoff(alt_m, 0.0).accepted
    sim.run_for(10.0)
    assert ap.landed_state == LandedState.IN_AIR
    return sim


def _vel(sim: Simulation, vel: tuple[float, float, float], duration_s: float) -> list[float]:
    """Stream a velocity setpoint at 10 Hz for ``duration_s``; returns north speed per step."""
    out: list[float] = []
    for i in range(round(duration_s * 400)):
        if i % 40 == 0:
            t = GuidedTarget("vel", vel_ned_m_s=vel, yaw_rad=0.0)
            assert sim.autopilot.set_position_target(t, sim.time_s)
        sim.step()
        out.append(sim.state.vel_ned_m_s[0])
    return out


def test_sqrt_controller_is_linear_near_and_sqrt_far() -> None:
    assert sqrt_controller(0.5, 1.0, 2.5) == pytest.approx(0.5)
    assert sqrt_controller(10.0, 1.0, 2.5) == pytest.approx(math.sqrt(2 * 2.5 * (10 - 1.25)))
    assert sqrt_controller(-10.0, 1.0, 2.5) == pytest.approx(-math.sqrt(2 * 2.5 * (10 - 1.25)))


def test_wrap_pi() -> None:
    assert wrap_pi(3 * math.pi / 2) == pytest.approx(-math.pi / 2)


def test_arming_refused_in_unarmable_modes_with_reason() -> None:
    sim = Simulation(SimConfig())
    ap = sim.autopilot
    for mode in (Mode.RTL, Mode.LAND, Mode.BRAKE):
        assert ap.set_mode(mode, 0.0).accepted
        res = ap.arm(0.0)
        assert not res.accepted
        assert res.reason == f"Arm: Mode {mode.name} not armable"
    texts = [t for _, t in ap.pop_statustexts()]
    assert "Arm: Mode LAND not armable" in texts
    assert not ap.armed
    assert ap.arm(0.0, force=True).accepted


def test_arming_refused_in_the_air() -> None:
    sim = _airborne()
    ap = sim.autopilot
    assert not ap.disarm(sim.time_s).accepted  # flying: refused unless forced
    assert ap.disarm(sim.time_s, force=True).accepted
    sim.run_for(0.1)
    res = ap.arm(sim.time_s)
    assert res.reason == "Arm: Vehicle not on the ground"


def test_unknown_mode_refused() -> None:
    ap = Simulation(SimConfig()).autopilot
    assert not ap.set_mode(3, 0.0).accepted
    assert ap.mode == Mode.STABILIZE


def test_takeoff_needs_guided_armed_and_ground() -> None:
    sim = Simulation(SimConfig())
    ap = sim.autopilot
    assert ap.takeoff(3.0, 0.0).reason == "Takeoff: only in GUIDED"
    ap.set_mode(Mode.GUIDED, 0.0)
    assert ap.takeoff(3.0, 0.0).reason == "Takeoff: not armed"
    ap.arm(0.0)
    assert ap.takeoff(float("nan"), 0.0).reason == "Takeoff: bad altitude"
    assert ap.takeoff(3.0, 0.0).accepted
    assert ap.landed_state == LandedState.TAKEOFF
    sim.run_for(10.0)
    assert ap.takeoff(5.0, sim.time_s).reason == "Takeoff: already flying"
    assert sim.state.pos_ned_m[2] == pytest.approx(-3.0, abs=0.05)


def test_home_is_where_it_armed_unless_a_command_locked_it() -> None:
    # Booted at (4, -2): home there, as ArduCopter's first fix.
    sim = Simulation(SimConfig(start_ned_m=(4.0, -2.0, 0.0)))
    ap = sim.autopilot
    assert ap.home_ned_m == pytest.approx((4.0, -2.0, 0.0))
    ap.set_mode(Mode.GUIDED, 0.0)
    # Arming elsewhere (the robot carried to (7, 1)): home moves there, and the take-off
    # altitude is measured from it.
    sim.state = RigidBodyState(pos_ned_m=(7.0, 1.0, 0.0))
    sim.run_for(0.1)
    assert ap.arm(sim.time_s).accepted
    assert ap.home_ned_m == pytest.approx((7.0, 1.0, 0.0), abs=1e-3)
    # Locked (MAV_CMD_DO_SET_HOME, param1 = 1): a disarm and an arm somewhere else keep it.
    ap.set_home_here()
    assert ap.disarm(sim.time_s).accepted
    sim.state = RigidBodyState(pos_ned_m=(9.0, 1.0, 0.0))
    sim.run_for(0.1)
    assert ap.arm(sim.time_s).accepted
    assert ap.home_ned_m == pytest.approx((7.0, 1.0, 0.0), abs=1e-3)


def test_setpoints_ignored_on_ground_and_outside_guided() -> None:
    sim = Simulation(SimConfig())
    ap = sim.autopilot
    t = GuidedTarget("vel", vel_ned_m_s=(1.0, 0.0, 0.0))
    ap.set_mode(Mode.GUIDED, 0.0)
    ap.arm(0.0)
    assert not ap.set_position_target(t, 0.0)  # landed
    sim.run_for(2.0)
    assert sim.state.pos_ned_m == pytest.approx((0.0, 0.0, 0.0))
    air = _airborne()
    air.autopilot.set_mode(Mode.LOITER, air.time_s)
    assert not air.autopilot.set_position_target(t, air.time_s)


def test_hover_holds_altitude_within_10cm_in_still_air() -> None:
    sim = _airborne()
    downs = []
    for _ in range(400 * 10):
        sim.step()
        downs.append(sim.state.pos_ned_m[2])
    assert max(abs(d + 3.0) for d in downs) < 0.1


@pytest.mark.slow
def test_hover_in_steady_wind_and_gusts_stays_close() -> None:
    sim = _airborne(wind=Wind((3.0, 0.0, 0.0), 0.5, seed=1))
    sim.run_for(10.0)
    errs = []
    for _ in range(400 * 10):
        sim.step()
        p = sim.state.pos_ned_m
        errs.append(math.dist(p, (0.0, 0.0, -3.0)))
    assert max(errs) < 0.5


def test_velocity_step_settles_within_2s() -> None:
    sim = _airborne()
    vn = _vel(sim, (1.0, 0.0, 0.0), 4.0)
    outside = [i for i, v in enumerate(vn) if abs(v - 1.0) > 0.05]
    settle_s = (outside[-1] + 1) / 400.0
    assert settle_s < 2.0
    assert max(vn) < 1.1


@pytest.mark.slow
def test_guid_timeout_brakes_to_hover() -> None:
    sim = _airborne()
    ap = sim.autopilot
    assert ap.set_position_target(GuidedTarget("vel", vel_ned_m_s=(2.0, 0.0, 0.0)), sim.time_s)
    sim.run_for(2.9)
    assert sim.state.vel_ned_m_s[0] == pytest.approx(2.0, abs=0.1)  # still within GUID_TIMEOUT
    sim.run_for(5.0)
    assert math.hypot(*sim.state.vel_ned_m_s[:2]) < 0.05
    n_stop = sim.state.pos_ned_m[0]
    sim.run_for(3.0)
    assert sim.state.pos_ned_m[0] == pytest.approx(n_stop, abs=0.05)


def test_nan_velocity_means_stop() -> None:
    sim = _airborne()
    _vel(sim, (1.0, 0.0, 0.0), 2.0)
    st = sim.state
    t = decode_position_target(
        FRAME_LOCAL_NED, VEL_ONLY, Z3, (math.nan, 0.0, 0.0), Z3, 0.0, 0.0, st
    )
    assert t.kind == "stop"
    assert sim.autopilot.set_position_target(t, sim.time_s)
    sim.run_for(4.0)
    assert math.hypot(*sim.state.vel_ned_m_s[:2]) < 0.05


@pytest.mark.slow
def test_position_target_is_reached() -> None:
    sim = _airborne()
    t = decode_position_target(
        FRAME_LOCAL_NED, POS_ONLY, (4.0, -2.0, -5.0), Z3, Z3, 0, 0, sim.state
    )
    assert t.kind == "pos"
    sim.autopilot.set_position_target(t, sim.time_s)
    sim.run_for(15.0)
    assert sim.state.pos_ned_m == pytest.approx((4.0, -2.0, -5.0), abs=0.05)


@pytest.mark.slow
def test_acceleration_target_accelerates_then_times_out() -> None:
    sim = _airborne()
    t = GuidedTarget("accel", acc_ned_m_s2=(1.0, 0.0, 0.0))
    sim.autopilot.set_position_target(t, sim.time_s)
    sim.run_for(1.5)
    assert sim.state.vel_ned_m_s[0] > 0.8
    sim.run_for(8.0)
    assert abs(sim.state.vel_ned_m_s[0]) < 0.05


@pytest.mark.slow
def test_yaw_and_yaw_rate_targets() -> None:
    sim = _airborne()
    ap = sim.autopilot
    ap.set_position_target(GuidedTarget("vel", vel_ned_m_s=Z3, yaw_rad=1.0), sim.time_s)
    sim.run_for(5.0)

    assert euler_from_quat(sim.state.quat_wxyz)[2] == pytest.approx(1.0, abs=0.03)
    ap.set_position_target(GuidedTarget("vel", vel_ned_m_s=Z3, yaw_rate_rad_s=0.2), sim.time_s)
    y0 = euler_from_quat(sim.state.quat_wxyz)[2]
    sim.run_for(2.0)
    assert wrap_pi(euler_from_quat(sim.state.quat_wxyz)[2] - y0) == pytest.approx(0.4, abs=0.05)


def test_decode_frames_and_masks() -> None:
    st = RigidBodyState(pos_ned_m=(10.0, 20.0, -5.0), quat_wxyz=quat_from_yaw(math.pi / 2))
    local = decode_position_target(FRAME_LOCAL_NED, POS_ONLY, (1.0, 2.0, -3.0), Z3, Z3, 0, 0, st)
    assert local.pos_ned_m == (1.0, 2.0, -3.0)
    off = decode_position_target(
        FRAME_LOCAL_OFFSET_NED, POS_ONLY, (1.0, 2.0, -3.0), Z3, Z3, 0, 0, st
    )
    assert off.pos_ned_m == pytest.approx((11.0, 22.0, -8.0))
    # Facing east: body forward 1 m is 1 m east; body velocity forward is east.
    body = decode_position_target(FRAME_BODY_NED, POS_ONLY, (1.0, 0.0, 0.0), Z3, Z3, 0, 0, st)
    assert body.pos_ned_m == pytest.approx((10.0, 21.0, -5.0))
    bvel = decode_position_target(
        FRAME_BODY_OFFSET_NED, VEL_ONLY, Z3, (1.0, 0.0, 0.0), Z3, 0.5, 0, st
    )
    assert bvel.kind == "vel"
    assert bvel.vel_ned_m_s == pytest.approx((0.0, 1.0, 0.0), abs=1e-12)
    assert bvel.yaw_rad == pytest.approx(math.pi / 2 + 0.5)  # relative only in frame 9
    bned = decode_position_target(FRAME_BODY_NED, VEL_ONLY, Z3, (1.0, 0.0, 0.0), Z3, 0.5, 0, st)
    assert bned.yaw_rad == pytest.approx(0.5)
    # Any bit of a group ignores the whole group.
    one_bit = decode_position_target(
        FRAME_LOCAL_NED, 0x0001 | 0x1C0 | 0xC00, (9.0, 9.0, 9.0), (1.0, 0.0, 0.0), Z3, 0, 0, st
    )
    assert one_bit.kind == "vel"
    posvel = decode_position_target(
        FRAME_LOCAL_NED, 0x1C0 | 0xC00, (1.0, 0, 0), (1.0, 0, 0), Z3, 0, 0, st
    )
    assert posvel.kind == "posvel"
    acc = decode_position_target(FRAME_LOCAL_NED, 0x03F | 0xC00, Z3, Z3, (0.5, 0, 0), 0, 0, st)
    assert acc.kind == "accel"
    assert acc.yaw_rad is None and acc.yaw_rate_rad_s is None
    assert decode_position_target(6, POS_ONLY, Z3, Z3, Z3, 0, 0, st).kind == "stop"
    assert decode_position_target(FRAME_LOCAL_NED, 0x0FFF, Z3, Z3, Z3, 0, 0, st).kind == "stop"
    inf = decode_position_target(FRAME_LOCAL_NED, VEL_ONLY, Z3, (math.inf, 0, 0), Z3, 0, 0, st)
    assert inf.kind == "stop"


@pytest.mark.slow
def test_land_mode_lands_and_disarms() -> None:
    sim = _airborne()
    ap = sim.autopilot
    assert ap.land(sim.time_s).accepted
    assert ap.landed_state == LandedState.LANDING
    sim.run_for(12.0)
    assert sim.state.pos_ned_m[2] == 0.0
    assert ap.landed_state == LandedState.ON_GROUND
    assert not ap.armed


@pytest.mark.slow
def test_rtl_returns_home_and_lands() -> None:
    sim = _airborne()
    ap = sim.autopilot
    ap.set_position_target(GuidedTarget("pos", pos_ned_m=(6.0, 3.0, -3.0), yaw_rad=0.0), sim.time_s)
    sim.run_for(10.0)
    ap.set_mode(Mode.RTL, sim.time_s)
    sim.run_for(60.0)
    assert sim.state.pos_ned_m == pytest.approx((0.0, 0.0, 0.0), abs=0.3)
    assert not ap.armed


@pytest.mark.slow
def test_brake_and_loiter_hold_position() -> None:
    sim = _airborne()
    _vel(sim, (2.0, 0.0, 0.0), 3.0)
    sim.autopilot.set_mode(Mode.BRAKE, sim.time_s)
    sim.run_for(6.0)
    p = sim.state.pos_ned_m
    sim.autopilot.set_mode(Mode.LOITER, sim.time_s)
    sim.run_for(5.0)
    assert sim.state.pos_ned_m == pytest.approx(p, abs=0.05)
    assert math.hypot(*sim.state.vel_ned_m_s) < 0.02


def test_auto_disarm_after_delay_on_ground() -> None:
    sim = Simulation(SimConfig())
    ap = sim.autopilot
    ap.set_mode(Mode.GUIDED, 0.0)
    ap.arm(0.0)
    sim.run_for(9.5)
    assert ap.armed
    sim.run_for(1.0)
    assert not ap.armed


@pytest.mark.slow
def test_same_inputs_give_identical_trajectories() -> None:
    a = _airborne(wind=Wind((1.0, 1.0, 0.0), 0.5, seed=3))
    b = _airborne(wind=Wind((1.0, 1.0, 0.0), 0.5, seed=3))
    _vel(a, (1.0, 0.5, -0.2), 3.0)
    _vel(b, (1.0, 0.5, -0.2), 3.0)
    assert a.state == b.state


# ---------------------------------------------------------------- ArduCopter's GUIDED velocity control


def _stream(
    sim: Simulation,
    vel: tuple[float, float, float],
    duration_s: float,
    acc: tuple[float, float, float] | None = None,
) -> list[tuple[float, float, float]]:
    """Stream a velocity (+ acceleration) target at 20 Hz; (t, shaped target vn, vehicle vn)."""
    out = []
    t0 = sim.time_s
    for i in range(round(duration_s * 400)):
        if i % 20 == 0:
            t = GuidedTarget("vel", vel_ned_m_s=vel, acc_ned_m_s2=acc or Z3, yaw_rad=0.0)
            assert sim.autopilot.set_position_target(t, sim.time_s)
        sim.step()
        out.append(
            (
                sim.time_s - t0,
                sim.autopilot.position_target().vel_ned_m_s[0],
                sim.state.vel_ned_m_s[0],
            )
        )
    return out


@pytest.mark.slow
def test_velocity_target_is_shaped_with_jerk_and_accel_limits() -> None:
    # shape_vel_accel: the target acceleration ramps at PSC_JERK_XY (5 m/s³) and stays within
    # WPNAV_ACCEL, so the target velocity starts as 0.5 * j * t² (5 % of 0.5 m/s at 0.1 s).
    sim = _airborne()
    ap = sim.autopilot
    _stream(sim, Z3, 1.0)
    accs = []
    rows = []
    for i in range(400 * 3):
        if i % 20 == 0:
            target = GuidedTarget("vel", vel_ned_m_s=(2.0, 0.0, 0.0), yaw_rad=0.0)
            assert ap.set_position_target(target, sim.time_s)
        sim.step()
        accs.append(ap.position_target().acc_ned_m_s2[0])
        rows.append(ap.position_target().vel_ned_m_s[0])
    assert rows[39] == pytest.approx(0.5 * 5.0 * 0.1**2, rel=0.05)
    assert max(accs) <= ap.params.accel_xy_m_s2 + 1e-9
    jerks = [abs(b - a) * 400 for a, b in itertools.pairwise(accs)]
    assert max(jerks) <= ap.params.jerk_m_s3 + 1e-6


@pytest.mark.slow
def test_velocity_control_also_holds_the_integrated_position() -> None:
    # GUID_OPTIONS = 0: ArduCopter stabilises the position of the shaped target too, so a wind
    # gust that pushes the hovering vehicle away is undone, not just stopped.
    sim = _airborne()
    _stream(sim, Z3, 2.0)
    n0 = sim.state.pos_ned_m[0]
    sim.wind = Wind((3.0, 0.0, 0.0))
    _stream(sim, Z3, 3.0)
    pushed = sim.state.pos_ned_m[0] - n0
    _stream(sim, Z3, 12.0)
    assert pushed > 0.05
    assert sim.state.pos_ned_m[0] - n0 == pytest.approx(0.0, abs=0.02)


@pytest.mark.slow
def test_acceleration_feed_forward_removes_the_ramp_lag() -> None:
    # set_velaccel: the acceleration field is added to the shaped acceleration, so a velocity
    # ramp sent with its acceleration is followed without the shaping's lag (~ 1 / KPa = 0.5 s).
    lags = {}
    for with_ff in (False, True):
        sim = _airborne()
        _stream(sim, Z3, 2.0)
        errs = []
        for k in range(20):  # 0.5 m/s² for 1 s, at 20 Hz
            vel = 0.5 * k * 0.05
            rows = _stream(sim, (vel, 0.0, 0.0), 0.05, (0.5, 0.0, 0.0) if with_ff else None)
            if k >= 10:
                errs.append((vel + 0.025 - rows[-1][2]) / 0.5)
        lags[with_ff] = sum(errs) / len(errs)
    assert lags[False] > 0.35
    assert lags[True] < 0.1


@pytest.mark.slow
def test_nan_setpoint_brakes_along_the_shaped_profile_and_holds() -> None:
    # ModeGuided::init(true): velocity control toward zero from the current velocity, so the
    # brake is jerk-limited and within WPNAV_ACCEL, without reversing, and the stop is held.
    sim = _airborne()
    _stream(sim, (1.0, 0.0, 0.0), 6.0)
    n0 = sim.state.pos_ned_m[0]
    st = sim.state
    stop = decode_position_target(
        FRAME_LOCAL_NED, VEL_ONLY, Z3, (math.nan, 0.0, 0.0), Z3, 0.0, 0.0, st
    )
    assert sim.autopilot.set_position_target(stop, sim.time_s)
    vn = []
    for _ in range(400 * 4):
        sim.step()
        vn.append(sim.state.vel_ned_m_s[0])
    decel = max((a - b) * 400 for a, b in itertools.pairwise(vn))
    assert decel < sim.autopilot.params.accel_xy_m_s2
    assert min(vn) > -0.05
    n_stop = sim.state.pos_ned_m[0]
    assert 0.4 < n_stop - n0 < 1.0
    sim.run_for(5.0)
    assert sim.state.pos_ned_m[0] == pytest.approx(n_stop, abs=0.03)


def _circle_error_m(
    accel_feed_forward: bool, radius_m: float = 1.0, speed_m_s: float = 0.5
) -> float:
    """Fly a position + velocity (+ acceleration) target round a level circle, sent at 20 Hz
    as ArduCopter's set_destination_posvelaccel; the worst radial error after 8 s (m)."""
    sim = _airborne()
    ap = sim.autopilot
    p0 = sim.state.pos_ned_m
    centre = (p0[0] - radius_m, p0[1], p0[2])
    w = speed_m_s / radius_m
    worst = 0.0
    t0 = sim.time_s
    for i in range(round(16.0 * 400)):
        t = sim.time_s - t0
        if i % 20 == 0:
            c, s = math.cos(w * t), math.sin(w * t)
            pos = (centre[0] + radius_m * c, centre[1] + radius_m * s, centre[2])
            vel = (-speed_m_s * s, speed_m_s * c, 0.0)
            a = speed_m_s * w if accel_feed_forward else 0.0
            target = GuidedTarget("posvel", pos, vel, (-a * c, -a * s, 0.0), yaw_rad=0.0)
            assert ap.set_position_target(target, sim.time_s)
        sim.step()
        if t > 8.0:
            p = sim.state.pos_ned_m
            worst = max(worst, abs(math.hypot(p[0] - centre[0], p[1] - centre[1]) - radius_m))
    return worst


def test_position_velocity_acceleration_target_tracks_a_circle() -> None:
    # The centripetal v²/r = 0.25 m/s² fed forward: the position controller leans into the
    # turn before the position error grows; without it the error must build up first.
    with_ff = _circle_error_m(True)
    without_ff = _circle_error_m(False)
    assert with_ff < 0.01
    assert without_ff > 5.0 * with_ff


def test_position_velocity_target_moves_on_between_setpoints_and_holds_at_timeout() -> None:
    # One setpoint, then silence: the target position moves on with the velocity (and the
    # velocity with the acceleration) until GUID_TIMEOUT, then the position is held.
    sim = _airborne()
    ap = sim.autopilot
    p0 = sim.state.pos_ned_m
    target = GuidedTarget("posvel", p0, (0.2, 0.0, 0.0), (0.05, 0.0, 0.0), yaw_rad=0.0)
    assert ap.set_position_target(target, sim.time_s)
    sim.run_for(3.0)  # GUID_TIMEOUT: 3 s
    # Where the target was when it stopped: 0.2·3 + 0.05·3²/2 = 0.825 m on.
    assert ap.position_target().pos_ned_m[0] - p0[0] == pytest.approx(0.825, abs=0.05)
    sim.run_for(6.0)
    assert sim.state.pos_ned_m[0] - p0[0] == pytest.approx(0.825, abs=0.1)
    assert abs(sim.state.vel_ned_m_s[0]) < 0.02


# --- GUIDED angle control (SET_ATTITUDE_TARGET) ----------------------------------------------


def _armed_on_ground() -> Simulation:
    sim = Simulation(SimConfig())
    ap = sim.autopilot
    assert ap.set_mode(Mode.GUIDED, 0.0).accepted
    assert ap.arm(0.0).accepted
    sim.step()
    return sim


def test_a_climbing_attitude_takes_off_after_the_spool_up_and_holds_the_attitude() -> None:
    from sitl.autopilot import SPOOL_TIME_S

    sim = _armed_on_ground()
    ap = sim.autopilot
    roll = math.radians(5.0)
    t0 = sim.time_s
    # A climb of 0.3 m/s at 5° of roll, streamed at 20 Hz: landed through the spool-up.
    while sim.time_s < t0 + SPOOL_TIME_S - 0.05:
        assert ap.set_attitude_target(roll, 0.0, 0.0, 0.3, sim.time_s)
        sim.run_for(0.05)
        assert ap.land_complete and ap.landed_state == LandedState.ON_GROUND
    while sim.time_s < t0 + 4.0:
        assert ap.set_attitude_target(roll, 0.0, 0.0, 0.3, sim.time_s)
        sim.run_for(0.05)
    assert not ap.land_complete and ap.landed_state == LandedState.IN_AIR
    r, p, _ = euler_from_quat(sim.state.quat_wxyz)
    assert r == pytest.approx(roll, abs=math.radians(0.5))
    assert p == pytest.approx(0.0, abs=math.radians(0.5))
    assert -sim.state.vel_ned_m_s[2] == pytest.approx(0.3, abs=0.05)
    # Rolled right: the thrust pushes it east.
    assert sim.state.vel_ned_m_s[1] > 0.1


def test_an_attitude_without_a_climb_does_not_take_off() -> None:
    sim = _armed_on_ground()
    ap = sim.autopilot
    for _ in range(40):
        assert ap.set_attitude_target(0.0, 0.0, 0.0, 0.0, sim.time_s)
        sim.run_for(0.05)
    assert ap.land_complete and sim.state.pos_ned_m[2] == pytest.approx(0.0, abs=0.01)
    assert not ap.set_attitude_target(0.0, 0.0, 0.0, math.nan, sim.time_s)


def test_a_velocity_target_during_the_spool_up_keeps_it_on_the_ground() -> None:
    # A brake (a stale stream's, an abort's) while an angle take-off spools up: it stays down.
    sim = _armed_on_ground()
    ap = sim.autopilot
    assert ap.set_attitude_target(0.0, 0.0, 0.0, 0.3, sim.time_s)
    sim.run_for(0.2)
    assert not ap.set_position_target(GuidedTarget("vel", vel_ned_m_s=Z3), sim.time_s)
    sim.run_for(2.0)
    assert ap.land_complete and sim.state.pos_ned_m[2] == pytest.approx(0.0, abs=0.01)


def test_a_velocity_target_after_the_attitude_keeps_its_lean() -> None:
    # ArduCopter's NE_init_controller: the velocity integrator starts from the lean flown, so
    # a robot leaning into a wind keeps leaning when its velocity targets take over.
    sim = Simulation(SimConfig(wind=Wind((0.0, -5.0, 0.0))))
    ap = sim.autopilot
    assert ap.set_mode(Mode.GUIDED, 0.0).accepted
    assert ap.arm(0.0).accepted
    lean = math.atan(47.5 / 38.0 / 9.80665)  # 5 m/s on the SITL's airframe: right side down
    t0 = sim.time_s
    while sim.time_s < t0 + 6.0:
        ap.set_attitude_target(lean, 0.0, 0.0, 0.3, sim.time_s)
        sim.run_for(0.05)
    before = sim.state.pos_ned_m
    assert abs(sim.state.vel_ned_m_s[1]) < 0.05
    east = [sim.state.pos_ned_m[1]]
    for _ in range(60):
        t = GuidedTarget("vel", vel_ned_m_s=Z3, yaw_rad=0.0)
        assert ap.set_position_target(t, sim.time_s)
        sim.run_for(0.05)
        east.append(sim.state.pos_ned_m[1])
    assert max(abs(e - before[1]) for e in east) < 0.05
    assert euler_from_quat(sim.state.quat_wxyz)[0] == pytest.approx(lean, abs=math.radians(1.0))


def test_the_attitude_times_out_to_level_holding_the_height() -> None:
    sim = _armed_on_ground()
    ap = sim.autopilot
    t0 = sim.time_s
    while sim.time_s < t0 + 3.0:
        ap.set_attitude_target(0.0, math.radians(-4.0), 0.0, 0.5, sim.time_s)
        sim.run_for(0.05)
    sim.run_for(ap.params.guid_timeout_s + 3.0)  # silence past GUID_TIMEOUT
    r, p, _ = euler_from_quat(sim.state.quat_wxyz)
    assert (r, p) == (pytest.approx(0.0, abs=0.01), pytest.approx(0.0, abs=0.01))
    assert sim.state.vel_ned_m_s[2] == pytest.approx(0.0, abs=0.05)
    assert not ap.land_complete
