"""The real ArduCopter SITL, started by ``fplir_companion.sim.ardupilot_process``, over loopback.

Skipped unless ``ARDUCOPTER_BIN`` names an ArduCopter SITL binary (``ARDUPILOT_DEFAULTS`` or the
``params/`` folder beside its ``bin/`` gives the defaults). The service side is played by
pymavlink (``udpin`` on the service URL) or a plain UDP socket on the service port; every wait
has a deadline, and every test checks that nothing is left behind.
"""

from __future__ import annotations

import os
import select
import socket
import subprocess
import tempfile
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

from fplir_companion.errors import ConfigError, LinkError
from fplir_companion.mavlink._dialect import mavlink2, mavutil
from fplir_companion.sim.ardupilot_binary import ARDUCOPTER_BIN_ENV, arducopter_from_env
from fplir_companion.sim.ardupilot_bridges import GCS, SERVICE
from fplir_companion.sim.ardupilot_params import ardupilot_wind_params
from fplir_companion.sim.ardupilot_process import ArduCopterProcess, start_arducopter
from fplir_companion.sim.netns import NETNS_PREFIX

FOUND = arducopter_from_env()

pytestmark = [
    pytest.mark.integration,
    pytest.mark.timeout(60),
    pytest.mark.skipif(
        FOUND is None,
        reason=f"{ARDUCOPTER_BIN_ENV} is not set (point it at an ArduCopter SITL binary)",
    ),
]

MAV_CMD_REQUEST_MESSAGE = 512
AUTOPILOT_VERSION_ID = 148


def _our_netns() -> set[str]:
    """The namespaces this test process made (by name) that ``ip netns list`` still lists."""
    out = subprocess.run(
        ["ip", "netns", "list"], capture_output=True, text=True, timeout=5, check=False
    ).stdout
    prefix = f"{NETNS_PREFIX}-{os.getpid()}-"
    return {ln.split()[0] for ln in out.splitlines() if ln.strip().startswith(prefix)}


def _wait_for(cond: Callable[[], bool], timeout_s: float) -> bool:
    """Poll ``cond`` until true or ``timeout_s`` passed; whether it became true."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(0.02)
    return cond()


def _recv_match(conn: Any, timeout_s: float, pred: Callable[[Any], bool]) -> Any:
    """The first message ``pred`` accepts within ``timeout_s``, or None."""
    deadline = time.monotonic() + timeout_s
    while (left := deadline - time.monotonic()) > 0:
        msg = conn.recv_match(blocking=True, timeout=min(left, 0.2))
        if msg is not None and pred(msg):
            return msg
    return None


def _heartbeat(conn: Any, timeout_s: float = 5.0) -> Any:
    return _recv_match(
        conn,
        timeout_s,
        lambda m: (
            m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 1 and m.get_srcComponent() == 1
        ),
    )


def _udp_listener(port: int) -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", port))
    return s


def _drain(s: socket.socket) -> int:
    """Discard what is queued on ``s`` now; how many datagrams."""
    n = 0
    s.setblocking(False)
    try:
        while True:
            s.recv(65536)
            n += 1
    except BlockingIOError:
        return n
    finally:
        s.setblocking(True)


def _readable(s: socket.socket, timeout_s: float) -> bool:
    return bool(select.select([s], [], [], timeout_s)[0])


def _start(**kwargs: Any) -> ArduCopterProcess:
    assert FOUND is not None
    binary, defaults = FOUND
    return start_arducopter(binary=binary, defaults=defaults, **kwargs)


@pytest.fixture
def ac() -> Iterator[ArduCopterProcess]:
    before = _our_netns()
    proc = _start()
    try:
        yield proc
    finally:
        proc.stop()
    assert _our_netns() == before


@pytest.fixture
def service(ac: ArduCopterProcess) -> Iterator[Any]:
    conn = mavutil.mavlink_connection(ac.service_url, source_system=255)
    try:
        yield conn
    finally:
        conn.close()


def test_heartbeat_and_a_command_answered(ac: ArduCopterProcess, service: Any) -> None:
    hb = _heartbeat(service)
    assert hb is not None, f"no HEARTBEAT on {ac.service_url}"
    assert hb.autopilot == mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA
    assert hb.type == mavlink2.MAV_TYPE_HEXAROTOR

    service.mav.command_long_send(
        1, 1, MAV_CMD_REQUEST_MESSAGE, 0, AUTOPILOT_VERSION_ID, 0, 0, 0, 0, 0, 0
    )
    ack = _recv_match(
        service,
        5.0,
        lambda m: m.get_type() == "COMMAND_ACK" and m.command == MAV_CMD_REQUEST_MESSAGE,
    )
    assert ack is not None, "no COMMAND_ACK for MAV_CMD_REQUEST_MESSAGE"
    assert ack.result == mavlink2.MAV_RESULT_ACCEPTED
    version = _recv_match(service, 5.0, lambda m: m.get_type() == "AUTOPILOT_VERSION")
    assert version is not None
    stats = ac.bridge.stats(SERVICE)
    assert stats.heartbeat_seen
    assert stats.to_autopilot >= 1
    assert stats.to_peer >= 1


def _param(conn: Any, name: str, timeout_s: float = 5.0) -> float:
    """PARAM_REQUEST_READ ``name``: its value (bounded wait)."""
    conn.mav.param_request_read_send(1, 1, name.encode(), -1)
    msg = _recv_match(
        conn, timeout_s, lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == name
    )
    assert msg is not None, f"no PARAM_VALUE for {name} within {timeout_s:g} s"
    return float(msg.param_value)


def test_gcs_endpoint_is_a_second_link(ac: ArduCopterProcess) -> None:
    assert ac.gcs_url != ac.service_url
    conn = mavutil.mavlink_connection(ac.gcs_url, source_system=254)
    try:
        assert _heartbeat(conn) is not None, f"no HEARTBEAT on {ac.gcs_url}"
        assert _param(conn, "FRAME_CLASS") == 2.0  # hexa, from the defaults
    finally:
        conn.close()
    assert ac.bridge.stats(GCS).to_autopilot >= 1


def test_extra_params_are_loaded() -> None:
    with _start(extra_params={"GUID_TIMEOUT": 2.5, "WPNAV_SPEED": 321.0}) as proc:
        conn = mavutil.mavlink_connection(proc.service_url, source_system=255)
        try:
            # udpin answers the address it last heard from: nothing can be sent before that.
            assert _heartbeat(conn) is not None
            got = {name: _param(conn, name) for name in ("GUID_TIMEOUT", "WPNAV_SPEED")}
        finally:
            conn.close()
    assert got == pytest.approx({"GUID_TIMEOUT": 2.5, "WPNAV_SPEED": 321.0})


def test_the_wind_parameters_are_arducopters_own() -> None:
    # Every SIM_WIND_* name ``ardupilot_wind_params`` writes is one this ArduCopter has, and
    # holds the value written (a name it does not have would set no wind, and get no answer).
    want = ardupilot_wind_params((-2.0, -2.0, 1.0), 0.8)
    with _start(extra_params=want) as proc:
        conn = mavutil.mavlink_connection(proc.service_url, source_system=255)
        try:
            assert _heartbeat(conn) is not None
            got = {name: _param(conn, name) for name in want}
        finally:
            conn.close()
    assert got == pytest.approx(want, abs=1e-5)


def test_stop_leaves_nothing_behind() -> None:
    before = _our_netns()
    proc = _start()
    assert proc.netns is not None and proc.netns in _our_netns()
    assert proc.workdir.is_dir()
    assert proc.log_path.is_file()
    pid = proc.process.pid
    t0 = time.monotonic()
    code = proc.stop()
    stop_s = time.monotonic() - t0
    assert proc.process.poll() is not None
    assert code == proc.process.returncode
    with pytest.raises(ProcessLookupError):
        os.kill(pid, 0)
    assert _our_netns() == before
    assert not proc.workdir.exists()
    assert stop_s < 5.0
    assert proc.stop() == code  # idempotent


def test_two_at_once_do_not_collide() -> None:
    with _start() as one, _start() as two:
        assert one.netns != two.netns
        assert len({one.service_port, one.gcs_port, two.service_port, two.gcs_port}) == 4
        for proc in (one, two):
            conn = mavutil.mavlink_connection(proc.service_url, source_system=255)
            try:
                assert _heartbeat(conn) is not None, f"no HEARTBEAT on {proc.service_url}"
            finally:
                conn.close()


def test_cut_and_restore(ac: ArduCopterProcess) -> None:
    with _udp_listener(ac.service_port) as svc, _udp_listener(ac.gcs_port) as gcs:
        assert _readable(svc, 5.0), "nothing reached the service port before the cut"
        ac.bridge.cut(SERVICE)
        assert ac.bridge.is_cut(SERVICE)
        # Once cut() returned nothing more is sent: what is queued now was sent before.
        _drain(svc)
        _drain(gcs)
        dropped = ac.bridge.stats(SERVICE).dropped_to_peer
        assert not _readable(svc, 1.0), "a datagram reached the service while cut"
        assert ac.bridge.stats(SERVICE).dropped_to_peer > dropped
        assert _readable(gcs, 1.0), "the ground-station endpoint stopped too"
        ac.bridge.restore()
        assert not ac.bridge.is_cut(SERVICE)
        assert _readable(svc, 5.0), "nothing reached the service port after restore"


def test_cut_towards_the_autopilot(ac: ArduCopterProcess, service: Any) -> None:
    assert _heartbeat(service) is not None
    ac.bridge.cut(SERVICE, to_peer=False, to_autopilot=True)
    sent = ac.bridge.stats(SERVICE).to_autopilot
    service.mav.command_long_send(
        1, 1, MAV_CMD_REQUEST_MESSAGE, 0, AUTOPILOT_VERSION_ID, 0, 0, 0, 0, 0, 0
    )
    assert _wait_for(lambda: ac.bridge.stats(SERVICE).dropped_to_autopilot >= 1, 2.0)
    ack = _recv_match(service, 1.0, lambda m: m.get_type() == "COMMAND_ACK")
    assert ack is None, "the command got through a cut link"
    assert _heartbeat(service, 2.0) is not None  # the other direction still flows
    ac.bridge.restore(SERVICE)
    service.mav.command_long_send(
        1, 1, MAV_CMD_REQUEST_MESSAGE, 0, AUTOPILOT_VERSION_ID, 0, 0, 0, 0, 0, 0
    )
    ack = _recv_match(service, 5.0, lambda m: m.get_type() == "COMMAND_ACK")
    assert ack is not None and ack.result == mavlink2.MAV_RESULT_ACCEPTED
    assert ac.bridge.stats(SERVICE).to_autopilot > sent


def test_bad_binary_is_a_config_error(tmp_path: Path) -> None:
    assert FOUND is not None
    before = _our_netns()
    missing = tmp_path / "no-such-arducopter"
    with pytest.raises(ConfigError) as err:
        start_arducopter(binary=missing, defaults=FOUND[1])
    assert ARDUCOPTER_BIN_ENV in str(err.value)
    assert str(missing) in str(err.value)
    with pytest.raises(ConfigError, match=ARDUCOPTER_BIN_ENV):
        arducopter_from_env({ARDUCOPTER_BIN_ENV: str(missing)})
    assert _our_netns() == before


@pytest.fixture
def own_tmp(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """Working directories go to ``tmp_path/work``, so a test can see none is left."""
    work = tmp_path / "work"
    work.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(work))
    return work


def _script(tmp_path: Path, body: str) -> Path:
    path = tmp_path / "fake-arducopter"
    path.write_text(f"#!/bin/sh\n{body}\n", encoding="ascii")
    path.chmod(0o755)
    return path


def test_a_binary_that_exits_is_a_link_error(tmp_path: Path, own_tmp: Path) -> None:
    assert FOUND is not None
    before = _our_netns()
    binary = _script(tmp_path, "echo starting\necho 'fake: no eeprom here' >&2\nexit 3")
    with pytest.raises(LinkError) as err:
        start_arducopter(binary=binary, defaults=FOUND[1], ready_timeout_s=10.0)
    assert "exited with code 3" in str(err.value)
    assert "fake: no eeprom here" in str(err.value)
    assert _our_netns() == before
    assert list(own_tmp.iterdir()) == []


def test_a_silent_binary_times_out(tmp_path: Path, own_tmp: Path) -> None:
    assert FOUND is not None
    before = _our_netns()
    binary = _script(tmp_path, "echo 'fake: waiting forever'\nexec sleep 30")
    t0 = time.monotonic()
    with pytest.raises(LinkError) as err:
        start_arducopter(binary=binary, defaults=FOUND[1], ready_timeout_s=0.5)
    assert time.monotonic() - t0 < 5.0
    assert "no HEARTBEAT within 0.5 s" in str(err.value)
    assert "fake: waiting forever" in str(err.value)
    assert _our_netns() == before
    assert list(own_tmp.iterdir()) == []


def test_bad_extra_param_starts_nothing(own_tmp: Path) -> None:
    before = _our_netns()
    with pytest.raises(ConfigError, match="extra_params: bad_name"):
        _start(extra_params={"bad_name": 1.0})
    assert _our_netns() == before
    assert list(own_tmp.iterdir()) == []
