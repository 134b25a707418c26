"""Vehicle time between positions, and the phase deadlines measured on it (pure: every time is
an argument).

The vehicle's clock is LOCAL_POSITION_NED's ``time_boot_ms``. Between two positions, or when
none comes at all (a link that is cut), the vehicle time is the last position's plus the
service's own (monotonic, unscaled) time since it arrived: the same measure as the
stale-telemetry rule (``mission.stale``), exact on the robot, where both clocks run at the
same rate. So a deadline expires whether positions arrive or not.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(slots=True)
class VehicleClock:
    """The vehicle time of the latest position and the service time it arrived at (s)."""

    t_s: float = math.nan
    rx_s: float = math.nan

    def position(self, t_s: float, rx_s: float) -> None:
        """A position of vehicle time ``t_s`` arrived at service time ``rx_s``."""
        self.t_s, self.rx_s = t_s, rx_s

    def now_s(self, service_s: float) -> float:
        """The vehicle time at service time ``service_s`` (NaN before the first position)."""
        return self.t_s + max(service_s - self.rx_s, 0.0)


@dataclass(slots=True)
class PhaseDeadline:
    """A phase's vehicle-time bound, started at the phase's first vehicle time seen.

    ``key`` names the phase it belongs to (the step's index and phase): a new key restarts it.
    """

    key: object = None
    deadline_s: float = math.inf

    def expired(self, key: object, vehicle_s: float, budget_s: float) -> bool:
        """Whether the phase ``key`` has run past ``budget_s`` at vehicle time ``vehicle_s``
        (its first call for a phase starts the bound; NaN, no vehicle time yet, never has)."""
        if math.isnan(vehicle_s):
            return False
        if key != self.key:
            self.key, self.deadline_s = key, vehicle_s + budget_s
            return False
        return vehicle_s > self.deadline_s
