"""``fplir-companion demo`` as a user runs it: a real process, the SITL, the last-line JSON."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.integration.processes import alive, children
from tests.integration.sitl_helpers import write_path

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


@pytest.mark.timeout(120)
def test_a_failsafe_hold_ends_the_demo_with_exit_1_and_its_summary(tmp_path: Path) -> None:
    # The robot starts 5 m behind the path, beyond a 2 m max_join_distance_m: the join is
    # refused and the vehicle holds. Nobody takes a simulated vehicle over, so the demo ends
    # there with its summary and exit 1 (not after its time budget, with exit 2).
    path = write_path(
        tmp_path, [(0.0, 0.0, -1.0), (6.0, 0.0, -1.0)], 0.5, "behind", (-5.0, 0.0, 0.0)
    )
    cfg = tmp_path / "companion.toml"
    cfg.write_text("[safety]\nmax_join_distance_m = 2.0\n[zenoh]\nenabled = false\n")
    proc = subprocess.run(
        [
            *(sys.executable, "-m", "fplir_companion", "demo", "--json", "--speedup", "20"),
            *("--path", str(path), "--config", str(cfg)),
        ],
        capture_output=True,
        text=True,
        timeout=110,
    )
    assert proc.returncode == 1, proc.stderr[-2000:]
    lines = proc.stdout.strip().splitlines()
    s = json.loads(lines[-1])
    assert s["path"] == "behind" and s["completed"] is False
    assert "failsafes: join_refused" in lines
