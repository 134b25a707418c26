"""ArduCopter-like flight controller for the simulated FPLIR (pure: no I/O, no clock).

A cascade in the shape of ArduCopter's: a kinematic target (position, velocity, acceleration)
shaped with speed, acceleration and jerk limits (``shape_vel_accel``), a position P
(``sqrt_controller``) and velocity PID loop producing an acceleration demand, conversion to a
lean angle and collective thrust (tilt-limited), an attitude target shaped toward that lean
(ATC_INPUT_TC) whose rate and angular acceleration are fed forward, an attitude P loop on the
quaternion error, a rate PI loop producing torques, and a hexa-X mixer producing rotor speeds. Modes use ArduCopter's custom_mode numbers, and GUIDED
follows ArduCopter's rules for SET_POSITION_TARGET_LOCAL_NED (see ``decode_position_target``).

Time is an argument everywhere (``now_s``, ``dt_s``), so every rule, including the GUID_TIMEOUT
brake and auto-disarm delays, is a unit test without a clock.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum

from sitl.dynamics import (
    GRAVITY_M_S2,
    ROTOR_SPIN,
    ZERO3,
    RigidBodyState,
    Rotors,
    Vec3,
    VehicleParams,
    euler_from_quat,
    quat_from_euler,
)


class Mode(IntEnum):
    """Flight modes with ArduCopter's custom_mode numbers (fixed interface)."""

    STABILIZE = 0
    GUIDED = 4
    LOITER = 5
    RTL = 6
    LAND = 9
    BRAKE = 17


class LandedState(IntEnum):
    """MAV_LANDED_STATE values reported in EXTENDED_SYS_STATE."""

    ON_GROUND = 1
    IN_AIR = 2
    TAKEOFF = 3
    LANDING = 4


class Submode(IntEnum):
    """What the position controller is tracking."""

    HOLD = 0  # hold a destination (also BRAKE, LOITER, guided position)
    TAKEOFF = 1
    VEL = 2
    POSVEL = 3
    ACCEL = 4
    ANGLE = 5  # GUIDED angle control (SET_ATTITUDE_TARGET)


ARMABLE_MODES = frozenset({Mode.STABILIZE, Mode.GUIDED, Mode.LOITER})
FORCE_MAGIC = 21196.0  # MAV_CMD_COMPONENT_ARM_DISARM param2 that forces (ArduPilot's value)

# type_mask groups of SET_POSITION_TARGET_LOCAL_NED (ArduPilot reads each group as a whole).
MASK_POS = 0x007
MASK_VEL = 0x038
MASK_ACC = 0x1C0
MASK_FORCE = 0x200
MASK_YAW = 0x400
MASK_YAW_RATE = 0x800

FRAME_LOCAL_NED = 1
FRAME_LOCAL_OFFSET_NED = 7
FRAME_BODY_NED = 8
FRAME_BODY_OFFSET_NED = 9

LAND_DETECT_S = 0.5  # resting this long on the ground, not climbing, counts as landed
#: MOT_SPOOL_TIME: from ground idle to full range, before an angle-control take-off leaves the
#: landed state (ArduCopter's default 0.5 s).
SPOOL_TIME_S = 0.5


@dataclass(frozen=True)
class AutopilotParams:
    """Tunables, in SI units (the MAVLink parameter table converts at the edge).

    Defaults are ArduCopter's (WPNAV_SPEED, WPNAV_SPEED_UP/DN, WPNAV_ACCEL, PSC_JERK_XY,
    ANGLE_MAX, LAND_SPEED, RTL_ALT, DISARM_DELAY, GUID_TIMEOUT; the horizontal position and
    velocity gains PSC_POSXY_P and PSC_VELXY_P/I/D/IMAX/FLTE/FLTD; ATC_INPUT_TC), as the
    ArduCopter SITL build of the comparison in docs/sitl.md reports them. The vertical,
    attitude and rate gains are tuned for the 38 kg FPLIR of Table 1: ``ff_ang_accel`` feeds
    the attitude target's angular acceleration forward (as ATC_RAT_*_D_FF would) for its slow
    rate loop, and ``accel_rp_max_rad_s2`` stands for ATC_ACCEL_R/P_MAX.
    """

    guid_timeout_s: float = 3.0
    speed_xy_m_s: float = 10.0
    speed_up_m_s: float = 2.5
    speed_down_m_s: float = 1.5
    accel_xy_m_s2: float = 2.5
    accel_z_m_s2: float = 2.5
    jerk_m_s3: float = 5.0
    angle_max_rad: float = math.radians(30.0)
    land_speed_m_s: float = 0.5
    land_alt_low_m: float = 10.0
    rtl_alt_m: float = 15.0
    disarm_delay_s: float = 10.0
    yaw_rate_max_rad_s: float = math.radians(20.0)
    kp_pos_1_s: float = 1.0
    kp_vel_xy_1_s: float = 2.0
    ki_vel_xy_1_s2: float = 1.0
    kd_vel_xy: float = 0.25
    imax_vel_xy_m_s2: float = 10.0
    filt_vel_xy_hz: float = 5.0
    filt_d_vel_xy_hz: float = 5.0
    kp_vel_z_1_s: float = 4.0
    ki_vel_z_1_s2: float = 2.0
    input_tc_s: float = 0.15
    accel_rp_max_rad_s2: float = math.radians(360.0)
    kp_att_1_s: float = 4.5
    ff_ang_accel: float = 1.0
    kp_att_yaw_1_s: float = 2.0
    kp_rate_1_s: float = 12.0
    ki_rate_1_s2: float = 2.0
    kp_rate_yaw_1_s: float = 4.0
    rate_max_rad_s: float = 1.0
    #: GUID_OPTIONS (bits): bit 3 makes SET_ATTITUDE_TARGET's thrust a thrust (the share of
    #: full collective), not a climb rate.
    guid_options: float = 0.0


@dataclass(frozen=True)
class CommandResult:
    """Outcome of a command: accepted, or refused with a reason (sent as STATUSTEXT)."""

    accepted: bool
    reason: str = ""


@dataclass(frozen=True)
class GuidedTarget:
    """A decoded SET_POSITION_TARGET_LOCAL_NED, already in local NED.

    ``kind`` is ``"pos"``, ``"vel"``, ``"posvel"``, ``"accel"`` or ``"stop"`` (brake and hold:
    invalid frame, invalid mask combination or non-finite values). ``yaw_rad`` and
    ``yaw_rate_rad_s`` are None when masked out; both None means auto-yaw.
    """

    kind: str
    pos_ned_m: Vec3 = ZERO3
    vel_ned_m_s: Vec3 = ZERO3
    acc_ned_m_s2: Vec3 = ZERO3
    yaw_rad: float | None = None
    yaw_rate_rad_s: float | None = None


@dataclass(frozen=True)
class PositionTarget:
    """The target being tracked, for POSITION_TARGET_LOCAL_NED."""

    type_mask: int
    pos_ned_m: Vec3
    vel_ned_m_s: Vec3
    acc_ned_m_s2: Vec3
    yaw_rad: float
    yaw_rate_rad_s: float


def wrap_pi(angle_rad: float) -> float:
    """Wrap an angle to [-pi, pi)."""
    return (angle_rad + math.pi) % (2.0 * math.pi) - math.pi


def _finite(*values: float) -> bool:
    return all(math.isfinite(v) for v in values)


def decode_position_target(
    frame: int,
    type_mask: int,
    pos: Vec3,
    vel: Vec3,
    acc: Vec3,
    yaw_rad: float,
    yaw_rate_rad_s: float,
    state: RigidBodyState,
) -> GuidedTarget:
    """Interpret SET_POSITION_TARGET_LOCAL_NED the way ArduCopter's GUIDED mode does.

    Parameters
    ----------
    frame : int
        MAV_FRAME: 1 LOCAL_NED (absolute from the local origin), 7 LOCAL_OFFSET_NED (position
        relative to the vehicle, NED axes), 8 BODY_NED and 9 BODY_OFFSET_NED (position relative
        to the vehicle and, like velocity and acceleration, rotated by its heading). Yaw is
        relative to the current heading only in frame 9.
    type_mask : int
        Ignore bits, read per group: any bit of 0x007 ignores the position, of 0x038 the velocity,
        of 0x1C0 the acceleration; 0x400 yaw, 0x800 yaw rate.
    pos, vel, acc : tuple of float
        Message fields x..z, vx..vz, afx..afz (m, m/s, m/s²).
    yaw_rad, yaw_rate_rad_s : float
        Message fields yaw and yaw_rate.
    state : RigidBodyState
        Current vehicle state, for the offset and body frames.

    Returns
    -------
    GuidedTarget
        Position only -> ``pos``; velocity (+ acceleration feed-forward) -> ``vel``; position and
        velocity (+ acceleration) -> ``posvel``; acceleration only -> ``accel``. Anything else,
        a frame outside {1, 7, 8, 9}, or a non-finite value in a used field -> ``stop``.
    """
    if frame not in (
        FRAME_LOCAL_NED,
        FRAME_LOCAL_OFFSET_NED,
        FRAME_BODY_NED,
        FRAME_BODY_OFFSET_NED,
    ):
        return GuidedTarget("stop")
    use_pos = not (type_mask & MASK_POS)
    use_vel = not (type_mask & MASK_VEL)
    use_acc = not (type_mask & MASK_ACC)
    use_yaw = not (type_mask & MASK_YAW)
    use_yaw_rate = not (type_mask & MASK_YAW_RATE)
    if (use_pos and not _finite(*pos)) or (use_vel and not _finite(*vel)):
        return GuidedTarget("stop")
    if (use_acc and not _finite(*acc)) or (use_yaw and not math.isfinite(yaw_rad)):
        return GuidedTarget("stop")
    if use_yaw_rate and not math.isfinite(yaw_rate_rad_s):
        return GuidedTarget("stop")

    _, _, yaw_now = euler_from_quat(state.quat_wxyz)
    body = frame in (FRAME_BODY_NED, FRAME_BODY_OFFSET_NED)
    c, s = math.cos(yaw_now), math.sin(yaw_now)

    def to_ned(v: Vec3) -> Vec3:
        if not body:
            return v
        return (v[0] * c - v[1] * s, v[0] * s + v[1] * c, v[2])

    p = to_ned(pos)
    if frame != FRAME_LOCAL_NED:
        here = state.pos_ned_m
        p = (p[0] + here[0], p[1] + here[1], p[2] + here[2])
    v = to_ned(vel)
    a = to_ned(acc) if use_acc else ZERO3
    yaw: float | None = None
    if use_yaw:
        yaw = wrap_pi(yaw_rad + (yaw_now if frame == FRAME_BODY_OFFSET_NED else 0.0))
    yaw_rate = yaw_rate_rad_s if use_yaw_rate else None

    if use_pos and use_vel:
        kind = "posvel"
    elif use_vel:
        kind = "vel"
    elif use_acc and not use_pos:
        kind = "accel"
    elif use_pos and not use_acc:
        kind = "pos"
    else:
        return GuidedTarget("stop")
    return GuidedTarget(kind, p, v, a, yaw, yaw_rate)


def sqrt_controller(error_m: float, k_1_s: float, accel_m_s2: float, dt_s: float = 0.0) -> float:
    """Velocity toward a target: linear near it, constant deceleration far from it.

    ArduCopter's ``sqrt_controller``: the requested speed never exceeds what the acceleration
    limit can stop within the remaining distance, so targets are approached without overshoot.
    With ``dt_s`` > 0 the correction is also limited to what closes the error in one step.
    """
    linear_m = accel_m_s2 / (k_1_s * k_1_s)
    if error_m > linear_m:
        out = math.sqrt(2.0 * accel_m_s2 * (error_m - 0.5 * linear_m))
    elif error_m < -linear_m:
        out = -math.sqrt(2.0 * accel_m_s2 * (-error_m - 0.5 * linear_m))
    else:
        out = k_1_s * error_m
    if dt_s > 0.0 and abs(out) * dt_s > abs(error_m):
        out = error_m / dt_s
    return out


def sqrt_controller_2d(
    error_n: float, error_e: float, k_1_s: float, accel_m_s2: float, dt_s: float = 0.0
) -> tuple[float, float]:
    """``sqrt_controller`` on the length of a horizontal error, along its direction."""
    e = math.hypot(error_n, error_e)
    if e < 1e-12:
        return (0.0, 0.0)
    c = sqrt_controller(e, k_1_s, accel_m_s2, dt_s) / e
    return (error_n * c, error_e * c)


def inv_sqrt_controller(output: float, k_1_s: float, accel_m_s2: float) -> float:
    """The error at which ``sqrt_controller`` asks for ``output`` (ArduCopter's leash length)."""
    linear = accel_m_s2 / k_1_s
    if abs(output) < linear:
        return output / k_1_s
    dist = 0.5 * accel_m_s2 / (k_1_s * k_1_s) + output * output / (2.0 * accel_m_s2)
    return dist if output > 0.0 else -dist


def _limit_length(x: float, y: float, length: float) -> tuple[float, float]:
    n = math.hypot(x, y)
    if n > length > 0.0:
        return (x * length / n, y * length / n)
    return (x, y)


def _without_limited(dx: float, dy: float, lim: tuple[float, float]) -> tuple[float, float]:
    """``(dx, dy)`` less its component along ``lim`` when it points into the limit."""
    ln = math.hypot(lim[0], lim[1])
    if ln < 1e-12:
        return (dx, dy)
    ux, uy = lim[0] / ln, lim[1] / ln
    along = dx * ux + dy * uy
    if along <= 0.0:
        return (dx, dy)
    return (dx - along * ux, dy - along * uy)


def _lowpass_alpha(dt_s: float, cutoff_hz: float) -> float:
    if cutoff_hz <= 0.0:
        return 1.0
    return dt_s / (dt_s + 1.0 / (2.0 * math.pi * cutoff_hz))


class Autopilot:
    """Modes, arming, GUIDED semantics and the control cascade of the simulated copter.

    The instance holds the controller state (integrators, targets, mode); every method takes
    the simulated time. ``update`` is called once per physics step and returns rotor commands.
    Refusals and events are queued as STATUSTEXT lines (``pop_statustexts``).

    Parameters
    ----------
    vehicle : VehicleParams
        The airframe (mass for the thrust feed-forward, geometry for the mixer).
    params : AutopilotParams
    """

    _pt: Vec3
    _vt: Vec3
    _at: Vec3
    _dest: Vec3
    _vel_ff: Vec3
    _acc_ff: Vec3

    def __init__(self, vehicle: VehicleParams, params: AutopilotParams | None = None) -> None:
        self.vehicle = vehicle
        self.params = params or AutopilotParams()
        self._rotor_pos = vehicle.rotor_pos_frd_m  # cached: the mixer runs every step
        self.mode = Mode.STABILIZE
        self.armed = False
        self.land_complete = True
        self._ground_since_s = 0.0
        self._landed_since_s = 0.0
        self._statustexts: list[tuple[int, str]] = []
        self.home_ned_m: Vec3 = ZERO3
        #: Home set by a command (MAV_CMD_DO_SET_HOME): arming no longer moves it.
        self.home_locked = False
        self._state = RigidBodyState()
        self._reset_targets(self._state)
        self._rtl_phase = 0
        self._thrust_n = 0.0
        #: The last SET_ATTITUDE_TARGET (roll, pitch, yaw rad; climb m/s up) and when it came;
        #: kept across the landed state, which an angle-control take-off leaves.
        self._angle_cmd: tuple[float, float, float, float] | None = None
        self._angle_t_s = -math.inf
        self._angle_thrust: float | None = None
        self._spool_from_s = math.nan

    # ------------------------------------------------------------------ commands

    def set_params(self, params: AutopilotParams) -> None:
        """Replace the tunables (PARAM_SET)."""
        self.params = params

    def pop_statustexts(self) -> list[tuple[int, str]]:
        """(severity, text) lines queued since the last call (MAV_SEVERITY values)."""
        out, self._statustexts = self._statustexts, []
        return out

    def _say(self, text: str, severity: int = 6) -> None:
        self._statustexts.append((severity, text))

    def arm(self, now_s: float, *, force: bool = False) -> CommandResult:
        """Arm the motors; refused outside STABILIZE/GUIDED/LOITER or when not on the ground.
        Home moves to where the vehicle stands (as ArduCopter's does on arming), unless a
        command locked it (``set_home_here``)."""
        if self.armed:
            return CommandResult(True)
        if not force:
            if self.mode not in ARMABLE_MODES:
                return self._refuse(f"Arm: Mode {self.mode.name} not armable")
            if not self.land_complete:
                return self._refuse("Arm: Vehicle not on the ground")
        self.armed = True
        self._landed_since_s = now_s
        # ArduCopter sets home where it arms, unless a command has set (and locked) it: on the
        # conductor, after a landing there, the take-off altitude and RTL are measured from the
        # wire, not from the ground.
        if not self.home_locked:
            self.home_ned_m = self._state.pos_ned_m
        self._reset_targets(self._state)
        self._say("Arming motors")
        return CommandResult(True)

    def set_home_here(self) -> None:
        """MAV_CMD_DO_SET_HOME with param1 = 1: home where the vehicle is now, locked (arming
        keeps it), as ArduCopter's."""
        self.home_ned_m = self._state.pos_ned_m
        self.home_locked = True

    def disarm(self, now_s: float, *, force: bool = False) -> CommandResult:
        """Disarm; refused while flying unless forced (the vehicle then falls)."""
        del now_s
        if not self.armed:
            return CommandResult(True)
        if not force and not self.land_complete:
            return self._refuse("Disarm: Vehicle is flying (force to disarm in the air)")
        self._disarm("Disarming motors")
        return CommandResult(True)

    def _disarm(self, text: str) -> None:
        self.armed = False
        self._say(text)

    def _refuse(self, reason: str) -> CommandResult:
        self._say(reason, severity=4)
        return CommandResult(False, reason)

    def set_mode(self, custom_mode: int, now_s: float) -> CommandResult:
        """Switch flight mode by ArduCopter custom_mode number."""
        del now_s
        try:
            mode = Mode(custom_mode)
        except ValueError:
            return self._refuse(f"Mode change failed: unknown mode {custom_mode}")
        if mode == self.mode:
            return CommandResult(True)
        self.mode = mode
        self._enter_mode(self._state)
        self._say(f"Mode {mode.name}")
        return CommandResult(True)

    def takeoff(self, altitude_m: float, now_s: float) -> CommandResult:
        """MAV_CMD_NAV_TAKEOFF: climb to ``altitude_m`` above home (GUIDED, armed, landed)."""
        del now_s
        if self.mode != Mode.GUIDED:
            return self._refuse("Takeoff: only in GUIDED")
        if not self.armed:
            return self._refuse("Takeoff: not armed")
        if not self.land_complete:
            return self._refuse("Takeoff: already flying")
        if not math.isfinite(altitude_m) or altitude_m <= 0.0:
            return self._refuse("Takeoff: bad altitude")
        here = self._state.pos_ned_m
        self._reset_targets(self._state)
        self._ground_since_s = math.inf  # the land detector's count starts again
        self._submode = Submode.TAKEOFF
        self._dest = (here[0], here[1], self.home_ned_m[2] - altitude_m)
        self.land_complete = False
        return CommandResult(True)

    def set_attitude_target(
        self,
        roll_rad: float,
        pitch_rad: float,
        yaw_rad: float,
        climb_m_s: float,
        now_s: float,
        thrust_share: float | None = None,
    ) -> bool:
        """SET_ATTITUDE_TARGET in GUIDED (ArduCopter's angle control): hold the attitude, climb
        at ``climb_m_s`` (up positive). Armed and landed, a positive climb takes off: the
        motors spool up for ``SPOOL_TIME_S`` (ArduCopter relaxes the attitude then), and the
        vehicle leaves the landed state holding the attitude. With ``thrust_share`` (GUID_OPTIONS
        bit 3) the collective is that share of the rotors' full thrust instead, and a positive
        one takes off. False when ignored (not GUIDED, disarmed, or a non-finite value)."""
        if self.mode != Mode.GUIDED or not self.armed:
            return False
        if not _finite(roll_rad, pitch_rad, yaw_rad, climb_m_s):
            return False
        if thrust_share is not None:
            if not math.isfinite(thrust_share):
                return False
            climb_m_s = 1.0 if thrust_share > 0.0 else 0.0  # only its sign: a take-off or not
        self._angle_cmd = (roll_rad, pitch_rad, yaw_rad, climb_m_s)
        self._angle_thrust = thrust_share
        self._angle_t_s = now_s
        if not self.land_complete and self._submode != Submode.ANGLE:
            self._submode = Submode.ANGLE
        return True

    def _angle_takeoff(self, st: RigidBodyState, now_s: float) -> bool:
        """Landed and armed: whether an angle-control take-off leaves the landed state now
        (a climbing attitude target, fresh, and the spool-up done)."""
        cmd = self._angle_cmd
        fresh = now_s - self._angle_t_s <= self.params.guid_timeout_s
        if cmd is None or not fresh or cmd[3] <= 0.0 or self.mode != Mode.GUIDED:
            self._spool_from_s = math.nan
            return False
        if math.isnan(self._spool_from_s):
            self._spool_from_s = now_s
        if now_s - self._spool_from_s < SPOOL_TIME_S:
            return False
        self._spool_from_s = math.nan
        self.land_complete = False
        self._ground_since_s = math.inf
        self._reset_targets(st)
        self._submode = Submode.ANGLE
        return True

    def land(self, now_s: float) -> CommandResult:
        """MAV_CMD_NAV_LAND: switch to LAND, as ArduCopter does."""
        return self.set_mode(Mode.LAND, now_s)

    def set_position_target(self, target: GuidedTarget, now_s: float) -> bool:
        """Apply a decoded guided target; False when ignored (not GUIDED, or on the ground).
        It ends angle control, on the ground too: an angle-control take-off still spooling up
        stays on the ground (ArduCopter's velocity control idles a landed copter)."""
        if self.mode == Mode.GUIDED and self.armed:
            self._angle_cmd, self._spool_from_s = None, math.nan
        if self.mode != Mode.GUIDED or not self.armed or self.land_complete:
            return False
        st = self._state
        if target.kind == "stop":
            # ArduCopter's ModeGuided::init(true): velocity control toward zero from the current
            # position and velocity (a shaped, jerk-limited brake), holding where it stops.
            self._start_velaccel(st, Submode.VEL)
            self._vel_ff = ZERO3
            self._acc_ff = ZERO3
            self._yaw_mode = "auto"  # pva_control_start: the default yaw behaviour
            self._yaw_rate_cmd = 0.0
            return True
        self._last_target_s = now_s
        if target.kind == "pos":
            self._submode = Submode.HOLD
            self._dest = target.pos_ned_m
        elif target.kind == "posvel":
            self._submode = Submode.POSVEL
            self._dest = target.pos_ned_m
        elif target.kind == "vel":
            if self._submode != Submode.VEL:
                self._start_velaccel(st, Submode.VEL)
        elif self._submode != Submode.ACCEL:
            self._start_velaccel(st, Submode.ACCEL)
        self._vel_ff = target.vel_ned_m_s
        self._acc_ff = target.acc_ned_m_s2
        self._yaw_rate_cmd = 0.0
        if target.yaw_rad is not None:
            self._yaw_mode, self._yaw_target = "angle", target.yaw_rad
            if target.yaw_rate_rad_s is not None:
                self._yaw_rate_cmd = target.yaw_rate_rad_s
        elif target.yaw_rate_rad_s is not None:
            self._yaw_mode, self._yaw_rate_cmd = "rate", target.yaw_rate_rad_s
        else:
            self._yaw_mode = "auto"
        return True

    # ------------------------------------------------------------------ reporting

    @property
    def landed_state(self) -> LandedState:
        """EXTENDED_SYS_STATE landed_state."""
        if self.land_complete:
            return LandedState.ON_GROUND
        if self.armed and self._submode == Submode.TAKEOFF and self.mode == Mode.GUIDED:
            return LandedState.TAKEOFF
        if self.armed and (
            self.mode == Mode.LAND or (self.mode == Mode.RTL and self._rtl_phase == 2)
        ):
            return LandedState.LANDING
        return LandedState.IN_AIR

    @property
    def throttle_pct(self) -> float:
        """Collective thrust as a percentage of the maximum (VFR_HUD throttle)."""
        return 100.0 * self._thrust_n / (6.0 * self.vehicle.rotor_max_thrust_n)

    def position_target(self) -> PositionTarget:
        """The shaped target the position controller tracks (POSITION_TARGET_LOCAL_NED)."""
        mask = 0
        if self._submode == Submode.VEL or self._submode == Submode.ACCEL:
            mask |= MASK_POS
        if self._yaw_mode == "rate":
            mask |= MASK_YAW
        else:
            mask |= MASK_YAW_RATE
        return PositionTarget(mask, self._pt, self._vt, self._at, self._yaw_des, self._yaw_rate_cmd)

    # ------------------------------------------------------------------ internals

    def _reset_targets(self, st: RigidBodyState) -> None:
        self._submode = Submode.HOLD
        self._pt = st.pos_ned_m
        self._vt = ZERO3
        self._at = ZERO3
        self._dest = st.pos_ned_m
        self._vel_ff = ZERO3
        self._acc_ff = ZERO3
        self._last_target_s = -math.inf
        self._vel_i = [0.0, 0.0, 0.0]
        self._vel_err_xy = (0.0, 0.0)
        self._vel_derr_xy = (0.0, 0.0)
        self._vel_pid_reset = True
        self._limit_xy = (0.0, 0.0)
        self._acc_cmd: Vec3 = ZERO3
        self._rate_i = [0.0, 0.0, 0.0]
        roll, pitch, _ = euler_from_quat(st.quat_wxyz)
        self._att_target = (roll, pitch)
        self._att_rate_target = (0.0, 0.0)
        self._yaw_des = euler_from_quat(st.quat_wxyz)[2]
        self._yaw_mode = "hold"
        self._yaw_target = self._yaw_des
        self._yaw_rate_cmd = 0.0

    def _stopping_point(self, st: RigidBodyState) -> Vec3:
        """Where the vehicle can stop from its current velocity at the acceleration limits."""
        p, v = st.pos_ned_m, st.vel_ned_m_s
        axy, az = self.params.accel_xy_m_s2, self.params.accel_z_m_s2
        return (
            p[0] + v[0] * abs(v[0]) / (2.0 * axy),
            p[1] + v[1] * abs(v[1]) / (2.0 * axy),
            p[2] + v[2] * abs(v[2]) / (2.0 * az),
        )

    def _start_velaccel(self, st: RigidBodyState, submode: Submode) -> None:
        """ArduCopter's init_NE_controller/init_U_controller on entering velocity control.

        The kinematic target restarts from the current position and velocity with zero desired
        acceleration; the velocity integrator takes the acceleration being flown, so the lean
        angle does not jump.
        """
        self._submode = submode
        p, v = st.pos_ned_m, st.vel_ned_m_s
        self._pt = p
        self._vt = v
        self._at = (0.0, 0.0, self._at[2])
        an, ae = self._acc_cmd[0], self._acc_cmd[1]
        self._vel_i[0], self._vel_i[1] = _limit_length(an, ae, self.params.imax_vel_xy_m_s2)
        self._vel_pid_reset = True
        self._limit_xy = (0.0, 0.0)

    def _hold_at_stopping_point(self, st: RigidBodyState) -> None:
        self._submode = Submode.HOLD
        self._dest = self._stopping_point(st)
        self._vel_ff = ZERO3
        self._acc_ff = ZERO3
        self._yaw_mode = "hold"
        self._yaw_rate_cmd = 0.0

    def _enter_mode(self, st: RigidBodyState) -> None:
        # In the air every mode starts from where the vehicle can stop, keeping the current
        # kinematic target so the hand-over is smooth.
        self._hold_at_stopping_point(st)
        self._rtl_phase = 0
        if self.mode == Mode.RTL:
            self._dest = (
                st.pos_ned_m[0],
                st.pos_ned_m[1],
                min(st.pos_ned_m[2], self.home_ned_m[2] - self.params.rtl_alt_m),
            )

    def update(self, state: RigidBodyState, now_s: float, dt_s: float) -> Rotors:
        """One control step: mode logic, land detector, cascade and mixer.

        Parameters
        ----------
        state : RigidBodyState
            Current (true) vehicle state; the simulated estimator is perfect.
        now_s : float
            Simulated time, s.
        dt_s : float
            Step length, s.

        Returns
        -------
        tuple of 6 float
            Rotor speed commands, rpm.
        """
        self._state = state
        self._land_detector(state, now_s)
        if not self.armed:
            self._thrust_n = 0.0
            self._reset_targets(state)
            return (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        if self.land_complete and not self._angle_takeoff(state, now_s):
            self._reset_targets(state)
            idle = self.vehicle.rotor_idle_rpm
            self._thrust_n = 6.0 * self.vehicle.rotor_idle_thrust_n
            return (idle, idle, idle, idle, idle, idle)

        if self.mode == Mode.GUIDED and self._submode == Submode.ANGLE:
            acc_cmd, yaw_rate_ff = self._angle_control(state, now_s, dt_s)
        elif self.mode == Mode.STABILIZE:
            # No RC is simulated: centred sticks, so level attitude at hover throttle.
            self._reset_targets(state)
            acc_cmd = ZERO3
            yaw_rate_ff = 0.0
        else:
            acc_cmd, yaw_rate_ff = self._position_controller(state, now_s, dt_s)
        return self._attitude_and_mixer(state, acc_cmd, yaw_rate_ff, dt_s)

    def _land_detector(self, st: RigidBodyState, now_s: float) -> None:
        if not st.on_ground:
            self._ground_since_s = math.inf
            if self.land_complete and (self.armed or st.pos_ned_m[2] < -0.05):
                self.land_complete = False
            return
        # ArduCopter's land detector counts only while the controller is not asking to climb
        # (its throttle at the lower limit with a descent demanded) and restarts the count
        # otherwise: a vehicle resting on its support while it spools up to climb off it, in a
        # take-off or under a climbing velocity target, is not landed again.
        cmd = self._angle_cmd
        climbing = self.armed and (
            self._submode == Submode.TAKEOFF
            or self._vt[2] < 0.0
            or self._vel_ff[2] < 0.0
            or (self._submode == Submode.ANGLE and cmd is not None and cmd[3] > 0.0)
        )
        if self._ground_since_s == math.inf or climbing:
            self._ground_since_s = now_s
        if (
            not self.land_complete
            and not climbing
            and now_s - self._ground_since_s >= LAND_DETECT_S
        ):
            self.land_complete = True
            self._landed_since_s = now_s
            if self.armed:
                self._say("Landed")
        if self.armed and self.land_complete:
            landing_mode = self.mode == Mode.LAND or self.mode == Mode.RTL
            if landing_mode:
                self._disarm("Disarming: landed")
            elif now_s - self._landed_since_s >= self.params.disarm_delay_s:
                self._disarm("Disarming: auto-disarm after landing")

    def streamed(self, now_s: float) -> bool:
        """Whether a companion flies the vehicle by a setpoint stream at ``now_s``: GUIDED,
        armed, and its last setpoint within GUID_TIMEOUT (the SITL's ``--lockstep`` waits for
        the next one only then)."""
        last_s = max(self._last_target_s, self._angle_t_s)
        return (
            self.mode == Mode.GUIDED and self.armed and now_s - last_s <= self.params.guid_timeout_s
        )

    def _position_controller(
        self, st: RigidBodyState, now_s: float, dt_s: float
    ) -> tuple[Vec3, float]:
        prm = self.params
        sub = self._submode
        timed_out = now_s - self._last_target_s > prm.guid_timeout_s
        mode = self.mode
        # GUIDED velocity and acceleration control are ArduCopter's VelAccel and Accel submodes.
        velaccel = mode == Mode.GUIDED and (sub == Submode.VEL or sub == Submode.ACCEL)
        if velaccel and timed_out:
            # GUID_TIMEOUT: ArduCopter zeroes the velocity and acceleration targets and keeps
            # flying them (a shaped brake to a hover, position held where it stops).
            self._vel_ff = ZERO3
            self._acc_ff = ZERO3

        # 1. Advance the kinematic target by its desired acceleration (ArduCopter's
        #    update_pos_vel_accel), not further into the lean-angle limit hit last step.
        pt, vt, at = self._pt, self._vt, self._at
        lim = self._limit_xy
        dpn, dpe = _without_limited(
            vt[0] * dt_s + 0.5 * at[0] * dt_s * dt_s, vt[1] * dt_s + 0.5 * at[1] * dt_s * dt_s, lim
        )
        dvn, dve = _without_limited(at[0] * dt_s, at[1] * dt_s, lim)
        pt = (pt[0] + dpn, pt[1] + dpe, pt[2] + vt[2] * dt_s + 0.5 * at[2] * dt_s * dt_s)
        vt = (vt[0] + dvn, vt[1] + dve, vt[2] + at[2] * dt_s)

        # 2. The velocity (and acceleration) the target is shaped toward.
        acc_in = ZERO3
        if mode == Mode.LAND or (mode == Mode.RTL and self._rtl_phase == 2):
            height = self.home_ned_m[2] - st.pos_ned_m[2]
            descent = prm.land_speed_m_s if height < prm.land_alt_low_m else prm.speed_down_m_s
            vd = self._toward(self._dest, pt)
            v_des = (vd[0], vd[1], descent)
        elif velaccel:
            v_des = self._vel_ff
            acc_in = self._acc_ff
        elif mode == Mode.GUIDED and sub == Submode.POSVEL:
            # ArduCopter's posvelaccel_control_run: the target position moves on with the
            # target velocity, and the velocity with the acceleration, between setpoints
            # (input_pos_vel_accel's update_pos_vel_accel); past GUID_TIMEOUT both are zeroed
            # and the position is held.
            if timed_out:
                self._vel_ff = self._acc_ff = ZERO3
            ff, af = self._vel_ff, self._acc_ff
            d = self._dest
            h = 0.5 * dt_s * dt_s
            self._dest = (
                d[0] + ff[0] * dt_s + af[0] * h,
                d[1] + ff[1] * dt_s + af[1] * h,
                d[2] + ff[2] * dt_s + af[2] * h,
            )
            v_des = self._toward(self._dest, pt, ff)
            acc_in = af
            self._vel_ff = (ff[0] + af[0] * dt_s, ff[1] + af[1] * dt_s, ff[2] + af[2] * dt_s)
        else:
            v_des = self._toward(self._dest, pt)
            if mode == Mode.RTL:
                self._rtl_step(st)
            elif sub == Submode.TAKEOFF and abs(st.pos_ned_m[2] - self._dest[2]) < 0.1:
                self._submode = Submode.HOLD  # takeoff complete: hold the takeoff point

        # Limit speeds.
        hs = math.hypot(v_des[0], v_des[1])
        if hs > prm.speed_xy_m_s:
            k = prm.speed_xy_m_s / hs
            v_des = (v_des[0] * k, v_des[1] * k, v_des[2])
        vz = min(max(v_des[2], -prm.speed_up_m_s), prm.speed_down_m_s)

        # 3. Shape the target's acceleration (ArduCopter's shape_vel_accel_xy/shape_vel_accel):
        #    a sqrt_controller on the velocity error with KPa = jerk / accel, limited to the
        #    acceleration limit, plus the acceleration feed-forward (not limited again, as
        #    GUIDED calls it with limit_output false), reached at the jerk limit.
        jerk, axy, az = prm.jerk_m_s3, prm.accel_xy_m_s2, prm.accel_z_m_s2
        if sub == Submode.ACCEL and velaccel and not timed_out:
            # Acceleration target (input_accel): followed at the jerk limit; only the speed
            # limits stop it.
            an_des, ae_des, ad_des = acc_in
            if math.hypot(vt[0], vt[1]) >= prm.speed_xy_m_s:
                an_des = ae_des = 0.0
            if not -prm.speed_up_m_s < vt[2] < prm.speed_down_m_s:
                ad_des = 0.0
            an_des, ae_des = _limit_length(an_des, ae_des, axy)
            ad_des = min(max(ad_des, -az), az)
        else:
            cn, ce = sqrt_controller_2d(v_des[0] - vt[0], v_des[1] - vt[1], jerk / axy, jerk, dt_s)
            cn, ce = _limit_length(cn, ce, axy)
            cd = sqrt_controller(vz - vt[2], jerk / az, jerk, dt_s)
            cd = min(max(cd, -az), az)
            an_des, ae_des, ad_des = cn + acc_in[0], ce + acc_in[1], cd + acc_in[2]
        jerk_step = jerk * dt_s
        djn, dje = _limit_length(an_des - at[0], ae_des - at[1], jerk_step)
        djd = min(max(ad_des - at[2], -jerk_step), jerk_step)
        at = (at[0] + djn, at[1] + dje, at[2] + djd)
        if velaccel and sub == Submode.VEL:
            # The commanded velocity itself moves on with the commanded acceleration between
            # setpoints (update_vel_accel on GUIDED's velocity target).
            vf, af = self._vel_ff, self._acc_ff
            self._vel_ff = (vf[0] + af[0] * dt_s, vf[1] + af[1] * dt_s, vf[2] + af[2] * dt_s)

        # 4. Position error, limited to the leash. In GUIDED velocity control the position is
        #    stabilised as on ArduCopter (GUID_OPTIONS = 0): the leash is where the position
        #    correction reaches WPNAV_SPEED (inv_sqrt_controller); other modes keep 3 m / 1.5 m.
        p = st.pos_ned_m
        en, ee, ed = pt[0] - p[0], pt[1] - p[1], pt[2] - p[2]
        kp = prm.kp_pos_1_s
        if velaccel:
            leash_xy = inv_sqrt_controller(prm.speed_xy_m_s, kp, axy)
            leash_up = inv_sqrt_controller(prm.speed_up_m_s, kp, az)
            leash_down = inv_sqrt_controller(prm.speed_down_m_s, kp, az)
        else:
            leash_xy, leash_up, leash_down = 3.0, 1.5, 1.5
        en, ee = _limit_length(en, ee, leash_xy)
        ed = min(max(ed, -leash_up), leash_down)
        pt = (p[0] + en, p[1] + ee, p[2] + ed)
        self._pt, self._vt, self._at = pt, vt, at

        # 5. Position P (sqrt_controller) + velocity PID (ArduCopter's PSC_VELXY: P, I, D on a
        #    low-passed error) + the target acceleration.
        v = st.vel_ned_m_s
        pcn, pce = sqrt_controller_2d(en, ee, kp, axy, dt_s)
        pcd = sqrt_controller(ed, kp, az, dt_s)
        ern, ere = vt[0] + pcn - v[0], vt[1] + pce - v[1]
        if self._vel_pid_reset:
            self._vel_pid_reset = False
            fn, fe = ern, ere
            self._vel_derr_xy = (0.0, 0.0)
        else:
            a_e = _lowpass_alpha(dt_s, prm.filt_vel_xy_hz)
            a_d = _lowpass_alpha(dt_s, prm.filt_d_vel_xy_hz)
            pn, pe = self._vel_err_xy
            fn, fe = pn + a_e * (ern - pn), pe + a_e * (ere - pe)
            dn, de = self._vel_derr_xy
            self._vel_derr_xy = (
                dn + a_d * ((fn - pn) / dt_s - dn),
                de + a_d * ((fe - pe) / dt_s - de),
            )
        self._vel_err_xy = (fn, fe)
        vi = self._vel_i
        din, die = _without_limited(
            prm.ki_vel_xy_1_s2 * fn * dt_s, prm.ki_vel_xy_1_s2 * fe * dt_s, self._limit_xy
        )
        vi[0], vi[1] = _limit_length(vi[0] + din, vi[1] + die, prm.imax_vel_xy_m_s2)
        evd = vt[2] + pcd - v[2]
        vi[2] = min(max(vi[2] + prm.ki_vel_z_1_s2 * evd * dt_s, -4.0), 4.0)
        kd = prm.kd_vel_xy
        dn, de = self._vel_derr_xy
        acc_n = at[0] + prm.kp_vel_xy_1_s * fn + vi[0] + kd * dn
        acc_e = at[1] + prm.kp_vel_xy_1_s * fe + vi[1] + kd * de
        acc_d = at[2] + prm.kp_vel_z_1_s * evd + vi[2]
        # Lean-angle limit: remembered so that neither the target nor the integrator winds
        # up into it (ArduCopter's limit vector).
        max_h = max(GRAVITY_M_S2 - acc_d, 0.2 * GRAVITY_M_S2) * math.tan(prm.angle_max_rad)
        if math.hypot(acc_n, acc_e) > max_h:
            self._limit_xy = (acc_n, acc_e)
            acc_n, acc_e = _limit_length(acc_n, acc_e, max_h)
        else:
            self._limit_xy = (0.0, 0.0)
        acc = (acc_n, acc_e, acc_d)
        self._acc_cmd = acc

        yaw_rate_ff = self._yaw_step(vt, dt_s, timed_out and sub != Submode.HOLD)
        return acc, yaw_rate_ff

    def _angle_control(self, st: RigidBodyState, now_s: float, dt_s: float) -> tuple[Vec3, float]:
        """ArduCopter's angle_control_run: the commanded attitude, the climb rate by the
        vertical velocity loop; past GUID_TIMEOUT level, holding the height. The kinematic
        target follows the vehicle, and the acceleration flown is kept, so a velocity target
        after it starts from here with the lean in its integrator (``_start_velaccel``)."""
        prm = self.params
        cmd = self._angle_cmd
        roll, pitch, yaw, climb = cmd if cmd is not None else (0.0, 0.0, self._yaw_des, 0.0)
        if now_s - self._angle_t_s > prm.guid_timeout_s:
            roll = pitch = climb = 0.0
        climb = min(max(climb, -prm.speed_down_m_s), prm.speed_up_m_s)
        v = st.vel_ned_m_s
        vi = self._vel_i
        evd = -climb - v[2]
        vi[2] = min(max(vi[2] + prm.ki_vel_z_1_s2 * evd * dt_s, -4.0), 4.0)
        acc_d = prm.kp_vel_z_1_s * evd + vi[2]
        share = self._angle_thrust
        if share is not None and now_s - self._angle_t_s <= prm.guid_timeout_s:
            # Thrust as thrust: the collective itself (the mixer divides by the tilt again).
            veh = self.vehicle
            _, x, y, _ = st.quat_wxyz
            zz = 1.0 - 2.0 * (x * x + y * y)
            full_m_s2 = 6.0 * veh.rotor_max_thrust_n / veh.mass_kg
            acc_d = GRAVITY_M_S2 - min(max(share, 0.0), 1.0) * full_m_s2 * max(zz, 0.5)
        up = max(GRAVITY_M_S2 - acc_d, 0.2 * GRAVITY_M_S2)
        a_fwd = -up * math.tan(pitch)
        a_right = up * math.tan(roll) / math.cos(pitch)
        c, s = math.cos(self._yaw_des), math.sin(self._yaw_des)
        acc = (c * a_fwd - s * a_right, s * a_fwd + c * a_right, acc_d)
        self._acc_cmd = acc
        self._pt, self._vt, self._at = st.pos_ned_m, v, ZERO3
        self._yaw_mode, self._yaw_target = "angle", yaw
        return acc, self._yaw_step(v, dt_s, False)

    def _toward(self, dest: Vec3, pt: Vec3, ff: Vec3 = ZERO3) -> Vec3:
        prm = self.params
        en, ee, ed = dest[0] - pt[0], dest[1] - pt[1], dest[2] - pt[2]
        eh = math.hypot(en, ee)
        vh = sqrt_controller(eh, prm.kp_pos_1_s, prm.accel_xy_m_s2)
        if eh > 1e-9:
            vn, ve = vh * en / eh, vh * ee / eh
        else:
            vn = ve = 0.0
        vd = sqrt_controller(ed, prm.kp_pos_1_s, prm.accel_z_m_s2)
        return (vn + ff[0], ve + ff[1], vd + ff[2])

    def _rtl_step(self, st: RigidBodyState) -> None:
        p, home = st.pos_ned_m, self.home_ned_m
        if self._rtl_phase == 0 and abs(p[2] - self._dest[2]) < 0.3:
            self._rtl_phase = 1
            self._dest = (home[0], home[1], self._dest[2])
        elif self._rtl_phase == 1 and math.hypot(p[0] - home[0], p[1] - home[1]) < 0.5:
            self._rtl_phase = 2
            self._dest = (home[0], home[1], self._dest[2])

    def _yaw_step(self, vt: Vec3, dt_s: float, timed_out: bool) -> float:
        prm = self.params
        max_step = prm.yaw_rate_max_rad_s * dt_s
        if self._yaw_mode == "rate":
            rate = 0.0 if timed_out else self._yaw_rate_cmd
            rate = min(max(rate, -prm.yaw_rate_max_rad_s), prm.yaw_rate_max_rad_s)
            self._yaw_des = wrap_pi(self._yaw_des + rate * dt_s)
            return rate
        if self._yaw_mode == "auto":
            # ArduCopter's default (WP_YAW_BEHAVIOR 2): face the direction of the shaped
            # velocity while it is above 5 % of WPNAV_SPEED, else keep the heading.
            if math.hypot(vt[0], vt[1]) > 0.05 * prm.speed_xy_m_s:
                self._yaw_target = math.atan2(vt[1], vt[0])
        elif self._yaw_mode == "hold":
            return 0.0
        err = wrap_pi(self._yaw_target - self._yaw_des)
        stepped = min(max(err, -max_step), max_step)
        self._yaw_des = wrap_pi(self._yaw_des + stepped)
        return stepped / dt_s

    def _attitude_and_mixer(
        self, st: RigidBodyState, acc_ned: Vec3, yaw_rate_ff: float, dt_s: float
    ) -> Rotors:
        prm, veh = self.params, self.vehicle
        g = GRAVITY_M_S2
        yaw = self._yaw_des
        c, s = math.cos(yaw), math.sin(yaw)
        up = g - acc_ned[2]
        up = max(up, 0.2 * g)  # never ask for less than 20 % of hover thrust in flight
        a_fwd = c * acc_ned[0] + s * acc_ned[1]
        a_right = -s * acc_ned[0] + c * acc_ned[1]
        # Lean-angle limit (ANGLE_MAX) on the horizontal demand, keeping the vertical one.
        max_h = up * math.tan(prm.angle_max_rad)
        ah = math.hypot(a_fwd, a_right)
        if ah > max_h:
            a_fwd, a_right = a_fwd * max_h / ah, a_right * max_h / ah
        pitch_d = math.atan2(-a_fwd, up)
        roll_d = math.atan2(a_right, math.sqrt(a_fwd * a_fwd + up * up))
        # Attitude input shaping with rate feed-forward (ArduCopter's input_thrust_vector_heading
        # with ATC_RATE_FF_ENAB): the attitude target approaches the demanded lean with time
        # constant ATC_INPUT_TC at a limited angular acceleration, and its angular velocity is
        # fed forward to the rate loop, so the body follows the target instead of lagging the
        # attitude P loop.
        amax = prm.accel_rp_max_rad_s2
        k_tc = 1.0 / prm.input_tc_s
        (roll_t, pitch_t), (wr, wp) = self._att_target, self._att_rate_target
        want_r = sqrt_controller(roll_d - roll_t, k_tc, amax, dt_s)
        want_p = sqrt_controller(pitch_d - pitch_t, k_tc, amax, dt_s)
        dwr = min(max(want_r - wr, -amax * dt_s), amax * dt_s)
        dwp = min(max(want_p - wp, -amax * dt_s), amax * dt_s)
        wr += dwr
        wp += dwp
        roll_t += wr * dt_s
        pitch_t += wp * dt_s
        self._att_target, self._att_rate_target = (roll_t, pitch_t), (wr, wp)
        qd = quat_from_euler(roll_t, pitch_t, yaw)
        # Euler rates of the target -> body rates (feed-forward).
        sr, cr = math.sin(roll_t), math.cos(roll_t)
        sp, cp = math.sin(pitch_t), math.cos(pitch_t)
        p_ff = wr - yaw_rate_ff * sp
        q_ff = wp * cr + yaw_rate_ff * cp * sr
        r_ff = -wp * sr + yaw_rate_ff * cp * cr

        # Attitude error in the body frame: q_err = conj(q) ⊗ q_d.
        w, x, y, z = st.quat_wxyz
        dw, dx, dy, dz = qd
        ew = w * dw + x * dx + y * dy + z * dz
        ex = w * dx - x * dw - y * dz + z * dy
        ey = w * dy + x * dz - y * dw - z * dx
        ez = w * dz - x * dy + y * dx - z * dw
        if ew < 0.0:
            ex, ey, ez = -ex, -ey, -ez
        rmax = prm.rate_max_rad_s
        p_c = min(max(2.0 * prm.kp_att_1_s * ex + p_ff, -rmax), rmax)
        q_c = min(max(2.0 * prm.kp_att_1_s * ey + q_ff, -rmax), rmax)
        ymax = prm.yaw_rate_max_rad_s
        r_c = min(max(2.0 * prm.kp_att_yaw_1_s * ez + r_ff, -ymax), ymax)

        # Rate PI -> torques.
        p, q, r = st.rate_frd_rad_s
        ix, iy, iz = veh.inertia_kg_m2
        ri = self._rate_i
        ki = prm.ki_rate_1_s2 * dt_s
        ri[0] = min(max(ri[0] + ki * (p_c - p), -0.5), 0.5)
        ri[1] = min(max(ri[1] + ki * (q_c - q), -0.5), 0.5)
        ri[2] = min(max(ri[2] + ki * (r_c - r), -0.5), 0.5)
        kff = prm.ff_ang_accel / dt_s
        tau_x = ix * (prm.kp_rate_1_s * (p_c - p) + ri[0] + kff * dwr)
        tau_y = iy * (prm.kp_rate_1_s * (q_c - q) + ri[1] + kff * dwp)
        tau_z = iz * (prm.kp_rate_yaw_1_s * (r_c - r) + ri[2])

        # Collective: the vertical demand divided by the actual tilt (ArduCopter's angle boost).
        zz = 1.0 - 2.0 * (x * x + y * y)
        thrust = veh.mass_kg * up / max(zz, 0.5)
        return self._mix(thrust, tau_x, tau_y, tau_z)

    def _mix(self, thrust_n: float, tau_x: float, tau_y: float, tau_z: float) -> Rotors:
        """Hexa-X allocation: thrust and roll/pitch first, yaw with whatever margin is left."""
        veh = self.vehicle
        f_max, f_min = veh.rotor_max_thrust_n, veh.rotor_idle_thrust_n
        arm = veh.arm_m
        inv_r2 = 1.0 / (3.0 * arm * arm)
        base = []
        for xr, yr in self._rotor_pos:
            base.append(thrust_n / 6.0 + (-yr * tau_x + xr * tau_y) * inv_r2)
        hi, lo = max(base), min(base)
        # Attitude before altitude: shift the collective to fit the differential in range.
        if hi > f_max:
            base = [b - (hi - f_max) for b in base]
        elif lo < f_min:
            base = [b + (f_min - lo) for b in base]
        yaw_part = tau_z / (6.0 * veh.torque_per_thrust_m)
        scale = 1.0
        for b, sgn in zip(base, ROTOR_SPIN, strict=True):
            d = sgn * yaw_part
            if d > 0.0 and b + d > f_max:
                scale = min(scale, max(f_max - b, 0.0) / d)
            elif d < 0.0 and b + d < f_min:
                scale = min(scale, max(b - f_min, 0.0) / -d)
        kf = veh.k_thrust_n_per_rpm2
        out = []
        total = 0.0
        for b, sgn in zip(base, ROTOR_SPIN, strict=True):
            f = min(max(b + sgn * yaw_part * scale, f_min), f_max)
            total += f
            out.append(math.sqrt(f / kf))
        self._thrust_n = total
        return (out[0], out[1], out[2], out[3], out[4], out[5])
