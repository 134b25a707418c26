"""The shipped paths and conductor files pass ``check``, alone and in the pairs they form.

A conductor file is named after what it goes with: the path of the same name in
``config/paths/`` (``conductors/line-approach.toml`` is the line of ``paths/line-approach.toml``)
or the mission of the same name in ``config/missions/``, which names it as its ``conductors``
(``missions/two-spans.toml``, whose planned flights are checked against it). Each pair passes
at the shipped configuration's ``safety.min_clearance_m``, and every shipped path passes alone
with the shipped limits (its heights among them): no example the project ships is refused.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from fplir_companion.cli.main import main
from fplir_companion.files.config import load_config
from fplir_companion.files.missionfile import load_mission
from fplir_companion.files.pathfile import config_dir

CONFIG = config_dir() / "companion.toml"
PATHS = sorted(p for p in (config_dir() / "paths").iterdir() if p.is_file())
CONDUCTORS = sorted((config_dir() / "conductors").glob("*.toml"))
MISSIONS = sorted((config_dir() / "missions").glob("*.toml"))


def _paths_named(stem: str) -> list[Path]:
    return [p for p in PATHS if p.stem == stem]


def _missions_named(stem: str) -> list[Path]:
    return [m for m in MISSIONS if m.stem == stem]


#: (path, its conductor file), from the names.
PAIRS = [(p, c) for c in CONDUCTORS for p in _paths_named(c.stem)]


def _check(capsys: pytest.CaptureFixture[str], *argv: str) -> str:
    """``check`` with the shipped config: exit 0 and its verdict line."""
    code = main(["check", "--config", str(CONFIG), *argv])
    out, err = capsys.readouterr()
    assert code == 0, (argv, out, err)
    return out.splitlines()[0]


def test_the_shipped_files_are_there() -> None:
    # A guard against an empty glob passing everything below.
    assert len(PATHS) >= 7 and CONDUCTORS and MISSIONS
    assert PAIRS


@pytest.mark.parametrize("path", PATHS, ids=[p.name for p in PATHS])
def test_every_shipped_path_passes_check_alone(
    path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert _check(capsys, "--path", str(path)).startswith(f"{path}: ok: ")


@pytest.mark.parametrize("conductors", CONDUCTORS, ids=[c.name for c in CONDUCTORS])
def test_every_conductor_file_is_named_after_what_it_goes_with(conductors: Path) -> None:
    paths, missions = _paths_named(conductors.stem), _missions_named(conductors.stem)
    assert len(paths) + len(missions) == 1, (conductors, paths, missions)
    for m in missions:
        named = (m.parent / load_mission(m).conductors_file).resolve()
        assert named == conductors.resolve()


@pytest.mark.parametrize(("path", "conductors"), PAIRS, ids=[p.name for p, _ in PAIRS])
def test_every_shipped_pair_passes_check(
    path: Path, conductors: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    minimum = load_config(CONFIG).safety.min_clearance_m
    line = _check(capsys, "--path", str(path), "--conductors", str(conductors))
    assert line.startswith(f"{path}: ok: ")
    assert line.endswith(f"(minimum {minimum:.2f} m)")


@pytest.mark.parametrize("mission", MISSIONS, ids=[m.name for m in MISSIONS])
def test_every_shipped_mission_plans_flights_that_pass_check_with_its_conductors(
    mission: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["plan", "--mission", str(mission), "--out", str(tmp_path)]) == 0
    capsys.readouterr()
    conductors = mission.parent / load_mission(mission).conductors_file
    flights = sorted(tmp_path.glob("*.toml"))
    assert flights
    for f in flights:
        line = _check(capsys, "--path", str(f), "--conductors", str(conductors))
        assert line.startswith(f"{f}: ok: ")
