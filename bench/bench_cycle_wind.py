"""The work cycle in wind (printed, not asserted): two-spans flown in the SITL with ``--wind``.

The same planning and flight as ``demo --mission config/missions/two-spans.toml --wind N,E,D``
(``fly_cycle_in_sitl``'s ``wind_ned_m_s``), with the SITL's steady wind set (N,E,D m/s, default
0,5,0: 5 m/s across the line, which runs north). Prints the cycle's end and every landing,
walk and lift-off measurement against its goal.

Run: ``.venv/bin/python bench/bench_cycle_wind.py [N,E,D]``
"""

from __future__ import annotations

import asyncio
import sys
from dataclasses import replace
from pathlib import Path

from fplir_companion.cli.argtypes import wind_ned_m_s
from fplir_companion.files.config import load_config
from fplir_companion.files.pathfile import config_dir
from fplir_companion.guidance.conductors import Obstacle
from fplir_companion.service.planning import plan_mission_file
from fplir_companion.sim.flights import fly_cycle_in_sitl

MISSION = Path(__file__).resolve().parents[1] / "config" / "missions" / "two-spans.toml"


def main(wind_text: str) -> None:
    wind = wind_ned_m_s(wind_text, "wind")
    cfg = load_config(config_dir() / "companion.toml")
    cfg = replace(cfg, zenoh=replace(cfg.zenoh, enabled=False))
    mission, plan = plan_mission_file(cfg, MISSION)
    obstacles: tuple[Obstacle, ...] = (*mission.obstacles.conductors, *mission.obstacles.towers)
    report = asyncio.run(
        fly_cycle_in_sitl(
            cfg,
            plan,
            obstacles,
            MISSION.parent / mission.conductors_file,
            mission.start_ned_m,
            speedup=25.0,
            wind_ned_m_s=wind,
        )
    )
    print(f"wind {wind_text} m/s: cycle {report.phase} {report.failure}".rstrip())
    for r in report.results:
        ok = "ok" if r.value <= r.goal else "ABOVE GOAL"
        print(f"  {r.key} {r.label:<26} {r.name:<18} {r.value:8.4f} (goal <= {r.goal:g}: {ok})")
    for f in report.flights:
        s_ = f.summary
        print(f"  flight {s_.get('path')}: max following error {s_.get('max_error_m', 0.0):.3f} m")
    if report.failsafes:
        print(f"  failsafes: {', '.join(report.failsafes)}")


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "0,5,0")
