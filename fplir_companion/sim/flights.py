"""Fly the service against a SITL on loopback: ``demo``, ``compare --model sitl|ardupilot``.

Built-in SITL (``fly_in_sitl``): one flight = one ``fplir-sitl`` child (the robot on the ground
below the path's start), one ``run_service`` with ``auto_start`` on, ended when the path is
complete (or a bound on wall time runs out), the child stopped on every exit path.

ArduCopter SITL (``fly_in_ardupilot``, ``fly_auto_in_ardupilot``): one flight = one fresh
ArduCopter (``sim.ardupilot_process``, flying ArduPilot's built-in hexa, or ``fplir-sitl --autopilot
ardupilot``, flying the FPLIR model: ``ArduPilotSitl.physics``) and a ground station on its
second link. The same start for
every method: the ground station waits until ArduCopter is ready to arm, switches to GUIDED,
arms and takes off at home to the first waypoint's height, as a pilot would, and waits until
IN_AIR and a short hover. Then either the service (``auto_start`` off) takes over in GUIDED and
flies the path, or the ground station uploads the path as a mission (WPNAV_SPEED from the path
speed) and switches to AUTO; ArduCopter's own LOCAL_POSITION_NED is measured with the same
metrics, and a waypoint counts as switched when MISSION_CURRENT moves past it. Paths are flown
as ``ardupilot_path`` makes them: home (the take-off point) below the path's start, and a path
that starts on the ground lifted clear of it. The ground station is blocking pymavlink: its
calls run in a worker thread (``asyncio.to_thread``), never on the event loop.
"""

from __future__ import annotations

import asyncio
import math
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

from fplir_companion.errors import ConfigError, LinkError, MissionError
from fplir_companion.files.config import CompanionConfig
from fplir_companion.guidance.conductors import Obstacle
from fplir_companion.guidance.metrics import following_error, run_metrics
from fplir_companion.guidance.params import GuidanceParams
from fplir_companion.guidance.path import WaypointPath
from fplir_companion.guidance.vec import Vec3
from fplir_companion.mavlink import constants as mav
from fplir_companion.mission.plan import PlannedFlight, PlannedStep, PlannedWalk
from fplir_companion.service.contracts import (
    CycleReport,
    ServiceOptions,
    ServiceReport,
    TelemetrySink,
)
from fplir_companion.service.cycle_runner import (
    LAND_BUDGET_S,
    LIFT_OFF_BUDGET_S,
    ON_LINE_BUDGET_S,
    WALK_MARGIN_S,
    run_cycle,
)
from fplir_companion.service.path_service import run_service
from fplir_companion.service.planning import service_params
from fplir_companion.sim.experiments import Run
from fplir_companion.sim.sitl_process import SitlProcess, free_udp_port, start_sitl

if TYPE_CHECKING:
    from fplir_companion.mavlink.groundstation import GroundStation


def wind_args(wind_ned_m_s: Vec3, gust_m_s: float = 0.0) -> tuple[str, ...]:
    """``fplir-sitl``'s ``--wind`` for a steady wind (N, E, D m/s) and ``--gust`` for its
    Dryden gust intensity (m/s); none for calm air. One argument each, with ``=``, so a
    negative first component is not read as an option. The gust's seed is fplir-sitl's default
    (0): every flight of a comparison flies the same gusts."""
    out: tuple[str, ...] = ()
    if any(wind_ned_m_s):
        out += ("--wind=" + ",".join(repr(float(v)) for v in wind_ned_m_s),)
    if gust_m_s > 0.0:
        out += (f"--gust={float(gust_m_s)!r}",)
    return out


def flight_budget_s(path: WaypointPath, params: GuidanceParams, speedup: float) -> float:
    """Wall-time bound of one flight: three times the cruise time, plus take-off margin (s)."""
    return 3.0 * (path.length_m / params.speed_m_s) / speedup + 60.0


def lockstep_args(lockstep: bool) -> tuple[str, ...]:
    """``fplir-sitl --lockstep`` when ``lockstep``: the SITL holds its physics after each
    position until the service's setpoint for it arrives, so a flight is the same on a loaded
    host (``--speedup`` then a cap, not a promise)."""
    return ("--lockstep",) if lockstep else ()


async def fly_in_sitl(
    cfg: CompanionConfig,
    path: WaypointPath,
    params: GuidanceParams,
    *,
    speedup: float = 10.0,
    stop: asyncio.Event | None = None,
    telemetry: TelemetrySink | None = None,
    progress: Callable[[str], None] | None = None,
    sitl_args: tuple[str, ...] = (),
    autopilot: str = "builtin",
) -> ServiceReport:
    """Start a SITL, fly ``path`` with the service (auto_start), stop the SITL, report.

    ``autopilot`` ``"ardupilot"``: ``fplir-sitl --autopilot ardupilot`` (``start_sim``).

    Raises
    ------
    LinkError
        The SITL did not start or the link failed.
    MissionError
        A command was refused or the flight ran past its wall-time bound.
    """
    cfg = replace(cfg, mission=replace(cfg.mission, auto_start=True))
    start = path.start_ned_m or path.waypoints_ned_m[0]
    sitl = await start_sim(cfg, autopilot, speedup, start, sitl_args)
    budget_s = flight_budget_s(path, params, speedup)
    model = "ardupilot" if autopilot == "ardupilot" else "sitl"
    try:
        return await _bounded_flight(
            cfg, path, params, sitl.service_url, model, budget_s, stop, telemetry, progress
        )
    finally:
        sitl.stop()


#: What ``fplir-sitl --autopilot`` takes.
AUTOPILOTS = ("builtin", "ardupilot")


async def start_sim(
    cfg: CompanionConfig,
    autopilot: str,
    speedup: float,
    start_ned_m: Vec3,
    sitl_args: Sequence[str] = (),
    conductors: str | Path | None = None,
    serve_tcp: bool = False,
) -> SitlProcess:
    """``fplir-sitl`` with the robot on the ground below ``start_ned_m``, ready to fly
    (``serve_tcp``: its TCP port served too, for a ground station; always with ArduCopter).

    With ``autopilot`` ``"ardupilot"`` it is ArduCopter flying our physics
    (``--autopilot ardupilot``, ARDUCOPTER_BIN), and a ground station on its TCP port waits
    until ArduCopter is ready to arm (its EKF has a position), as a pilot would.

    Raises
    ------
    LinkError
        It did not start, or ArduCopter was not ready to arm in time.
    """
    if autopilot not in AUTOPILOTS:
        raise ConfigError("--autopilot", "", f"unknown {autopilot!r} (use builtin or ardupilot)")
    on_ardupilot = autopilot == "ardupilot"
    # On this thread, not a worker's: the child dies with the thread that started it
    # (PR_SET_PDEATHSIG), and a worker thread may end before the flight does.
    sitl = start_sitl(
        speedup=speedup,
        start_ned_m=start_ned_m,
        conductors=conductors,
        extra_args=(*sitl_args, *(("--autopilot", "ardupilot") if on_ardupilot else ())),
        signing_key_file=cfg.mavlink.signing_key_file,
        serve_tcp=serve_tcp or on_ardupilot,
        ready_timeout_s=ARDUPILOT_READY_S if on_ardupilot else 15.0,
    )
    if on_ardupilot:
        try:
            await asyncio.to_thread(_ready_to_arm, sitl, speedup)
        except BaseException:
            sitl.stop()
            raise
    return sitl


async def _bounded_flight(
    cfg: CompanionConfig,
    path: WaypointPath,
    params: GuidanceParams,
    url: str,
    model: str,
    budget_s: float,
    stop: asyncio.Event | None,
    telemetry: TelemetrySink | None,
    progress: Callable[[str], None] | None,
) -> ServiceReport:
    """One ``run_service`` flight against a started simulator, ended when the path is done.

    The mission bound (``budget_s``) runs from the take-off; a second bound, a minute longer,
    covers the whole flight with start-up and shutdown, so a flight never hangs its caller. A
    stop (Ctrl-C) brakes and requests the hold mode without waiting for an acknowledgement
    (``ServiceOptions.stop_handover``): the simulator goes with the flight, so the stop is
    immediate, where ``run`` on the robot waits for the hand-over to be confirmed.
    """
    flight = run_service(
        cfg,
        path,
        params,
        stop=stop if stop is not None else asyncio.Event(),
        telemetry=telemetry,
        connection=url,
        options=ServiceOptions(
            exit_when_done=True,
            mission_timeout_s=budget_s,
            progress=progress,
            heartbeat_timeout_s=30.0,
            model=model,
            # Nobody takes a simulated vehicle over: a failsafe's hold ends the flight with its
            # report (not completed, the failsafes) instead of waiting for the timeout.
            end_on_hold=True,
            # The simulator is stopped right after this flight (a Ctrl-C reaches it as well):
            # a stop requests the hold mode once and does not wait for its acknowledgement.
            stop_handover="request",
        ),
    )
    try:
        return await asyncio.wait_for(flight, budget_s + 60.0)
    except TimeoutError:
        raise MissionError(
            f"flight of {path.name} did not end within {budget_s + 60.0:.0f} s"
        ) from None


def cycle_budget_s(cfg: CompanionConfig, plan: Sequence[PlannedStep], speedup: float) -> float:
    """Wall-time bound of a whole work cycle (s): every flight's ``flight_budget_s`` and every
    landing's, walk's and lift-off's vehicle-time bound at ``speedup``, plus a minute."""
    total_s = 60.0
    for step in plan:
        if isinstance(step, PlannedFlight):
            params = service_params(cfg, None, step.path.speed_m_s)
            total_s += flight_budget_s(step.path, params, speedup)
        elif isinstance(step, PlannedWalk):
            walk_s = 3.0 * step.length_m / step.speed_m_s + WALK_MARGIN_S + ON_LINE_BUDGET_S
            total_s += walk_s / speedup
        else:
            total_s += (LAND_BUDGET_S + LIFT_OFF_BUDGET_S + ON_LINE_BUDGET_S) / speedup
    return total_s


async def fly_cycle_in_sitl(
    cfg: CompanionConfig,
    plan: Sequence[PlannedStep],
    obstacles: Sequence[Obstacle],
    conductors_file: str | Path,
    start_ned_m: Vec3,
    *,
    speedup: float = 10.0,
    stop: asyncio.Event | None = None,
    telemetry: TelemetrySink | None = None,
    progress: Callable[[str], None] | None = None,
    wind_ned_m_s: Vec3 = (0.0, 0.0, 0.0),
    gust_m_s: float = 0.0,
    lockstep: bool = False,
    autopilot: str = "builtin",
) -> CycleReport:
    """Start a SITL with the line (``--conductors``), the robot on the ground below
    ``start_ned_m``, a steady wind of ``wind_ned_m_s`` (N, E, D m/s: the air's velocity) and
    Dryden gusts of intensity ``gust_m_s``, and ``lockstep`` (``lockstep_args``);
    fly the planned work cycle with ``run_cycle``; stop the SITL; report.

    ``autopilot`` ``"ardupilot"``: the real ArduCopter flying the same physics and line
    (``start_sim``); a collision the physics reports only on its stderr (its STATUSTEXT lost)
    fails the report too.

    Each flight has the wall-time bound of ``flight_budget_s`` (the longest of them), the whole
    cycle ``cycle_budget_s``. A stop brakes and requests the hold mode once without waiting
    (the simulator stops with the demo).

    Raises
    ------
    LinkError
        The SITL did not start or the link failed.
    MissionError
        The cycle ran past its wall-time bound.
    """
    flights = [s for s in plan if isinstance(s, PlannedFlight)]
    per_flight_s = max(
        (
            flight_budget_s(f.path, service_params(cfg, None, f.path.speed_m_s), speedup)
            for f in flights
        ),
        default=60.0,
    )
    budget_s = cycle_budget_s(cfg, plan, speedup)
    on_ardupilot = autopilot == "ardupilot"
    sitl = await start_sim(
        cfg,
        autopilot,
        speedup,
        start_ned_m,
        wind_args(wind_ned_m_s, gust_m_s) + lockstep_args(lockstep),
        conductors_file,
    )
    try:
        cycle = run_cycle(
            cfg,
            plan,
            obstacles,
            stop=stop if stop is not None else asyncio.Event(),
            telemetry=telemetry,
            connection=sitl.service_url,
            options=ServiceOptions(
                mission_timeout_s=per_flight_s,
                progress=progress,
                heartbeat_timeout_s=30.0,
                model="ardupilot" if on_ardupilot else "sitl",
                stop_handover="request",
            ),
        )
        try:
            report = await asyncio.wait_for(cycle, budget_s)
        except TimeoutError:
            raise MissionError(f"work cycle did not end within {budget_s:.0f} s") from None
        if on_ardupilot:
            report = _with_physics_collisions(report, sitl.stderr_lines())
        return report
    finally:
        sitl.stop()


#: Bound on ``fplir-sitl --autopilot ardupilot``'s ready line (s of wall time).
ARDUPILOT_READY_S = 120.0
#: Vehicle time ArduCopter may take to be ready to arm after its start (s; about 40 here).
ARDUPILOT_ARMABLE_S = 90.0


def _ready_to_arm(sitl: SitlProcess, speedup: float) -> None:
    """Until ArduCopter behind ``sitl`` is ready to arm (bounded; blocking)."""
    from fplir_companion.mavlink.groundstation import GroundStation

    gs = GroundStation(sitl.tcp_url)
    try:
        gs.wait_ready_to_arm(ARDUPILOT_ARMABLE_S / speedup + 30.0)
    except TimeoutError as exc:
        raise LinkError(f"ArduCopter: {exc}") from None
    finally:
        gs.close()


def _with_physics_collisions(report: CycleReport, stderr: Sequence[str]) -> CycleReport:
    """``report`` with the collisions ``fplir-sitl`` printed (``... warning: collision ...``)
    that the cycle did not hear of."""
    found = [line.split("warning: ", 1)[1] for line in stderr if "warning: collision with " in line]
    if not found or report.collision:
        return report
    return replace(report, collision=found[0])


def report_to_run(
    report: ServiceReport, path: WaypointPath, params: GuidanceParams, model: str = "sitl"
) -> Run:
    """A service flight as an ``experiments.Run`` (for the compare table and figures)."""
    s = report.samples
    times = tuple(x.t_s for x in s)
    errors = tuple(x.error_m for x in s)
    switches: dict[int, float] = {}
    radii: dict[int, float] = {}
    for c in report.summary["corners"]:
        if c["switch_time_s"] is not None:
            switches[c["index"]] = c["switch_time_s"]
            radii[c["index"]] = c["acceptance_radius_m"] or float("nan")
    n_last = len(path.waypoints_ned_m) - 1
    if report.completed and s:
        switches[n_last] = times[-1]
    metrics = run_metrics(
        path, times, errors, switches, radii, report.completed, holds_s=report.holds_s
    )
    return Run(
        path,
        params,
        model,
        times,
        tuple(x.pos_ned_m for x in s),
        errors,
        tuple(x.output for x in s),
        switches,
        radii,
        metrics,
    )


# --- ArduCopter SITL ------------------------------------------------------------------------

#: A path whose first waypoint is lower than this (m up) starts on the ground (as paper-abc).
GROUND_START_M = 0.5
#: How far such a path is lifted for ArduCopter (m): its take-off and land detector work near
#: the ground, and AUTO would land at a waypoint at ground level.
ARDUPILOT_LIFT_M = 3.0
#: Hover after the take-off (or the move to a hand-over point) before the flight starts
#: (s of vehicle time): every method starts from the same settled hover.
HOVER_SETTLE_S = 2.0
#: A move to a hand-over point has arrived within this distance (m) and below this speed (m/s).
_ARRIVED_M = 0.15
_ARRIVED_SPEED_M_S = 0.1
#: GCS streams: LOCAL_POSITION_NED, MISSION_CURRENT (20 Hz, so a switch is timed to 50 ms),
#: EXTENDED_SYS_STATE.
_GCS_STREAMS_HZ: dict[int, float] = {
    mav.MSG_ID_LOCAL_POSITION_NED: 20.0,
    42: 20.0,
    mav.MSG_ID_EXTENDED_SYS_STATE: 5.0,
}
_MISSION_STATE_COMPLETE = 5
#: AUTO's speed parameters set to the path speed (cm/s): horizontal, climb and descent.
AUTO_SPEED_PARAMS = ("WPNAV_SPEED", "WPNAV_SPEED_UP", "WPNAV_SPEED_DN")


def ardupilot_path(path: WaypointPath) -> WaypointPath:
    """``path`` as it is flown on ArduCopter, whose home (the take-off point) is the origin.

    Shifted horizontally so that its start (``start_ned_m``, else the first waypoint) is above
    home, as ``fplir-sitl`` puts the robot on the ground below the start; and, when its first
    waypoint is on the ground (lower than ``GROUND_START_M``), lifted by ``ARDUPILOT_LIFT_M``.
    Only a translation: lengths, corner angles and climbs are the path's own, so every metric
    means what it means on the other models. Name, holds, take-off height and on_done are kept;
    the start becomes home.
    """
    start = path.start_ned_m or path.waypoints_ned_m[0]
    lift = ARDUPILOT_LIFT_M if -path.waypoints_ned_m[0][2] < GROUND_START_M else 0.0
    dn, de = -start[0], -start[1]
    wps = tuple((n + dn, e + de, d - lift) for n, e, d in path.waypoints_ned_m)
    return replace(path, waypoints_ned_m=wps, start_ned_m=(0.0, 0.0, 0.0))


def auto_switch_times(
    mission_current: Sequence[tuple[float, int]], n_waypoints: int, complete_s: float | None
) -> dict[int, float]:
    """When an AUTO flight passed each waypoint of the path, from its MISSION_CURRENT samples.

    Parameters
    ----------
    mission_current:
        ``(vehicle time s, MISSION_CURRENT.seq)`` in the order received. Mission item k
        (1..n; item 0 is home) is path waypoint k - 1, so waypoint i is passed when seq first
        moves past i + 1 (several at once when seq jumps).
    n_waypoints:
        Waypoints in the path (n).
    complete_s:
        When the mission completed (the last waypoint reached), or None.

    Returns
    -------
    dict
        Waypoint index (0-based) -> switch time (s), as ``run_metrics`` takes it.
    """
    out: dict[int, float] = {}
    for t, seq in mission_current:
        for i in range(min(seq - 1, n_waypoints - 1)):
            out.setdefault(i, t)
    if complete_s is not None:
        for i in range(n_waypoints - 1):
            out.setdefault(i, complete_s)
        out[n_waypoints - 1] = complete_s
    return out


def first_on_path_s(run: Run) -> float | None:
    """When the run first flew the path itself (s): its waypoint-0 switch, else the first step
    whose guidance projection lies on the path (the end of a join leg); None without samples."""
    t0 = run.switch_times_s.get(0)
    if t0 is not None:
        return t0
    for t, out in zip(run.times_s, run.outputs, strict=False):
        if following_error(run.path, out.proj_ned_m).error_m < 1e-6:
            return t
    return run.times_s[0] if run.times_s else None


def path_time_s(run: Run) -> float | None:
    """Path time (s): from the first waypoint passed to the last reached; None if not reached."""
    t_end = run.switch_times_s.get(len(run.path.waypoints_ned_m) - 1)
    t0 = first_on_path_s(run)
    if t_end is None or t0 is None:
        return None
    return t_end - t0


#: What ArduCopter flies: ``fplir``, the FPLIR's 6-DOF model (``fplir-sitl --autopilot
#: ardupilot``), or ``hexa``, ArduPilot's own light built-in hexarotor (``--model hexa``).
ARDUPILOT_PHYSICS = ("fplir", "hexa")
#: Bound on ``fplir-sitl --autopilot ardupilot``'s ready line (it waits up to 60 s itself).
_FPLIR_READY_S = 90.0
#: Bound on its stop: it stops ArduCopter (5 s at most) and deletes the namespace.
_FPLIR_STOP_S = 15.0


@dataclass(frozen=True, slots=True)
class ArduPilotSitl:
    """Which ArduCopter SITL to start, and how.

    ``physics`` ``hexa`` starts ArduCopter with its built-in hexarotor
    (``sim.ardupilot_process.start_arducopter``); ``fplir`` starts ``fplir-sitl --autopilot
    ardupilot`` (ArduCopter flying the FPLIR model over its JSON interface), a child process
    that sends the same two links to the service's and the ground station's ports.
    ``extra_params`` (parameters loaded at start) are only for ``hexa``: ``fplir`` loads
    ``sitl/ardupilot/fplir-hexa.parm``.

    The air, ``wind_ned_m_s`` (NED m/s) and ``gust_m_s``, is the same for every flight started
    from this (the service's and AUTO's): for ``hexa`` ArduCopter's own SIM_WIND_* parameters
    (``sim.ardupilot_params.ardupilot_wind_params``, loaded at start with ``extra_params``), for
    ``fplir`` ``fplir-sitl``'s ``--wind`` and ``--gust`` (its JSON physics' Dryden model).
    ``lockstep`` (``fplir`` only): ArduCopter's physics waits for the service's setpoint after
    each position (``fplir-sitl --lockstep``); AUTO, with no service streaming, is never held.
    """

    binary: Path
    defaults: tuple[Path, ...]
    speedup: float = 10.0
    extra_params: Mapping[str, float] | None = None
    physics: str = "hexa"
    wind_ned_m_s: Vec3 = (0.0, 0.0, 0.0)
    gust_m_s: float = 0.0
    lockstep: bool = False

    def __post_init__(self) -> None:
        if self.lockstep and self.physics != "fplir":
            raise ConfigError(
                "--lockstep",
                "",
                "only with --physics fplir (ArduCopter's own physics keeps its pace)",
            )
        if self.physics not in ARDUPILOT_PHYSICS:
            raise ConfigError(
                "physics", "", f"unknown {self.physics!r} (use {', '.join(ARDUPILOT_PHYSICS)})"
            )
        if self.physics == "fplir" and self.extra_params:
            raise ConfigError("extra_params", "", "only with physics hexa")

    def hexa_params(self) -> dict[str, float]:
        """The parameters ``hexa`` starts with: ``extra_params`` and the air's SIM_WIND_*.

        Raises
        ------
        ConfigError
            ``extra_params`` set a SIM_WIND_* parameter that the air sets too.
        """
        from fplir_companion.sim.ardupilot_params import ardupilot_wind_params

        out = dict(self.extra_params or {})
        air = ardupilot_wind_params(self.wind_ned_m_s, self.gust_m_s)
        for name, value in air.items():
            if name in out and out[name] != value:
                raise ConfigError("extra_params", name, "is set by the wind and gust too")
            out[name] = value
        return out

    def wall_s(self, vehicle_s: float) -> float:
        """A wall-time bound for ``vehicle_s`` of simulated time, with a margin (s)."""
        return vehicle_s / self.speedup + 15.0


class _Autopilot(Protocol):
    """A started ArduCopter SITL: where the service and the ground station listen."""

    @property
    def service_url(self) -> str: ...

    @property
    def gcs_url(self) -> str: ...

    def stop(self) -> object: ...


@dataclass(frozen=True, slots=True)
class FplirArduCopter:
    """A running ``fplir-sitl --autopilot ardupilot``: ArduCopter's SERIAL1 goes to
    ``service_url``, SERIAL0 to ``gcs_url`` (both ``udpin`` on 127.0.0.1)."""

    sitl: SitlProcess

    @property
    def service_url(self) -> str:
        """Where the service listens (the first ``--out`` port)."""
        return f"udpin:127.0.0.1:{self.sitl.udp_ports[0]}"

    @property
    def gcs_url(self) -> str:
        """Where the ground station listens (the second ``--out`` port)."""
        return f"udpin:127.0.0.1:{self.sitl.udp_ports[1]}"

    def stop(self) -> int | None:
        """SIGTERM (bounded): it stops ArduCopter and deletes its namespace; the exit code."""
        return self.sitl.stop(_FPLIR_STOP_S)


def start_fplir_arducopter(sitl: ArduPilotSitl) -> FplirArduCopter:
    """Start ``fplir-sitl --autopilot ardupilot`` with ``sitl``'s binary, defaults, speed-up and
    air (``--wind``, ``--gust``), the robot on the ground at home, on two free ports; wait
    (bounded) until it is ready.

    Raises
    ------
    LinkError
        It exited or printed no ready line within its bound (its last stderr line is in it).
    """
    ports = [free_udp_port(), free_udp_port()]
    while ports[1] == ports[0]:
        ports[1] = free_udp_port()
    process = start_sitl(
        speedup=sitl.speedup,
        start_ned_m=(0.0, 0.0, 0.0),
        udp_ports=ports,
        extra_args=(
            "--autopilot",
            "ardupilot",
            "--ardupilot-bin",
            str(sitl.binary),
            "--ardupilot-defaults",
            ",".join(str(d) for d in sitl.defaults),
            *wind_args(sitl.wind_ned_m_s, sitl.gust_m_s),
            *lockstep_args(sitl.lockstep),
        ),
        ready_timeout_s=_FPLIR_READY_S,
    )
    return FplirArduCopter(process)


def _start(sitl: ArduPilotSitl) -> _Autopilot:
    if sitl.physics == "fplir":
        return start_fplir_arducopter(sitl)
    from fplir_companion.sim.ardupilot_process import start_arducopter

    return start_arducopter(
        binary=sitl.binary,
        defaults=list(sitl.defaults),
        speedup=sitl.speedup,
        extra_params=sitl.hexa_params(),
    )


def _position(gs: GroundStation, timeout_s: float) -> Any:
    m = gs.recv("LOCAL_POSITION_NED", timeout_s)
    if m is None:
        raise LinkError(f"ground station: no LOCAL_POSITION_NED within {timeout_s:g} s")
    return m


def _hover(gs: GroundStation, sitl: ArduPilotSitl, vehicle_s: float) -> Any:
    """Let ``vehicle_s`` of vehicle time pass (hovering); the last position."""
    m = _position(gs, sitl.wall_s(1.0))
    t_end = m.time_boot_ms / 1000.0 + vehicle_s
    deadline = time.monotonic() + sitl.wall_s(vehicle_s)
    while m.time_boot_ms / 1000.0 < t_end:
        if time.monotonic() > deadline:
            raise MissionError(f"hover of {vehicle_s:g} s did not end in time")
        m = _position(gs, sitl.wall_s(1.0))
    return m


def _move_to(gs: GroundStation, sitl: ArduPilotSitl, target: Vec3) -> None:
    """Fly to ``target`` with a GUIDED position target and wait until there (bounded)."""
    lp = _position(gs, sitl.wall_s(1.0))
    dist_m = math.dist((lp.x, lp.y, lp.z), target)
    mask = (
        mav.TYPEMASK_VELOCITY_IGNORE
        | mav.TYPEMASK_ACCEL_IGNORE
        | mav.TYPEMASK_YAW_IGNORE
        | mav.TYPEMASK_YAW_RATE_IGNORE
    )
    # Position targets do not time out: one is enough, repeated in case it is lost.
    deadline = time.monotonic() + sitl.wall_s(30.0 + 2.0 * dist_m)
    next_send = 0.0
    while True:
        if time.monotonic() >= next_send:
            gs.conn.mav.set_position_target_local_ned_send(
                0, gs.target_sysid, gs.target_compid, mav.MAV_FRAME_LOCAL_NED, mask,
                *target, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
            )  # fmt: skip
            next_send = time.monotonic() + 1.0
        lp = _position(gs, sitl.wall_s(1.0))
        speed = math.sqrt(lp.vx**2 + lp.vy**2 + lp.vz**2)
        if math.dist((lp.x, lp.y, lp.z), target) <= _ARRIVED_M and speed <= _ARRIVED_SPEED_M_S:
            return
        if time.monotonic() > deadline:
            raise MissionError(f"ground station: the move to NED {target} did not arrive")


def _take_off(
    gs: GroundStation, sitl: ArduPilotSitl, height_m: float, handover: Vec3 | None
) -> None:
    """What a pilot does before a hand-over: GUIDED, arm, take off at home, hover (blocking)."""
    gs.wait_ready_to_arm(sitl.wall_s(120.0))
    gs.request_streams(_GCS_STREAMS_HZ)
    gs.set_mode(mav.COPTER_MODE_GUIDED)
    gs.arm()
    gs.takeoff(height_m)
    gs.wait(
        "EXTENDED_SYS_STATE",
        lambda m: m.landed_state == mav.MAV_LANDED_STATE_IN_AIR,
        sitl.wall_s(30.0 + 2.0 * height_m),
    )
    if handover is not None:
        _move_to(gs, sitl, handover)
    _hover(gs, sitl, HOVER_SETTLE_S)


def _takeoff_height_m(path: WaypointPath) -> float:
    return max(GROUND_START_M, -path.waypoints_ned_m[0][2])


async def fly_in_ardupilot(
    cfg: CompanionConfig,
    path: WaypointPath,
    params: GuidanceParams,
    sitl: ArduPilotSitl,
    *,
    stop: asyncio.Event | None = None,
    telemetry: TelemetrySink | None = None,
    progress: Callable[[str], None] | None = None,
    handover_ned_m: Vec3 | None = None,
) -> ServiceReport:
    """Fly ``path`` (as given: see ``ardupilot_path``) with the service on ArduCopter SITL.

    A fresh ArduCopter; the ground station takes off at home to the first waypoint's height
    (then, with ``handover_ned_m``, flies there) and hovers; the service, ``auto_start`` off,
    then takes over in GUIDED as from a pilot, joins the path and flies it. ArduCopter is
    stopped on every exit path.

    Raises
    ------
    LinkError
        ArduCopter did not start, or a link failed.
    MissionError
        A command was refused, or the flight ran past its wall-time bound.
    """
    from fplir_companion.mavlink.groundstation import GroundStation

    cfg = replace(cfg, mission=replace(cfg.mission, auto_start=False))
    budget_s = flight_budget_s(path, params, sitl.speedup)
    ac = await asyncio.to_thread(_start, sitl)
    try:
        gs = await asyncio.to_thread(GroundStation, ac.gcs_url)
        try:
            await asyncio.to_thread(_take_off, gs, sitl, _takeoff_height_m(path), handover_ned_m)
            return await _bounded_flight(
                cfg, path, params, ac.service_url, "ardupilot", budget_s, stop, telemetry, progress
            )
        finally:
            gs.close()
    finally:
        await asyncio.to_thread(ac.stop)


@dataclass
class _AutoRecord:
    """What the ground station saw of an AUTO flight (vehicle time)."""

    times_s: list[float]
    pos_ned_m: list[Vec3]
    mission_current: list[tuple[float, int]]
    complete_s: float | None = None
    mode_lost: str = ""


def _fly_auto(
    gs: GroundStation,
    sitl: ArduPilotSitl,
    path: WaypointPath,
    speed_m_s: float,
    stop: threading.Event,
) -> _AutoRecord:
    """Take off, upload ``path`` as a mission, fly it in AUTO and record it (blocking)."""
    _take_off(gs, sitl, _takeoff_height_m(path), None)
    # After the take-off, which climbs at WPNAV_SPEED_UP: the path speed on every axis, so a
    # vertical segment is not climbed at 2.5 m/s (WPNAV_SPEED alone is horizontal).
    for name in AUTO_SPEED_PARAMS:
        gs.set_param(name, speed_m_s * 100.0)
    gs.upload_mission(path.waypoints_ned_m)
    gs.set_mode(mav.COPTER_MODE_AUTO)
    n = len(path.waypoints_ned_m)
    rec = _AutoRecord([], [], [])
    deadline = time.monotonic() + 3.0 * (path.length_m / speed_m_s) / sitl.speedup + 60.0
    t_last: float | None = None
    wanted = ("LOCAL_POSITION_NED", "MISSION_CURRENT", "MISSION_ITEM_REACHED", "HEARTBEAT")
    while rec.complete_s is None and not stop.is_set():
        if time.monotonic() > deadline:
            break
        m = gs.recv(wanted, sitl.wall_s(1.0))
        if m is None:
            raise LinkError("ground station: the autopilot went silent during AUTO")
        kind = m.get_type()
        if kind == "LOCAL_POSITION_NED":
            t_last = m.time_boot_ms / 1000.0
            rec.times_s.append(t_last)
            rec.pos_ned_m.append((float(m.x), float(m.y), float(m.z)))
        elif t_last is None:
            continue  # nothing flown yet: MISSION_CURRENT from before AUTO
        elif kind == "MISSION_CURRENT":
            rec.mission_current.append((t_last, int(m.seq)))
            if int(m.seq) == n and int(m.mission_state) == _MISSION_STATE_COMPLETE:
                rec.complete_s = t_last
        elif kind == "MISSION_ITEM_REACHED":
            if int(m.seq) == n:
                rec.complete_s = t_last
        elif m.custom_mode != mav.COPTER_MODE_AUTO:
            rec.mode_lost = f"mode {m.custom_mode}"
            break
    return rec


async def fly_auto_in_ardupilot(
    path: WaypointPath,
    speed_m_s: float,
    sitl: ArduPilotSitl,
    *,
    stop: asyncio.Event | None = None,
) -> Run:
    """Fly ``path`` in ArduCopter's own AUTO (a mission) on its SITL, measured like the service.

    The same start as ``fly_in_ardupilot``; WPNAV_SPEED is ``speed_m_s``; the run's samples are
    ArduCopter's LOCAL_POSITION_NED from the switch to AUTO to the mission's end, its waypoint
    switches from MISSION_CURRENT (``auto_switch_times``). ArduCopter is stopped on every exit
    path.

    Raises
    ------
    LinkError
        ArduCopter did not start, or a link failed.
    MissionError
        A command was refused, or a wait ran past its bound.
    """
    from fplir_companion.mavlink.groundstation import GroundStation

    halt = threading.Event()

    async def relay() -> None:
        if stop is not None:
            await stop.wait()
            halt.set()

    relay_task = asyncio.create_task(relay())
    ac = await asyncio.to_thread(_start, sitl)
    try:
        gs = await asyncio.to_thread(GroundStation, ac.gcs_url)
        try:
            rec = await asyncio.to_thread(_fly_auto, gs, sitl, path, speed_m_s, halt)
        finally:
            gs.close()
    finally:
        relay_task.cancel()
        await asyncio.to_thread(ac.stop)
    params = GuidanceParams(method="auto", speed_m_s=speed_m_s)
    n = len(path.waypoints_ned_m)
    switches = auto_switch_times(rec.mission_current, n, rec.complete_s)
    errors = tuple(following_error(path, p).error_m for p in rec.pos_ned_m)
    completed = rec.complete_s is not None
    # Samples up to the mission's end, like the service's (which stop at its last waypoint).
    k_end = len(rec.times_s)
    if rec.complete_s is not None:
        k_end = sum(1 for t in rec.times_s if t <= rec.complete_s)
    times = tuple(rec.times_s[:k_end])
    metrics = run_metrics(path, times, errors[:k_end], switches, {}, completed)
    return Run(
        path,
        params,
        "ardupilot",
        times,
        tuple(rec.pos_ned_m[:k_end]),
        errors[:k_end],
        (),
        switches,
        {},
        metrics,
    )
