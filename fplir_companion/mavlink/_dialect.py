"""The single import of pymavlink on the service side, pinned to MAVLink 2.

The service uses pymavlink only as a codec: the v2.0 ``ardupilotmega`` dialect module (it parses
MAVLink 1 frames too, and knows ArduPilot's and PX4's messages). ``mavutil`` (pymavlink's
connections, which import numpy) is loaded only when a tool asks for it
(``from fplir_companion.mavlink._dialect import mavutil``: the ground station, tests), never on
the service's path. It chooses between its MAVLink 1 and 2 modules from the ``MAVLINK20``
environment variable when first imported, so that is set here, before any import of it.
"""

from __future__ import annotations

import importlib
import os
from typing import Any

os.environ["MAVLINK20"] = "1"

from pymavlink.dialects.v20 import ardupilotmega as mavlink2


def __getattr__(name: str) -> Any:
    """``mavutil``, imported on first use."""
    if name == "mavutil":
        return importlib.import_module("pymavlink.mavutil")
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = ["mavlink2"]  # and, on demand, mavutil
