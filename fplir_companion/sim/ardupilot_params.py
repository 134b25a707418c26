"""ArduCopter parameters we set at start: the extra ``.parm`` file, MAV_SYSID, the wind.

Everything here is pure: names and values in, text or a parameter dict out; the process
(``ardupilot_process``) writes the file into ArduCopter's working directory.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping

from fplir_companion.errors import ConfigError

#: ArduCopter's MAVLink system id parameter (SYSID_THISMAV before ArduPilot 4.7).
SYSID_PARAM = "MAV_SYSID"

_PARAM_NAME_RE = re.compile(r"^[A-Z][A-Z0-9_]{0,15}$")


def parm_text(params: Mapping[str, float]) -> str:
    """``params`` as the text of a ``.parm`` file; ConfigError on a bad name or value."""
    lines = []
    for name, value in params.items():
        if not isinstance(name, str) or not _PARAM_NAME_RE.match(name):
            raise ConfigError("extra_params", str(name), "not an ArduPilot parameter name")
        try:
            v = float(value)
        except (TypeError, ValueError):
            raise ConfigError("extra_params", name, f"must be a number, got {value!r}") from None
        if not math.isfinite(v):
            raise ConfigError("extra_params", name, f"must be finite, got {value!r}")
        lines.append(f"{name} {v:.10g}\n")
    return "".join(lines)


#: SIM_WIND_TC (s): how fast ArduCopter's simulated wind follows its parameters. The wind is
#: set at boot and ArduCopter holds it at zero for its first 5 s; with 1 s it is at full
#: strength a few seconds later, long before the EKF lets the vehicle arm (about 40 s).
SIM_WIND_TC_S = 1.0
#: SIM_WIND_T = 1: the same wind at every height. ArduPilot's default (0, a square law up to
#: SIM_WIND_T_ALT = 60 m) would give a 3 m high flight only 22 % of the wind asked for.
SIM_WIND_UNIFORM = 1.0


def ardupilot_wind_params(
    wind_ned_m_s: tuple[float, float, float], gust_m_s: float
) -> dict[str, float]:
    """ArduCopter's own physics (``--model hexa``) in the air of ``wind_ned_m_s`` (the air's
    velocity, NED m/s) and ``gust_m_s``: its SIM_WIND_* parameters; none for calm air.

    ArduPilot's SITL (``SIM_Aircraft::update_wind``) moves the air at
    ``-SPD · (cos DIR cos DIR_Z, sin DIR cos DIR_Z, sin DIR_Z)``: SIM_WIND_DIR is where the wind
    comes *from* (deg, clockwise from north), SIM_WIND_DIR_Z its vertical angle (90: an
    updraft). So SPD = |w|, DIR = atan2(-w_E, -w_N), DIR_Z = asin(-w_D / |w|). SIM_WIND_TURB is
    ArduPilot's turbulence: white noise through a first-order filter at its physics rate
    (standard deviation about SIM_WIND_TURB on each axis, a time constant of a few tens of
    milliseconds, a fresh horizontal direction each step), not our Dryden spectrum: the same
    intensity, not the same gusts. SIM_WIND_TC and SIM_WIND_T as above.
    """
    n, e, d = wind_ned_m_s
    speed = math.sqrt(n * n + e * e + d * d)
    if speed == 0.0 and gust_m_s == 0.0:
        return {}
    direction = math.degrees(math.atan2(-e, -n)) % 360.0 if math.hypot(n, e) > 0.0 else 0.0
    dir_z = math.degrees(math.asin(max(-1.0, min(1.0, -d / speed)))) if speed > 0.0 else 0.0
    return {
        "SIM_WIND_SPD": speed,
        "SIM_WIND_DIR": direction,
        "SIM_WIND_DIR_Z": dir_z,
        "SIM_WIND_TURB": gust_m_s,
        "SIM_WIND_TC": SIM_WIND_TC_S,
        "SIM_WIND_T": SIM_WIND_UNIFORM,
    }


def with_sysid(params: Mapping[str, float], sysid: int) -> dict[str, float]:
    """``params`` with MAV_SYSID = ``sysid`` (left out for the default 1 when unset);
    ConfigError when ``sysid`` is not 1-255 or ``params`` set another one."""
    if not 1 <= sysid <= 255:
        raise ConfigError("sysid", "", f"must be 1..255, got {sysid}")
    out = dict(params)
    given = out.get(SYSID_PARAM)
    if isinstance(given, int | float) and given != sysid:
        raise ConfigError("extra_params", SYSID_PARAM, f"is {given:g}, but sysid is {sysid}")
    if sysid != 1:
        out[SYSID_PARAM] = float(sysid)
    return out


def ardupilot_run_params(rate_hz: float, sysid: int = 1) -> dict[str, float]:
    """SITL-run parameters for ArduCopter: physics at ``rate_hz``, its main loop at half that,
    MAVLink system id ``sysid`` (MAV_SYSID; SYSID_THISMAV before ArduPilot 4.7), so that
    ``--sysid`` means what it means for the built-in autopilot, and the same sysid as the one
    whose RC overrides it takes (MAV_GCS_SYSID: the companion's, which is the vehicle's own).

    ArduCopter refuses to arm unless its gyro rate (the JSON frame rate) is at least 1.8 × its
    loop rate, so ``--rate-hz 400`` (the physics step of the built-in SITL) runs its loop at
    200 Hz and ``--rate-hz 800`` at its usual 400 Hz. Its logs are off: the working directory
    is deleted at the end anyway, and writing them costs speed.
    """
    return {
        "SIM_RATE_HZ": rate_hz,
        "SCHED_LOOP_RATE": float(round(rate_hz / 2.0)),
        "LOG_BACKEND_TYPE": 0.0,
        "MAV_SYSID": float(sysid),
        "MAV_GCS_SYSID": float(sysid),
    }
