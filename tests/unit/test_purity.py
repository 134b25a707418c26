"""The pure core imports no I/O and never reads the clock (docs/architecture.md, house rule 2)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PURE = [
    *sorted((ROOT / "fplir_companion" / "guidance").glob("*.py")),
    ROOT / "fplir_companion" / "experiments.py",
    ROOT / "fplir_companion" / "mission.py",
    ROOT / "sitl" / "kinematic.py",
    ROOT / "sitl" / "dynamics.py",
    ROOT / "sitl" / "autopilot.py",
    ROOT / "sitl" / "sim.py",
]
FORBIDDEN_MODULES = {"asyncio", "socket", "pymavlink", "zenoh", "time", "datetime", "threading"}


@pytest.mark.parametrize("file", [p for p in PURE if p.exists()], ids=lambda p: p.name)
def test_pure_module(file: Path) -> None:
    tree = ast.parse(file.read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            names = [node.module or ""]
        else:
            continue
        for n in names:
            assert n.split(".")[0] not in FORBIDDEN_MODULES, f"{file.name} imports {n}"


def test_the_check_can_fail(tmp_path: Path) -> None:
    bad = tmp_path / "bad.py"
    bad.write_text("import time\n")
    with pytest.raises(AssertionError, match="imports time"):
        test_pure_module(bad)
