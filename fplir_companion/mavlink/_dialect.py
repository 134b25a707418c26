"""The single import of pymavlink on the service side, pinned to MAVLink 2.

pymavlink chooses between its MAVLink 1 and 2 modules from the ``MAVLINK20`` environment variable
when ``mavutil`` is first imported, so it is set here before that import; the codec and the link
also use the v2.0 ``ardupilotmega`` dialect module directly (it parses MAVLink 1 frames too, and
knows ArduPilot's and PX4's messages).
"""

from __future__ import annotations

import os

os.environ["MAVLINK20"] = "1"

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

__all__ = ["mavlink2", "mavutil"]
