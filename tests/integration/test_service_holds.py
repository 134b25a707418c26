"""Timed holds flown by the service against the real SITL, over loopback MAVLink.

The service runs in-process (``fly_in_sitl``: auto_start, one ``fplir-sitl`` child on a free
UDP port, both stopped on every exit path, the flight bounded in wall time). Times are the
vehicle's (``time_boot_ms``), from the hold events' texts and the run's samples.
"""

from __future__ import annotations

import asyncio
import itertools
import math
import re
from dataclasses import replace
from pathlib import Path
from typing import Any

import pytest

from fplir_companion.files.config import CompanionConfig
from fplir_companion.files.pathfile import config_dir, load_path
from fplir_companion.files.pathimport import import_path
from fplir_companion.guidance.path import WaypointPath
from fplir_companion.service.contracts import ServiceReport
from fplir_companion.service.planning import service_params
from fplir_companion.sim.flights import fly_in_sitl

pytestmark = pytest.mark.integration

SPEEDUP = 10.0
HOLD_S = 3.0
HEIGHT_M = 1.5
#: An L at 1.5 m: 2 m north to waypoint 2, held 3 s there, then 2 m east.
HELD_L = f"""name = "held-l"
speed_m_s = 0.5
[[waypoint]]
north_m = 0.0
east_m = 0.0
down_m = -{HEIGHT_M}
[[waypoint]]
north_m = 2.0
east_m = 0.0
down_m = -{HEIGHT_M}
hold_s = {HOLD_S}
[[waypoint]]
north_m = 2.0
east_m = 2.0
down_m = -{HEIGHT_M}
"""


def _fly(path: WaypointPath) -> ServiceReport:
    cfg = CompanionConfig()
    cfg = replace(cfg, zenoh=replace(cfg.zenoh, enabled=False))
    params = service_params(cfg, "improved", path.speed_m_s)
    return asyncio.run(fly_in_sitl(cfg, path, params, speedup=SPEEDUP))


def _events(report: ServiceReport, name: str) -> list[dict[str, Any]]:
    return [e for e in report.events if e["event"] == name]


def _vehicle_time(detail: str) -> float:
    m = re.search(r"at t = ([0-9.]+) s \(vehicle time\)", detail)
    assert m is not None, detail
    return float(m.group(1))


@pytest.mark.timeout(180)
def test_a_3_s_hold_is_held_at_the_waypoint(tmp_path: Path) -> None:
    f = tmp_path / "held-l.toml"
    f.write_text(HELD_L, encoding="utf-8")
    path = load_path(f)
    report = _fly(path)
    assert report.completed, report.summary
    assert report.failsafes == []
    (started,) = _events(report, "hold_started")
    (done,) = _events(report, "hold_done")
    assert started["detail"].startswith("waypoint 2 at t = ")
    assert done["detail"].startswith("waypoint 2 at t = ")
    t0, t1 = _vehicle_time(started["detail"]), _vehicle_time(done["detail"])
    # Positions come at 20 Hz of vehicle time: the hold ends with the first one 3 s after its
    # clock started, so 3.00-3.05 s; 3.5 s is the bound the issue asks for.
    assert HOLD_S <= round(t1 - t0, 3) < HOLD_S + 0.5  # the events give ms
    wp2 = path.waypoints_ned_m[1]
    during = [s for s in report.samples if t0 <= s.t_s < t1]
    assert all(s.holding for s in during)
    # Positions were seen throughout (under load the service steps only the newest of those
    # queued, so not every 50 ms one): no gap near the 0.5 s staleness limit.
    assert during[0].t_s == pytest.approx(t0) and t1 - during[-1].t_s < 0.25
    assert max(b.t_s - a.t_s for a, b in itertools.pairwise(during)) < 0.25
    worst_m = max(math.dist(s.pos_ned_m, wp2) for s in during)
    assert worst_m < 0.1, worst_m
    # Guidance reached waypoint 2 as a path end (no corner arc): it switched there at most
    # 5 cm out (its end radius, judged 0.2 s ahead on the velocity), and the whole stop,
    # from that switch to the hold's end, stayed within 0.1 m too.
    stopped = [s for s in report.samples if s.holding]
    assert max(math.dist(s.pos_ned_m, wp2) for s in stopped) < 0.1
    # The run summary's time is flight time: the hold (and the approach before its clock)
    # is taken out of the vehicle time from the first sample to the last, and given beside
    # it as hold_s, so the two add up to the run.
    samples = report.samples
    span_s = samples[-1].t_s - samples[0].t_s
    reached_s = report.summary["corners"][0]["switch_time_s"]
    hold_s = report.summary["hold_s"]
    assert hold_s == pytest.approx(t1 - reached_s, abs=0.02)
    assert HOLD_S <= hold_s < HOLD_S + 0.5
    assert report.summary["duration_s"] == pytest.approx(span_s - hold_s, abs=0.02)


@pytest.mark.timeout(180)
def test_the_shipped_loiter_plan_takes_off_holds_and_lands() -> None:
    # TAKEOFF 3 m, a waypoint above it, 3.3 m north with a 5 s loiter at its own position,
    # 2.3 m east, LAND: the service takes off to the plan's 3 m (not to the config's 2 m), holds
    # 5 s and switches to LAND at the end (not the config's hold).
    imported = import_path(config_dir() / "paths" / "loiter-at-waypoint.plan")
    report = _fly(imported.path)
    assert report.completed and report.failsafes == [], report.summary
    (auto,) = _events(report, "auto_start")
    assert "take-off to 3.00 m" in auto["detail"]
    (started,) = _events(report, "hold_started")
    (done,) = _events(report, "hold_done")
    t0, t1 = _vehicle_time(started["detail"]), _vehicle_time(done["detail"])
    assert 5.0 <= round(t1 - t0, 3) < 5.5
    # The summary says the 5 s were held (from reaching the waypoint, a few centimetres out,
    # to the hold's end), and its duration_s is the flying besides.
    s = report.summary
    assert 5.0 <= s["hold_s"] < 5.5 and s["hold_s"] >= round(t1 - t0, 2) - 0.01
    span_s = report.samples[-1].t_s - report.samples[0].t_s
    assert s["duration_s"] + s["hold_s"] == pytest.approx(span_s, abs=0.02)
    assert any(
        e["detail"] == "path complete: switching to LAND" for e in _events(report, "mission")
    )
