"""config/fplir-companion.service: valid for systemd, hardened, and what the service relies on.

systemd itself judges the unit (``systemd-analyze verify`` and ``security --offline``); the
settings checked by hand below are only those the service's own code depends on: the notify
protocol with a watchdog (READY=1, WATCHDOG=1 from the control loop), the start's timeout (kept
alive by EXTEND_TIMEOUT_USEC while the service waits for the autopilot), SIGTERM as the stop
(the service brakes and hands over), and the command it runs.
"""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest

from fplir_companion.service.loop import START_EXTEND_S, WATCHDOG_PERIOD_S, watchdog_period_s

UNIT = Path(__file__).resolve().parents[2] / "config" / "fplir-companion.service"
ANALYZE = shutil.which("systemd-analyze")
needs_systemd = pytest.mark.skipif(
    ANALYZE is None, reason="systemd-analyze not installed (Debian package systemd)"
)
#: systemd's exposure score, in tenths: 2.0 is the top of its "OK" band.
MAX_EXPOSURE_TENTHS = 20


def settings(text: str) -> dict[str, str]:
    """``Section.Key -> value`` (the last one when a key repeats)."""
    out: dict[str, str] = {}
    section = ""
    for raw in text.splitlines():
        line = raw.strip()
        if not line or line.startswith(("#", ";")):
            continue
        if line.startswith("[") and line.endswith("]"):
            section = line[1:-1]
            continue
        key, _, value = line.partition("=")
        out[f"{section}.{key.strip()}"] = value.strip()
    return out


def runnable_copy(tmp_path: Path, text: str | None = None) -> Path:
    """The unit with an ExecStart that exists here (verify insists on the binary)."""
    body = (text if text is not None else UNIT.read_text(encoding="utf-8")).replace(
        "ExecStart=/opt/fplir-companion/.venv/bin/fplir-companion", "ExecStart=/bin/true"
    )
    copy = tmp_path / "fplir-companion.service"
    copy.write_text(body, encoding="utf-8")
    return copy


def analyze(*args: str) -> subprocess.CompletedProcess[str]:
    assert ANALYZE is not None
    return subprocess.run([ANALYZE, *args], capture_output=True, text=True, timeout=60, check=False)


@needs_systemd
def test_systemd_verifies_the_unit(tmp_path: Path) -> None:
    res = analyze("verify", str(runnable_copy(tmp_path)))
    assert res.returncode == 0, res.stderr
    assert "fplir-companion.service" not in res.stderr, res.stderr


@needs_systemd
def test_verify_can_fail(tmp_path: Path) -> None:
    res = analyze(
        "verify",
        str(
            runnable_copy(
                tmp_path,
                "[Service]\nType=notyfy\nExecStart=/opt/fplir-companion/.venv/bin/fplir-companion run\n",
            )
        ),
    )
    assert "notyfy" in res.stderr


@needs_systemd
def test_the_unit_is_hardened_by_systemds_own_measure(tmp_path: Path) -> None:
    res = analyze(
        "security",
        "--offline=true",
        f"--threshold={MAX_EXPOSURE_TENTHS}",
        str(runnable_copy(tmp_path)),
    )
    assert res.returncode == 0, res.stdout[-2000:] + res.stderr
    # And the measure can fail: a bare unit is far above the threshold.
    bare = analyze(
        "security",
        "--offline=true",
        f"--threshold={MAX_EXPOSURE_TENTHS}",
        str(runnable_copy(tmp_path, "[Service]\nExecStart=/bin/true\n")),
    )
    assert bare.returncode != 0


def test_what_the_service_relies_on() -> None:
    s = settings(UNIT.read_text(encoding="utf-8"))
    # The notify protocol with a watchdog that the control loop feeds every 0.25 s at most,
    # at least twice per WatchdogSec.
    assert s["Service.Type"] == "notify"
    watchdog_s = float(s["Service.WatchdogSec"])
    assert watchdog_s >= 1.0
    assert watchdog_period_s(watchdog_s) <= watchdog_s / 2.0
    assert watchdog_period_s(watchdog_s) == WATCHDOG_PERIOD_S
    # The start waits for the autopilot as long as it takes, kept alive by the wait's own
    # EXTEND_TIMEOUT_USEC (systemd's watchdog is armed only after READY=1): a finite bound
    # before the first extension, extensions well inside it and many per extension.
    start_s = float(s["Service.TimeoutStartSec"])
    assert start_s >= START_EXTEND_S
    assert START_EXTEND_S >= 4 * WATCHDOG_PERIOD_S
    # SIGTERM is the stop: the service brakes, hands over and exits 0 within TimeoutStopSec.
    assert s.get("Service.KillSignal", "SIGTERM") == "SIGTERM"
    assert float(s["Service.TimeoutStopSec"]) >= 5.0
    assert s["Service.Restart"] == "on-failure"
    assert s["Service.ExecStart"] == (
        "/opt/fplir-companion/.venv/bin/fplir-companion run "
        "--config /etc/fplir-companion/companion.toml"
    )
    # The serial port of the flight controller stays reachable (PrivateDevices= would hide it).
    assert "Service.PrivateDevices" not in s
    assert s["Service.SupplementaryGroups"] == "dialout"
