"""What differs between ArduPilot and PX4 for this service: mode numbers, which mode means
"the companion is in control", how to ask for a hold, and how to ask for a mode.

Pure (no pymavlink, no I/O). The two rule sets are values, not string dispatch: the link learns
one from the autopilot's HEARTBEAT and the service asks it questions.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import Literal

from fplir_companion.mavlink import constants as c

FlavourName = Literal["ardupilot", "px4"]


def _px4(main: int, sub: int = 0) -> int:
    return (main << 16) | (sub << 24)


@dataclass(frozen=True, slots=True)
class Flavour:
    """The rules of one autopilot family.

    Attributes
    ----------
    name:
        ``ardupilot`` or ``px4``.
    modes:
        Mode name -> HEARTBEAT ``custom_mode``.
    control_mode:
        The mode in which the autopilot follows companion setpoints (GUIDED / OFFBOARD).
    hold_mode:
        The mode to hand over to for a position hold (LOITER / AUTO_LOITER).
    land_mode:
        The mode that lands in place.
    setpoint_lead_s:
        How long setpoints must already be streaming before the control mode is requested (s);
        PX4 refuses OFFBOARD without a live stream, ArduPilot needs none.
    takeoff_mode:
        The autopilot's own take-off mode, which MAV_CMD_NAV_TAKEOFF switches to and which ends
        in ``hold_mode`` (PX4: Takeoff, then Hold; its param7 is an altitude AMSL); ``None``
        when the take-off runs in ``control_mode`` (ArduPilot: GUIDED, param7 above home).
    """

    name: FlavourName
    modes: Mapping[str, int]
    control_mode: str
    hold_mode: str
    land_mode: str
    setpoint_lead_s: float
    takeoff_mode: str | None = None

    def custom_mode(self, mode: str) -> int:
        """HEARTBEAT ``custom_mode`` of a mode name; ``ValueError`` if this flavour lacks it."""
        try:
            return self.modes[mode.upper()]
        except KeyError:
            known = ", ".join(self.modes)
            raise ValueError(f"{self.name} has no mode {mode!r} (known: {known})") from None

    def mode_name(self, custom_mode: int) -> str:
        """The name of a HEARTBEAT ``custom_mode`` (``"MODE(n)"`` if unknown)."""
        key = self._normalise(custom_mode)
        for name, value in self.modes.items():
            if value == key:
                return name
        return f"MODE({custom_mode})"

    def in_control(self, custom_mode: int) -> bool:
        """True when the autopilot follows companion setpoints in this mode."""
        return self._normalise(custom_mode) == self.modes[self.control_mode]

    def set_mode_params(self, mode: str) -> tuple[float, float, float]:
        """MAV_CMD_DO_SET_MODE param1..param3 that request ``mode``.

        ArduPilot takes the custom mode number in param2; PX4 takes its main mode in param2 and
        its sub mode in param3.
        """
        cm = self.custom_mode(mode)
        flag = float(c.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)
        if self.name == "px4":
            return flag, float((cm >> 16) & 0xFF), float((cm >> 24) & 0xFF)
        return flag, float(cm), 0.0

    def _normalise(self, custom_mode: int) -> int:
        if self.name == "px4":
            main = (custom_mode >> 16) & 0xFF
            sub = (custom_mode >> 24) & 0xFF if main == c.PX4_MAIN_MODE_AUTO else 0
            return _px4(main, sub)
        return custom_mode


ARDUPILOT = Flavour(
    name="ardupilot",
    modes=MappingProxyType(
        {
            "STABILIZE": c.COPTER_MODE_STABILIZE,
            "ACRO": c.COPTER_MODE_ACRO,
            "ALT_HOLD": c.COPTER_MODE_ALT_HOLD,
            "AUTO": c.COPTER_MODE_AUTO,
            "GUIDED": c.COPTER_MODE_GUIDED,
            "LOITER": c.COPTER_MODE_LOITER,
            "RTL": c.COPTER_MODE_RTL,
            "CIRCLE": c.COPTER_MODE_CIRCLE,
            "LAND": c.COPTER_MODE_LAND,
            "POSHOLD": c.COPTER_MODE_POSHOLD,
            "BRAKE": c.COPTER_MODE_BRAKE,
        }
    ),
    control_mode="GUIDED",
    hold_mode="LOITER",
    land_mode="LAND",
    setpoint_lead_s=0.0,
)

PX4 = Flavour(
    name="px4",
    modes=MappingProxyType(
        {
            "MANUAL": _px4(c.PX4_MAIN_MODE_MANUAL),
            "ALTCTL": _px4(c.PX4_MAIN_MODE_ALTCTL),
            "POSCTL": _px4(c.PX4_MAIN_MODE_POSCTL),
            "ACRO": _px4(c.PX4_MAIN_MODE_ACRO),
            "OFFBOARD": _px4(c.PX4_MAIN_MODE_OFFBOARD),
            "STABILIZED": _px4(c.PX4_MAIN_MODE_STABILIZED),
            "AUTO_READY": _px4(c.PX4_MAIN_MODE_AUTO, c.PX4_AUTO_SUB_MODE_READY),
            "AUTO_TAKEOFF": _px4(c.PX4_MAIN_MODE_AUTO, c.PX4_AUTO_SUB_MODE_TAKEOFF),
            "AUTO_LOITER": _px4(c.PX4_MAIN_MODE_AUTO, c.PX4_AUTO_SUB_MODE_LOITER),
            "AUTO_MISSION": _px4(c.PX4_MAIN_MODE_AUTO, c.PX4_AUTO_SUB_MODE_MISSION),
            "AUTO_RTL": _px4(c.PX4_MAIN_MODE_AUTO, c.PX4_AUTO_SUB_MODE_RTL),
            "AUTO_LAND": _px4(c.PX4_MAIN_MODE_AUTO, c.PX4_AUTO_SUB_MODE_LAND),
        }
    ),
    control_mode="OFFBOARD",
    hold_mode="AUTO_LOITER",
    land_mode="AUTO_LAND",
    setpoint_lead_s=1.0,
    takeoff_mode="AUTO_TAKEOFF",
)

FLAVOURS: Mapping[FlavourName, Flavour] = MappingProxyType({"ardupilot": ARDUPILOT, "px4": PX4})


def flavour_of_autopilot(autopilot: int) -> Flavour | None:
    """The flavour a HEARTBEAT ``autopilot`` field announces, or ``None`` for anything else."""
    if autopilot == c.MAV_AUTOPILOT_ARDUPILOTMEGA:
        return ARDUPILOT
    if autopilot == c.MAV_AUTOPILOT_PX4:
        return PX4
    return None
