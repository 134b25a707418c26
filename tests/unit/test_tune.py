"""``fplir-companion tune``: a short seeded study on the kinematic model beats the default
profile (whose objective is computed here, apart from the study), writes a profile file that a
config names and loads, resumes from its study file, and refuses bad input in one line."""

from __future__ import annotations

from pathlib import Path

import optuna
import pytest

from fplir_companion.cli.main import main
from fplir_companion.files.config import load_config
from fplir_companion.files.profilefile import load_profile
from fplir_companion.files.tomlfile import read_toml
from fplir_companion.guidance.params import VEHICLE_PROFILES, for_vehicle, method_params
from fplir_companion.service.planning import service_params
from fplir_companion.sim.tuning import (
    FAILED,
    TIME_PENALTY,
    Case,
    Flown,
    Flyer,
    Scoring,
    objective,
    score_case,
)

ROOT = Path(__file__).resolve().parents[2]
PATH = str(ROOT / "config" / "paths" / "short-segment.toml")
SPEED = 0.5
SCORING = Scoring(corner_target_m=0.05, time_ratio=1.0)


def _tune(study: Path, out: Path, trials: int, *extra: str) -> int:
    return main(
        ["tune", "--path", PATH, "--speeds", str(SPEED), "--trials", str(trials),
         "--study", str(study), "--out", str(out), *extra]
    )  # fmt: skip


def _case() -> Case:
    from fplir_companion.files.pathimport import load_any_path

    return Case(load_any_path(PATH), PATH, SPEED)


def _objective_of(values: dict[str, float | bool] | None) -> float:
    """The objective of a profile on the test's case, flown here (not by the study)."""
    case = _case()
    default = for_vehicle(method_params("improved", SPEED), autopilot="builtin")
    params = (
        default if values is None else for_vehicle(method_params("improved", SPEED), values=values)
    )
    flyer = Flyer("kinematic", "builtin")
    ref = flyer.fly(case, default)
    got = flyer.fly(case, params)
    return objective([score_case(got, ref, SCORING)], SCORING)


def _trials(study: Path) -> list[object]:
    from optuna.storages import JournalStorage
    from optuna.storages.journal import JournalFileBackend

    storage = JournalStorage(JournalFileBackend(str(study)))
    return list(optuna.load_study(study_name="tune", storage=storage).trials)


def test_a_short_seeded_study_beats_the_default_and_writes_a_profile_the_config_loads(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    study, out = tmp_path / "study.journal", tmp_path / "tuned.toml"
    assert _tune(study, out, 6) == 0
    text = capsys.readouterr().out
    assert "tune (kinematic): trial 5 (6/6, ETA" in text
    assert "short-segment @ 0.5 m/s" in text  # the before/after table's row
    default = _objective_of(None)
    trials = _trials(study)
    assert len(trials) == 6
    best = min(t.value for t in trials)  # type: ignore[attr-defined]
    assert best < default
    record = read_toml(out)["tuned"]
    assert record["objective_default"] == default
    assert record["objective_tuned"] == best
    assert (record["model"], record["speeds_m_s"], record["trials"]) == ("kinematic", [SPEED], 6)
    # The file is the profile that scored best: flown again here, it scores the same.
    profile = load_profile(out)
    assert _objective_of(profile) == best
    assert profile["corner_speed"] is True  # the base profile's values that were not searched
    assert profile["lead_time_s"] == VEHICLE_PROFILES["builtin"]["lead_time_s"]
    # A config naming the file flies its values.
    cfg_file = tmp_path / "companion.toml"
    cfg_file.write_text("[guidance]\nprofile = 'tuned.toml'\n")
    params = service_params(load_config(cfg_file), None, SPEED)
    for k in ("m_1_m", "settling_time_s", "damping", "corner_speed_min_ratio", "fillet_min_arc_s"):
        assert getattr(params, k) == profile[k], k
    assert params.m_1_m != method_params("improved").m_1_m


def test_a_second_run_with_the_same_study_adds_trials(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    study, out = tmp_path / "study.journal", tmp_path / "tuned.toml"
    _tune(study, out, 3)
    first = [t.params for t in _trials(study)]  # type: ignore[attr-defined]
    capsys.readouterr()
    _tune(study, out, 2)
    assert "study " + str(study) + ": 3 trials so far" in capsys.readouterr().out
    after = _trials(study)
    assert len(after) == 5
    assert [t.params for t in after[:3]] == first  # type: ignore[attr-defined]
    # The resumed sampler does not draw the first run's points again.
    assert all(t.params not in first for t in after[3:])  # type: ignore[attr-defined]


def test_the_same_seed_draws_the_same_trials(tmp_path: Path) -> None:
    drawn = []
    for name, seed in (("a", "7"), ("b", "7"), ("c", "8")):
        _tune(tmp_path / f"{name}.journal", tmp_path / f"{name}.toml", 3, "--seed", seed)
        drawn.append([(t.params, t.value) for t in _trials(tmp_path / f"{name}.journal")])  # type: ignore[attr-defined]
    assert drawn[0] == drawn[1]
    assert drawn[0] != drawn[2]


def test_the_score_is_the_worst_corner_over_autos_with_the_time_as_a_penalty() -> None:
    auto = Flown((0.06, 0.04), 56.0, True)
    scoring = Scoring(corner_target_m=None)
    s = score_case(Flown((0.03, 0.05), 55.0, True), auto, scoring)
    assert s.corner == pytest.approx(1.25) and s.in_time
    slow = score_case(Flown((0.03, 0.05), 56.0 * 1.02, True), auto, scoring)
    assert not slow.in_time
    assert objective([s, slow], scoring) == pytest.approx(1.25 + TIME_PENALTY * 0.02)
    assert score_case(Flown((0.03, None), 55.0, False), auto, scoring).corner == FAILED
    target = score_case(Flown((0.02, 0.01), 30.0, True), Flown((), 30.0, True), SCORING)
    assert (target.corner, target.in_time) == (pytest.approx(0.4), True)


@pytest.mark.parametrize(
    ("extra", "says"),
    [
        (["--trials", "0"], "--trials: must be a whole number >= 1"),
        (["--knobs", "m_1_m,lookahead"], "--knobs: lookahead: unknown knob"),
        (["--knobs", "lead_time_s"], "--knobs: lead_time_s: does nothing on the kinematic model"),
        (["--wind", "40,0,0"], "--wind: '40,0,0' outside the SITL's wind range"),
        (["--wind", "9,0,0", "--gust", "1"], "--wind: 9,0,0 is 9 m/s + 3 × 1 m/s gust = 12 m/s"),
        (["--gust", "-1", "--model", "sitl"], "--gust: must be a finite number from 0 to 10"),
        (["--speeds", "0.5,5"], "--speeds: 5 m/s exceeds safety.max_speed_m_s"),
        (["--budget-min", "0"], "--budget-min: must be a finite number"),
        (["--physics", "hexa"], "--physics: use it with --model ardupilot"),
        (["--lockstep"], "--lockstep: the kinematic model has no simulator to hold"),
        (["--model", "ardupilot"], "ARDUCOPTER_BIN: not set"),
        (["--study", "/nonexistent/s.journal"], "--study: /nonexistent/s.journal: no such folder"),
        (["--out", "/nonexistent/p.toml"], "--out: /nonexistent/p.toml: no such folder"),
        (["--out", "p.txt"], "--out: 'p.txt': a profile file ends in .toml"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
    extra: list[str],
    says: str,
) -> None:
    monkeypatch.delenv("ARDUCOPTER_BIN", raising=False)
    out = tmp_path / "p.toml"
    args = ["tune", "--path", PATH, "--speeds", "0.5", "--out", str(out), "--trials", "1"]
    # The last value of a repeated option wins, as argparse reads it.
    assert main([*args, *extra]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and says in err, err
    assert not out.exists()


def test_a_study_made_for_another_search_is_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    study = tmp_path / "s.journal"
    _tune(study, tmp_path / "p.toml", 1)
    capsys.readouterr()
    assert _tune(study, tmp_path / "q.toml", 1, "--knobs", "m_1_m") == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "made for another search (knobs differs)" in err
    assert len(_trials(study)) == 1


def test_the_setpoint_mode_is_a_categorical_knob_of_the_vehicle_models() -> None:
    from fplir_companion.errors import ConfigError
    from fplir_companion.sim.tuning import knobs_for

    (k,) = knobs_for(["setpoints"], "ardupilot")
    assert k.choices == ("velocity", "trajectory")
    with pytest.raises(ConfigError, match="does nothing on the kinematic model"):
        knobs_for(["setpoints"], "kinematic")
    # A trial's category is a profile value like any other.
    params = Flyer("sitl", "builtin").params(_case(), {"setpoints": "trajectory"})
    assert params.setpoints == "trajectory"
    assert (
        params.trajectory_cross_track_weight
        == VEHICLE_PROFILES["builtin"]["trajectory_cross_track_weight"]
    )


def test_start_flies_a_known_profile_as_the_first_trial(tmp_path: Path) -> None:
    from fplir_companion.sim.tuning import KNOBS, start_point

    study = tmp_path / "s.journal"
    knobs = "corner_speed_min_ratio,fillet_min_arc_s,max_accel_m_s2"
    rc = _tune(study, tmp_path / "p.toml", 2, "--knobs", knobs, "--start", "builtin")
    assert rc in (0, 1)
    first, second = _trials(study)
    builtin = VEHICLE_PROFILES["builtin"]
    assert first.params == {  # type: ignore[attr-defined]
        "corner_speed_min_ratio": builtin["corner_speed_min_ratio"],
        "fillet_min_arc_s": builtin["fillet_min_arc_s"],
        "max_accel_m_s2": builtin["max_accel_m_s2"],
    }
    assert second.params != first.params  # type: ignore[attr-defined]
    # A value outside a knob's range is brought inside it; a knob the profile does not set
    # takes the base's value.
    by_name = {k.name: k for k in KNOBS}
    base = for_vehicle(method_params("improved", SPEED), autopilot="builtin")
    point = start_point(
        [by_name["fillet_min_arc_s"], by_name["lead_time_s"], by_name["setpoints"]],
        {"fillet_min_arc_s": 9.0, "setpoints": "trajectory"},
        base,
    )
    assert point == {
        "fillet_min_arc_s": 2.0,
        "lead_time_s": base.lead_time_s,
        "setpoints": "trajectory",
    }


def test_start_names_a_profile_that_exists(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert _tune(tmp_path / "s.journal", tmp_path / "p.toml", 1, "--start", "nope.toml") == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--start: nope.toml: no such profile file" in err
