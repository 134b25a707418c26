"""Telemetry payloads as Foxglove messages: the 3-D scene, the pose and the time series.

One conversion for every consumer: the live bridge (``watch --foxglove``) and a flight log
written through foxglove-sdk log the same topics with the same messages, so that the layout
shipped in ``config/foxglove/fplir-layout.json`` shows either. Pure: no clock, no I/O; the
stamp of every message is an argument.

Topics, one set per vehicle (``topic(vehicle_id, name)``)::

    /fplir/<id>/scene     SceneUpdate: the plan (path, waypoints, labels, conductors, towers)
    /fplir/<id>/live      SceneUpdate: robot, LOS point, acceptance circle, clearance
    /fplir/<id>/trace     SceneUpdate: the flown trace, in pieces of TRACE_PIECE_POINTS
    /fplir/<id>/pose      PoseInFrame: the robot's pose
    /fplir/<id>/tf        FrameTransform: world -> <id> (the body), to follow the robot
    /fplir/<id>/state     JSON: the state payload, plus speed_m_s, alt_m, clearance_m, nearest
    /fplir/<id>/guidance  JSON: the guidance payload
    /fplir/<id>/events    JSON: the event payloads
    /fplir/<id>/log       Log: the events as log lines

Axes: the project is local NED; Foxglove's 3-D panel is z-up. Positions are converted here,
once, to the scene frame ``world`` = ENU about the same origin: x = east, y = north,
z = up = -down (``ned_to_scene``). Every scene message is in ``world``, so the layout needs
no transform and no frame setting; attitudes become the body's FLU axes in ``world``
(``attitude_quaternion``), and ``/fplir/<id>/tf`` places the frame ``<id>`` (body, FLU) in
``world``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from foxglove.messages import (
    ArrowPrimitive,
    Color,
    CubePrimitive,
    FrameTransform,
    KeyValuePair,
    LinePrimitive,
    LinePrimitiveLineType,
    Log,
    LogLevel,
    Point3,
    Pose,
    PoseInFrame,
    Quaternion,
    SceneEntity,
    SceneEntityDeletion,
    SceneEntityDeletionType,
    SceneUpdate,
    SpherePrimitive,
    TextPrimitive,
    Timestamp,
    Vector3,
)

from fplir_companion.guidance.conductors import Conductor, Obstacle, Tower, clearance_m
from fplir_companion.guidance.vec import Vec3
from fplir_companion.telemetry.plan import conductor_points, plan_obstacles, plan_waypoints

#: The scene's one frame: ENU about the local NED origin (x east, y north, z up).
WORLD_FRAME = "world"

SCENE = "scene"
LIVE = "live"
TRACE = "trace"
POSE = "pose"
TF = "tf"
STATE = "state"
GUIDANCE = "guidance"
EVENTS = "events"
LOG = "log"
#: Every topic name of a vehicle, in the order the channels are created.
TOPIC_NAMES: tuple[str, ...] = (SCENE, LIVE, TRACE, POSE, TF, STATE, GUIDANCE, EVENTS, LOG)

#: Points per trace piece: one SceneEntity grows to this many, then the next one starts
#: (sharing the last point), so that a message stays small however long the flight.
TRACE_PIECE_POINTS = 100
#: Points of the acceptance circle's ring.
RING_POINTS = 48
#: Events shown as warnings in the Log panel: the failsafes (``mission.logic``), a refused
#: join, the hand-over lost, stale positions and a lost autopilot heartbeat.
WARNING_EVENTS = frozenset(
    {
        "clearance",
        "following_error",
        "join_diverging",
        "non_finite",
        "join_refused",
        "handover_lost",
        "telemetry_stale",
        "heartbeat_lost",
    }
)

_PATH_COLOR = (1.0, 0.6, 0.0, 1.0)
_WAYPOINT_COLOR = (1.0, 0.6, 0.0, 1.0)
_LABEL_COLOR = (1.0, 1.0, 1.0, 1.0)
_CONDUCTOR_COLOR = (0.2, 0.6, 1.0, 1.0)
_TOWER_COLOR = (0.6, 0.6, 0.6, 0.6)
_ROBOT_COLOR = (0.9, 0.1, 0.1, 1.0)
_TRACE_COLOR = (0.9, 0.1, 0.1, 0.8)
_LOS_COLOR = (0.1, 0.9, 0.2, 1.0)
_ACCEPT_COLOR = (1.0, 1.0, 0.0, 0.15)
_RING_COLOR = (1.0, 1.0, 0.0, 0.9)
_CLEARANCE_COLOR = (1.0, 0.2, 1.0, 1.0)

WAYPOINT_DIAMETER_M = 0.3
ROBOT_SIZE_M = (0.9, 0.9, 0.3)
LOS_DIAMETER_M = 0.2


def topic(vehicle_id: str, name: str) -> str:
    """``/fplir/<vehicle_id>/<name>``."""
    return f"/fplir/{vehicle_id}/{name}"


# --------------------------------------------------------------------------------------------
# axes


def ned_to_scene(p: Sequence[float]) -> Vec3:
    """A local NED position (m) in the scene frame ``world``: (east, north, up)."""
    return (float(p[1]), float(p[0]), -float(p[2]))


def attitude_quaternion(
    roll_rad: float, pitch_rad: float, yaw_rad: float
) -> tuple[float, float, float, float]:
    """The body's FLU axes in ``world`` (ENU) as a quaternion (x, y, z, w).

    The autopilot's attitude is the body's FRD axes in NED (Z-Y-X Euler angles, yaw clockwise
    from north). With T the NED → ENU swap and F = diag(1, -1, -1) the FRD → FLU flip, the
    rotation in the scene is T · R_ned_frd · F. Yaw 0 (facing north) is +90° about z in ENU.
    """
    cr, sr = math.cos(roll_rad), math.sin(roll_rad)
    cp, sp = math.cos(pitch_rad), math.sin(pitch_rad)
    cy, sy = math.cos(yaw_rad), math.sin(yaw_rad)
    # R_ned_frd (rows: N, E, D; columns: body F, R, D).
    r = (
        (cp * cy, sr * sp * cy - cr * sy, cr * sp * cy + sr * sy),
        (cp * sy, sr * sp * sy + cr * cy, cr * sp * sy - sr * cy),
        (-sp, sr * cp, cr * cp),
    )
    # T swaps the rows N, E and negates D; F negates the columns R and D.
    rows = (r[1], r[0], tuple(-v for v in r[2]))
    m = tuple((row[0], -row[1], -row[2]) for row in rows)
    return _matrix_quaternion(m)


def _matrix_quaternion(m: Sequence[Sequence[float]]) -> tuple[float, float, float, float]:
    """(x, y, z, w) of a rotation matrix, w >= 0 (Shepperd's method)."""
    trace = m[0][0] + m[1][1] + m[2][2]
    if trace > 0.0:
        s = 2.0 * math.sqrt(1.0 + trace)
        w, x = 0.25 * s, (m[2][1] - m[1][2]) / s
        y, z = (m[0][2] - m[2][0]) / s, (m[1][0] - m[0][1]) / s
    elif m[0][0] > m[1][1] and m[0][0] > m[2][2]:
        s = 2.0 * math.sqrt(1.0 + m[0][0] - m[1][1] - m[2][2])
        w, x = (m[2][1] - m[1][2]) / s, 0.25 * s
        y, z = (m[0][1] + m[1][0]) / s, (m[0][2] + m[2][0]) / s
    elif m[1][1] > m[2][2]:
        s = 2.0 * math.sqrt(1.0 + m[1][1] - m[0][0] - m[2][2])
        w, x = (m[0][2] - m[2][0]) / s, (m[0][1] + m[1][0]) / s
        y, z = 0.25 * s, (m[1][2] + m[2][1]) / s
    else:
        s = 2.0 * math.sqrt(1.0 + m[2][2] - m[0][0] - m[1][1])
        w, x = (m[1][0] - m[0][1]) / s, (m[0][2] + m[2][0]) / s
        y, z = (m[1][2] + m[2][1]) / s, 0.25 * s
    if w < 0.0:
        x, y, z, w = -x, -y, -z, -w
    return (x, y, z, w)


# --------------------------------------------------------------------------------------------
# small builders


def delete_all(stamp_ns: int) -> SceneEntityDeletion:
    """Delete every entity the topic drew before (a new plan, a new trace)."""
    return SceneEntityDeletion(timestamp=stamp(stamp_ns), type=SceneEntityDeletionType.All)


def stamp(stamp_ns: int) -> Timestamp:
    """A Foxglove timestamp of ``stamp_ns`` (ns)."""
    sec, nsec = divmod(int(stamp_ns), 1_000_000_000)
    return Timestamp(sec, nsec)


def _color(rgba: tuple[float, float, float, float]) -> Color:
    return Color(r=rgba[0], g=rgba[1], b=rgba[2], a=rgba[3])


def _point(p: Vec3) -> Point3:
    return Point3(x=p[0], y=p[1], z=p[2])


def _pose(p: Vec3, q: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)) -> Pose:
    return Pose(
        position=Vector3(x=p[0], y=p[1], z=p[2]),
        orientation=Quaternion(x=q[0], y=q[1], z=q[2], w=q[3]),
    )


def _line(
    points: Sequence[Vec3],
    rgba: tuple[float, float, float, float],
    thickness_px: float = 3.0,
    loop: bool = False,
) -> LinePrimitive:
    kind = LinePrimitiveLineType.LineLoop if loop else LinePrimitiveLineType.LineStrip
    return LinePrimitive(
        type=kind,
        pose=_pose((0.0, 0.0, 0.0)),
        thickness=thickness_px,
        scale_invariant=True,
        points=[_point(p) for p in points],
        color=_color(rgba),
    )


def _text(p: Vec3, text: str, size_px: float = 14.0) -> TextPrimitive:
    return TextPrimitive(
        pose=_pose(p),
        billboard=True,
        font_size=size_px,
        scale_invariant=True,
        color=_color(_LABEL_COLOR),
        text=text,
    )


def _sphere(p: Vec3, diameter_m: float, rgba: tuple[float, float, float, float]) -> SpherePrimitive:
    return SpherePrimitive(
        pose=_pose(p),
        size=Vector3(x=diameter_m, y=diameter_m, z=diameter_m),
        color=_color(rgba),
    )


def _entity(
    stamp_ns: int, entity_id: str, metadata: Mapping[str, str] | None = None, **prims: Any
) -> SceneEntity:
    return SceneEntity(
        timestamp=stamp(stamp_ns),
        frame_id=WORLD_FRAME,
        id=entity_id,
        metadata=[KeyValuePair(key=k, value=v) for k, v in (metadata or {}).items()],
        **prims,
    )


def finite_number(x: Any) -> float | None:
    """``x`` as a float when it is a finite number (not a bool), else None."""
    if isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x):
        return float(x)
    return None


def finite_vec3(x: Any) -> Vec3 | None:
    """``x`` as a 3-vector when it is a list of three finite numbers, else None."""
    if isinstance(x, list | tuple) and len(x) == 3:
        a, b, c = (finite_number(v) for v in x)
        if a is not None and b is not None and c is not None:
            return (a, b, c)
    return None


# --------------------------------------------------------------------------------------------
# the plan


@dataclass(frozen=True)
class PlanGeometry:
    """What the live scene needs of a plan: waypoints, obstacles and their drawn points.

    Attributes
    ----------
    waypoints_ned_m:
        The path's waypoints (local NED m).
    obstacles:
        Conductors and towers, for the exact clearance.
    drawn_ned_m:
        Per conductor name, the points it is drawn with; the clearance line ends at the
        nearest of them.
    """

    waypoints_ned_m: tuple[Vec3, ...] = ()
    obstacles: tuple[Obstacle, ...] = ()
    drawn_ned_m: Mapping[str, tuple[Vec3, ...]] | None = None


def plan_geometry(plan: Mapping[str, Any]) -> PlanGeometry:
    """The ``PlanGeometry`` of a ``plan`` payload."""
    obstacles = plan_obstacles(plan)
    drawn: dict[str, tuple[Vec3, ...]] = {}
    for ob in obstacles:
        if isinstance(ob, Conductor):
            drawn[ob.name] = tuple(conductor_points(ob))
    return PlanGeometry(tuple(plan_waypoints(plan)), obstacles, drawn)


def _mapping(x: Any) -> Mapping[str, Any]:
    return x if isinstance(x, Mapping) else {}


def _list(x: Any) -> list[Any]:
    return x if isinstance(x, list) else []


def entity_prefix(vehicle_id: str) -> str:
    """Scene entity ids start with the vehicle's id, so that vehicles share a 3-D panel."""
    return f"{vehicle_id}/"


def plan_scene(plan: Mapping[str, Any], vehicle_id: str, stamp_ns: int) -> SceneUpdate:
    """The plan as a scene: entity ``<id>/path`` (the path as one line, a sphere per waypoint
    and a label per waypoint: ``start``, ``a 81°`` ..., ``end``), one ``<id>/conductor/<name>``
    per conductor (one line through its drawn points) and one ``<id>/tower/<name>`` per tower
    (its box and its name). Replaces the vehicle's previous plan (all of its entities)."""
    pre = entity_prefix(vehicle_id)
    path = _mapping(plan.get("path"))
    wps = [ned_to_scene(p) for p in plan_waypoints(plan)]
    labels = _list(path.get("labels"))
    angles = _list(path.get("corner_angles_deg"))
    texts = []
    for i, p in enumerate(wps):
        label = str(labels[i]) if i < len(labels) else f"P{i + 1}"
        angle = finite_number(angles[i]) if i < len(angles) else None
        if 0 < i < len(wps) - 1 and angle is not None:
            label = f"{label} {angle:.0f}°"
        texts.append(_text((p[0], p[1], p[2] + 0.4), label))
    entities = []
    if wps:
        entities.append(
            _entity(
                stamp_ns,
                pre + "path",
                {"name": str(path.get("name", "")), "waypoints": str(len(wps))},
                lines=[_line(wps, _PATH_COLOR, 2.0)],
                spheres=[_sphere(p, WAYPOINT_DIAMETER_M, _WAYPOINT_COLOR) for p in wps],
                texts=texts,
            )
        )
    for c in plan.get("conductors") or []:
        if not isinstance(c, Mapping):
            continue
        pts = [ned_to_scene(p) for p in _points(c.get("points_ned_m"))]
        if len(pts) >= 2:
            name = str(c.get("name", ""))
            entities.append(
                _entity(
                    stamp_ns,
                    f"{pre}conductor/{name}",
                    {"name": name},
                    lines=[_line(pts, _CONDUCTOR_COLOR, 3.0)],
                )
            )
    for t in plan.get("towers") or []:
        if not isinstance(t, Mapping):
            continue
        base, size = finite_vec3(t.get("base_ned_m")), finite_vec3(t.get("size_m"))
        if base is None or size is None:
            continue
        name = str(t.get("name", ""))
        bx, by, bz = ned_to_scene(base)
        centre = (bx, by, bz + 0.5 * size[2])
        entities.append(
            _entity(
                stamp_ns,
                f"{pre}tower/{name}",
                {"name": name},
                # Extents: north along y, east along x in the scene.
                cubes=[
                    CubePrimitive(
                        pose=_pose(centre),
                        size=Vector3(x=size[1], y=size[0], z=size[2]),
                        color=_color(_TOWER_COLOR),
                    )
                ],
                texts=[_text((bx, by, bz + size[2] + 0.5), name)],
            )
        )
    # Deletions are applied before the entities of the same update: a plan with fewer
    # conductors leaves none of the previous ones behind.
    return SceneUpdate(deletions=[delete_all(stamp_ns)], entities=entities)


def _points(x: Any) -> list[Vec3]:
    if not isinstance(x, list):
        return []
    pts = [finite_vec3(p) for p in x]
    return [p for p in pts if p is not None]


# --------------------------------------------------------------------------------------------
# the robot


def state_pose(state: Mapping[str, Any]) -> tuple[Vec3, tuple[float, float, float, float]] | None:
    """The robot's position and orientation in ``world`` from a ``state`` payload; None
    without a position. No attitude yet: level, facing north."""
    pos = finite_vec3(state.get("pos_ned_m"))
    if pos is None:
        return None
    att = finite_vec3(state.get("attitude_rad"))
    q = attitude_quaternion(*(att or (0.0, 0.0, 0.0)))
    return ned_to_scene(pos), q


def pose_in_frame(state: Mapping[str, Any], stamp_ns: int) -> PoseInFrame | None:
    """The robot's pose in ``world``; None without a position."""
    pq = state_pose(state)
    if pq is None:
        return None
    return PoseInFrame(timestamp=stamp(stamp_ns), frame_id=WORLD_FRAME, pose=_pose(*pq))


def body_transform(
    state: Mapping[str, Any], vehicle_id: str, stamp_ns: int
) -> FrameTransform | None:
    """``world`` → ``<vehicle_id>`` (the body, FLU); None without a position."""
    pq = state_pose(state)
    if pq is None:
        return None
    (x, y, z), (qx, qy, qz, qw) = pq
    return FrameTransform(
        timestamp=stamp(stamp_ns),
        parent_frame_id=WORLD_FRAME,
        child_frame_id=vehicle_id,
        translation=Vector3(x=x, y=y, z=z),
        rotation=Quaternion(x=qx, y=qy, z=qz, w=qw),
    )


def nearest_obstacle(
    geometry: PlanGeometry, pos_ned_m: Vec3
) -> tuple[float, str, Vec3 | None] | None:
    """(clearance m, name of the nearest obstacle, a point of it to draw the line to) from
    ``pos_ned_m``; None without obstacles. The distance is exact
    (``guidance.conductors.clearance_m``); the point is the nearest point of a tower's box,
    or the nearest drawn point of a conductor (a catenary's within half a sampling step)."""
    if not geometry.obstacles:
        return None
    d, name = clearance_m(geometry.obstacles, pos_ned_m)
    ob = next(o for o in geometry.obstacles if o.name == name)
    if isinstance(ob, Tower):
        lo, hi = ob.box_ned_m
        at: Vec3 | None = (
            min(max(pos_ned_m[0], lo[0]), hi[0]),
            min(max(pos_ned_m[1], lo[1]), hi[1]),
            min(max(pos_ned_m[2], lo[2]), hi[2]),
        )
    else:
        drawn = (geometry.drawn_ned_m or {}).get(name, ())
        at = min(drawn, key=lambda p: math.dist(p, pos_ned_m)) if drawn else None
    return d, name, at


def segment_end(geometry: PlanGeometry, guidance: Mapping[str, Any]) -> Vec3 | None:
    """The waypoint ending the guidance's segment (segments count from 1), or None."""
    seg = guidance.get("segment")
    if not isinstance(seg, int) or isinstance(seg, bool):
        return None
    if 1 <= seg < len(geometry.waypoints_ned_m):
        return geometry.waypoints_ned_m[seg]
    return None


def ring(centre: Vec3, radius_m: float, n: int = RING_POINTS) -> list[Vec3]:
    """``n`` points of the horizontal circle of ``radius_m`` about ``centre`` (scene frame)."""
    cx, cy, cz = centre
    return [
        (
            cx + radius_m * math.cos(2 * math.pi * k / n),
            cy + radius_m * math.sin(2 * math.pi * k / n),
            cz,
        )
        for k in range(n)
    ]


def live_scene(
    state: Mapping[str, Any] | None,
    guidance: Mapping[str, Any] | None,
    geometry: PlanGeometry,
    vehicle_id: str,
    stamp_ns: int,
) -> SceneUpdate:
    """The moving part of the scene: ``<id>/robot`` (a box at the pose, an arrow along its
    nose, its id), ``<id>/los`` (the LOS point and the line to it), ``<id>/acceptance`` (a
    translucent sphere of the acceptance radius about the waypoint ending the segment, and its
    horizontal ring) and ``<id>/clearance`` (a line to the nearest obstacle and its distance).
    An entity whose data is missing is left out; each update replaces the previous one whole."""
    pre = entity_prefix(vehicle_id)
    entities = []
    pq = state_pose(state) if state is not None else None
    pos_ned = finite_vec3(state.get("pos_ned_m")) if state is not None else None
    if pq is not None:
        p, q = pq
        entities.append(
            _entity(
                stamp_ns,
                pre + "robot",
                cubes=[
                    CubePrimitive(
                        pose=_pose(p, q),
                        size=Vector3(x=ROBOT_SIZE_M[0], y=ROBOT_SIZE_M[1], z=ROBOT_SIZE_M[2]),
                        color=_color(_ROBOT_COLOR),
                    )
                ],
                arrows=[
                    ArrowPrimitive(
                        pose=_pose(p, q),
                        shaft_length=0.8,
                        shaft_diameter=0.06,
                        head_length=0.25,
                        head_diameter=0.15,
                        color=_color(_ROBOT_COLOR),
                    )
                ],
                texts=[_text((p[0], p[1], p[2] + 0.6), vehicle_id)],
            )
        )
    if guidance is not None:
        los = finite_vec3(guidance.get("los_ned_m"))
        if los is not None:
            los_w = ned_to_scene(los)
            lines = [_line([pq[0], los_w], _LOS_COLOR, 2.0)] if pq is not None else []
            entities.append(
                _entity(
                    stamp_ns,
                    pre + "los",
                    spheres=[_sphere(los_w, LOS_DIAMETER_M, _LOS_COLOR)],
                    lines=lines,
                )
            )
        radius = finite_number(guidance.get("acceptance_radius_m"))
        wp = segment_end(geometry, guidance)
        if radius is not None and radius > 0.0 and wp is not None:
            c = ned_to_scene(wp)
            entities.append(
                _entity(
                    stamp_ns,
                    pre + "acceptance",
                    {"radius_m": f"{radius:.3f}"},
                    spheres=[_sphere(c, 2.0 * radius, _ACCEPT_COLOR)],
                    lines=[_line(ring(c, radius), _RING_COLOR, 2.0, loop=True)],
                )
            )
    if pos_ned is not None and pq is not None:
        near = nearest_obstacle(geometry, pos_ned)
        if near is not None:
            d, name, at = near
            lines = []
            mid = pq[0]
            if at is not None:
                at_w = ned_to_scene(at)
                lines = [_line([pq[0], at_w], _CLEARANCE_COLOR, 2.0)]
                mid = (0.5 * (mid[0] + at_w[0]), 0.5 * (mid[1] + at_w[1]), 0.5 * (mid[2] + at_w[2]))
            entities.append(
                _entity(
                    stamp_ns,
                    pre + "clearance",
                    {"clearance_m": f"{d:.3f}", "nearest": name},
                    lines=lines,
                    texts=[_text(mid, f"{d:.2f} m to {name}")],
                )
            )
    # Everything the topic showed is replaced: an entity left out (guidance stopped, the plan
    # gone) does not linger where it last was.
    return SceneUpdate(deletions=[delete_all(stamp_ns)], entities=entities)


def trace_piece(
    vehicle_id: str, index: int, points_ned_m: Sequence[Vec3], stamp_ns: int
) -> SceneUpdate:
    """Piece ``index`` (from 0) of the flown trace: entity ``<id>/trace/<index>``, one line."""
    return SceneUpdate(
        entities=[
            _entity(
                stamp_ns,
                f"{entity_prefix(vehicle_id)}trace/{index}",
                lines=[_line([ned_to_scene(p) for p in points_ned_m], _TRACE_COLOR, 2.0)],
            )
        ]
    )


# --------------------------------------------------------------------------------------------
# time series


def state_series(state: Mapping[str, Any], geometry: PlanGeometry) -> dict[str, Any]:
    """The ``state`` payload plus what the plots need: ``speed_m_s`` (|vel_ned_m_s|),
    ``alt_m`` (-down), ``clearance_m`` and ``nearest`` (None without obstacles or position)."""
    out = dict(state)
    vel = finite_vec3(state.get("vel_ned_m_s"))
    pos = finite_vec3(state.get("pos_ned_m"))
    out["speed_m_s"] = None if vel is None else math.sqrt(sum(v * v for v in vel))
    out["alt_m"] = None if pos is None else -pos[2]
    near = nearest_obstacle(geometry, pos) if pos is not None else None
    out["clearance_m"] = None if near is None else near[0]
    out["nearest"] = None if near is None else near[1]
    return out


def guidance_series(guidance: Mapping[str, Any]) -> dict[str, Any]:
    """The ``guidance`` payload as it is (d_e_m, h_e_m, segment from 1, ...)."""
    return dict(guidance)


def event_log(event: Mapping[str, Any], vehicle_id: str, stamp_ns: int) -> Log:
    """An event as a Log line: ``<event>: <detail>``, named after the vehicle."""
    name = str(event.get("event", "event"))
    detail = event.get("detail")
    level = LogLevel.Warning if name in WARNING_EVENTS else LogLevel.Info
    return Log(
        timestamp=stamp(stamp_ns),
        level=level,
        message=f"{name}: {detail}" if detail else name,
        name=vehicle_id,
    )


#: JSON schemas of the time-series channels (the fields the layout plots).
STATE_SCHEMA: dict[str, Any] = {
    "type": "object",
    "properties": {
        "t_s": {"type": "number"},
        "vehicle_id": {"type": "string"},
        "pos_ned_m": {"type": "array", "items": {"type": "number"}},
        "vel_ned_m_s": {"type": "array", "items": {"type": "number"}},
        "attitude_rad": {"type": ["array", "null"], "items": {"type": "number"}},
        "mode": {"type": "string"},
        "armed": {"type": "boolean"},
        "phase": {"type": "string"},
        "speed_m_s": {"type": ["number", "null"]},
        "alt_m": {"type": ["number", "null"]},
        "clearance_m": {"type": ["number", "null"]},
        "nearest": {"type": ["string", "null"]},
    },
}
GUIDANCE_SCHEMA: dict[str, Any] = {
    "type": "object",
    "properties": {
        "t_s": {"type": "number"},
        "vehicle_id": {"type": "string"},
        "segment": {"type": "integer"},
        "d_e_m": {"type": ["number", "null"]},
        "h_e_m": {"type": ["number", "null"]},
        "psi_e_rad": {"type": ["number", "null"]},
        "gamma_e_rad": {"type": ["number", "null"]},
        "acceptance_radius_m": {"type": ["number", "null"]},
        "dist_to_wp_m": {"type": ["number", "null"]},
        "proj_ned_m": {"type": "array", "items": {"type": "number"}},
        "los_ned_m": {"type": "array", "items": {"type": "number"}},
        "vel_sp_ned_m_s": {"type": "array", "items": {"type": "number"}},
        "accel_sp_ned_m_s2": {"type": "array", "items": {"type": "number"}},
        "yaw_sp_rad": {"type": ["number", "null"]},
        "pos_sp_ned_m": {"type": ["array", "null"], "items": {"type": "number"}},
    },
}
EVENTS_SCHEMA: dict[str, Any] = {
    "type": "object",
    "properties": {
        "t_s": {"type": "number"},
        "vehicle_id": {"type": "string"},
        "event": {"type": "string"},
        "detail": {"type": "string"},
    },
}
