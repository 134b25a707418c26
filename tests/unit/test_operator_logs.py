"""What the operator reads: outages logged every 10 s (not every retry), the take-off height
commanded, full phase names, and segments counted from 1 everywhere they are shown.

No sockets and no waiting for real seconds: the outage logs run on an injected clock, the
service's helpers on a fake link, the mission logic on hand-made messages.
"""

from __future__ import annotations

import asyncio
import logging
import re
import threading
import time
from collections.abc import Callable
from typing import Any

import pytest

from fplir_companion.cli.format import PHASE_WIDTH, format_vehicles
from fplir_companion.files.config import CompanionConfig, MissionConfig
from fplir_companion.guidance.params import for_vehicle, method_params
from fplir_companion.guidance.path import WaypointPath
from fplir_companion.mavlink import constants as c
from fplir_companion.mavlink.flavour import ARDUPILOT
from fplir_companion.mavlink.messages import (
    ExtendedSysState,
    Heartbeat,
    LocalPosition,
    Message,
)
from fplir_companion.mission.logic import MissionLogic, Phase
from fplir_companion.service import contracts, path_service
from fplir_companion.telemetry import ground
from fplir_companion.telemetry.publisher import (
    NullTelemetry,
    OutageLog,
    QueuedTelemetry,
    QueueOptions,
    SinkUnreachable,
)
from tests.unit.autopilot_messages import heartbeat

pytestmark = pytest.mark.timeout(30)

PUBLISHER_LOG = "fplir_companion.telemetry.publisher"
RUNNER_LOG = "fplir_companion.service.path_service"
HEIGHT_M = 2.0
#: Three 3 m level segments at 2 m height: north, east, north.
PATH = WaypointPath(
    "unit-z",
    ((0.0, 0.0, -HEIGHT_M), (3.0, 0.0, -HEIGHT_M), (3.0, 3.0, -HEIGHT_M), (6.0, 3.0, -HEIGHT_M)),
)
#: Like paper-abc: the path starts on the ground, where the robot stands.
GROUND_PATH = WaypointPath("ground", ((0.0, 5.0, 0.0), (6.0, 8.0, -1.5)), start_ned_m=(0, 5, 0))


class SteppingClock:
    """A clock that advances ``step_s`` at every reading, from 0: each reading is one attempt."""

    def __init__(self, step_s: float = 1.0) -> None:
        self.step_s = step_s
        self.readings = 0
        self._lock = threading.Lock()

    def __call__(self) -> float:
        with self._lock:
            t = self.readings * self.step_s
            self.readings += 1
            return t


class HandClock:
    """A clock the test sets."""

    def __init__(self) -> None:
        self.t_s = 0.0

    def __call__(self) -> float:
        return self.t_s


def messages(caplog: pytest.LogCaptureFixture, logger: str, contains: str) -> list[str]:
    return [r.getMessage() for r in caplog.records if r.name == logger and contains in r.message]


def periods_logged(lines: list[str]) -> list[int]:
    """The ``for <n> s`` of each repeated outage line."""
    out = []
    for line in lines:
        m = re.search(r" for (\d+) s: ", line)
        if m:
            out.append(int(m.group(1)))
    return out


def poll(cond: Callable[[], bool], timeout_s: float, what: str) -> None:
    """Wait (bounded) for a worker thread to reach a state."""
    deadline = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > deadline:
            pytest.fail(f"timed out after {timeout_s:g} s waiting for {what}")
        time.sleep(0.002)


# --- the outage log --------------------------------------------------------------------------


def test_outage_log_says_it_once_then_every_10_s_then_back(
    caplog: pytest.LogCaptureFixture,
) -> None:
    caplog.set_level(logging.INFO, logger="test.outage")
    clock = HandClock()
    out = OutageLog(logging.getLogger("test.outage"), "zenoh router at tcp/h:1", clock=clock)
    logged = []
    for t in [0.0, 0.3, 5.0, 9.99, 10.0, 10.5, 19.9, 27.0, 29.0, 30.0, 31.0]:
        clock.t_s = t
        logged.append(out.down("retrying"))
    assert logged == [True, False, False, False, True, False, False, True, False, True, False]
    clock.t_s = 33.4
    assert out.up() is True and out.up() is False
    clock.t_s = 40.0
    assert out.down("retrying") is True  # a new outage is announced again
    assert [r.getMessage() for r in caplog.records] == [
        "zenoh router at tcp/h:1 unreachable: retrying",
        "zenoh router at tcp/h:1 unreachable for 10 s: retrying",
        "zenoh router at tcp/h:1 unreachable for 20 s: retrying",
        "zenoh router at tcp/h:1 unreachable for 30 s: retrying",
        "zenoh router at tcp/h:1 back after 33 s",
        "zenoh router at tcp/h:1 unreachable: retrying",
    ]
    assert [r.levelname for r in caplog.records] == ["WARNING"] * 4 + ["INFO", "WARNING"]


def test_router_down_is_logged_every_10_s_of_the_clock_not_every_retry(
    caplog: pytest.LogCaptureFixture,
) -> None:
    caplog.set_level(logging.INFO, logger=PUBLISHER_LOG)
    clock = SteppingClock(1.0)
    reachable = threading.Event()

    def factory(_status: Callable[[], bytes]) -> Any:
        if not reachable.is_set():
            raise SinkUnreachable("Unable to connect")
        return _LinkedSink(lambda: True)

    opts = QueueOptions(retry_initial_s=0.001, retry_max_s=0.001, close_timeout_s=1.0)
    where = "zenoh router at tcp/192.0.2.1:7447 (client mode)"
    tel = QueuedTelemetry("ghost", factory, opts, clock=clock, peer=where)
    try:
        for i in range(20):
            tel.publish_state({"t_s": 0.1 * i})
        # 45 failed attempts, one clock second each.
        poll(lambda: tel.stats()["errors"] >= 45, 10.0, "45 attempts")
        reachable.set()
        poll(lambda: tel.stats()["connected"] == 1, 5.0, "the connection")
    finally:
        tel.close()
    attempts = tel.stats()["errors"]
    lines = messages(caplog, PUBLISHER_LOG, where)
    down = [line for line in lines if "unreachable" in line]
    assert down[0] == (
        f"telemetry ghost: {where} unreachable: retrying, telemetry lost meanwhile "
        "(0 dropped so far); the flight goes on"
    )
    # One line per 10 s of the logger's clock, on the grid: 10, 20, 30, 40 s (the attempts
    # read 0, 1, 2, ... s), however many attempts there were.
    assert periods_logged(down) == [10 * k for k in range(1, (attempts - 1) // 10 + 1)]
    assert len(down) == 1 + (attempts - 1) // 10 < attempts / 5
    assert re.fullmatch(rf"telemetry ghost: {re.escape(where)} back after \d+ s", lines[-1])


class _LinkedSink:
    """A sink whose peer comes and goes as ``is_linked`` says."""

    def __init__(self, is_linked: Callable[[], bool]) -> None:
        self.is_linked = is_linked
        self.checks = 0

    def put(self, channel: str, data: bytes) -> None:
        pass

    def close(self) -> None:
        pass

    def linked(self) -> bool:
        self.checks += 1
        return self.is_linked()


def test_router_lost_mid_flight_is_logged_every_10_s_and_when_back(
    caplog: pytest.LogCaptureFixture,
) -> None:
    caplog.set_level(logging.INFO, logger=PUBLISHER_LOG)
    clock = SteppingClock(1.0)
    up = threading.Event()
    up.set()
    sink = _LinkedSink(up.is_set)
    opts = QueueOptions(link_check_s=0.001, close_timeout_s=1.0)
    tel = QueuedTelemetry("v1", lambda _s: sink, opts, clock=clock, peer="zenoh router at R")
    try:
        poll(lambda: sink.checks >= 3 and tel.stats()["connected"] == 1, 5.0, "link checks")
        up.clear()
        poll(lambda: tel.stats()["connected"] == 0, 5.0, "the loss to be seen")
        n0 = sink.checks
        poll(lambda: sink.checks >= n0 + 35, 10.0, "35 checks while lost")
        up.set()
        poll(lambda: tel.stats()["connected"] == 1, 5.0, "the router back")
    finally:
        tel.close()
    lines = messages(caplog, PUBLISHER_LOG, "zenoh router at R")
    assert lines[0].startswith("telemetry v1: zenoh router at R unreachable: retrying")
    repeated = periods_logged(lines)
    assert len(repeated) >= 3 and repeated == [10 * k for k in range(1, len(repeated) + 1)]
    assert re.fullmatch(r"telemetry v1: zenoh router at R back after \d+ s", lines[-1])
    assert len(lines) == 1 + len(repeated) + 1


# --- the service: heartbeat lost, take-off height, segments ----------------------------------


class FakeLink:
    """What ``_Service`` asks of a MAVLink link, recorded; no socket."""

    url = "udpin:127.0.0.1:14540"
    target_sysid = 1
    target_compid = 1
    flavour = ARDUPILOT

    def __init__(self, position: LocalPosition | None = None) -> None:
        self.position = position
        self.ages_s: dict[type[Message], float] = {Heartbeat: 0.1, LocalPosition: 0.05}
        self.commands: list[tuple[str, Any]] = []

    def latest(self, kind: type[Any]) -> Any:
        return self.position if kind is LocalPosition else None

    def latest_age_s(self, kind: type[Message]) -> float:
        return self.ages_s.get(kind, float("inf"))

    async def set_mode(self, mode: str) -> None:
        self.commands.append(("set_mode", mode))

    async def arm(self) -> None:
        self.commands.append(("arm", None))

    async def takeoff(self, altitude_m: float) -> None:
        self.commands.append(("takeoff", altitude_m))


class RecordingTelemetry(NullTelemetry):
    def __init__(self) -> None:
        super().__init__()
        self.guidance: list[dict[str, Any]] = []

    def publish_guidance(self, payload: dict[str, Any]) -> None:
        self.guidance.append(payload)


class CountingNotifier:
    def __init__(self, on_status: Callable[[int], None] = lambda n: None) -> None:
        self.statuses = 0
        self.on_status = on_status

    def ready(self) -> None:
        pass

    def status(self, text: str) -> None:
        self.statuses += 1
        self.on_status(self.statuses)

    watchdog_interval_s: float | None = None

    def watchdog(self) -> None:
        pass

    def extend_timeout(self, timeout_s: float) -> None:
        pass

    def stopping(self) -> None:
        pass


def service(
    link: FakeLink,
    path: WaypointPath = PATH,
    cfg: CompanionConfig | None = None,
    ntf: CountingNotifier | None = None,
    tel: NullTelemetry | None = None,
) -> Any:
    cfg = cfg or CompanionConfig()
    params = for_vehicle(method_params("improved", 0.5))
    svc = path_service.PathService(
        cfg,
        path,
        params,
        link,  # type: ignore[arg-type]
        asyncio.Event(),
        tel or NullTelemetry(),
        ntf or CountingNotifier(),
        contracts.ServiceOptions(),
        (),
    )
    svc.logic = MissionLogic(path, params, cfg.safety, ARDUPILOT.in_control)
    return svc


@pytest.mark.parametrize(
    ("start", "commanded_m", "why"),
    [
        # Standing below the path's start on the ground: lifted clear of it, not 2 m.
        ((0.0, 5.0, 0.0), 0.5, True),
        # Away from the path's start: mission.takeoff_altitude_m.
        ((0.0, 0.0, 0.0), HEIGHT_M, False),
    ],
)
async def test_the_take_off_log_states_the_height_commanded(
    start: tuple[float, float, float],
    commanded_m: float,
    why: bool,
    caplog: pytest.LogCaptureFixture,
) -> None:
    caplog.set_level(logging.INFO, logger=RUNNER_LOG)
    cfg = CompanionConfig(mission=MissionConfig(auto_start=True, takeoff_altitude_m=HEIGHT_M))
    link = FakeLink(LocalPosition(0, start, (0.0, 0.0, 0.0)))
    svc = service(link, GROUND_PATH, cfg)
    svc.logic.on_heartbeat(0.0, heartbeat(c.COPTER_MODE_STABILIZE, armed=False))
    await svc._auto_start()
    sent = [a for k, a in link.commands if k == "takeoff"]
    assert sent == [pytest.approx(commanded_m)]
    line = messages(caplog, RUNNER_LOG, "auto_start:")[0]
    assert f"take-off to {sent[0]:.2f} m above the take-off point" in line
    assert svc.logic.takeoff_altitude_m == pytest.approx(commanded_m)
    if why:
        assert line.endswith(
            "(the path's first waypoint height, at least 0.50 m, not "
            "mission.takeoff_altitude_m 2.00 m: the vehicle stands below the path's start)"
        )
    else:
        assert line == "auto_start: arming in GUIDED, take-off to 2.00 m above the take-off point"


async def test_a_lost_heartbeat_is_logged_every_10_s_while_it_lasts(
    caplog: pytest.LogCaptureFixture, monkeypatch: pytest.MonkeyPatch
) -> None:
    caplog.set_level(logging.INFO, logger=RUNNER_LOG)
    monkeypatch.setattr(path_service, "TELEMETRY_TASK_PERIOD_S", 0.001)
    link = FakeLink()
    link.ages_s = {Heartbeat: 5.0, LocalPosition: 4.9}

    def script(n: int) -> None:
        # One status per task period, after the heartbeat check; the outage clock reads one
        # second per period (0 s in the first): lost for periods 1..36, back in the 37th.
        if n == 36:
            link.ages_s = {Heartbeat: 0.2, LocalPosition: 0.1}
        if n == 38:
            svc.stop.set()

    svc = service(link, ntf=CountingNotifier(script))
    svc.hb_outage = OutageLog(
        logging.getLogger(RUNNER_LOG),
        f"autopilot HEARTBEAT on {link.url}",
        "missing",
        path_service.HEARTBEAT_LOG_PERIOD_S,
        clock=SteppingClock(1.0),
    )
    await asyncio.wait_for(svc._telemetry(), 10.0)
    lines = [r.getMessage() for r in caplog.records if r.name == RUNNER_LOG]
    subject = "autopilot HEARTBEAT on udpin:127.0.0.1:14540"
    detail = "phase WAIT_LINK, last position 4.9 s ago"
    assert lines == [
        "heartbeat_lost: no autopilot HEARTBEAT for 5.0 s",
        f"{subject} missing: {detail}",
        f"{subject} missing for 10 s: {detail}",
        f"{subject} missing for 20 s: {detail}",
        f"{subject} missing for 30 s: {detail}",
        "heartbeat_back: autopilot HEARTBEAT received again",
        f"{subject} back after 36 s",
    ]


def _on_segment(segment_index: int) -> tuple[Any, LocalPosition]:
    """A service whose logic has flown one guidance step beside 0-based segment ``index``."""
    link = FakeLink()
    tel = RecordingTelemetry()
    svc = service(link, tel=tel)
    logic = svc.logic
    logic.on_heartbeat(0.0, heartbeat())
    logic.on_extended_sys_state(ExtendedSysState(0, c.MAV_LANDED_STATE_IN_AIR))
    a, b = PATH.waypoints_ned_m[segment_index], PATH.waypoints_ned_m[segment_index + 1]
    mid = tuple((x + y) / 2.0 for x, y in zip(a, b, strict=True))
    lp = LocalPosition(1000, (mid[0], mid[1], mid[2]), (0.0, 0.0, 0.0))
    assert logic.on_position(1.0, lp) is not None
    assert logic.last_output is not None and logic.last_output.segment == segment_index
    return svc, lp


@pytest.mark.parametrize("index", [0, 1, 2])
def test_segments_are_shown_and_published_from_1(index: int) -> None:
    svc, lp = _on_segment(index)
    number = index + 1  # segment k joins waypoints k and k + 1
    svc._publish_guidance(lp)
    assert [g["segment"] for g in svc.tel.guidance] == [number]
    assert svc._status()["segment"] == number
    assert f"segment={number}/3 " in svc._progress_line(lp)
    # The watch table shows the published number as it is.
    table = ground.VehicleTable()
    table.update("v1", "guidance", svc.tel.guidance[0], rx_s=0.0)
    assert table.snapshot(0.0)["vehicles"]["v1"]["segment"] == number
    row = format_vehicles(table.snapshot(0.0)).splitlines()[2]
    assert row.split()[5] == str(number)
    # The events the logic wrote say the same number.
    texts = [e.detail for e in svc.logic.events]
    assert any(f"segment {number}" in t for t in texts), texts


# --- the watch table ---------------------------------------------------------------------------


def test_phase_column_fits_every_phase_name() -> None:
    longest = max((p.value for p in Phase), key=len)
    assert longest == "WAIT_HANDOVER" and len(longest) == PHASE_WIDTH
    snapshot = {
        "vehicles": {
            f"v{i}": {
                "vehicle_id": f"v{i}",
                "alive": True,
                "phase": p.value,
                "mode": "GUIDED",
                "armed": True,
                "segment": 2,
                "cross_track_m": 0.01,
                "vertical_error_m": 0.0,
                "speed_m_s": 0.5,
                "link_age_s": 0.1,
                "last_event": None,
            }
            for i, p in enumerate(Phase)
        }
    }
    lines = format_vehicles(snapshot).splitlines()
    assert [line.split()[2] for line in lines[2:]] == [p.value for p in Phase]
    # The columns after the phase line up whatever the phase.
    assert len({line.index("GUIDED") for line in lines[2:]}) == 1
    assert lines[0].index("mode") == lines[2].index("GUIDED")


def test_an_empty_table_says_what_it_waits_for() -> None:
    empty = {"vehicles": {}}
    assert format_vehicles(empty).splitlines()[-1] == "(no vehicle yet)"
    last = format_vehicles(empty, waiting_on="tcp/127.0.0.1:7447").splitlines()[-1]
    assert last == "(waiting for vehicles on tcp/127.0.0.1:7447 …)"
