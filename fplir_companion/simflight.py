"""Fly the service against the built-in SITL on loopback: ``demo``, ``compare --model sitl``.

One flight = one ``fplir-sitl`` child (the robot on the ground below the path's start), one
``run_service`` with ``auto_start`` on, ended when the path is complete (or a bound on wall
time runs out), the child stopped on every exit path.
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable
from dataclasses import replace

from fplir_companion.config import CompanionConfig
from fplir_companion.errors import MissionError
from fplir_companion.experiments import Run
from fplir_companion.guidance.metrics import run_metrics
from fplir_companion.guidance.params import GuidanceParams
from fplir_companion.guidance.path import Path
from fplir_companion.service import ServiceOptions, ServiceReport, TelemetrySink, run_service
from fplir_companion.sitl_process import start_sitl


def flight_budget_s(path: Path, params: GuidanceParams, speedup: float) -> float:
    """Wall-time bound of one flight: three times the cruise time, plus take-off margin (s)."""
    return 3.0 * (path.length_m / params.speed_m_s) / speedup + 60.0


async def fly_in_sitl(
    cfg: CompanionConfig,
    path: Path,
    params: GuidanceParams,
    *,
    speedup: float = 10.0,
    stop: asyncio.Event | None = None,
    telemetry: TelemetrySink | None = None,
    progress: Callable[[str], None] | None = None,
    sitl_args: tuple[str, ...] = (),
) -> ServiceReport:
    """Start a SITL, fly ``path`` with the service (auto_start), stop the SITL, report.

    Raises
    ------
    LinkError
        The SITL did not start or the link failed.
    MissionError
        A command was refused or the flight ran past its wall-time bound.
    """
    cfg = replace(cfg, mission=replace(cfg.mission, auto_start=True))
    start = path.start_ned_m or path.waypoints_ned_m[0]
    sitl = start_sitl(speedup=speedup, start_ned_m=start, extra_args=sitl_args)
    budget_s = flight_budget_s(path, params, speedup)
    try:
        # The mission bound runs from take-off; this one bounds the whole flight, start-up and
        # shutdown included, so a flight can never hang its caller.
        flight = run_service(
            cfg,
            path,
            params,
            stop=stop if stop is not None else asyncio.Event(),
            telemetry=telemetry,
            connection=sitl.service_url,
            options=ServiceOptions(
                exit_when_done=True,
                mission_timeout_s=budget_s,
                progress=progress,
                heartbeat_timeout_s=30.0,
            ),
        )
        return await asyncio.wait_for(flight, budget_s + 60.0)
    except TimeoutError:
        raise MissionError(
            f"flight of {path.name} did not end within {budget_s + 60.0:.0f} s"
        ) from None
    finally:
        sitl.stop()


def report_to_run(report: ServiceReport, path: Path, params: GuidanceParams) -> Run:
    """A SITL flight as an ``experiments.Run`` (for the compare table and figures)."""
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
    metrics = run_metrics(path, times, errors, switches, radii, report.completed)
    return Run(
        path,
        params,
        "sitl",
        times,
        tuple(x.pos_ned_m for x in s),
        errors,
        tuple(x.output for x in s),
        switches,
        radii,
        metrics,
    )
