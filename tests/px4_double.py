"""The mode rules of a PX4 multicopter, as the service meets them over MAVLink (pure: time is an
argument, no socket, no clock).

This is a test double, not PX4 (no PX4 SITL runs on this machine): it models the rules PX4
documents for an offboard companion and its commander applies, and ``docs/architecture.md``
("PX4 behaviours checked only against the double") lists them. A point vehicle moves by simple
first-order rules; what matters here is which mode it is in, whether it is armed, on the
ground or in the air, and what it answers:

- **On the ground, disarmed** at the start (home at the local origin, ``home_alt_msl_m``
  AMSL); landed_state ON_GROUND until it leaves the ground.
- **Arming** (MAV_CMD_COMPONENT_ARM_DISARM) is accepted in the modes PX4 lets a multicopter
  arm in (``ARMABLE``), in OFFBOARD only with a live setpoint stream, and DENIED in the modes
  that prevent arming (AUTO_LAND, AUTO_RTL).
- **MAV_CMD_NAV_TAKEOFF** switches to Takeoff (AUTO_TAKEOFF). Its param7 is an altitude AMSL,
  as PX4 reads it; NaN takes ``MIS_TAKEOFF_ALT`` above home, and a target below
  ``MIS_TAKEOFF_ALT`` above home is raised to it ("Using minimum takeoff altitude"). Armed,
  it climbs at ``MPC_TKO_SPEED`` (landed_state TAKEOFF) and, within ``TAKEOFF_ACCEPT_M`` of
  the target, switches to Hold (AUTO_LOITER), landed_state IN_AIR.
- **OFFBOARD** is refused (TEMPORARILY_REJECTED, the mode unchanged, as PX4's commander answers
  a mode switch it denies) unless setpoints arrive as a stream: at least 2 Hz (no gap longer
  than ``STREAM_GAP_S``) for at least ``STREAM_LEAD_S`` (PX4 ≥ 1.14: "for more than a
  second"). In OFFBOARD the vehicle follows the setpoints' velocity (and position, when given).
- **Offboard loss**: in OFFBOARD, no setpoint for ``COM_OF_LOSS_T`` (1 s, PX4's default) is a
  failsafe to ``offboard_loss_mode``, Hold by default (``COM_OBL_RC_ACT`` = 5). PX4's own
  default (0, Position mode) needs a pilot's sticks; a companion-flown FPLIR sets 5, and the
  double models that choice (``docs/architecture.md``).
- **Hold** holds the position where it was entered; **Land** descends at ``MPC_LAND_SPEED`` and
  disarms on touchdown (PX4 waits ``COM_DISARM_LAND``; the double disarms at once).
- **Home** moves to where it arms, as PX4's does; HOME_POSITION reports it (its local position
  and its altitude AMSL, ``home_alt_msl_m`` being the local origin's).
- **The line** (``conductors``): the point vehicle is the robot's CG, its wheels
  ``WHEEL_OFFSET_M`` above it. Descending with the wheels within ``GROOVE_HALF_WIDTH_M``
  (horizontally) of a conductor, the wheels come to rest on it: the vehicle is then on the
  ground as far as its rules go (ON_GROUND, disarm, arm, the Takeoff mode's climb off it).
  Disarmed on a conductor it walks at ``walk_speed_m_s`` times the last MAV_CMD_DO_SET_ACTUATOR
  param1 along the wire, braked when that command is older than ``walk_deadman_s`` (the robot's
  motor controller's deadman, as ``docs/deploy.md`` asks of it).

Not modelled: pre-flight checks, auto-disarm on the ground (``COM_DISARM_PRFLT``), RC, the
land detector's delays, attitude, wind, the line's forces (a robot hanging on a wire is held
there, level), collisions.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from fplir_companion.guidance.conductors import Conductor, arc_length_at, point_along
from fplir_companion.mavlink import constants as c
from fplir_companion.mavlink.flavour import PX4
from fplir_companion.mission.wheels import WALK_DEADMAN_S

Vec3 = tuple[float, float, float]

#: Modes a PX4 multicopter arms in (OFFBOARD too, with a live stream: see ``arm``).
ARMABLE = frozenset(
    {
        "MANUAL",
        "STABILIZED",
        "ALTCTL",
        "POSCTL",
        "ACRO",
        "AUTO_LOITER",
        "AUTO_TAKEOFF",
        "AUTO_MISSION",
    }
)
#: A setpoint stream of at least 2 Hz: no longer gap than this between two setpoints (s).
STREAM_GAP_S = 0.5
#: The stream must have run this long before OFFBOARD (or arming in it) is accepted (s).
STREAM_LEAD_S = 1.0
#: Take-off done within this of its target height (m); then Hold.
TAKEOFF_ACCEPT_M = 0.05
#: Gain pulling the vehicle onto a held or commanded position (1/s).
POSITION_GAIN_1_S = 1.0
#: Height above which the vehicle has left the ground (m).
GROUND_M = 0.05
#: The wheels' contact point above the CG (m), as the FPLIR's.
WHEEL_OFFSET_M = 0.35
#: The wheels' groove catches a wire within this of its centre, horizontally (m).
GROOVE_HALF_WIDTH_M = 0.06


@dataclass(frozen=True, slots=True)
class Answer:
    """A COMMAND_ACK result and why (for the double's log and the tests)."""

    result: int
    why: str = ""


@dataclass
class Px4Double:
    """One PX4 multicopter's mode rules and a point vehicle (see module doc).

    Feed it the companion's messages with their (vehicle) times, call ``step`` to advance it,
    read ``custom_mode``, ``armed``, ``landed_state``, ``pos_ned_m`` and ``vel_ned_m_s``.
    """

    home_alt_msl_m: float = 488.0
    mis_takeoff_alt_m: float = 2.5  # MIS_TAKEOFF_ALT (m above home)
    takeoff_speed_m_s: float = 1.5  # MPC_TKO_SPEED
    land_speed_m_s: float = 0.7  # MPC_LAND_SPEED
    max_speed_m_s: float = 5.0
    com_of_loss_t_s: float = 1.0  # COM_OF_LOSS_T
    offboard_loss_mode: str = "AUTO_LOITER"  # COM_OBL_RC_ACT = 5 (Hold)
    mode: str = "POSCTL"
    armed: bool = False
    #: Conductors the robot can land on and walk (see module doc).
    conductors: tuple[Conductor, ...] = ()
    walk_speed_m_s: float = 0.5
    walk_deadman_s: float = WALK_DEADMAN_S
    #: Home, local NED: where it last armed (the local origin until then).
    home_ned_m: Vec3 = (0.0, 0.0, 0.0)
    pos_ned_m: Vec3 = (0.0, 0.0, 0.0)
    vel_ned_m_s: Vec3 = (0.0, 0.0, 0.0)
    yaw_rad: float = 0.0
    t_s: float = 0.0
    #: What happened, in order: (time s, text), for the tests and the double's log.
    log: list[tuple[float, str]] = field(default_factory=list)
    _takeoff_height_m: float | None = None
    _hold_ned_m: Vec3 | None = None
    _stream_since_s: float | None = None
    _last_setpoint_s: float | None = None
    _sp_vel_ned_m_s: Vec3 = (0.0, 0.0, 0.0)
    _sp_pos_ned_m: Vec3 | None = None
    _walk_cmd: float = 0.0
    _walk_cmd_s: float = -math.inf
    #: (conductor, arc length of the wheels, m) while resting on a conductor.
    _on_wire: tuple[Conductor, float] | None = None

    # --- what it reports -----------------------------------------------------------------------

    @property
    def custom_mode(self) -> int:
        """HEARTBEAT custom_mode: main mode in byte 2, sub mode in byte 3 (px4_custom_mode)."""
        return PX4.custom_mode(self.mode)

    @property
    def height_m(self) -> float:
        """Height above the local origin (m, up)."""
        return -self.pos_ned_m[2]

    @property
    def home_alt_msl(self) -> float:
        """Home's altitude AMSL (m): HOME_POSITION's."""
        return self.home_alt_msl_m - self.home_ned_m[2]

    @property
    def on_wire(self) -> str | None:
        """The conductor the robot rests on, or None."""
        return None if self._on_wire is None else self._on_wire[0].name

    def _resting(self) -> bool:
        """On the ground or on a conductor."""
        return self.height_m <= GROUND_M or self._on_wire is not None

    @property
    def landed_state(self) -> int:
        """EXTENDED_SYS_STATE landed_state as PX4 sends it: ON_GROUND when landed, TAKEOFF or
        LANDING while its take-off or landing runs, IN_AIR otherwise."""
        if self._resting() and not (self.armed and self._climbing()):
            return c.MAV_LANDED_STATE_ON_GROUND
        if self.mode == "AUTO_TAKEOFF" and self.armed:
            return c.MAV_LANDED_STATE_TAKEOFF
        if self.mode == "AUTO_LAND":
            return c.MAV_LANDED_STATE_LANDING
        return c.MAV_LANDED_STATE_IN_AIR

    def stream_live(self, now_s: float) -> bool:
        """Whether setpoints arrive as PX4 requires before OFFBOARD: at least 2 Hz, for at least
        ``STREAM_LEAD_S``."""
        if self._stream_since_s is None or self._last_setpoint_s is None:
            return False
        if now_s - self._last_setpoint_s > STREAM_GAP_S:
            return False
        return now_s - self._stream_since_s >= STREAM_LEAD_S

    # --- what the companion sends ----------------------------------------------------------------

    def on_setpoint(self, now_s: float, vel_ned_m_s: Vec3, pos_ned_m: Vec3 | None = None) -> None:
        """A SET_POSITION_TARGET_LOCAL_NED (its velocity; its position when not ignored)."""
        self.step(now_s)
        last = self._last_setpoint_s
        if self._stream_since_s is None or last is None or now_s - last > STREAM_GAP_S:
            self._stream_since_s = now_s
        self._last_setpoint_s = now_s
        self._sp_vel_ned_m_s = vel_ned_m_s
        self._sp_pos_ned_m = pos_ned_m

    def set_mode(self, now_s: float, mode: str) -> Answer:
        """MAV_CMD_DO_SET_MODE for a PX4 mode name (see ``mode_of_params``)."""
        self.step(now_s)
        if mode == "OFFBOARD" and not self.stream_live(now_s):
            return self._refuse(now_s, f"OFFBOARD refused: no setpoint stream ({mode})")
        if mode == "AUTO_TAKEOFF":
            self._start_takeoff(now_s, math.nan)
            return Answer(c.MAV_RESULT_ACCEPTED)
        self._enter(now_s, mode)
        return Answer(c.MAV_RESULT_ACCEPTED)

    def arm(self, now_s: float, arm: bool) -> Answer:
        """MAV_CMD_COMPONENT_ARM_DISARM."""
        self.step(now_s)
        if not arm:
            self.armed = False
            self.log.append((now_s, "disarmed"))
            return Answer(c.MAV_RESULT_ACCEPTED)
        if self.armed:
            return Answer(c.MAV_RESULT_ACCEPTED)
        if self.mode == "OFFBOARD":
            if not self.stream_live(now_s):
                return self._refuse(now_s, "arming refused: OFFBOARD without a setpoint stream")
        elif self.mode not in ARMABLE:
            return Answer(c.MAV_RESULT_DENIED, f"arming refused in {self.mode}")
        self.armed = True
        self._hold_ned_m = self.pos_ned_m
        self.home_ned_m = self.pos_ned_m
        self.log.append((now_s, f"armed in {self.mode}"))
        return Answer(c.MAV_RESULT_ACCEPTED)

    def set_actuator(self, now_s: float, value: float) -> Answer:
        """MAV_CMD_DO_SET_ACTUATOR param1: the walking motor's command in [-1, 1]."""
        self.step(now_s)
        if not (math.isfinite(value) and -1.0 <= value <= 1.0):
            return Answer(c.MAV_RESULT_DENIED, f"actuator value {value!r} outside [-1, 1]")
        self._walk_cmd, self._walk_cmd_s = value, now_s
        return Answer(c.MAV_RESULT_ACCEPTED)

    def takeoff(self, now_s: float, alt_msl_m: float) -> Answer:
        """MAV_CMD_NAV_TAKEOFF with param7 ``alt_msl_m`` (AMSL; NaN: MIS_TAKEOFF_ALT)."""
        self.step(now_s)
        self._start_takeoff(now_s, alt_msl_m)
        return Answer(c.MAV_RESULT_ACCEPTED)

    # --- time ----------------------------------------------------------------------------------

    def step(self, now_s: float) -> None:
        """Advance the vehicle and the mode rules to ``now_s`` (never backwards)."""
        if now_s <= self.t_s:
            return
        # The loss rule at its own deadline, not at the time of this call.
        if self.mode == "OFFBOARD" and self._last_setpoint_s is not None:
            lost_at = self._last_setpoint_s + self.com_of_loss_t_s
            if lost_at < now_s:
                self._move_to(max(lost_at, self.t_s))
                self.log.append((self.t_s, f"offboard lost: failsafe to {self.offboard_loss_mode}"))
                self._enter(self.t_s, self.offboard_loss_mode)
        self._move_to(now_s)

    # --- internals -----------------------------------------------------------------------------

    def _refuse(self, now_s: float, why: str) -> Answer:
        self.log.append((now_s, why))
        return Answer(c.MAV_RESULT_TEMPORARILY_REJECTED, why)

    def _enter(self, now_s: float, mode: str) -> None:
        if mode != self.mode:
            self.log.append((now_s, f"mode {self.mode} -> {mode}"))
        self.mode = mode
        self._hold_ned_m = self.pos_ned_m
        if mode != "AUTO_TAKEOFF":
            self._takeoff_height_m = None

    def _start_takeoff(self, now_s: float, alt_msl_m: float) -> None:
        # Heights above the local origin; MIS_TAKEOFF_ALT is above home.
        home_h = -self.home_ned_m[2]
        if math.isfinite(alt_msl_m):
            height_m = alt_msl_m - self.home_alt_msl_m
        else:
            height_m = home_h + self.mis_takeoff_alt_m
        if height_m - home_h < self.mis_takeoff_alt_m:
            self.log.append((now_s, f"using minimum takeoff altitude {self.mis_takeoff_alt_m:g} m"))
            height_m = home_h + self.mis_takeoff_alt_m
        self._enter(now_s, "AUTO_TAKEOFF")
        self._takeoff_height_m = height_m

    def _climbing(self) -> bool:
        if self.mode == "AUTO_TAKEOFF":
            return True
        return self.mode == "OFFBOARD" and self._sp_vel_ned_m_s[2] < 0.0

    def _transitions(self, now_s: float) -> None:
        target = self._takeoff_height_m
        taking_off = self.mode == "AUTO_TAKEOFF" and target is not None and self.armed
        if taking_off and target is not None and abs(target - self.height_m) <= TAKEOFF_ACCEPT_M:
            self.log.append((now_s, f"take-off done at {self.height_m:.2f} m"))
            self._enter(now_s, "AUTO_LOITER")
        if self.mode == "AUTO_LAND" and self.armed and self.height_m <= 0.0:  # touchdown
            self.log.append((now_s, "landed: disarmed"))
            self.armed = False

    def _velocity(self, now_s: float) -> Vec3:
        if not self.armed:
            return self._walk_velocity(now_s)
        p = self.pos_ned_m
        if self.mode == "AUTO_TAKEOFF" and self._takeoff_height_m is not None:
            err = self._takeoff_height_m - self.height_m
            up = math.copysign(min(self.takeoff_speed_m_s, abs(err) / 0.2), err)
            return (0.0, 0.0, -up)
        if self.mode == "AUTO_LAND":
            return (0.0, 0.0, self.land_speed_m_s)
        if self.mode == "OFFBOARD":
            v = self._sp_vel_ned_m_s
            q = self._sp_pos_ned_m
            if q is not None:
                k = POSITION_GAIN_1_S
                v = (v[0] + k * (q[0] - p[0]), v[1] + k * (q[1] - p[1]), v[2] + k * (q[2] - p[2]))
            return _clip(v, self.max_speed_m_s)
        hold = self._hold_ned_m if self._hold_ned_m is not None else p
        if self._resting() and hold[2] >= p[2] - GROUND_M:
            return (0.0, 0.0, 0.0)  # held on the ground (or the wire): stays there
        return _clip(
            (
                POSITION_GAIN_1_S * (hold[0] - p[0]),
                POSITION_GAIN_1_S * (hold[1] - p[1]),
                POSITION_GAIN_1_S * (hold[2] - p[2]),
            ),
            self.max_speed_m_s,
        )

    def _walk_velocity(self, now_s: float) -> Vec3:
        """Disarmed on a conductor: the wheels' speed along it (0 past the deadman)."""
        if self._on_wire is None or now_s - self._walk_cmd_s > self.walk_deadman_s:
            return (0.0, 0.0, 0.0)
        wire, at_m = self._on_wire
        _, t = point_along(wire, min(max(at_m, 0.0), wire.length_m))
        v = self._walk_cmd * self.walk_speed_m_s
        return (t[0] * v, t[1] * v, t[2] * v)

    def _support_d_m(self, p: Vec3) -> float:
        """Where the CG at ``p`` comes to rest going down (local down, m): the ground, or
        ``WHEEL_OFFSET_M`` below a conductor whose wire passes within the groove of the wheels
        (and not above them); it then rests on that conductor (``_on_wire``)."""
        wheel = (p[0], p[1], p[2] - WHEEL_OFFSET_M)
        guess = None if self._on_wire is None else self._on_wire[1]
        for wire in self.conductors:
            if guess is None or self._on_wire is None or self._on_wire[0] is not wire:
                guess_m = 0.5 * wire.length_m
            else:
                guess_m = guess
            at_m = arc_length_at(wire, wheel, guess_m, steps=6)
            if not 0.0 <= at_m <= wire.length_m:
                continue
            q, _ = point_along(wire, at_m)
            if math.hypot(wheel[0] - q[0], wheel[1] - q[1]) > GROOVE_HALF_WIDTH_M:
                continue
            if q[2] - 0.005 <= wheel[2] <= q[2] + 0.5:  # touching, not above
                self._on_wire = (wire, at_m)
                return q[2] + WHEEL_OFFSET_M
        self._on_wire = None
        return 0.0

    def _move_to(self, t_end_s: float) -> None:
        # Small sub-steps: the first-order pulls are exact enough for a double at 20 ms.
        dt_s = t_end_s - self.t_s
        if dt_s <= 0.0:
            return
        n = max(1, math.ceil(dt_s / 0.02))
        h = dt_s / n
        t0 = self.t_s
        for k in range(n):
            v = self._velocity(t0 + k * h)
            x, y, z = (pi + vi * h for pi, vi in zip(self.pos_ned_m, v, strict=True))
            support_d = self._support_d_m((x, y, z))
            if self._on_wire is not None and not self.armed:
                z = support_d  # walking: the CG follows the wire under its wheels
                v = (v[0], v[1], v[2])
            elif z > support_d:  # the ground, or the wire under the wheels
                z = support_d
                v = (v[0], v[1], 0.0) if self.armed else (0.0, 0.0, 0.0)
            self.pos_ned_m = (x, y, z)
            self.vel_ned_m_s = v
            self.t_s = t0 + (k + 1) * h
            self._transitions(self.t_s)
        self.t_s = t_end_s


def mode_of_params(param2: float, param3: float) -> str | None:
    """The PX4 mode name MAV_CMD_DO_SET_MODE asks for (main mode in param2, sub mode in param3),
    or ``None`` for one the flavour does not know."""
    if not (math.isfinite(param2) and math.isfinite(param3)):
        return None
    main, sub = int(param2), int(param3)
    name = PX4.mode_name((main << 16) | (sub << 24))
    return None if name.startswith("MODE(") else name


def _clip(v: Vec3, limit: float) -> Vec3:
    n = math.sqrt(v[0] ** 2 + v[1] ** 2 + v[2] ** 2)
    if n <= limit or n == 0.0:
        return v
    k = limit / n
    return (v[0] * k, v[1] * k, v[2] * k)
