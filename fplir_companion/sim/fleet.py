"""A fleet in one process: a zenoh router, N SITLs and N services flying at once (``demo``).

``run_fleet`` is ``demo --vehicles N``: it opens a zenoh session in zenoh's own *router* mode
on a loopback TCP port (the endpoint every vehicle and ground station connects to), starts N
built-in SITLs and runs N ``run_service`` coroutines in one ``asyncio.TaskGroup``. Vehicle
``k`` (1..N) has

* vehicle id ``fplir<k>``, MAVLink ``sysid = target_sysid = k`` (its SITL's too),
* its own ``udpin`` port on 127.0.0.1, chosen free at run time,
* zenoh in client mode connected to the router only (no listen, no multicast scouting),
* the path and start point shifted ``(k - 1) * lane_east_m`` east (default 5 m), so that the
  vehicles fly parallel lanes instead of sharing airspace (every SITL integrates its vehicle
  alone: the lanes are what a ground station shows, not a collision model).

The router, every SITL and every telemetry session belong to this call and are closed on
every exit path (completion, a vehicle's failure, cancellation, Ctrl-C). A crash of one
service cancels the others and is raised as itself, as ``run_service`` does with its tasks.

The figure that matters for a fleet on a small computer is each vehicle's setpoint rate in
*vehicle* time (the SITL's ``time_boot_ms``): all services share one Python process and the
SITLs share the cores, so a loop that cannot keep up shows as a rate below the 10 Hz that
ArduPilot GUIDED needs. ``setpoint_rate_hz`` = setpoints sent / flight duration (first to
last guidance step, simulated seconds); ``max_step_gap_s`` is the longest pause between two
guidance steps in simulated seconds.

A fleet run passes only if every vehicle completed its path with no failsafe, kept at least
``MIN_SETPOINT_RATE_HZ`` of setpoints and never paused guidance for more than
``MAX_STEP_GAP_S``, both in vehicle time (``vehicle_problems``): a vehicle that arrived but was
flown by a stuttering stream is not a fleet that works on this computer.
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import json
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any

from fplir_companion.errors import ConfigError
from fplir_companion.files.config import CompanionConfig, MavlinkConfig, ZenohConfig
from fplir_companion.guidance.params import GuidanceParams
from fplir_companion.guidance.path import WaypointPath
from fplir_companion.guidance.vec import Vec3
from fplir_companion.service.contracts import ServiceOptions, ServiceReport
from fplir_companion.service.path_service import run_service
from fplir_companion.sim.sitl_process import SitlProcess, free_tcp_port, free_udp_port, start_sitl
from fplir_companion.telemetry.publisher import ZenohTelemetry

#: Sideways spacing of the vehicles' lanes (m, east).
LANE_EAST_M = 5.0
#: Setpoint rate every vehicle must keep while in control (Hz of vehicle time: ArduPilot's GUIDED needs 10).
MIN_SETPOINT_RATE_HZ = 10.0
#: Longest pause between two guidance steps a vehicle may have (s of vehicle time): five
#: setpoint periods at 10 Hz, as long as the service's own staleness bound
#: (``safety.telemetry_timeout_s``, 0.5 s by default).
MAX_STEP_GAP_S = 0.5

Progress = Callable[[str], None]


def free_tcp_endpoint(host: str = "127.0.0.1") -> str:
    """A zenoh TCP endpoint ``tcp/HOST:PORT`` on a port that was free a moment ago."""
    return f"tcp/{host}:{free_tcp_port(host)}"


class ZenohRouter:
    """A zenoh session in router mode listening on ``endpoint``; owned by this process.

    Services and ground stations connect to it in client mode; it routes between them as
    ``zenohd`` would.

    Raises
    ------
    ConfigError
        ``("[zenoh]", "listen", reason)`` when zenoh rejects the endpoint or cannot bind it.
    """

    def __init__(self, endpoint: str) -> None:
        import zenoh

        from fplir_companion.telemetry.publisher import _zenoh_reason

        conf = zenoh.Config()
        try:
            conf.insert_json5("mode", '"router"')
            conf.insert_json5("listen/endpoints", json.dumps([endpoint]))
            conf.insert_json5("connect/endpoints", "[]")
            conf.insert_json5("scouting/multicast/enabled", "false")
            # Typed loosely: zenoh's stubs leave close() unannotated.
            self._session: Any = zenoh.open(conf)
        except zenoh.ZError as exc:
            raise ConfigError("[zenoh]", "listen", _zenoh_reason(exc, endpoint)) from exc
        self.endpoint = endpoint

    def close(self) -> None:
        """Close the router session (idempotent)."""
        self._session.close()


@dataclass(frozen=True)
class FleetVehicle:
    """One vehicle of the fleet: its config and its path (already shifted into its lane)."""

    index: int
    cfg: CompanionConfig
    path: WaypointPath
    start_ned_m: Vec3
    east_offset_m: float


def _shift(p: Vec3, east_m: float) -> Vec3:
    return (p[0], p[1] + east_m, p[2])


def plan_fleet(
    cfg: CompanionConfig,
    path: WaypointPath,
    vehicles: int,
    router_endpoint: str,
    *,
    lane_east_m: float = LANE_EAST_M,
    udp_ports: Sequence[int] | None = None,
) -> list[FleetVehicle]:
    """The per-vehicle configs and paths of a fleet (pure apart from picking free ports).

    Vehicle ``k`` = 1..N: ``vehicle_id = f"fplir{k}"``, ``sysid = target_sysid = k``,
    ``connection = udpin:127.0.0.1:<free port>``, zenoh client of ``router_endpoint``,
    ``mission.auto_start = true``, path and start shifted ``(k - 1) * lane_east_m`` east.
    """
    if not 1 <= vehicles <= 255:
        raise ConfigError("--vehicles", "", f"must be 1..255 (MAVLink sysids), got {vehicles}")
    start = path.start_ned_m or path.waypoints_ned_m[0]
    out: list[FleetVehicle] = []
    for i in range(vehicles):
        k = i + 1
        east_m = i * lane_east_m
        port = udp_ports[i] if udp_ports is not None else free_udp_port()
        mav: MavlinkConfig = replace(
            cfg.mavlink, connection=f"udpin:127.0.0.1:{port}", sysid=k, target_sysid=k
        )
        zen: ZenohConfig = replace(
            cfg.zenoh,
            enabled=True,
            mode="client",
            listen=(),
            connect=(router_endpoint,),
            multicast_scouting=False,
        )
        vcfg = replace(
            cfg,
            vehicle_id=f"fplir{k}",
            mavlink=mav,
            zenoh=zen,
            mission=replace(cfg.mission, auto_start=True, path=None),
        )
        # Only the geometry moves: holds, take-off height and on_done are the path's own.
        vpath = replace(
            path,
            waypoints_ned_m=tuple(_shift(p, east_m) for p in path.waypoints_ned_m),
            start_ned_m=_shift(start, east_m),
        )
        out.append(FleetVehicle(k, vcfg, vpath, _shift(start, east_m), east_m))
    return out


def setpoint_figures(report: ServiceReport) -> dict[str, float | None]:
    """``setpoint_rate_hz`` and ``max_step_gap_s`` of a run, in vehicle time (module doc)."""
    t = [s.t_s for s in report.samples]
    if len(t) < 2 or t[-1] <= t[0]:
        return {"setpoint_rate_hz": None, "max_step_gap_s": None}
    gap = max(b - a for a, b in itertools.pairwise(t))
    return {
        "setpoint_rate_hz": round(report.setpoints_sent / (t[-1] - t[0]), 2),
        "max_step_gap_s": round(gap, 3),
    }


async def _fly(
    v: FleetVehicle,
    sitl: SitlProcess,
    tel: ZenohTelemetry,
    params: GuidanceParams,
    stop: asyncio.Event,
    budget_s: float,
    progress: Progress | None,
) -> dict[str, Any]:
    vid = v.cfg.vehicle_id

    def vehicle_progress(line: str) -> None:
        if progress is not None:
            progress(f"{vid:<7} {line}")

    t0 = time.monotonic()
    report = await run_service(
        v.cfg,
        v.path,
        params,
        stop=stop,
        telemetry=tel,
        connection=sitl.service_url,
        options=ServiceOptions(
            exit_when_done=True,
            mission_timeout_s=budget_s,
            progress=vehicle_progress,
            heartbeat_timeout_s=30.0,
            model="sitl",
            end_on_hold=True,
            stop_handover="request",
        ),
    )
    return {
        "vehicle_id": vid,
        "sysid": v.cfg.mavlink.sysid,
        "east_offset_m": v.east_offset_m,
        **report.summary,
        "failsafes": list(report.failsafes),
        "setpoints_sent": report.setpoints_sent,
        **setpoint_figures(report),
        "wall_s": round(time.monotonic() - t0, 2),
        "telemetry": tel.stats(),
    }


async def run_fleet(
    cfg: CompanionConfig,
    path: WaypointPath,
    params: GuidanceParams,
    *,
    vehicles: int,
    speedup: float,
    router_endpoint: str | None = None,
    progress: Progress | None = None,
    stop: asyncio.Event | None = None,
    lane_east_m: float = LANE_EAST_M,
) -> list[dict[str, Any]]:
    """Fly ``path`` with ``vehicles`` SITL vehicles at once through a zenoh router.

    Parameters
    ----------
    cfg:
        The base config; each vehicle gets a copy with its own id, sysid, port and zenoh
        client section (``plan_fleet``).
    path:
        The path of vehicle 1; vehicle k flies it ``(k - 1) * lane_east_m`` further east.
    params:
        Guidance parameters (all vehicles).
    vehicles:
        How many (1..255).
    speedup:
        The SITLs' ``--speedup``.
    router_endpoint:
        Where the router listens (``tcp/127.0.0.1:PORT``); default a free loopback port.
    progress:
        Called once the router and the SITLs are up, then with one line per vehicle about
        every 2 simulated seconds.
    stop:
        When set, every service brakes, hands over and returns (Ctrl-C, SIGTERM).
    lane_east_m:
        Spacing of the lanes (m, east).

    Returns
    -------
    list of dict
        Per vehicle, in order: ``vehicle_id``, ``sysid``, ``east_offset_m``, the run summary
        fields, ``failsafes``, ``setpoints_sent``, ``setpoint_rate_hz`` and
        ``max_step_gap_s`` (vehicle time), ``wall_s``, ``telemetry`` (publisher counters).

    Raises
    ------
    ConfigError
        A bad vehicle count or router endpoint.
    LinkError, MissionError
        From the first vehicle that failed (the others are cancelled, braked and stopped).
    """
    endpoint = router_endpoint or free_tcp_endpoint()
    fleet = plan_fleet(cfg, path, vehicles, endpoint, lane_east_m=lane_east_m)
    budget_s = 3.0 * (path.length_m / params.speed_m_s) / speedup + 60.0
    # Opened in this thread, one after the other, each pushed on the stack as soon as it
    # exists: a failure or a cancellation half-way leaves nothing running. All of it is quick
    # (a SITL is up in well under a second, a client session to a live router in
    # milliseconds) and nothing flies yet.
    with contextlib.ExitStack() as stack:
        router = ZenohRouter(endpoint)
        stack.callback(router.close)
        sitls: list[SitlProcess] = []
        for v in fleet:
            sitl = start_sitl(
                sysid=v.index,
                speedup=speedup,
                start_ned_m=v.start_ned_m,
                udp_port=_udp_port(v.cfg.mavlink.connection),
                signing_key_file=v.cfg.mavlink.signing_key_file,
            )
            stack.callback(sitl.stop)
            sitls.append(sitl)
        tels: list[ZenohTelemetry] = []
        for v in fleet:
            tel = ZenohTelemetry.open(v.cfg.zenoh, v.cfg.vehicle_id)
            stack.callback(tel.close)
            tels.append(tel)
        if progress is not None:
            progress(f"zenoh router at {endpoint}; {vehicles} SITLs at speed-up {speedup:g}")
        return await _fly_all(fleet, sitls, tels, params, budget_s, progress, stop)


def _udp_port(url: str) -> int:
    return int(url.rsplit(":", 1)[1])


async def _fly_all(
    fleet: Sequence[FleetVehicle],
    sitls: Sequence[SitlProcess],
    tels: Sequence[ZenohTelemetry],
    params: GuidanceParams,
    budget_s: float,
    progress: Progress | None,
    stop: asyncio.Event | None,
) -> list[dict[str, Any]]:
    # One stop event per vehicle: exit_when_done sets it when that vehicle is done, which
    # must not stop the others; the fleet's own stop is relayed to all of them.
    stops = [asyncio.Event() for _ in fleet]

    async def relay() -> None:
        if stop is None:
            return
        await stop.wait()
        for e in stops:
            e.set()

    try:
        async with asyncio.TaskGroup() as tg:
            tasks = [
                tg.create_task(_fly(v, s, t, params, e, budget_s, progress), name=v.cfg.vehicle_id)
                for v, s, t, e in zip(fleet, sitls, tels, stops, strict=True)
            ]
            relay_task = tg.create_task(relay(), name="stop-relay")
            await asyncio.wait(tasks)
            relay_task.cancel()
    except BaseExceptionGroup as eg:
        # One vehicle failed and the group cancelled the others: raise that failure itself.
        first = next(
            (e for e in eg.exceptions if not isinstance(e, asyncio.CancelledError)),
            eg.exceptions[0],
        )
        raise first from eg
    return [t.result() for t in tasks]


def _shown(value: float, limit: float, unit: str, decimals: int) -> str:
    """``value`` printed so that it never reads as ``limit`` itself (``9.96``, not ``10.0``)."""
    text = f"{value:.{decimals}f}"
    if float(text) == limit:
        text = f"{value:.{decimals + 1}f}"
    return f"{text} {unit}"


def vehicle_problems(row: Mapping[str, Any]) -> list[str]:
    """Why one vehicle of a fleet run failed (empty: it did not).

    A row of ``run_fleet``: not completed, failsafes, a setpoint rate below
    ``MIN_SETPOINT_RATE_HZ`` (or none at all: fewer than two guidance steps, unless a failsafe
    held the vehicle) and a longest gap
    between guidance steps above ``MAX_STEP_GAP_S``, in this order, each as a short phrase
    (``setpoint rate 8.2 Hz below 10 Hz``, ``longest gap 1.85 s above 0.5 s``).
    """
    problems: list[str] = []
    if not row["completed"]:
        problems.append("path not completed")
    if row["failsafes"]:
        problems.append(f"failsafes {', '.join(row['failsafes'])}")
    rate = row["setpoint_rate_hz"]
    if rate is None:
        if not row["failsafes"]:  # a failsafe that held the vehicle at once says why already
            problems.append("no setpoint rate: fewer than two guidance steps")
    elif rate < MIN_SETPOINT_RATE_HZ:
        problems.append(
            f"setpoint rate {_shown(rate, MIN_SETPOINT_RATE_HZ, 'Hz', 1)} "
            f"below {MIN_SETPOINT_RATE_HZ:g} Hz"
        )
    gap = row["max_step_gap_s"]
    if gap is not None and gap > MAX_STEP_GAP_S:
        problems.append(
            f"longest gap {_shown(gap, MAX_STEP_GAP_S, 's', 2)} above {MAX_STEP_GAP_S:g} s"
        )
    return problems


def fleet_failures(rows: Sequence[Mapping[str, Any]]) -> list[str]:
    """One line per failed vehicle, ``<vehicle_id>: <problem>; <problem>`` (empty: all passed).

    For example ``fplir3: setpoint rate 8.2 Hz below 10 Hz; longest gap 1.85 s above 0.5 s``.
    """
    out = []
    for r in rows:
        problems = vehicle_problems(r)
        if problems:
            out.append(f"{r['vehicle_id']}: {'; '.join(problems)}")
    return out


def fleet_ok(rows: Sequence[Mapping[str, Any]]) -> bool:
    """At least one vehicle, and every one passed (``vehicle_problems`` is empty for each)."""
    return bool(rows) and not fleet_failures(rows)
