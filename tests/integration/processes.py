"""What the demo tests ask of the process table: a child by its command line, and whether a
process still runs. One home, so each test checks for a SITL left behind in the same way."""

from __future__ import annotations

import os
import subprocess


def children(pid: int, needle: str) -> list[int]:
    """The pids of ``pid``'s children whose command line contains ``needle``."""
    out = subprocess.run(["ps", "-o", "pid=,ppid=,args=", "-e"], capture_output=True, text=True)
    kids = []
    for line in out.stdout.splitlines():
        parts = line.split(None, 2)
        if len(parts) == 3 and int(parts[1]) == pid and needle in parts[2]:
            kids.append(int(parts[0]))
    return kids


def alive(pid: int) -> bool:
    """Whether a process ``pid`` exists (signal 0 reaches it)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True
