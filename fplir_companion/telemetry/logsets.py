"""What the MCAP logs write each vehicle's messages through: the onboard flight log
(``telemetry.flightlog``) and ``watch --record FILE.mcap`` (``telemetry.recordings``) build one
of each of these per vehicle on their ``foxglove.Context``.

Kept apart from the sets themselves, so that a set may use ``telemetry.logchannels`` (topics,
payloads) without an import cycle.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

from fplir_companion.telemetry.channels import SceneChannels
from fplir_companion.telemetry.logchannels import JsonChannels, LogChannels

#: Builds a set from the log's ``foxglove.Context`` and the vehicle id.
ChannelSetFactory = Callable[[Any, str], LogChannels]


class SceneLogChannels:
    """The live view's 3-D channels (``telemetry.channels.SceneChannels``: the scene, the live
    scene with the LOS point and acceptance circle, the pose, transform, trace and event log)
    as a ``LogChannels`` set, every message stamped with its log time: the layout that shows a
    flight live replays its log.

    The state, guidance and events topics are the JSON set's (the payloads as published), so
    the series the live view adds to the state (``speed_m_s``, ``alt_m``, ``clearance_m``) are
    not in a log; the errors, phase and segment are.
    """

    def __init__(self, context: Any, vehicle_id: str) -> None:
        self._t_ns = 0
        self.scene = SceneChannels(context, vehicle_id, clock_ns=lambda: self._t_ns, series=False)

    def on_plan(self, plan: Mapping[str, Any], log_time_ns: int) -> None:
        """The plan of flights is the JSON set's (``/path``); the scene draws ``on_scene_plan``."""

    def on_scene_plan(self, plan: Mapping[str, Any], log_time_ns: int) -> None:
        """The live view's ``plan`` payload: the scene's path, conductors and towers."""
        self._t_ns = log_time_ns
        self.scene.on_plan(plan)

    def on_state(self, payload: Mapping[str, Any], log_time_ns: int) -> None:
        """A state: pose, transform, the live scene, the trace and the series."""
        self._t_ns = log_time_ns
        self.scene.on_state(payload)

    def on_guidance(self, payload: Mapping[str, Any], log_time_ns: int) -> None:
        """A guidance sample: the LOS point and acceptance circle, and the series."""
        self._t_ns = log_time_ns
        self.scene.on_guidance(payload)

    def on_event(self, payload: Mapping[str, Any], log_time_ns: int) -> None:
        """An event, as it is and as a log line."""
        self._t_ns = log_time_ns
        self.scene.on_event(payload)


#: The JSON channels (every payload as published, with its schema) and the live view's scene.
CHANNEL_SETS: tuple[ChannelSetFactory, ...] = (JsonChannels, SceneLogChannels)
