"""The stale-telemetry rule, one for every phase (pure): positions are stale once none has
arrived for ``safety.telemetry_timeout_s``.

The age is the time since the last LOCAL_POSITION_NED *arrived*, on the service's own clock
(the caller's ``now_s``, monotonic, not scaled): without positions there is no vehicle time to
read (a link that is cut carries no ATTITUDE either), and on the robot the two clocks run at
the same rate, so the age is the last position's age in vehicle time too. In a SITL sped up
k times the rule fires after ``telemetry_timeout_s`` of wall time, k times that in vehicle
time: a test that checks the rule in vehicle time runs its SITL at 1x.

What stopping means is the phase's own (``MissionLogic`` brakes guidance; the work cycle's line
phases stop descending, walking and climbing); when it applies is decided here only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(slots=True)
class StaleWatch:
    """Whether positions are stale, and when that begins and ends (module doc).

    ``stale`` is set by ``check`` once the age passes ``timeout_s`` and cleared by ``fresh``.
    Before the first position the age is infinite: positions that never came are stale.
    """

    timeout_s: float
    last_rx_s: float | None = None
    stale: bool = False

    def fresh(self, now_s: float) -> bool:
        """A position arrived at ``now_s``; whether it ends a stale period."""
        self.last_rx_s = now_s
        ended, self.stale = self.stale, False
        return ended

    def age_s(self, now_s: float) -> float:
        """Time since the last position arrived (s; inf before the first)."""
        return math.inf if self.last_rx_s is None else now_s - self.last_rx_s

    def check(self, now_s: float) -> bool:
        """Whether positions are stale at ``now_s``; the first True of a stale period is when
        ``stale`` turns True (compare it before the call to see the transition)."""
        if self.age_s(now_s) > self.timeout_s:
            self.stale = True
        return self.stale
