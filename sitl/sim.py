"""Fixed-step coupling of the airframe, the wind and the autopilot (pure: no I/O, no clock).

The server owns one ``Simulation`` and advances it by whole physics steps; tests and the
benchmark drive the same object directly, so what they measure is what the server flies.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from sitl.autopilot import Autopilot, AutopilotParams
from sitl.dynamics import RigidBodyState, VehicleParams, Wind, resting_state, step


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
        Steady wind and gusts.
    """

    rate_hz: float = 400.0
    start_ned_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    start_yaw_rad: float = 0.0
    wind: Wind = field(default_factory=Wind)
    vehicle: VehicleParams = field(default_factory=VehicleParams)
    autopilot: AutopilotParams = field(default_factory=AutopilotParams)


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
        self.autopilot.update(self.state, 0.0, self.dt_s)

    @property
    def time_s(self) -> float:
        """Simulated time since boot, s."""
        return self.steps * self.dt_s

    def step(self) -> None:
        """Advance one physics step: control from the current state, then integrate."""
        t = self.steps * self.dt_s
        cmd = self.autopilot.update(self.state, t, self.dt_s)
        self.state = step(self.config.vehicle, self.state, cmd, self.wind.at(t), self.dt_s)
        self.steps += 1

    def run_for(self, duration_s: float) -> None:
        """Advance by ``duration_s`` (rounded to whole steps)."""
        for _ in range(round(duration_s / self.dt_s)):
            self.step()
