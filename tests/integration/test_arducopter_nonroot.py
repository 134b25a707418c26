"""ArduCopter started by a user other than root: no namespace of its own, served all the same.

``sim.ardupilot_process`` runs ArduCopter in a private namespace only as root; otherwise directly, with
a free instance number. Ports it binds then are on all interfaces, so this test first makes a
private network namespace with only ``lo`` (``unshare -n``, as root) and drops to ``nobody``
(``setpriv``) inside it: ``nonroot_arducopter.py`` starts ArduCopter, reads a HEARTBEAT from
its served SERIAL2 over TCP and stops it. Skipped, with one line, where that cannot be set up.
"""

from __future__ import annotations

import json
import os
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from fplir_companion.sim.ardupilot_binary import ARDUCOPTER_BIN_ENV, arducopter_from_env

ROOT = Path(__file__).resolve().parents[2]
TOOLS = ("unshare", "setpriv", "ip")

pytestmark = [
    pytest.mark.integration,
    pytest.mark.timeout(120),
    pytest.mark.skipif(
        arducopter_from_env() is None,
        reason=f"{ARDUCOPTER_BIN_ENV} is not set (point it at an ArduCopter SITL binary)",
    ),
    pytest.mark.skipif(
        os.geteuid() != 0 or any(shutil.which(t) is None for t in TOOLS),
        reason="needs root and unshare, setpriv and ip to make a namespace and leave root in it",
    ),
]


def test_arducopter_started_without_root_serves_tcp_and_leaves_nothing() -> None:
    script = (
        "ip link set lo up && HOME=/tmp exec setpriv --reuid=nobody --regid=nogroup "
        f"--clear-groups {shlex.quote(sys.executable)} -B -m tests.integration.nonroot_arducopter"
    )
    r = subprocess.run(
        ["unshare", "--net", "sh", "-c", script],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=100,
        check=False,
    )
    assert r.returncode == 0, r.stderr[-2000:]
    seen = json.loads(r.stdout.strip().splitlines()[-1])
    assert seen["euid"] != 0
    assert seen["netns"] is None
    assert seen["served_heartbeat"] is True
    assert seen["arducopter_running"] is False
    assert seen["workdir_left"] is False
