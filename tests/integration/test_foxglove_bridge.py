"""``watch --foxglove`` seen by a client speaking the Foxglove WebSocket protocol.

A vehicle's real zenoh publisher (peer mode, a free loopback port) sets its plan and publishes
state and guidance at 20 Hz of vehicle time; ``fplir-companion watch --connect <it>
--foxglove 127.0.0.1:<free port>`` runs as a child process; the test connects with the
``websockets`` package, reads ``serverInfo`` and ``advertise``, subscribes to every channel of
the vehicle and decodes the binary message frames (opcode 1: subscription id, log time,
payload): protobuf through the schema the advertisement carries, JSON as JSON. It asserts
what the scene holds (one line per conductor, the waypoints, the labels), that the pose is the
published position in the scene's frame, the rate per second of the vehicle's time, and that a
new plan reaches the scene; and, in-process, that a plan query that hangs holds nothing up.
Every wait is bounded; the child is ended in ``finally``.
"""

from __future__ import annotations

import asyncio
import base64
import contextlib
import itertools
import json
import math
import os
import queue
import socket
import struct
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import pytest
import websockets

from fplir_companion.guidance.conductors import Conductor, Tower
from fplir_companion.guidance.path import WaypointPath
from fplir_companion.sim.sitl_process import free_tcp_port
from fplir_companion.telemetry import scene
from fplir_companion.telemetry.bridge import FoxgloveBridge
from fplir_companion.telemetry.plan import plan_payload
from fplir_companion.telemetry.publisher import ZenohTelemetry
from tests.integration.waits import wait_until_blocking
from tests.integration.zenoh_helpers import free_endpoint, peer_config
from tests.protobuf_wire import Schema

pytestmark = [pytest.mark.integration, pytest.mark.timeout(120)]

ROOT = Path(__file__).resolve().parents[2]
VEHICLE = "fox1"
SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]
#: The vehicle's publication period (s of its time).
PERIOD_S = 0.05

PATH = WaypointPath("square", ((0.0, 0.0, -2.0), (10.0, 0.0, -2.0), (10.0, 10.0, -2.0)))
OBSTACLES = (
    Conductor("phase-A", ((0.0, 4.0, -6.0), (60.0, 4.0, -6.0)), sag_m=1.0),
    Conductor("phase-B", ((0.0, 6.0, -6.0), (60.0, 6.0, -6.0)), sag_m=1.0),
    Conductor("earth", ((0.0, 5.0, -8.0), (30.0, 5.0, -8.0), (60.0, 5.0, -8.0))),
    Tower("T0", (0.0, 5.0, 0.0), (1.0, 3.0, 8.0)),
)
NEW_PATH = WaypointPath(
    "zigzag",
    ((0.0, 0.0, -2.0), (5.0, 2.0, -2.0), (10.0, 0.0, -2.0), (15.0, 2.0, -2.0)),
)


def position(t_s: float, east_m: float = 0.2) -> list[float]:
    """Where a vehicle is at ``t_s``: along the first leg at 0.5 m/s, ``east_m`` off it."""
    return [0.5 * t_s, east_m, -2.0]


# ------------------------------------------------------------------------------ the vehicle


@dataclass
class Vehicle:
    tel: ZenohTelemetry
    east_m: float = 0.2
    stop: threading.Event = field(default_factory=threading.Event)

    def fly(self) -> threading.Thread:
        """Publish state and guidance at 20 Hz of vehicle time until ``stop``."""

        def run() -> None:
            k = 0
            while not self.stop.is_set():
                t_s = round(k * PERIOD_S, 6)
                pos = position(t_s, self.east_m)
                self.tel.publish_state(
                    {
                        "t_s": t_s,
                        "pos_ned_m": pos,
                        "vel_ned_m_s": [0.5, 0.0, 0.0],
                        "attitude_rad": [0.0, 0.0, 0.0],
                        "mode": "GUIDED",
                        "armed": True,
                        "phase": "FOLLOW",
                    }
                )
                self.tel.publish_guidance(
                    {
                        "t_s": t_s,
                        "segment": 1,
                        "los_ned_m": [pos[0] + 1.0, 0.0, -2.0],
                        "proj_ned_m": [pos[0], 0.0, -2.0],
                        "d_e_m": 0.2,
                        "h_e_m": 0.0,
                        "acceptance_radius_m": 0.75,
                    }
                )
                k += 1
                self.stop.wait(PERIOD_S)

        thread = threading.Thread(target=run, daemon=True)
        thread.start()
        return thread


@pytest.fixture
def endpoint() -> str:
    return free_endpoint()


@pytest.fixture
def vehicle(endpoint: str) -> Iterator[Vehicle]:
    tel = ZenohTelemetry.open(peer_config(endpoint), VEHICLE)
    tel.set_plan(plan_payload(PATH, OBSTACLES, VEHICLE, 0.0))
    v = Vehicle(tel)
    thread = v.fly()
    try:
        yield v
    finally:
        v.stop.set()
        thread.join(5.0)
        tel.close()


# ------------------------------------------------------------------------------ watch


class Lines:
    """The lines a child writes on a stream, read by a thread, for bounded waits."""

    def __init__(self, stream: IO[str]) -> None:
        self._q: queue.Queue[str] = queue.Queue()
        self.seen: list[str] = []
        self.thread = threading.Thread(target=self._read, args=(stream,), daemon=True)
        self.thread.start()

    def _read(self, stream: IO[str]) -> None:
        for line in stream:
            self._q.put(line.rstrip("\n"))

    def wait_for(self, pred: Callable[[str], bool], timeout_s: float) -> str:
        end = time.monotonic() + timeout_s
        while (left := end - time.monotonic()) > 0:
            try:
                line = self._q.get(timeout=left)
            except queue.Empty:
                break
            self.seen.append(line)
            if pred(line):
                return line
        pytest.fail(f"no such line within {timeout_s} s; seen: {self.seen}")


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(ROOT), env.get("PYTHONPATH")]))
    return env


@pytest.fixture
def watch(endpoint: str, vehicle: Vehicle) -> Iterator[int]:
    with watching(["--connect", endpoint]) as port:
        yield port


@contextlib.contextmanager
def watching(args: list[str]) -> Iterator[int]:
    """``watch <args> --foxglove 127.0.0.1:<free port>`` as a child; yields the port once the
    server is up."""
    port = free_tcp_port()
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "fplir_companion",
            "watch",
            *args,
            "--foxglove",
            f"127.0.0.1:{port}",
            "--duration",
            "90",
            "--refresh-hz",
            "0.5",
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        env=_env(),
        cwd=ROOT,
    )
    assert proc.stderr is not None
    lines = Lines(proc.stderr)
    try:
        line = lines.wait_for(lambda s: s.startswith("foxglove:"), 30.0)
        assert f"ws://127.0.0.1:{port}" in line
        assert f"ds=foxglove-websocket&ds.url=ws%3A%2F%2F127.0.0.1%3A{port}" in line
        assert "config/foxglove/fplir-layout.json" in line
        yield port
    finally:
        proc.terminate()
        try:
            proc.wait(10.0)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5.0)
        # The reader ends at the child's end of file; then the pipe can be closed.
        lines.thread.join(5.0)
        proc.stderr.close()


# ------------------------------------------------------------------------------ the client


@dataclass
class Received:
    """What the client got: the server's info, its channels, the messages per topic.

    Protobuf payloads are kept as received and decoded when first read (pure-Python decoding
    of every frame as it arrives would make the client the slowest link, and the server drops
    the oldest messages of a client that lags).
    """

    subprotocol: str | None = None
    server_info: dict[str, Any] = field(default_factory=dict)
    channels: dict[int, dict[str, Any]] = field(default_factory=dict)
    raw: dict[str, list[tuple[Callable[[bytes], Any], bytes]]] = field(default_factory=dict)
    decoded: dict[str, list[Any]] = field(default_factory=dict)

    def topic(self, name: str, vehicle_id: str = VEHICLE) -> list[Any]:
        key = scene.topic(vehicle_id, name)
        raw = self.raw.get(key, [])
        done = self.decoded.setdefault(key, [])
        done.extend(decode(data) for decode, data in raw[len(done) :])
        return done


class Client:
    """A Foxglove WebSocket client subscribing to every channel of the given vehicles."""

    def __init__(self, ws: Any, vehicles: tuple[str, ...] = (VEHICLE,)) -> None:
        self.ws = ws
        self.prefixes = tuple(f"/fplir/{v}/" for v in vehicles)
        self.got = Received(subprotocol=ws.subprotocol)
        self._schemas: dict[int, Schema] = {}
        self._subs: dict[int, int] = {}  # subscription id -> channel id

    async def _on_text(self, msg: dict[str, Any]) -> None:
        if msg["op"] == "serverInfo":
            self.got.server_info = msg
        elif msg["op"] == "advertise":
            new = []
            for ch in msg["channels"]:
                self.got.channels[ch["id"]] = ch
                subscribed = ch["id"] in self._subs.values()
                if ch["topic"].startswith(self.prefixes) and not subscribed:
                    sub_id = len(self._subs) + 1
                    self._subs[sub_id] = ch["id"]
                    new.append({"id": sub_id, "channelId": ch["id"]})
                    if ch["encoding"] == "protobuf":
                        self._schemas[ch["id"]] = Schema(base64.b64decode(ch["schema"]))
            if new:
                await self.ws.send(json.dumps({"op": "subscribe", "subscriptions": new}))

    def _on_binary(self, data: bytes) -> None:
        opcode = data[0]
        if opcode != 1:  # only message data is expected
            return
        sub_id, _log_time_ns = struct.unpack_from("<IQ", data, 1)
        ch = self.got.channels[self._subs[sub_id]]
        payload = data[13:]
        if ch["encoding"] == "json":
            decode: Callable[[bytes], Any] = json.loads
        else:
            schema, name = self._schemas[ch["id"]], ch["schemaName"]

            def decode(b: bytes, schema: Schema = schema, name: str = name) -> Any:
                return schema.decode(name, b)

        self.got.raw.setdefault(ch["topic"], []).append((decode, payload))

    async def until(self, done: Callable[[Received], bool], timeout_s: float, what: str) -> None:
        end = time.monotonic() + timeout_s
        while not done(self.got):
            left = end - time.monotonic()
            if left <= 0:
                pytest.fail(f"no {what} within {timeout_s} s; topics: {self._counts()}")
            try:
                frame = await asyncio.wait_for(self.ws.recv(), timeout=left)
            except TimeoutError:
                continue
            if isinstance(frame, str):
                await self._on_text(json.loads(frame))
            else:
                self._on_binary(frame)

    def _counts(self) -> dict[str, int]:
        return {k: len(v) for k, v in self.got.raw.items()}


def _state_span_s(got: Received) -> float:
    states = got.topic(scene.STATE)
    return states[-1]["t_s"] - states[0]["t_s"] if len(states) >= 2 else 0.0


def _xyz(d: dict[str, Any]) -> tuple[float, float, float]:
    return (d.get("x", 0.0), d.get("y", 0.0), d.get("z", 0.0))


def _plan_entities(update: dict[str, Any]) -> dict[str, dict[str, Any]]:
    return {e["id"]: e for e in update.get("entities", [])}


def _path_update(got: Received, name: str) -> dict[str, Any] | None:
    """The first plan scene received whose path is ``name``."""
    for update in got.topic(scene.SCENE):
        path = _plan_entities(update).get(f"{VEHICLE}/path")
        meta = {m["key"]: m["value"] for m in (path or {}).get("metadata", [])}
        if meta.get("name") == name:
            return update
    return None


def _has_path(name: str) -> Callable[[Received], bool]:
    return lambda got: _path_update(got, name) is not None


async def _session(port: int, vehicle: Vehicle) -> Received:
    async with websockets.connect(
        f"ws://127.0.0.1:{port}", subprotocols=SUBPROTOCOLS, open_timeout=10
    ) as ws:
        client = Client(ws)
        # 3 s of the vehicle's time on every channel, and the plan drawn.
        await client.until(
            lambda g: _state_span_s(g) >= 3.0 and _has_path("square")(g),
            40.0,
            "plan and 3 s of state",
        )
        # A new flight: the vehicle sets a new plan; the scene follows it.
        vehicle.tel.set_plan(plan_payload(NEW_PATH, OBSTACLES[:1], VEHICLE, 10.0))
        await client.until(_has_path("zigzag"), 30.0, "the new plan")
        return client.got


def test_watch_foxglove_serves_the_scene_and_the_series(watch: int, vehicle: Vehicle) -> None:
    got = asyncio.run(_session(watch, vehicle))

    # The protocol: a subprotocol the SDK offers, serverInfo first, typed channels.
    assert got.subprotocol in SUBPROTOCOLS
    assert got.server_info["name"] == "fplir-companion"
    by_topic = {ch["topic"]: ch for ch in got.channels.values()}
    for name in scene.TOPIC_NAMES:
        assert scene.topic(VEHICLE, name) in by_topic
    assert by_topic[scene.topic(VEHICLE, scene.SCENE)]["schemaName"] == "foxglove.SceneUpdate"
    assert by_topic[scene.topic(VEHICLE, scene.POSE)]["schemaName"] == "foxglove.PoseInFrame"
    assert by_topic[scene.topic(VEHICLE, scene.STATE)]["encoding"] == "json"

    # The plan: the path with its 3 waypoints and labels, one line per conductor, the tower.
    first = _path_update(got, "square")
    assert first is not None
    ents = _plan_entities(first)
    assert set(ents) == {
        f"{VEHICLE}/path",
        f"{VEHICLE}/conductor/phase-A",
        f"{VEHICLE}/conductor/phase-B",
        f"{VEHICLE}/conductor/earth",
        f"{VEHICLE}/tower/T0",
    }
    path = ents[f"{VEHICLE}/path"]
    assert len(path["spheres"]) == 3
    assert [_xyz(p) for p in path["lines"][0]["points"]] == [(0, 0, 2), (0, 10, 2), (10, 10, 2)]
    assert [t["text"] for t in path["texts"]] == ["start", "a 90°", "end"]
    for name in ("phase-A", "phase-B", "earth"):
        assert len(ents[f"{VEHICLE}/conductor/{name}"]["lines"]) == 1
    earth = ents[f"{VEHICLE}/conductor/earth"]["lines"][0]["points"]
    assert [_xyz(p) for p in earth] == [(5, 0, 8), (5, 30, 8), (5, 60, 8)]

    # The pose: each one is a published position (position(t_s) at a t_s the state carried)
    # in the scene's frame (east, north, up).
    states = got.topic(scene.STATE)
    for s in states:
        assert s["pos_ned_m"] == position(s["t_s"])
    published = {tuple(scene.ned_to_scene(s["pos_ned_m"])) for s in states}
    poses = got.topic(scene.POSE)
    assert poses
    matched = [_xyz(p["pose"]["position"]) in published for p in poses]
    # The first pose may precede the first state the subscription caught.
    assert sum(matched) >= len(poses) - 1
    assert poses[-1]["frame_id"] == "world"

    # The live scene: the robot where the pose is, the acceptance circle of 0.75 m about the
    # waypoint ending segment 1, the clearance to the nearest obstacle.
    live = [_plan_entities(u) for u in got.topic(scene.LIVE)]
    last = next(e for e in reversed(live) if f"{VEHICLE}/acceptance" in e)
    acc = last[f"{VEHICLE}/acceptance"]["spheres"][0]
    assert _xyz(acc["pose"]["position"]) == (0.0, 10.0, 2.0)
    assert _xyz(acc["size"]) == pytest.approx((1.5, 1.5, 1.5))
    robot = _xyz(last[f"{VEHICLE}/robot"]["cubes"][0]["pose"]["position"])
    assert robot in published
    clear = {m["key"]: m["value"] for m in last[f"{VEHICLE}/clearance"]["metadata"]}
    assert clear["nearest"] in {"phase-A", "phase-B", "earth", "T0"}
    assert all(s["clearance_m"] is not None and math.isfinite(s["clearance_m"]) for s in states[5:])

    # Rates, per second of the vehicle's time: every state the vehicle sent (20 Hz) became a
    # state series message, none lost on the way, and a pose each.
    span_s = _state_span_s(got)
    assert span_s >= 3.0
    steps = {round(b["t_s"] - a["t_s"], 6) for a, b in itertools.pairwise(states)}
    assert steps == {PERIOD_S}
    assert len(states) / span_s >= 1.0 / PERIOD_S - 0.5
    guidance = got.topic(scene.GUIDANCE)
    assert len(guidance) / span_s >= 10.0
    assert {g["d_e_m"] for g in guidance} == {0.2}
    assert len(got.topic(scene.TRACE)) / span_s >= 10.0

    # The new plan: 4 waypoints, one conductor, and the event announcing it in the log.
    new = _path_update(got, "zigzag")
    assert new is not None
    ents = _plan_entities(new)
    assert len(ents[f"{VEHICLE}/path"]["spheres"]) == 4
    # Each corner turns by 2·atan(2/5): 180° - 43.6° between the legs.
    assert [t["text"] for t in ents[f"{VEHICLE}/path"]["texts"]] == [
        "start",
        "a 136°",
        "b 136°",
        "end",
    ]
    assert sorted(ents) == [f"{VEHICLE}/conductor/phase-A", f"{VEHICLE}/path"]
    assert any(
        log["message"].startswith("plan: zigzag: 4 waypoints") for log in got.topic(scene.LOG)
    )


def test_watch_foxglove_on_a_port_in_use_is_one_line_and_exit_2(endpoint: str) -> None:
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        proc = subprocess.run(
            [
                sys.executable,
                "-m",
                "fplir_companion",
                "watch",
                "--connect",
                endpoint,
                "--foxglove",
                f"127.0.0.1:{port}",
                "--duration",
                "5",
            ],
            capture_output=True,
            text=True,
            timeout=60,
            env=_env(),
            cwd=ROOT,
        )
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith("fplir-companion: --foxglove")
    assert f"127.0.0.1:{port}" in lines[0]
    assert "in use" in lines[0]


def test_a_plan_query_that_hangs_never_holds_the_scene_up() -> None:
    """The plan fetcher waits on its query in a thread of its own: meanwhile every sample is
    converted and logged; the plan, once answered, is drawn."""
    answer = threading.Event()
    asked: list[str] = []

    def slow_query(vehicle_id: str) -> dict[str, Any] | None:
        asked.append(vehicle_id)
        assert answer.wait(30.0), "the test never answered"
        return plan_payload(PATH, OBSTACLES, vehicle_id, 0.0)

    bridge = FoxgloveBridge("127.0.0.1", 0, query_plan=slow_query)
    try:
        n = 50
        for k in range(n):
            t_s = k * PERIOD_S
            bridge.sample(VEHICLE, "state", {"t_s": t_s, "pos_ned_m": position(t_s)})
        wait_until_blocking(lambda: asked == [VEHICLE], 10.0, "the plan asked for")
        channels = bridge.channels_of(VEHICLE)
        assert channels is not None
        wait_until_blocking(
            lambda: channels.counts[scene.STATE] == n, 10.0, "every state while the query hangs"
        )
        assert channels.counts[scene.POSE] == n
        assert channels.counts[scene.SCENE] == 0  # no plan yet
        answer.set()
        wait_until_blocking(lambda: channels.counts[scene.SCENE] >= 1, 10.0, "the plan drawn")
        assert channels.plan is not None and channels.plan["path"]["name"] == "square"
        assert bridge.dropped == 0
    finally:
        answer.set()
        bridge.close()


def _poses_are_the_vehicles_own(got: Received, vehicle_id: str, east_m: float) -> None:
    states = got.topic(scene.STATE, vehicle_id)
    assert len(states) >= 2
    for s in states:
        assert s["vehicle_id"] == vehicle_id
        assert s["pos_ned_m"] == position(s["t_s"], east_m)
    published = {tuple(scene.ned_to_scene(s["pos_ned_m"])) for s in states}
    poses = [_xyz(p["pose"]["position"]) for p in got.topic(scene.POSE, vehicle_id)]
    assert poses, f"no pose of {vehicle_id}"
    assert sum(p in published for p in poses) >= len(poses) - 1, (vehicle_id, poses[:5])
    # x is east in the scene: every pose of this vehicle is on its own line.
    assert {p[0] for p in poses} == {east_m}, (vehicle_id, poses[:5])


def test_every_vehicle_gets_its_own_topics(endpoint: str) -> None:
    ids = ("fox1", "fox2")
    endpoints = (endpoint, free_endpoint())
    vehicles = []
    threads = []
    try:
        for vid, ep, east_m in zip(ids, endpoints, (0.2, 3.0), strict=True):
            tel = ZenohTelemetry.open(peer_config(ep), vid)
            tel.set_plan(plan_payload(PATH, OBSTACLES[: 1 + len(vehicles)], vid, 0.0))
            v = Vehicle(tel, east_m)
            vehicles.append(v)
            threads.append(v.fly())
        args = ["--mode", "peer", "--connect", endpoints[0], "--connect", endpoints[1]]
        with watching(args) as port:

            async def session() -> Received:
                async with websockets.connect(
                    f"ws://127.0.0.1:{port}", subprotocols=SUBPROTOCOLS, open_timeout=10
                ) as ws:
                    client = Client(ws, ids)

                    def both(got: Received) -> bool:
                        return all(
                            len(got.topic(scene.STATE, v)) >= 20 and got.topic(scene.SCENE, v)
                            for v in ids
                        )

                    await client.until(both, 40.0, "both vehicles")
                    return client.got

            got = asyncio.run(session())
    finally:
        for v, t in zip(vehicles, threads, strict=True):
            v.stop.set()
            t.join(5.0)
            v.tel.close()

    for vid, east_m in zip(ids, (0.2, 3.0), strict=True):
        _poses_are_the_vehicles_own(got, vid, east_m)
    # Each vehicle's plan, its entities named after it: fox1 with one conductor, fox2 with two.
    for vid, n_conductors in zip(ids, (1, 2), strict=True):
        ents = _plan_entities(got.topic(scene.SCENE, vid)[-1])
        assert all(e.startswith(f"{vid}/") for e in ents)
        assert sum(e.startswith(f"{vid}/conductor/") for e in ents) == n_conductors


def test_a_demo_flight_in_the_sitl_reaches_foxglove(tmp_path: Path) -> None:
    """The real service flying the SITL (``demo`` with zenoh on): its payloads, as the service
    writes them, become poses at its positions and series at its telemetry rate."""
    ep = free_endpoint()
    cfg = tmp_path / "companion.toml"
    cfg.write_text(
        'vehicle_id = "demo1"\n[zenoh]\nenabled = true\nmode = "peer"\n'
        f'listen = ["{ep}"]\nconnect = []\nmulticast_scouting = false\n',
        encoding="utf-8",
    )
    path = tmp_path / "line.toml"
    path.write_text(
        'name = "fox-line"\nframe = "local_ned"\nspeed_m_s = 0.5\nstart_ned_m = [0.0, 0.0, 0.0]\n'
        "[[waypoint]]\nnorth_m = 0.0\neast_m = 0.0\ndown_m = -2.0\n"
        "[[waypoint]]\nnorth_m = 8.0\neast_m = 0.0\ndown_m = -2.0\n",
        encoding="utf-8",
    )
    with watching(["--connect", ep]) as port:
        demo = subprocess.Popen(
            [
                *(sys.executable, "-m", "fplir_companion", "demo", "--speedup", "10"),
                *("--config", str(cfg), "--path", str(path)),
            ],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            env=_env(),
            cwd=ROOT,
        )
        try:

            async def session() -> Received:
                async with websockets.connect(
                    f"ws://127.0.0.1:{port}", subprotocols=SUBPROTOCOLS, open_timeout=10
                ) as ws:
                    client = Client(ws, ("demo1",))

                    def flying(got: Received) -> bool:
                        states = got.topic(scene.STATE, "demo1")
                        follow = [s for s in states if s["phase"] == "FOLLOW"]
                        return len(follow) >= 2 and follow[-1]["t_s"] - follow[0]["t_s"] >= 5.0

                    await client.until(flying, 90.0, "5 s of FOLLOW")
                    return client.got

            got = asyncio.run(session())
            assert demo.wait(120.0) == 0
        finally:
            if demo.poll() is None:
                demo.kill()
                demo.wait(10.0)

    states = got.topic(scene.STATE, "demo1")
    follow = [s for s in states if s["phase"] == "FOLLOW"]
    span_s = follow[-1]["t_s"] - follow[0]["t_s"]
    # The service publishes its state at telemetry_rate_hz (10 Hz) of vehicle time, clocked by
    # the positions the SITL streams (at 10x on a loaded machine some come late).
    assert len(follow) / span_s >= 8.0
    published = {tuple(scene.ned_to_scene(s["pos_ned_m"])) for s in states}
    poses = [_xyz(p["pose"]["position"]) for p in got.topic(scene.POSE, "demo1")]
    assert sum(p in published for p in poses) >= len(poses) - 1
    for s in states:
        vel = s["vel_ned_m_s"]
        assert s["speed_m_s"] == pytest.approx(math.sqrt(sum(v * v for v in vel)))
        assert s["alt_m"] == -s["pos_ned_m"][2]
    # While following: the cross-track error is small, the LOS point and the acceptance
    # circle of waypoint 2, (8, 0, -2) NED, are drawn.
    guidance = [g for g in got.topic(scene.GUIDANCE, "demo1") if g.get("segment") == 1]
    assert guidance and all(abs(g["d_e_m"]) < 0.3 for g in guidance)
    live = [_plan_entities(u) for u in got.topic(scene.LIVE, "demo1")]
    with_los = [e for e in live if "demo1/los" in e and "demo1/robot" in e]
    assert with_los
    assert any(e.get("demo1/acceptance") for e in live) or not got.topic(scene.SCENE, "demo1")
    assert any("demo1/trace/0" in _plan_entities(u) for u in got.topic(scene.TRACE, "demo1"))
