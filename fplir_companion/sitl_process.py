"""Start the built-in SITL (``fplir-sitl``) as a child process on loopback, for ``demo``.

The SITL prints one ready line once it serves; every wait here is bounded, and ``stop`` ends
the process on every exit path (SIGTERM, then SIGKILL).
"""

from __future__ import annotations

import contextlib
import os
import selectors
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from fplir_companion.errors import LinkError

READY_PREFIX = "fplir-sitl ready"
_PR_SET_PDEATHSIG = 1


def _pdeathsig_hook() -> Callable[[], None] | None:
    """Linux: a pre-exec hook giving the child SIGTERM when its parent dies, however it dies.

    libc is loaded here, in the parent: the hook itself only makes one system call, since a
    forked child of a threaded process must not import or allocate.
    """
    if not sys.platform.startswith("linux"):
        return None
    try:
        import ctypes

        prctl = ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):
        return None

    def hook() -> None:  # pragma: no cover - runs in the child before exec
        prctl(_PR_SET_PDEATHSIG, int(signal.SIGTERM))

    return hook


def free_udp_port(host: str = "127.0.0.1") -> int:
    """A UDP port on ``host`` that was free a moment ago."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


@dataclass
class SitlProcess:
    """A running ``fplir-sitl`` child and the UDP port it sends to."""

    process: subprocess.Popen[str]
    udp_port: int
    ready_line: str
    stderr_file: Any = None

    @property
    def service_url(self) -> str:
        """The pymavlink URL the service listens on to talk to this SITL."""
        return f"udpin:127.0.0.1:{self.udp_port}"

    def stop(self, timeout_s: float = 5.0) -> int | None:
        """End the SITL: SIGTERM, a bounded wait, SIGKILL as a last resort."""
        p = self.process
        if p.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                p.send_signal(signal.SIGTERM)
            try:
                p.wait(timeout_s)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(timeout_s)
        if p.stdout is not None:
            p.stdout.close()
        if self.stderr_file is not None:
            self.stderr_file.close()
        return p.returncode


def start_sitl(
    *,
    speedup: float = 10.0,
    start_ned_m: Sequence[float] = (0.0, 0.0, 0.0),
    sysid: int = 1,
    udp_port: int | None = None,
    extra_args: Sequence[str] = (),
    ready_timeout_s: float = 15.0,
) -> SitlProcess:
    """Start ``fplir-sitl`` sending to a free loopback UDP port; wait for its ready line.

    Raises
    ------
    LinkError
        If it exits or stays silent for ``ready_timeout_s`` (its stderr is in the message).
    """
    port = udp_port if udp_port is not None else free_udp_port()
    n, e, _ = start_ned_m
    cmd = [
        sys.executable,
        "-m",
        "sitl.server",
        "--serve",
        "none",
        "--out",
        f"udpout:127.0.0.1:{port}",
        "--speedup",
        f"{speedup:g}",
        "--start",
        f"{n:g},{e:g},0",
        "--sysid",
        str(sysid),
        *extra_args,
    ]
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    # stderr to a file, not a pipe: a chatty child must never block on a full pipe.
    err_file = tempfile.TemporaryFile(mode="w+")  # noqa: SIM115 - owned by the handle
    proc = subprocess.Popen(
        cmd,
        stdout=subprocess.PIPE,
        stderr=err_file,
        text=True,
        env=env,
        preexec_fn=_pdeathsig_hook(),
    )
    deadline = time.monotonic() + ready_timeout_s
    sel = selectors.DefaultSelector()
    assert proc.stdout is not None
    sel.register(proc.stdout, selectors.EVENT_READ)
    try:
        while time.monotonic() < deadline:
            if not sel.select(timeout=0.1):
                if proc.poll() is not None:
                    break
                continue
            line = proc.stdout.readline()
            if line.startswith(READY_PREFIX):
                return SitlProcess(proc, port, line.strip(), err_file)
            if not line and proc.poll() is not None:
                break
    finally:
        sel.close()
    err = ""
    SitlProcess(proc, port, "").stop()
    with contextlib.suppress(Exception):
        err_file.seek(0)
        err = err_file.read().strip().splitlines()[-1]
    err_file.close()
    raise LinkError(f"fplir-sitl did not start within {ready_timeout_s:g} s: {err or 'no output'}")
