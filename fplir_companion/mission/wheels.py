"""The walking wheels: the wheel command's pulse on a servo output, the deadman between the
walk's commands and the robot's motor controller, and when the service sends the command in
force again (pure: time is an argument).

The wheel command is a fraction in [-1, 1] of the maximum walking speed (0 brakes). On PX4 it
goes as MAV_CMD_DO_SET_ACTUATOR param1; on ArduCopter (which answers that command
UNSUPPORTED) as an RC override of a pass-through channel (``walk_pwm_us``), whose servo output
drives the motor controller, read back by the physics with ``walk_cmd_from_pwm``. A command
that stayed set for ever would keep the robot walking when the service dies (SIGKILL, a crash,
a hung process, a cut link): toward a tower, with nobody to stop it. So the command is held
only while it is refreshed (``WALK_DEADMAN_S``: ArduCopter's ``RC_OVERRIDE_TIME``, after
which the output has no pulse and the controller brakes; on PX4 the controller's own
deadman), and the service refreshes the command in force while it walks (``WALK_REFRESH_S``,
``WheelRefresh``). The service, the SITL (``sitl.wheels``) and the JSON physics under
ArduCopter import this module, so the sides of the rule cannot drift apart.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

#: The motor controller's deadman (s of vehicle time): with no wheel command (an RC override on
#: ArduCopter, whose RC_OVERRIDE_TIME it is; DO_SET_ACTUATOR on PX4) for this long, the wheels
#: are commanded 0 (braked) without the service. A robot walking at the full
#: 0.5 m/s then walks at most 0.15 m after the last command before the brake, and the brake
#: stops the wheels within 1.5 cm and 0.05 s (its hanging body settles within 0.21 s, 2.5 cm):
#: the service killed mid-walk, the robot has walked at most 0.25 m after it and stands still
#: within 0.5 s of the last command. On ArduCopter, which drops the override after
#: RC_OVERRIDE_TIME and whose servo output then reaches the motor controller, 0.4 s let the
#: robot walk 0.218-0.252 m after a SIGKILL (measured from the last position before it); 0.3 s
#: leaves that margin to the goal.
WALK_DEADMAN_S = 0.3

#: How often the service sends the wheel command in force again while walking (s of vehicle
#: time): three refreshes per deadman, so the wheels keep turning through two lost or late
#: ones (a loaded computer, a dropped datagram).
WALK_REFRESH_S = 0.1

#: The RC channel of the walking motor's pass-through output unless ``[mission]
#: walk_rc_channel`` says otherwise: the first past ArduCopter's eight flight inputs.
WALK_RC_CHANNEL = 9
#: The RC channels the walk may use: 1-8 are ArduCopter's flight inputs (roll, pitch,
#: throttle, yaw and the mode switches), 9-16 free for auxiliary outputs.
WALK_RC_CHANNELS = range(9, 17)
#: The pulse of a wheel command of 0 (µs): neutral, the wheels braked.
WALK_PWM_NEUTRAL_US = 1500
#: The pulse's span from neutral to a full wheel command (µs): 1100..1900, the SERVOn_MIN and
#: SERVOn_MAX of ArduPilot's defaults, so the output passes it through unclipped.
WALK_PWM_SPAN_US = 400
#: Pulses this close to neutral (µs) read as 0: a receiver's jitter never creeps the wheels.
WALK_PWM_DEADBAND_US = 10
#: Pulses outside this band (µs), 0 (no pulse) included, are no command: the wheels braked.
WALK_PWM_VALID_US = (900, 2100)

#: The first words of the STATUSTEXT the SITL sends when its deadman brakes the wheels.
DEADMAN_TEXT_PREFIX = "walk deadman"


def deadman_text(deadman_s: float) -> str:
    """The STATUSTEXT of a deadman's brake (at most 50 characters, as STATUSTEXT carries)."""
    return f"{DEADMAN_TEXT_PREFIX}: no command for {deadman_s:.2f} s, braked"


def walk_pwm_us(cmd: float) -> int:
    """The servo pulse (µs) of wheel command ``cmd`` in [-1, 1]: ``round(1500 + 400 * cmd)``,
    1100..1900, 1500 (neutral) braking.

    Raises
    ------
    ValueError
        ``cmd`` not finite or outside [-1, 1] (nothing must reach the motor then).
    """
    if not (math.isfinite(cmd) and -1.0 <= cmd <= 1.0):
        raise ValueError(f"a wheel command is in [-1, 1], got {cmd!r}")
    return round(WALK_PWM_NEUTRAL_US + WALK_PWM_SPAN_US * cmd)


def walk_cmd_from_pwm(pwm_us: float) -> float:
    """The wheel command in [-1, 1] a motor controller reads from servo pulse ``pwm_us`` (µs):
    0.0 for no pulse (outside 900..2100, 0 included: the override dropped, no RC input) and
    within ``WALK_PWM_DEADBAND_US`` of neutral; else ``(pwm - 1500) / 400``, clamped."""
    low, high = WALK_PWM_VALID_US
    if not (math.isfinite(pwm_us) and low <= pwm_us <= high):
        return 0.0
    off = pwm_us - WALK_PWM_NEUTRAL_US
    if abs(off) <= WALK_PWM_DEADBAND_US:
        return 0.0
    return max(-1.0, min(1.0, off / WALK_PWM_SPAN_US))


@dataclass
class WheelRefresh:
    """When the wheel command in force goes out again (the service's side of the deadman).

    ``commanded`` when a wheel command goes out (a change, sent before its acknowledgement is
    waited for, so no refresh of the previous command can follow it); ``braked`` when the
    wheels are commanded to 0 without one (stale positions, a stop, the operator's pause or
    abort); ``due`` at every wake-up of the loop gives the command to send again, or None. A 0
    is never refreshed (the motor controller holds 0 by itself), and the next refresh is due a
    period after the last send, so a late wake-up never sends a burst.

    Attributes
    ----------
    period_s : the refresh period (s of vehicle time).
    cmd : the wheel command in force, in [-1, 1].
    due_s : vehicle time of the next refresh (inf: none).
    sent : refreshes handed out by ``due``.
    """

    period_s: float = WALK_REFRESH_S
    cmd: float = 0.0
    due_s: float = math.inf
    sent: int = 0

    def commanded(self, cmd: float, now_s: float) -> None:
        """Wheel command ``cmd`` went out at vehicle time ``now_s`` (NaN: not known yet, the
        first refresh then due at once)."""
        self.cmd = cmd
        if cmd == 0.0:
            self.due_s = math.inf
        elif math.isfinite(now_s):
            self.due_s = now_s + self.period_s
        else:
            self.due_s = -math.inf

    def braked(self) -> None:
        """The wheels were commanded to 0: nothing to refresh until the next command."""
        self.commanded(0.0, math.nan)

    def due(self, now_s: float) -> float | None:
        """The command to send again at vehicle time ``now_s``, or None (not due, nothing to
        refresh, or ``now_s`` not known)."""
        if not (math.isfinite(now_s) and now_s >= self.due_s):
            return None
        self.due_s = now_s + self.period_s
        self.sent += 1
        return self.cmd
