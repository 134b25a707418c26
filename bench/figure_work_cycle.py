"""The README's figure of the work cycle: planned and flown, side and plan view (prints its path).

Plans ``config/missions/two-spans.toml`` as ``plan`` does, flies it in the built-in SITL with the
line (``fly_cycle_in_sitl``, as ``demo --mission``), records every ``state`` sample the service
publishes (the flights and the landing, walk and lift-off between them) and draws the conductors
(catenaries), the towers, the planned flights, the landing and lift-off points and the flown
track. Vehicle time only; nothing is asserted.

Run: ``.venv/bin/python bench/figure_work_cycle.py [OUT.png]`` (default docs/work-cycle.png);
``--help`` prints the usage and writes nothing.
"""

from __future__ import annotations

import argparse
import asyncio
from dataclasses import replace
from pathlib import Path
from typing import Any

from fplir_companion.files.config import load_config
from fplir_companion.files.pathfile import config_dir
from fplir_companion.guidance.conductors import Tower, point_along
from fplir_companion.mission.plan import (
    PlannedFlight,
    PlannedLanding,
    PlannedLiftOff,
    PlannedWalk,
)
from fplir_companion.plotting.style import pyplot
from fplir_companion.service.planning import plan_mission_file
from fplir_companion.sim.flights import fly_cycle_in_sitl

ROOT = Path(__file__).resolve().parents[1]
MISSION = ROOT / "config" / "missions" / "two-spans.toml"
DEFAULT_OUT = ROOT / "docs" / "work-cycle.png"


class StateRecorder:
    """A telemetry sink that keeps every published position (NED m)."""

    def __init__(self) -> None:
        self.pos_ned_m: list[tuple[float, float, float]] = []

    def publish_state(self, payload: dict[str, Any]) -> None:
        p = payload.get("pos_ned_m")
        if p is not None and None not in p:
            self.pos_ned_m.append((float(p[0]), float(p[1]), float(p[2])))

    def publish_guidance(self, payload: dict[str, Any]) -> None:
        """Not drawn."""

    def publish_event(self, payload: dict[str, Any]) -> None:
        """Not drawn."""

    def set_status(self, status: dict[str, Any]) -> None:
        """Not drawn."""


def main(out: Path) -> None:
    cfg = load_config(config_dir() / "companion.toml")
    cfg = replace(cfg, zenoh=replace(cfg.zenoh, enabled=False))
    mission, plan = plan_mission_file(cfg, MISSION)
    conductors = mission.obstacles.conductors
    towers = mission.obstacles.towers
    rec = StateRecorder()
    report = asyncio.run(
        fly_cycle_in_sitl(
            cfg,
            plan,
            (*conductors, *towers),
            MISSION.parent / mission.conductors_file,
            mission.start_ned_m,
            speedup=25.0,
            telemetry=rec,
        )
    )
    print(f"cycle {report.phase}, {len(rec.pos_ned_m)} positions recorded")

    plt = pyplot()
    fig, (side, top) = plt.subplots(2, 1, figsize=(12, 8.5), sharex=True)
    for c in conductors:
        pts = [point_along(c, c.length_m * k / 200.0)[0] for k in range(201)]
        _draw(
            side, top, pts, color="0.35", lw=2.0, label="conductor" if c is conductors[0] else None
        )
        side.annotate(
            c.name,
            (pts[100][0], -pts[100][2]),
            textcoords="offset points",
            xytext=(0, -14),
            ha="center",
        )
    for t in towers:
        _tower(side, top, t, label="tower" if t is towers[0] else None)
    first = True
    for step in plan:
        if isinstance(step, PlannedFlight):
            _draw(
                side,
                top,
                step.path.waypoints_ned_m,
                color="k",
                lw=1.0,
                ls="--",
                zorder=5,
                label="planned flights" if first else None,
            )
            first = False
        elif isinstance(step, PlannedLanding):
            _mark(side, top, step.landing_ned_m, "v", "tab:green", "touchdown (planned)")
        elif isinstance(step, PlannedLiftOff):
            _mark(side, top, step.from_ned_m, "^", "tab:red", "lift-off (planned)")
        elif isinstance(step, PlannedWalk):
            line = next(c for c in conductors if c.name == _name(step.conductor))
            span = [
                point_along(line, step.from_m + (step.to_m - step.from_m) * k / 100.0)[0]
                for k in range(101)
            ]
            _draw(side, top, span, color="tab:green", lw=4.0, alpha=0.5, label="walk (planned)")
    _draw(
        side,
        top,
        rec.pos_ned_m,
        color="tab:blue",
        lw=1.3,
        zorder=4,
        label="flown (centre of gravity, 0.35 m below the wheels)",
    )
    side.set_ylabel("up (m)")
    top.set_ylabel("east (m)")
    top.set_xlabel("north (m)")
    side.set_title(f"{mission.name}: side view (north, up)")
    top.set_title("plan view (north, east)")
    for ax in (side, top):
        ax.grid(True, alpha=0.3)
        handles, labels = ax.get_legend_handles_labels()
        seen = dict(zip(labels, handles, strict=True))
        where = {"loc": "lower center", "ncol": 3} if ax is side else {"loc": "upper right"}
        ax.legend(seen.values(), seen.keys(), fontsize=8, **where)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    print(f"wrote {out}")


def _name(conductor: Any) -> str:
    return conductor if isinstance(conductor, str) else str(conductor.name)


def _draw(side: Any, top: Any, pts: Any, **style: Any) -> None:
    n = [p[0] for p in pts]
    top.plot(n, [p[1] for p in pts], **style)
    side.plot(n, [-p[2] for p in pts], **style)


def _mark(side: Any, top: Any, p: Any, marker: str, color: str, label: str) -> None:
    side.plot([p[0]], [-p[2]], marker, color=color, ms=8, zorder=6, label=label)
    top.plot([p[0]], [p[1]], marker, color=color, ms=8, zorder=6, label=label)


def _tower(side: Any, top: Any, t: Tower, label: str | None) -> None:
    (n0, e0, d0), (n1, e1, d1) = t.box_ned_m
    side.fill_between([n0, n1], [-d1, -d1], [-d0, -d0], color="0.8", label=label)
    top.fill_between([n0, n1], [e0, e0], [e1, e1], color="0.8", label=label)


def parse_args(argv: list[str] | None = None) -> Path:
    """The figure's file from the command line; ``--help`` prints the usage and exits 0 before
    anything is planned, flown or written."""
    ap = argparse.ArgumentParser(
        prog="figure_work_cycle.py",
        description="Plan config/missions/two-spans.toml, fly it in the built-in SITL with the "
        "line (tens of seconds of wall time) and draw the planned and flown work cycle.",
    )
    ap.add_argument(
        "out",
        nargs="?",
        type=Path,
        default=DEFAULT_OUT,
        metavar="OUT.png",
        help="the figure to write (default docs/work-cycle.png)",
    )
    out: Path = ap.parse_args(argv).out
    return out


if __name__ == "__main__":
    main(parse_args())
