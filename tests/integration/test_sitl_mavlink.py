"""pymavlink integration tests against the real ``fplir-sitl`` process over loopback."""

from __future__ import annotations

import math
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
from pymavlink import mavutil

from tests.integration.sitl_helpers import SitlHandle, sitl_command, start_sitl

pytestmark = pytest.mark.integration
M = mavutil.mavlink
GUIDED, LOITER, LAND, BRAKE, RTL = 4, 5, 9, 17, 6


@pytest.fixture
def sitl(tmp_path: Path) -> Iterator[SitlHandle]:
    h = start_sitl(tmp_path, speedup=10.0)
    yield h
    assert h.stop() == 0


def connect(h: SitlHandle, source_system: int = 255) -> Any:
    conn = mavutil.mavlink_connection(h.tcp_url, source_system=source_system, source_component=190)
    assert conn.wait_heartbeat(timeout=5) is not None
    return conn


@pytest.fixture
def gcs(sitl: SitlHandle) -> Iterator[Any]:
    conn = connect(sitl)
    yield conn
    conn.close()


def wait_msg(
    conn: Any,
    kind: str | list[str],
    pred: Callable[[Any], bool] = lambda m: True,
    timeout_s: float = 10.0,
) -> Any:
    """First message of ``kind`` satisfying ``pred`` within ``timeout_s`` of wall time."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        m = conn.recv_match(type=kind, blocking=True, timeout=0.2)
        if m is not None and pred(m):
            return m
    raise AssertionError(f"no {kind} matching within {timeout_s} s")


def command(conn: Any, cmd: int, *params: float, timeout_s: float = 5.0) -> int:
    p = [*params, *([0.0] * (7 - len(params)))]
    conn.mav.command_long_send(1, 1, cmd, 0, *p)
    return int(wait_msg(conn, "COMMAND_ACK", lambda m: m.command == cmd, timeout_s).result)


def local(conn: Any) -> Any:
    return wait_msg(conn, "LOCAL_POSITION_NED")


def set_target(
    conn: Any,
    frame: int,
    mask: int,
    pos: tuple[float, float, float] = (0, 0, 0),
    vel: tuple[float, float, float] = (0, 0, 0),
    acc: tuple[float, float, float] = (0, 0, 0),
    yaw: float = 0.0,
    yaw_rate: float = 0.0,
) -> None:
    conn.mav.set_position_target_local_ned_send(
        0, 1, 1, frame, mask, *pos, *vel, *acc, yaw, yaw_rate
    )


def sim_wait(conn: Any, seconds: float, every: Callable[[], None] | None = None) -> Any:
    """Wait ``seconds`` of simulated time (by time_boot_ms), calling ``every`` at 10 Hz."""
    start = local(conn).time_boot_ms
    last = -1e9
    deadline = time.monotonic() + seconds + 20.0
    while time.monotonic() < deadline:
        m = local(conn)
        if every is not None and m.time_boot_ms - last >= 100:
            every()
            last = m.time_boot_ms
        if m.time_boot_ms - start >= seconds * 1000:
            return m
    raise AssertionError("simulated time did not advance")


def take_off(conn: Any, alt_m: float = 3.0) -> None:
    assert command(conn, M.MAV_CMD_DO_SET_MODE, 1, GUIDED) == M.MAV_RESULT_ACCEPTED
    assert command(conn, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    assert command(conn, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, alt_m) == M.MAV_RESULT_ACCEPTED
    wait_msg(
        conn,
        "EXTENDED_SYS_STATE",
        lambda m: m.landed_state == M.MAV_LANDED_STATE_IN_AIR,
        timeout_s=15,
    )


VEL_MASK = 0x0DC7  # ignore position, acceleration, yaw, yaw rate
VEL_YAW_MASK = 0x09C7
POS_MASK = 0x0DF8
POSVEL_MASK = 0x0DC0
ACC_MASK = 0x0C3F


def test_heartbeat_identity_and_stream_rates(gcs: Any) -> None:
    hb = wait_msg(gcs, "HEARTBEAT")
    assert (hb.type, hb.autopilot, hb.custom_mode) == (
        M.MAV_TYPE_HEXAROTOR,
        M.MAV_AUTOPILOT_ARDUPILOTMEGA,
        0,
    )
    assert hb.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    assert (hb.get_srcSystem(), hb.get_srcComponent()) == (1, 1)
    counts = {"LOCAL_POSITION_NED": 0, "ATTITUDE": 0}
    t0 = local(gcs).time_boot_ms
    while True:
        m = wait_msg(gcs, ["LOCAL_POSITION_NED", "ATTITUDE"])
        if m.time_boot_ms - t0 >= 2000:
            break
        counts[m.get_type()] += 1
    assert counts["LOCAL_POSITION_NED"] >= 19
    assert counts["ATTITUDE"] >= 19
    for kind in (
        "SYS_STATUS",
        "ATTITUDE_QUATERNION",
        "GLOBAL_POSITION_INT",
        "GPS_RAW_INT",
        "HOME_POSITION",
        "EXTENDED_SYS_STATE",
        "POSITION_TARGET_LOCAL_NED",
        "VFR_HUD",
    ):
        wait_msg(gcs, kind, timeout_s=5)
    gp = wait_msg(gcs, "GLOBAL_POSITION_INT")
    assert gp.lat == round(-35.363261e7)
    assert gp.relative_alt == 0


def test_set_message_interval_changes_and_disables_streams(gcs: Any) -> None:
    lpn = M.MAVLINK_MSG_ID_LOCAL_POSITION_NED
    assert command(gcs, M.MAV_CMD_SET_MESSAGE_INTERVAL, lpn, 20000) == M.MAV_RESULT_ACCEPTED
    wait_msg(gcs, "LOCAL_POSITION_NED")
    stamps = [local(gcs).time_boot_ms for _ in range(60)]
    rate_hz = 1000.0 * (len(stamps) - 1) / (stamps[-1] - stamps[0])
    assert rate_hz == pytest.approx(50.0, rel=0.1)
    assert command(gcs, M.MAV_CMD_SET_MESSAGE_INTERVAL, lpn, -1) == M.MAV_RESULT_ACCEPTED
    t_off = wait_msg(gcs, "ATTITUDE").time_boot_ms
    late = 0
    while (m := wait_msg(gcs, ["ATTITUDE", "LOCAL_POSITION_NED"])).time_boot_ms < t_off + 1500:
        late += m.get_type() == "LOCAL_POSITION_NED" and m.time_boot_ms > t_off
    assert late == 0, "LOCAL_POSITION_NED still streamed after disabling"
    assert command(gcs, M.MAV_CMD_SET_MESSAGE_INTERVAL, 424242, 1000) == M.MAV_RESULT_FAILED


def test_request_message_autopilot_version_and_home(gcs: Any) -> None:
    assert command(gcs, M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION) == 0
    av = wait_msg(gcs, "AUTOPILOT_VERSION")
    assert av.capabilities & M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    assert av.flight_sw_version >> 24 == 4
    assert command(gcs, M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_HOME_POSITION) == 0
    home = wait_msg(gcs, "HOME_POSITION")
    assert (home.latitude, home.longitude, home.altitude) == (
        round(-35.363261e7),
        round(149.165230e7),
        584000,
    )
    assert command(gcs, M.MAV_CMD_DO_FLIGHTTERMINATION, 1) == M.MAV_RESULT_UNSUPPORTED
    assert command(gcs, 31000) == M.MAV_RESULT_UNSUPPORTED


def test_arming_refusals_and_modes(gcs: Any) -> None:
    for mode in (LAND, RTL, BRAKE):
        assert command(gcs, M.MAV_CMD_DO_SET_MODE, 1, mode) == M.MAV_RESULT_ACCEPTED
        assert command(gcs, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_FAILED
        txt = wait_msg(gcs, "STATUSTEXT", lambda m: "not armable" in m.text)
        assert txt.severity == M.MAV_SEVERITY_WARNING
    assert command(gcs, M.MAV_CMD_DO_SET_MODE, 1, 3) == M.MAV_RESULT_FAILED  # no AUTO here
    assert command(gcs, M.MAV_CMD_DO_SET_MODE, 0, GUIDED) == M.MAV_RESULT_FAILED  # no custom flag
    gcs.mav.set_mode_send(1, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, LOITER)
    ack = wait_msg(gcs, "COMMAND_ACK", lambda m: m.command == M.MAVLINK_MSG_ID_SET_MODE)
    assert ack.result == M.MAV_RESULT_ACCEPTED
    wait_msg(gcs, "HEARTBEAT", lambda m: m.custom_mode == LOITER)
    gcs.mav.command_int_send(1, 1, 0, M.MAV_CMD_DO_SET_MODE, 0, 0, 1, GUIDED, 0, 0, 0, 0, 0)
    ack = wait_msg(gcs, "COMMAND_ACK", lambda m: m.command == M.MAV_CMD_DO_SET_MODE)
    assert ack.result == M.MAV_RESULT_ACCEPTED
    assert command(gcs, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 3) == M.MAV_RESULT_FAILED
    assert command(gcs, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    hb = wait_msg(gcs, "HEARTBEAT", lambda m: m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
    assert hb.custom_mode == GUIDED
    assert command(gcs, M.MAV_CMD_COMPONENT_ARM_DISARM, 0) == M.MAV_RESULT_ACCEPTED
    wait_msg(gcs, "HEARTBEAT", lambda m: not m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)


def test_guided_submodes_frames_timeout_and_land(gcs: Any) -> None:
    take_off(gcs)
    m = local(gcs)
    assert m.z == pytest.approx(-3.0, abs=0.15)
    # Disarming in flight is refused unless forced.
    assert command(gcs, M.MAV_CMD_COMPONENT_ARM_DISARM, 0) == M.MAV_RESULT_FAILED

    # Velocity, LOCAL_NED, streamed: reaches 1 m/s north.
    m = sim_wait(gcs, 4.0, lambda: set_target(gcs, 1, VEL_YAW_MASK, vel=(1.0, 0.0, 0.0)))
    assert (m.vx, m.vy) == (pytest.approx(1.0, abs=0.05), pytest.approx(0.0, abs=0.05))
    # GUID_TIMEOUT: stop streaming; within 3 s it keeps going, then brakes to a hover.
    m = sim_wait(gcs, 2.5)
    assert m.vx == pytest.approx(1.0, abs=0.05)
    m = sim_wait(gcs, 5.0)
    assert math.hypot(m.vx, m.vy) < 0.05
    # Body frame (8) velocity while facing east: forward is east.
    sim_wait(
        gcs,
        5.0,
        lambda: set_target(gcs, 1, POS_MASK & ~0x400, pos=(m.x, m.y, -3.0), yaw=math.pi / 2),
    )
    m = sim_wait(gcs, 3.0, lambda: set_target(gcs, 8, VEL_MASK, vel=(1.0, 0.0, 0.0)))
    assert (m.vx, m.vy) == (pytest.approx(0.0, abs=0.06), pytest.approx(1.0, abs=0.06))
    # Position, LOCAL_NED.
    set_target(gcs, 1, POS_MASK, pos=(2.0, 1.0, -4.0))
    m = sim_wait(gcs, 12.0)
    assert (m.x, m.y, m.z) == (
        pytest.approx(2.0, abs=0.05),
        pytest.approx(1.0, abs=0.05),
        pytest.approx(-4.0, abs=0.05),
    )
    # Position offset (7): one metre further north from here.
    set_target(gcs, 7, POS_MASK, pos=(1.0, 0.0, 0.0))
    m = sim_wait(gcs, 8.0)
    assert (m.x, m.y) == (pytest.approx(3.0, abs=0.05), pytest.approx(1.0, abs=0.05))
    # Body offset (9) position: 1 m forward along the current heading, yaw kept (relative 0).
    yaw = wait_msg(gcs, "ATTITUDE").yaw
    set_target(gcs, 9, POS_MASK & ~0x400, pos=(1.0, 0.0, 0.0), yaw=0.0)
    m = sim_wait(gcs, 8.0)
    expect = (3.0 + math.cos(yaw), 1.0 + math.sin(yaw))
    assert (m.x, m.y) == (pytest.approx(expect[0], abs=0.06), pytest.approx(expect[1], abs=0.06))
    assert wait_msg(gcs, "ATTITUDE").yaw == pytest.approx(yaw, abs=0.02)
    # Position + velocity feed-forward: a target moving south at 0.5 m/s.
    t_start = local(gcs).time_boot_ms / 1000.0

    def posvel() -> None:
        t = local(gcs).time_boot_ms / 1000.0 - t_start
        set_target(gcs, 1, POSVEL_MASK, pos=(m.x - 0.5 * t, m.y, -4.0), vel=(-0.5, 0.0, 0.0))

    m = sim_wait(gcs, 6.0, posvel)
    assert m.vx == pytest.approx(-0.5, abs=0.05)
    # Acceleration target.
    sim_wait(gcs, 4.0, lambda: set_target(gcs, 1, VEL_MASK))
    m = sim_wait(gcs, 1.0, lambda: set_target(gcs, 1, ACC_MASK, acc=(0.0, 0.8, 0.0)))
    assert m.vy > 0.5
    # NaN velocity means stop (ArduCopter's ModeGuided::init(true)). Stopped while
    # accelerating, the acceleration being flown goes into the velocity integrator and is
    # unwound from there, so the vehicle overshoots the stop and comes back (~0.3 m), as
    # ArduCopter's own SITL does: still at rest only after about 6 s.
    set_target(gcs, 1, VEL_MASK, vel=(math.nan, 0.0, 0.0))
    m = sim_wait(gcs, 7.0)
    assert math.hypot(m.vx, m.vy) < 0.05
    pt = wait_msg(gcs, "POSITION_TARGET_LOCAL_NED")
    assert pt.coordinate_frame == M.MAV_FRAME_LOCAL_NED
    # Land: LANDING, then ON_GROUND and disarmed.
    assert command(gcs, M.MAV_CMD_NAV_LAND) == M.MAV_RESULT_ACCEPTED
    wait_msg(gcs, "EXTENDED_SYS_STATE", lambda m: m.landed_state == M.MAV_LANDED_STATE_LANDING)
    wait_msg(
        gcs, "HEARTBEAT", lambda m: not m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED, timeout_s=20
    )
    es = wait_msg(gcs, "EXTENDED_SYS_STATE")
    assert es.landed_state == M.MAV_LANDED_STATE_ON_GROUND
    assert local(gcs).z == pytest.approx(0.0, abs=1e-6)


def test_setpoints_ignored_outside_guided(gcs: Any) -> None:
    take_off(gcs)
    assert command(gcs, M.MAV_CMD_DO_SET_MODE, 1, LOITER) == M.MAV_RESULT_ACCEPTED
    m = sim_wait(gcs, 3.0, lambda: set_target(gcs, 1, VEL_MASK, vel=(2.0, 0.0, 0.0)))
    assert math.hypot(m.vx, m.vy) < 0.05


def test_parameter_protocol(gcs: Any) -> None:
    gcs.mav.param_request_list_send(1, 1)
    names = set()
    first = wait_msg(gcs, "PARAM_VALUE")
    names.add(first.param_id)
    while len(names) < first.param_count:
        names.add(wait_msg(gcs, "PARAM_VALUE").param_id)
    assert {"GUID_TIMEOUT", "WPNAV_SPEED", "ANGLE_MAX", "SIM_WIND_N"} <= names
    gcs.mav.param_request_read_send(1, 1, b"GUID_TIMEOUT", -1)
    pv = wait_msg(gcs, "PARAM_VALUE", lambda m: m.param_id == "GUID_TIMEOUT")
    assert pv.param_value == pytest.approx(3.0)
    gcs.mav.param_set_send(1, 1, b"GUID_TIMEOUT", 1.0, M.MAV_PARAM_TYPE_REAL32)
    pv = wait_msg(gcs, "PARAM_VALUE", lambda m: m.param_id == "GUID_TIMEOUT")
    assert pv.param_value == pytest.approx(1.0)
    gcs.mav.param_set_send(1, 1, b"GUID_TIMEOUT", 99.0, M.MAV_PARAM_TYPE_REAL32)
    pv = wait_msg(gcs, "PARAM_VALUE", lambda m: m.param_id == "GUID_TIMEOUT")
    assert pv.param_value == pytest.approx(1.0)  # out of range: unchanged
    gcs.mav.param_set_send(1, 1, b"ANGLE_MAX", 2000.0, M.MAV_PARAM_TYPE_REAL32)
    pv = wait_msg(gcs, "PARAM_VALUE", lambda m: m.param_id == "ANGLE_MAX")
    assert pv.param_value == pytest.approx(2000.0, abs=0.01)
    # The shorter timeout now applies: the copter brakes 1 s after the last setpoint.
    take_off(gcs)
    sim_wait(gcs, 3.0, lambda: set_target(gcs, 1, VEL_MASK, vel=(1.0, 0.0, 0.0)))
    m = sim_wait(gcs, 2.5)  # with the default 3 s it would still fly at 1 m/s here
    assert math.hypot(m.vx, m.vy) < 0.3


def test_two_clients_and_garbage(sitl: SitlHandle) -> None:
    a, b = connect(sitl), connect(sitl, source_system=254)
    try:
        assert command(b, M.MAV_CMD_DO_SET_MODE, 1, GUIDED) == M.MAV_RESULT_ACCEPTED
        wait_msg(a, "HEARTBEAT", lambda m: m.custom_mode == GUIDED)
        wait_msg(b, "HEARTBEAT", lambda m: m.custom_mode == GUIDED)
        # Garbage bytes, a command for another system and an unknown message change nothing.
        with socket.create_connection(("127.0.0.1", sitl.tcp_port), timeout=5) as raw:
            raw.sendall(bytes(range(256)) * 8 + b"\xfd\x09\x00\x00\x00\xff\xbe" + b"\x00" * 40)
        a.mav.command_long_send(2, 1, M.MAV_CMD_DO_SET_MODE, 0, 1, LAND, 0, 0, 0, 0, 0)
        a.mav.command_long_send(1, 1, M.MAV_CMD_DO_SET_MODE, 0, 1, math.nan, 0, 0, 0, 0, 0)
        a.mav.system_time_send(0, 0)
        a.write(b"\xfe\x05garbage\xfd\xff" * 20)
        assert command(b, M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_HOME_POSITION) == 0
        hb = wait_msg(a, "HEARTBEAT")
        assert hb.custom_mode == GUIDED
        assert sitl.process.poll() is None
    finally:
        a.close()
        b.close()


def test_start_position_on_ground_below(tmp_path: Path) -> None:
    h = start_sitl(
        tmp_path, speedup=5.0, start_ned_m=(5.0, -3.0, -10.0), extra_args=["--sysid", "7"]
    )
    try:
        conn = mavutil.mavlink_connection(h.tcp_url, source_system=255)
        hb = conn.wait_heartbeat(timeout=5)
        assert hb.get_srcSystem() == 7
        m = local(conn)
        assert (m.x, m.y, m.z) == (5.0, -3.0, 0.0)
        conn.close()
    finally:
        assert h.stop() == 0


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_stops_cleanly_on_signal(tmp_path: Path, sig: signal.Signals) -> None:
    h = start_sitl(tmp_path, speedup=1.0)
    h.process.send_signal(sig)
    assert h.process.wait(10) == 0
    assert h.process.stdout is not None
    assert "stopped" in h.process.stdout.read()
    h.stop()


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--speedup", "-1"], "--speedup"),
        (["--start", "1,2"], "--start"),
        (["--start", "0,0,5"], "below the ground"),
        (["--wind", "a,b,c"], "--wind"),
        (["--sysid", "300"], "--sysid"),
        (["--out", "tcp:1.2.3.4:5"], "bad URL"),
        (["--serve", "tcpin:127.0.0.1:99999"], "port out of range"),
        (["--nope"], "unrecognized"),
    ],
)
def test_bad_arguments_one_line_exit_2(args: list[str], needle: str) -> None:
    r = subprocess.run([*sitl_command(), *args], capture_output=True, text=True, timeout=20)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1
    assert needle in lines[0]
    assert lines[0].startswith("fplir-sitl: error:")


def test_port_in_use_is_one_line_exit_2() -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen(1)
        port = s.getsockname()[1]
        r = subprocess.run(
            [*sitl_command(), "--serve", f"tcpin:127.0.0.1:{port}"],
            capture_output=True,
            text=True,
            timeout=20,
        )
    assert r.returncode == 2
    assert len(r.stderr.strip().splitlines()) == 1
    assert "cannot open socket" in r.stderr


def test_console_script_is_installed() -> None:
    script = Path(sys.executable).parent / "fplir-sitl"
    r = subprocess.run([str(script), "--help"], capture_output=True, text=True, timeout=20)
    assert r.returncode == 0
    assert "--speedup" in r.stdout
