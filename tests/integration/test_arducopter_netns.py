"""ArduCopter's network namespaces: none is left behind, also when a process is killed.

Needs root and ``ip`` (the namespaces are real), not ArduCopter: a fake binary that ignores
SIGTERM plays it, so that stopping it takes the longest path. Every wait is bounded.
"""

from __future__ import annotations

import logging
import os
import signal
import subprocess
import tempfile
from collections.abc import Iterator
from pathlib import Path

import pytest

from fplir_companion.errors import LinkError
from fplir_companion.sim.netns import (
    NETNS_PREFIX,
    can_use_netns,
    create_netns,
    delete_netns,
    netns_names,
)
from fplir_companion.sim.sitl_process import (
    WORKDIR_PREFIX,
    SitlProcess,
    free_udp_port,
    sitl_command,
    start_sitl,
)
from tests.integration.waits import wait_until_blocking

pytestmark = [
    pytest.mark.integration,
    pytest.mark.timeout(90),
    pytest.mark.skipif(not can_use_netns(), reason="needs root and ip(8) for network namespaces"),
]

ROOT = Path(__file__).resolve().parents[2]
WAIT_S = 30.0


def _dead_pid() -> int:
    """The pid of a process that has ended (and been reaped)."""
    p = subprocess.Popen(["true"])
    p.wait(10)
    return p.pid


def _workdirs_of(pid: int) -> list[Path]:
    """ArduCopter working directories made by process ``pid``."""
    return sorted(Path(tempfile.gettempdir()).glob(f"{WORKDIR_PREFIX}-{pid}-*"))


def _gone(pid: int) -> bool:
    """No such process, or only a zombie of it."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] == "Z"
    except OSError:
        return True


@pytest.fixture
def made() -> Iterator[list[str]]:
    """Namespaces a test makes; whatever is left of them is deleted at the end."""
    names: list[str] = []
    yield names
    for name in names:
        if name in netns_names():
            delete_netns(name)


def _add(name: str, made: list[str]) -> None:
    made.append(name)
    r = subprocess.run(["ip", "netns", "add", name], capture_output=True, text=True, timeout=5)
    assert r.returncode == 0, r.stderr


def test_making_a_namespace_deletes_those_whose_maker_is_gone(
    made: list[str], caplog: pytest.LogCaptureFixture
) -> None:
    # A prefix of this test's own: an ArduCopter started meanwhile by another test (its sweep
    # is of NETNS_PREFIX's names only) can neither delete the stale one first nor log it.
    prefix = f"{NETNS_PREFIX}t{os.getpid()}"
    dead = _dead_pid()
    stale = f"{prefix}-{dead}-0"
    live = f"{prefix}-1-{dead}"  # pid 1 is always there: its namespace must stay
    other = f"{NETNS_PREFIX}x-{dead}-0"  # another prefix's: not this sweep's to delete
    _add(stale, made)
    _add(live, made)
    _add(other, made)
    assert {stale, live, other} <= set(netns_names())

    with caplog.at_level(logging.WARNING):
        new = create_netns(prefix)
    made.append(new)

    names = netns_names()
    assert new in names and new.startswith(f"{prefix}-{os.getpid()}-")
    assert other in names
    assert stale not in names
    assert live in names
    lines = [r.getMessage() for r in caplog.records if stale in r.getMessage()]
    assert len(lines) == 1 and f"process {dead} that made it is gone" in lines[0], lines


def _fake_arducopter(tmp_path: Path) -> tuple[list[str], Path]:
    """``fplir-sitl --autopilot ardupilot`` arguments with a binary that ignores SIGTERM and
    never speaks MAVLink; the file where it writes its pid and namespace when it runs."""
    marker = tmp_path / "fake-ran"
    fake = tmp_path / "arducopter"
    fake.write_text(
        "#!/bin/sh\n"
        "trap '' TERM\n"
        f'echo "$$ $(ip netns identify $$)" > {marker}.tmp && mv {marker}.tmp {marker}\n'
        "while :; do sleep 0.05; done\n",
        encoding="ascii",
    )
    fake.chmod(0o755)
    parm = tmp_path / "copter.parm"
    parm.write_text("FRAME_CLASS 2\n", encoding="ascii")
    args = ["--autopilot", "ardupilot", "--ardupilot-bin", str(fake)]
    return [*args, "--ardupilot-defaults", str(parm)], marker


def _pid_and_netns(marker: Path) -> tuple[int, str]:
    pid, netns = marker.read_text().split()
    return int(pid), netns


def test_a_failed_start_stops_arducopter_and_deletes_its_namespace(tmp_path: Path) -> None:
    args, marker = _fake_arducopter(tmp_path)
    # The fake never sends a HEARTBEAT: no ready line, and start_sitl stops the SITL, which
    # needs its SIGTERM and about 5 s to stop a binary that ignores SIGTERM.
    with pytest.raises(LinkError, match="did not start"):
        start_sitl(speedup=10.0, extra_args=args, ready_timeout_s=8.0)
    assert marker.exists(), "the fake ArduCopter never ran"
    pid, netns = _pid_and_netns(marker)
    assert netns.startswith(f"{NETNS_PREFIX}-")
    assert netns not in netns_names()
    wait_until_blocking(lambda: _gone(pid), WAIT_S, "the fake ArduCopter to end")


def test_a_sitl_killed_by_stop_leaves_no_namespace_and_no_arducopter(tmp_path: Path) -> None:
    args, marker = _fake_arducopter(tmp_path)
    port = free_udp_port()
    cmd = [*sitl_command(), "--serve", "none", "--out", f"udpout:127.0.0.1:{port}", *args]
    proc = subprocess.Popen(
        cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True
    )
    sitl = SitlProcess(proc, [port], "")
    try:
        wait_until_blocking(marker.exists, WAIT_S, "the fake ArduCopter to run")
        pid, netns = _pid_and_netns(marker)
        assert netns == f"{NETNS_PREFIX}-{proc.pid}-0"
        assert _workdirs_of(proc.pid), "the SITL made no ArduCopter working directory"
        # Too short for the SITL to stop the fake itself (5 s): it is killed, and stop()
        # deletes its namespace and what runs there.
        code = sitl.stop(0.5)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)
    assert code == -signal.SIGKILL
    assert netns not in netns_names()
    assert _workdirs_of(proc.pid) == []
    wait_until_blocking(lambda: _gone(pid), WAIT_S, "the fake ArduCopter to end")
