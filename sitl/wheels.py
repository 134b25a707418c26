"""The walking motor's controller in the simulator: the wheel command and its deadman, and the
RC override that carries it under ArduCopter (pure).

The robot's motor controller holds a nonzero wheel command only while it is refreshed
(``fplir_companion.mission.wheels.WALK_DEADMAN_S``): with no command for the deadman's time of
vehicle time it commands 0 (the wheels braked) by itself, and says so once. A new command after
that walks again. Time is an argument: ``sitl.sim`` gives the simulated time of the command and
of every physics step, so the rule is exact to one step; any physics that drives the wheels (the
built-in SITL's, the JSON physics under ArduCopter) can hold one of these.

``RcOverrides`` is ArduCopter's side of the walk as the FPLIR's parameters set it up: the motor
controller is on the servo output that passes its RC channel through (``SERVOn_FUNCTION`` 1,
RCPassThru, or 50 + n, RCINn; n in 9..16), and an RC_CHANNELS_OVERRIDE of that channel, taken
only from ``MAV_GCS_SYSID``, sets its pulse (``mission.wheels.walk_cmd_from_pwm``). ArduCopter
drops an override not refreshed within ``RC_OVERRIDE_TIME``: the output then has no pulse (the
simulated vehicle has no RC input on the channel) and the controller brakes, which is the
``WheelController``'s deadman with ``RC_OVERRIDE_TIME`` as its time.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

from fplir_companion.mission.wheels import (
    WALK_DEADMAN_S,
    WALK_RC_CHANNEL,
    WALK_RC_CHANNELS,
    deadman_text,
    walk_cmd_from_pwm,
)

#: The deadman the simulated motor controller has unless told otherwise (s): the service's
#: rule, imported, so the SITL and the service cannot disagree on it.
DEFAULT_DEADMAN_S: float = WALK_DEADMAN_S
#: ArduPilot's SERVOn_FUNCTION RCPassThru: the output copies RC input n.
SERVO_RC_PASSTHRU = 1
#: ArduPilot's SERVOn_FUNCTION of RCIN n is this + n.
SERVO_RCIN_BASE = 50
#: An RC_CHANNELS_OVERRIDE channel value that leaves channels 9..18 as they are (so does
#: UINT16_MAX), and the one that releases a channel to the radio.
RC_IGNORE_HIGH, RC_IGNORE, RC_RELEASE = 0, 65535, 65534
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
        """A wheel command (an RC override's pulse read, or MAV_CMD_DO_SET_ACTUATOR param1)
        received at simulated time ``now_s``: in force from now, a repeat of the same value
        refreshing it."""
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


def _default_functions() -> dict[int, int]:
    """SERVO9..16_FUNCTION as the FPLIR's parameter file sets them: the walking motor on 9."""
    return {n: SERVO_RC_PASSTHRU if n == WALK_RC_CHANNEL else 0 for n in WALK_RC_CHANNELS}


@dataclass
class RcOverrides:
    """ArduCopter's RC overrides, as far as they reach the walking motor (module doc).

    Attributes
    ----------
    gcs_sysid : MAV_GCS_SYSID: the only system whose overrides are taken.
    functions : SERVOn_FUNCTION of the outputs 9..16 the simulator models.
    enabled : False when RC_OVERRIDE_TIME is 0 (ArduCopter then ignores every override).
    """

    gcs_sysid: int
    functions: dict[int, int] = field(default_factory=_default_functions)
    enabled: bool = True

    def motor_channel(self) -> int | None:
        """The RC channel the motor controller's output passes through (the lowest, if several
        do), or None: no output passes one, and no override reaches the wheels."""
        for n in sorted(self.functions):
            if self.functions[n] in (SERVO_RC_PASSTHRU, SERVO_RCIN_BASE + n):
                return n
        return None

    def wheel_command(self, sender_sysid: int, channels: Sequence[int]) -> float | None:
        """What an RC_CHANNELS_OVERRIDE from ``sender_sysid`` with ``channels`` (chan1..18)
        does to the wheels: the command it sets (0.0 for a release: back to the radio, of
        which there is none, so no pulse), or None when it does not reach them (another
        sender, overrides off, no pass-through output, the motor's channel left as it is)."""
        if not self.enabled or sender_sysid != self.gcs_sysid:
            return None
        n = self.motor_channel()
        if n is None or n > len(channels):
            return None
        raw = int(channels[n - 1])
        if raw in (RC_IGNORE_HIGH, RC_IGNORE):
            return None
        if raw == RC_RELEASE:
            return 0.0
        return walk_cmd_from_pwm(raw)
