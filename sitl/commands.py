"""The messages the built-in SITL acts on, as ArduCopter does: commands, modes, setpoints,
parameters and SETUP_SIGNING.

COMMAND_LONG and COMMAND_INT are answered with a COMMAND_ACK (SET_MODE too, with the message id
in its command field, as ArduPilot does); malformed fields in a well-framed message change
nothing. Parameters are the few of :data:`PARAMS`, each a field of the autopilot's parameters,
of the wind, or of the walking motor's RC override (``sitl.wheels.RcOverrides``, its
``RC_OVERRIDE_TIME`` the wheels' deadman); out-of-range values are refused by answering with
the unchanged value.

The walk, as on ArduCopter set up by the FPLIR's parameter file: an RC_CHANNELS_OVERRIDE from
``MAV_GCS_SYSID`` (by default the SITL's own ``--sysid``, the service's in the shipped config)
of the channel whose ``SERVOn_FUNCTION`` passes it through (``SERVO9_FUNCTION`` 1), held for
``RC_OVERRIDE_TIME`` (``--walk-deadman-s``). MAV_CMD_DO_SET_ACTUATOR (PX4's way) is taken
too, held by the same deadman.
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any, ClassVar

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from sitl.autopilot import FORCE_MAGIC, Mode, decode_position_target
from sitl.dynamics import euler_from_quat
from sitl.links import COMP_ID
from sitl.sim import Simulation
from sitl.streams import Streams
from sitl.wheels import RcOverrides
from sitl.wind import Wind

_M = mavlink2

#: SET_ATTITUDE_TARGET type_mask bits (a set bit ignores): ArduCopter needs both fields.
THRUST_IGNORE = 0x40
ATTITUDE_IGNORE = 0x80
#: GUID_OPTIONS bit 3: SET_ATTITUDE_TARGET's thrust read as thrust, not as a climb rate.
GUID_OPTIONS_THRUST_AS_THRUST = 8
#: The messages that are a companion's setpoint (the lockstep waits for one of them).
SETPOINT_TYPES = frozenset({"SET_POSITION_TARGET_LOCAL_NED", "SET_ATTITUDE_TARGET"})


@dataclass(frozen=True)
class _Param:
    name: str
    field: str  # AutopilotParams field, "wind.N", "wind.gust", "rc.gcs_sysid", "rc.time", "servo.N"
    scale: float  # MAVLink value = SI value * scale
    low: float
    high: float
    integer: bool = False  # only whole values are taken (ArduPilot's integer parameters)


PARAMS: tuple[_Param, ...] = (
    _Param("ANGLE_MAX", "angle_max_rad", 18000.0 / math.pi, 1000.0, 8000.0),
    _Param("DISARM_DELAY", "disarm_delay_s", 1.0, 0.0, 127.0),
    _Param("GUID_OPTIONS", "guid_options", 1.0, 0.0, 65535.0, integer=True),
    _Param("GUID_TIMEOUT", "guid_timeout_s", 1.0, 0.1, 5.0),
    _Param("LAND_SPEED", "land_speed_m_s", 100.0, 30.0, 200.0),
    _Param("MAV_GCS_SYSID", "rc.gcs_sysid", 1.0, 1.0, 255.0, integer=True),
    # -1: an override never times out; 0: overrides ignored (ArduCopter's meanings).
    _Param("RC_OVERRIDE_TIME", "rc.time", 1.0, -1.0, 120.0),
    _Param("RTL_ALT", "rtl_alt_m", 100.0, 200.0, 300000.0),
    *(
        _Param(f"SERVO{n}_FUNCTION", f"servo.{n}", 1.0, -1.0, 200.0, integer=True)
        for n in range(9, 17)
    ),
    _Param("SIM_WIND_D", "wind.2", 1.0, -10.0, 10.0),
    _Param("SIM_WIND_E", "wind.1", 1.0, -30.0, 30.0),
    _Param("SIM_WIND_GUST", "wind.gust", 1.0, 0.0, 10.0),
    _Param("SIM_WIND_N", "wind.0", 1.0, -30.0, 30.0),
    _Param("WPNAV_ACCEL", "accel_xy_m_s2", 100.0, 50.0, 500.0),
    _Param("WPNAV_SPEED", "speed_xy_m_s", 100.0, 20.0, 2000.0),
    _Param("WPNAV_SPEED_DN", "speed_down_m_s", 100.0, 10.0, 500.0),
    _Param("WPNAV_SPEED_UP", "speed_up_m_s", 100.0, 10.0, 1000.0),
)
_PARAM_INDEX = {p.name: i for i, p in enumerate(PARAMS)}


class Commands:
    """What the vehicle does with each message it receives, and the answers it sends.

    Parameters
    ----------
    sim:
        The simulation the commands act on (at its next step).
    mav:
        The encoder the answers are sent with (to every link).
    sysid:
        The vehicle's system id: messages for another one are ignored.
    streams:
        The telemetry streams (MAV_CMD_SET_MESSAGE_INTERVAL, MAV_CMD_REQUEST_MESSAGE).
    use_signing_key:
        Called with SETUP_SIGNING's key (None: signing off) to sign and check with it.
    """

    def __init__(
        self,
        sim: Simulation,
        mav: mavlink2.MAVLink,
        sysid: int,
        streams: Streams,
        use_signing_key: Callable[[bytes | None], None],
    ) -> None:
        self.sim = sim
        self.mav = mav
        self.sysid = sysid
        self.streams = streams
        self._use_signing_key = use_signing_key
        #: The walking motor's RC override, MAV_GCS_SYSID the vehicle's own sysid until set.
        self.rc = RcOverrides(gcs_sysid=sysid)

    def _for_us(self, target_system: int, target_component: int | None = None) -> bool:
        if target_system not in (0, self.sysid):
            return False
        return target_component is None or target_component in (0, COMP_ID)

    def handle(self, msg: Any) -> None:
        """Act on one received message; a kind with no handler here is ignored."""
        try:
            kind = msg.get_type()
        except Exception:
            return
        handler = self._handlers.get(kind)
        if handler is None:
            return
        # Malformed fields in a well-framed message: ignore it, change nothing.
        with contextlib.suppress(ValueError, TypeError, OverflowError, AttributeError):
            handler(self, msg)
        self.streams.flush_statustexts()

    def _on_command_long(self, msg: Any) -> None:
        if not self._for_us(msg.target_system, msg.target_component):
            return
        params = (
            msg.param1,
            msg.param2,
            msg.param3,
            msg.param4,
            msg.param5,
            msg.param6,
            msg.param7,
        )
        self._command(msg, msg.command, params)

    def _on_command_int(self, msg: Any) -> None:
        if not self._for_us(msg.target_system, msg.target_component):
            return
        params = (msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x), float(msg.y), msg.z)
        self._command(msg, msg.command, params)

    def _ack(self, msg: Any, command: int, result: int) -> None:
        self.mav.command_ack_send(
            command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
        )

    def _command(self, msg: Any, command: int, p: tuple[float, ...]) -> None:
        ap = self.sim.autopilot
        now = self.sim.time_s
        ok, failed = _M.MAV_RESULT_ACCEPTED, _M.MAV_RESULT_FAILED
        result = _M.MAV_RESULT_UNSUPPORTED
        after: Callable[[], None] | None = None
        if command == _M.MAV_CMD_COMPONENT_ARM_DISARM:
            force = p[1] == FORCE_MAGIC
            if p[0] == 1.0:
                result = ok if ap.arm(now, force=force).accepted else failed
            elif p[0] == 0.0:
                result = ok if ap.disarm(now, force=force).accepted else failed
            else:
                result = _M.MAV_RESULT_DENIED
        elif command == _M.MAV_CMD_DO_SET_MODE:
            if int(p[0]) & _M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED and math.isfinite(p[1]):
                result = ok if ap.set_mode(int(p[1]), now).accepted else failed
            else:
                result = failed
        elif command == _M.MAV_CMD_NAV_TAKEOFF:
            result = ok if ap.takeoff(p[6], now).accepted else failed
        elif command == _M.MAV_CMD_DO_SET_HOME:
            # Home where the vehicle is, and kept there when it arms (ArduCopter's lock); a
            # home given by its coordinates is not modelled.
            if p[0] == 1.0:
                ap.set_home_here()
                result, after = ok, self.streams.send_home
            else:
                result = _M.MAV_RESULT_UNSUPPORTED
        elif command == _M.MAV_CMD_NAV_LAND:
            result = ok if ap.land(now).accepted else failed
        elif command == _M.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            result = ok if ap.set_mode(Mode.RTL, now).accepted else failed
        elif command == _M.MAV_CMD_SET_MESSAGE_INTERVAL:
            if math.isfinite(p[0]) and math.isfinite(p[1]):
                result = ok if self.streams.set_interval(int(p[0]), p[1]) else failed
            else:
                result = failed
        elif command == _M.MAV_CMD_REQUEST_MESSAGE:
            msg_id = int(p[0]) if math.isfinite(p[0]) else -1
            sender = self.streams.senders.get(msg_id)
            result = ok if sender is not None else failed
            after = sender
        elif command == _M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            result, after = ok, self.streams.send_autopilot_version
        elif command == _M.MAV_CMD_GET_HOME_POSITION:
            result, after = ok, self.streams.send_home
        elif command == _M.MAV_CMD_DO_SET_ACTUATOR:
            # The walking wheels: param1 in [-1, 1] of the line's max walking speed (0 brakes),
            # positive toward increasing arc length of the conductor; held only while it is
            # refreshed (the motor controller's deadman, sitl.wheels; docs/sitl.md).
            if self.sim.config.line is not None and math.isfinite(p[0]) and abs(p[0]) <= 1.0:
                self.sim.command_walk(p[0])
                result = ok
            else:
                result = _M.MAV_RESULT_DENIED
        self._ack(msg, command, result)
        self.streams.flush_statustexts()
        if after is not None:
            after()

    def _on_set_mode(self, msg: Any) -> None:
        if not self._for_us(msg.target_system):
            return
        ap = self.sim.autopilot
        if msg.base_mode & _M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            accepted = ap.set_mode(msg.custom_mode, self.sim.time_s).accepted
        else:
            accepted = False
        # ArduPilot acknowledges SET_MODE with the message id in the command field.
        res = _M.MAV_RESULT_ACCEPTED if accepted else _M.MAV_RESULT_FAILED
        self._ack(msg, _M.MAVLINK_MSG_ID_SET_MODE, res)

    def _on_rc_channels_override(self, msg: Any) -> None:
        if not self._for_us(msg.target_system, msg.target_component):
            return
        channels = [getattr(msg, f"chan{i}_raw") for i in range(1, 19)]
        cmd = self.rc.wheel_command(msg.get_srcSystem(), channels)
        if cmd is not None and self.sim.config.line is not None:
            self.sim.command_walk(cmd)

    def _on_set_position_target(self, msg: Any) -> None:
        if not self._for_us(msg.target_system, msg.target_component):
            return
        target = decode_position_target(
            msg.coordinate_frame,
            msg.type_mask,
            (msg.x, msg.y, msg.z),
            (msg.vx, msg.vy, msg.vz),
            (msg.afx, msg.afy, msg.afz),
            msg.yaw,
            msg.yaw_rate,
            self.sim.state,
        )
        self.sim.autopilot.set_position_target(target, self.sim.time_s)

    def _on_set_attitude_target(self, msg: Any) -> None:
        """ArduCopter GUIDED's reading: the quaternion's attitude, the thrust as a climb rate
        (0.5 holds, 1 is WPNAV_SPEED_UP, 0 WPNAV_SPEED_DN); refused (as ArduCopter does)
        without both the attitude and the thrust."""
        if not self._for_us(msg.target_system, msg.target_component):
            return
        if msg.type_mask & (ATTITUDE_IGNORE | THRUST_IGNORE):
            return
        q = tuple(float(x) for x in msg.q)
        n = math.sqrt(sum(x * x for x in q))
        if not (math.isfinite(n) and n > 0.5 and math.isfinite(msg.thrust)):
            return
        w, x, y, z = (a / n for a in q)
        roll, pitch, yaw = euler_from_quat((w, x, y, z))
        prm = self.sim.autopilot.params
        if int(prm.guid_options) & GUID_OPTIONS_THRUST_AS_THRUST:
            share = min(max(float(msg.thrust), -1.0), 1.0)
            self.sim.autopilot.set_attitude_target(
                roll, pitch, yaw, 0.0, self.sim.time_s, thrust_share=share
            )
            return
        t = min(max(float(msg.thrust), 0.0), 1.0)
        climb = (t - 0.5) * 2.0 * (prm.speed_up_m_s if t >= 0.5 else prm.speed_down_m_s)
        self.sim.autopilot.set_attitude_target(roll, pitch, yaw, climb, self.sim.time_s)

    # parameters --------------------------------------------------------

    def _param_value(self, index: int) -> float:
        prm = PARAMS[index]
        wind = self.sim.wind
        if prm.field == "rc.gcs_sysid":
            si = float(self.rc.gcs_sysid)
        elif prm.field == "rc.time":
            deadman_s = self.sim.wheels.deadman_s
            si = 0.0 if not self.rc.enabled else -1.0 if math.isinf(deadman_s) else deadman_s
        elif prm.field.startswith("servo."):
            si = float(self.rc.functions[int(prm.field[6:])])
        elif prm.field == "wind.gust":
            si = wind.gust_std_m_s
        elif prm.field.startswith("wind."):
            si = wind.steady_ned_m_s[int(prm.field[-1])]
        else:
            si = float(getattr(self.sim.autopilot.params, prm.field))
        return si * prm.scale

    def _send_param(self, index: int) -> None:
        self.mav.param_value_send(
            PARAMS[index].name.encode(),
            self._param_value(index),
            _M.MAV_PARAM_TYPE_REAL32,
            len(PARAMS),
            index,
        )

    def _on_param_request_list(self, msg: Any) -> None:
        if self._for_us(msg.target_system, msg.target_component):
            for i in range(len(PARAMS)):
                self._send_param(i)

    @staticmethod
    def _param_name(raw: Any) -> str:
        if isinstance(raw, bytes):
            raw = raw.decode("ascii", "replace")
        return str(raw).split("\x00", 1)[0]

    def _on_param_request_read(self, msg: Any) -> None:
        if not self._for_us(msg.target_system, msg.target_component):
            return
        if msg.param_index >= 0:
            index = msg.param_index if msg.param_index < len(PARAMS) else None
        else:
            index = _PARAM_INDEX.get(self._param_name(msg.param_id))
        if index is not None:
            self._send_param(index)

    def _on_param_set(self, msg: Any) -> None:
        if not self._for_us(msg.target_system, msg.target_component):
            return
        index = _PARAM_INDEX.get(self._param_name(msg.param_id))
        if index is None:
            return  # unknown names are ignored, as ArduPilot does
        prm = PARAMS[index]
        value = float(msg.param_value)
        if (
            math.isfinite(value)
            and prm.low <= value <= prm.high
            and (value == round(value) or not prm.integer)
            and not (prm.field == "rc.time" and -1.0 < value < 0.0)
        ):
            si = value / prm.scale
            if prm.field.startswith(("rc.", "servo.")):
                self._set_rc(prm.field, si)
            elif prm.field.startswith("wind."):
                w = self.sim.wind
                steady = list(w.steady_ned_m_s)
                gust = w.gust_std_m_s
                if prm.field == "wind.gust":
                    gust = si
                else:
                    steady[int(prm.field[-1])] = si
                self.sim.wind = Wind((steady[0], steady[1], steady[2]), gust, w.seed)
            else:
                self.sim.autopilot.set_params(replace(self.sim.autopilot.params, **{prm.field: si}))
        # Out-of-range values are refused by answering with the unchanged value.
        self._send_param(index)

    def _set_rc(self, field: str, value: float) -> None:
        """A parameter of the walking motor's RC override (already in range)."""
        rc = self.rc
        if field == "rc.gcs_sysid":
            rc.gcs_sysid = round(value)
        elif field == "rc.time":
            # The wheels' deadman is ArduCopter's override timeout: -1 never, 0 no overrides.
            rc.enabled = value != 0.0
            if value != 0.0:
                self.sim.wheels.deadman_s = math.inf if value < 0.0 else value
        else:
            rc.functions[int(field[6:])] = round(value)

    def _on_setup_signing(self, msg: Any) -> None:
        """ArduCopter's handling: refused while armed; all zeros turn signing off."""
        if not self._for_us(msg.target_system, msg.target_component):
            return
        if self.sim.autopilot.armed:
            self.mav.statustext_send(
                _M.MAV_SEVERITY_WARNING, b"ERROR: Won't setup signing when armed"
            )
            return
        key = bytes(msg.secret_key)
        if len(key) != 32:
            return
        if not any(key) and msg.initial_timestamp == 0:
            self._use_signing_key(None)
        else:
            self._use_signing_key(key)
            self.mav.signing.timestamp = msg.initial_timestamp

    _handlers: ClassVar[dict[str, Callable[[Commands, Any], None]]] = {
        "COMMAND_LONG": _on_command_long,
        "COMMAND_INT": _on_command_int,
        "SET_MODE": _on_set_mode,
        "SET_POSITION_TARGET_LOCAL_NED": _on_set_position_target,
        "SET_ATTITUDE_TARGET": _on_set_attitude_target,
        "RC_CHANNELS_OVERRIDE": _on_rc_channels_override,
        "PARAM_REQUEST_LIST": _on_param_request_list,
        "PARAM_REQUEST_READ": _on_param_request_read,
        "PARAM_SET": _on_param_set,
        "SETUP_SIGNING": _on_setup_signing,
    }
