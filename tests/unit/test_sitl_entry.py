"""``fplir-sitl``'s entry point: the console script, ``python -m fplir_companion.sim.sitl_main``
and the older ``python -m sitl.server`` answer alike (the ArduPilot mode lives above ``sitl``;
``sitl.server`` hands it over by ``exec``, not by import)."""

from __future__ import annotations

import importlib
import os
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
MODULES = ("fplir_companion.sim.sitl_main", "sitl.server")

pytestmark = pytest.mark.timeout(60)


def _run(module: str, *args: str) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    env.pop("ARDUCOPTER_BIN", None)
    return subprocess.run(
        [sys.executable, "-m", module, *args],
        capture_output=True,
        text=True,
        timeout=30,
        env=env,
        cwd=ROOT,
        check=False,
    )


def test_the_console_script_is_the_dispatching_main() -> None:
    scripts = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))["project"][
        "scripts"
    ]
    module, _, name = scripts["fplir-sitl"].partition(":")
    assert (module, name) == ("fplir_companion.sim.sitl_main", "main")
    assert callable(getattr(importlib.import_module(module), name))


@pytest.mark.parametrize("module", MODULES)
def test_an_ardupilot_start_up_mistake_is_one_line_and_exit_2(module: str, tmp_path: Path) -> None:
    missing = tmp_path / "no-such-arducopter"
    out = _run(
        module, "--autopilot", "ardupilot", "--ardupilot-bin", str(missing), "--serve", "none"
    )
    assert out.returncode == 2
    assert out.stdout == ""
    assert out.stderr == (
        f"fplir-sitl: error: --ardupilot-bin: {missing} does not exist or is not a file\n"
    )


@pytest.mark.parametrize("module", MODULES)
def test_a_usage_mistake_is_one_line_and_exit_2(module: str) -> None:
    out = _run(module, "--autopilot", "ardupilot", "--rate-hz", "1000")
    assert out.returncode == 2
    assert out.stderr.startswith("fplir-sitl: error: --rate-hz 1000 cannot be honoured")
    assert out.stderr.count("\n") == 1
