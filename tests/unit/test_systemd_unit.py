"""config/fplir-companion.service has what deploying on the robot relies on (issue 5)."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest

UNIT = Path(__file__).resolve().parents[2] / "config" / "fplir-companion.service"


def parse_unit(text: str) -> dict[str, dict[str, list[str]]]:
    """``{section: {key: [values...]}}``; keys may repeat (DeviceAllow=)."""
    sections: dict[str, dict[str, list[str]]] = {}
    current: dict[str, list[str]] | None = None
    for n, raw in enumerate(text.splitlines(), start=1):
        line = raw.strip()
        if not line or line.startswith(("#", ";")):
            continue
        if line.startswith("[") and line.endswith("]"):
            current = sections.setdefault(line[1:-1], {})
            continue
        assert current is not None, f"line {n}: key outside a section"
        key, sep, value = line.partition("=")
        assert sep, f"line {n}: not key=value: {line!r}"
        current.setdefault(key.strip(), []).append(value.strip())
    return sections


@pytest.fixture(scope="module")
def unit() -> dict[str, dict[str, list[str]]]:
    return parse_unit(UNIT.read_text(encoding="utf-8"))


def _one(unit: dict[str, dict[str, list[str]]], section: str, key: str) -> str:
    values = unit[section].get(key)
    assert values, f"[{section}] {key}= missing"
    return values[-1]


@pytest.mark.parametrize(
    ("section", "key", "value"),
    [
        ("Service", "Type", "notify"),
        ("Service", "WatchdogSec", "2"),
        ("Service", "Restart", "on-failure"),
        ("Service", "User", "fplir"),
        ("Service", "StateDirectory", "fplir-companion"),
        ("Service", "SupplementaryGroups", "dialout"),
        ("Service", "NoNewPrivileges", "yes"),
        ("Service", "ProtectSystem", "strict"),
        ("Service", "ProtectHome", "yes"),
        ("Service", "PrivateTmp", "yes"),
        ("Service", "ProtectKernelTunables", "yes"),
        ("Service", "ProtectControlGroups", "yes"),
        ("Service", "RestrictRealtime", "yes"),
        ("Service", "LockPersonality", "yes"),
        ("Service", "MemoryDenyWriteExecute", "yes"),
        ("Service", "SystemCallArchitectures", "native"),
        ("Service", "DevicePolicy", "closed"),
        ("Install", "WantedBy", "multi-user.target"),
    ],
)
def test_required_setting(
    unit: dict[str, dict[str, list[str]]], section: str, key: str, value: str
) -> None:
    assert _one(unit, section, key) == value


def test_start_limits(unit: dict[str, dict[str, list[str]]]) -> None:
    assert int(_one(unit, "Unit", "StartLimitBurst")) >= 1
    assert int(_one(unit, "Unit", "StartLimitIntervalSec")) > 0


def test_exec_start(unit: dict[str, dict[str, list[str]]]) -> None:
    assert _one(unit, "Service", "ExecStart") == (
        "/opt/fplir-companion/.venv/bin/fplir-companion run "
        "--config /etc/fplir-companion/companion.toml"
    )


def test_network_and_serial_access(unit: dict[str, dict[str, list[str]]]) -> None:
    families = set(_one(unit, "Service", "RestrictAddressFamilies").split())
    assert families == {"AF_UNIX", "AF_INET", "AF_INET6", "AF_NETLINK"}
    allowed = unit["Service"]["DeviceAllow"]
    assert "/dev/ttyACM0 rw" in allowed
    assert "char-ttyACM rw" in allowed
    # PrivateDevices= would hide the serial port from the service.
    assert "PrivateDevices" not in unit["Service"]


def test_the_parser_can_fail() -> None:
    with pytest.raises(AssertionError, match="outside a section"):
        parse_unit("Type=notify\n")


@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="no systemd-analyze")
def test_systemd_analyze_verify(tmp_path: Path) -> None:
    # verify insists the ExecStart binary exists; the installed path is not here.
    text = UNIT.read_text(encoding="utf-8").replace(
        "ExecStart=/opt/fplir-companion/.venv/bin/fplir-companion", "ExecStart=/bin/true"
    )
    copy = tmp_path / "fplir-companion.service"
    copy.write_text(text, encoding="utf-8")
    res = subprocess.run(
        ["systemd-analyze", "verify", str(copy)],
        capture_output=True,
        text=True,
        timeout=30,
        check=False,
    )
    assert res.returncode == 0, res.stderr
    assert "fplir-companion.service" not in res.stderr, res.stderr
