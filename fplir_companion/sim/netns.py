"""The private network namespaces ArduCopter runs in: making, sweeping, entering, deleting.

As root (with ``ip``) ArduCopter runs in a namespace of its own that has only a loopback
interface (``ardupilot_process``), so no port it binds on all interfaces is reachable from
outside and several instances never collide. Each namespace is named ``fplir-ac-<pid>-<n>``
after the process that made it, which deletes it when it stops. A process killed with SIGKILL
cannot, so ``SitlProcess.stop`` deletes the namespaces of a child it had to kill
(:func:`remove_netns_of`; anything still running in them is killed first), and making a
namespace first deletes every one whose maker is gone (:func:`remove_stale_netns`).
"""

from __future__ import annotations

import contextlib
import ctypes
import itertools
import logging
import os
import re
import shutil
import signal
import socket
import subprocess
import threading
from pathlib import Path

from fplir_companion.errors import LinkError

LOOPBACK = "127.0.0.1"
#: Network namespaces of ArduCopter are named ``NETNS_PREFIX-<pid of their maker>-<n>``.
NETNS_PREFIX = "fplir-ac"
_IP_TIMEOUT_S = 5.0
_CLONE_NEWNET = 0x40000000
_NETNS_DIR = Path("/run/netns")
_netns_counter = itertools.count()

log = logging.getLogger(__name__)


def can_use_netns() -> bool:
    """Root and ``ip`` available: ArduCopter can run in a private namespace."""
    return os.geteuid() == 0 and shutil.which("ip") is not None


def run_ip(*args: str) -> subprocess.CompletedProcess[str]:
    """Run ``ip ARGS`` (bounded), its output captured."""
    return subprocess.run(
        ["ip", *args], capture_output=True, text=True, timeout=_IP_TIMEOUT_S, check=False
    )


def netns_names() -> list[str]:
    """The names ``ip netns list`` lists ([] when it cannot be run)."""
    try:
        out = run_ip("netns", "list").stdout
    except (subprocess.SubprocessError, OSError):
        return []
    return [line.split()[0] for line in out.splitlines() if line.strip()]


def delete_netns(name: str) -> bool:
    """Kill whatever still runs in ``name`` (SIGKILL), then delete it; whether it was deleted."""
    with contextlib.suppress(subprocess.SubprocessError, OSError):
        for pid in run_ip("netns", "pids", name).stdout.split():
            with contextlib.suppress(ProcessLookupError, ValueError, PermissionError):
                os.kill(int(pid), signal.SIGKILL)
    try:
        return run_ip("netns", "del", name).returncode == 0
    except (subprocess.SubprocessError, OSError):
        return False


def netns_maker_pid(name: str, prefix: str = NETNS_PREFIX) -> int | None:
    """The pid in one of our namespace names (``<prefix>-<pid>-<n>``); None for other names."""
    m = re.fullmatch(rf"{re.escape(prefix)}-(\d+)-\d+", name)
    return int(m.group(1)) if m else None


def pid_gone(pid: int) -> bool:
    """Whether no process ``pid`` runs (a zombie, dead but not yet reaped, counts as gone)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    except PermissionError:
        return False
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[-1].split()[:1] == ["Z"]


def remove_netns_of(pid: int) -> list[str]:
    """Delete the namespaces process ``pid`` made (it must have ended); their names."""
    if not can_use_netns():
        return []
    removed = []
    for name in netns_names():
        if netns_maker_pid(name) == pid and delete_netns(name):
            log.warning("removed network namespace %s left by process %d", name, pid)
            removed.append(name)
    return removed


def remove_stale_netns(prefix: str = NETNS_PREFIX) -> list[str]:
    """Delete our namespaces (named after ``prefix``) whose maker is gone (killed before it
    could); their names.

    One log line (WARNING) per namespace removed. A maker pid that is alive, or reused by
    another process, keeps its namespace.
    """
    if not can_use_netns():
        return []
    removed = []
    for name in netns_names():
        pid = netns_maker_pid(name, prefix)
        if pid is None or pid == os.getpid() or not pid_gone(pid):
            continue
        if delete_netns(name):
            log.warning(
                "removed stale network namespace %s (process %d that made it is gone)", name, pid
            )
            removed.append(name)
    return removed


def netns_exists(name: str) -> bool:
    """Whether ``ip netns list`` lists ``name``."""
    return name in netns_names()


def create_netns(prefix: str = NETNS_PREFIX) -> str:
    """A new loopback-only network namespace with ``lo`` up, named ``<prefix>-<pid>-<n>``.

    Namespaces of that prefix whose maker is gone (a process killed before it could delete its
    own) are deleted first, one log line each (:func:`remove_stale_netns`). Another prefix
    keeps a sweep of its own: no other maker's sweep touches its namespaces.
    """
    remove_stale_netns(prefix)
    last = ""
    for _ in range(5):
        name = f"{prefix}-{os.getpid()}-{next(_netns_counter)}"
        r = run_ip("netns", "add", name)
        if r.returncode != 0:
            last = (r.stderr or r.stdout).strip()
            continue
        up = run_ip("-n", name, "link", "set", "lo", "up")
        if up.returncode != 0:
            delete_netns(name)
            raise LinkError(f"cannot bring lo up in netns {name}: {up.stderr.strip()}")
        return name
    raise LinkError(f"cannot create a network namespace: {last or 'ip netns add failed'}")


def socket_in_netns(netns: str, port: int, timeout_s: float = 5.0) -> socket.socket:
    """A UDP socket bound to 127.0.0.1:``port`` inside the network namespace ``netns``.

    Network namespaces are per thread and a socket stays in the namespace it was made in, so a
    short-lived helper thread enters the namespace (``setns``), makes and binds the socket, and
    ends; the calling thread never leaves the root namespace.
    """
    made: list[socket.socket] = []
    failed: list[BaseException] = []

    def work() -> None:
        try:
            libc = ctypes.CDLL(None, use_errno=True)
            fd = os.open(_NETNS_DIR / netns, os.O_RDONLY)
            try:
                if libc.setns(fd, _CLONE_NEWNET) != 0:
                    err = ctypes.get_errno()
                    raise OSError(err, f"setns into {netns}: {os.strerror(err)}")
            finally:
                os.close(fd)
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            try:
                s.bind((LOOPBACK, port))
            except BaseException:
                s.close()
                raise
            made.append(s)
        except BaseException as exc:
            failed.append(exc)

    t = threading.Thread(target=work, name=f"netns-socket-{netns}", daemon=True)
    t.start()
    t.join(timeout_s)
    if made:
        return made[0]
    if failed:
        raise LinkError(f"cannot bind {LOOPBACK}:{port} in netns {netns}: {failed[0]}")
    raise LinkError(f"binding {LOOPBACK}:{port} in netns {netns} took over {timeout_s:g} s")
