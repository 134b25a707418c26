"""What ``fplir-companion tune`` searches and how it scores a profile (no optimiser here).

``tune`` (``cli.tune``) asks an optimiser for values of some ``KNOBS`` of ``improved``'s vehicle
profile, and this module flies them: every case (a path at a speed) on the chosen model with
the very functions ``compare`` flies (``experiments.simulate_kinematic``,
``flights.fly_in_sitl``, ``flights.fly_in_ardupilot`` and ``flights.fly_auto_in_ardupilot``),
and scores the flights with one objective, lower is better:

- ``--model ardupilot``: each case's reference is ArduCopter's own AUTO, flown once per tune
  run on the same model in the same air; the score of a case is its worst corner's ratio to
  AUTO's at the same corner, and the time reference is AUTO's path time.
- ``--model kinematic|sitl`` (no AUTO): the score of a case is its worst corner over
  ``corner_target_m``, and the time reference is the default profile's path time, flown once
  per tune run on the same model in the same air (the expected flight time of
  ``guidance.limits`` would not do: it is the profile's own speed profile, which the knobs move).

The objective is the worst case's score, plus ``TIME_PENALTY`` × the worst case's excess of
path time over ``time_ratio`` × its reference (0 when every case is in time): the constraint
"path time ≤ the reference's" as a steep penalty, graded so that the search can tell a nearly
feasible profile from a slow one. A flight that does not complete, or misses a corner, scores
``FAILED``; a profile that the default safety limits refuse (a corner arc over
``safety.max_accel_m_s2``) is not flown and scores ``REFUSED``.
"""

from __future__ import annotations

import asyncio
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any

from fplir_companion.errors import ConfigError
from fplir_companion.files.config import CompanionConfig
from fplir_companion.files.limits import check_accel, check_heights, config_name, flight_speed
from fplir_companion.guidance.params import (
    SETPOINT_MODES,
    GuidanceParams,
    ProfileValue,
    for_vehicle,
    method_params,
)
from fplir_companion.guidance.path import WaypointPath
from fplir_companion.guidance.vec import Vec3
from fplir_companion.sim.experiments import Run, simulate_kinematic

#: Objective added per unit of relative path-time excess (1 % slower than allowed: + 1.0).
TIME_PENALTY = 100.0
#: Score of a flight that did not complete or missed a corner.
FAILED = 1000.0
#: Score of a profile the safety limits refuse.
REFUSED = 2000.0


@dataclass(frozen=True, slots=True)
class Knob:
    """One value of the profile the search may move.

    Attributes
    ----------
    name:
        The ``GuidanceParams`` field.
    low, high:
        Its range (a float knob); the search stays inside it.
    log:
        Searched on a log scale.
    choices:
        A categorical knob's values (then ``low`` and ``high`` are unused): the setpoint mode
        (``setpoints``), which ``cli.search`` asks the optimiser for as a category.
    models:
        The models on which the knob does anything.
    what:
        What it is, for ``--help`` and the docs.
    """

    name: str
    low: float = 0.0
    high: float = 0.0
    log: bool = False
    choices: tuple[str, ...] = ()
    models: tuple[str, ...] = ("kinematic", "sitl", "ardupilot")
    what: str = ""


_VEHICLES = ("sitl", "ardupilot")

#: Every knob ``tune`` offers, with the ranges docs/tuning.md found sensible.
KNOBS: tuple[Knob, ...] = (
    Knob("m_1_m", 1.0, 6.0, log=True, what="Eq. 6 scaling m: the look-ahead is 1/m (1/m)"),
    Knob("settling_time_s", 1.0, 3.0, what="settling time of the placed poles (s)"),
    Knob("damping", 0.6, 1.2, what="damping of the placed poles"),
    Knob("corner_speed_min_ratio", 0.05, 0.6, what="speed at a hairpin over cruise"),
    Knob("fillet_min_arc_s", 0.3, 2.0, what="shortest time on a corner arc (s)"),
    Knob("lead_time_s", 0.0, 0.4, models=_VEHICLES, what="latency compensation (s)"),
    Knob("max_accel_m_s2", 0.2, 1.0, what="along-track acceleration of the corner speed profile"),
    Knob("fillet_lateral_accel_m_s2", 0.5, 2.0, what="lateral acceleration of an arc (m/s²)"),
    Knob(
        "corner_deviation_m", 0.005, 0.1, log=True, what="corner deviation floor of the speed (m)"
    ),
    Knob(
        "setpoints",
        choices=SETPOINT_MODES,
        models=_VEHICLES,
        what="velocity setpoints, or trajectory setpoints (position + velocity + acceleration)",
    ),
    Knob(
        "trajectory_cross_track_weight",
        0.0,
        1.0,
        models=_VEHICLES,
        what="share of the law's cross-track correction in a trajectory setpoint",
    ),
    Knob(
        "trajectory_accel_lead_s",
        0.0,
        0.5,
        models=_VEHICLES,
        what="how early a trajectory setpoint sends an arc's acceleration (s)",
    ),
)
KNOB_NAMES: tuple[str, ...] = tuple(k.name for k in KNOBS)
#: The knobs searched without ``--knobs``: the ones tuned by hand (docs/tuning.md).
DEFAULT_KNOBS: tuple[str, ...] = (
    "m_1_m",
    "settling_time_s",
    "damping",
    "corner_speed_min_ratio",
    "fillet_min_arc_s",
    "lead_time_s",
)


def start_point(
    knobs: Sequence[Knob], values: Mapping[str, ProfileValue], base: GuidanceParams
) -> dict[str, ProfileValue]:
    """The first trial of a search started from a profile (``tune --start``): each knob's
    value in ``values``, else ``base``'s, a float brought inside the knob's range (the search
    never leaves it), a category the profile's when the knob offers it, else its first."""
    out: dict[str, ProfileValue] = {}
    for k in knobs:
        v = values.get(k.name, getattr(base, k.name))
        if k.choices:
            out[k.name] = v if v in k.choices else k.choices[0]
        else:
            out[k.name] = min(max(float(v), k.low), k.high)
    return out


def knobs_for(names: Sequence[str] | None, model: str) -> tuple[Knob, ...]:
    """The knobs to search on ``model``: ``names`` (``--knobs``), or ``DEFAULT_KNOBS`` less
    those that do nothing on it (``lead_time_s`` on the kinematic model, which has no lag).

    Raises
    ------
    ConfigError
        (``--knobs``) an unknown knob, one that does nothing on ``model``, or none.
    """
    by_name = {k.name: k for k in KNOBS}
    if names is None:
        return tuple(by_name[n] for n in DEFAULT_KNOBS if model in by_name[n].models)
    out: list[Knob] = []
    for n in names:
        if n not in by_name:
            raise ConfigError("--knobs", n, f"unknown knob (use {', '.join(KNOB_NAMES)})")
        if model not in by_name[n].models:
            raise ConfigError("--knobs", n, f"does nothing on the {model} model")
        if by_name[n] not in out:
            out.append(by_name[n])
    if not out:
        raise ConfigError("--knobs", "", "no knob given")
    return tuple(out)


@dataclass(frozen=True, slots=True)
class Air:
    """The air every flight of a tune run flies in: steady wind (N, E, D m/s, the air's
    velocity) and the gusts' standard deviation (m/s), seeded."""

    wind_ned_m_s: Vec3 = (0.0, 0.0, 0.0)
    gust_m_s: float = 0.0
    seed: int = 0

    @property
    def calm(self) -> bool:
        """No wind and no gusts."""
        return not any(self.wind_ned_m_s) and self.gust_m_s == 0.0


@dataclass(frozen=True, slots=True)
class Case:
    """One path at one cruise speed, as flown on the chosen model."""

    path: WaypointPath
    path_file: str
    speed_m_s: float

    @property
    def label(self) -> str:
        """``paper-abc @ 0.2 m/s``."""
        return f"{self.path.name} @ {self.speed_m_s:g} m/s"


@dataclass(frozen=True, slots=True)
class Flown:
    """What scoring needs of one flight: each corner's peak error (m, None: not reached) and
    the path time (s, None: the last waypoint not reached)."""

    corners_m: tuple[float | None, ...]
    time_s: float | None
    completed: bool

    @property
    def worst_m(self) -> float | None:
        """The worst corner (m), None when one was missed or it did not complete."""
        if not self.completed or any(c is None for c in self.corners_m):
            return None
        return max((c for c in self.corners_m if c is not None), default=0.0)


def flown(run: Run) -> Flown:
    """A run's corners and path time (``flights.path_time_s``, as ``compare`` prints it)."""
    from fplir_companion.sim.flights import path_time_s

    m = run.metrics
    return Flown(tuple(c.max_error_m for c in m.corners), path_time_s(run), m.completed)


@dataclass(frozen=True, slots=True)
class Scoring:
    """How flights are scored (module doc).

    Attributes
    ----------
    corner_target_m:
        The corner every case aims at (kinematic and sitl; None with AUTO as the reference).
    time_ratio:
        A case is in time when its path time ≤ this × its reference's.
    """

    corner_target_m: float | None
    time_ratio: float = 1.0


@dataclass(frozen=True, slots=True)
class CaseScore:
    """One case scored: the corner score, the path time over the reference's, and whether
    it is in time."""

    corner: float
    time_ratio: float | None
    in_time: bool


def score_case(got: Flown, ref: Flown, scoring: Scoring) -> CaseScore:
    """One case's corner score and time (module doc)."""
    t, t_ref = got.time_s, ref.time_s
    ratio = t / t_ref if t is not None and t_ref is not None and t_ref > 0.0 else None
    in_time = ratio is not None and ratio <= scoring.time_ratio
    worst = got.worst_m
    if worst is None or ratio is None:
        return CaseScore(FAILED, ratio, False)
    if scoring.corner_target_m is not None:
        return CaseScore(worst / scoring.corner_target_m, ratio, in_time)
    ratios = []
    for c, a in zip(got.corners_m, ref.corners_m, strict=True):
        if c is None or a is None or a <= 0.0:
            return CaseScore(FAILED, ratio, False)
        ratios.append(c / a)
    return CaseScore(max(ratios, default=0.0), ratio, in_time)


def objective(scores: Sequence[CaseScore], scoring: Scoring) -> float:
    """The objective of a profile flown on every case (module doc): lower is better."""
    if not scores:
        return FAILED
    worst = max(s.corner for s in scores)
    excess = max(
        (max(0.0, s.time_ratio / scoring.time_ratio - 1.0) for s in scores if s.time_ratio),
        default=0.0,
    )
    return worst + TIME_PENALTY * excess


@dataclass(frozen=True, slots=True)
class Flyer:
    """Flies a profile on the chosen model (``compare``'s flights).

    Attributes
    ----------
    model:
        ``kinematic``, ``sitl`` or ``ardupilot``.
    base:
        The built-in profile the search starts from and the knobs replace values of
        (``builtin`` on the kinematic and sitl models, ``ardupilot`` on ArduCopter).
    air:
        The air of every flight.
    speedup:
        The SITL's speed-up.
    sitl:
        ``flights.ArduPilotSitl`` (``--model ardupilot``, its own ``lockstep`` with it), else
        None.
    lockstep:
        ``--model sitl``: ``fplir-sitl --lockstep`` (``flights.lockstep_args``).
    """

    model: str
    base: str
    air: Air = Air()
    speedup: float = 10.0
    sitl: Any = None
    lockstep: bool = False

    def params(self, case: Case, values: Mapping[str, ProfileValue]) -> GuidanceParams:
        """``improved`` at the case's speed with the base profile and ``values`` on it."""
        p = for_vehicle(method_params("improved", case.speed_m_s), autopilot=self.base)  # type: ignore[arg-type]
        return replace(p, **values)  # type: ignore[arg-type]

    def refused(self, case: Case, params: GuidanceParams) -> str | None:
        """Why the default safety limits refuse ``params`` on the case (None: they do not)."""
        cfg = CompanionConfig()
        origin = flight_speed(case.speed_m_s, case.path, case.path_file, 0.2, cfg.source)
        try:
            params.validate()
            check_accel(case.path, case.path_file, params, origin, cfg.safety, cfg.source)
        except ConfigError as exc:
            return str(exc)
        except ValueError as exc:  # GuidanceError
            return str(exc)
        return None

    def fly(self, case: Case, params: GuidanceParams) -> Flown:
        """One flight of ``params`` on the case."""
        if self.model == "kinematic":
            from sitl.wind import Wind

            air = Wind(self.air.wind_ned_m_s, self.air.gust_m_s, self.air.seed)
            return flown(simulate_kinematic(case.path, params, wind=air))
        return flown(asyncio.run(self._fly_sitl(case, params)))

    def fly_auto(self, case: Case) -> Flown:
        """ArduCopter's AUTO on the case (``--model ardupilot`` only)."""
        from fplir_companion.sim.flights import ardupilot_path, fly_auto_in_ardupilot

        path = ardupilot_path(case.path)
        return flown(asyncio.run(fly_auto_in_ardupilot(path, case.speed_m_s, self.sitl)))

    async def _fly_sitl(self, case: Case, params: GuidanceParams) -> Run:
        from fplir_companion.sim.flights import (
            ardupilot_path,
            fly_in_ardupilot,
            fly_in_sitl,
            lockstep_args,
            report_to_run,
            wind_args,
        )

        cfg = CompanionConfig()
        cfg = replace(cfg, zenoh=replace(cfg.zenoh, enabled=False))
        if self.model == "sitl":
            args = wind_args(self.air.wind_ned_m_s, self.air.gust_m_s) + lockstep_args(
                self.lockstep
            )
            if self.air.gust_m_s > 0.0:
                args += (f"--seed={self.air.seed}",)
            report = await fly_in_sitl(cfg, case.path, params, speedup=self.speedup, sitl_args=args)
            return report_to_run(report, case.path, params)
        path = ardupilot_path(case.path)
        report = await fly_in_ardupilot(cfg, path, params, self.sitl)
        return report_to_run(report, path, params, "ardupilot")


def check_cases(cases: Sequence[Case]) -> None:
    """Refuse a case the default safety limits refuse (one line): a speed over
    ``safety.max_speed_m_s``, a waypoint too low (``files.limits``).

    Raises
    ------
    ConfigError
        Naming ``--speeds``, or the path file and its key.
    """
    cfg = CompanionConfig()
    limit = cfg.safety.max_speed_m_s
    for c in cases:
        if c.speed_m_s > limit:
            raise ConfigError(
                "--speeds",
                "",
                f"{c.speed_m_s:g} m/s exceeds safety.max_speed_m_s = {limit:g} m/s "
                f"({config_name(cfg.source)})",
            )
        check_heights(c.path, c.path_file, cfg.safety, cfg.source)


def worst_text(f: Flown) -> str:
    """A flight's worst corner in cm, or ``failed``."""
    w = f.worst_m
    return "failed" if w is None else f"{100.0 * w:.1f} cm"


def time_text(f: Flown) -> str:
    """A flight's path time, or ``-``."""
    return "-" if f.time_s is None or not math.isfinite(f.time_s) else f"{f.time_s:.1f} s"
