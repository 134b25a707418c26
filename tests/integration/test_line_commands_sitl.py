"""Ground-station commands in the work cycle's line phases, against the real SITL with the line.

The short mission (take off, land on A1 at 20 m, walk 3 m, lift off) flown by ``run_cycle`` as
``run --mission`` flies it, zenoh telemetry on a free port; the commands go to the vehicle's
own ``command`` queryable (the service's wiring: the desk, ``ServiceCommands``, the cycle),
from a ground-side zenoh session opened once (the CLI client once, for the resume). The test
only listens: to the states and events the service publishes and to the frames on its link
(``raw_tap``: the setpoints it sends, the autopilot's HEARTBEAT modes), all in the order the
service's loop saw them. Every wait is bounded, on vehicle state.

- A walk paused mid-way: the speed along the line falls to ~0 within 0.5 s of vehicle time and
  the wheels hold (a pause longer than the walk's own deadline, 48 s, which does not fire);
  resumed, the cycle completes with every goal met.
- A landing aborted mid-descent: no descending setpoint after the abort was applied, the
  vertical speed ~0, LOITER, the cycle FAILED with the operator's abort as its reason.
"""

from __future__ import annotations

import asyncio
import json
import socket
import threading
from dataclasses import replace
from pathlib import Path
from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega

from fplir_companion.cli.main import main as cli_main
from fplir_companion.files.config import ZenohConfig, load_config
from fplir_companion.files.pathfile import config_dir
from fplir_companion.guidance.conductors import Conductor, point_along
from fplir_companion.mavlink import constants as c
from fplir_companion.mission.commands import request_body
from fplir_companion.mission.plan import PlannedLanding, PlannedStep
from fplir_companion.service.contracts import CycleReport, ServiceOptions
from fplir_companion.service.cycle_runner import run_cycle
from fplir_companion.service.planning import plan_mission_file
from fplir_companion.sim.sitl_process import free_udp_port, start_sitl
from fplir_companion.telemetry.publisher import ZenohTelemetry, zenoh_config
from tests.integration.waits import wait_until
from tests.integration.zenoh_helpers import free_endpoint, peer_config

pytestmark = [pytest.mark.integration]

#: 10x, as test_work_cycle.py flies the short mission (its note says why not faster).
SPEEDUP = 10.0
SHORT = Path(__file__).parent / "data" / "short-cycle.toml"
VEHICLE = "linecmd1"
#: The walk's own deadline is 3 x 3 m / 0.5 m/s + 30 s = 48 s: the pause is longer.
PAUSE_S = 50.0


class Tap:
    """The service's telemetry, unchanged, with everything the test listens to in one list in
    the order the service's loop produced it: ``("state", payload)``, ``("event", payload)``,
    ``("setpoint", vel_ned_m_s)`` sent, ``("mode", custom_mode)`` of an autopilot HEARTBEAT."""

    def __init__(self, tel: ZenohTelemetry) -> None:
        self.tel = tel
        self.log: list[tuple[str, Any]] = []
        self._mav = ardupilotmega.MAVLink(None)

    def publish_state(self, payload: dict[str, Any]) -> None:
        self.log.append(("state", dict(payload)))
        self.tel.publish_state(payload)

    def publish_event(self, payload: dict[str, Any]) -> None:
        self.log.append(("event", dict(payload)))
        self.tel.publish_event(payload)

    def on_raw(self, frame: bytes) -> None:
        # MAVLink 2 only (the link is): HEARTBEAT (0) and SET_POSITION_TARGET_LOCAL_NED (84).
        if len(frame) < 10 or frame[0] != 0xFD:
            return
        if int.from_bytes(frame[7:10], "little") not in (0, 84):
            return
        for m in self._mav.parse_buffer(frame) or ():
            if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED":
                self.log.append(("setpoint", (m.vx, m.vy, m.vz)))
            elif m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1:
                self.log.append(("mode", m.custom_mode))

    def states(self) -> list[dict[str, Any]]:
        return [p for k, p in self.log if k == "state"]

    def last_state(self) -> dict[str, Any] | None:
        return next((p for k, p in reversed(self.log) if k == "state"), None)

    def command_index(self, word: str) -> int:
        """Where in the log the service told the last command ``word`` (applied just before)."""
        return max(
            i
            for i, (k, p) in enumerate(self.log)
            if k == "event" and p["event"] == "command" and p["detail"].startswith(f"{word} by ")
        )

    def __getattr__(self, name: str) -> Any:
        return getattr(self.tel, name)


class Listener:
    """A passive second receiver of the SITL's stream (its own ``--out`` port; it sends
    nothing): LOCAL_POSITION_NED as (time_boot_ms, z, vz) and the HEARTBEAT modes, also after
    the service has closed its link."""

    def __init__(self, port: int) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", port))
        self.sock.settimeout(0.1)
        self.positions: list[tuple[int, float, float]] = []
        self.modes: list[tuple[int, int]] = []  # (time_boot_ms of the last position, mode)
        self._done = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        mav = ardupilotmega.MAVLink(None)
        mav.robust_parsing = True
        while not self._done.is_set():
            try:
                data = self.sock.recv(65536)
            except TimeoutError:
                continue
            for m in mav.parse_buffer(data) or ():
                if m.get_type() == "LOCAL_POSITION_NED":
                    self.positions.append((m.time_boot_ms, m.z, m.vz))
                elif m.get_type() == "HEARTBEAT" and self.positions:
                    self.modes.append((self.positions[-1][0], m.custom_mode))

    def close(self) -> None:
        self._done.set()
        self._thread.join(2.0)
        self.sock.close()


class Ground:
    """A ground station's zenoh session, opened once, querying the vehicle's command key."""

    def __init__(self, endpoint: str) -> None:
        import zenoh

        cfg = ZenohConfig(
            enabled=True, mode="client", listen=(), connect=(endpoint,), multicast_scouting=False
        )
        self.session: Any = zenoh.open(zenoh_config(cfg))

    def _ask(self, word: str, operator: str) -> dict[str, Any]:
        key = f"fplir/{VEHICLE}/command/{operator}"
        data = json.dumps(request_body(word, operator)).encode()
        for reply in self.session.get(key, payload=data, timeout=3.0):
            body: dict[str, Any] = json.loads(reply.ok.payload.to_bytes())
            return body
        raise AssertionError(f"no answer to {word}")

    async def ask(self, word: str, operator: str = "ops") -> dict[str, Any]:
        return await asyncio.to_thread(self._ask, word, operator)

    def close(self) -> None:
        self.session.close()


def _plan() -> tuple[Any, Any, tuple[PlannedStep, ...]]:
    cfg = load_config(config_dir() / "companion.toml")
    cfg = replace(cfg, vehicle_id=VEHICLE, zenoh=replace(cfg.zenoh, enabled=False))
    mission, plan = plan_mission_file(cfg, SHORT)
    return cfg, mission, plan


async def _fly(tap: Tap, endpoint: str, script: Any, after: Any = None) -> CycleReport:
    """Fly the short cycle with ``script(task, ground, listener)`` run beside it, then
    ``after(listener)`` with the SITL still running; the cycle's report."""
    cfg, mission, plan = _plan()
    service_port, listen_port = free_udp_port(), free_udp_port()
    listener = Listener(listen_port)
    sitl = start_sitl(
        speedup=SPEEDUP,
        start_ned_m=mission.start_ned_m,
        conductors=SHORT.parent / mission.conductors_file,
        udp_ports=[service_port, listen_port],
    )
    ground = Ground(endpoint)
    try:
        task = asyncio.create_task(
            run_cycle(
                cfg,
                plan,
                (*mission.obstacles.conductors, *mission.obstacles.towers),
                stop=asyncio.Event(),
                telemetry=tap,
                connection=f"udpin:127.0.0.1:{service_port}",
                options=ServiceOptions(
                    mission_timeout_s=60.0, heartbeat_timeout_s=30.0, model="sitl"
                ),
            )
        )
        try:
            await script(task, ground, listener)
            report = await asyncio.wait_for(task, 120.0)
        finally:
            if not task.done():
                task.cancel()
        if after is not None:
            await after(listener)
        return report
    finally:
        ground.close()
        sitl.stop()
        listener.close()


def _a1() -> Conductor:
    _, mission, _ = _plan()
    return next(o for o in mission.obstacles.conductors if o.name == "A1")


def _along(a1: Conductor, s: dict[str, Any]) -> tuple[float, float]:
    """Position along A1's tangent at 21.5 m (m, from the tower's end) and the speed along it."""
    _, tq = point_along(a1, 21.5)
    p, v = s["pos_ned_m"], s["vel_ned_m_s"]
    return sum(p[k] * tq[k] for k in range(3)), sum(v[k] * tq[k] for k in range(3))


@pytest.mark.timeout(240)
def test_a_walk_paused_stops_and_holds_then_resumes_to_done() -> None:
    endpoint = free_endpoint()
    tel = ZenohTelemetry.open(peer_config(endpoint), VEHICLE)
    tap = Tap(tel)
    a1 = _a1()
    marks: dict[str, float] = {}

    async def script(task: asyncio.Task[Any], ground: Ground, listener: Listener) -> None:
        def walking_fast() -> bool:
            s = tap.last_state()
            return bool(s and s["cycle_phase"] == "WALK" and _along(a1, s)[1] > 0.4)

        await wait_until(walking_fast, 150.0, "walking at its speed", task)
        answer = await ground.ask("pause")
        assert answer["ok"], answer
        assert answer["detail"].startswith("wheels stopped at ")
        assert answer["detail"].endswith(" on A1 (WALK of leg[2] walk A1 to 23 m) until resume")
        t_pause = tap.log[tap.command_index("pause")][1]["t_s"]
        marks["pause"] = t_pause
        await wait_until(
            lambda: (s := tap.last_state()) is not None and s["t_s"] >= t_pause + PAUSE_S,
            PAUSE_S / SPEEDUP + 20.0,
            "the pause held",
            task,
        )
        state = tap.last_state()
        assert state is not None and state["cycle_phase"] == "WALK"  # no deadline fired
        # The resume through the ground-side client, as an operator sends it.
        argv = ["resume", "--vehicle", VEHICLE, "--connect", endpoint, "--operator", "bob"]
        assert await asyncio.to_thread(cli_main, ["command", *argv]) == 0
        marks["resume"] = tap.log[tap.command_index("resume")][1]["t_s"]

    try:
        report = asyncio.run(_fly(tap, endpoint, script))
    finally:
        tel.close()
    assert report.completed and report.phase == "DONE", report.failure
    assert (report.failure, report.aborted, report.collision) == ("", "", "")
    got = {r.name: r.value for r in report.results}
    assert got["walk_end_error_m"] < 0.05 and got["lift_off_drift_m"] < 0.05
    t0, t1 = marks["pause"], marks["resume"]
    states = [s for s in tap.states() if s["cycle_phase"] == "WALK"]
    v_at = [abs(_along(a1, s)[1]) for s in states if t0 + 0.5 <= s["t_s"] <= t1]
    held = [_along(a1, s)[0] for s in states if t0 + 0.5 <= s["t_s"] <= t1]
    before = [_along(a1, s)[1] for s in states if s["t_s"] <= t0]
    print(
        f"\npause: speed along the line {before[-1]:.3f} m/s at the pause, at most "
        f"{max(v_at):.4f} m/s from 0.5 s after it; position spread {max(held) - min(held):.4f} m "
        f"over {t1 - t0:.1f} s paused (the SITL's drive brake creeping on the slope)"
    )
    assert before[-1] > 0.4
    assert len(v_at) > 10 * PAUSE_S * 0.5  # states all through the pause
    assert max(v_at) < 0.02  # ~0 within 0.5 s of vehicle time, and stays so
    # Held. The SITL's geared drive brakes as a stiff damper (1.5e4 N s/m), so on A1's slope
    # at 20.5 m (tangent 0.0335 down) the weight creeps it downhill at
    # 38 kg * 9.81 m/s2 * 0.0335 / 1.5e4 N s/m = 0.83 mm/s: 4.2 cm over the 50 s pause, 4 mm
    # over its first 5 s.
    first = [_along(a1, s)[0] for s in states if t0 + 0.5 <= s["t_s"] <= t0 + 5.5]
    assert max(first) - min(first) < 0.005
    assert max(held) - min(held) < 0.001 * (t1 - t0)
    # Every command answered and told with its operator; the walk went on after the resume.
    told = [p["detail"] for k, p in tap.log if k == "event" and p["event"] == "command"]
    assert [d.split(":")[0] for d in told] == ["pause by ops", "resume by bob"]
    assert told[1].startswith(
        "resume by bob: accepted: going on with WALK of leg[2] walk A1 to 23 m after "
    )
    walked = [s for s in states if s["t_s"] > t1]
    assert max(_along(a1, s)[1] for s in walked) > 0.4


@pytest.mark.timeout(240)
def test_a_landing_aborted_stops_descending_loiters_and_ends_the_cycle() -> None:
    endpoint = free_endpoint()
    tel = ZenohTelemetry.open(peer_config(endpoint), VEHICLE)
    tap = Tap(tel)
    _, _, plan = _plan()
    landing = next(s for s in plan if isinstance(s, PlannedLanding))
    wire_d = landing.landing_ned_m[2]

    async def script(task: asyncio.Task[Any], ground: Ground, listener: Listener) -> None:
        def descending() -> bool:
            s = tap.last_state()
            return bool(
                s
                and s["cycle_phase"] == "LAND"
                and s["vel_ned_m_s"][2] > 0.1
                and s["pos_ned_m"][2] < wire_d - 1.0  # well above the wire still
            )

        await wait_until(descending, 150.0, "descending onto A1", task)
        answer = await ground.ask("abort")
        assert answer["ok"], answer
        assert answer["detail"] == (
            "braking (no descent, no climb), then the hold mode "
            "(LAND of leg[1] land_on_line A1 at 20 m)"
        )

    watched: list[Listener] = []

    async def after(listener: Listener) -> None:
        watched.append(listener)
        # The vehicle watched on for 3 s of vehicle time after the abort, the cycle over.
        t_ms = round(1000.0 * tap.log[tap.command_index("abort")][1]["t_s"])
        await wait_until(
            lambda: listener.positions and listener.positions[-1][0] >= t_ms + 3000,
            10.0,
            "3 s after the abort",
        )

    try:
        report = asyncio.run(_fly(tap, endpoint, script, after))
    finally:
        tel.close()
    reason = "aborted by operator ops in LAND of leg[1] land_on_line A1 at 20 m"
    assert (report.completed, report.phase) == (False, "FAILED")
    assert report.aborted == report.failure == reason
    assert report.collision == "" and len(report.flights) == 1
    phases = [e["detail"].split(":")[0] for e in report.events if e["event"] == "phase"]
    assert phases == ["FLY", "LAND", "FAILED"]
    assert report.results == []  # no touchdown
    i = tap.command_index("abort")
    t_abort_ms = round(1000.0 * tap.log[i][1]["t_s"])
    # The brake went out before the event (and the answer): from there on not one setpoint
    # descends, and none moves sideways.
    j = max(k for k in range(i) if tap.log[k][0] == "setpoint")
    sent = [v for k, v in tap.log[j:] if k == "setpoint"]
    assert sent and all(v == (0.0, 0.0, 0.0) for v in sent), sent
    told = [p["detail"] for k, p in tap.log if k == "event" and p["event"] == "command"]
    assert told == [
        "abort by ops: accepted: braking (no descent, no climb), then the hold mode "
        "(LAND of leg[1] land_on_line A1 at 20 m)"
    ]
    shutdown = [e["detail"] for e in report.events if e["event"] == "shutdown"]
    assert shutdown == [f"braking; LOITER requested: {reason}"]
    listener = watched[0]
    lst = listener.positions
    at = next(p for p in lst if p[0] >= t_abort_ms)
    # The SITL's vertical speed answers a step of its setpoint with a lag of about 0.4 s (its
    # velocity loop; 0.14 m/s down took 1.1 s to stop): ~0 from 1 s after the abort.
    late = [p for p in lst if t_abort_ms + 1000 <= p[0] <= t_abort_ms + 3000]
    sunk_m = max(p[1] for p in lst if p[0] >= t_abort_ms) - at[1]
    worst_vd = max(abs(p[2]) for p in late)
    print(
        f"\nabort: descending at {at[2]:.3f} m/s when applied, {sunk_m * 100:.1f} cm lower at "
        f"most after it, |vd| at most {worst_vd:.3f} m/s 1-3 s after it ({len(late)} positions)"
    )
    assert at[2] > 0.1 and len(late) > 20
    assert worst_vd < 0.03  # vertical speed ~0
    assert sunk_m < 0.15
    # The CG stayed over a metre above the wire (its wheels 0.35 m higher still).
    assert max(p[1] for p in lst if p[0] >= t_abort_ms) < wire_d - 1.0
    # The hold mode: the autopilot's HEARTBEAT says LOITER, and nothing switched it back.
    modes = [m for t, m in listener.modes if t >= t_abort_ms]
    assert c.COPTER_MODE_LOITER in modes and modes[-1] == c.COPTER_MODE_LOITER
