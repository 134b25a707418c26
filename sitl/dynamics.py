"""Six-degree-of-freedom rigid-body model of the FPLIR hexarotor (pure).

The vehicle is the paper's flying–walking inspection robot (Table 1): 38 kg, 1.76 × 1.76 × 1.1 m,
rotor arm 0.88 m, Ix = Iy = 5.8, Iz = 8.5 kg·m², thrust coefficient k_f = 1.6865e-6 and rotor
torque coefficient k_c = 2.9250e-8. Six rotors sit in a hexa-X layout with alternating spin; each
motor follows its speed command with a first-order lag and saturates at ``rotor_max_rpm``.

Frames: the world frame is local NED (origin at home, on the ground), the body frame is FRD
(forward, right, down). Attitude is the unit quaternion ``(w, x, y, z)`` rotating body vectors into
NED. The ground is the plane ``down = 0``.

Units of Table 1. With rotor speed in rad/s the listed k_f gives a hover speed of about 6070 rad/s
(58 000 rpm), impossible for a 38 kg machine's large propellers. Read with rotor speed in rpm,
the same number gives a hover speed of about 6070 rpm with 62 N per rotor, and the torque/thrust
ratio k_c/k_f = 0.0173 m is typical of real propellers. The model therefore takes both
coefficients per rpm² (N/rpm² and N·m/rpm²). The paper calls k_f an "atmospheric drag
coefficient"; in the rotor equations it can only be the thrust coefficient, which is how it is
used here. With ``rotor_max_rpm = 8500`` the thrust-to-weight ratio is 1.96.

Everything here is pure: no clock, no I/O. Time and step length are arguments, so the same inputs
give bit-identical trajectories. The hot path uses plain floats and tuples, not numpy, because
numpy on 3-vectors is about ten times slower in CPython and the model must run at well over
50 × real time at a 400 Hz step.

References
----------
.. [1] "Three-Dimensional Path-Following Control Method for Flying–Walking Power Line Inspection
   Robot Based on Improved Line of Sight", MDPI 2023, Table 1.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]
Rotors = tuple[float, float, float, float, float, float]

GRAVITY_M_S2 = 9.80665
ZERO3: Vec3 = (0.0, 0.0, 0.0)
ZERO_ROTORS: Rotors = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)

# Hexa-X arms at ±30°, ±90°, ±150° from the nose; spin alternates around the ring so the yaw
# reaction torques cancel in hover. +1: rotor turns counter-clockwise seen from above, which
# pushes the body clockwise (positive yaw in FRD).
_ARM_ANGLES_RAD: tuple[float, ...] = tuple(math.radians(a) for a in (30, 90, 150, 210, 270, 330))
ROTOR_SPIN: Rotors = (1.0, -1.0, 1.0, -1.0, 1.0, -1.0)


@dataclass(frozen=True)
class VehicleParams:
    """Physical parameters of the FPLIR (Table 1 of [1] plus the values the paper leaves open).

    Parameters
    ----------
    mass_kg : float
        Total mass (Table 1: 38 kg).
    size_lwh_m : tuple of float
        Length × width × height (Table 1: 1.76 × 1.76 × 1.1 m); sets the drag reference.
    arm_m : float
        Rotor centre to body centre (Table 1: r = 0.88 m).
    inertia_kg_m2 : tuple of float
        Body-axis moments of inertia Ix, Iy, Iz (Table 1: 5.8, 5.8, 8.5 kg·m²).
    k_thrust_n_per_rpm2 : float
        Rotor thrust coefficient k_f (Table 1: 1.6865e-6), per rpm² (see module docstring).
    k_torque_nm_per_rpm2 : float
        Rotor torque coefficient k_c (Table 1: 2.9250e-8), per rpm².
    rotor_max_rpm, rotor_idle_rpm : float
        Saturation and armed idle ("spin when armed") speeds. Not in the paper; chosen for a
        thrust-to-weight ratio of about 2 like heavy-lift hexarotors.
    motor_tau_s : float
        First-order time constant of motor + ESC speed response (large motors: ~50 ms).
    drag_linear_n_s_m, drag_quadratic_n_s2_m2 : float
        Translational drag on the air-relative velocity: linear (rotor induced drag) and
        quadratic (bluff body, ~1.2 m² frontal area).
    drag_rot_nm_s_rad : float
        Rotational damping from the rotors and the airframe.
    """

    mass_kg: float = 38.0
    size_lwh_m: Vec3 = (1.76, 1.76, 1.1)
    arm_m: float = 0.88
    inertia_kg_m2: Vec3 = (5.8, 5.8, 8.5)
    k_thrust_n_per_rpm2: float = 1.6865e-6
    k_torque_nm_per_rpm2: float = 2.9250e-8
    rotor_max_rpm: float = 8500.0
    rotor_idle_rpm: float = 1200.0
    motor_tau_s: float = 0.05
    drag_linear_n_s_m: float = 2.0
    drag_quadratic_n_s2_m2: float = 1.5
    drag_rot_nm_s_rad: float = 1.5

    @property
    def rotor_max_thrust_n(self) -> float:
        """Thrust of one rotor at ``rotor_max_rpm``."""
        return self.k_thrust_n_per_rpm2 * self.rotor_max_rpm**2

    @property
    def rotor_idle_thrust_n(self) -> float:
        """Thrust of one rotor at ``rotor_idle_rpm``."""
        return self.k_thrust_n_per_rpm2 * self.rotor_idle_rpm**2

    @property
    def hover_rpm(self) -> float:
        """Rotor speed at which six rotors carry the weight."""
        return math.sqrt(self.mass_kg * GRAVITY_M_S2 / (6.0 * self.k_thrust_n_per_rpm2))

    @property
    def thrust_to_weight(self) -> float:
        """Maximum total thrust over weight (the thrust margin)."""
        return 6.0 * self.rotor_max_thrust_n / (self.mass_kg * GRAVITY_M_S2)

    @property
    def torque_per_thrust_m(self) -> float:
        """Yaw reaction torque per newton of rotor thrust, k_c / k_f."""
        return self.k_torque_nm_per_rpm2 / self.k_thrust_n_per_rpm2

    @property
    def rotor_pos_frd_m(self) -> tuple[tuple[float, float], ...]:
        """Rotor hub positions (forward, right) in the body frame."""
        return tuple((self.arm_m * math.cos(a), self.arm_m * math.sin(a)) for a in _ARM_ANGLES_RAD)


@dataclass(frozen=True)
class RigidBodyState:
    """State of the airframe.

    Parameters
    ----------
    pos_ned_m : position of the centre of mass, local NED, m (down = 0 is the ground).
    vel_ned_m_s : velocity over ground, NED, m/s.
    quat_wxyz : attitude quaternion, body FRD -> NED.
    rate_frd_rad_s : body angular rate (p, q, r), rad/s.
    rotor_rpm : actual speed of rotors 1..6, rpm.
    on_ground : resting on the ground (thrust cannot lift it).
    """

    pos_ned_m: Vec3 = ZERO3
    vel_ned_m_s: Vec3 = ZERO3
    quat_wxyz: Quat = (1.0, 0.0, 0.0, 0.0)
    rate_frd_rad_s: Vec3 = ZERO3
    rotor_rpm: Rotors = ZERO_ROTORS
    on_ground: bool = True


def resting_state(north_m: float, east_m: float, yaw_rad: float = 0.0) -> RigidBodyState:
    """State of the robot standing on the ground at (north, east), facing ``yaw_rad``."""
    return RigidBodyState(pos_ned_m=(north_m, east_m, 0.0), quat_wxyz=quat_from_yaw(yaw_rad))


def quat_from_yaw(yaw_rad: float) -> Quat:
    """Level attitude facing ``yaw_rad`` (clockwise from north)."""
    return (math.cos(0.5 * yaw_rad), 0.0, 0.0, math.sin(0.5 * yaw_rad))


def quat_from_euler(roll_rad: float, pitch_rad: float, yaw_rad: float) -> Quat:
    """Quaternion of ZYX (yaw, pitch, roll) Euler angles."""
    cr, sr = math.cos(0.5 * roll_rad), math.sin(0.5 * roll_rad)
    cp, sp = math.cos(0.5 * pitch_rad), math.sin(0.5 * pitch_rad)
    cy, sy = math.cos(0.5 * yaw_rad), math.sin(0.5 * yaw_rad)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )


def euler_from_quat(q: Quat) -> Vec3:
    """ZYX Euler angles (roll, pitch, yaw) of a quaternion, rad."""
    w, x, y, z = q
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    s = 2.0 * (w * y - z * x)
    pitch = math.asin(1.0 if s > 1.0 else -1.0 if s < -1.0 else s)
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return (roll, pitch, yaw)


def body_z_in_ned(q: Quat) -> Vec3:
    """Third column of the rotation matrix: the body down axis expressed in NED."""
    w, x, y, z = q
    return (2.0 * (x * z + w * y), 2.0 * (y * z - w * x), 1.0 - 2.0 * (x * x + y * y))


def total_thrust_n(params: VehicleParams, rotor_rpm: Rotors) -> float:
    """Sum of the six rotor thrusts for the given rotor speeds."""
    k = params.k_thrust_n_per_rpm2
    return k * sum(r * r for r in rotor_rpm)


def step(
    params: VehicleParams,
    state: RigidBodyState,
    rotor_cmd_rpm: Rotors,
    wind_ned_m_s: Vec3,
    dt_s: float,
    external: tuple[Vec3, Vec3, bool] | None = None,
) -> RigidBodyState:
    """Advance the airframe by one fixed step.

    Semi-implicit Euler: the rates and velocities are updated from the forces at the start of the
    step, the attitude and position from the updated rates and velocities. At the 250–1000 Hz
    steps used this is stable and accurate well within the model's own uncertainty.

    Parameters
    ----------
    params : VehicleParams
    state : RigidBodyState
        State at the start of the step.
    rotor_cmd_rpm : tuple of 6 float
        Commanded rotor speeds, rpm (saturated to [0, rotor_max_rpm] here).
    wind_ned_m_s : tuple of float
        Air velocity, NED, m/s (drag acts on the velocity relative to it).
    dt_s : float
        Step length, s.
    external : (force NED N, torque FRD N·m, supported), optional
        Contact with something other than the ground (the line, ``sitl.line``): a force at the
        CG and a torque added to the step's, and whether it carries the robot (reported as
        ``on_ground``, so the autopilot's land detector sees the robot resting on it).

    Returns
    -------
    RigidBodyState
        State at the end of the step. Ground contact: the body never sinks below ``down = 0``;
        touching down is perfectly inelastic, and while the thrust cannot carry the weight it
        rests level (landing gear) with zero velocity and rate.
    """
    kf = params.k_thrust_n_per_rpm2
    kc = params.k_torque_nm_per_rpm2
    rpm_max = params.rotor_max_rpm
    alpha = dt_s / (params.motor_tau_s + dt_s)

    # Motors: first-order lag toward the saturated command.
    rpm_old = state.rotor_rpm
    rpm_list = []
    for i in range(6):
        c = rotor_cmd_rpm[i]
        c = 0.0 if c < 0.0 else rpm_max if c > rpm_max else c
        r = rpm_old[i]
        rpm_list.append(r + alpha * (c - r))
    r0, r1, r2, r3, r4, r5 = rpm_list
    f0, f1, f2 = kf * r0 * r0, kf * r1 * r1, kf * r2 * r2
    f3, f4, f5 = kf * r3 * r3, kf * r4 * r4, kf * r5 * r5
    thrust = f0 + f1 + f2 + f3 + f4 + f5

    # Body torques. Rotor at (x, y) FRD with upward thrust f: r x (0, 0, -f) = (-y f, x f, 0).
    # Precomputed hexa-X geometry: x = a cos(theta), y = a sin(theta).
    a = params.arm_m
    c30 = a * 0.8660254037844387
    s30 = a * 0.5
    # theta: 30, 90, 150, 210, 270, 330 deg
    tau_x = -(s30 * f0 + a * f1 + s30 * f2 - s30 * f3 - a * f4 - s30 * f5)
    tau_y = c30 * f0 - c30 * f2 - c30 * f3 + c30 * f5
    tau_z = (kc / kf) * (f0 - f1 + f2 - f3 + f4 - f5)

    p, q, r = state.rate_frd_rad_s
    ix, iy, iz = params.inertia_kg_m2
    cd_rot = params.drag_rot_nm_s_rad
    # Euler's equations with gyroscopic coupling and rotor/airframe damping.
    if external is not None:
        tau_x += external[1][0]
        tau_y += external[1][1]
        tau_z += external[1][2]
    p_dot = (tau_x - (iz - iy) * q * r - cd_rot * p) / ix
    q_dot = (tau_y - (ix - iz) * p * r - cd_rot * q) / iy
    r_dot = (tau_z - (iy - ix) * p * q - cd_rot * r) / iz
    p += p_dot * dt_s
    q += q_dot * dt_s
    r += r_dot * dt_s

    # Forces in NED: thrust along -body z, drag on the air-relative velocity, gravity.
    qw, qx, qy, qz = state.quat_wxyz
    zx = 2.0 * (qx * qz + qw * qy)
    zy = 2.0 * (qy * qz - qw * qx)
    zz = 1.0 - 2.0 * (qx * qx + qy * qy)
    vn, ve, vd = state.vel_ned_m_s
    rn, re, rd = vn - wind_ned_m_s[0], ve - wind_ned_m_s[1], vd - wind_ned_m_s[2]
    speed_air = math.sqrt(rn * rn + re * re + rd * rd)
    drag = params.drag_linear_n_s_m + params.drag_quadratic_n_s2_m2 * speed_air
    inv_m = 1.0 / params.mass_kg
    an = (-thrust * zx - drag * rn) * inv_m
    ae = (-thrust * zy - drag * re) * inv_m
    ad = (-thrust * zz - drag * rd) * inv_m + GRAVITY_M_S2
    if external is not None:
        an += external[0][0] * inv_m
        ae += external[0][1] * inv_m
        ad += external[0][2] * inv_m
    vn += an * dt_s
    ve += ae * dt_s
    vd += ad * dt_s
    pn, pe, pd = state.pos_ned_m
    pn += vn * dt_s
    pe += ve * dt_s
    pd += vd * dt_s

    # Attitude: q_dot = 0.5 q ⊗ (0, ω), then renormalise.
    h = 0.5 * dt_s
    nw = qw + h * (-qx * p - qy * q - qz * r)
    nx = qx + h * (qw * p + qy * r - qz * q)
    ny = qy + h * (qw * q - qx * r + qz * p)
    nz = qz + h * (qw * r + qx * q - qy * p)
    inv_n = 1.0 / math.sqrt(nw * nw + nx * nx + ny * ny + nz * nz)
    quat: Quat = (nw * inv_n, nx * inv_n, ny * inv_n, nz * inv_n)

    if pd >= 0.0:
        pd = 0.0
        if thrust * zz <= params.mass_kg * GRAVITY_M_S2:
            # The thrust cannot carry the weight: the landing gear holds it, level, at rest.
            yaw = math.atan2(
                2.0 * (quat[0] * quat[3] + quat[1] * quat[2]),
                1.0 - 2.0 * (quat[2] * quat[2] + quat[3] * quat[3]),
            )
            return RigidBodyState(
                pos_ned_m=(pn, pe, 0.0),
                vel_ned_m_s=ZERO3,
                quat_wxyz=quat_from_yaw(yaw),
                rate_frd_rad_s=ZERO3,
                rotor_rpm=(r0, r1, r2, r3, r4, r5),
                on_ground=True,
            )
        if vd > 0.0:
            vd = 0.0  # inelastic touch-down, never sinking

    return RigidBodyState(
        pos_ned_m=(pn, pe, pd),
        vel_ned_m_s=(vn, ve, vd),
        quat_wxyz=quat,
        rate_frd_rad_s=(p, q, r),
        rotor_rpm=(r0, r1, r2, r3, r4, r5),
        on_ground=external is not None and external[2],
    )
