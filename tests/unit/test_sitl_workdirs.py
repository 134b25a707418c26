"""ArduCopter's working directories: named after their maker, swept once it is gone."""

from __future__ import annotations

import logging
import os
import subprocess
import tempfile
from pathlib import Path

import pytest

from fplir_companion.sim.sitl_process import (
    WORKDIR_PREFIX,
    make_workdir,
    remove_workdirs_of,
)


@pytest.fixture(autouse=True)
def _own_tempdir(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))


def _dead_pid() -> int:
    p = subprocess.Popen(["true"])
    p.wait(10)
    return p.pid


def _dir(tmp_path: Path, name: str) -> Path:
    d = tmp_path / name
    d.mkdir()
    (d / "eeprom.bin").write_bytes(b"\0" * 16)
    return d


def test_a_new_workdir_is_named_after_this_process_and_sweeps_those_of_gone_makers(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    dead = _dead_pid()
    stale = _dir(tmp_path, f"{WORKDIR_PREFIX}-{dead}-abc123")
    live = _dir(tmp_path, f"{WORKDIR_PREFIX}-1-def456")  # pid 1 is always there
    mine = _dir(tmp_path, f"{WORKDIR_PREFIX}-{os.getpid()}-ghi789")
    foreign = _dir(tmp_path, f"{WORKDIR_PREFIX}-notapid")

    with caplog.at_level(logging.WARNING):
        new = make_workdir()

    assert new.is_dir() and new.parent == tmp_path
    assert new.name.startswith(f"{WORKDIR_PREFIX}-{os.getpid()}-")
    assert not stale.exists()
    assert live.is_dir() and mine.is_dir() and foreign.is_dir()
    lines = [r.getMessage() for r in caplog.records if stale.name in r.getMessage()]
    assert len(lines) == 1 and f"process {dead} that made it is gone" in lines[0], lines


def test_the_workdirs_of_a_killed_child_are_removed_and_no_others(tmp_path: Path) -> None:
    child = _dead_pid()
    a = _dir(tmp_path, f"{WORKDIR_PREFIX}-{child}-one")
    b = _dir(tmp_path, f"{WORKDIR_PREFIX}-{child}-two")
    other = _dir(tmp_path, f"{WORKDIR_PREFIX}-{child + 1}-one")

    assert sorted(remove_workdirs_of(child)) == sorted([a, b])
    assert not a.exists() and not b.exists()
    assert other.is_dir()
