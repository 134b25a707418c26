"""The goals of ``improved`` against ArduCopter's own AUTO, judged from measured figures.

The goals (issue "Tighter than ArduCopter AUTO on any airframe"): on ArduCopter SITL, on
each airframe, path, speed and air, every corner's peak error at most ``CORNER_RATIO_GOAL``
of AUTO's at the same corner, flown in the same air, and the path time (first waypoint passed
to last reached) at most AUTO's; and on a straight leg in a steady crosswind, the error at most
``CROSSWIND_GOAL_M`` once ``CROSSWIND_SETTLE_S`` have passed on the leg.

Pure: the figures come in (``bench/bench_ardupilot.py`` flies them with ``sim.flights``), the
verdicts and the table go out. No I/O, no clock.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from fplir_companion.errors import ConfigError
from fplir_companion.guidance.vec import Vec3

#: Each corner's peak error at most this fraction of AUTO's at the same corner.
CORNER_RATIO_GOAL = 0.6
#: The straight leg's error in a steady crosswind, after the settling time (m).
CROSSWIND_GOAL_M = 0.02
#: How long after the vehicle is on the leg the crosswind error is judged from (s).
CROSSWIND_SETTLE_S = 5.0
#: The goals' wind (m/s) and its turbulence (Dryden intensity, m/s).
GOAL_WIND_M_S = 5.0
GOAL_GUST_M_S = 1.0
#: Where the wind blows *from*, as ``--winds`` names it: the air's velocity points the other way.
WIND_FROM: dict[str, tuple[float, float]] = {
    "N": (-1.0, 0.0),
    "E": (0.0, -1.0),
    "S": (1.0, 0.0),
    "W": (0.0, 1.0),
}
#: ``--winds`` names, in the table's order: still air, then the wind from each direction.
AIR_NAMES = ("still", *WIND_FROM)


@dataclass(frozen=True, slots=True)
class AirCase:
    """The air of one row: a name, the steady wind (the air's velocity, NED m/s) and the
    gusts' intensity (m/s). The service and AUTO fly the same air."""

    name: str
    wind_ned_m_s: Vec3 = (0.0, 0.0, 0.0)
    gust_m_s: float = 0.0

    @property
    def label(self) -> str:
        """``still`` or ``5 m/s from N + 1 m/s turb.``."""
        speed = math.hypot(self.wind_ned_m_s[0], self.wind_ned_m_s[1])
        if self.name == "still":
            return "still"
        turb = f" + {self.gust_m_s:g} m/s turb." if self.gust_m_s > 0.0 else ""
        return f"{speed:g} m/s from {self.name}{turb}"


def goal_airs(
    names: Sequence[str], wind_m_s: float = GOAL_WIND_M_S, gust_m_s: float = GOAL_GUST_M_S
) -> list[AirCase]:
    """The airs ``names`` (``still``, ``N``, ``E``, ``S``, ``W``) with the wind ``wind_m_s``
    from that direction and turbulence ``gust_m_s``.

    Raises
    ------
    ConfigError
        Naming ``--winds``: an unknown name, or none.
    """
    out: list[AirCase] = []
    for name in names:
        if name == "still":
            out.append(AirCase("still"))
        elif name in WIND_FROM:
            n, e = WIND_FROM[name]
            out.append(AirCase(name, (wind_m_s * n, wind_m_s * e, 0.0), gust_m_s))
        else:
            raise ConfigError("--winds", name, f"unknown air (use {', '.join(AIR_NAMES)})")
    if not out:
        raise ConfigError("--winds", "", "nothing given")
    return out


@dataclass(frozen=True, slots=True)
class Flight:
    """What the goals read of one flight: each corner's peak error (m, None: not reached),
    the path time (s, None: not completed), whether it completed, its failsafes, and why it
    was not flown or failed (``problem``, empty when it flew)."""

    corners_m: tuple[float | None, ...]
    time_s: float | None
    completed: bool
    failsafes: tuple[str, ...] = ()
    problem: str = ""

    @property
    def flown(self) -> bool:
        """Completed, with no failsafe and no problem."""
        return self.completed and not self.failsafes and not self.problem


def failed_flight(problem: str) -> Flight:
    """A flight that was refused or failed before it had figures."""
    return Flight((), None, False, problem=problem)


@dataclass(frozen=True, slots=True)
class Verdict:
    """One row judged: each corner's ratio to AUTO's (None where either did not reach it),
    whether every corner is within the goal, whether the path time is within AUTO's, and
    why it failed (empty when it passed)."""

    ratios: tuple[float | None, ...]
    corners_ok: bool
    time_ok: bool
    passed: bool
    why: str

    @property
    def worst_ratio(self) -> float | None:
        """The largest corner ratio (None when a corner has none)."""
        if not self.ratios or any(r is None for r in self.ratios):
            return None
        return max(r for r in self.ratios if r is not None)


def corner_ratio(improved_m: float | None, auto_m: float | None) -> float | None:
    """``improved_m / auto_m``; None when either is missing; infinite over a zero AUTO."""
    if improved_m is None or auto_m is None:
        return None
    if auto_m <= 0.0:
        return math.inf if improved_m > 0.0 else 0.0
    return improved_m / auto_m


def verdict(improved: Flight, auto: Flight, ratio_goal: float = CORNER_RATIO_GOAL) -> Verdict:
    """Judge ``improved`` against ``auto`` (same path, speed and air): PASS when both flew
    (completed, no failsafe), they have the same corners, every corner is at most
    ``ratio_goal`` × AUTO's and the path time is at most AUTO's."""
    if len(improved.corners_m) == len(auto.corners_m):
        ratios = tuple(
            corner_ratio(i, a) for i, a in zip(improved.corners_m, auto.corners_m, strict=True)
        )
    else:
        ratios = ()
    corners_ok = bool(ratios) and all(r is not None and r <= ratio_goal for r in ratios)
    ti, ta = improved.time_s, auto.time_s
    time_ok = ti is not None and ta is not None and ti <= ta
    why: list[str] = []
    for who, f in (("improved", improved), ("AUTO", auto)):
        if f.problem:
            why.append(f"{who}: {f.problem}")
        elif not f.completed:
            why.append(f"{who} did not complete")
        if f.failsafes:
            why.append(f"{who} failsafes {', '.join(f.failsafes)}")
    if not why:
        if not ratios:
            why.append("corners differ in number")
        else:
            over = [f"{k + 1}" for k, r in enumerate(ratios) if r is None or r > ratio_goal]
            if over:
                why.append(f"corner {', '.join(over)} > {ratio_goal:.0%}")
        if not time_ok:
            why.append("slower than AUTO")
    passed = not why and corners_ok and time_ok
    return Verdict(ratios, corners_ok, time_ok, passed, "; ".join(why))


@dataclass(frozen=True, slots=True)
class Row:
    """One row of the goals table: an airframe (``fplir`` or ``hexa``), an air, a path and a
    cruise speed, with the service's and AUTO's flights."""

    physics: str
    air: AirCase
    path: str
    speed_m_s: float
    improved: Flight
    auto: Flight

    @property
    def verdict(self) -> Verdict:
        """The row judged (``verdict``)."""
        return verdict(self.improved, self.auto)


#: The airframes' names in the table.
AIRFRAMES = {"fplir": "FPLIR (JSON physics)", "hexa": "ArduPilot's hexa"}


def _cm(values: Sequence[float | None]) -> str:
    if not values:
        return "-"
    return " / ".join("-" if v is None else f"{100.0 * v:.1f}" for v in values)


def _ratios(values: Sequence[float | None]) -> str:
    if not values:
        return "-"
    return " / ".join("-" if v is None else f"{100.0 * v:.0f}" for v in values)


def _s(x: float | None) -> str:
    return "-" if x is None or not math.isfinite(x) else f"{x:.1f}"


def goals_table(rows: Sequence[Row]) -> str:
    """The goals table in Markdown: a line per row with both flights' corners (cm), the
    corners' ratios to AUTO's (%), the path times (s) and the verdict."""
    head = (
        "| airframe | air | path | speed | improved corners cm | AUTO corners cm "
        "| improved / AUTO % | improved / AUTO time s | goal |\n"
        "|---|---|---|---|---|---|---|---|---|"
    )
    lines = [head]
    for r in rows:
        v = r.verdict
        goal = "PASS" if v.passed else f"FAIL ({v.why})"
        lines.append(
            f"| {AIRFRAMES.get(r.physics, r.physics)} | {r.air.label} | {r.path} "
            f"| {r.speed_m_s:g} m/s | {_cm(r.improved.corners_m)} | {_cm(r.auto.corners_m)} "
            f"| {_ratios(v.ratios)} | {_s(r.improved.time_s)} / {_s(r.auto.time_s)} | {goal} |"
        )
    return "\n".join(lines)


def crosswind_error_m(
    times_s: Sequence[float],
    errors_m: Sequence[float],
    on_leg_s: float | None,
    end_s: float | None,
    settle_s: float = CROSSWIND_SETTLE_S,
) -> float | None:
    """The worst error (m) on a straight leg from ``settle_s`` after the vehicle was on it
    (``on_leg_s``) to the leg's end (``end_s``); None when it never was on it, never reached
    the end, or the leg is shorter than the settling time."""
    if on_leg_s is None or end_s is None:
        return None
    t0 = on_leg_s + settle_s
    window = [e for t, e in zip(times_s, errors_m, strict=True) if t0 <= t <= end_s]
    return max(window) if window else None


@dataclass(frozen=True, slots=True)
class CrosswindRow:
    """The straight leg in a steady crosswind: an airframe, a speed, the crosswind (m/s), the
    worst error after the settling time (m, None: not measured) and why not (``problem``)."""

    physics: str
    speed_m_s: float
    wind_m_s: float
    error_m: float | None
    problem: str = ""

    @property
    def passed(self) -> bool:
        """Measured, and at most ``CROSSWIND_GOAL_M``."""
        return not self.problem and self.error_m is not None and self.error_m <= CROSSWIND_GOAL_M


def crosswind_table(rows: Sequence[CrosswindRow]) -> str:
    """The crosswind rows in Markdown."""
    lines = [
        f"| airframe | crosswind | speed | worst error after {CROSSWIND_SETTLE_S:g} s cm | goal |",
        "|---|---|---|---|---|",
    ]
    for r in rows:
        err = "-" if r.error_m is None else f"{100.0 * r.error_m:.1f}"
        if r.passed:
            goal = "PASS"
        elif r.problem:
            goal = f"FAIL ({r.problem})"
        elif r.error_m is None:
            goal = "FAIL (not measured: never on the leg, or it did not reach its end)"
        else:
            goal = f"FAIL (> {100.0 * CROSSWIND_GOAL_M:g} cm)"
        lines.append(
            f"| {AIRFRAMES.get(r.physics, r.physics)} | {r.wind_m_s:g} m/s steady "
            f"| {r.speed_m_s:g} m/s | {err} | {goal} |"
        )
    return "\n".join(lines)
