"""A fake ArduPilot autopilot for the service benchmarks, and the service started against it.

In this process, over loopback UDP with pymavlink: HEARTBEAT (GUIDED, armed) and
EXTENDED_SYS_STATE (IN_AIR) every ``heartbeat_period_s``, LOCAL_POSITION_NED at ``rate_hz``
along paper-abc's first segment at 0.2 m/s, and an accepted COMMAND_ACK for every
COMMAND_LONG. ``fplir-companion run`` runs as a child process with ``udpin`` on a free port.
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import ardupilotmega as mav

ROOT = Path(__file__).resolve().parents[1]
PAPER_ABC = ROOT / "config" / "paths" / "paper-abc.toml"
GUIDED = 4
#: Unit direction of paper-abc's first segment (north, east) and the cruise speed (m/s).
FIRST_LEG = (0.873, 0.437)
SPEED_M_S = 0.2


def free_port(kind: int = socket.SOCK_DGRAM) -> int:
    """A loopback port nobody holds right now."""
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@contextmanager
def service(config_text: str, tmp_dir: Path) -> Iterator[subprocess.Popen[bytes]]:
    """``fplir-companion run`` with ``config_text`` as its companion.toml, stopped on exit."""
    cfg = tmp_dir / "companion.toml"
    cfg.write_text(config_text)
    proc = subprocess.Popen(
        [sys.executable, "-m", "fplir_companion", "run", "--config", str(cfg)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        yield proc
    finally:
        proc.terminate()
        proc.wait(10)


class FakeAutopilot:
    """The autopilot side of the link; ``drive`` streams until ``until()`` says stop."""

    def __init__(self, service_port: int, rate_hz: float, heartbeat_period_s: float) -> None:
        self.service_port = service_port
        self.period_s = 1.0 / rate_hz
        self.heartbeat_period_s = heartbeat_period_s
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.enc = mav.MAVLink(None, srcSystem=1, srcComponent=1)
        self.dec = mav.MAVLink(None)
        self.dec.robust_parsing = True
        self.north_m, self.east_m, self.down_m = 5.0, 5.0, -1.5
        self.boot_ms = 0

    def send(self, msg: Any) -> None:
        self.sock.sendto(msg.pack(self.enc), ("127.0.0.1", self.service_port))

    def _heartbeat(self) -> None:
        base = mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mav.MAV_MODE_FLAG_SAFETY_ARMED
        self.send(
            mav.MAVLink_heartbeat_message(
                mav.MAV_TYPE_HEXAROTOR,
                mav.MAV_AUTOPILOT_ARDUPILOTMEGA,
                base,
                GUIDED,
                mav.MAV_STATE_ACTIVE,
                3,
            )
        )
        self.send(mav.MAVLink_extended_sys_state_message(0, mav.MAV_LANDED_STATE_IN_AIR))

    def _position(self) -> None:
        self.boot_ms += round(self.period_s * 1000)
        self.north_m += SPEED_M_S * FIRST_LEG[0] * self.period_s
        self.east_m += SPEED_M_S * FIRST_LEG[1] * self.period_s
        vn, ve = SPEED_M_S * FIRST_LEG[0], SPEED_M_S * FIRST_LEG[1]
        self.send(
            mav.MAVLink_local_position_ned_message(
                self.boot_ms, self.north_m, self.east_m, self.down_m, vn, ve, 0.0
            )
        )

    def drive(
        self,
        until: Callable[[float], bool],
        on_position: Callable[[float], None] = lambda now: None,
        on_message: Callable[[Any, float], None] = lambda msg, now: None,
    ) -> None:
        """Stream and answer until ``until(now)``; ``now`` is ``time.perf_counter()`` (s).

        ``on_position(now)`` follows every LOCAL_POSITION_NED sent, ``on_message(msg, now)``
        every message received from the service.
        """
        next_hb = next_pos = time.perf_counter()
        while not until(now := time.perf_counter()):
            if now >= next_hb:
                self._heartbeat()
                next_hb = now + self.heartbeat_period_s
            if now >= next_pos:
                self._position()
                on_position(now)
                next_pos = now + self.period_s
            try:
                data, _ = self.sock.recvfrom(4096)
            except BlockingIOError:
                time.sleep(0.0002)
                continue
            for m in self.dec.parse_buffer(data) or []:
                if m.get_type() == "COMMAND_LONG":
                    self.send(
                        mav.MAVLink_command_ack_message(
                            m.command,
                            mav.MAV_RESULT_ACCEPTED,
                            0,
                            0,
                            m.get_srcSystem(),
                            m.get_srcComponent(),
                        )
                    )
                on_message(m, time.perf_counter())
