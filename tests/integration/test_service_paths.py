"""Every shipped path flown by the service against the real SITL, over loopback MAVLink.

The service runs in-process (``fly_in_sitl``: auto_start, one ``fplir-sitl`` child on a free
UDP port). Figures are the metrics of guidance.metrics of the flight in simulated time.
"""

from __future__ import annotations

import asyncio
from dataclasses import replace
from pathlib import Path
from typing import Any

import pytest

from fplir_companion.files.config import CompanionConfig
from fplir_companion.files.pathfile import config_dir, load_path
from fplir_companion.service.planning import service_params
from fplir_companion.sim.flights import fly_in_sitl
from tests.integration.sitl_helpers import write_path

#: The SITL runs about 40x free here; at 10x both it and the service keep half their time
#: spare. Every flight is in lockstep (``fplir-sitl --lockstep``): paced by the wall clock, a
#: scheduling hiccup on a loaded host is ten times as long in vehicle time and shows as corner
#: error (13 cm instead of 2 on paper-abc with three busy processes on two cores).
SPEEDUP = 10.0
LOCKSTEP = ("--lockstep",)
PATHS = sorted((config_dir() / "paths").glob("*.toml"))

pytestmark = pytest.mark.integration


def _fly(path_file: Path, method: str, speed: float | None = None) -> dict[str, Any]:
    cfg = CompanionConfig()
    cfg = replace(cfg, zenoh=replace(cfg.zenoh, enabled=False))
    path = load_path(path_file)
    params = service_params(cfg, method, speed if speed is not None else path.speed_m_s)
    report = asyncio.run(fly_in_sitl(cfg, path, params, speedup=SPEEDUP, sitl_args=LOCKSTEP))
    s = dict(report.summary)
    s["failsafes"] = report.failsafes
    s["setpoints"] = report.setpoints_sent
    return s


def _worst(s: dict[str, Any]) -> float:
    return max(c["max_error_m"] for c in s["corners"])


#: The paths traditional LOS is flown on too, beside improved: the paper's, and the sharpest.
#: On every shipped path improved beats it in the kinematic model (tests/unit/test_methods.py);
#: these two show the same in the SITL.
AGAINST_TRADITIONAL = ("paper-abc", "zigzag-sharp")


def _check_flight(s: dict[str, Any]) -> None:
    assert s["completed"], s
    assert s["failsafes"] == [], s
    assert s["model"] == "sitl"
    assert all(c["switch_time_s"] is not None for c in s["corners"])  # every corner reached
    # At least 10 setpoints per second of flight (vehicle time).
    assert s["setpoints"] >= 10.0 * s["duration_s"]


@pytest.mark.timeout(240)
@pytest.mark.parametrize("path_file", PATHS, ids=[p.stem for p in PATHS])
def test_every_path_flown_with_improved(path_file: Path) -> None:
    imp = _fly(path_file, "improved")
    _check_flight(imp)
    assert _worst(imp) < 0.05
    if path_file.stem in AGAINST_TRADITIONAL:
        trad = _fly(path_file, "traditional")
        _check_flight(trad)
        assert _worst(imp) < _worst(trad)


def test_the_traditional_comparison_paths_are_shipped() -> None:
    assert set(AGAINST_TRADITIONAL) <= {p.stem for p in PATHS}


@pytest.mark.timeout(120)
def test_a_flight_at_speedup_10_matches_the_same_flight_at_2x(tmp_path: Path) -> None:
    # Guidance steps on the autopilot's time_boot_ms, so wall-clock speed must not matter (the
    # service runs five times as fast in one as in the other; the lockstep keeps the SITL's
    # pace from mattering).
    f = write_path(tmp_path, [(0.0, 0.0, -1.0), (3.0, 0.0, -1.0), (3.0, 3.0, -1.0)], 0.5, "l")
    cfg = CompanionConfig()
    cfg = replace(cfg, zenoh=replace(cfg.zenoh, enabled=False))
    path = load_path(f)
    params = service_params(cfg, "improved", None)
    reports = [
        asyncio.run(fly_in_sitl(cfg, path, params, speedup=s, sitl_args=LOCKSTEP))
        for s in (2.0, 10.0)
    ]
    for r in reports:
        assert r.completed and r.failsafes == []
    slow, fast = (r.summary for r in reports)
    # The take-off is commanded in wall time, so the flight starts at another vehicle time;
    # from the hand-over on, the flights are the same.
    t0_slow, t0_fast = (r.samples[0].t_s for r in reports)
    # The hand-over comes at the end of the take-off's climb, seen one position (50 ms of
    # vehicle time) earlier or later depending on the machine at 10x: the join then starts
    # from a vehicle a few millimetres and centimetres per second apart, which shows in the
    # times by up to about two position periods (0.1 s) of vehicle time.
    assert fast["duration_s"] == pytest.approx(slow["duration_s"], abs=0.2)
    assert fast["corners"][0]["switch_time_s"] - t0_fast == pytest.approx(
        slow["corners"][0]["switch_time_s"] - t0_slow, abs=0.2
    )
    assert fast["corners"][0]["max_error_m"] == pytest.approx(
        slow["corners"][0]["max_error_m"], abs=0.002
    )
    # The RMS includes the join from that slightly different hand-over (on this 6 m path, most
    # of it); the corner itself is flown alike to 2 mm.
    assert fast["rms_error_m"] == pytest.approx(slow["rms_error_m"], abs=0.005)


@pytest.mark.timeout(120)
def test_paper_abc_flown_with_trajectory_setpoints() -> None:
    # Position + velocity + acceleration of the planned reference, tracked by fplir-sitl's
    # position controller (its GUIDED posvelaccel). At 0.5 m/s: a 55 s flight.
    cfg = CompanionConfig()
    cfg = replace(cfg, zenoh=replace(cfg.zenoh, enabled=False))
    path = load_path(config_dir() / "paths" / "paper-abc.toml")
    params = replace(service_params(cfg, "improved", 0.5), setpoints="trajectory")
    report = asyncio.run(fly_in_sitl(cfg, path, params, speedup=SPEEDUP, sitl_args=LOCKSTEP))
    assert report.completed, report.summary
    assert report.failsafes == []
    s = report.summary
    assert all(c["switch_time_s"] is not None for c in s["corners"])
    assert report.setpoints_sent >= 10.0 * s["duration_s"]
    # Every guidance step on the path sent a position target, on the filleted path.
    followed = [x.output for x in report.samples if x.output.acceptance_radius_m > 0.0]
    assert followed and all(o.target_ned_m is not None for o in followed)
    # Measured 4.6 / 4.3 / 2.9 cm (2026-12-21); velocity setpoints 5.3 / 5.4 / 3.8 cm.
    assert _worst(s) < 0.07
