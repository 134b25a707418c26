"""Fixed-step coupling of the airframe, the wind and the autopilot (pure: no I/O, no clock).

The server owns one ``Simulation`` and advances it by whole physics steps; tests and the
benchmark drive the same object directly, so what they measure is what the server flies.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from sitl.autopilot import Autopilot, AutopilotParams
from sitl.dynamics import (
    ZERO3,
    ZERO_ROTORS,
    RigidBodyState,
    VehicleParams,
    resting_state,
    step,
    total_thrust_n,
)
from sitl.line import NO_CONTACT, Contact, LineModel
from sitl.wheels import DEFAULT_DEADMAN_S, WheelController
from sitl.wind import Wind

#: MAV_SEVERITY_CRITICAL, the severity of a collision's STATUSTEXT.
SEVERITY_CRITICAL = 2
#: MAV_SEVERITY_WARNING, the severity of the wheels' deadman STATUSTEXT.
SEVERITY_WARNING = 4


@dataclass(frozen=True)
class SimConfig:
    """What a simulation run starts from.

    Parameters
    ----------
    rate_hz : float
        Physics (and inner-loop) rate; ArduCopter's main loop runs at 400 Hz.
    start_ned_m : tuple of float
        Start position; the robot stands on the ground (down = 0) below north, east.
    start_yaw_rad : float
        Initial heading.
    wind : Wind
        Steady wind and Dryden gusts (``sitl.wind``).
    line : LineModel or None
        The conductors and towers (``fplir-sitl --conductors``): the robot can land, hang and
        walk on the conductors, and touching them anywhere else (or a tower) is a collision.
    walk_deadman_s : float
        The walking motor's deadman (``sitl.wheels``; ``fplir-sitl --walk-deadman-s``): a
        nonzero wheel command not refreshed for this long (s) falls to 0; inf: never.
    """

    rate_hz: float = 400.0
    start_ned_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    start_yaw_rad: float = 0.0
    wind: Wind = field(default_factory=Wind)
    vehicle: VehicleParams = field(default_factory=VehicleParams)
    autopilot: AutopilotParams = field(default_factory=AutopilotParams)
    line: LineModel | None = None
    walk_deadman_s: float = DEFAULT_DEADMAN_S


class Simulation:
    """Airframe state + autopilot, stepped at ``rate_hz`` on simulated time.

    ``time_s`` is ``steps * dt_s`` (an integer count, so it never drifts) and is the only clock
    the vehicle knows; MAVLink time fields are derived from it.
    """

    def __init__(self, config: SimConfig) -> None:
        if not config.rate_hz >= 250.0:
            raise ValueError(f"physics rate must be at least 250 Hz, got {config.rate_hz}")
        self.config = config
        self.dt_s = 1.0 / config.rate_hz
        self.steps = 0
        self.wind = config.wind
        n, e, _ = config.start_ned_m
        self.state: RigidBodyState = resting_state(n, e, config.start_yaw_rad)
        self.autopilot = Autopilot(config.vehicle, config.autopilot)
        # Home where the robot stands at boot (ArduCopter's first fix), until it arms.
        self.autopilot.home_ned_m = self.state.pos_ned_m
        self.autopilot.update(self.state, 0.0, self.dt_s)
        #: The walking motor's controller: the wheel command and its deadman (RC_OVERRIDE_TIME).
        self.wheels = WheelController(config.walk_deadman_s)
        #: The line's contact in the last step.
        self.contact: Contact = NO_CONTACT
        #: The first collision (``collision with A1 at ...``), or "": the vehicle then stops.
        self.collision = ""
        self._statustexts: list[tuple[int, str]] = []

    @property
    def time_s(self) -> float:
        """Simulated time since boot, s."""
        return self.steps * self.dt_s

    @property
    def walk_cmd(self) -> float:
        """The wheel command in force, in [-1, 1] of the line's max walking speed (0 after the
        deadman braked the wheels)."""
        return self.wheels.cmd

    def command_walk(self, cmd: float) -> None:
        """A wheel command (an RC override's pulse, ``walk_cmd_from_pwm``, or
        MAV_CMD_DO_SET_ACTUATOR param1) received now: in force from the next step, held while
        it is refreshed within the wheels' deadman (``walk_deadman_s``, or RC_OVERRIDE_TIME as
        PARAM_SET changed it)."""
        self.wheels.command(cmd, self.time_s)

    def step(self) -> None:
        """Advance one physics step: control from the current state, then integrate."""
        t = self.steps * self.dt_s
        if self.collision:
            self.steps += 1
            return
        cmd = self.autopilot.update(self.state, t, self.dt_s)
        braked = self.wheels.update(t)
        if braked:
            self._statustexts.append((SEVERITY_WARNING, braked))
        line = self.config.line
        external = None
        if line is not None:
            thrust_n = total_thrust_n(self.config.vehicle, self.state.rotor_rpm)
            self.contact = line.contact(self.state, thrust_n, self.wheels.cmd)
            if self.contact.collision:
                self._stop(self.contact.collision, self.contact.collision_detail)
                self.steps += 1
                return
            if self.contact.on_line:
                c = self.contact
                external = (c.force_ned_n, c.torque_frd_nm, c.supported)
        self.state = step(
            self.config.vehicle, self.state, cmd, self.wind.at(t), self.dt_s, external
        )
        self.steps += 1

    def _stop(self, text: str, detail: str) -> None:
        """A collision: report it, cut the motors and freeze the wreck where it hit."""
        self.collision = text
        self._statustexts.append((SEVERITY_CRITICAL, text))
        if detail:
            self._statustexts.append((SEVERITY_CRITICAL, detail))
        self.autopilot.disarm(self.time_s, force=True)
        self.state = RigidBodyState(
            pos_ned_m=self.state.pos_ned_m,
            vel_ned_m_s=ZERO3,
            quat_wxyz=self.state.quat_wxyz,
            rate_frd_rad_s=ZERO3,
            rotor_rpm=ZERO_ROTORS,
            on_ground=False,
        )

    def pop_statustexts(self) -> list[tuple[int, str]]:
        """(severity, text) lines of the autopilot and of collisions since the last call."""
        out = self.autopilot.pop_statustexts() + self._statustexts
        self._statustexts = []
        return out

    def run_for(self, duration_s: float) -> None:
        """Advance by ``duration_s`` (rounded to whole steps)."""
        for _ in range(round(duration_s / self.dt_s)):
            self.step()
