"""ArduCopter's EKF origin put where the physics' origin is, so its local frame is ours.

ArduCopter's LOCAL_POSITION_NED is measured from its EKF origin, which it sets by itself at
its first good GPS fix: where the vehicle stands at boot. The built-in SITL's local frame is
fixed (``--start`` is a point in it), and so is every conductor file's (``frame =
"local_ned"``: metres from the autopilot's local origin). So before its GPS is used,
``fplir-sitl --autopilot ardupilot`` sends ArduCopter SET_GPS_GLOBAL_ORIGIN with the
physics' origin (``--home``), again every ``RESEND_S`` until ArduCopter's GPS_GLOBAL_ORIGIN
reports it: a robot started at ``--start 10,16,0`` then reads (10, 16, 0) in its own
LOCAL_POSITION_NED, as on the built-in SITL. ArduCopter takes the message only while it has
no origin; one that reports another origin set it by itself first, and the start fails with
that said (on a robot, the same message before the GPS fix makes a surveyed conductor file's
origin the EKF's: docs/deploy.md).
"""

from __future__ import annotations

import queue
import time

from fplir_companion.errors import LinkError
from fplir_companion.mavlink._dialect import mavlink2
from fplir_companion.sim.ardupilot_bridges import GCS, UdpBridge

#: MAVLink message ids.
GPS_GLOBAL_ORIGIN_ID = 49
#: How often SET_GPS_GLOBAL_ORIGIN goes out until it is reported (s of wall time).
RESEND_S = 0.2
#: The sender: a ground station's identity on ArduCopter's SERIAL0.
_SENDER = (255, 190)


def origin_frame(target_sysid: int, lat_deg: float, lon_deg: float, alt_m: float) -> bytes:
    """SET_GPS_GLOBAL_ORIGIN (MAVLink 2) for ``target_sysid``: degE7, degE7, mm AMSL."""
    mav = mavlink2.MAVLink(None, srcSystem=_SENDER[0], srcComponent=_SENDER[1])
    msg = mav.set_gps_global_origin_encode(
        target_sysid, round(lat_deg * 1e7), round(lon_deg * 1e7), round(alt_m * 1000.0), 0
    )
    return bytes(msg.pack(mav))


def _reported(frame: bytes) -> tuple[int, int, int] | None:
    parser = mavlink2.MAVLink(None)
    parser.robust_parsing = True
    try:
        msgs = parser.parse_buffer(frame) or []
    except mavlink2.MAVError:
        return None
    for m in msgs:
        if m.get_type() == "GPS_GLOBAL_ORIGIN":
            return (int(m.latitude), int(m.longitude), int(m.altitude))
    return None


def set_ekf_origin(
    bridge: UdpBridge,
    sysid: int,
    lat_deg: float,
    lon_deg: float,
    alt_m: float,
    timeout_s: float,
) -> None:
    """Set ArduCopter's EKF origin through the bridge's ground-station port (module doc).

    Raises
    ------
    LinkError
        ArduCopter reported another origin (it had set its own), or none within
        ``timeout_s`` of wall time.
    """
    want = (round(lat_deg * 1e7), round(lon_deg * 1e7))
    frame = origin_frame(sysid, lat_deg, lon_deg, alt_m)
    reports = bridge.watch(GCS, GPS_GLOBAL_ORIGIN_ID)
    try:
        deadline = time.monotonic() + timeout_s
        while True:
            bridge.send_to_autopilot(GCS, frame)
            wait_until = min(deadline, time.monotonic() + RESEND_S)
            while (left := wait_until - time.monotonic()) > 0.0:
                try:
                    got = _reported(reports.get(timeout=left))
                except queue.Empty:
                    break
                if got is None:
                    continue
                if abs(got[0] - want[0]) <= 1 and abs(got[1] - want[1]) <= 1:
                    return
                raise LinkError(
                    f"ArduCopter set its EKF origin at {got[0] / 1e7:.7f}, {got[1] / 1e7:.7f} "
                    f"by itself, not at --home {lat_deg:.7f}, {lon_deg:.7f}"
                )
            if time.monotonic() >= deadline:
                raise LinkError(
                    f"ArduCopter reported no EKF origin within {timeout_s:g} s of "
                    "SET_GPS_GLOBAL_ORIGIN"
                )
    finally:
        bridge.unwatch(GCS, GPS_GLOBAL_ORIGIN_ID)
