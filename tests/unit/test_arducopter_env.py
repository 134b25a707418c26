"""Finding the ArduCopter SITL from the environment: paths only, no process and no socket."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from fplir_companion.errors import ConfigError
from fplir_companion.sim.ardupilot_binary import (
    ARDUCOPTER_BIN_ENV,
    ARDUPILOT_DEFAULTS_ENV,
    arducopter_from_env,
)
from fplir_companion.sim.ardupilot_params import parm_text

pytestmark = pytest.mark.timeout(10)


def _layout(root: Path, *, parms: tuple[str, ...] = ("copter.parm", "copter-hexa.parm")) -> Path:
    """``root/bin/arducopter`` (executable) and ``root/params/<parms>``; the binary."""
    binary = root / "bin" / "arducopter"
    binary.parent.mkdir(parents=True)
    binary.write_text("#!/bin/sh\n", encoding="ascii")
    binary.chmod(0o755)
    (root / "params").mkdir()
    for name in parms:
        (root / "params" / name).write_text("FRAME_CLASS 2\n", encoding="ascii")
    return binary


def _one_line(exc: BaseException) -> str:
    text = str(exc)
    assert "\n" not in text
    return text


@pytest.mark.parametrize("env", [{}, {ARDUCOPTER_BIN_ENV: ""}, {ARDUCOPTER_BIN_ENV: "  "}])
def test_unset_or_empty_is_none(env: dict[str, str]) -> None:
    assert arducopter_from_env(env) is None


def test_reads_os_environ_when_not_given(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(ARDUCOPTER_BIN_ENV, raising=False)
    assert arducopter_from_env() is None


def test_defaults_beside_the_binary(tmp_path: Path) -> None:
    binary = _layout(tmp_path)
    found = arducopter_from_env({ARDUCOPTER_BIN_ENV: str(binary)})
    assert found is not None
    got_bin, defaults = found
    assert got_bin == binary.resolve()
    assert [d.name for d in defaults] == ["copter.parm", "copter-hexa.parm"]
    assert all(d.is_absolute() and d.parent == (tmp_path / "params").resolve() for d in defaults)


def test_explicit_defaults_in_order(tmp_path: Path) -> None:
    binary = _layout(tmp_path, parms=())
    a, b = tmp_path / "a.parm", tmp_path / "b.parm"
    a.write_text("X 1\n", encoding="ascii")
    b.write_text("Y 2\n", encoding="ascii")
    env = {ARDUCOPTER_BIN_ENV: str(binary), ARDUPILOT_DEFAULTS_ENV: f" {b} , {a},"}
    found = arducopter_from_env(env)
    assert found is not None
    assert found[1] == [b.resolve(), a.resolve()]


def test_relative_binary_becomes_absolute(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    _layout(tmp_path)
    monkeypatch.chdir(tmp_path)
    found = arducopter_from_env({ARDUCOPTER_BIN_ENV: "bin/arducopter"})
    assert found is not None
    assert found[0] == (tmp_path / "bin" / "arducopter").resolve()
    assert found[0].is_absolute()


def test_missing_binary(tmp_path: Path) -> None:
    missing = tmp_path / "nope" / "arducopter"
    with pytest.raises(ConfigError) as err:
        arducopter_from_env({ARDUCOPTER_BIN_ENV: str(missing)})
    text = _one_line(err.value)
    assert text.startswith(f"{ARDUCOPTER_BIN_ENV}: ")
    assert str(missing) in text


def test_binary_is_a_folder(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=ARDUCOPTER_BIN_ENV):
        arducopter_from_env({ARDUCOPTER_BIN_ENV: str(tmp_path)})


def test_binary_not_executable(tmp_path: Path) -> None:
    binary = _layout(tmp_path)
    binary.chmod(0o644)
    assert not os.access(binary, os.X_OK)
    with pytest.raises(ConfigError) as err:
        arducopter_from_env({ARDUCOPTER_BIN_ENV: str(binary)})
    text = _one_line(err.value)
    assert ARDUCOPTER_BIN_ENV in text
    assert str(binary) in text
    assert "not executable" in text


def test_missing_default_beside_the_binary(tmp_path: Path) -> None:
    binary = _layout(tmp_path, parms=("copter.parm",))
    with pytest.raises(ConfigError) as err:
        arducopter_from_env({ARDUCOPTER_BIN_ENV: str(binary)})
    text = _one_line(err.value)
    assert text.startswith(f"{ARDUPILOT_DEFAULTS_ENV}: ")
    assert str((tmp_path / "params" / "copter-hexa.parm").resolve()) in text


def test_missing_explicit_default(tmp_path: Path) -> None:
    binary = _layout(tmp_path)
    missing = tmp_path / "missing.parm"
    env = {
        ARDUCOPTER_BIN_ENV: str(binary),
        ARDUPILOT_DEFAULTS_ENV: f"{tmp_path / 'params' / 'copter.parm'},{missing}",
    }
    with pytest.raises(ConfigError) as err:
        arducopter_from_env(env)
    text = _one_line(err.value)
    assert text.startswith(f"{ARDUPILOT_DEFAULTS_ENV}: ")
    assert str(missing) in text


def test_parm_text() -> None:
    text = parm_text({"SIM_WIND_SPD": 3, "GUID_TIMEOUT": 2.5, "WPNAV_SPEED": 250.0})
    assert text == "SIM_WIND_SPD 3\nGUID_TIMEOUT 2.5\nWPNAV_SPEED 250\n"
    assert parm_text({}) == ""


@pytest.mark.parametrize(
    ("params", "key"),
    [
        ({"sim_wind_spd": 1.0}, "sim_wind_spd"),
        ({"A_NAME_FAR_TOO_LONG": 1.0}, "A_NAME_FAR_TOO_LONG"),
        ({"GUID TIMEOUT": 1.0}, "GUID TIMEOUT"),
        ({"GUID_TIMEOUT": float("nan")}, "GUID_TIMEOUT"),
        ({"GUID_TIMEOUT": float("inf")}, "GUID_TIMEOUT"),
    ],
)
def test_parm_text_refuses_bad_entries(params: dict[str, float], key: str) -> None:
    with pytest.raises(ConfigError) as err:
        parm_text(params)
    assert err.value.source == "extra_params"
    assert err.value.key == key
