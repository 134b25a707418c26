"""The work cycle's phases on the line: land, rest, walk, lift off (pure state machine).

A planned mission (``mission.plan``) is a sequence of steps. The flights (``PlannedFlight``)
are paths the existing ``MissionLogic`` flies; everything between two flights is this module's:

``LAND`` → ``ON_LINE`` → (``WALK`` → ``ON_LINE``)* → ``LIFT_OFF`` → next flight, or ``DONE``.

- **LAND** (GUIDED velocity setpoints, from the hover point the flight ended at): the heading is
  the landing's (along the conductor); while the yaw error is above ``max_yaw_error_rad`` (3°)
  the robot holds and turns; then it descends vertically at ``descent_m_s`` (0.2 m/s; 0.1 m/s
  in the last ``slow_band_m``) with a lateral correction toward the point straight below which
  the wheels meet the line. Touchdown is the CG reaching the height at which the wheels (``wheel
  offset`` above the CG) touch the wire; the lateral and yaw errors are measured there.
  Landed is the autopilot's EXTENDED_SYS_STATE ON_GROUND (its land detector, fed by the
  line's support in the SITL), then the cycle disarms.
- **ON_LINE**: disarmed. The robot hangs on its wheels, which need no thrust; stopped rotors
  cannot throw the robot off the wire in a gust of their own wash or strike it while the body
  swings, a long walk costs no hover power, and ArduCopter disarms a landed copter by itself
  after DISARM_DELAY anyway: a cycle relying on idle rotors would break on the real autopilot.
  Lift-off re-arms, the same sequence as a take-off from the ground.
- **WALK**: the wheels driven at the leg's speed (``Command("walk", v / max_walk_speed_m_s)``,
  sent as MAV_CMD_DO_SET_ACTUATOR param1), slowing in the last ``walk_slow_m`` and braked
  (command 0) at ``to_m``; the position along the conductor is the wheel point's arc length,
  found by Newton steps on ``point_along``. The walk's ``to_m`` already stops short of the
  span's end and of towers (the mission file checks it).
- **LIFT_OFF**: arm, NAV_TAKEOFF to the lift-off's hover height (altitude above home): the
  autopilot climbs straight up holding its horizontal position. The drift is the largest
  horizontal distance from the start until the CG is ``min_clearance_m`` from the conductor;
  the phase ends at the hover height, and only then does the next flight (lateral motion)
  start.

Everything is a function of the decoded messages and the time: the caller (``service.runner``)
sends the setpoints and commands and publishes the events.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Literal

from fplir_companion.guidance.conductors import Conductor, point_along
from fplir_companion.guidance.vec import Vec3
from fplir_companion.mavlink.constants import MAV_LANDED_STATE_IN_AIR, MAV_LANDED_STATE_ON_GROUND
from fplir_companion.mission.logic import Event
from fplir_companion.mission.plan import (
    PlannedFlight,
    PlannedLanding,
    PlannedLiftOff,
    PlannedStep,
    PlannedWalk,
)


class CyclePhase(StrEnum):
    """Where the work cycle is (published as the state's ``phase`` between flights)."""

    FLY = "FLY"
    LAND = "LAND"
    ON_LINE = "ON_LINE"
    WALK = "WALK"
    LIFT_OFF = "LIFT_OFF"
    DONE = "DONE"
    FAILED = "FAILED"


CommandKind = Literal["arm", "disarm", "takeoff", "walk"]


@dataclass(frozen=True, slots=True)
class Command:
    """A command for the autopilot: ``takeoff`` takes the altitude above home (m), ``walk``
    the wheel command in [-1, 1] of the maximum walking speed."""

    kind: CommandKind
    value: float = 0.0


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
class CycleOutput:
    """What to send now: a velocity setpoint with its yaw (or None) and commands."""

    setpoint: tuple[Vec3, float] | None = None
    commands: tuple[Command, ...] = ()


def _wrap_pi(a: float) -> float:
    return math.atan2(math.sin(a), math.cos(a))


def _clip(x: float, lim: float) -> float:
    return lim if x > lim else -lim if x < -lim else x


@dataclass
class WorkCycle:
    """The steps of a planned mission, and the phases between its flights.

    The caller flies ``current_flight`` with ``MissionLogic`` while ``phase`` is FLY and then
    calls ``flight_done``; in the other phases it feeds ``on_state`` every position and sends
    what it answers. ``results`` collects the measurements of every landing, walk and lift-off.
    """

    steps: tuple[PlannedStep, ...]
    conductors: dict[str, Conductor]
    params: CycleParams = field(default_factory=CycleParams)
    phase: CyclePhase = CyclePhase.FLY
    index: int = 0
    results: list[LegResult] = field(default_factory=list)
    events: list[Event] = field(default_factory=list)
    failure: str = ""
    _touched: bool = False
    _disarm_sent: bool = False
    _at_m: float = math.nan
    _walk_cmd: float = math.nan
    _lift_start: Vec3 | None = None
    _drift_m: float = 0.0
    _drift_done: bool = False
    _armed_sent: bool = False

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

    def on_state(
        self,
        now_s: float,
        pos_ned_m: Vec3,
        yaw_rad: float,
        landed_state: int,
        armed: bool,
    ) -> CycleOutput:
        """One position of the vehicle (with its latest heading, landed state and arming)."""
        s = self.step
        if isinstance(s, PlannedLanding) and self.phase == CyclePhase.LAND:
            return self._land(now_s, s, pos_ned_m, yaw_rad, landed_state, armed)
        if self.phase == CyclePhase.ON_LINE:
            if not armed and landed_state == MAV_LANDED_STATE_ON_GROUND:
                self._next(now_s)
            return CycleOutput()
        if isinstance(s, PlannedWalk) and self.phase == CyclePhase.WALK:
            return self._walk(now_s, s, pos_ned_m)
        if isinstance(s, PlannedLiftOff) and self.phase == CyclePhase.LIFT_OFF:
            return self._lift(now_s, s, pos_ned_m, landed_state, armed)
        return CycleOutput()

    # --- phases -------------------------------------------------------------------------------

    def _land(
        self,
        now_s: float,
        s: PlannedLanding,
        pos: Vec3,
        yaw_rad: float,
        landed_state: int,
        armed: bool,
    ) -> CycleOutput:
        p = self.params
        touch_d = s.landing_ned_m[2] + p.wheel_offset_m
        yaw_err = _wrap_pi(yaw_rad - s.heading_rad)
        t = (math.cos(s.heading_rad), math.sin(s.heading_rad))
        dn, de = s.landing_ned_m[0] - pos[0], s.landing_ned_m[1] - pos[1]
        if not self._touched and pos[2] >= touch_d - 0.002:
            self._touched = True
            lateral_m = abs(-t[1] * dn + t[0] * de)
            along_m = abs(t[0] * dn + t[1] * de)
            self._result(s, "lateral_error_m", lateral_m, 0.05)
            self._result(s, "yaw_error_deg", abs(math.degrees(yaw_err)), 3.0)
            self._event(
                now_s,
                "touchdown",
                f"on {s.conductor} at {s.at_m:g} m: lateral {lateral_m * 100:.1f} cm, "
                f"along {along_m * 100:.1f} cm, yaw {math.degrees(yaw_err):+.2f} deg",
            )
        if landed_state == MAV_LANDED_STATE_ON_GROUND and self._touched:
            if not armed:
                self._set(now_s, CyclePhase.ON_LINE, f"on {s.conductor}: disarmed, on the wheels")
                return CycleOutput()
            if not self._disarm_sent:
                self._disarm_sent = True
                return CycleOutput(commands=(Command("disarm"),))
            return CycleOutput()
        vn = _clip(p.lateral_gain_1_s * dn, p.max_lateral_m_s)
        ve = _clip(p.lateral_gain_1_s * de, p.max_lateral_m_s)
        if abs(yaw_err) > p.max_yaw_error_rad and not self._touched:
            vd = 0.0
        elif touch_d - pos[2] > p.slow_band_m:
            vd = p.descent_m_s
        else:
            vd = p.slow_descent_m_s
        return CycleOutput(setpoint=((vn, ve, vd), s.heading_rad))

    def _walk(self, now_s: float, s: PlannedWalk, pos: Vec3) -> CycleOutput:
        p = self.params
        c = self.conductors[s.conductor]
        wheel = (pos[0], pos[1], pos[2] - p.wheel_offset_m)
        at = s.from_m if math.isnan(self._at_m) else self._at_m
        for _ in range(3):
            q, tq = point_along(c, min(max(at, 0.0), c.length_m))
            at += sum((wheel[k] - q[k]) * tq[k] for k in range(3))
        self._at_m = at
        togo = s.to_m - at
        sign = 1.0 if togo > 0.0 else -1.0
        if abs(togo) <= p.walk_stop_m or (sign > 0) != (s.to_m > s.from_m):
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
        self, now_s: float, s: PlannedLiftOff, pos: Vec3, landed_state: int, armed: bool
    ) -> CycleOutput:
        p = self.params
        if self._lift_start is None:
            self._lift_start = pos
        if not armed and not self._armed_sent:
            self._armed_sent = True
            return CycleOutput(commands=(Command("arm"), Command("takeoff", -s.to_ned_m[2])))
        st = self._lift_start
        if not self._drift_done:
            self._drift_m = max(self._drift_m, math.hypot(pos[0] - st[0], pos[1] - st[1]))
            if self.conductors[s.conductor].distance_m(pos) >= p.min_clearance_m:
                self._drift_done = True
                self._result(s, "lift_off_drift_m", self._drift_m, 0.05)
                self._event(
                    now_s, "lift_off", f"clear of {s.conductor}: drift {self._drift_m * 100:.1f} cm"
                )
        if (
            self._drift_done
            and landed_state == MAV_LANDED_STATE_IN_AIR
            and (abs(pos[2] - s.to_ned_m[2]) < 0.1)
        ):
            self._next(now_s)
        return CycleOutput()

    # --- bookkeeping --------------------------------------------------------------------------

    def _result(
        self, s: PlannedLanding | PlannedWalk | PlannedLiftOff, name: str, v: float, goal: float
    ) -> None:
        self.results.append(LegResult(s.key, s.label, name, v, goal))

    def _event(self, now_s: float, name: str, detail: str) -> None:
        self.events.append(Event(now_s, name, detail))

    def _set(self, now_s: float, phase: CyclePhase, detail: str) -> None:
        self.phase = phase
        self._event(now_s, "phase", f"{phase}: {detail}")

    def _next(self, now_s: float) -> None:
        self.index += 1
        self._enter(now_s)

    def _enter(self, now_s: float) -> None:
        s = self.step
        self._touched = self._disarm_sent = self._armed_sent = self._drift_done = False
        self._lift_start, self._drift_m = None, 0.0
        self._at_m, self._walk_cmd = math.nan, math.nan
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
