"""``fplir-companion demo`` as a user runs it: a real process, the SITL, the last-line JSON, and
its progress off a terminal (sparse plain lines) and on one (a pseudo-terminal: the bar)."""

from __future__ import annotations

import fcntl
import json
import os
import pty
import re
import select
import signal
import struct
import subprocess
import sys
import termios
import time
from pathlib import Path

import pytest

from fplir_companion.cli.progress import PLAIN_PERIOD_S, parse_line
from tests.integration.processes import alive, children
from tests.integration.sitl_helpers import free_tcp_port, write_path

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
    out = proc.stdout.strip().splitlines()
    s = json.loads(out[-1])
    assert (s["path"], s["method"], s["model"], s["speed_m_s"]) == (
        "paper-abc",
        "improved",
        "sitl",
        0.5,
    )
    assert s["completed"] is True
    assert [c["index"] for c in s["corners"]] == [1, 2, 3]
    assert max(c["max_error_m"] for c in s["corners"]) < 0.062
    # With --json the progress is on stderr: standard output has no progress line.
    assert not [x for x in out if parse_line(x) is not None]
    assert_telemetry_off(out)
    assert_plain_progress(proc.stderr.splitlines(), segments=4)


def assert_telemetry_off(out: list[str]) -> None:
    """The demo said that its telemetry is off and how to turn it on."""
    said = [x for x in out if x.startswith("telemetry: ")]
    assert len(said) == 1 and said[0].startswith("telemetry: off"), said
    assert "--config" in said[0]


def assert_plain_progress(lines: list[str], segments: int) -> None:
    """The plain progress of a flight of ``segments``: the service's own lines, one at every
    phase and segment change, otherwise at most one every 10 s of vehicle time."""
    samples = [s for s in map(parse_line, lines) if s is not None]
    print(f"{len(samples)} progress lines")
    assert samples and all(s.line in lines for s in samples)
    phases = [s.phase for s in samples]
    assert "FOLLOW" in phases
    seen = {(s.phase, s.where) for s in samples}
    assert {f"segment {k}/{segments}" for k in range(1, segments + 1)} <= {w for _, w in seen}
    span_s = samples[-1].t_s - samples[0].t_s
    assert len(samples) <= len(seen) + span_s / PLAIN_PERIOD_S + 1
    assert all("ETA" not in x and "\x1b" not in x for x in lines)


@pytest.mark.timeout(120)
def test_demo_off_a_terminal_prints_sparse_progress_lines(tmp_path: Path) -> None:
    path = write_path(tmp_path, [(0.0, 0.0, -1.0), (6.0, 0.0, -1.0), (6.0, 4.0, -1.0)], 0.5)
    proc = subprocess.run(
        [
            *(sys.executable, "-m", "fplir_companion", "demo", "--speedup", "20"),
            *("--path", str(path)),
        ],
        capture_output=True,
        text=True,
        timeout=110,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    out = proc.stdout.splitlines()
    assert out[0] == "flying test with improved in the SITL (x20)"
    assert_telemetry_off(out)
    assert_plain_progress(out, segments=2)
    assert any(x.startswith("method ") for x in out)  # the summary table follows


def run_in_a_terminal(argv: list[str], timeout_s: float) -> tuple[int, str]:
    """Run ``argv`` with its standard output and error on a pseudo-terminal 120 columns wide;
    its exit code and everything it wrote, escape sequences removed (bounded by
    ``timeout_s``)."""
    master, slave = pty.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 40, 120, 0, 0))
    proc = subprocess.Popen(
        argv,
        stdin=subprocess.DEVNULL,
        stdout=slave,
        stderr=slave,
        close_fds=True,
        env={k: v for k, v in os.environ.items() if k not in ("TERM", "NO_COLOR")}
        | {"TERM": "xterm-256color"},
    )
    os.close(slave)
    chunks: list[bytes] = []
    deadline = time.monotonic() + timeout_s
    try:
        while time.monotonic() < deadline:
            ready, _, _ = select.select([master], [], [], 0.5)
            if not ready:
                if proc.poll() is not None:
                    break
                continue
            try:
                data = os.read(master, 65536)
            except OSError:  # EIO: the child closed the terminal
                break
            if not data:
                break
            chunks.append(data)
        rc = proc.wait(timeout=max(1.0, deadline - time.monotonic()))
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)
        os.close(master)
    text = b"".join(chunks).decode("utf-8", "replace")
    return rc, re.sub(r"\x1b\[[0-9;?]*[A-Za-z]", "", text)


@pytest.mark.timeout(120)
def test_demo_on_a_terminal_shows_a_bar_with_the_phase_and_an_eta(tmp_path: Path) -> None:
    path = write_path(tmp_path, [(0.0, 0.0, -1.0), (6.0, 0.0, -1.0)], 0.5, "short")
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    cfg = tmp_path / "companion.toml"
    cfg.write_text(
        f'vehicle_id = "fplir9"\n[zenoh]\nenabled = true\nmode = "peer"\n'
        f'listen = ["{endpoint}"]\nmulticast_scouting = false\n'
    )
    rc, text = run_in_a_terminal(
        [
            *(sys.executable, "-m", "fplir_companion", "demo", "--speedup", "20"),
            *("--path", str(path), "--config", str(cfg)),
        ],
        timeout_s=110.0,
    )
    assert rc == 0, text[-2000:]
    frames = [f for line in text.split("\n") for f in line.split("\r")]
    said = [f for f in frames if f.startswith("telemetry: ")]
    assert len(said) == 1, said
    assert endpoint in said[0] and "fplir/fplir9/" in said[0]
    bars = [f for f in frames if f.startswith("short  ")]
    assert any("FOLLOW" in b and re.search(r"ETA \d+:\d\d", b) for b in bars), bars[-5:]
    assert "DONE" in bars[-1] and "100%" in bars[-1] and "ETA 0:00" in bars[-1], bars[-1]
    # The summary is still printed, after the bar.
    assert "method " in text.rsplit("DONE", 1)[1]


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
        kids = children(proc.pid, "fplir_companion.sim.sitl_main")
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
