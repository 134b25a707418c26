"""How a wheel command reaches the walking motor on each autopilot, and what ArduCopter must be
set up with for it (the check before a mission that walks).

One place decides, from the autopilot's flavour (``WalkOutput``), so the cycle's walk command,
its refreshes and every stop (stale positions, a pause, an abort, a stop, a failure) take the
same way:

- **PX4**: MAV_CMD_DO_SET_ACTUATOR, param1 the wheel command in [-1, 1]; the cycle's walk
  command waits for its COMMAND_ACK, the refreshes and stops do not. The robot's motor
  controller brakes a command not refreshed within ``mission.wheels.WALK_DEADMAN_S``.
- **ArduPilot**: ArduCopter answers DO_SET_ACTUATOR UNSUPPORTED, so the walk is an
  RC_CHANNELS_OVERRIDE of ``[mission] walk_rc_channel`` (the pulse of
  ``mission.wheels.walk_pwm_us``; every other channel left alone), whose servo output passes
  the channel through to the motor controller. An override has no acknowledgement: it is sent
  and counted accepted. ArduCopter drops it after ``RC_OVERRIDE_TIME`` without a refresh; the
  output then has no pulse (no RC input on the channel) and the controller brakes: the
  deadman, in the autopilot itself. That holds only if ArduCopter is set up for it, so a
  mission that walks first reads (``check``): ``SERVOn_FUNCTION`` (n the channel) 1
  (RCPassThru) or 50 + n (RCINn); ``RC_OVERRIDE_TIME`` > 0 and at most ``WALK_DEADMAN_S``;
  ``MAV_GCS_SYSID`` the service's own sysid (ArduCopter takes overrides only from that
  system). Anything else, or a parameter that never answers, ends the run before anything
  moves: one line naming it (``AutopilotSetupError``).

Until the flavour is known (no HEARTBEAT yet; nothing walks then) a wheel command goes as
DO_SET_ACTUATOR.
"""

from __future__ import annotations

import contextlib
import logging
from typing import Any

from fplir_companion.errors import AutopilotSetupError, LinkError, MissionError
from fplir_companion.mavlink import codec
from fplir_companion.mavlink import constants as c
from fplir_companion.mavlink.connection import MavlinkLink
from fplir_companion.mission.wheels import WALK_DEADMAN_S, WALK_RC_CHANNEL, walk_pwm_us

log = logging.getLogger("fplir_companion.service.walk_output")

#: ``RC_OVERRIDE_TIME`` is a REAL32: 0.3 reads back as 0.30000001192092896.
_FLOAT32_SLACK = 1e-6


def walk_params(rc_channel: int) -> tuple[str, ...]:
    """The ArduCopter parameters the walk on ``rc_channel`` depends on, in the order checked."""
    return (f"SERVO{rc_channel}_FUNCTION", "RC_OVERRIDE_TIME", "MAV_GCS_SYSID")


def walk_param_problem(name: str, value: float, rc_channel: int, sysid: int) -> str | None:
    """What is wrong with ArduCopter parameter ``name`` = ``value`` for the walk on
    ``rc_channel`` by a service of ``sysid`` (one line), or None when it is right."""
    shown = f"ArduCopter {name} is {value:g}"
    if name == f"SERVO{rc_channel}_FUNCTION":
        rcin = c.SERVO_FUNCTION_RCIN1 + rc_channel - 1
        if value in (c.SERVO_FUNCTION_RC_PASSTHRU, rcin):
            return None
        return (
            f"{shown}: the walking motor's output (walk_rc_channel {rc_channel}) needs "
            f"{c.SERVO_FUNCTION_RC_PASSTHRU} (RC pass-through) or {rcin} (RCIN{rc_channel})"
        )
    if name == "RC_OVERRIDE_TIME":
        if 0.0 < value <= WALK_DEADMAN_S + _FLOAT32_SLACK:
            return None
        return (
            f"{shown}: the walk's RC override must end by itself within the wheels' deadman, "
            f"so it needs > 0 and <= {WALK_DEADMAN_S:g} s (-1 never ends it, 0 ignores it)"
        )
    if name == "MAV_GCS_SYSID":
        if value == sysid:
            return None
        return (
            f"{shown}: ArduCopter takes RC overrides only from that system, so it needs "
            f"{sysid} (the service's mavlink.sysid)"
        )
    raise ValueError(f"{name} is not a parameter of the walk")


class WalkOutput:
    """The wheel command as the message the link's autopilot walks by (module doc).

    Parameters
    ----------
    link:
        The MAVLink link; its flavour (from the HEARTBEAT) decides, at every command.
    rc_channel:
        ``[mission] walk_rc_channel``: the RC channel overridden on ArduPilot.
    """

    def __init__(self, link: MavlinkLink, rc_channel: int = WALK_RC_CHANNEL) -> None:
        self.link = link
        self.rc_channel = rc_channel

    @property
    def by_rc_override(self) -> bool:
        """Whether the walk is an RC override (ArduPilot), not DO_SET_ACTUATOR."""
        fl = self.link.flavour
        return fl is not None and fl.name == "ardupilot"

    def message(self, cmd: float) -> Any:
        """The message of wheel command ``cmd`` in [-1, 1] (``ValueError`` for another)."""
        link = self.link
        pwm_us = walk_pwm_us(cmd)  # refuses a command outside [-1, 1], on either autopilot
        if self.by_rc_override:
            return codec.rc_override_message(
                link.target_sysid, link.target_compid, self.rc_channel, pwm_us
            )
        return codec.command_long_message(
            link.target_sysid, link.target_compid, c.MAV_CMD_DO_SET_ACTUATOR, (cmd,)
        )

    def send(self, cmd: float) -> None:
        """Send wheel command ``cmd`` without waiting for anything (a refresh, a stop): it
        must go out when nothing comes back (a cut link) and never end the run."""
        with contextlib.suppress(LinkError, ValueError):
            self.link.send_message(self.message(cmd))

    async def command(self, cmd: float) -> None:
        """The cycle's walk command ``cmd``: DO_SET_ACTUATOR waits for its acknowledgement;
        an RC override has none, and is accepted once sent.

        Raises
        ------
        MissionError
            The autopilot refused DO_SET_ACTUATOR or never answered it.
        ValueError
            ``cmd`` is outside [-1, 1] or not finite.
        """
        msg = self.message(cmd)
        if self.by_rc_override:
            self.link.send_message(msg)
            return
        await self.link.command_long(c.MAV_CMD_DO_SET_ACTUATOR, (cmd,), name=f"walk {cmd:+.3f}")

    async def check(self, sysid: int) -> None:
        """Before a mission that walks: on ArduPilot, the parameters the RC override needs
        (module doc), read from the autopilot; nothing to read on PX4.

        Raises
        ------
        AutopilotSetupError
            One is wrong, or never answers (one line naming it).
        """
        if not self.by_rc_override:
            return
        for name in walk_params(self.rc_channel):
            try:
                got = await self.link.read_param(name)
            except MissionError as exc:
                raise AutopilotSetupError(
                    f"ArduCopter {name} cannot be read: {exc}; the walking motor's output "
                    f"(walk_rc_channel {self.rc_channel}) is unchecked, nothing flown"
                ) from None
            problem = walk_param_problem(name, got.value, self.rc_channel, sysid)
            if problem is not None:
                raise AutopilotSetupError(problem)
            log.info("ArduCopter %s = %g: as the walk needs", name, got.value)
