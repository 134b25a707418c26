"""A blocking MAVLink ground station: what a pilot's GCS does, for simulations and tests.

The service never uses this: it is the other side of a hand-over. ``compare --model
ardupilot`` flies ArduCopter's own AUTO with it (parameters, a mission over the
MISSION_ITEM_INT protocol, arming, take-off), and the integration tests hand the vehicle over
with it, as a pilot would. Every wait is bounded (``TimeoutError`` or ``MissionError`` with
what was awaited); the link is pymavlink's, as sysid 255 (a GCS).

Global positions of a mission are computed from local NED as ArduPilot itself does
(``Location::offset``: a sphere of the equatorial radius, longitude scaled by the cosine of the
latitude), so the autopilot flies the waypoints at exactly the local positions of the path.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from fplir_companion.errors import LinkError, MissionError
from fplir_companion.guidance.vec import Vec3
from fplir_companion.mavlink import constants as c
from fplir_companion.mavlink._dialect import mavlink2, mavutil

#: ArduPilot's LOCATION_SCALING_FACTOR: metres per 1e-7 degree of latitude.
LOCATION_SCALING_FACTOR_M = 0.011131884502145034
#: EKF_STATUS_REPORT flags: horizontal absolute position, and constant-position mode (no GPS).
EKF_POS_HORIZ_ABS = 16
EKF_CONST_POS_MODE = 128
#: SYS_STATUS sensor bit set by ArduPilot while its pre-arm checks pass.
SENSOR_PREARM_CHECK = 0x10000000
_MISSION_ACCEPTED = 0


@dataclass(frozen=True, slots=True)
class GlobalOrigin:
    """The EKF origin: latitude and longitude (1e-7 deg), altitude (mm AMSL)."""

    lat_e7: int
    lon_e7: int
    alt_mm: int


def ned_to_global_e7(origin: GlobalOrigin, north_m: float, east_m: float) -> tuple[int, int]:
    """Latitude and longitude (1e-7 deg) of a local NED offset, as ArduPilot computes them."""
    dlat = north_m / LOCATION_SCALING_FACTOR_M
    lat = origin.lat_e7 + dlat
    scale = max(math.cos(math.radians((origin.lat_e7 + dlat / 2.0) * 1e-7)), 0.01)
    dlon = east_m / LOCATION_SCALING_FACTOR_M / scale
    return round(lat), round(origin.lon_e7 + dlon)


class GroundStation:
    """One GCS link to the autopilot (sysid/compid ``target``), blocking calls.

    Parameters
    ----------
    url:
        pymavlink URL (``udpin:127.0.0.1:P`` for a SITL sending to P, ``tcp:...``).
    target_sysid, target_compid:
        The autopilot.
    heartbeat_timeout_s:
        Bound on the wait for its first HEARTBEAT.

    Raises
    ------
    LinkError
        If the link cannot be opened or the autopilot stays silent.
    """

    def __init__(
        self,
        url: str,
        *,
        target_sysid: int = 1,
        target_compid: int = c.MAV_COMP_ID_AUTOPILOT1,
        heartbeat_timeout_s: float = 15.0,
    ) -> None:
        self.target_sysid = target_sysid
        self.target_compid = target_compid
        try:
            self.conn: Any = mavutil.mavlink_connection(
                url, source_system=255, source_component=190, retries=0, autoreconnect=False
            )
        except Exception as exc:
            raise LinkError(f"ground station: cannot open {url!r}: {exc}") from exc
        try:
            self.wait(
                "HEARTBEAT", lambda m: m.autopilot != c.MAV_AUTOPILOT_INVALID, heartbeat_timeout_s
            )
        except TimeoutError:
            self.conn.close()
            raise LinkError(f"ground station: no autopilot HEARTBEAT on {url}") from None
        # A udpin link answers the address it last heard from: send once so that the
        # autopilot's GCS port starts streaming its status texts to us too.
        self.send_heartbeat()

    # --- plumbing --------------------------------------------------------------------------

    def close(self) -> None:
        """Close the link."""
        self.conn.close()

    def __enter__(self) -> GroundStation:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def send_heartbeat(self) -> None:
        """One GCS HEARTBEAT."""
        self.conn.mav.heartbeat_send(mavlink2.MAV_TYPE_GCS, c.MAV_AUTOPILOT_INVALID, 0, 0, 0)

    def _mine(self, m: Any) -> bool:
        return bool(
            m.get_srcSystem() == self.target_sysid and m.get_srcComponent() == self.target_compid
        )

    def recv(self, types: Sequence[str] | str | None, timeout_s: float) -> Any:
        """The next message of ``types`` from the autopilot, or None after ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        # pymavlink takes a str, list or set (a tuple would be matched as one name).
        wanted = [types] if isinstance(types, str) else None if types is None else list(types)
        while True:
            left = deadline - time.monotonic()
            if left <= 0.0:
                return None
            m = self.conn.recv_match(type=wanted, blocking=True, timeout=min(left, 0.2))
            if m is not None and m.get_type() != "BAD_DATA" and self._mine(m):
                return m

    def wait(self, msg_type: str, pred: Callable[[Any], bool], timeout_s: float) -> Any:
        """The first ``msg_type`` from the autopilot that satisfies ``pred``, within the bound.

        Raises
        ------
        TimeoutError
            If none does within ``timeout_s``.
        """
        deadline = time.monotonic() + timeout_s
        while True:
            m = self.recv(msg_type, max(deadline - time.monotonic(), 0.0))
            if m is None:
                raise TimeoutError(f"no {msg_type} as expected within {timeout_s:g} s")
            if pred(m):
                return m

    # --- commands --------------------------------------------------------------------------

    def command(self, command: int, *params: float, timeout_s: float = 1.5, tries: int = 3) -> None:
        """COMMAND_LONG; returns once ACCEPTED.

        Raises
        ------
        MissionError
            If the autopilot refuses it, or no ACK comes in ``tries`` attempts.
        """
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        for _ in range(tries):
            self.conn.mav.command_long_send(self.target_sysid, self.target_compid, command, 0, *p)
            deadline = time.monotonic() + timeout_s
            while time.monotonic() < deadline:
                ack = self.recv("COMMAND_ACK", deadline - time.monotonic())
                if ack is None or ack.command != command:
                    continue
                if ack.result == c.MAV_RESULT_ACCEPTED:
                    return
                if ack.result == mavlink2.MAV_RESULT_IN_PROGRESS:
                    continue
                raise MissionError(f"command {command} refused: MAV_RESULT {ack.result}")
        raise MissionError(f"no COMMAND_ACK for command {command} after {tries} tries")

    def request_streams(self, rates_hz: Mapping[int, float]) -> None:
        """MAV_CMD_SET_MESSAGE_INTERVAL for each message id (Hz)."""
        for msg_id, hz in rates_hz.items():
            self.command(c.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 1e6 / hz)

    def set_mode(self, custom_mode: int) -> None:
        """MAV_CMD_DO_SET_MODE with a custom mode (ArduCopter's numbering)."""
        self.command(c.MAV_CMD_DO_SET_MODE, c.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, custom_mode)

    def arm(self) -> None:
        """Arm (pre-arm checks must pass: see ``wait_ready_to_arm``)."""
        self.command(c.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)

    def takeoff(self, height_m: float) -> None:
        """MAV_CMD_NAV_TAKEOFF to ``height_m`` above the take-off point (GUIDED)."""
        self.command(c.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, height_m)

    def set_param(self, name: str, value: float, timeout_s: float = 3.0) -> None:
        """PARAM_SET, confirmed by the PARAM_VALUE echo.

        Raises
        ------
        MissionError
            If the autopilot does not echo the value in time.
        """
        for _ in range(3):
            self.conn.mav.param_set_send(
                self.target_sysid,
                self.target_compid,
                name.encode(),
                float(value),
                mavlink2.MAV_PARAM_TYPE_REAL32,
            )
            m = self.recv_param(name, timeout_s / 3.0)
            if m is not None and math.isclose(m.param_value, value, rel_tol=1e-6, abs_tol=1e-6):
                return
        raise MissionError(f"parameter {name} = {value:g} not confirmed")

    def recv_param(self, name: str, timeout_s: float) -> Any:
        """The next PARAM_VALUE of ``name``, or None."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            m = self.recv("PARAM_VALUE", deadline - time.monotonic())
            if m is not None and m.param_id == name:
                return m
        return None

    def wait_ready_to_arm(self, timeout_s: float) -> None:
        """Until the EKF has a GPS position and the pre-arm checks pass (vehicle state).

        Raises
        ------
        TimeoutError
            If it is not ready within ``timeout_s``.
        """
        self.request_streams({1: 2.0, 193: 2.0})  # SYS_STATUS, EKF_STATUS_REPORT
        deadline = time.monotonic() + timeout_s
        ekf_ok = prearm_ok = False
        while not (ekf_ok and prearm_ok):
            m = self.recv(("SYS_STATUS", "EKF_STATUS_REPORT"), deadline - time.monotonic())
            if m is None:
                raise TimeoutError(
                    f"autopilot not ready to arm within {timeout_s:g} s "
                    f"(EKF position {'ok' if ekf_ok else 'missing'}, "
                    f"pre-arm checks {'ok' if prearm_ok else 'failing'})"
                )
            if m.get_type() == "EKF_STATUS_REPORT":
                ekf_ok = bool(m.flags & EKF_POS_HORIZ_ABS) and not m.flags & EKF_CONST_POS_MODE
            else:
                prearm_ok = bool(m.onboard_control_sensors_health & SENSOR_PREARM_CHECK)

    def origin(self, timeout_s: float = 5.0) -> GlobalOrigin:
        """The EKF origin (GPS_GLOBAL_ORIGIN, requested if it is not already known)."""
        known = self.conn.messages.get("GPS_GLOBAL_ORIGIN")
        if known is not None:
            return GlobalOrigin(known.latitude, known.longitude, known.altitude)
        for _ in range(3):
            self.command(c.MAV_CMD_REQUEST_MESSAGE, 49)
            m = self.recv("GPS_GLOBAL_ORIGIN", timeout_s / 3.0)
            if m is not None:
                return GlobalOrigin(m.latitude, m.longitude, m.altitude)
        raise MissionError("no GPS_GLOBAL_ORIGIN from the autopilot")

    # --- missions --------------------------------------------------------------------------

    def upload_mission(self, waypoints_ned_m: Sequence[Vec3], timeout_s: float = 10.0) -> None:
        """Upload NAV_WAYPOINTs at local NED positions (MISSION_ITEM_INT protocol).

        Item 0 is the home (ArduPilot overwrites it); items 1..n are the waypoints in
        MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, with no hold and zero acceptance radius (the
        autopilot's WPNAV_RADIUS applies).

        Raises
        ------
        MissionError
            If the autopilot does not request every item or does not accept the mission.
        """
        org = self.origin()
        items: list[tuple[int, int, float, int]] = [(org.lat_e7, org.lon_e7, 0.0, 0)]
        for n, e, d in waypoints_ned_m:
            lat, lon = ned_to_global_e7(org, n, e)
            items.append((lat, lon, -d, mavlink2.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT))
        mission_type = mavlink2.MAV_MISSION_TYPE_MISSION
        self.conn.mav.mission_count_send(
            self.target_sysid, self.target_compid, len(items), mission_type
        )
        deadline = time.monotonic() + timeout_s
        while True:
            m = self.recv(
                ("MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"),
                deadline - time.monotonic(),
            )
            if m is None:
                raise MissionError(f"mission upload: no request or ACK within {timeout_s:g} s")
            if m.get_type() == "MISSION_ACK":
                if m.type != _MISSION_ACCEPTED:
                    raise MissionError(f"mission upload refused: MAV_MISSION_RESULT {m.type}")
                return
            seq = int(m.seq)
            if not 0 <= seq < len(items):
                raise MissionError(f"mission upload: autopilot asked for item {seq}")
            lat, lon, alt_m, frame = items[seq]
            self.conn.mav.mission_item_int_send(
                self.target_sysid,
                self.target_compid,
                seq,
                frame,
                mavlink2.MAV_CMD_NAV_WAYPOINT,
                0,  # current
                1,  # autocontinue
                0.0,  # hold (s)
                0.0,  # acceptance radius (m): WPNAV_RADIUS
                0.0,  # pass radius
                math.nan,  # yaw: unchanged
                lat,
                lon,
                alt_m,
                mission_type,
            )


__all__ = ["GlobalOrigin", "GroundStation", "ned_to_global_e7"]
