"""Start the real ``fplir-sitl`` process on free loopback ports and wait until it serves.

Shared by the SITL integration tests and, later, the companion service tests. Every wait is
bounded; a SITL that does not come up fails the test instead of hanging it.
"""

from __future__ import annotations

import os
import re
import selectors
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

READY_RE = re.compile(r"serve=tcpin:([\d.]+):(\d+)")


def free_udp_port() -> int:
    """A UDP port on 127.0.0.1 that was free a moment ago (bind port 0, read it, close)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def free_tcp_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@dataclass
class SitlHandle:
    """A running SITL: its process, where it listens and where it sends."""

    process: subprocess.Popen[str]
    tcp_port: int
    udp_ports: list[int]
    log_path: Path
    ready_line: str = ""
    _stopped: bool = field(default=False, repr=False)

    @property
    def tcp_url(self) -> str:
        """pymavlink URL of the SITL's TCP server."""
        return f"tcp:127.0.0.1:{self.tcp_port}"

    def stop(self, timeout_s: float = 10.0) -> int:
        """SIGTERM, wait (bounded), SIGKILL as a last resort; returns the exit code."""
        if self.process.poll() is None:
            self.process.send_signal(signal.SIGTERM)
            try:
                self.process.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait(timeout_s)
        if self.process.stdout is not None:
            self.process.stdout.close()
        self._stopped = True
        return int(self.process.returncode)


def sitl_command() -> list[str]:
    """The command that runs the SITL with this interpreter."""
    return [sys.executable, "-m", "sitl.server"]


def start_sitl(
    tmp_path: Path,
    *,
    speedup: float = 10.0,
    start_ned_m: tuple[float, float, float] | None = None,
    udp_ports: list[int] | None = None,
    extra_args: list[str] | None = None,
    ready_timeout_s: float = 15.0,
) -> SitlHandle:
    """Start ``fplir-sitl`` serving TCP on a free port and sending UDP to ``udp_ports``.

    Parameters
    ----------
    tmp_path : Path
        Where the process's stderr log goes.
    speedup : float
        ``--speedup``.
    start_ned_m : tuple of float, optional
        ``--start N,E,D``.
    udp_ports : list of int, optional
        Ports on 127.0.0.1 to send to (``--out udpout:127.0.0.1:P``); default one fresh port
        nobody listens on, so the default 14540/14550 are never used by tests.
    extra_args : list of str, optional
        More command-line arguments.
    ready_timeout_s : float
        Bound on the wait for the ready line.
    """
    ports = udp_ports if udp_ports is not None else [free_udp_port()]
    args = [*sitl_command(), "--serve", "tcpin:127.0.0.1:0", "--speedup", f"{speedup:g}"]
    for p in ports:
        args += ["--out", f"udpout:127.0.0.1:{p}"]
    if start_ned_m is not None:
        args += ["--start", ",".join(f"{v:g}" for v in start_ned_m)]
    args += extra_args or []
    log_path = tmp_path / "sitl.stderr.log"
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    with open(log_path, "w") as log:
        proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=log, text=True, env=env)
    assert proc.stdout is not None
    sel = selectors.DefaultSelector()
    sel.register(proc.stdout, selectors.EVENT_READ)
    deadline = time.monotonic() + ready_timeout_s
    line = ""
    try:
        while time.monotonic() < deadline:
            if not sel.select(timeout=max(0.0, deadline - time.monotonic())):
                continue
            line = proc.stdout.readline()
            if not line:
                break
            m = READY_RE.search(line)
            if m:
                return SitlHandle(proc, int(m.group(2)), ports, log_path, line.strip())
    finally:
        sel.close()
    proc.kill()
    proc.wait(10)
    proc.stdout.close()
    raise RuntimeError(
        f"fplir-sitl did not become ready within {ready_timeout_s} s: {line!r} "
        f"{log_path.read_text()[-500:]!r}"
    )
