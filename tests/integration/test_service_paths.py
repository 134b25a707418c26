"""Every shipped path flown by the service against the real SITL, over loopback MAVLink.

The service runs in-process (``fly_in_sitl``: auto_start, one ``fplir-sitl`` child on a free
UDP port). Figures are the DESIGN.md metrics of the flight in simulated time.
"""

from __future__ import annotations

import asyncio
from dataclasses import replace
from pathlib import Path as FsPath
from typing import Any

import pytest

from fplir_companion.config import CompanionConfig
from fplir_companion.pathfile import config_dir, load_path
from fplir_companion.service import service_params
from fplir_companion.simflight import fly_in_sitl

SPEEDUP = 25.0
PATHS = sorted((config_dir() / "paths").glob("*.toml"))
#: ArduCopter AUTO's corner errors on a path like paper-abc (WPNAV_RADIUS 0.5 m): the bar.
AUTO_WORST_CORNER_M = {0.2: 0.041, 0.5: 0.062}

pytestmark = pytest.mark.integration


def _fly(path_file: FsPath, method: str, speed: float | None = None) -> dict[str, Any]:
    cfg = CompanionConfig()
    cfg = replace(cfg, zenoh=replace(cfg.zenoh, enabled=False))
    path = load_path(path_file)
    params = service_params(cfg, method, speed if speed is not None else path.speed_m_s)
    report = asyncio.run(fly_in_sitl(cfg, path, params, speedup=SPEEDUP))
    s = dict(report.summary)
    s["failsafes"] = report.failsafes
    s["setpoints"] = report.setpoints_sent
    return s


def _worst(s: dict[str, Any]) -> float:
    return max(c["max_error_m"] for c in s["corners"])


@pytest.mark.timeout(240)
@pytest.mark.parametrize("path_file", PATHS, ids=[p.stem for p in PATHS])
def test_every_path_flown_with_improved_and_traditional(path_file: FsPath) -> None:
    imp = _fly(path_file, "improved")
    trad = _fly(path_file, "traditional")
    for s in (imp, trad):
        assert s["completed"], s
        assert s["failsafes"] == [], s
        assert s["model"] == "sitl"
        assert all(c["switch_time_s"] is not None for c in s["corners"])  # every corner reached
        # At least 10 setpoints per second of flight (vehicle time).
        assert s["setpoints"] >= 10.0 * s["duration_s"]
    assert _worst(imp) < _worst(trad)
    assert _worst(imp) < 0.05


@pytest.mark.timeout(240)
@pytest.mark.parametrize("speed", [0.2, 0.5])
def test_paper_abc_tighter_than_autopilot_auto(speed: float) -> None:
    s = _fly(config_dir() / "paths" / "paper-abc.toml", "improved", speed)
    assert s["completed"] and s["failsafes"] == []
    assert s["speed_m_s"] == speed
    assert _worst(s) < AUTO_WORST_CORNER_M[speed]
