"""What the MCAP logs write each vehicle's messages through: the onboard flight log
(``telemetry.flightlog``) and ``watch --record FILE.mcap`` (``telemetry.recordings``) build one
of each of these per vehicle on their ``foxglove.Context``.

Kept apart from the sets themselves, so that a set may use ``telemetry.logchannels`` (topics,
payloads) without an import cycle.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from fplir_companion.telemetry.logchannels import JsonChannels, LogChannels

#: Builds a set from the log's ``foxglove.Context`` and the vehicle id.
ChannelSetFactory = Callable[[Any, str], LogChannels]

#: The JSON channels (every payload as published, with its schema).
CHANNEL_SETS: tuple[ChannelSetFactory, ...] = (JsonChannels,)
