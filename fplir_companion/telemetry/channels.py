"""One vehicle's Foxglove channels on a ``foxglove.Context``, fed with telemetry payloads.

``SceneChannels(ctx, vehicle_id)`` creates the topics of ``telemetry.scene`` on ``ctx`` and
turns every payload into its messages (``on_plan``, ``on_state``, ``on_guidance``,
``on_event``). Whatever sinks the context has get them: the WebSocket server of
``watch --foxglove``, an MCAP file. It keeps what the conversions need from one payload to the
next (the plan, the last guidance, the trace so far).

Not thread-safe: one thread feeds one instance (the bridge's worker, a log writer's).

Static parts are repeated: the plan scene is logged again every ``PLAN_REPEAT_S`` of vehicle
time, so that a client that subscribes late (a live server does not keep old messages) or a
log opened in the middle shows the path and the conductors within that time.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from typing import Any

import foxglove
from foxglove.channels import (
    FrameTransformChannel,
    LogChannel,
    PoseInFrameChannel,
    SceneUpdateChannel,
)

from fplir_companion.guidance.vec import Vec3
from fplir_companion.telemetry import scene

#: The plan scene is logged again after this much vehicle time (s).
PLAN_REPEAT_S = 1.0


class SceneChannels:
    """The Foxglove channels of one vehicle.

    Parameters
    ----------
    ctx:
        The context the channels are created on (its sinks receive every message).
    vehicle_id:
        The ``<id>`` of the topics ``/fplir/<id>/...``.
    clock_ns:
        Stamp of every message (ns since the epoch): the log time of the messages and the
        timestamp inside them. The vehicle's own time (``t_s``) stays in the JSON messages.
    series:
        Also the JSON state, guidance and events series; False where another set already has
        those topics (the flight log's JSON channels, ``telemetry.logsets``).
    """

    def __init__(
        self,
        ctx: foxglove.Context,
        vehicle_id: str,
        clock_ns: Callable[[], int] = time.time_ns,
        series: bool = True,
    ) -> None:
        self.vehicle_id = vehicle_id
        self._clock_ns = clock_ns
        t = scene.topic
        v = vehicle_id
        self.scene = SceneUpdateChannel(t(v, scene.SCENE), context=ctx)
        self.live = SceneUpdateChannel(t(v, scene.LIVE), context=ctx)
        self.trace = SceneUpdateChannel(t(v, scene.TRACE), context=ctx)
        self.pose = PoseInFrameChannel(t(v, scene.POSE), context=ctx)
        self.tf = FrameTransformChannel(t(v, scene.TF), context=ctx)
        self.state: foxglove.Channel | None = None
        self.guidance: foxglove.Channel | None = None
        self.events: foxglove.Channel | None = None
        if series:
            self.state = foxglove.Channel(t(v, scene.STATE), schema=scene.STATE_SCHEMA, context=ctx)
            self.guidance = foxglove.Channel(
                t(v, scene.GUIDANCE), schema=scene.GUIDANCE_SCHEMA, context=ctx
            )
            self.events = foxglove.Channel(
                t(v, scene.EVENTS), schema=scene.EVENTS_SCHEMA, context=ctx
            )
        self.log = LogChannel(t(v, scene.LOG), context=ctx)
        self.plan: dict[str, Any] | None = None
        self.geometry = scene.PlanGeometry()
        self._guidance: Mapping[str, Any] | None = None
        self._plan_logged_t_s: float | None = None
        self._trace_index = 0
        self._trace: list[Vec3] = []
        self._trace_t_s: float | None = None
        #: Messages logged, per topic name.
        self.counts: dict[str, int] = dict.fromkeys(scene.TOPIC_NAMES, 0)

    def _logged(self, name: str) -> None:
        self.counts[name] += 1

    def on_plan(self, plan: Mapping[str, Any]) -> None:
        """A new ``plan`` payload: the scene redrawn, the trace started afresh."""
        self.plan = dict(plan)
        self.geometry = scene.plan_geometry(plan)
        self._log_plan(None)
        now_ns = self._clock_ns()
        self.trace.log(
            foxglove.messages.SceneUpdate(deletions=[scene.delete_all(now_ns)]), log_time=now_ns
        )
        self._trace_index = 0
        self._trace = []
        self._logged(scene.TRACE)

    def _log_plan(self, t_s: float | None) -> None:
        if self.plan is None:
            return
        now_ns = self._clock_ns()
        self.scene.log(scene.plan_scene(self.plan, self.vehicle_id, now_ns), log_time=now_ns)
        self._plan_logged_t_s = t_s
        self._logged(scene.SCENE)

    def on_state(self, state: Mapping[str, Any]) -> None:
        """A ``state`` payload: pose, transform, the live scene, the trace and the series."""
        now_ns = self._clock_ns()
        t_s = scene.finite_number(state.get("t_s"))
        if self.plan is not None and t_s is not None:
            last = self._plan_logged_t_s
            if last is None or t_s < last or t_s - last >= PLAN_REPEAT_S:
                self._log_plan(t_s)
        pose = scene.pose_in_frame(state, now_ns)
        if pose is not None:
            self.pose.log(pose, log_time=now_ns)
            self._logged(scene.POSE)
        tf = scene.body_transform(state, self.vehicle_id, now_ns)
        if tf is not None:
            self.tf.log(tf, log_time=now_ns)
            self._logged(scene.TF)
        self.live.log(
            scene.live_scene(state, self._guidance, self.geometry, self.vehicle_id, now_ns),
            log_time=now_ns,
        )
        self._logged(scene.LIVE)
        self._add_trace(state, t_s, now_ns)
        if self.state is not None:
            self.state.log(scene.state_series(state, self.geometry), log_time=now_ns)
            self._logged(scene.STATE)

    def _add_trace(self, state: Mapping[str, Any], t_s: float | None, now_ns: int) -> None:
        pos = scene.finite_vec3(state.get("pos_ned_m"))
        if pos is None:
            return
        if t_s is not None and self._trace_t_s is not None and t_s < self._trace_t_s:
            # The vehicle's clock went back (a reboot, a new SITL): a new trace.
            self.trace.log(
                foxglove.messages.SceneUpdate(deletions=[scene.delete_all(now_ns)]),
                log_time=now_ns,
            )
            self._trace_index = 0
            self._trace = []
        self._trace_t_s = t_s
        self._trace.append(pos)
        if len(self._trace) >= 2:
            self.trace.log(
                scene.trace_piece(self.vehicle_id, self._trace_index, self._trace, now_ns),
                log_time=now_ns,
            )
            self._logged(scene.TRACE)
        if len(self._trace) >= scene.TRACE_PIECE_POINTS:
            self._trace_index += 1
            self._trace = [pos]

    def on_guidance(self, guidance: Mapping[str, Any]) -> None:
        """A ``guidance`` payload: kept for the next live scene, and logged as a series."""
        self._guidance = dict(guidance)
        if self.guidance is not None:
            self.guidance.log(scene.guidance_series(guidance), log_time=self._clock_ns())
            self._logged(scene.GUIDANCE)

    def on_event(self, event: Mapping[str, Any]) -> None:
        """An event: logged as it is and as a Log line."""
        now_ns = self._clock_ns()
        if self.events is not None:
            self.events.log(dict(event), log_time=now_ns)
            self._logged(scene.EVENTS)
        self.log.log(scene.event_log(event, self.vehicle_id, now_ns), log_time=now_ns)
        self._logged(scene.LOG)

    def close(self) -> None:
        """Withdraw the channels (a live server unadvertises them)."""
        for ch in (
            self.scene,
            self.live,
            self.trace,
            self.pose,
            self.tf,
            self.state,
            self.guidance,
            self.events,
            self.log,
        ):
            if ch is not None:
                ch.close()
