"""The telemetry the built-in SITL sends, encoded like ArduCopter's (all times simulated).

Each stream has its own interval (:data:`DEFAULT_RATES_HZ`; MAV_CMD_SET_MESSAGE_INTERVAL
changes it) and is sent when the simulated time reaches it, never in a burst to catch up.
Positions are in the local NED frame and, for GLOBAL_POSITION_INT and GPS_RAW_INT, on a
sphere around ``--home``.
"""

from __future__ import annotations

import math
from collections.abc import Callable

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from sitl.autopilot import Mode
from sitl.dynamics import euler_from_quat
from sitl.sim import Simulation

EARTH_RADIUS_M = 6378137.0
_M = mavlink2

# Default stream rates (Hz of simulated time); MAV_CMD_SET_MESSAGE_INTERVAL changes them.
DEFAULT_RATES_HZ: dict[int, float] = {
    _M.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    _M.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
    _M.MAVLINK_MSG_ID_ATTITUDE: 10.0,
    _M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 10.0,
    _M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 10.0,
    _M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 10.0,
    _M.MAVLINK_MSG_ID_GPS_RAW_INT: 2.0,
    _M.MAVLINK_MSG_ID_HOME_POSITION: 0.5,
    _M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 1.0,
    _M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED: 4.0,
    _M.MAVLINK_MSG_ID_VFR_HUD: 4.0,
}


class Streams:
    """The telemetry streams of the simulated vehicle, each at its own rate of simulated time.

    Parameters
    ----------
    sim:
        The simulation the messages describe.
    mav:
        The encoder they are sent with (to every link).
    sysid:
        The vehicle's system id (in AUTOPILOT_VERSION's uid).
    home_lat_lon_alt:
        Latitude, longitude (deg) and altitude (m AMSL) of the local origin.
    """

    def __init__(
        self,
        sim: Simulation,
        mav: mavlink2.MAVLink,
        sysid: int,
        home_lat_lon_alt: tuple[float, float, float],
    ) -> None:
        self.sim = sim
        self.mav = mav
        self.sysid = sysid
        self._intervals_s = {k: 1.0 / v for k, v in DEFAULT_RATES_HZ.items()}
        self._next_due_s = dict.fromkeys(self._intervals_s, 0.0)
        #: Simulated time at which the next stream is due (:meth:`send_due` before then is idle).
        self.next_any_s = 0.0
        lat, lon, alt = home_lat_lon_alt
        self._lat0, self._lon0, self._alt0 = lat, lon, alt
        self._coslat0 = math.cos(math.radians(lat))
        #: Message id -> the method that sends it now (streams and MAV_CMD_REQUEST_MESSAGE).
        self.senders: dict[int, Callable[[], None]] = {
            _M.MAVLINK_MSG_ID_HEARTBEAT: self.send_heartbeat,
            _M.MAVLINK_MSG_ID_SYS_STATUS: self._send_sys_status,
            _M.MAVLINK_MSG_ID_ATTITUDE: self._send_attitude,
            _M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: self._send_attitude_quaternion,
            _M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: self._send_local_position,
            _M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: self._send_global_position,
            _M.MAVLINK_MSG_ID_GPS_RAW_INT: self._send_gps_raw,
            _M.MAVLINK_MSG_ID_HOME_POSITION: self.send_home,
            _M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: self._send_extended_sys_state,
            _M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED: self._send_position_target,
            _M.MAVLINK_MSG_ID_VFR_HUD: self._send_vfr_hud,
            _M.MAVLINK_MSG_ID_AUTOPILOT_VERSION: self.send_autopilot_version,
        }

    @property
    def time_boot_ms(self) -> int:
        """Simulated milliseconds since boot."""
        return int(self.sim.time_s * 1000.0) & 0xFFFFFFFF

    def send_due(self) -> bool:
        """Send every stream due at the simulated time; whether a LOCAL_POSITION_NED went out
        (what a companion steers by: ``--lockstep`` waits for its answer)."""
        t = self.sim.time_s
        nxt = math.inf
        position = False
        for msg_id, due in self._next_due_s.items():
            if t >= due:
                self.senders[msg_id]()
                position |= msg_id == _M.MAVLINK_MSG_ID_LOCAL_POSITION_NED
                interval = self._intervals_s[msg_id]
                due += interval
                if due <= t:  # behind (e.g. rate raised): skip, never burst
                    due = t + interval
                self._next_due_s[msg_id] = due
            nxt = min(nxt, self._next_due_s[msg_id])
        self.next_any_s = nxt
        return position

    def set_interval(self, msg_id: int, interval_us: float) -> bool:
        if msg_id not in self.senders or msg_id == _M.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            return False
        if interval_us < 0:
            self._intervals_s.pop(msg_id, None)
            self._next_due_s.pop(msg_id, None)
        else:
            if interval_us == 0:
                if msg_id not in DEFAULT_RATES_HZ:
                    return False
                interval_s = 1.0 / DEFAULT_RATES_HZ[msg_id]
            else:
                interval_s = max(interval_us * 1e-6, self.sim.dt_s)
            self._intervals_s[msg_id] = interval_s
            self._next_due_s[msg_id] = self.sim.time_s
        self.next_any_s = min(self._next_due_s.values(), default=math.inf)
        return True

    def flush_statustexts(self) -> None:
        for severity, text in self.sim.pop_statustexts():
            self.mav.statustext_send(severity, text.encode()[:50])

    def send_heartbeat(self) -> None:
        ap = self.sim.autopilot
        base = _M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | _M.MAV_MODE_FLAG_STABILIZE_ENABLED
        if ap.mode == Mode.GUIDED:
            base |= _M.MAV_MODE_FLAG_GUIDED_ENABLED
        if ap.armed:
            base |= _M.MAV_MODE_FLAG_SAFETY_ARMED
        status = _M.MAV_STATE_ACTIVE if ap.armed else _M.MAV_STATE_STANDBY
        self.mav.heartbeat_send(
            _M.MAV_TYPE_HEXAROTOR, _M.MAV_AUTOPILOT_ARDUPILOTMEGA, base, int(ap.mode), status
        )

    def _send_sys_status(self) -> None:
        sensors = (
            _M.MAV_SYS_STATUS_SENSOR_3D_GYRO
            | _M.MAV_SYS_STATUS_SENSOR_3D_ACCEL
            | _M.MAV_SYS_STATUS_SENSOR_3D_MAG
            | _M.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
            | _M.MAV_SYS_STATUS_SENSOR_GPS
            | _M.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
            | _M.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
            | _M.MAV_SYS_STATUS_SENSOR_YAW_POSITION
            | _M.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
            | _M.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
            | _M.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
            | _M.MAV_SYS_STATUS_AHRS
            | _M.MAV_SYS_STATUS_PREARM_CHECK
        )
        # 12S pack at 50.4 V; the current follows the collective thrust.
        current_ca = int(self.sim.autopilot.throttle_pct * 60.0)
        self.mav.sys_status_send(
            sensors, sensors, sensors, 200, 50400, current_ca, 100, 0, 0, 0, 0, 0, 0
        )

    def _send_attitude(self) -> None:
        st = self.sim.state
        roll, pitch, yaw = euler_from_quat(st.quat_wxyz)
        p, q, r = st.rate_frd_rad_s
        self.mav.attitude_send(self.time_boot_ms, roll, pitch, yaw, p, q, r)

    def _send_attitude_quaternion(self) -> None:
        st = self.sim.state
        w, x, y, z = st.quat_wxyz
        p, q, r = st.rate_frd_rad_s
        self.mav.attitude_quaternion_send(self.time_boot_ms, w, x, y, z, p, q, r)

    def _send_local_position(self) -> None:
        st = self.sim.state
        (n, e, d), (vn, ve, vd) = st.pos_ned_m, st.vel_ned_m_s
        self.mav.local_position_ned_send(self.time_boot_ms, n, e, d, vn, ve, vd)

    def _lat_lon_e7(self, north_m: float, east_m: float) -> tuple[int, int]:
        lat = self._lat0 + math.degrees(north_m / EARTH_RADIUS_M)
        lon = self._lon0 + math.degrees(east_m / (EARTH_RADIUS_M * self._coslat0))
        return round(lat * 1e7), round(lon * 1e7)

    def _send_global_position(self) -> None:
        st = self.sim.state
        (n, e, d), (vn, ve, vd) = st.pos_ned_m, st.vel_ned_m_s
        lat, lon = self._lat_lon_e7(n, e)
        yaw = euler_from_quat(st.quat_wxyz)[2]
        hdg = round(math.degrees(yaw) % 360.0 * 100.0) % 36000
        self.mav.global_position_int_send(
            self.time_boot_ms,
            lat,
            lon,
            round((self._alt0 - d) * 1000.0),
            round(-d * 1000.0),
            round(vn * 100.0),
            round(ve * 100.0),
            round(vd * 100.0),
            hdg,
        )

    def _send_gps_raw(self) -> None:
        st = self.sim.state
        (n, e, d), (vn, ve, _) = st.pos_ned_m, st.vel_ned_m_s
        lat, lon = self._lat_lon_e7(n, e)
        speed = math.hypot(vn, ve)
        cog = round(math.degrees(math.atan2(ve, vn)) % 360.0 * 100.0) % 36000 if speed > 0.1 else 0
        self.mav.gps_raw_int_send(
            int(self.sim.time_s * 1e6),
            _M.GPS_FIX_TYPE_3D_FIX,
            lat,
            lon,
            round((self._alt0 - d) * 1000.0),
            70,
            110,
            round(speed * 100.0),
            cog,
            16,
        )

    def send_home(self) -> None:
        n, e, d = self.sim.autopilot.home_ned_m
        lat, lon = self._lat_lon_e7(n, e)
        self.mav.home_position_send(
            lat,
            lon,
            round((self._alt0 - d) * 1000.0),
            n,
            e,
            d,
            [1.0, 0.0, 0.0, 0.0],
            0.0,
            0.0,
            0.0,
            int(self.sim.time_s * 1e6),
        )

    def _send_extended_sys_state(self) -> None:
        self.mav.extended_sys_state_send(
            _M.MAV_VTOL_STATE_UNDEFINED, int(self.sim.autopilot.landed_state)
        )

    def _send_position_target(self) -> None:
        pt = self.sim.autopilot.position_target()
        (x, y, z), (vx, vy, vz), (ax, ay, az) = pt.pos_ned_m, pt.vel_ned_m_s, pt.acc_ned_m_s2
        self.mav.position_target_local_ned_send(
            self.time_boot_ms,
            _M.MAV_FRAME_LOCAL_NED,
            pt.type_mask,
            x,
            y,
            z,
            vx,
            vy,
            vz,
            ax,
            ay,
            az,
            pt.yaw_rad,
            pt.yaw_rate_rad_s,
        )

    def _send_vfr_hud(self) -> None:
        st = self.sim.state
        (_, _, d), (vn, ve, vd) = st.pos_ned_m, st.vel_ned_m_s
        w = self.sim.wind.at(self.sim.time_s)
        air = math.hypot(vn - w[0], ve - w[1])
        hdg = round(math.degrees(euler_from_quat(st.quat_wxyz)[2])) % 360
        self.mav.vfr_hud_send(
            air,
            math.hypot(vn, ve),
            hdg,
            round(self.sim.autopilot.throttle_pct),
            self._alt0 - d,
            -vd,
        )

    def send_autopilot_version(self) -> None:
        caps = (
            _M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
            | _M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
            | _M.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
            | _M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
        )
        version = (4 << 24) | (5 << 16) | (0 << 8) | 255  # reports itself as Copter 4.5.0
        self.mav.autopilot_version_send(
            caps,
            version,
            0,
            0,
            0,
            [0] * 8,
            [0] * 8,
            [0] * 8,
            0,
            0,
            0x4650_4C49_5200 + self.sysid,
        )
