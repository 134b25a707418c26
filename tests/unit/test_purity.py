"""The layers of docs/architecture.md hold, and the check that enforces them can fail.

``lint-imports`` (import-linter, contracts in pyproject.toml) follows imports transitively: a
pure module that imports a helper that imports pymavlink breaks the contract as surely as a
direct ``import socket``. Here it runs on the project as it is (every contract kept) and on a
copy with a deliberate violation (broken, the offending chain named).
"""

from __future__ import annotations

import ast
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
LINT = Path(sys.executable).with_name("lint-imports")


def lint(cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [str(LINT), "--config", str(ROOT / "pyproject.toml"), "--no-cache"],
        cwd=cwd,
        env={"PYTHONPATH": str(cwd), "PATH": "/usr/bin:/bin"},
        capture_output=True,
        text=True,
        timeout=120,
    )


def copy_of_the_project(tmp_path: Path) -> Path:
    for pkg in ("fplir_companion", "sitl"):
        shutil.copytree(ROOT / pkg, tmp_path / pkg, ignore=shutil.ignore_patterns("__pycache__"))
    return tmp_path


def test_every_contract_is_kept() -> None:
    out = lint(ROOT)
    assert out.returncode == 0, out.stdout + out.stderr
    assert " broken" not in out.stdout.replace("0 broken", "")


@pytest.mark.parametrize(
    ("module", "code", "chain"),
    [
        # A clock read in guidance.
        (
            "fplir_companion/guidance/_probe.py",
            "import time\n",
            "fplir_companion.guidance._probe -> time",
        ),
        # pymavlink reached through the MAVLink codec, two imports away.
        (
            "fplir_companion/guidance/_probe.py",
            "from fplir_companion.mavlink import codec\n",
            "fplir_companion.mavlink._dialect -> pymavlink",
        ),
        # The SITL physics opening a socket.
        ("sitl/_probe.py", "import socket\n", None),
        # A file reader reaching up into the service layer.
        (
            "fplir_companion/files/_probe.py",
            "from fplir_companion.service import path_service\n",
            "fplir_companion.files._probe -> fplir_companion.service.path_service",
        ),
        # The service on the robot importing a simulation flow.
        (
            "fplir_companion/service/_probe.py",
            "from fplir_companion.sim import flights\n",
            "fplir_companion.service._probe -> fplir_companion.sim.flights",
        ),
        # The service on the robot importing the figures.
        (
            "fplir_companion/service/_probe.py",
            "from fplir_companion.plotting import geometry\n",
            "fplir_companion.service._probe -> fplir_companion.plotting.geometry",
        ),
        # Two guidance modules importing each other.
        (
            "fplir_companion/guidance/_probe.py",
            "from fplir_companion.guidance import law\n",
            None,
        ),
    ],
    ids=[
        "clock-in-guidance",
        "pymavlink-via-codec",
        "socket-in-sitl-helper",
        "files-import-the-service",
        "service-imports-a-simulation",
        "service-imports-the-figures",
        "cycle-inside-guidance",
    ],
)
def test_a_deliberate_violation_breaks_a_contract(
    tmp_path: Path, module: str, code: str, chain: str | None
) -> None:
    root = copy_of_the_project(tmp_path)
    (root / module).write_text(code, encoding="utf-8")
    if module.endswith("guidance/_probe.py") and "law" in code:
        # The cycle's other half: the law importing the probe back.
        law = root / "fplir_companion" / "guidance" / "law.py"
        law.write_text(
            law.read_text(encoding="utf-8")
            + "\nfrom fplir_companion.guidance import _probe  # noqa\n"
        )
    if module.startswith("sitl/"):
        # Reached from the pure dynamics module.
        dyn = root / "sitl" / "dynamics.py"
        dyn.write_text(dyn.read_text(encoding="utf-8") + "\nfrom sitl import _probe  # noqa\n")
    out = lint(root)
    assert out.returncode == 1, out.stdout + out.stderr
    assert "BROKEN" in out.stdout
    if chain is not None:
        assert chain in out.stdout
    if "law" in code:
        assert "No cycles are allowed in fplir_companion.guidance" in out.stdout


def test_the_sitl_importing_its_launcher_breaks_the_contract(tmp_path: Path) -> None:
    """The ArduPilot mode's launcher is in fplir_companion.sim: an import of it from sitl/ (here
    a module nothing pure imports, so only this contract can break) points the arrow up."""
    root = copy_of_the_project(tmp_path)
    (root / "sitl" / "_probe.py").write_text(
        "from fplir_companion.sim import ardupilot_sitl\n", encoding="utf-8"
    )
    out = lint(root)
    assert out.returncode == 1, out.stdout + out.stderr
    assert "sitl._probe -> fplir_companion.sim.ardupilot_sitl" in out.stdout
    verdicts = " ".join(out.stdout.split())
    assert (
        "the SITL never imports the simulations above it (its ArduPilot launcher lives there) BROKEN"
        in verdicts
    )


#: The only modules that import pymavlink themselves: the companion's MAVLink layer, and the
#: SITL's links, telemetry streams, command handling and server loop.
PYMAVLINK_IMPORTERS = {
    "sitl/links.py",
    "sitl/streams.py",
    "sitl/commands.py",
    "sitl/server.py",
}


def _imports_pymavlink(path: Path) -> bool:
    tree = ast.parse(path.read_text(encoding="utf-8"), str(path))
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names = [node.module]
        else:
            continue
        if any(n == "pymavlink" or n.startswith("pymavlink.") for n in names):
            return True
    return False


def test_pymavlink_is_imported_only_by_the_mavlink_layer_and_the_sitl_links() -> None:
    importers = {
        p.relative_to(ROOT).as_posix()
        for pkg in ("fplir_companion", "sitl")
        for p in (ROOT / pkg).rglob("*.py")
        if _imports_pymavlink(p)
    }
    outside = {p for p in importers if not p.startswith("fplir_companion/mavlink/")}
    assert outside == PYMAVLINK_IMPORTERS
    assert any(p.startswith("fplir_companion/mavlink/") for p in importers)
