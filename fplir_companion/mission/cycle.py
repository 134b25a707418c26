"""The work cycle's phases on the line: land, rest, walk, lift off (pure state machine).

A planned mission (``mission.plan``) is a sequence of steps. The flights (``PlannedFlight``)
are paths the existing ``MissionLogic`` flies; everything between two flights is this module's:

``LAND`` → ``ON_LINE`` → (``WALK`` → ``ON_LINE``)* → ``LIFT_OFF`` → next flight, or ``DONE``.

**Wind.** Hovering in a wind the robot leans into it: its thrust's horizontal part holds it
against the drag (5 m/s: 1.25 m/s², 7.3° of tilt in the SITL). Hanging on the wire it leans the
same way, a pendulum under its wheels. Two things follow. The wheels, 0.35 m up the tilted body
axis, are not above the CG: 4.4 cm upwind of it at 5 m/s. And the wire, which passes through
the body's slot (12 cm each side of the body's x axis, 1.1 m tall) between the wheels and the
bottom of the body, crosses the slot diagonally when the body moves straight up or down tilted:
0.9 m × tan(7.3°) = 11.5 cm from the groove to the bottom. The cycle measures that lean:
while a landing flies (before touchdown) it low-passes (``wind_filter_s``) the thrust's
horizontal acceleration, seen in ATTITUDE (the thrust along the body's up axis, its vertical
part carrying the weight), less the vehicle's own acceleration, seen in LOCAL_POSITION_NED's
velocity (``measured_hover_accel_ne_m_s2``). What remains is what a hover in that wind needs
(``WorkCycle.hover_accel_ne_m_s2``); it is kept for the lift-off from the same line (the wind
at the landing stands for the wind minutes later and tens of metres on: a cycle measures no
wind on the wire).

- **LAND** (GUIDED velocity setpoints, from the hover point the flight ended at): the heading is
  the landing's (along the conductor); while the yaw error is above ``max_yaw_error_rad`` (3°)
  the robot holds and turns; then it descends at ``descent_m_s`` (0.2 m/s; 0.1 m/s in the last
  ``slow_band_m`` above the wire) along the body's up axis as the hover leans it: the lateral
  correction steers the CG to the point whose up axis passes through the landing point at the
  wire's height (``on_axis_ne_m``), that point moving as the robot descends (its rate fed
  forward). So the wire enters the slot on its centre line, stays on it up to the groove and
  meets the wheels where they are aimed; in calm air the descent is vertical. (A vertical
  descent of the CG in a 5 m/s cross wind put the wheels 4.4 cm off the wire, and aiming the
  wheels with a vertical descent brought the wire in 11.5 cm off the slot's centre: a
  collision with the body.) Touchdown is the wheels' contact point (``wheel_point_ned_m``, from
  the attitude) reaching the wire's height; the lateral error measured there is the wheels'
  (the goal: the groove catches the wire within 6 cm of its centre), the CG's is in the event.
  Landed is the autopilot's EXTENDED_SYS_STATE ON_GROUND (its land detector, fed by the line's
  support in the SITL), then the cycle disarms. The autopilot's velocity integrator already
  holds the wind at the landing (it has flown in it): the landing sends no acceleration.
- **ON_LINE**: disarmed. The robot hangs on its wheels, which need no thrust; stopped rotors
  cannot throw the robot off the wire in a gust of their own wash or strike it while the body
  swings, a long walk costs no hover power, and ArduCopter disarms a landed copter by itself
  after DISARM_DELAY anyway: a cycle relying on idle rotors would break on the real autopilot.
  Lift-off re-arms, the same sequence as a take-off from the ground.
- **WALK**: the wheels driven at the leg's speed (``Command("walk", v / max_walk_speed_m_s)``,
  sent the autopilot's way, ``service.walk_output``: an RC override of ``walk_rc_channel``
  on ArduPilot, DO_SET_ACTUATOR param1 on PX4), slowing in the last ``walk_slow_m`` and braked
  (command 0) at ``to_m``; the position along the conductor is the wheel point's arc length,
  found by Newton steps on ``point_along``. The walk's ``to_m`` already stops short of the
  span's end and of towers (the mission file checks it).
- **LIFT_OFF**: once the hanging robot stands still (its CG slower than ``lift_still_m_s`` for
  ``lift_still_s``: a body still swinging from the disarm or the walk's brake carries the swing
  into the drift), arm and NAV_TAKEOFF to the lift-off's hover height: ArduCopter takes off
  only so, and ignores GUIDED setpoints while landed. NAV_TAKEOFF's altitude is above home, and
  ArduCopter (PX4 too) moves home to where it arms, here the wire: the command carries the
  hover height as a local down and the runner measures it from the home the autopilot reports
  after the arm (``service.link.takeoff_to``). As soon as the
  autopilot reports the take-off under way (EXTENDED_SYS_STATE TAKEOFF or IN_AIR: the robot
  leaving the wire) the cycle streams GUIDED setpoints that climb at ``climb_m_s`` (slowing into
  the hover height, ``vertical_gain_1_s``) and hold the start laterally: position error to
  velocity (``lateral_gain_1_s``, at most ``max_lateral_m_s``) and the measured velocity damped
  (``lift_damping``). The held point is ``lift_upwind_s2`` per m/s² of the wind's push across
  the line upwind of the start, at most ``max_lift_upwind_m`` (2 cm at 5 m/s): within the drift
  goal, it moves the wire's diagonal crossing of the tilted body's slot 2 cm toward the slot's
  centre (a vertical climb in 5 m/s across the line brings it out at 11.5 of the 12 cm). The drift is the largest horizontal
  distance of the CG from the start until the CG is ``min_clearance_m`` from the conductor; the
  phase ends at the hover height with a zero velocity (the autopilot holds where it stops until
  the next flight's setpoints come), and only then does the next flight (lateral motion) start.

  The take-off resets the autopilot's velocity integrator (ArduCopter relaxes it while the
  motors spool up; the SITL resets it) and levels the robot, so at the moment the wheels let go
  the wind's full push meets an autopilot that holds none of it: until its integrator charges
  it is blown 30–40 cm away (in the SITL a NAV_TAKEOFF alone drifts 0.41 m in 5 m/s along the
  line, and across it hits the wire). An acceleration feed-forward of the measured lean cannot hold it:
  in GUIDED the setpoint's acceleration is that of the target trajectory (its velocity moves on
  with it), so a steady one runs the target away. What does hold it is the autopilot's reply to
  its own target: ``wind_reference_step`` moves the target, relative to the vehicle, so that the
  autopilot's position and velocity controller (ArduCopter's PSC_* gains, ``PositionGains``)
  asks for the push's lean from the start (rising at its jerk limit) while its integrator
  charges from that target's error; the target runs 0.31 m per m/s² of push upwind of the
  vehicle at 2 s and comes back to it as the integrator takes the push. The cycle sends that
  target's velocity and acceleration (times the measured push) with its own correction; the
  vehicle, pushed by the wind, stays where it is. The autopilot is as fast as the cycle is:
  every 50 ms of vehicle time between the wheels letting go and the first setpoint costs
  centimetres, so the runner acts on a new landed state at once.

  **On ArduPilot the lift-off is by attitude** (``lift_by_attitude``, set by the runner):
  ArduCopter's NAV_TAKEOFF levels the robot while its motors spool up on the wire (7.5° of
  pitch into a 5 m/s wind fell to 1.6° before the wheels let go) and starts its position
  controller with an empty integrator, so the robot was blown 22 cm away and, across the line,
  the lurch brought the wire against the flange; no target the cycle can give the position
  controller undoes a lean the autopilot has already taken away. GUIDED's angle control
  (SET_ATTITUDE_TARGET, its thrust read as a climb rate) takes off from landed on a climbing
  attitude, holding the attitude it is given from the end of the spool-up. So, once armed, the
  cycle streams the lean of the hover the landing measured (``lean_angles_rad`` of
  ``hover_accel_ne_m_s2``: ArduCopter's own conversion) and the climb, with nothing else while
  the wire holds the robot: the start follows the position read there (the robot cannot move
  along or across the wire; what moves is the estimate's walk, 2-2.5 cm/s on ArduCopter). Once
  the CG has risen ``release_rise_m`` the wheels have let go, and a PID on the position
  (``lean_*_gain``, the measured velocity less its bias) adds to the lean. The point it holds
  moves upwind across the line as the robot rises, along the leaning body's up axis (tan of the
  lean per metre: the body's slot, tilted with it, then slides along the wire instead of
  across it), flattening into at most ``max_lean_upwind_m`` (3 cm), its velocity fed forward. A
  vertical climb in 5 m/s across the line crosses the slot diagonally, 11.5 cm of its 12 cm at
  the bottom, and on ArduCopter, whose release swings the robot a centimetre or two, the slot's
  wall met the wire with 0 and 1 cm of offset and cleared it with 2 cm. The lean is taken
  against the thrust's vertical part measured from the climb's acceleration
  (``lean_accel_filter_s``): ArduCopter's height controller winds up while the wire holds the
  robot, and lets go with a surge of up to 0.7 m/s. Clear of the conductor the cycle goes back
  to velocity setpoints without the wind reference: ArduCopter starts its velocity
  controller's integrator from the lean flown (AC_PosControl's NE_init_controller). No
  NAV_TAKEOFF is sent (the ``home`` command only has the runner report home, locked on the
  ground). On PX4 the lift-off is NAV_TAKEOFF in PX4's Takeoff mode, armed in Hold (the
  runner: PX4 arms in OFFBOARD only with a live setpoint stream); its setpoints while Takeoff
  climbs are PX4's to ignore. Measured on ArduCopter (the lift-off of a short land-and-lift mission on A1 of
  two-spans, 2026-12-21): still air 0.4-1.3 cm of drift, 5 m/s along the line 2.1-2.6 cm,
  across it 3.1-3.9 cm (either side), no collision; NAV_TAKEOFF there drifted 21-23 cm along and hit
  the wire across.

**Ground-station commands on the line** (``on_abort``, ``on_pause``, ``on_resume``,
``on_path``; the request and its answer are ``service.commands``'; in a flight they are
``MissionLogic``'s):

- **abort** stops every motion at once and ends the cycle (FAILED, ``aborted`` naming the
  operator): in a landing or a lift-off a zero-velocity setpoint (no descent, no climb), in
  every phase the wheels commanded to 0. What follows is what a stop does (the runner): an
  armed vehicle (in the air, or touched down before its disarm) is braked and handed over to
  the hold mode; a robot standing disarmed on the conductor (ON_LINE, WALK, a lift-off not yet
  armed) keeps its wheels stopped and nothing else: no arming and no hold-mode request, which
  would only make sense in the air, and rotors started next to an energised conductor by a
  command meant to stop the robot would be the opposite of what the operator asked.
- **pause** holds the phase until ``on_resume``: walking, the wheels commanded to 0 (the walk
  is not ended; the position along the line is still measured); a landing holds its height
  (the vertical speed pulls back to the height at the pause, ``vertical_gain_1_s``, at most
  ``slow_descent_m_s``), its lateral law still holding it over the landing point; ON_LINE
  waits before the next step. A landing paused after its touchdown lets the disarm finish
  (the robot rests on its wheels), then holds on the line. A lift-off paused before its arm
  sends neither arm nor take-off; once the take-off is commanded it climbs until the CG is
  ``min_clearance_m`` from the conductor (a hover with the wire in the body's slot is the
  worst place to wait) and holds that height, its lateral law (with the wind reference) going
  on. ``pause`` (``mission.pause.LinePause``) counts the paused vehicle time per phase, which
  the runner takes off the phase's deadline.
- **resume** goes on from where the pause held: the walk commanded again from the measured
  position, the descent or the climb from the held height.
- **path** is refused with one reason: a new path is taken only in flight.

Everything is a function of the decoded messages and the time: the caller (``service.cycle_runner``)
sends the setpoints and commands and publishes the events.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Literal

from fplir_companion.guidance.conductors import Conductor, arc_length_at
from fplir_companion.guidance.vec import Vec3
from fplir_companion.mavlink.constants import (
    MAV_LANDED_STATE_IN_AIR,
    MAV_LANDED_STATE_ON_GROUND,
    MAV_LANDED_STATE_TAKEOFF,
)
from fplir_companion.mission.logic import Event
from fplir_companion.mission.pause import LinePause
from fplir_companion.mission.plan import (
    PlannedFlight,
    PlannedLanding,
    PlannedLiftOff,
    PlannedStep,
    PlannedWalk,
)

#: Standard gravity (m/s²).
GRAVITY_M_S2 = 9.80665


class CyclePhase(StrEnum):
    """Where the work cycle is (published as the state's ``phase`` between flights)."""

    FLY = "FLY"
    LAND = "LAND"
    ON_LINE = "ON_LINE"
    WALK = "WALK"
    LIFT_OFF = "LIFT_OFF"
    DONE = "DONE"
    FAILED = "FAILED"


#: The phases between two flights, where ``WorkCycle`` (not ``MissionLogic``) takes the
#: ground station's commands.
LINE_PHASES = frozenset({CyclePhase.LAND, CyclePhase.ON_LINE, CyclePhase.WALK, CyclePhase.LIFT_OFF})

CommandKind = Literal["arm", "disarm", "takeoff", "home", "walk"]


@dataclass(frozen=True, slots=True)
class Command:
    """A command for the autopilot: ``takeoff`` takes the hover height to climb to as a local
    NED down (m; the runner measures it from where the autopilot has put home, which it moves
    to where the robot arms: on the wire), ``home`` the same height for an attitude lift-off,
    which sends no NAV_TAKEOFF (the runner reports it against the home the autopilot has),
    ``walk`` the wheel command in [-1, 1] of the maximum walking speed."""

    kind: CommandKind
    value: float = 0.0


@dataclass(frozen=True, slots=True)
class PositionGains:
    """The autopilot's horizontal position controller, as the lift-off's wind reference needs
    it: ArduCopter's PSC_POSXY_P (1/s), PSC_VELXY_P (1/s), PSC_VELXY_I (1/s²), PSC_VELXY_D
    (dimensionless) and PSC_JERK_XY (m/s³); the defaults are those ``sitl.autopilot`` flies
    (``AutopilotParams``: ArduCopter's)."""

    pos_p_1_s: float = 1.0
    vel_p_1_s: float = 2.0
    vel_i_1_s2: float = 1.0
    vel_d: float = 0.25
    jerk_m_s3: float = 5.0


@dataclass(frozen=True, slots=True)
class CycleParams:
    """The cycle's geometry, speeds and goals.

    Attributes
    ----------
    wheel_offset_m:
        Height of the wheels' contact point above the CG (m); 0.35 in the SITL.
    min_clearance_m:
        ``safety.min_clearance_m``: the lift-off drift is measured until this clearance.
    descent_m_s, slow_descent_m_s, slow_band_m:
        Vertical descent speed, and the slower one in the last ``slow_band_m`` above touchdown.
    lateral_gain_1_s, max_lateral_m_s:
        Horizontal correction toward the landing point during the descent.
    max_yaw_error_rad:
        The descent starts only within this yaw error (3°).
    max_walk_speed_m_s:
        Wheel speed at a walking command of 1 (the SITL's 0.5 m/s).
    walk_slow_m, walk_stop_m:
        Slow down within this distance of ``to_m``; brake within ``walk_stop_m`` of it.
    climb_m_s, vertical_gain_1_s:
        The lift-off's climb rate, and the gain that slows it into the hover height.
    lift_upwind_s2, max_lift_upwind_m:
        The lift-off holds a point upwind of its start across the line, this far per m/s² of
        the wind's push across it (m/s²·s² = m), at most ``max_lift_upwind_m``.
    lift_damping:
        The lift-off's velocity command less this times the measured horizontal velocity
        (dimensionless).
    lift_still_m_s, lift_still_s:
        The lift-off arms only once the hanging robot's CG has moved slower than
        ``lift_still_m_s`` horizontally for ``lift_still_s``: a body still swinging from the
        landing's disarm or the walk's brake would carry its swing into the drift. The mean
        velocity measured over that still time is the measurement's bias (the robot hangs
        still on the wire), taken off the measured velocity the lift-off damps: ArduCopter's
        EKF read 2.5 cm/s at rest, which the damping (``lift_damping``) against the lateral
        gain held as a 4.7 cm drift.
    max_speed_m_s, max_accel_m_s2:
        ``safety.max_speed_m_s`` and ``safety.max_accel_m_s2``: no horizontal setpoint of the
        cycle asks for more.
    wind_filter_s:
        Time constant of the low-pass on the hover acceleration measured during a landing.
    autopilot:
        The autopilot's horizontal position controller (the lift-off's wind reference).
    lift_by_attitude:
        Lift off by attitude setpoints (ArduCopter GUIDED's angle control, which takes off
        from landed on a climb rate) instead of NAV_TAKEOFF: the lean the landing measured
        from the spool-up on (module doc). Set by the runner on ArduPilot.
    lean_pos_gain_1_s2, lean_vel_gain_1_s, lean_int_gain_1_s3:
        The attitude lift-off's horizontal law: the lean's acceleration is the hover's against
        the wind plus these gains times the position error, the measured velocity (less its
        bias) and the position error's integral; the correction at most ``max_accel_m_s2``.
    release_rise_m:
        The rise of the CG that says the attitude lift-off's wheels have let go of the wire.
    lean_accel_filter_s:
        Time constant of the low-pass on the climb's acceleration the lean is taken against.
    max_lean_upwind_m:
        At most this far upwind across the line the attitude lift-off's held point moves.
    """

    wheel_offset_m: float = 0.35
    min_clearance_m: float = 1.5
    descent_m_s: float = 0.2
    slow_descent_m_s: float = 0.1
    slow_band_m: float = 0.4
    lateral_gain_1_s: float = 0.8
    max_lateral_m_s: float = 0.3
    max_yaw_error_rad: float = math.radians(3.0)
    max_walk_speed_m_s: float = 0.5
    walk_slow_m: float = 0.6
    walk_stop_m: float = 0.005
    climb_m_s: float = 0.3
    vertical_gain_1_s: float = 1.0
    lift_upwind_s2: float = 0.016
    max_lift_upwind_m: float = 0.02
    lift_damping: float = 1.5
    lift_still_m_s: float = 0.05
    lift_still_s: float = 0.5
    max_speed_m_s: float = 1.0
    max_accel_m_s2: float = 1.0
    wind_filter_s: float = 2.0
    autopilot: PositionGains = field(default_factory=PositionGains)
    lift_by_attitude: bool = False
    lean_pos_gain_1_s2: float = 2.0
    lean_vel_gain_1_s: float = 2.5
    lean_int_gain_1_s3: float = 0.5
    release_rise_m: float = 0.02
    lean_accel_filter_s: float = 0.1
    max_lean_upwind_m: float = 0.03


@dataclass(frozen=True, slots=True)
class LegResult:
    """What a landing, walk or lift-off measured, against its goal.

    ``value`` and ``goal`` are in the unit ``name`` ends with (``_m``, ``_deg``).
    """

    key: str
    label: str
    name: str
    value: float
    goal: float

    @property
    def met(self) -> bool:
        """The measured value is within the goal."""
        return self.value <= self.goal


@dataclass(frozen=True, slots=True)
class CycleSetpoint:
    """A GUIDED setpoint: velocity, yaw and acceleration feed-forward (local NED); or, with
    ``lean_rp_rad``, an attitude (roll, pitch and ``yaw_rad``) climbing at
    -``vel_ned_m_s``[2] (the attitude lift-off)."""

    vel_ned_m_s: Vec3
    yaw_rad: float
    accel_ned_m_s2: Vec3 = (0.0, 0.0, 0.0)
    lean_rp_rad: tuple[float, float] | None = None


@dataclass(frozen=True, slots=True)
class CycleOutput:
    """What to send now: a setpoint (or None) and commands."""

    setpoint: CycleSetpoint | None = None
    commands: tuple[Command, ...] = ()


@dataclass(frozen=True, slots=True)
class LineCommandOutcome:
    """What a ground-station command did on the line (``WorkCycle.on_abort``, ``on_pause``,
    ``on_resume``, ``on_path``): accepted (``ok``) or refused, why in one line, a setpoint to
    send at once (a landing's or a lift-off's brake), whether to command the wheels to 0 at once
    (without waiting for an acknowledgement), and whether the cycle has ended (an abort: the
    runner then leaves the vehicle as a stop does)."""

    ok: bool
    detail: str
    setpoint: CycleSetpoint | None = None
    stop_wheels: bool = False
    ended: bool = False


def _wrap_pi(a: float) -> float:
    return math.atan2(math.sin(a), math.cos(a))


def _clip(x: float, lim: float) -> float:
    return lim if x > lim else -lim if x < -lim else x


def _clip_length(x: float, y: float, lim: float) -> tuple[float, float]:
    n = math.hypot(x, y)
    return (x * lim / n, y * lim / n) if n > lim else (x, y)


def lean_angles_rad(accel_ne_m_s2: tuple[float, float], yaw_rad: float) -> tuple[float, float]:
    """Roll and pitch (rad) whose thrust, carrying the weight, gives the horizontal
    acceleration ``accel_ne_m_s2`` at heading ``yaw_rad``: ArduCopter's own conversion
    (AC_PosControl's accel_NE_mss_to_lean_angles_rad), so that its velocity controller,
    started from this lean, takes the same acceleration back as its integrator."""
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    a_fwd = accel_ne_m_s2[0] * c + accel_ne_m_s2[1] * s
    a_right = -accel_ne_m_s2[0] * s + accel_ne_m_s2[1] * c
    pitch = math.atan(-a_fwd / GRAVITY_M_S2)
    roll = math.atan(a_right * math.cos(pitch) / GRAVITY_M_S2)
    return (roll, pitch)


def body_down_ned(attitude_rad: Vec3) -> Vec3:
    """The body's down axis in NED for ATTITUDE's (roll, pitch, yaw) (ZYX Euler angles, rad)."""
    roll, pitch, yaw = attitude_rad
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    return (cy * sp * cr + sy * sr, sy * sp * cr - cy * sr, cp * cr)


def measured_hover_accel_ne_m_s2(
    attitude_rad: Vec3, accel_ned_m_s2: Vec3 = (0.0, 0.0, 0.0)
) -> tuple[float, float]:
    """The horizontal acceleration the thrust must give to hover in place against the wind.

    The thrust acts along the body's up axis and its vertical part carries the weight and the
    vertical acceleration: per unit mass it is (g − a_d)/z_d along −z (z the body's down axis
    in NED), so its horizontal part is −(g − a_d)·(z_n, z_e)/z_d. What of it does not
    accelerate the vehicle (``accel_ned_m_s2``, measured) holds it against the drag: that
    remainder is what a hover in the same wind needs (m/s², north and east). Level and
    unaccelerated: zero.
    """
    z = body_down_ned(attitude_rad)
    zd = max(z[2], 0.5)  # beyond 60° of tilt the robot is not hovering
    up = GRAVITY_M_S2 - accel_ned_m_s2[2]
    return (-up * z[0] / zd - accel_ned_m_s2[0], -up * z[1] / zd - accel_ned_m_s2[1])


def wheel_point_ned_m(pos_ned_m: Vec3, attitude_rad: Vec3, wheel_offset_m: float) -> Vec3:
    """The wheels' contact point: ``wheel_offset_m`` above the CG along the body's up axis."""
    z = body_down_ned(attitude_rad)
    return (
        pos_ned_m[0] - wheel_offset_m * z[0],
        pos_ned_m[1] - wheel_offset_m * z[1],
        pos_ned_m[2] - wheel_offset_m * z[2],
    )


def on_axis_ne_m(
    point_ned_m: Vec3, cg_down_m: float, hover_accel_ne: tuple[float, float]
) -> tuple[float, float]:
    """Where the CG must be, at height ``cg_down_m``, for the body's up axis to pass through
    ``point_ned_m`` while it hovers leaning as ``hover_accel_ne`` (m/s²) needs.

    Hovering, the up axis leans a/g horizontally per metre of height; the point is
    ``point_d − cg_down_m`` below the CG (negative: above it). North and east (m).
    """
    h_m = point_ned_m[2] - cg_down_m
    return (
        point_ned_m[0] + hover_accel_ne[0] / GRAVITY_M_S2 * h_m,
        point_ned_m[1] + hover_accel_ne[1] / GRAVITY_M_S2 * h_m,
    )


def upwind_offset_ne_m(
    hover_accel_ne: tuple[float, float], yaw_rad: float, gain_s2: float, max_m: float
) -> tuple[float, float]:
    """A point upwind of the lift-off's start across the robot's heading ``yaw_rad`` (the
    slot's width): ``gain_s2`` m per m/s² of the part of the hover's push against the wind
    across the heading, at most ``max_m`` (north, east; m). Calm air, or wind along the
    heading: none."""
    lat_n, lat_e = -math.sin(yaw_rad), math.cos(yaw_rad)
    across_m_s2 = hover_accel_ne[0] * lat_n + hover_accel_ne[1] * lat_e
    off_m = _clip(gain_s2 * across_m_s2, max_m)
    return (off_m * lat_n, off_m * lat_e)


@dataclass(frozen=True, slots=True)
class WindReference:
    """The autopilot's target, relative to the vehicle, that makes it take a wind's push at once
    (``wind_reference_step``), per m/s² of the push.

    ``offset_s2`` is the target's offset from the vehicle (m per m/s²), ``vel_s`` its velocity
    and ``accel`` its acceleration (per m/s²), ``integrator`` the autopilot's velocity
    integrator it charges (share of the push), ``t_s`` the time since the push began.
    """

    t_s: float = 0.0
    offset_s2: float = 0.0
    vel_s: float = 0.0
    accel: float = 0.0
    integrator: float = 0.0


def wind_reference_lean(ref: WindReference, gains: PositionGains) -> float:
    """The acceleration the autopilot asks for, per m/s² of the push, tracking ``ref`` with the
    vehicle at rest: the target's acceleration plus its PID on the velocity error (the target's
    velocity plus the position correction), the D term on the error's rate."""
    g = gains
    err = ref.vel_s + g.pos_p_1_s * ref.offset_s2
    derr = ref.accel + g.pos_p_1_s * ref.vel_s
    return ref.accel + g.vel_p_1_s * err + g.vel_d * derr + ref.integrator


def wind_reference_step(
    ref: WindReference, dt_s: float, gains: PositionGains, push_m_s2: float
) -> WindReference:
    """Advance the wind reference by ``dt_s`` (semi-implicit Euler, steps of at most 5 ms).

    A push of ``push_m_s2`` comes on at the lift-off (the wheels let go of the wire) and the
    autopilot's velocity integrator starts at zero (it is reset at a take-off). Were the
    autopilot's target to stay where the vehicle is, the push would blow the vehicle away until
    the integrator had charged: tens of centimetres. So the target is moved instead, so that
    the autopilot's reply to its error is the push's lean from the start, rising at the jerk
    limit: the lean ``wind_reference_lean`` is held at min(jerk·t / push, 1), which fixes the
    target's acceleration at every instant; its velocity and offset follow, and the integrator
    charges from the velocity error. With the default gains the offset peaks at 0.31 m per m/s²
    about 2 s in and decays back to zero as the integrator reaches the push (1 % left at 15 s).
    """
    g = gains
    dt_s = max(dt_s, 0.0)  # a repeated (or stale) time advances nothing
    n = max(1, math.ceil(dt_s / 0.005))
    h = dt_s / n
    t, e, e1, i = ref.t_s, ref.offset_s2, ref.vel_s, ref.integrator
    ramp_s = push_m_s2 / g.jerk_m_s3 if push_m_s2 > 0.0 else 0.0
    e2 = ref.accel
    for _ in range(n):
        t += h
        lean = 1.0 if t >= ramp_s else t / ramp_s
        # lean = e2 + kp_v (e1 + kp_p e) + kd (e2 + kp_p e1) + i, solved for e2.
        e2 = (lean - g.vel_p_1_s * (e1 + g.pos_p_1_s * e) - g.vel_d * g.pos_p_1_s * e1 - i) / (
            1.0 + g.vel_d
        )
        e1 += e2 * h
        e += e1 * h
        i += g.vel_i_1_s2 * (e1 + g.pos_p_1_s * e) * h
    return WindReference(t, e, e1, e2, i)


@dataclass
class WorkCycle:
    """The steps of a planned mission, and the phases between its flights.

    The caller flies ``current_flight`` with ``MissionLogic`` while ``phase`` is FLY and then
    calls ``flight_done``; in the other phases it feeds ``on_state`` every position and sends
    what it answers. ``results`` collects the measurements of every landing, walk and lift-off;
    ``hover_accel_ne_m_s2`` is the last landing's measure of what a hover in the wind needs
    (m/s², north and east; None before the first landing).
    """

    steps: tuple[PlannedStep, ...]
    conductors: dict[str, Conductor]
    params: CycleParams = field(default_factory=CycleParams)
    phase: CyclePhase = CyclePhase.FLY
    index: int = 0
    results: list[LegResult] = field(default_factory=list)
    events: list[Event] = field(default_factory=list)
    failure: str = ""
    hover_accel_ne_m_s2: tuple[float, float] | None = None
    _touched: bool = False
    _disarm_sent: bool = False
    _at_m: float = math.nan
    _walk_cmd: float = math.nan
    _hover_t_s: float = math.nan
    _last_vel: Vec3 | None = None
    _lift_start: Vec3 | None = None
    _lift_yaw_rad: float = 0.0
    _still_since_s: float = math.nan
    _still_vel_sum: tuple[float, float] = (0.0, 0.0)
    _still_n: int = 0
    _vel_bias_ne_m_s: tuple[float, float] = (0.0, 0.0)
    _ref: WindReference | None = None
    _ref_t_s: float = math.nan
    _lean_i_ne: tuple[float, float] = (0.0, 0.0)
    _lean_t_s: float = math.nan
    _released: bool = False
    _lean_vd: float = math.nan
    _lean_up_m_s2: float = 0.0
    _drift_m: float = 0.0
    _drift_done: bool = False
    _armed_sent: bool = False
    _resumed_walk: bool = False
    #: A ground station's pause of the line phase (``on_pause``), and the operator's abort
    #: ("" unless the cycle ended so; then also its ``failure``).
    pause: LinePause = field(default_factory=LinePause)
    aborted: str = ""
    _armed: bool = False
    _yaw_rad: float = 0.0
    _held_d_m: float = math.nan

    def __post_init__(self) -> None:
        self._enter(0.0)

    # --- the caller's view --------------------------------------------------------------------

    @property
    def step(self) -> PlannedStep | None:
        """The step being flown, or None once done."""
        return self.steps[self.index] if self.index < len(self.steps) else None

    @property
    def current_flight(self) -> PlannedFlight | None:
        """The flight to fly now (phase FLY), else None."""
        s = self.step
        return s if isinstance(s, PlannedFlight) and self.phase == CyclePhase.FLY else None

    def take_events(self) -> list[Event]:
        """The events since the last call."""
        out, self.events = self.events, []
        return out

    def flight_done(self, now_s: float) -> None:
        """The flight of the current step is complete (at its hold point)."""
        if self.phase == CyclePhase.FLY:
            self._next(now_s)

    def fail(self, now_s: float, reason: str) -> None:
        """A collision or a failsafe: the cycle stops here (phase FAILED)."""
        if self.phase not in (CyclePhase.DONE, CyclePhase.FAILED):
            self.failure = reason
            self._set(now_s, CyclePhase.FAILED, reason)

    def motion_stopped(self) -> None:
        """The caller stopped every motion (stale telemetry: zero velocity, the wheels
        commanded to 0): the next position commands the walk again, whatever it was before."""
        self._walk_cmd = math.nan

    def on_state(
        self,
        now_s: float,
        pos_ned_m: Vec3,
        vel_ned_m_s: Vec3,
        attitude_rad: Vec3,
        landed_state: int,
        armed: bool,
    ) -> CycleOutput:
        """One position and velocity of the vehicle, with its latest attitude (ATTITUDE's roll,
        pitch and yaw), landed state and arming."""
        s = self.step
        self._armed, self._yaw_rad = armed, attitude_rad[2]
        if isinstance(s, PlannedLanding) and self.phase == CyclePhase.LAND:
            return self._land(now_s, s, pos_ned_m, vel_ned_m_s, attitude_rad, landed_state, armed)
        if self.phase == CyclePhase.ON_LINE:
            if not armed and landed_state == MAV_LANDED_STATE_ON_GROUND and not self.pause.paused:
                self._next(now_s)
            return CycleOutput()
        if isinstance(s, PlannedWalk) and self.phase == CyclePhase.WALK:
            return self._walk(now_s, s, pos_ned_m)
        if isinstance(s, PlannedLiftOff) and self.phase == CyclePhase.LIFT_OFF:
            return self._lift(now_s, s, pos_ned_m, vel_ned_m_s, attitude_rad, landed_state, armed)
        return CycleOutput()

    # --- ground-station commands (module doc; service.commands takes and answers them) -----

    def on_abort(self, now_s: float, operator: str) -> LineCommandOutcome:
        """``operator`` aborts: every motion stopped and the cycle ended (FAILED) (module doc)."""
        if self.phase not in LINE_PHASES:
            return LineCommandOutcome(False, f"not on the line ({self._where()})")
        phase, where = self.phase, self._where()
        sp: CycleSetpoint | None = None
        if phase in (CyclePhase.LAND, CyclePhase.LIFT_OFF):
            sp = CycleSetpoint((0.0, 0.0, 0.0), self._brake_yaw_rad())
        if self._armed:
            how = "braking (no descent, no climb), then the hold mode"
        else:
            how = "wheels stopped, standing on the line disarmed: no arming, no hold mode"
        self.aborted = f"aborted by operator {operator} in {where}"
        self._event(now_s, "aborted", f"by {operator} in {where}: {how}")
        self.fail(now_s, self.aborted)
        return LineCommandOutcome(True, f"{how} ({where})", sp, stop_wheels=True, ended=True)

    def on_pause(self, now_s: float, operator: str) -> LineCommandOutcome:
        """``operator`` pauses the line phase until ``on_resume`` (module doc)."""
        where = self._where()
        if self.phase not in LINE_PHASES:
            return LineCommandOutcome(False, f"not on the line ({where})")
        if self.pause.paused:
            return LineCommandOutcome(True, f"already paused by {self.pause.operator} ({where})")
        self.pause.start(now_s, operator)
        self._walk_cmd = math.nan  # the paused walk's next command is the wheels' 0
        self._held_d_m = math.nan
        s = self.step
        sp: CycleSetpoint | None = None
        stop = False
        if self.phase == CyclePhase.WALK and isinstance(s, PlannedWalk):
            at = s.from_m if math.isnan(self._at_m) else self._at_m
            how = f"wheels stopped at {at:.2f} m on {s.conductor}"
            stop = True
        elif self.phase == CyclePhase.LAND and not self._touched:
            how = "holding the height: no descent"
            sp = CycleSetpoint((0.0, 0.0, 0.0), self._brake_yaw_rad())
        elif self.phase == CyclePhase.LAND:
            how = "touched down: the disarm goes on, then the cycle holds on the line"
        elif self.phase == CyclePhase.ON_LINE:
            how = "on the line: the next step waits"
        elif not self._armed_sent:
            how = "on the line: no arming, no take-off"
        elif not self._drift_done:
            how = (
                f"climbing until {self.params.min_clearance_m:g} m clear of the conductor, "
                "then holding that height"
            )
        else:
            how = "holding the height: no climb"
            sp = CycleSetpoint((0.0, 0.0, 0.0), self._brake_yaw_rad())
        self._event(now_s, "paused", f"by {operator} in {where}: {how}")
        return LineCommandOutcome(True, f"{how} ({where}) until resume", sp, stop_wheels=stop)

    def on_resume(self, now_s: float) -> LineCommandOutcome:
        """Go on with the paused phase from where the pause held it (module doc)."""
        where = self._where()
        if self.phase not in LINE_PHASES:
            return LineCommandOutcome(False, f"not on the line ({where})")
        if not self.pause.paused:
            return LineCommandOutcome(False, f"not paused ({where})")
        length_s = self.pause.end(now_s)
        self._walk_cmd = math.nan  # the walk commanded again from where the robot is
        self._held_d_m = math.nan
        self._event(now_s, "unpaused", f"going on with {where} after {length_s:.1f} s")
        return LineCommandOutcome(True, f"going on with {where} after {length_s:.1f} s paused")

    def flight_aborted(self, now_s: float, operator: str) -> None:
        """``operator`` aborted the flight of the current step (``MissionLogic.abort``: braked,
        the hold mode requested): the cycle ends there as at an abort on the line."""
        if self.phase == CyclePhase.FLY:
            where = self._where()
            self.aborted = f"aborted by operator {operator} in {where}"
            self._event(now_s, "aborted", f"by {operator} in {where}: braked, the hold mode")
            self.fail(now_s, self.aborted)

    def on_path(self, now_s: float) -> LineCommandOutcome:
        """A new path: refused on the line (one reason; the path is not even read)."""
        where = self._where()
        if self.phase in LINE_PHASES:
            return LineCommandOutcome(
                False, f"on the line ({where}): a new path is taken only in flight"
            )
        return LineCommandOutcome(False, f"not flying a path ({where})")

    def resume(
        self,
        now_s: float,
        index: int,
        phase: CyclePhase,
        results: tuple[LegResult, ...],
        hover_accel_ne_m_s2: tuple[float, float] | None,
    ) -> None:
        """Pick up at step ``index`` in ``phase`` after a restart (``mission.resume``): the
        steps before it are done (``results`` their measurements, kept), nothing of them is
        flown again; the step itself starts afresh in ``phase`` from the vehicle's measured
        state (a walk from the robot's position along the line, however far it has got)."""
        self.index = index
        self.results = list(results)
        self.hover_accel_ne_m_s2 = hover_accel_ne_m_s2
        self._enter(now_s)
        self._resumed_walk = isinstance(self.step, PlannedWalk)
        if phase == CyclePhase.ON_LINE and isinstance(self.step, PlannedLanding):
            # The landing's touchdown was measured before the restart: only the disarm and the
            # landed state are waited for.
            self._touched = True
            self._set(now_s, CyclePhase.ON_LINE, f"{self.step.key}: resumed on the line")

    # --- phases -------------------------------------------------------------------------------

    def _land(
        self,
        now_s: float,
        s: PlannedLanding,
        pos: Vec3,
        vel: Vec3,
        att: Vec3,
        landed_state: int,
        armed: bool,
    ) -> CycleOutput:
        p = self.params
        wire = s.landing_ned_m
        yaw_err = _wrap_pi(att[2] - s.heading_rad)
        t = (math.cos(s.heading_rad), math.sin(s.heading_rad))
        wheel = wheel_point_ned_m(pos, att, p.wheel_offset_m)
        if not self._touched:
            self._measure_hover(now_s, vel, att)
        if not self._touched and wheel[2] >= wire[2] - 0.002:
            self._touched = True
            dn, de = wire[0] - wheel[0], wire[1] - wheel[1]
            lateral_m = abs(-t[1] * dn + t[0] * de)
            along_m = abs(t[0] * dn + t[1] * de)
            cg_m = abs(-t[1] * (wire[0] - pos[0]) + t[0] * (wire[1] - pos[1]))
            self._result(s, "lateral_error_m", lateral_m, 0.05)
            self._result(s, "yaw_error_deg", abs(math.degrees(yaw_err)), 3.0)
            an, ae = self.hover_accel_ne_m_s2 or (0.0, 0.0)
            self._event(
                now_s,
                "touchdown",
                f"on {s.conductor} at {s.at_m:g} m: wheels lateral {lateral_m * 100:.1f} cm, "
                f"along {along_m * 100:.1f} cm, yaw {math.degrees(yaw_err):+.2f} deg "
                f"(CG {cg_m * 100:.1f} cm lateral; hover against the wind "
                f"N {an:+.2f} E {ae:+.2f} m/s2)",
            )
        if landed_state == MAV_LANDED_STATE_ON_GROUND and self._touched:
            if not armed:
                self._set(now_s, CyclePhase.ON_LINE, f"on {s.conductor}: disarmed, on the wheels")
                return CycleOutput()
            if not self._disarm_sent:
                self._disarm_sent = True
                return CycleOutput(commands=(Command("disarm"),))
            return CycleOutput()
        if self.pause.paused and not self._touched:
            # Paused: the height at the pause held, the lateral law going on (module doc).
            if math.isnan(self._held_d_m):
                self._held_d_m = pos[2]
            vd = _clip(p.vertical_gain_1_s * (self._held_d_m - pos[2]), p.slow_descent_m_s)
        elif abs(yaw_err) > p.max_yaw_error_rad and not self._touched:
            vd = 0.0
        elif wire[2] - wheel[2] > p.slow_band_m:
            vd = p.descent_m_s
        else:
            vd = p.slow_descent_m_s
        # The CG on the body's up axis through the landing point: the axis leans as the hover
        # against the wind needs, so the CG goes down along it, and the point moves with it.
        a = self.hover_accel_ne_m_s2 or (0.0, 0.0)
        cn, ce = on_axis_ne_m(wire, pos[2], a)
        ffn, ffe = -a[0] / GRAVITY_M_S2 * vd, -a[1] / GRAVITY_M_S2 * vd
        vn = _clip(p.lateral_gain_1_s * (cn - pos[0]) + ffn, p.max_lateral_m_s)
        ve = _clip(p.lateral_gain_1_s * (ce - pos[1]) + ffe, p.max_lateral_m_s)
        return CycleOutput(setpoint=CycleSetpoint((vn, ve, vd), s.heading_rad))

    def _measure_hover(self, now_s: float, vel: Vec3, att: Vec3) -> None:
        """Low-pass the hover acceleration against the wind while the landing flies."""
        dt_s = now_s - self._hover_t_s
        last = self._last_vel
        fresh = last is None or not 0.0 < dt_s < 1.0
        acc: Vec3 = (0.0, 0.0, 0.0)
        if last is not None and not fresh:
            acc = ((vel[0] - last[0]) / dt_s, (vel[1] - last[1]) / dt_s, (vel[2] - last[2]) / dt_s)
        self._hover_t_s, self._last_vel = now_s, vel
        an, ae = measured_hover_accel_ne_m_s2(att, acc)
        prev = self.hover_accel_ne_m_s2
        if prev is None or fresh:
            self.hover_accel_ne_m_s2 = (an, ae)
            return
        k = 1.0 - math.exp(-dt_s / self.params.wind_filter_s)
        self.hover_accel_ne_m_s2 = (prev[0] + k * (an - prev[0]), prev[1] + k * (ae - prev[1]))

    def _walk(self, now_s: float, s: PlannedWalk, pos: Vec3) -> CycleOutput:
        p = self.params
        c = self.conductors[s.conductor]
        wheel = (pos[0], pos[1], pos[2] - p.wheel_offset_m)
        at = arc_length_at(c, wheel, s.from_m if math.isnan(self._at_m) else self._at_m)
        self._at_m = at
        togo = s.to_m - at
        sign = 1.0 if togo > 0.0 else -1.0
        past = (sign > 0) != (s.to_m > s.from_m)
        if self.pause.paused:
            # Paused: the wheels at 0, sent once; the walk goes on at the resume.
            out0 = () if self._walk_cmd == 0.0 else (Command("walk", 0.0),)
            self._walk_cmd = 0.0
            return CycleOutput(commands=out0)
        if abs(togo) <= p.walk_stop_m or (past and not self._resumed_walk):
            # Past ``to_m`` in a walk flown from its start: the brake's overshoot, measured as
            # the walk's end error. A walk resumed after a restart may find the robot carried
            # past ``to_m`` by wheels nobody stopped: it walks back (over line it has walked).
            cmd = 0.0
        else:
            speed = min(s.speed_m_s, 0.05 + abs(togo) * s.speed_m_s / p.walk_slow_m)
            cmd = sign * min(speed / p.max_walk_speed_m_s, 1.0)
        out: tuple[Command, ...] = ()
        if (
            math.isnan(self._walk_cmd)
            or abs(cmd - self._walk_cmd) >= 0.02
            or cmd == 0.0 != self._walk_cmd
        ):
            self._walk_cmd = cmd
            out = (Command("walk", cmd),)
        if cmd == 0.0:
            err = abs(togo)
            self._result(s, "walk_end_error_m", err, 0.05)
            self._event(
                now_s, "walk", f"stopped at {at:.2f} m on {s.conductor} ({err * 100:.1f} cm)"
            )
            self._next(now_s)
        return CycleOutput(commands=out)

    def _lift(
        self,
        now_s: float,
        s: PlannedLiftOff,
        pos: Vec3,
        vel: Vec3,
        att: Vec3,
        landed_state: int,
        armed: bool,
    ) -> CycleOutput:
        p = self.params
        if self._lift_start is None:
            self._lift_start, self._lift_yaw_rad = pos, att[2]
        if not self._armed_sent and self.pause.paused:
            return CycleOutput()  # paused before the arm: nothing is started
        if not self._armed_sent and not armed:
            # Still hanging: wait until the swing has died out; the start is where it is then,
            # and the velocity measured meanwhile, the wire holding the robot, is the
            # measurement's own bias (an EKF's reads centimetres per second at rest).
            if math.hypot(vel[0], vel[1]) >= p.lift_still_m_s:
                self._still_since_s = math.nan
            elif math.isnan(self._still_since_s):
                self._still_since_s, self._still_vel_sum, self._still_n = now_s, (0.0, 0.0), 0
            if not math.isnan(self._still_since_s):
                sn, se = self._still_vel_sum
                self._still_vel_sum, self._still_n = (sn + vel[0], se + vel[1]), self._still_n + 1
            if math.isnan(self._still_since_s) or now_s - self._still_since_s < p.lift_still_s:
                self._lift_start, self._lift_yaw_rad = pos, att[2]
                return CycleOutput()
            n = self._still_n
            self._vel_bias_ne_m_s = (self._still_vel_sum[0] / n, self._still_vel_sum[1] / n)
        if not self._armed_sent and (
            not armed or landed_state not in (MAV_LANDED_STATE_TAKEOFF, MAV_LANDED_STATE_IN_AIR)
        ):
            # Disarmed on the line: arm and take off. Armed but not yet leaving it (a lift-off
            # resumed after a restart, its arm done and its take-off not): the take-off only.
            self._armed_sent = True
            arm = () if armed else (Command("arm"),)
            if p.lift_by_attitude:
                # The climbing attitude takes off; home is only reported (where an RTL would
                # go: the ground's, locked, not the wire's).
                return CycleOutput(commands=(*arm, Command("home", s.to_ned_m[2])))
            return CycleOutput(commands=(*arm, Command("takeoff", s.to_ned_m[2])))
        st = self._lift_start
        assert st is not None
        if p.lift_by_attitude and not self._released:
            if pos[2] < st[2] - p.release_rise_m:
                self._released = True
            else:
                # Still on the wire: the robot cannot move along or across it, so what the
                # position reads moving is the estimate's own walk: the start follows it.
                st = self._lift_start = (pos[0], pos[1], st[2])
        if not self._drift_done:
            self._drift_m = max(self._drift_m, math.hypot(pos[0] - st[0], pos[1] - st[1]))
            if self.conductors[s.conductor].distance_m(pos) >= p.min_clearance_m:
                self._drift_done = True
                self._result(s, "lift_off_drift_m", self._drift_m, 0.05)
                self._event(
                    now_s, "lift_off", f"clear of {s.conductor}: drift {self._drift_m * 100:.1f} cm"
                )
        if p.lift_by_attitude:
            if not armed:
                return CycleOutput()  # the arm not done yet
        elif landed_state not in (MAV_LANDED_STATE_TAKEOFF, MAV_LANDED_STATE_IN_AIR):
            return CycleOutput()  # the take-off has not started: nothing to steer yet
        # Paused once clear of the conductor: the height there held (module doc).
        hold = self.pause.paused and self._drift_done
        if hold and math.isnan(self._held_d_m):
            self._held_d_m = pos[2]
        err_d = (self._held_d_m if hold else s.to_ned_m[2]) - pos[2]
        if (
            not hold
            and self._drift_done
            and landed_state == MAV_LANDED_STATE_IN_AIR
            and abs(err_d) < 0.05
        ):
            # At the hover height: stop there (GUIDED holds where a zero velocity stops it)
            # until the next flight's setpoints come.
            self._next(now_s)
            return CycleOutput(setpoint=CycleSetpoint((0.0, 0.0, 0.0), self._lift_yaw_rad))
        a = self.hover_accel_ne_m_s2 or (0.0, 0.0)
        if p.lift_by_attitude:
            if not (self._drift_done and landed_state == MAV_LANDED_STATE_IN_AIR):
                return CycleOutput(setpoint=self._lean(now_s, pos, vel, a, err_d))
            # Clear of the conductor: velocity setpoints from here. ArduCopter's velocity
            # controller starts its integrator from the lean flown, which holds the wind.
            a = (0.0, 0.0)
        ref = self._ref
        if ref is None:
            ref = WindReference()
        else:
            ref = wind_reference_step(
                ref, now_s - self._ref_t_s, p.autopilot, math.hypot(a[0], a[1])
            )
        self._ref, self._ref_t_s = ref, now_s
        ln, le = upwind_offset_ne_m(a, self._lift_yaw_rad, p.lift_upwind_s2, p.max_lift_upwind_m)
        cn, ce = _clip_length(
            p.lateral_gain_1_s * (st[0] + ln - pos[0]),
            p.lateral_gain_1_s * (st[1] + le - pos[1]),
            p.max_lateral_m_s,
        )
        vn, ve = _clip_length(
            cn + ref.vel_s * a[0] - p.lift_damping * (vel[0] - self._vel_bias_ne_m_s[0]),
            ce + ref.vel_s * a[1] - p.lift_damping * (vel[1] - self._vel_bias_ne_m_s[1]),
            p.max_speed_m_s,
        )
        an, ae = _clip_length(ref.accel * a[0], ref.accel * a[1], p.max_accel_m_s2)
        vd = _clip(p.vertical_gain_1_s * err_d, p.climb_m_s)
        return CycleOutput(setpoint=CycleSetpoint((vn, ve, vd), self._lift_yaw_rad, (an, ae, 0.0)))

    def _lean(
        self, now_s: float, pos: Vec3, vel: Vec3, hover_ne: tuple[float, float], err_d: float
    ) -> CycleSetpoint:
        """The attitude lift-off's setpoint: the hover's lean against the wind with a PID on
        the position held (the start, upwind across the line as ``upwind_offset_ne_m``), and
        the climb."""
        p = self.params
        st = self._lift_start
        assert st is not None
        # The held point moves upwind across the line as the robot rises, along the leaning
        # body's up axis (tan of the lean per metre risen, so the wire stays on the slot's
        # centre line), flattening smoothly into at most ``max_lean_upwind_m`` (tanh); its
        # velocity is fed forward.
        rise_m = max(st[2] - pos[2], 0.0)
        axis_n, axis_e = upwind_offset_ne_m(hover_ne, self._lift_yaw_rad, 1.0 / GRAVITY_M_S2, 1.0)
        slope = math.hypot(axis_n, axis_e)  # tan of the lean across the line
        m = p.max_lean_upwind_m
        ln = le = tn = te = 0.0
        if slope > 0.0 and m > 0.0:
            x = rise_m * slope / m
            k_off = m * math.tanh(x) / slope  # metres upwind per unit of (axis_n, axis_e)
            k_vel = max(-vel[2], 0.0) / math.cosh(x) ** 2
            ln, le = k_off * axis_n, k_off * axis_e
            tn, te = k_vel * axis_n, k_vel * axis_e
        en, ee = st[0] + ln - pos[0], st[1] + le - pos[1]
        dt_s = 0.0 if math.isnan(self._lean_t_s) else min(max(now_s - self._lean_t_s, 0.0), 0.2)
        self._lean_t_s = now_s
        lim = p.max_accel_m_s2
        if self._released:
            i_n, i_e = self._lean_i_ne
            self._lean_i_ne = _clip_length(
                i_n + p.lean_int_gain_1_s3 * en * dt_s, i_e + p.lean_int_gain_1_s3 * ee * dt_s, lim
            )
            bn, be = self._vel_bias_ne_m_s
            cn, ce = _clip_length(
                p.lean_pos_gain_1_s2 * en
                - p.lean_vel_gain_1_s * (vel[0] - bn - tn)
                + self._lean_i_ne[0],
                p.lean_pos_gain_1_s2 * ee
                - p.lean_vel_gain_1_s * (vel[1] - be - te)
                + self._lean_i_ne[1],
                lim,
            )
        else:
            cn = ce = 0.0  # held by the wire: the hover's lean alone
        # The thrust also accelerates the robot up as it lets go (the autopilot's height
        # controller has wound up while the wire held it): the same lean would push sideways
        # by as much more, so the lean is taken against the thrust's measured vertical part.
        if math.isnan(self._lean_vd) or dt_s <= 0.0:
            up_m_s2 = self._lean_up_m_s2
        else:
            raw = -(vel[2] - self._lean_vd) / dt_s
            k = 1.0 - math.exp(-dt_s / p.lean_accel_filter_s)
            up_m_s2 = self._lean_up_m_s2 + k * (raw - self._lean_up_m_s2)
        self._lean_vd, self._lean_up_m_s2 = vel[2], up_m_s2
        scale = GRAVITY_M_S2 / max(GRAVITY_M_S2 + up_m_s2, 0.5 * GRAVITY_M_S2)
        lean = lean_angles_rad(
            ((hover_ne[0] + cn) * scale, (hover_ne[1] + ce) * scale), self._lift_yaw_rad
        )
        vd = _clip(p.vertical_gain_1_s * err_d, p.climb_m_s)
        return CycleSetpoint((0.0, 0.0, vd), self._lift_yaw_rad, lean_rp_rad=lean)

    # --- bookkeeping --------------------------------------------------------------------------

    def _result(
        self, s: PlannedLanding | PlannedWalk | PlannedLiftOff, name: str, v: float, goal: float
    ) -> None:
        self.results.append(LegResult(s.key, s.label, name, v, goal))

    def _event(self, now_s: float, name: str, detail: str) -> None:
        self.events.append(Event(now_s, name, detail))

    def _set(self, now_s: float, phase: CyclePhase, detail: str) -> None:
        self.phase = phase
        self.pause.new_phase(now_s)
        self._event(now_s, "phase", f"{phase}: {detail}")

    def _where(self) -> str:
        s = self.step
        return str(self.phase) if s is None else f"{self.phase} of {s.key} {s.label}"

    def _brake_yaw_rad(self) -> float:
        """A brake's yaw: the landing's heading, the lift-off's held one, else the vehicle's."""
        s = self.step
        if self.phase == CyclePhase.LAND and isinstance(s, PlannedLanding):
            return s.heading_rad
        if self.phase == CyclePhase.LIFT_OFF and self._lift_start is not None:
            return self._lift_yaw_rad
        return self._yaw_rad

    def _next(self, now_s: float) -> None:
        self.index += 1
        self._enter(now_s)

    def _enter(self, now_s: float) -> None:
        s = self.step
        self._touched = self._disarm_sent = self._armed_sent = self._drift_done = False
        self._lift_start, self._drift_m, self._ref = None, 0.0, None
        self._lean_i_ne, self._lean_t_s, self._released = (0.0, 0.0), math.nan, False
        self._lean_vd, self._lean_up_m_s2 = math.nan, 0.0
        self._still_since_s, self._still_vel_sum, self._still_n = math.nan, (0.0, 0.0), 0
        self._vel_bias_ne_m_s = (0.0, 0.0)
        self._last_vel, self._hover_t_s = None, math.nan
        self._at_m, self._walk_cmd, self._held_d_m = math.nan, math.nan, math.nan
        self._resumed_walk = False
        if s is None:
            self._set(now_s, CyclePhase.DONE, "work cycle complete")
        elif isinstance(s, PlannedFlight):
            self._set(now_s, CyclePhase.FLY, f"{s.key} {s.label}: {s.kind}")
        elif isinstance(s, PlannedLanding):
            self._set(now_s, CyclePhase.LAND, f"{s.key} {s.label}")
        elif isinstance(s, PlannedWalk):
            self._set(now_s, CyclePhase.WALK, f"{s.key} {s.label}")
        else:
            self._set(now_s, CyclePhase.LIFT_OFF, f"{s.key} {s.label}")
