"""The work cycle in wind (printed, not asserted): two-spans flown in the SITL with ``--wind``.

The same planning and flight as ``demo --mission config/missions/two-spans.toml``, with the
SITL's steady wind set (N,E,D m/s, default 0,5,0: 5 m/s across the line). Prints the cycle's
end and every landing, walk and lift-off measurement against its goal.

Run: ``.venv/bin/python bench/bench_cycle_wind.py [N,E,D]``
"""

from __future__ import annotations

import asyncio
import functools
import sys
from dataclasses import replace
from pathlib import Path

import fplir_companion.sim.flights as flights
from fplir_companion.files.config import load_config
from fplir_companion.files.missionfile import load_mission
from fplir_companion.files.pathfile import config_dir
from fplir_companion.mission.plan import plan_mission
from fplir_companion.service.runner import plan_limits

MISSION = Path(__file__).resolve().parents[1] / "config" / "missions" / "two-spans.toml"


def main(wind: str) -> None:
    # fly_cycle_in_sitl has no wind option: its SITL launcher gets the flag here.
    flights.start_sitl = functools.partial(flights.start_sitl, extra_args=["--wind", wind])
    cfg = load_config(config_dir() / "companion.toml")
    cfg = replace(cfg, zenoh=replace(cfg.zenoh, enabled=False))
    s = cfg.safety
    mission = load_mission(MISSION, tower_stop_m=s.min_clearance_m)
    limits = plan_limits(cfg)
    plan = plan_mission(mission, limits)
    obstacles = (*mission.obstacles.conductors, *mission.obstacles.towers)
    report = asyncio.run(
        flights.fly_cycle_in_sitl(
            cfg,
            plan,
            obstacles,
            MISSION.parent / mission.conductors_file,
            mission.start_ned_m,
            speedup=25.0,
        )
    )
    print(f"wind {wind} m/s: cycle {report.phase} {report.failure}".rstrip())
    for r in report.results:
        ok = "ok" if r.value <= r.goal else "ABOVE GOAL"
        print(f"  {r.key} {r.label:<26} {r.name:<18} {r.value:8.4f} (goal <= {r.goal:g}: {ok})")


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "0,5,0")
