"""The lock files: both follow pyproject.toml, pin every package with hashes, and a change of
pyproject.toml's dependencies that the locks do not follow is refused with one line."""

from __future__ import annotations

import importlib.util
import re
import shutil
import subprocess
import sys
from pathlib import Path
from types import ModuleType

import pytest

TOP = Path(__file__).resolve().parents[2]


def _lock_module() -> ModuleType:
    spec = importlib.util.spec_from_file_location("lock_tool", TOP / "tools" / "lock.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


lock = _lock_module()


def _copy(tmp_path: Path) -> tuple[Path, tuple[Path, Path]]:
    pyproject = tmp_path / "pyproject.toml"
    shutil.copy(TOP / "pyproject.toml", pyproject)
    locks = (tmp_path / "requirements.lock", tmp_path / "requirements-dev.lock")
    for name in locks:
        shutil.copy(TOP / name.name, name)
    return pyproject, locks


def test_the_committed_locks_follow_pyproject() -> None:
    proc = subprocess.run(
        [sys.executable, str(TOP / "tools" / "lock.py"), "check"],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr == ""


@pytest.mark.parametrize("name", ["requirements.lock", "requirements-dev.lock"])
def test_every_locked_package_is_pinned_with_a_hash(name: str) -> None:
    text = (TOP / name).read_text(encoding="utf-8")
    entries = re.findall(
        r"^([A-Za-z0-9_.-]+)(\S*) \\\n((?:\s+--hash=sha256:[0-9a-f]{64}.*\n)+)", text, re.M
    )
    requirement_lines = [ln for ln in text.splitlines() if re.match(r"^[A-Za-z0-9]", ln)]
    assert len(entries) == len(requirement_lines) > 0
    for pkg, spec, _hashes in entries:
        assert re.fullmatch(r"==[0-9][0-9A-Za-z.+!-]*", spec), (pkg, spec)


def test_the_robot_lock_is_the_runtime_part_of_the_dev_lock() -> None:
    def pins(name: str) -> dict[str, str]:
        text = (TOP / name).read_text(encoding="utf-8")
        return dict(re.findall(r"^([A-Za-z0-9_.-]+)==(\S+)", text, re.M))

    robot, dev = pins("requirements.lock"), pins("requirements-dev.lock")
    for pkg in ("pymavlink", "numpy", "eclipse-zenoh", "pyserial", "msgspec", "setuptools"):
        assert pkg in robot
    # One version of a package in both: the dev lock is made under the robot lock's pins.
    assert {p: v for p, v in dev.items() if p in robot} == robot
    for pkg in ("pytest", "mypy", "matplotlib", "control", "mavsdk"):
        assert pkg in dev and pkg not in robot


def test_a_dependency_the_locks_do_not_follow_is_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    pyproject, locks = _copy(tmp_path)
    assert lock.check(pyproject, locks) == 0
    text = pyproject.read_text(encoding="utf-8")
    pyproject.write_text(text.replace('"numpy>=1.26"', '"numpy>=1.27"'), encoding="utf-8")
    assert lock.check(pyproject, locks) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1
    assert err.startswith("requirements.lock: made from another pyproject.toml")
    assert "run `make lock`" in err
    # Stamping (after pip-compile) makes them agree again; nothing else of the lock changes.
    before = locks[0].read_text(encoding="utf-8").splitlines()[1:]
    assert lock.stamp(pyproject, locks) == 0
    assert lock.check(pyproject, locks) == 0
    assert locks[0].read_text(encoding="utf-8").splitlines()[1:] == before


def test_a_description_change_needs_no_new_lock(tmp_path: Path) -> None:
    pyproject, locks = _copy(tmp_path)
    text = pyproject.read_text(encoding="utf-8")
    pyproject.write_text(text.replace('version = "0.1.0"', 'version = "0.1.1"'), encoding="utf-8")
    assert lock.check(pyproject, locks) == 0


def test_a_missing_lock_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    pyproject, locks = _copy(tmp_path)
    locks[1].unlink()
    assert lock.check(pyproject, locks) == 1
    assert capsys.readouterr().err == (
        "requirements-dev.lock: missing (its dependencies disagree with pyproject.toml): "
        "run `make lock` and commit both files\n"
    )
