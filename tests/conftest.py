"""Shared pytest hooks: one summary line when the ArduCopter SITL tests were skipped."""

from __future__ import annotations

import os

import pytest

#: Named here, not imported, so that collecting the unit tests loads no MAVLink dialect.
ARDUCOPTER_BIN_ENV = "ARDUCOPTER_BIN"


def pytest_terminal_summary(terminalreporter: pytest.TerminalReporter) -> None:
    """Say how to run the ArduCopter SITL tests when they were skipped for want of the binary.

    Only when ``ARDUCOPTER_BIN`` is unset (a set but wrong one fails those tests instead) and
    some test was skipped for that reason.
    """
    if os.environ.get(ARDUCOPTER_BIN_ENV, "").strip():
        return
    skipped = terminalreporter.stats.get("skipped", [])
    if any(ARDUCOPTER_BIN_ENV in str(getattr(r, "longrepr", "")) for r in skipped):
        terminalreporter.write_line(
            f"ArduCopter SITL tests skipped: set {ARDUCOPTER_BIN_ENV}=/path/to/arducopter "
            "(and ARDUPILOT_DEFAULTS=a.parm,b.parm) to run them"
        )
