"""``fplir-companion tune`` on the SITL models: one trial on a short path, flown with the same
flights as ``compare`` (the service against fplir-sitl in wind and gusts, in lockstep; the
service and ArduCopter's own AUTO on ArduCopter SITL), scored, kept in the study and tabled.

The ArduCopter test is skipped unless ``ARDUCOPTER_BIN`` names an ArduCopter SITL binary. Every
flight is bounded inside the flights' own functions, and so is each test.
"""

from __future__ import annotations

from pathlib import Path

import optuna
import pytest
from optuna.storages import JournalStorage
from optuna.storages.journal import JournalFileBackend

from fplir_companion.cli.main import main
from fplir_companion.errors import ConfigError
from fplir_companion.sim.ardupilot_binary import arducopter_from_env
from tests.integration.sitl_helpers import SHORT_L_TOML

pytestmark = [pytest.mark.integration, pytest.mark.timeout(240)]

SHORT = SHORT_L_TOML


def _tune(tmp_path: Path, *model: str) -> tuple[int, list[optuna.trial.FrozenTrial]]:
    path = tmp_path / "short-l.toml"
    path.write_text(SHORT, encoding="utf-8")
    study = tmp_path / "study.journal"
    rc = main(
        ["tune", *model, "--path", str(path), "--speeds", "0.5", "--trials", "1",
         "--study", str(study), "--out", str(tmp_path / "p.toml")]
    )  # fmt: skip
    storage = JournalStorage(JournalFileBackend(str(study)))
    return rc, list(optuna.load_study(study_name="tune", storage=storage).trials)


def _check_trial(trials: list[optuna.trial.FrozenTrial]) -> None:
    assert len(trials) == 1
    t = trials[0]
    assert t.state == optuna.trial.TrialState.COMPLETE
    [(worst_m, time_s)] = t.user_attrs["flights"]
    assert 0.0 < worst_m < 0.3  # completed, both corners reached
    assert 15.0 < time_s < 40.0  # 10 m at 0.5 m/s, corners slower
    assert t.value is not None and 0.0 < t.value < 1000.0  # not a failed flight's score


def test_one_trial_in_wind_and_gusts_on_fplir_sitl(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # In lockstep, as the figures that judge a profile fly.
    rc, trials = _tune(
        tmp_path, "--model", "sitl", "--wind", "2,1,0", "--gust", "0.5", "--lockstep"
    )
    out = capsys.readouterr().out
    assert rc in (0, 1), out  # 1: the trial did not beat the default (nothing written)
    assert (tmp_path / "p.toml").exists() == (rc == 0)
    assert "tune: default profile, short-l @ 0.5 m/s" in out
    assert any(ln.startswith("short-l @ 0.5 m/s") for ln in out.splitlines())
    _check_trial(trials)


def test_one_trial_against_auto_on_arducopter(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    try:
        found = arducopter_from_env()
    except ConfigError as exc:  # set but wrong: fail with its line
        pytest.fail(str(exc), pytrace=False)
    if found is None:
        pytest.skip("ARDUCOPTER_BIN is not set (point it at an ArduCopter SITL binary)")
    rc, trials = _tune(tmp_path, "--model", "ardupilot", "--physics", "hexa")
    out = capsys.readouterr().out
    assert rc in (0, 1), out
    assert "tune: AUTO, short-l @ 0.5 m/s" in out
    head = next(ln for ln in out.splitlines() if ln.startswith("case"))
    assert head.split()[-2:] == ["AUTO", "t"]
    _check_trial(trials)
