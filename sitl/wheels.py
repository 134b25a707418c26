"""The walking motor's controller in the simulator: the wheel command and its deadman (pure).

The robot's motor controller holds a nonzero wheel command only while it is refreshed
(``fplir_companion.mission.wheels.WALK_DEADMAN_S``): with no command for the deadman's time of
vehicle time it commands 0 (the wheels braked) by itself, and says so once. A new command after
that walks again. Time is an argument: ``sitl.sim`` gives the simulated time of the command and
of every physics step, so the rule is exact to one step; any physics that drives the wheels (the
built-in SITL's, the JSON physics under ArduCopter) can hold one of these.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from fplir_companion.mission.wheels import WALK_DEADMAN_S, deadman_text

#: The deadman the simulated motor controller has unless told otherwise (s): the service's
#: rule, imported, so the SITL and the service cannot disagree on it.
DEFAULT_DEADMAN_S: float = WALK_DEADMAN_S
#: Slack on the deadman's comparison (s): ``steps * dt`` differences are exact only to rounding.
_EPS_S = 1e-9


@dataclass
class WheelController:
    """The wheel command in force and its deadman.

    Attributes
    ----------
    deadman_s : with no command for this long (s), a nonzero command falls to 0 (inf: never).
    cmd : the command in force, in [-1, 1] of the line's maximum walking speed.
    commanded_s : simulated time of the last command (s; -inf: none yet).
    trips : how many times the deadman braked the wheels.
    """

    deadman_s: float = DEFAULT_DEADMAN_S
    cmd: float = 0.0
    commanded_s: float = -math.inf
    trips: int = 0

    def command(self, cmd: float, now_s: float) -> None:
        """A wheel command (MAV_CMD_DO_SET_ACTUATOR param1) received at simulated time
        ``now_s``: in force from now, a repeat of the same value refreshing it."""
        self.cmd = cmd
        self.commanded_s = now_s

    def update(self, now_s: float) -> str:
        """At simulated time ``now_s``, before the step drives the wheels: "" or, when the
        deadman brakes them now, the STATUSTEXT to send (once per brake)."""
        if self.cmd == 0.0 or now_s - self.commanded_s < self.deadman_s - _EPS_S:
            return ""
        self.cmd = 0.0
        self.trips += 1
        return deadman_text(self.deadman_s)
