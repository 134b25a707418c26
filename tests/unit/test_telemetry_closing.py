"""Bounded zenoh closes and the process exit that does not finalize under native code
(``telemetry.closing``), with plain Python closes standing in for zenoh's."""

from __future__ import annotations

import subprocess
import sys
import threading

from fplir_companion.telemetry import closing


def test_a_close_that_returns_is_waited_for_and_forgotten() -> None:
    calls: list[str] = []
    assert closing.close_within(lambda: calls.append("closed"), 5.0, "quick")
    assert calls == ["closed"]
    assert closing.exit_code(3, wait_s=0.0) == 3


def test_a_close_that_fails_counts_as_returned() -> None:
    def broken() -> None:
        raise RuntimeError("session already closed")

    assert closing.close_within(broken, 5.0, "broken")


def test_a_close_that_hangs_is_left_and_remembered_until_it_ends() -> None:
    release = threading.Event()
    assert not closing.close_within(release.wait, 0.01, "stuck")
    stuck = [t for t in closing.still_running() if t.name == "close-stuck"]
    assert len(stuck) == 1
    release.set()
    # Once it has ended, the exit has nothing left to wait for: the code comes back.
    assert closing.exit_code(5, wait_s=30.0) == 5
    assert not stuck[0].is_alive() and closing.still_running() == []


def test_the_exit_does_not_finalize_while_a_close_still_runs() -> None:
    # A close that never returns: the process still ends, with the command's own exit code,
    # its output flushed (os._exit skips the finalization that would abort under zenoh).
    code = (
        "import threading, sys\n"
        "from fplir_companion.telemetry import closing\n"
        "closing.close_within(threading.Event().wait, 0.01, 'never')\n"
        "print('summary written', flush=False)\n"
        "sys.exit(closing.exit_code(7, wait_s=0.05))\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 7
    assert proc.stdout == "summary written\n"
    assert "not closed within" in proc.stderr and "not finalized" in proc.stderr
