"""The service against the real ArduCopter SITL firmware (``fplir_companion.sim.ardupilot_process``).

Skipped unless ``ARDUCOPTER_BIN`` names an ArduCopter SITL binary (``ARDUPILOT_DEFAULTS`` or the
``params/`` folder beside its ``bin/`` gives the defaults); a variable that is set but wrong fails
every test with its one-line ConfigError. Each test starts a fresh ArduCopter at ``--speedup 10``
with a recording ``UdpRelay`` on each of its two links::

    ArduCopter SERIAL1 -> bridge -> relay -> service     (udpin, in-process or `fplir-companion run`)
    ArduCopter SERIAL0 -> bridge -> relay -> ground station (GroundStation: the pilot)

so the assertions are about what really crossed the wire, and when (wall time of delivery), and
about where the vehicle really was (the ground station's LOCAL_POSITION_NED, which no cut of the
service's link stops; vehicle time from ``time_boot_ms``). The pilot hands over as a pilot does:
GUIDED, arm, sticks centred, NAV_TAKEOFF to 3 m; the service then joins the path and flies it.

Sticks centred: in LOITER ArduCopter climbs or sinks with the throttle stick, and the SITL's RC
input leaves it at 1000 µs (stick down), so a "hold" would descend at PILOT_SPEED_DN and land.
The pilot centres the sticks with one RC_CHANNELS_OVERRIDE (``RC_OVERRIDE_TIME = -1``: it
stays), after arming (ArduCopter refuses to arm with the throttle up).

Every wait polls a condition on vehicle state against a deadline; the only timed stimulus is the
2 s link cut itself.
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import math
import os
import re
import signal
import subprocess
import sys
import time
from collections.abc import AsyncIterator, Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TypeVar

import pytest

from fplir_companion.errors import ConfigError
from fplir_companion.files.config import CompanionConfig, parse_config
from fplir_companion.files.pathfile import load_path
from fplir_companion.guidance.metrics import following_error
from fplir_companion.mavlink import constants as c
from fplir_companion.mavlink.groundstation import GroundStation
from fplir_companion.service.contracts import ServiceOptions, ServiceReport
from fplir_companion.sim.ardupilot_binary import ARDUCOPTER_BIN_ENV, arducopter_from_env
from fplir_companion.sim.ardupilot_process import ArduCopterProcess, start_arducopter
from tests.integration.relay import LOOPBACK, Record, UdpRelay
from tests.integration.sitl_helpers import free_udp_port, write_path
from tests.integration.test_service_safety import service_task
from tests.integration.waits import wait_until, wait_until_blocking

FOUND: tuple[Path, list[Path]] | None = None
FOUND_ERROR: ConfigError | None = None
try:
    FOUND = arducopter_from_env()
except ConfigError as exc:  # set but wrong: every test fails with this line (see _found)
    FOUND_ERROR = exc
if FOUND is None and FOUND_ERROR is None:
    pytest.skip(
        f"{ARDUCOPTER_BIN_ENV} is not set (point it at an ArduCopter SITL binary)",
        allow_module_level=True,
    )

pytestmark = [pytest.mark.integration, pytest.mark.timeout(90)]

T = TypeVar("T")

GUIDED = c.COPTER_MODE_GUIDED
LOITER = c.COPTER_MODE_LOITER
SPEEDUP = 10.0
SPEED_M_S = 0.5
TAKEOFF_M = 3.0
#: The pilot's RC_CHANNELS_OVERRIDE stays until released (no 3 s timeout).
EXTRA_PARAMS = {"RC_OVERRIDE_TIME": -1.0}
#: EKF origin and GPS at --speedup 10 take ~4 s of wall time; this is the bound.
READY_TIMEOUT_S = 60.0
GCS_POSITION_HZ = 10.0
SETPOINT = "SET_POSITION_TARGET_LOCAL_NED"
#: The paper's scenario lifted into the air (NED m): the vehicle hovers at (0, 0, -3) after the
#: take-off, 5 m from the path's start.
PAPER_LIFTED: tuple[tuple[float, float, float], ...] = (
    (0.0, 5.0, -3.0),
    (6.0, 8.0, -4.5),
    (1.0, 12.0, -5.5),
    (6.0, 16.5, -6.0),
    (6.0, 23.2, -6.0),
)
#: A long straight first leg (room for a cut or a stop well before its corner), one corner. It
#: starts 2 m east of the hover and heads east: the join leg is in line with it (no corner
#: between them), and the vehicle is unambiguously before its start (the join goes there).
LEG: tuple[tuple[float, float, float], ...] = (
    (0.0, 2.0, -3.0),
    (0.0, 12.0, -3.0),
    (2.0, 12.0, -3.0),
)


def _found() -> tuple[Path, list[Path]]:
    if FOUND_ERROR is not None:
        pytest.fail(str(FOUND_ERROR), pytrace=False)
    assert FOUND is not None
    return FOUND


# --- the rig: ArduCopter and a recording relay on each link ------------------------------------


@dataclass
class Rig:
    """A running ArduCopter, the relays on its links, and where service and GCS listen."""

    ac: ArduCopterProcess
    gcs_wire: UdpRelay
    gcs_url: str
    svc_wire: UdpRelay | None
    svc_url: str

    @property
    def svc(self) -> UdpRelay:
        assert self.svc_wire is not None
        return self.svc_wire


@contextlib.contextmanager
def arducopter_rig(service_port: int | None = None) -> Iterator[Rig]:
    """ArduCopter (speed-up 10) with relays in front of the GCS and (unless ``service_port`` is
    given: then the bridge sends straight to it) the service; everything stopped on exit."""
    binary, defaults = _found()
    with contextlib.ExitStack() as stack:
        gcs_port = free_udp_port()
        gcs_wire = stack.enter_context(UdpRelay(gcs_port))
        svc_wire: UdpRelay | None = None
        if service_port is None:
            service_port = free_udp_port()
            svc_wire = stack.enter_context(UdpRelay(service_port))
        ac = start_arducopter(
            binary=binary,
            defaults=defaults,
            speedup=SPEEDUP,
            extra_params=EXTRA_PARAMS,
            service_port=svc_wire.in_port if svc_wire is not None else service_port,
            gcs_port=gcs_wire.in_port,
        )
        stack.callback(ac.stop)
        yield Rig(
            ac,
            gcs_wire,
            f"udpin:{LOOPBACK}:{gcs_port}",
            svc_wire,
            f"udpin:{LOOPBACK}:{service_port}",
        )


@pytest.fixture
def rig() -> Iterator[Rig]:
    with arducopter_rig() as r:
        yield r


# --- what crossed the wire -------------------------------------------------------------------


def autopilot(recs: Sequence[Record], msg_type: str) -> list[Record]:
    """Messages of ``msg_type`` from the autopilot itself (sysid 1, compid 1)."""
    return [
        r
        for r in recs
        if r.type == msg_type and r.msg.get_srcSystem() == 1 and r.msg.get_srcComponent() == 1
    ]


def positions(wire: UdpRelay) -> list[Record]:
    """LOCAL_POSITION_NED the autopilot sent over ``wire``."""
    return autopilot(wire.to_service(), "LOCAL_POSITION_NED")


def heartbeats(wire: UdpRelay, after_s: float = -math.inf) -> list[Record]:
    """The autopilot's HEARTBEATs over ``wire`` delivered after ``after_s``."""
    return [r for r in autopilot(wire.to_service(), "HEARTBEAT") if r.t_s > after_s]


def setpoints(wire: UdpRelay) -> list[Record]:
    return wire.to_sitl(SETPOINT)


def mode_requests(wire: UdpRelay) -> list[Record]:
    """DO_SET_MODE commands and SET_MODE messages the service sent."""
    out = []
    for r in wire.to_sitl():
        if r.type == "SET_MODE" or (
            r.type == "COMMAND_LONG" and r.msg.command == c.MAV_CMD_DO_SET_MODE
        ):
            out.append(r)
    return out


def is_zero(r: Record) -> bool:
    return (r.msg.vx, r.msg.vy, r.msg.vz) == (0.0, 0.0, 0.0)


def ned(r: Record) -> tuple[float, float, float]:
    return (float(r.msg.x), float(r.msg.y), float(r.msg.z))


def flying_along_leg(wire: UdpRelay, east_m: float) -> bool:
    """The service is following LEG's first segment beyond ``east_m`` (past the join leg)."""
    lps = positions(wire)
    sps = setpoints(wire)
    if not lps or not sps or is_zero(sps[-1]):
        return False
    n, e, _ = ned(lps[-1])
    return e > east_m and abs(n - LEG[0][0]) < 0.3


def vehicle_time_after(wire: UdpRelay, t_s: float, span_ms: int) -> list[Record]:
    """GCS positions delivered after wall time ``t_s`` covering ``span_ms`` of vehicle time
    (from the first of them); empty while they do not cover it yet."""
    lps = [r for r in positions(wire) if r.t_s > t_s]
    if not lps or lps[-1].msg.time_boot_ms < lps[0].msg.time_boot_ms + span_ms:
        return []
    t0 = lps[0].msg.time_boot_ms
    return [r for r in lps if r.msg.time_boot_ms <= t0 + span_ms]


# --- the pilot -------------------------------------------------------------------------------


def centre_sticks(gcs: GroundStation) -> None:
    """Roll, pitch, throttle and yaw sticks centred (RC_CHANNELS_OVERRIDE), confirmed by the
    autopilot's RC_CHANNELS."""
    gcs.request_streams({65: 5.0})  # RC_CHANNELS
    keep = 65535  # UINT16_MAX: this channel is not overridden
    gcs.conn.mav.rc_channels_override_send(1, 1, 1500, 1500, 1500, 1500, keep, keep, keep, keep)
    gcs.wait("RC_CHANNELS", lambda m: m.chan3_raw == 1500, 5.0)


def hand_over(gcs: GroundStation) -> None:
    """What the pilot does: GUIDED, arm, sticks centred, NAV_TAKEOFF to TAKEOFF_M (blocking)."""
    gcs.wait_ready_to_arm(READY_TIMEOUT_S)
    gcs.request_streams({c.MSG_ID_LOCAL_POSITION_NED: GCS_POSITION_HZ})
    gcs.set_mode(GUIDED)
    gcs.arm()
    centre_sticks(gcs)
    gcs.takeoff(TAKEOFF_M)


@contextlib.contextmanager
def ground_station(url: str) -> Iterator[GroundStation]:
    gcs = GroundStation(url)
    try:
        yield gcs
    finally:
        gcs.close()


@contextlib.asynccontextmanager
async def ground_station_task(url: str) -> AsyncIterator[GroundStation]:
    """``ground_station`` for async tests: its blocking start off the event loop."""
    gcs = await asyncio.to_thread(GroundStation, url)
    try:
        yield gcs
    finally:
        gcs.close()


# --- the service -----------------------------------------------------------------------------


def service_config(url: str) -> CompanionConfig:
    return parse_config(
        {
            "mavlink": {"connection": url},
            "mission": {"auto_start": False, "on_done": "hold"},
            "zenoh": {"enabled": False},
        },
        source="test",
    )


def wait_for(
    cond: Callable[[], T],
    timeout_s: float,
    what: str,
    proc: subprocess.Popen[bytes] | None = None,
    log: Path | None = None,
) -> T:
    """``wait_until_blocking`` that also fails at once if ``proc`` exits (quoting its ``log``)."""

    def check() -> T:
        if proc is not None and proc.poll() is not None:
            tail = log.read_text()[-2000:] if log is not None else ""
            pytest.fail(f"the service exited ({proc.returncode}) waiting for {what}:\n{tail}")
        return cond()

    return wait_until_blocking(check, timeout_s, what)


@contextlib.contextmanager
def service_process(
    tmp_path: Path, url: str, path_file: Path
) -> Iterator[tuple[subprocess.Popen[bytes], Path]]:
    """``fplir-companion run`` on ``url`` (pilot hand-over, hold at the end); killed on exit."""
    cfg_file = tmp_path / "companion.toml"
    cfg_file.write_text(
        f'[mavlink]\nconnection = "{url}"\n'
        '[mission]\nauto_start = false\non_done = "hold"\n'
        "[zenoh]\nenabled = false\n",
        encoding="utf-8",
    )
    log_path = tmp_path / "service.log"
    with open(log_path, "wb") as log:
        proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "fplir_companion",
                "run",
                "--config",
                str(cfg_file),
                "--path",
                str(path_file),
            ],
            stdout=log,
            stderr=subprocess.STDOUT,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )
    try:
        yield proc, log_path
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait(10.0)


def event_detail(report: ServiceReport, name: str) -> str:
    found = [e["detail"] for e in report.events if e["event"] == name]
    assert found, f"no {name} event in {[e['event'] for e in report.events]}"
    return str(found[0])


# --- a. hand-over by a ground station, the whole lifted paper path -----------------------------


async def test_a_gcs_hands_over_and_the_service_flies_the_lifted_paper_path(
    rig: Rig, tmp_path: Path
) -> None:
    path = load_path(write_path(tmp_path, PAPER_LIFTED, SPEED_M_S, "paper-lifted"))
    last_wp = PAPER_LIFTED[-1]
    opts = ServiceOptions(exit_when_done=True, mission_timeout_s=75.0)
    async with (
        service_task(service_config(rig.svc_url), path, opts) as (task, _stop),
        ground_station_task(rig.gcs_url) as gcs,
    ):
        await asyncio.to_thread(hand_over, gcs)
        report = await asyncio.wait_for(asyncio.shield(task), timeout=75.0)
        # The service's hand-over to LOITER at the end, and 2 s of vehicle time in it.
        asks = mode_requests(rig.svc)
        assert asks, "the service never asked for the hold mode"
        loiter = await wait_until(
            lambda: [
                r for r in heartbeats(rig.gcs_wire, asks[0].t_s) if r.msg.custom_mode == LOITER
            ],
            5.0,
            "a LOITER heartbeat after the service's request",
        )
        held = await wait_until(
            lambda: vehicle_time_after(rig.gcs_wire, loiter[0].t_s, 2000),
            5.0,
            "2 s of vehicle time in LOITER",
        )

    assert report.completed
    assert report.failsafes == []
    events = [e["event"] for e in report.events]
    # JOIN from the hover 5 m beside the path start, then FOLLOW through every waypoint.
    m = re.match(r"(\d+\.\d+) m from the path", event_detail(report, "join_started"))
    assert m is not None
    join_m = float(m.group(1))
    assert join_m == pytest.approx(5.0, abs=0.2)
    waypoints = [e["detail"] for e in report.events if e["event"] == "waypoint"]
    assert waypoints == [f"reached waypoint {k}" for k in range(2, 6)]
    assert events.index("join_started") < events.index("joined") < events.index("waypoint")
    # It waited for the take-off to end: its first setpoint after IN_AIR, at the take-off height.
    in_air = [
        r
        for r in autopilot(rig.svc.to_service(), "EXTENDED_SYS_STATE")
        if r.msg.landed_state == c.MAV_LANDED_STATE_IN_AIR
    ]
    sps = setpoints(rig.svc)
    assert in_air and sps and sps[0].t_s > in_air[0].t_s
    at_first = [r for r in positions(rig.svc) if r.t_s <= sps[0].t_s][-1]
    assert -at_first.msg.z == pytest.approx(TAKEOFF_M, abs=0.15)
    # Corner errors: 0.03-0.05 m measured (ArduCopter's own velocity loop at 0.5 m/s); 0.15 m
    # is three times that and still inside the ~0.21 m acceptance radii.
    corners = report.summary["corners"]
    assert len(corners) == 3
    corner_max = [cn["max_error_m"] for cn in corners]
    assert max(corner_max) < 0.15, corners
    # Once on the path (the join converged below 5 cm), it stays within 0.15 m of it.
    errs = [s.error_m for s in report.samples]
    on_path = next(k for k, e in enumerate(errs) if e < 0.05)
    follow_max = max(errs[on_path:])
    assert follow_max < 0.15
    # At the end: braked, then one request, LOITER, and nobody asked for anything else.
    assert [int(r.msg.param2) for r in asks] == [LOITER]
    before_ask = [r for r in sps if r.t_s < asks[0].t_s]
    assert before_ask and is_zero(before_ask[-1])
    assert not [r for r in sps if r.t_s > asks[0].t_s]
    assert {int(r.msg.custom_mode) for r in heartbeats(rig.gcs_wire, loiter[0].t_s)} == {LOITER}
    # The ground station saw it at the last waypoint and holding there.
    track = positions(rig.gcs_wire)
    closest_m = min(math.dist(ned(r), last_wp) for r in track)
    hold_m = max(math.dist(ned(r), last_wp) for r in held)
    assert closest_m < 0.2
    assert hold_m < 0.2
    print(
        f"measured: join {join_m:.2f} m, corners {corner_max}, follow max {follow_max:.3f} m, "
        f"closest to the last waypoint {closest_m:.3f} m, hold {hold_m:.3f} m"
    )


# --- b. the pilot takes it back with LOITER ----------------------------------------------------


async def test_b_pilot_switches_to_loiter_mid_path_and_the_stream_stops(
    rig: Rig, tmp_path: Path
) -> None:
    path = load_path(write_path(tmp_path, LEG, SPEED_M_S, "leg"))
    async with (
        service_task(service_config(rig.svc_url), path) as (task, _stop),
        ground_station_task(rig.gcs_url) as gcs,
    ):
        await asyncio.to_thread(hand_over, gcs)
        await wait_until(
            lambda: flying_along_leg(rig.svc, 5.0), 30.0, "the vehicle along the leg", task
        )
        await asyncio.to_thread(gcs.set_mode, LOITER)
        seen = await wait_until(
            lambda: [r for r in heartbeats(rig.svc) if r.msg.custom_mode == LOITER],
            5.0,
            "a LOITER heartbeat at the service",
            task,
        )
        t_hb = seen[0].t_s
        # Watch 5 s of vehicle time after it, on the service's own link.
        boot0 = [r for r in positions(rig.svc) if r.t_s <= t_hb][-1].msg.time_boot_ms
        await wait_until(
            lambda: positions(rig.svc)[-1].msg.time_boot_ms >= boot0 + 5000,
            10.0,
            "5 s of vehicle time after the LOITER heartbeat",
            task,
        )
        assert not task.done()  # still serving, just not flying
    report = task.result()

    sps = setpoints(rig.svc)
    before = [r for r in sps if r.t_s <= t_hb]
    after = [r for r in sps if r.t_s > t_hb]
    # It was streaming when the pilot took over (so the stop below is the heartbeat's doing).
    assert before and t_hb - before[-1].t_s < 0.1 and not is_zero(before[-1])
    last_after_s = max((r.t_s - t_hb for r in after), default=0.0)
    assert last_after_s <= 0.25, f"{len(after)} setpoints up to {last_after_s:.3f} s later"
    # Never a mode request from the service (not back to GUIDED, not at its own stop either).
    assert mode_requests(rig.svc) == []
    modes = [int(r.msg.custom_mode) for r in heartbeats(rig.gcs_wire, t_hb)]
    assert len(modes) >= 4 and set(modes) == {LOITER}
    assert "handover_lost" in [e["event"] for e in report.events]
    assert "mode LOITER" in event_detail(report, "handover_lost")
    assert not report.completed
    assert report.failsafes == []
    print(
        f"measured: {len(after)} setpoints after the LOITER heartbeat, the last "
        f"{last_after_s * 1000:.1f} ms after it; {len(modes)} LOITER heartbeats after it"
    )


# --- c. the autopilot -> service traffic cut for 2 s -----------------------------------------


async def test_c_traffic_cut_brakes_after_the_timeout_and_following_resumes(
    rig: Rig, tmp_path: Path
) -> None:
    path = load_path(write_path(tmp_path, LEG, SPEED_M_S, "leg"))
    cfg = service_config(rig.svc_url)
    timeout_s = cfg.safety.telemetry_timeout_s
    opts = ServiceOptions(exit_when_done=True, mission_timeout_s=75.0)
    async with (
        service_task(cfg, path, opts) as (task, _stop),
        ground_station_task(rig.gcs_url) as gcs,
    ):
        await asyncio.to_thread(hand_over, gcs)
        await wait_until(
            lambda: flying_along_leg(rig.svc, 4.0), 30.0, "the vehicle along the leg", task
        )
        rig.ac.bridge.cut("service")
        t_cut = time.monotonic()  # from here on nothing reaches the service
        try:
            await wait_until(
                lambda: [r for r in setpoints(rig.svc) if r.t_s > t_cut and is_zero(r)],
                2.0,
                "zero-velocity setpoints",
                task,
            )
            # The cut lasts 2 s of wall time: the stimulus, not a synchronisation.
            await asyncio.sleep(max(0.0, t_cut + 2.0 - time.monotonic()))
        finally:
            rig.ac.bridge.restore("service")
        t_back = time.monotonic()
        report = await asyncio.wait_for(asyncio.shield(task), timeout=60.0)

    sps = setpoints(rig.svc)
    # Nothing reached the service during the cut but what the bridge had already sent (in the
    # relay's hands for a few ms).
    leaked = [r.t_s - t_cut for r in rig.svc.to_service() if t_cut < r.t_s <= t_back]
    assert max(leaked, default=0.0) < 0.05
    t_last_pos = max(r.t_s for r in positions(rig.svc) if r.t_s <= t_back)
    during = [r for r in sps if t_cut < r.t_s <= t_back]
    zeros = [r for r in during if is_zero(r)]
    assert zeros, "no brake during the cut"
    # The brake comes telemetry_timeout_s (0.5 s, the service's clock) after the last position
    # the service was given: not before it, and within one setpoint period and scheduling.
    brake_s = zeros[0].t_s - t_last_pos
    assert timeout_s - 0.005 <= brake_s <= 0.8
    assert 0.45 <= zeros[0].t_s - t_cut <= 0.8
    # Until then it repeated the last guidance output; from then on only brakes, >= 10 Hz.
    assert all(not is_zero(r) for r in during if r.t_s < zeros[0].t_s)
    assert all(is_zero(r) for r in during if r.t_s >= zeros[0].t_s)
    assert max(b.t_s - a.t_s for a, b in itertools.pairwise(zeros)) < 0.2
    # Following resumes with the traffic and the path completes.
    resumed = [r for r in sps if r.t_s > t_back and not is_zero(r)]
    assert resumed and resumed[0].t_s - t_back < 0.5
    assert report.completed
    assert report.failsafes == ["stale_telemetry"]
    events = [e["event"] for e in report.events]
    assert events.index("telemetry_stale") < events.index("telemetry_fresh")
    # Where the vehicle really was (the ground station's link was never cut): on the path, from
    # the cut to the end of the path.
    t_end = mode_requests(rig.svc)[0].t_s
    track = [r for r in positions(rig.gcs_wire) if t_cut <= r.t_s <= t_end]
    off_m = max(following_error(path, ned(r)).error_m for r in track)
    assert off_m < 0.5
    cut = [r for r in positions(rig.gcs_wire) if t_cut <= r.t_s <= t_back]
    cut_ms = cut[-1].msg.time_boot_ms - cut[0].msg.time_boot_ms
    print(
        f"measured: brake {brake_s:.3f} s after the last position ({zeros[0].t_s - t_cut:.3f} s "
        f"after the cut), resumed {resumed[0].t_s - t_back:.3f} s after restore, off the path "
        f"<= {off_m:.3f} m, moved {cut[-1].msg.y - cut[0].msg.y:.2f} m east in the "
        f"{cut_ms / 1000:.1f} s of vehicle time cut"
    )


# --- d. SIGTERM to `fplir-companion run` mid-path --------------------------------------------


def test_d_sigterm_mid_path_hands_over_to_loiter_and_exits_0(rig: Rig, tmp_path: Path) -> None:
    path_file = write_path(tmp_path, LEG, SPEED_M_S, "leg")
    with (
        service_process(tmp_path, rig.svc_url, path_file) as (proc, log_path),
        ground_station(rig.gcs_url) as gcs,
    ):
        hand_over(gcs)
        wait_for(
            lambda: flying_along_leg(rig.svc, 5.0),
            30.0,
            "the vehicle along the leg",
            proc,
            log_path,
        )
        t_term = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        rc = proc.wait(timeout=5.0)
        exit_s = time.monotonic() - t_term
        loiter = wait_for(
            lambda: [r for r in heartbeats(rig.gcs_wire, t_term) if r.msg.custom_mode == LOITER],
            5.0,
            "a LOITER heartbeat after the SIGTERM",
        )
        held = wait_for(
            lambda: vehicle_time_after(rig.gcs_wire, loiter[0].t_s, 2000),
            5.0,
            "2 s of vehicle time in LOITER",
        )
    text = log_path.read_text()
    assert rc == 0, text[-2000:]
    assert exit_s < 5.0
    sps = setpoints(rig.svc)
    before = [r for r in sps if r.t_s < t_term]
    after = [r for r in sps if r.t_s >= t_term]
    assert before and not is_zero(before[-1])  # flying when the signal came
    # Then brakes only: at most the guidance step already under way when the signal arrived
    # (within 0.1 s of it) precedes them.
    brakes = [r for r in after if is_zero(r)]
    late = [r.t_s - t_term for r in after if not is_zero(r)]
    assert len(brakes) >= 3
    assert all(r.t_s < brakes[0].t_s for r in after if not is_zero(r))
    assert max(late, default=0.0) < 0.1
    asks = mode_requests(rig.svc)
    assert [int(r.msg.param2) for r in asks] == [LOITER]
    assert asks[0].t_s > t_term
    assert {int(r.msg.custom_mode) for r in heartbeats(rig.gcs_wire, loiter[0].t_s)} == {LOITER}
    p0 = ned(held[0])
    drift_m = max(math.dist(ned(r), p0) for r in held)
    assert drift_m < 0.5
    assert "Traceback" not in text
    print(
        f"measured: exit 0 after {exit_s:.2f} s, {len(late)} guidance setpoints after the signal, "
        f"then {len(brakes)} brakes; drift {drift_m:.3f} m over 2 s in LOITER"
    )


# --- e. the service started 20 s before the autopilot -------------------------------------------


@pytest.mark.timeout(180)
def test_e_service_started_before_the_autopilot_joins_and_flies(tmp_path: Path) -> None:
    _found()
    path_file = write_path(tmp_path, LEG, SPEED_M_S, "leg")
    port = free_udp_port()
    url = f"udpin:{LOOPBACK}:{port}"
    with service_process(tmp_path, url, path_file) as (proc, log_path):
        # Its second reminder (one every 10 s): it keeps waiting, alive, however long it takes.
        waiting = f"waiting for the autopilot heartbeat on {url}, 20 s"
        wait_for(lambda: waiting in log_path.read_text(), 40.0, repr(waiting), proc, log_path)
        with arducopter_rig(service_port=port) as rig, ground_station(rig.gcs_url) as gcs:
            t0 = time.monotonic()
            hand_over(gcs)
            # It flies the whole path and hands over to LOITER at its end.
            loiter = wait_for(
                lambda: [r for r in heartbeats(rig.gcs_wire, t0) if r.msg.custom_mode == LOITER],
                45.0,
                "LOITER at the end of the path",
                proc,
                log_path,
            )
            track = [r for r in positions(rig.gcs_wire) if r.t_s <= loiter[0].t_s]
            proc.send_signal(signal.SIGTERM)
            rc = proc.wait(timeout=5.0)
    text = log_path.read_text()
    assert rc == 0, text[-2000:]
    m = re.search(r"join_started: (\d+\.\d+) m from the path", text)
    assert m is not None and float(m.group(1)) == pytest.approx(2.0, abs=0.2)
    for line in ("joined: on segment 1", "reached waypoint 2", "reached waypoint 3"):
        assert line in text
    assert "path complete: switching to LOITER" in text
    assert "Traceback" not in text
    closest_m = min(math.dist(ned(r), LEG[-1]) for r in track)
    assert closest_m < 0.2
    print(f"measured: join {m.group(1)} m, closest to the last waypoint {closest_m:.3f} m")
