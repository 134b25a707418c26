"""One ``tune`` run's flights and result: the references, each trial's flights and scores, the
before/after table and the profile file written (``cli.tune`` drives it with optuna; this
module never imports optuna: a trial is anything with ``number``, ``suggest_float``,
``suggest_categorical`` and ``set_user_attr``)."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from fplir_companion.errors import ConfigError
from fplir_companion.files.profilefile import format_profile
from fplir_companion.guidance.params import VEHICLE_PROFILES
from fplir_companion.sim.tuning import (
    REFUSED,
    Case,
    CaseScore,
    Flown,
    Flyer,
    Knob,
    Scoring,
    objective,
    score_case,
    time_text,
    worst_text,
)


def suggest(trial: Any, knobs: Sequence[Knob]) -> dict[str, Any]:
    """The trial's value of each knob (a category for a knob with ``choices``)."""
    out: dict[str, Any] = {}
    for k in knobs:
        if k.choices:
            out[k.name] = trial.suggest_categorical(k.name, list(k.choices))
        else:
            out[k.name] = trial.suggest_float(k.name, k.low, k.high, log=k.log)
    return out


@dataclass
class Search:
    """The flights of one run (module doc)."""

    flyer: Flyer
    cases: Sequence[Case]
    knobs: Sequence[Knob]
    scoring: Scoring
    default: list[Flown] = field(default_factory=list)
    references: list[Flown] = field(default_factory=list)

    def fly_references(self, say: Callable[[str], None]) -> None:
        """Fly the default profile on every case, and AUTO with ``--model ardupilot``."""
        for c in self.cases:
            say(f"tune: default profile, {c.label}")
            self.default.append(self.flyer.fly(c, self.flyer.params(c, {})))
            if self.flyer.model == "ardupilot":
                say(f"tune: AUTO, {c.label}")
                self.references.append(self.flyer.fly_auto(c))
            else:
                self.references.append(self.default[-1])

    def scores(self, flights: Sequence[Flown]) -> list[CaseScore]:
        """Each case's score against its reference."""
        return [
            score_case(f, r, self.scoring) for f, r in zip(flights, self.references, strict=True)
        ]

    @property
    def default_objective(self) -> float:
        """The default profile's objective, computed as a trial's."""
        return objective(self.scores(self.default), self.scoring)

    def trial(self, trial: Any) -> float:
        """Fly the trial's values on every case; its objective (each case's worst corner and
        time kept in the trial's attributes, for the table)."""
        values = suggest(trial, self.knobs)
        flights: list[Flown] = []
        for c in self.cases:
            params = self.flyer.params(c, values)
            why = self.flyer.refused(c, params)
            if why is not None:
                trial.set_user_attr("refused", why)
                return REFUSED
            flights.append(self.flyer.fly(c, params))
        trial.set_user_attr("flights", [[f.worst_m, f.time_s] for f in flights])
        return objective(self.scores(flights), self.scoring)

    def finish(self, study: Any, out: Path, setup: dict[str, Any], seed: int, before: int) -> int:
        """Print the before/after table; write the best profile to ``out`` when it beats the
        default (exit 0), else say so and write nothing (exit 1)."""
        done = [t for t in study.trials if t.value is not None and "flights" in t.user_attrs]
        d = self.default_objective
        print(f"objective (lower is better): default profile {d:.4f}")
        if not done:
            print("no trial was flown on every case (refused or failed): no profile written")
            return 1
        best = min(done, key=lambda t: (t.value, t.number))
        tuned = [Flown((w,), t, w is not None) for w, t in best.user_attrs["flights"]]
        print(f"best trial {best.number} of {len(study.trials)}: {best.value:.4f}")
        for line in self.table(tuned):
            print(line)
        if not best.value < d:
            print("no trial beat the default profile: no profile written")
            return 1
        base = self.flyer.base
        values = {**VEHICLE_PROFILES[base], **best.params}
        record = {
            "model": setup["model"],
            "physics": setup["physics"],
            "paths": list(dict.fromkeys(c.path_file for c in self.cases)),
            "speeds_m_s": sorted({c.speed_m_s for c in self.cases}),
            "wind_ned_m_s": setup["wind_ned_m_s"],
            "gust_m_s": setup["gust_m_s"],
            "base": base,
            "knobs": setup["knobs"],
            "trials": len(study.trials),
            "seed": seed,
            "objective": self.objective_name(),
            "objective_default": d,
            "objective_tuned": float(best.value),
        }
        note = (
            f"made by fplir-companion tune (best of {len(study.trials)} trials, "
            f'{before} before this run);\n[guidance] profile = "{out.name}" flies it.'
        )
        try:
            out.write_text(format_profile(values, record, note), encoding="utf-8")
        except OSError as exc:
            raise ConfigError(str(out), "", f"cannot write: {exc.strerror or exc}") from exc
        print(f"wrote {out}")
        return 0

    def objective_name(self) -> str:
        """What the objective measures, in words (the profile file's record)."""
        s = self.scoring
        ref = "AUTO's" if s.corner_target_m is None else "the default profile's"
        corner = (
            "worst corner / AUTO's same corner"
            if s.corner_target_m is None
            else f"worst corner / {s.corner_target_m:g} m"
        )
        return f"{corner}; path time <= {s.time_ratio:g} x {ref}"

    def table(self, tuned: Sequence[Flown]) -> list[str]:
        """Default against tuned, per path and speed (and the reference: AUTO or target)."""
        auto = self.flyer.model == "ardupilot"
        head = f"{'case':<28}{'default':>12}{'tuned':>12}{'default t':>12}{'tuned t':>12}"
        head += f"{'AUTO':>12}{'AUTO t':>12}" if auto else f"{'target':>12}"
        rows = [head]
        for c, d, t, r in zip(self.cases, self.default, tuned, self.references, strict=True):
            row = f"{c.label:<28}{worst_text(d):>12}{worst_text(t):>12}"
            row += f"{time_text(d):>12}{time_text(t):>12}"
            if auto:
                row += f"{worst_text(r):>12}{time_text(r):>12}"
            else:
                target = self.scoring.corner_target_m or 0.0
                row += f"{100.0 * target:>9.1f} cm"
            rows.append(row)
        return rows
