"""Hand-made messages of an ArduCopter autopilot, for the tests that feed ``MissionLogic``.

One definition of what an ArduCopter heartbeat carries, so that the tests of the state
machine and those of the operator's logs speak to the same autopilot.
"""

from __future__ import annotations

from fplir_companion.mavlink import constants as c
from fplir_companion.mavlink.flavour import ARDUPILOT
from fplir_companion.mavlink.messages import Heartbeat


def heartbeat(custom_mode: int = c.COPTER_MODE_GUIDED, armed: bool = True) -> Heartbeat:
    """An ArduCopter HEARTBEAT in ``custom_mode`` (GUIDED by default), armed or not."""
    base = c.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (c.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)
    return Heartbeat(
        mav_type=13,
        autopilot=c.MAV_AUTOPILOT_ARDUPILOTMEGA,
        flavour="ardupilot",
        armed=armed,
        base_mode=base,
        custom_mode=custom_mode,
        mode=ARDUPILOT.mode_name(custom_mode),
        system_status=4,
    )
