"""Run as a user other than root, inside a private network namespace the test made: start
ArduCopter with ``sim.ardupilot_process.start_arducopter`` (no namespace of its own is possible), serve
its SERIAL2 to a TCP client, read one HEARTBEAT there, stop it, and print one JSON line of what
was seen (``test_arducopter_nonroot.py`` judges it).

``python -m tests.integration.nonroot_arducopter``, with ARDUCOPTER_BIN (and ARDUPILOT_DEFAULTS)
set.
"""

from __future__ import annotations

import json
import os
import socket
import time

from fplir_companion.mavlink._dialect import mavlink2
from fplir_companion.sim.ardupilot_binary import arducopter_from_env
from fplir_companion.sim.ardupilot_process import start_arducopter
from tests.integration.processes import alive

HEARTBEAT_WAIT_S = 30.0


def _served_heartbeat(port: int) -> bool:
    """Whether a TCP client of ``port`` gets a HEARTBEAT from system 1 within the bound."""
    mav = mavlink2.MAVLink(None)
    mav.robust_parsing = True
    with socket.create_connection(("127.0.0.1", port), timeout=5.0) as s:
        s.settimeout(1.0)
        end = time.monotonic() + HEARTBEAT_WAIT_S
        while time.monotonic() < end:
            try:
                data = s.recv(4096)
            except TimeoutError:
                continue
            if not data:
                return False
            for m in mav.parse_buffer(data) or []:
                if m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 1:
                    return True
    return False


def main() -> None:
    found = arducopter_from_env()
    assert found is not None, "ARDUCOPTER_BIN is not set"
    binary, defaults = found
    listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    listener.bind(("127.0.0.1", 0))
    listener.listen(4)
    proc = start_arducopter(binary=binary, defaults=defaults, speedup=5.0, serve=listener)
    seen: dict[str, object] = {"euid": os.geteuid(), "netns": proc.netns}
    try:
        port = proc.serve_port
        assert port is not None
        seen["served_heartbeat"] = _served_heartbeat(port)
    finally:
        pid = proc.process.pid
        workdir = proc.workdir
        seen["exit_code"] = proc.stop()
    seen["arducopter_running"] = alive(pid)
    seen["workdir_left"] = workdir.exists()
    print(json.dumps(seen), flush=True)


if __name__ == "__main__":
    main()
