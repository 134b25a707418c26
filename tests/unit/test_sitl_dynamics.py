"""Unit tests of the pure FPLIR airframe model (sitl/dynamics.py)."""

from __future__ import annotations

import ast
import math
from pathlib import Path

import pytest

from sitl.dynamics import (
    GRAVITY_M_S2,
    ZERO_ROTORS,
    RigidBodyState,
    VehicleParams,
    euler_from_quat,
    quat_from_euler,
    resting_state,
    step,
)

PARAMS = VehicleParams()
DT_S = 1.0 / 400.0


def _hover_rotors() -> tuple[float, float, float, float, float, float]:
    h = PARAMS.hover_rpm
    return (h, h, h, h, h, h)


def test_table1_parameters_are_the_defaults() -> None:
    assert PARAMS.mass_kg == 38.0
    assert PARAMS.arm_m == 0.88
    assert PARAMS.inertia_kg_m2 == (5.8, 5.8, 8.5)
    assert PARAMS.k_thrust_n_per_rpm2 == pytest.approx(1.6865e-6)
    assert PARAMS.k_torque_nm_per_rpm2 == pytest.approx(2.9250e-8)


def test_coefficients_give_sane_hover_speed_and_margin() -> None:
    # Per rpm², hover needs ~6070 rpm and 62 N per rotor; the margin is about 2.
    assert PARAMS.hover_rpm == pytest.approx(6068.5, abs=1.0)
    assert PARAMS.hover_rpm < PARAMS.rotor_max_rpm
    assert PARAMS.thrust_to_weight == pytest.approx(1.96, abs=0.01)
    assert PARAMS.torque_per_thrust_m == pytest.approx(0.01734, abs=1e-4)


def test_rests_on_ground_when_motors_off() -> None:
    s = resting_state(1.0, 2.0, 0.3)
    for _ in range(400):
        s = step(PARAMS, s, ZERO_ROTORS, (0.0, 0.0, 0.0), DT_S)
    assert s.pos_ned_m == pytest.approx((1.0, 2.0, 0.0))
    assert s.vel_ned_m_s == (0.0, 0.0, 0.0)
    assert s.on_ground
    assert euler_from_quat(s.quat_wxyz)[2] == pytest.approx(0.3)


def test_hover_thrust_holds_altitude_and_free_fall_is_g() -> None:
    s = RigidBodyState(pos_ned_m=(0.0, 0.0, -10.0), rotor_rpm=_hover_rotors(), on_ground=False)
    for _ in range(400):
        s = step(PARAMS, s, _hover_rotors(), (0.0, 0.0, 0.0), DT_S)
    assert s.pos_ned_m[2] == pytest.approx(-10.0, abs=1e-6)
    assert s.rate_frd_rad_s == pytest.approx((0.0, 0.0, 0.0), abs=1e-9)
    f = RigidBodyState(pos_ned_m=(0.0, 0.0, -100.0), on_ground=False)
    f = step(PARAMS, f, ZERO_ROTORS, (0.0, 0.0, 0.0), DT_S)
    assert f.vel_ned_m_s[2] == pytest.approx(GRAVITY_M_S2 * DT_S)


def test_touch_down_never_sinks() -> None:
    s = RigidBodyState(pos_ned_m=(0.0, 0.0, -0.005), vel_ned_m_s=(0.0, 0.0, 3.0), on_ground=False)
    s = step(PARAMS, s, ZERO_ROTORS, (0.0, 0.0, 0.0), DT_S)
    assert s.pos_ned_m[2] == 0.0
    assert s.vel_ned_m_s == (0.0, 0.0, 0.0)
    assert s.on_ground


def test_motor_lag_is_first_order() -> None:
    s = RigidBodyState()
    cmd = (5000.0,) * 6
    n = round(PARAMS.motor_tau_s / DT_S)
    for _ in range(n):
        s = step(PARAMS, s, cmd, (0.0, 0.0, 0.0), DT_S)
    # After one time constant a first-order lag reaches 1 - 1/e of the step.
    assert s.rotor_rpm[0] == pytest.approx(5000.0 * (1 - math.exp(-1)), rel=0.02)


def test_thrust_saturates() -> None:
    s = RigidBodyState(rotor_rpm=(PARAMS.rotor_max_rpm,) * 6)
    s = step(PARAMS, s, (1e6,) * 6, (0.0, 0.0, 0.0), DT_S)
    assert max(s.rotor_rpm) == pytest.approx(PARAMS.rotor_max_rpm)


def test_differential_thrust_rolls_right_and_spin_yaws() -> None:
    h = PARAMS.hover_rpm
    # Rotors 4..6 are on the left (east negative in FRD y): more thrust there rolls right.
    left_heavy = (h, h, h, h * 1.05, h * 1.05, h * 1.05)
    s = RigidBodyState(pos_ned_m=(0.0, 0.0, -10.0), rotor_rpm=left_heavy, on_ground=False)
    s = step(PARAMS, s, left_heavy, (0.0, 0.0, 0.0), DT_S)
    assert s.rate_frd_rad_s[0] > 0.0
    ccw_heavy = (h * 1.05, h, h * 1.05, h, h * 1.05, h)
    s = RigidBodyState(pos_ned_m=(0.0, 0.0, -10.0), rotor_rpm=ccw_heavy, on_ground=False)
    s = step(PARAMS, s, ccw_heavy, (0.0, 0.0, 0.0), DT_S)
    assert s.rate_frd_rad_s[2] > 0.0
    assert s.rate_frd_rad_s[0] == pytest.approx(0.0, abs=1e-9)


def test_wind_drag_pushes_downwind() -> None:
    s = RigidBodyState(pos_ned_m=(0.0, 0.0, -10.0), rotor_rpm=_hover_rotors(), on_ground=False)
    for _ in range(40):
        s = step(PARAMS, s, _hover_rotors(), (5.0, 0.0, 0.0), DT_S)
    assert s.vel_ned_m_s[0] > 0.0
    assert s.vel_ned_m_s[1] == pytest.approx(0.0, abs=1e-12)


def test_euler_quaternion_round_trip() -> None:
    q = quat_from_euler(0.1, -0.2, 2.5)
    assert euler_from_quat(q) == pytest.approx((0.1, -0.2, 2.5))


@pytest.mark.parametrize("module", ["dynamics", "autopilot", "sim", "wind", "kinematic"])
def test_core_modules_are_pure(module: str) -> None:
    src = (Path(__file__).parents[2] / "sitl" / f"{module}.py").read_text()
    imported: set[str] = set()
    for node in ast.walk(ast.parse(src)):
        if isinstance(node, ast.Import):
            imported |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module:
            imported.add(node.module.split(".")[0])
    assert not imported & {"asyncio", "socket", "pymavlink", "zenoh", "time", "fplir_companion"}
    for clock in ("time.time", "monotonic", "perf_counter"):
        assert clock not in src
