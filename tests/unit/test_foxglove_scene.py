"""Telemetry payloads to Foxglove messages (``telemetry.scene``), the plan payload, the shipped
layout and ``SceneChannels`` through an MCAP file: values computed by hand.

The messages are read back through their own protobuf schema (``tests.protobuf_wire``), as a
Foxglove client reads them.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import foxglove
import pytest
from mcap.reader import make_reader

from fplir_companion.guidance.conductors import Conductor, Tower
from fplir_companion.guidance.path import WaypointPath
from fplir_companion.telemetry import scene
from fplir_companion.telemetry.channels import SceneChannels
from fplir_companion.telemetry.layout import layout_json, layout_topics
from fplir_companion.telemetry.plan import corner_letter, plan_obstacles, plan_payload
from fplir_companion.telemetry.publisher import NullTelemetry, QueuedTelemetry, QueueOptions
from tests.protobuf_wire import Schema, decode_message

ROOT = Path(__file__).resolve().parents[2]
S = math.sqrt(0.5)

#: A right-angle corner at 2 m up: north 10 m, then east 10 m.
PATH = WaypointPath("square", ((0.0, 0.0, -2.0), (10.0, 0.0, -2.0), (10.0, 10.0, -2.0)))
#: A straight wire 3 m east of the first leg at its height, a catenary span, a tower.
WIRE = Conductor("W", ((0.0, 3.0, -2.0), (10.0, 3.0, -2.0)))
SPAN = Conductor("A1", ((0.0, 1.0, -12.0), (60.0, 1.0, -12.0)), sag_m=1.5)
TOWER = Tower("T0", (20.0, 20.0, 0.0), (2.0, 4.0, 12.0))


def _plan(*obstacles: Any) -> dict[str, Any]:
    return plan_payload(PATH, obstacles, "v1", 12.5)


def _entities(update: Any) -> dict[str, dict[str, Any]]:
    return {e["id"]: e for e in decode_message(update).get("entities", [])}


def _xyz(d: dict[str, Any]) -> tuple[float, float, float]:
    return (d.get("x", 0.0), d.get("y", 0.0), d.get("z", 0.0))


def _quat(d: dict[str, Any]) -> tuple[float, float, float, float]:
    return (d.get("x", 0.0), d.get("y", 0.0), d.get("z", 0.0), d.get("w", 0.0))


# ------------------------------------------------------------------------------ axes


def test_ned_becomes_east_north_up() -> None:
    assert scene.ned_to_scene((1.0, 2.0, 3.0)) == (2.0, 1.0, -3.0)


@pytest.mark.parametrize(
    ("rpy", "expected"),
    [
        ((0.0, 0.0, 0.0), (0.0, 0.0, S, S)),  # facing north: +90° about up
        ((0.0, 0.0, math.pi / 2), (0.0, 0.0, 0.0, 1.0)),  # facing east: ENU's own x
        ((math.pi / 2, 0.0, math.pi / 2), (S, 0.0, 0.0, S)),  # right wing down: +90° about x
        ((0.0, math.pi / 2, math.pi / 2), (0.0, -S, 0.0, S)),  # nose up: -90° about y
    ],
)
def test_attitude_is_the_body_flu_axes_in_enu(
    rpy: tuple[float, float, float], expected: tuple[float, float, float, float]
) -> None:
    assert scene.attitude_quaternion(*rpy) == pytest.approx(expected, abs=1e-12)


# ------------------------------------------------------------------------------ the plan


def test_corner_letters_follow_the_figures() -> None:
    assert [corner_letter(i) for i in (1, 2, 26, 27)] == ["a", "b", "z", "aa"]


def test_plan_payload_carries_the_path_its_labels_and_every_obstacle() -> None:
    plan = _plan(WIRE, SPAN, TOWER)
    path = plan["path"]
    assert plan["t_s"] == 12.5 and plan["vehicle_id"] == "v1"
    assert path["name"] == "square"
    assert path["waypoints_ned_m"] == [[0.0, 0.0, -2.0], [10.0, 0.0, -2.0], [10.0, 10.0, -2.0]]
    assert path["labels"] == ["start", "a", "end"]
    assert path["corner_angles_deg"][1] == pytest.approx(90.0)
    assert [c["name"] for c in plan["conductors"]] == ["W", "A1"]
    # A polyline is drawn through its own points; a catenary sampled along its arc (60.100 m,
    # at most 0.5 m apart: 122 points), its attachments kept to rebuild it exactly.
    assert plan["conductors"][0]["points_ned_m"] == [[0.0, 3.0, -2.0], [10.0, 3.0, -2.0]]
    span = plan["conductors"][1]
    assert len(span["points_ned_m"]) == 122
    assert span["attachments_ned_m"] == [[0.0, 1.0, -12.0], [60.0, 1.0, -12.0]]
    assert span["sag_m"] == 1.5
    assert max(p[2] for p in span["points_ned_m"]) == pytest.approx(-10.5, abs=1e-3)
    assert plan["towers"] == [
        {"name": "T0", "base_ned_m": [20.0, 20.0, 0.0], "size_m": [2.0, 4.0, 12.0]}
    ]
    # Through JSON and back, the same obstacles (same distances).
    back = plan_obstacles(json.loads(json.dumps(plan)))
    assert [ob.name for ob in back] == ["W", "A1", "T0"]
    for ob, orig in zip(back, (WIRE, SPAN, TOWER), strict=True):
        assert ob.distance_m((30.0, 5.0, -3.0)) == pytest.approx(orig.distance_m((30.0, 5.0, -3.0)))


def test_plan_scene_one_entity_per_path_conductor_and_tower() -> None:
    ents = _entities(scene.plan_scene(_plan(WIRE, SPAN, TOWER), "v1", 3_000_000_001))
    assert set(ents) == {"v1/path", "v1/conductor/W", "v1/conductor/A1", "v1/tower/T0"}
    path = ents["v1/path"]
    assert path["frame_id"] == "world"
    assert path["timestamp"] == {"seconds": 3, "nanos": 1}
    # The path in ENU: north 10 m is y = 10, 2 m up is z = 2.
    (line,) = path["lines"]
    assert [_xyz(p) for p in line["points"]] == [(0, 0, 2), (0, 10, 2), (10, 10, 2)]
    assert [_xyz(s["pose"]["position"]) for s in path["spheres"]] == [
        (0, 0, 2),
        (0, 10, 2),
        (10, 10, 2),
    ]
    assert [t["text"] for t in path["texts"]] == ["start", "a 90°", "end"]
    for name in ("W", "A1"):
        assert len(ents[f"v1/conductor/{name}"]["lines"]) == 1
    span = ents["v1/conductor/A1"]["lines"][0]["points"]
    assert _xyz(span[0]) == pytest.approx((1.0, 0.0, 12.0))
    assert _xyz(span[-1]) == pytest.approx((1.0, 60.0, 12.0))
    assert min(p["z"] for p in span) == pytest.approx(10.5, abs=1e-3)
    (cube,) = ents["v1/tower/T0"]["cubes"]
    # Base at (20, 20) on the ground, 12 m high: centre 6 m up; north extent 2 along y.
    assert _xyz(cube["pose"]["position"]) == (20, 20, 6)
    assert _xyz(cube["size"]) == (4, 2, 12)
    # A new plan first deletes everything the topic drew (type All = 1).
    assert decode_message(scene.plan_scene(_plan(), "v1", 0))["deletions"][0]["type"] == 1


# ------------------------------------------------------------------------------ live


STATE = {
    "t_s": 40.0,
    "pos_ned_m": [5.0, 0.0, -2.0],
    "vel_ned_m_s": [3.0, 4.0, 0.0],
    "attitude_rad": [0.0, 0.0, math.pi / 2],
    "mode": "GUIDED",
    "armed": True,
    "phase": "FOLLOW",
}
GUIDANCE = {
    "t_s": 40.0,
    "segment": 1,
    "los_ned_m": [6.0, 0.0, -2.0],
    "acceptance_radius_m": 0.8,
    "d_e_m": 0.0,
    "h_e_m": 0.0,
}


def test_pose_is_the_state_in_the_scene_frame() -> None:
    pose = decode_message(scene.pose_in_frame(STATE, 7))
    assert pose["frame_id"] == "world"
    assert _xyz(pose["pose"]["position"]) == (0.0, 5.0, 2.0)
    assert _quat(pose["pose"]["orientation"]) == pytest.approx((0, 0, 0, 1), abs=1e-12)
    tf = decode_message(scene.body_transform(STATE, "v1", 7))
    assert (tf["parent_frame_id"], tf["child_frame_id"]) == ("world", "v1")
    assert _xyz(tf["translation"]) == (0.0, 5.0, 2.0)
    assert scene.pose_in_frame({"pos_ned_m": None}, 7) is None


def test_live_scene_robot_los_acceptance_circle_and_clearance() -> None:
    geometry = scene.plan_geometry(_plan(WIRE))
    ents = _entities(scene.live_scene(STATE, GUIDANCE, geometry, "v1", 0))
    assert set(ents) == {"v1/robot", "v1/los", "v1/acceptance", "v1/clearance"}
    assert _xyz(ents["v1/robot"]["cubes"][0]["pose"]["position"]) == (0.0, 5.0, 2.0)
    assert ents["v1/robot"]["texts"][0]["text"] == "v1"
    assert _xyz(ents["v1/los"]["spheres"][0]["pose"]["position"]) == (0.0, 6.0, 2.0)
    # Segment 1 ends at waypoint 2, (10, 0, -2) NED: (0, 10, 2) in the scene; radius 0.8 m.
    acc = ents["v1/acceptance"]
    assert _xyz(acc["spheres"][0]["pose"]["position"]) == (0.0, 10.0, 2.0)
    assert _xyz(acc["spheres"][0]["size"]) == pytest.approx((1.6, 1.6, 1.6))
    ring = acc["lines"][0]
    assert ring.get("type") == 1  # LineLoop
    assert len(ring["points"]) == scene.RING_POINTS
    for p in ring["points"]:
        x, y, z = _xyz(p)
        assert math.hypot(x - 0.0, y - 10.0) == pytest.approx(0.8)
        assert z == pytest.approx(2.0)
    # The wire runs 3 m east at the robot's height: clearance 3 m, the line drawn to it.
    clear = ents["v1/clearance"]
    assert clear["texts"][0]["text"] == "3.00 m to W"
    assert {m["key"]: m["value"] for m in clear["metadata"]} == {
        "clearance_m": "3.000",
        "nearest": "W",
    }
    # Drawn to the nearest drawn point of the wire, its first (0, 3, -2): (3, 0, 2).
    assert [_xyz(p) for p in clear["lines"][0]["points"]] == [(0.0, 5.0, 2.0), (3.0, 0.0, 2.0)]


def test_the_clearance_line_to_a_tower_ends_on_its_box() -> None:
    # Box T0: north 19..21, east 18..22, down -12..0; the robot 3 m north of it, 5 m up.
    geometry = scene.plan_geometry(_plan(TOWER))
    robot = {**STATE, "pos_ned_m": [24.0, 20.0, -5.0]}
    clear = _entities(scene.live_scene(robot, None, geometry, "v1", 0))["v1/clearance"]
    assert clear["texts"][0]["text"] == "3.00 m to T0"
    assert [_xyz(p) for p in clear["lines"][0]["points"]] == [(20.0, 24.0, 5.0), (20.0, 21.0, 5.0)]


def test_live_scene_without_plan_or_guidance_has_the_robot_only() -> None:
    update = decode_message(scene.live_scene(STATE, None, scene.PlanGeometry(), "v1", 0))
    assert [e["id"] for e in update["entities"]] == ["v1/robot"]
    # What the previous update showed goes first (type All = 1): nothing lingers.
    assert [d["type"] for d in update["deletions"]] == [1]


def test_state_series_adds_speed_altitude_and_clearance() -> None:
    out = scene.state_series(STATE, scene.plan_geometry(_plan(WIRE)))
    assert out["speed_m_s"] == pytest.approx(5.0)
    assert out["alt_m"] == 2.0
    assert out["clearance_m"] == pytest.approx(3.0)
    assert out["nearest"] == "W"
    assert out["phase"] == "FOLLOW"
    bare = scene.state_series({"t_s": 1.0}, scene.PlanGeometry())
    assert (bare["speed_m_s"], bare["alt_m"], bare["clearance_m"]) == (None, None, None)


def test_an_event_is_a_log_line() -> None:
    event = {"event": "clearance", "detail": "1.20 m from A1: braking and holding"}
    log = decode_message(scene.event_log(event, "v1", 0))
    assert log["message"] == "clearance: 1.20 m from A1: braking and holding"
    assert log["name"] == "v1"
    assert log["level"] == 3  # Warning
    info = decode_message(scene.event_log({"event": "waypoint", "detail": "reached 2"}, "v1", 0))
    assert info["level"] == 2  # Info


# ------------------------------------------------------------------------------ layout


def test_the_shipped_layout_is_the_generated_one_and_names_only_our_topics() -> None:
    shipped = (ROOT / "config/foxglove/fplir-layout.json").read_text(encoding="utf-8")
    assert shipped == layout_json(), "regenerate: python -m fplir_companion.telemetry.layout"
    topics = layout_topics(json.loads(shipped))
    ours = {scene.topic("fplir1", n) for n in scene.TOPIC_NAMES}
    assert topics <= ours
    for name in (scene.SCENE, scene.LIVE, scene.TRACE, scene.POSE):
        assert scene.topic("fplir1", name) in topics
    for name in (scene.STATE, scene.GUIDANCE, scene.LOG):
        assert scene.topic("fplir1", name) in topics


# ------------------------------------------------------------------------------ channels


def test_scene_channels_log_every_topic_into_an_mcap_file(tmp_path: Path) -> None:
    """What a flight-log writer gets from ``SceneChannels``: the same topics, decodable."""
    ctx = foxglove.Context()
    out = tmp_path / "flight.mcap"
    clock = iter(range(1_000, 10_000_000, 1_000))
    writer = foxglove.open_mcap(out, context=ctx)
    ch = SceneChannels(ctx, "v1", clock_ns=lambda: next(clock))
    ch.on_plan(_plan(WIRE, TOWER))
    for k in range(30):  # 3 s of vehicle time at 10 Hz
        t_s = 40.0 + 0.1 * k
        ch.on_state({**STATE, "t_s": t_s, "pos_ned_m": [5.0 + 0.1 * k, 0.0, -2.0]})
        ch.on_guidance({**GUIDANCE, "t_s": t_s})
    ch.on_event({"t_s": 43.0, "event": "done", "detail": "last waypoint"})
    writer.close()

    per_topic: dict[str, list[tuple[Any, bytes]]] = {}
    with out.open("rb") as f:
        for schema, channel, message in make_reader(f).iter_messages():
            per_topic.setdefault(channel.topic, []).append((schema, message.data))
    assert set(per_topic) == {scene.topic("v1", n) for n in scene.TOPIC_NAMES}
    assert len(per_topic["/fplir/v1/state"]) == 30
    assert len(per_topic["/fplir/v1/pose"]) == 30
    # The plan once at the start, then again each PLAN_REPEAT_S (1 s) of vehicle time.
    assert len(per_topic["/fplir/v1/scene"]) == 4
    schema, data = per_topic["/fplir/v1/scene"][0]
    ents = Schema(schema.data).decode(schema.name, data)["entities"]
    assert sorted(e["id"] for e in ents) == ["v1/conductor/W", "v1/path", "v1/tower/T0"]
    schema, data = per_topic["/fplir/v1/pose"][-1]
    pose = Schema(schema.data).decode(schema.name, data)
    assert _xyz(pose["pose"]["position"]) == pytest.approx((0.0, 7.9, 2.0))
    state = json.loads(per_topic["/fplir/v1/state"][-1][1])
    assert state["clearance_m"] == pytest.approx(3.0)
    # The trace: one piece growing with every state (2 points and on), after the plan's reset.
    schema, data = per_topic["/fplir/v1/trace"][-1]
    (piece,) = Schema(schema.data).decode(schema.name, data)["entities"]
    assert piece["id"] == "v1/trace/0"
    assert len(piece["lines"][0]["points"]) == 30
    assert json.loads(per_topic["/fplir/v1/events"][0][1])["event"] == "done"


# ------------------------------------------------------------------------------ publisher


class _Sink:
    def __init__(self) -> None:
        self.got: list[tuple[str, bytes]] = []

    def put(self, channel: str, data: bytes) -> None:
        self.got.append((channel, data))

    def close(self) -> None:
        pass


def test_set_plan_keeps_the_reply_and_announces_it() -> None:
    sink = _Sink()
    tel = QueuedTelemetry("v1", lambda _s: sink, QueueOptions(close_timeout_s=1.0))
    assert tel.plan_reply() is None
    tel.set_plan(_plan(WIRE))
    reply = tel.plan_reply()
    tel.close()
    assert reply is not None
    body = json.loads(reply)
    assert body["vehicle_id"] == "v1" and body["path"]["labels"] == ["start", "a", "end"]
    (channel, data), *_ = sink.got
    event = json.loads(data)
    assert channel == "events"
    assert (event["event"], event["t_s"]) == ("plan", 12.5)
    assert event["detail"] == "square: 3 waypoints, 1 conductors, 0 towers"


def test_null_telemetry_keeps_the_plan() -> None:
    tel = NullTelemetry()
    tel.set_plan(_plan())
    assert tel.plan["path"]["name"] == "square"
