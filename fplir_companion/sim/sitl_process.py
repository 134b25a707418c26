"""Start the built-in SITL (``fplir-sitl``) as a child process on loopback, for ``demo``.

The SITL prints one ready line once it serves; every wait here is bounded, and ``stop`` ends
the process on every exit path (SIGTERM, a bounded wait, then SIGKILL).

``stop`` of a child it had to kill also deletes the network namespaces that child made for
ArduCopter (``netns.remove_netns_of``). ArduCopter's working directories (``eeprom.bin``,
logs) are kept the same way as its namespaces (``netns``): named ``fplir-arducopter-<pid>-*``
in the temporary directory after the process that made them, removed by ``stop`` for a child it had to kill, and swept when a new one is
made (:func:`remove_stale_workdirs`).
"""

from __future__ import annotations

import contextlib
import logging
import os
import re
import selectors
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from fplir_companion.errors import LinkError
from fplir_companion.sim.netns import pid_gone, remove_netns_of

READY_PREFIX = "fplir-sitl ready"
_SERVE_RE = re.compile(r"serve=tcpin:[\d.]+:(\d+)")
_PR_SET_PDEATHSIG = 1
#: Bound on the wait after SIGTERM before SIGKILL when a start failed: ``fplir-sitl
#: --autopilot ardupilot`` stops ArduCopter (5 s bound) and deletes its namespace first.
FAILED_START_STOP_S = 15.0
#: ArduCopter's working directories are ``<tempdir>/WORKDIR_PREFIX-<pid of their maker>-*``.
WORKDIR_PREFIX = "fplir-arducopter"
_WORKDIR_NAME_RE = re.compile(rf"^{re.escape(WORKDIR_PREFIX)}-(\d+)-[^/]+$")

log = logging.getLogger(__name__)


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


def stop_process(p: subprocess.Popen[Any], timeout_s: float) -> int | None:
    """End a child: SIGTERM, a bounded wait, SIGKILL as a last resort; its exit code."""
    if p.poll() is None:
        with contextlib.suppress(ProcessLookupError):
            p.send_signal(signal.SIGTERM)
        try:
            p.wait(timeout_s)
        except subprocess.TimeoutExpired:
            p.kill()
            with contextlib.suppress(subprocess.TimeoutExpired):
                p.wait(timeout_s)
    return p.returncode


def free_udp_port(host: str = "127.0.0.1") -> int:
    """A UDP port on ``host`` that was free a moment ago (bind port 0, read it, close)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


def free_tcp_port(host: str = "127.0.0.1") -> int:
    """A TCP port on ``host`` that was free a moment ago."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


def make_workdir() -> Path:
    """A new working directory for ArduCopter, named after this process (module doc); the
    ones whose maker is gone are removed first (:func:`remove_stale_workdirs`)."""
    remove_stale_workdirs()
    return Path(tempfile.mkdtemp(prefix=f"{WORKDIR_PREFIX}-{os.getpid()}-"))


def _workdirs() -> list[tuple[Path, int]]:
    """Our working directories in the temporary directory, with the pid of their maker."""
    root = Path(tempfile.gettempdir())
    try:
        names = [e.name for e in os.scandir(root) if e.is_dir(follow_symlinks=False)]
    except OSError:
        return []
    out = []
    for name in names:
        m = _WORKDIR_NAME_RE.match(name)
        if m:
            out.append((root / name, int(m.group(1))))
    return out


def remove_workdirs_of(pid: int) -> list[Path]:
    """Remove the working directories process ``pid`` made (it must have ended); which."""
    removed = []
    for path, maker in _workdirs():
        if maker == pid:
            shutil.rmtree(path, ignore_errors=True)
            log.warning("removed ArduCopter working directory %s left by process %d", path, pid)
            removed.append(path)
    return removed


def remove_stale_workdirs() -> list[Path]:
    """Remove our working directories whose maker is gone (killed before it could); which.

    One log line (WARNING) per directory, as ``netns.remove_stale_netns``.
    """
    removed = []
    for path, pid in _workdirs():
        if pid == os.getpid() or not pid_gone(pid):
            continue
        shutil.rmtree(path, ignore_errors=True)
        log.warning(
            "removed stale ArduCopter working directory %s (process %d that made it is gone)",
            path,
            pid,
        )
        removed.append(path)
    return removed


def sitl_command() -> list[str]:
    """The command that runs the SITL with this interpreter."""
    return [sys.executable, "-m", "fplir_companion.sim.sitl_main"]


@dataclass
class SitlProcess:
    """A running ``fplir-sitl`` child: where it sends (UDP), where it serves (TCP, optional).

    Attributes
    ----------
    process:
        The child; its stdout stays open (the ready and stopped lines) until ``stop``.
    udp_ports:
        Loopback UDP ports it sends to (``--out``), the first one for the service.
    ready_line:
        The line it printed when ready.
    tcp_port:
        Its TCP server's port (``--serve``), or None when it serves none.
    """

    process: subprocess.Popen[str]
    udp_ports: list[int]
    ready_line: str
    tcp_port: int | None = None
    stderr_file: Any = None
    #: What it printed after its ready line (its stopped line last), read at ``stop``.
    last_lines: list[str] = field(default_factory=list)

    @property
    def udp_port(self) -> int:
        """The first UDP port it sends to."""
        return self.udp_ports[0]

    @property
    def service_url(self) -> str:
        """The pymavlink URL the service listens on to talk to this SITL."""
        return f"udpin:127.0.0.1:{self.udp_port}"

    @property
    def tcp_url(self) -> str:
        """The pymavlink URL of its TCP server (a ground station, a pilot)."""
        if self.tcp_port is None:
            raise LinkError("this SITL serves no TCP (started without serve_tcp)")
        return f"tcp:127.0.0.1:{self.tcp_port}"

    def stderr_lines(self) -> list[str]:
        """What it wrote to stderr so far (its warnings and errors), one item per line."""
        f = self.stderr_file
        if f is None or f.closed:
            return []
        f.flush()
        pos = f.tell()
        try:
            f.seek(0)
            return str(f.read()).splitlines()
        finally:
            f.seek(pos)

    def stop(self, timeout_s: float = 5.0) -> int | None:
        """End the SITL (``stop_process``) and close its output; the exit code.

        When it ended by a signal it could not handle (SIGKILL after ``timeout_s``, or killed
        by someone else), the network namespace it may have made for ArduCopter is deleted
        here, and whatever still runs in it killed (:func:`remove_netns_of`), and so is
        ArduCopter's working directory (:func:`remove_workdirs_of`).
        """
        rc = stop_process(self.process, timeout_s)
        if rc is not None and rc < 0:
            remove_netns_of(self.process.pid)
            remove_workdirs_of(self.process.pid)
        if self.process.stdout is not None:
            with contextlib.suppress(OSError, ValueError):
                self.last_lines = self.process.stdout.read().splitlines()
            self.process.stdout.close()
        if self.stderr_file is not None:
            self.stderr_file.close()
        return rc


def start_sitl(
    *,
    speedup: float = 10.0,
    start_ned_m: Sequence[float] | None = (0.0, 0.0, 0.0),
    sysid: int = 1,
    udp_port: int | None = None,
    udp_ports: Sequence[int] | None = None,
    serve_tcp: bool = False,
    extra_args: Sequence[str] = (),
    ready_timeout_s: float = 15.0,
    conductors: str | Path | None = None,
    signing_key_file: Path | None = None,
) -> SitlProcess:
    """Start ``fplir-sitl`` on loopback and wait (bounded) for its ready line.

    Parameters
    ----------
    speedup:
        ``--speedup``.
    start_ned_m:
        ``--start``: the robot stands on the ground below this point; None for the SITL's own.
    sysid:
        ``--sysid``.
    udp_port, udp_ports:
        Where it sends (``--out udpout:127.0.0.1:P``): one port, several, or (neither) one free
        port; the default 14540/14550 are never used.
    serve_tcp:
        Also serve TCP on a free port (``--serve tcpin:127.0.0.1:0``), read back from the ready
        line (either autopilot: with ``--autopilot ardupilot`` in ``extra_args`` the clients get
        ArduCopter's SERIAL2).
    extra_args:
        More command-line arguments.
    ready_timeout_s:
        Bound on the wait for the ready line.
    conductors:
        ``--conductors``: the line the robot can land and walk on, and collide with.
    signing_key_file:
        ``--signing-key``: sign and check with the key the service's config names
        (``mavlink.signing_key_file``), so a signed flight runs against it.

    Raises
    ------
    LinkError
        If it exits or stays silent for ``ready_timeout_s`` (its last stderr line is in the
        message).
    """
    if udp_ports is not None:
        ports = list(udp_ports)
    else:
        ports = [udp_port if udp_port is not None else free_udp_port()]
    cmd = [*sitl_command(), "--serve", "tcpin:127.0.0.1:0" if serve_tcp else "none"]
    for p in ports:
        cmd += ["--out", f"udpout:127.0.0.1:{p}"]
    cmd += ["--speedup", f"{speedup:g}", "--sysid", str(sysid)]
    if start_ned_m is not None:
        n, e, _ = start_ned_m
        cmd += [f"--start={n:g},{e:g},0"]  # "=": a negative north is no option
    if conductors is not None:
        cmd += ["--conductors", str(conductors)]
    if signing_key_file is not None:
        cmd += ["--signing-key", str(signing_key_file)]
    cmd += list(extra_args)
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
                m = _SERVE_RE.search(line)
                tcp = int(m.group(1)) if m else None
                return SitlProcess(proc, ports, line.strip(), tcp, err_file)
            if not line and proc.poll() is not None:
                break
    finally:
        sel.close()
    err = ""
    # SIGTERM and a wait long enough for it to stop ArduCopter and delete its namespace; only
    # then SIGKILL (after which stop() deletes the namespace itself).
    SitlProcess(proc, ports, "").stop(FAILED_START_STOP_S)
    with contextlib.suppress(Exception):
        err_file.seek(0)
        err = err_file.read().strip().splitlines()[-1]
    err_file.close()
    raise LinkError(f"fplir-sitl did not start within {ready_timeout_s:g} s: {err or 'no output'}")
