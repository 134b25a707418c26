"""``fplir-companion demo`` as a user runs it: a real process, the SITL, the last-line JSON."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time

import pytest

from tests.integration.processes import alive, children

pytestmark = pytest.mark.integration


@pytest.mark.timeout(180)
def test_demo_flies_and_prints_the_summary_as_the_last_line() -> None:
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "fplir_companion",
            "demo",
            "--json",
            "--speed",
            "0.5",
            "--speedup",
            "20",
        ],
        capture_output=True,
        text=True,
        timeout=170,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    s = json.loads(proc.stdout.strip().splitlines()[-1])
    assert (s["path"], s["method"], s["model"], s["speed_m_s"]) == (
        "paper-abc",
        "improved",
        "sitl",
        0.5,
    )
    assert s["completed"] is True
    assert [c["index"] for c in s["corners"]] == [1, 2, 3]
    assert max(c["max_error_m"] for c in s["corners"]) < 0.062


@pytest.mark.timeout(120)
def test_ctrl_c_mid_flight_exits_and_leaves_no_sitl_behind() -> None:
    proc = subprocess.Popen(
        [sys.executable, "-m", "fplir_companion", "demo", "--speedup", "5"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert proc.stdout is not None
        deadline = time.monotonic() + 60.0
        line = ""
        while time.monotonic() < deadline:
            line = proc.stdout.readline()
            if "FOLLOW" in line or not line:
                break
        assert "FOLLOW" in line, proc.stderr.read() if proc.stderr else ""
        kids = children(proc.pid, "sitl.server")
        assert len(kids) == 1
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=30.0)
        assert "Traceback" not in err
        assert proc.returncode in (0, 1)  # interrupted: not completed
        end = time.monotonic() + 10.0
        while alive(kids[0]) and time.monotonic() < end:
            time.sleep(0.05)
        assert not alive(kids[0])
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)
