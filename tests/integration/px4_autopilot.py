"""The PX4 double (``tests.px4_double``) over MAVLink on loopback, for the service's tests.

``Px4Autopilot`` sends from a free 127.0.0.1 port to the service's: HEARTBEAT (PX4's
custom_mode) and EXTENDED_SYS_STATE at 2 Hz, LOCAL_POSITION_NED and ATTITUDE at 20 Hz, all
stamped with the double's own clock (its ``time_boot_ms``: the vehicle time the tests wait on).
It answers COMMAND_LONG as the double's rules say (DO_SET_MODE, COMPONENT_ARM_DISARM,
NAV_TAKEOFF, DO_SET_ACTUATOR (the walking motor); REQUEST_MESSAGE of HOME_POSITION (home
where it last armed); SET_MESSAGE_INTERVAL accepted, the rates fixed)
and feeds it every SET_POSITION_TARGET_LOCAL_NED, unless ``drop_setpoints`` is set: then the
setpoints are lost on the way (counted in ``dropped``), as a link that loses the companion's
stream would lose them.
"""

from __future__ import annotations

import contextlib
import math
import socket
import threading
import time
from typing import Any

from fplir_companion.mavlink import constants as c
from fplir_companion.mavlink._dialect import mavlink2
from tests.integration.relay import LOOPBACK
from tests.px4_double import Answer, Px4Double, mode_of_params

#: SET_POSITION_TARGET_LOCAL_NED type_mask bits that ignore the position (x, y, z).
_IGNORE_POS = 0x007


class Px4Autopilot:
    """The double on a socket (see module doc); ``start`` and ``close`` it."""

    def __init__(self, service_port: int, double: Px4Double | None = None) -> None:
        self.addr = (LOOPBACK, service_port)
        self.double = double or Px4Double()
        self.drop_setpoints = False
        self.dropped = 0
        #: (vehicle time s, message) of what the double received, in order.
        self.setpoints: list[tuple[float, Any]] = []
        self.commands: list[tuple[float, Any, Answer]] = []
        #: (vehicle time s, mode name) of every HEARTBEAT sent.
        self.heartbeats: list[tuple[float, str]] = []
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((LOOPBACK, 0))
        self.sock.settimeout(0.01)
        self._mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
        self.lock = threading.Lock()
        self._stop = threading.Event()
        self._threads = [
            threading.Thread(target=self._tx_main, name="px4-double-tx", daemon=True),
            threading.Thread(target=self._rx_main, name="px4-double-rx", daemon=True),
        ]
        self._t0 = time.monotonic()

    def now_s(self) -> float:
        """The double's vehicle time (s since its boot)."""
        return time.monotonic() - self._t0

    def start(self) -> None:
        for t in self._threads:
            t.start()

    def close(self) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(timeout=2.0)
        self.sock.close()

    def mode_requests(self) -> list[str | None]:
        """The modes the companion asked for with DO_SET_MODE, in order."""
        with self.lock:
            return [
                mode_of_params(m.param2, m.param3)
                for _, m, _ in self.commands
                if m.command == c.MAV_CMD_DO_SET_MODE
            ]

    def _send(self, msg: Any) -> None:
        with self.lock:
            data = msg.pack(self._mav)
        with contextlib.suppress(ConnectionRefusedError):
            self.sock.sendto(data, self.addr)

    def _tx_main(self) -> None:
        k = 0
        next_t = time.monotonic()
        while not self._stop.is_set():
            t_s = self.now_s()
            with self.lock:
                d = self.double
                d.step(t_s)
                (n, e, dn), (vn, ve, vd) = d.pos_ned_m, d.vel_ned_m_s
                yaw, armed, mode = d.yaw_rad, d.armed, d.mode
                custom, landed = d.custom_mode, d.landed_state
            t_ms = int(t_s * 1000.0)
            self._send(mavlink2.MAVLink_local_position_ned_message(t_ms, n, e, dn, vn, ve, vd))
            self._send(mavlink2.MAVLink_attitude_message(t_ms, 0.0, 0.0, yaw, 0.0, 0.0, 0.0))
            if k % 10 == 0:
                base = c.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
                if armed:
                    base |= c.MAV_MODE_FLAG_SAFETY_ARMED
                self._send(
                    mavlink2.MAVLink_heartbeat_message(
                        c.MAV_TYPE_HEXAROTOR, c.MAV_AUTOPILOT_PX4, base, custom, 4, 3
                    )
                )
                self._send(mavlink2.MAVLink_extended_sys_state_message(0, landed))
                with self.lock:
                    self.heartbeats.append((t_s, mode))
            k += 1
            next_t += 0.05
            self._stop.wait(max(0.0, next_t - time.monotonic()))

    def _rx_main(self) -> None:
        parser = mavlink2.MAVLink(None)
        parser.robust_parsing = True
        while not self._stop.is_set():
            try:
                data = self.sock.recv(65536)
            except (TimeoutError, ConnectionRefusedError):
                continue
            for m in parser.parse_buffer(data) or []:
                kind = m.get_type()
                if kind == "SET_POSITION_TARGET_LOCAL_NED":
                    self._setpoint(m)
                elif kind == "COMMAND_LONG":
                    self._command(m)

    def _setpoint(self, m: Any) -> None:
        t_s = self.now_s()
        with self.lock:
            if self.drop_setpoints:
                self.dropped += 1
                return
            self.setpoints.append((t_s, m))
            pos = None if m.type_mask & _IGNORE_POS else (m.x, m.y, m.z)
            self.double.on_setpoint(t_s, (m.vx, m.vy, m.vz), pos)
            if math.isfinite(m.yaw):
                self.double.yaw_rad = m.yaw

    def _command(self, m: Any) -> None:
        t_s = self.now_s()
        with self.lock:
            answer = self._answer(t_s, m)
            self.commands.append((t_s, m, answer))
        self._send(
            mavlink2.MAVLink_command_ack_message(
                m.command, answer.result, 0, 0, m.get_srcSystem(), m.get_srcComponent()
            )
        )
        if m.command == c.MAV_CMD_REQUEST_MESSAGE and int(m.param1) == c.MSG_ID_HOME_POSITION:
            with self.lock:
                alt_mm = round(self.double.home_alt_msl * 1000.0)
                hn, he, hd = self.double.home_ned_m
            q = [1.0, 0.0, 0.0, 0.0]
            self._send(
                mavlink2.MAVLink_home_position_message(
                    473977420, 85455940, alt_mm, hn, he, hd, q, 0.0, 0.0, 0.0
                )
            )

    def _answer(self, t_s: float, m: Any) -> Answer:
        d = self.double
        if m.command == c.MAV_CMD_DO_SET_MODE:
            mode = mode_of_params(m.param2, m.param3)
            if mode is None:
                return Answer(c.MAV_RESULT_DENIED, "unknown mode")
            return d.set_mode(t_s, mode)
        if m.command == c.MAV_CMD_COMPONENT_ARM_DISARM:
            return d.arm(t_s, m.param1 >= 0.5)
        if m.command == c.MAV_CMD_NAV_TAKEOFF:
            return d.takeoff(t_s, m.param7)
        if m.command == c.MAV_CMD_DO_SET_ACTUATOR:
            return d.set_actuator(t_s, m.param1)
        if m.command in (c.MAV_CMD_REQUEST_MESSAGE, c.MAV_CMD_SET_MESSAGE_INTERVAL):
            return Answer(c.MAV_RESULT_ACCEPTED)
        return Answer(c.MAV_RESULT_UNSUPPORTED)
