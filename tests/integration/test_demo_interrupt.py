"""Ctrl-C of ``fplir-companion demo`` in a terminal ends it at once, and leaves no SITL behind.

A terminal's Ctrl-C sends SIGINT to the whole foreground process group: the demo *and* the
``fplir-sitl`` it started. So the SITL stops on its own, and a demo that waited for it to
acknowledge the hand-over to LOITER waited its whole 3 s timeout. The demo's stop brakes,
requests LOITER once and returns; ``run`` on the robot keeps waiting for the acknowledgement
(tests/integration/test_service_safety.py, test_arducopter_service.py).

Here the demo runs in its own session and gets the group's SIGINT as from a terminal, once its
progress shows it following the path (a bounded wait on its own output).

Why the 1.5 s bound is not a flaky timed assertion: it measures no flight and no CPU-bound
work. After the SIGINT the demo's stop path waits for nothing (no acknowledgement, no sleep):
it sends three brake setpoints and one mode request, closes its socket, reaps a SITL that is
already exiting on the same signal, prints the table and exits. The old behaviour was a fixed
3 s wait for an answer that could not come; 1.5 s tells the two apart with a wide margin even
on a loaded machine, where that remaining work takes a few hundred milliseconds at worst.
"""

from __future__ import annotations

import os
import queue
import signal
import subprocess
import sys
import threading
import time

import pytest

from tests.integration.processes import alive, children

pytestmark = [pytest.mark.integration, pytest.mark.timeout(120)]

#: Bound on SIGINT to exit (s): the stop path has no wait of its own (module doc).
STOP_BOUND_S = 1.5


def test_ctrl_c_of_demo_ends_within_a_second_without_waiting_for_loiter() -> None:
    proc = subprocess.Popen(
        [sys.executable, "-m", "fplir_companion", "demo", "--speedup", "5"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=dict(os.environ, PYTHONUNBUFFERED="1"),
        start_new_session=True,  # its own process group, as a terminal's foreground job
    )
    lines: queue.Queue[str] = queue.Queue()

    def read() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            lines.put(line)

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    try:
        deadline = time.monotonic() + 60.0
        seen: list[str] = []
        while not any("FOLLOW" in x for x in seen):
            assert time.monotonic() < deadline, f"not following within 60 s: {seen[-3:]}"
            assert proc.poll() is None, f"demo ended early: {seen[-3:]}"
            try:
                seen.append(lines.get(timeout=0.5))
            except queue.Empty:
                continue
        kids = children(proc.pid, "fplir_companion.sim.sitl_main")
        assert len(kids) == 1
        t_sigint = time.monotonic()
        os.killpg(proc.pid, signal.SIGINT)  # Ctrl-C: the demo and its SITL
        rc = proc.wait(timeout=30.0)
        stop_s = time.monotonic() - t_sigint
        assert proc.stderr is not None
        err = proc.stderr.read()
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait(10.0)
        reader.join(5.0)
        for stream in (proc.stdout, proc.stderr):
            if stream is not None:
                stream.close()
    print(f"SIGINT to exit: {stop_s:.2f} s")
    assert rc == 1  # interrupted: the path is not completed
    assert "Traceback" not in err
    assert "not confirmed" not in err, err  # it did not wait for LOITER's acknowledgement
    assert stop_s < STOP_BOUND_S
    assert not alive(kids[0])
