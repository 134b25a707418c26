"""Zenoh over mutual TLS with access control, through the ground station's own router.

Certificates are made at test time (``tests.certs``, the openssl command): a CA, the router's,
the vehicle's (CN fplir1), the ground station's (CN ground), an operator's (CN alice, who may
send commands under her own name only) and one the access-control file does not list (CN
intruder). The router (``telemetry.router``) listens on a free loopback TLS
port with the ACL of ``ACL``; the vehicle is a ``ZenohTelemetry`` in client mode with its
certificate, publishing state at 20 Hz of its own time. Every wait is bounded and waits on
what a session received, never on wall-clock sleeps.

The denied actions tested for the intruder are a subscription to ``state``, a query of
``status`` and a put on ``fplir/fplir1/command``. The ``command`` client goes through the
router as the service's command adapter answers it (``ServiceCommands`` on a loop of its own,
``tests.integration.test_commands_zenoh.ServiceLoop``).
"""

from __future__ import annotations

import io
import json
import logging
import os
import signal
import subprocess
import sys
import threading
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
import zenoh

from fplir_companion.cli.main import main as cli_main
from fplir_companion.files.config import CompanionConfig, TlsConfig, ZenohConfig, load_config
from fplir_companion.mission.logic import Phase
from fplir_companion.service.planning import service_params
from fplir_companion.telemetry.ground import GroundStation, Recorder
from fplir_companion.telemetry.publisher import ZenohTelemetry, open_telemetry
from fplir_companion.telemetry.router import Router
from tests.certs import Cert, make_ca, make_cert
from tests.integration.sitl_helpers import free_tcp_port
from tests.integration.test_commands_zenoh import ServiceLoop
from tests.integration.waits import wait_until_blocking
from tests.integration.zenoh_helpers import publish_until
from tests.unit.test_commands import PATH, Vehicle, flying, make_logic

pytestmark = [pytest.mark.integration, pytest.mark.timeout(60)]

VEHICLE = "fplir1"
ACL = """\
[[allow]]
common_names = ["fplir1"]
key_exprs = ["fplir/fplir1/**"]
actions = ["put", "reply"]

[[allow]]
common_names = ["ground"]
key_exprs = ["fplir/**"]
actions = ["declare_subscriber", "query"]

[[allow]]
common_names = ["alice"]
key_exprs = ["fplir/*/command/alice"]
actions = ["query"]
"""
STATE = {"pos_ned_m": [0.1, 5.0, -2.0], "vel_ned_m_s": [0.2, 0.0, 0.0], "phase": "FOLLOW"}
GUIDANCE = {"segment": 1, "d_e_m": 0.01, "h_e_m": 0.0}
#: Longest wait for anything to arrive (s).
WAIT_S = 15.0


@dataclass(frozen=True)
class Pki:
    ca: Cert
    router: Cert
    vehicle: Cert
    ground: Cert
    intruder: Cert
    alice: Cert


@pytest.fixture(scope="module")
def pki(tmp_path_factory: pytest.TempPathFactory) -> Pki:
    ca = make_ca(tmp_path_factory.mktemp("pki"))
    return Pki(
        ca,
        make_cert(ca, "router"),
        make_cert(ca, VEHICLE),
        make_cert(ca, "ground"),
        make_cert(ca, "intruder"),
        make_cert(ca, "alice"),
    )


def write_config(folder: Path, pki: Pki, cert: Cert, zenoh_keys: str, acl: bool) -> Path:
    """A companion config with ``[zenoh]`` ``zenoh_keys``, the certificate ``cert`` and (with
    ``acl``) the access-control file ``ACL``."""
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "access.toml").write_text(ACL)
    text = f"[zenoh]\n{zenoh_keys}\n"
    if acl:
        text += 'access_control = "access.toml"\n'
    text += f'[zenoh.tls]\nca = "{pki.ca.cert}"\ncertificate = "{cert.cert}"\nkey = "{cert.key}"\n'
    path = folder / f"{cert.cert.stem}.toml"
    path.write_text(text)
    return path


def tls_of(pki: Pki, cert: Cert) -> TlsConfig:
    return TlsConfig(ca=pki.ca.cert, certificate=cert.cert, key=cert.key)


def zenoh_section(folder: Path, pki: Pki, cert: Cert, zenoh_keys: str, acl: bool) -> ZenohConfig:
    return load_config(write_config(folder, pki, cert, zenoh_keys, acl)).zenoh


@pytest.fixture
def endpoint() -> str:
    return f"tls/localhost:{free_tcp_port()}"


@pytest.fixture
def router(tmp_path: Path, pki: Pki, endpoint: str) -> Iterator[Router]:
    cfg = zenoh_section(tmp_path / "router", pki, pki.router, f'listen = ["{endpoint}"]', True)
    r = Router(cfg)
    yield r
    r.close()


@pytest.fixture
def vehicle(tmp_path: Path, pki: Pki, endpoint: str, router: Router) -> Iterator[ZenohTelemetry]:
    keys = f'mode = "client"\nlisten = []\nconnect = ["{endpoint}"]'
    tel = ZenohTelemetry.open(
        zenoh_section(tmp_path / "vehicle", pki, pki.vehicle, keys, False), VEHICLE
    )
    stop = threading.Event()
    thread = publish_until(tel, stop, STATE, GUIDANCE)
    yield tel
    stop.set()
    thread.join(5.0)
    tel.close()


def raw_session(endpoint: str, pki: Pki, cert: Cert | None) -> Any:
    """A plain zenoh client of ``endpoint`` trusting the CA, with ``cert`` (or none)."""
    tls: dict[str, Any] = {"root_ca_certificate": str(pki.ca.cert), "enable_mtls": True}
    if cert is not None:
        tls |= {"connect_certificate": str(cert.cert), "connect_private_key": str(cert.key)}
    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("transport/link/tls", json.dumps(tls))
    return zenoh.open(conf)


class Received:
    """Payloads received by a subscriber, thread-safe."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.payloads: list[dict[str, Any]] = []

    def __call__(self, sample: Any) -> None:
        payload = json.loads(sample.payload.to_bytes().decode("utf-8"))
        with self.lock:
            self.payloads.append(payload)

    def count(self) -> int:
        with self.lock:
            return len(self.payloads)


def test_the_permitted_ground_station_gets_the_state_at_10_hz_of_vehicle_time(
    pki: Pki, endpoint: str, vehicle: ZenohTelemetry
) -> None:
    stream = io.StringIO()
    station = GroundStation(
        [endpoint], VEHICLE, recorder=Recorder(stream), tls=tls_of(pki, pki.ground)
    )
    try:
        # Two seconds of vehicle time (41 samples at 20 Hz), whatever the wall clock does.
        wait_until_blocking(
            lambda: (
                station.table.snapshot(0.0)["vehicles"]
                .get(VEHICLE, {})
                .get("samples", {})
                .get("state", 0)
                >= 41
            ),
            WAIT_S,
            "41 state samples at the ground station",
        )
        assert station.table.snapshot(0.0)["vehicles"][VEHICLE]["alive"] is True
    finally:
        station.close()
    records = [json.loads(line) for line in stream.getvalue().splitlines()]
    t = [r["payload"]["t_s"] for r in records if r["key"] == f"fplir/{VEHICLE}/state"]
    window_s = t[-1] - t[0]
    rate_hz = (len(t) - 1) / window_s
    print(
        f"state through the TLS router: {len(t)} samples in {window_s:.2f} s of t_s, {rate_hz:.1f} Hz"
    )
    assert rate_hz >= 10.0


def test_a_client_without_a_certificate_cannot_connect(
    pki: Pki, endpoint: str, vehicle: ZenohTelemetry
) -> None:
    # Mutual TLS: the router refuses the handshake, so the session cannot open at all (a
    # client's open fails when no router would have it) and sees nothing of the vehicle.
    with pytest.raises(zenoh.ZError, match=r"(?i)unable to connect"):
        raw_session(endpoint, pki, None)
    # Nor plain TCP on the TLS port (a certificate of a foreign CA: the next test).
    with pytest.raises(zenoh.ZError, match=r"(?i)unable to connect"):
        raw_session(endpoint.replace("tls/", "tcp/"), pki, None)


def test_a_certificate_from_another_ca_cannot_connect(
    tmp_path: Path, pki: Pki, endpoint: str, vehicle: ZenohTelemetry
) -> None:
    other_ca = make_ca(tmp_path / "other", "other-ca")
    stranger = make_cert(other_ca, "ground")  # the right name, the wrong signer
    with pytest.raises(zenoh.ZError, match=r"(?i)unable to connect"):
        raw_session(endpoint, pki, stranger)


def test_an_unlisted_common_name_can_neither_subscribe_nor_query_nor_put(
    pki: Pki, endpoint: str, vehicle: ZenohTelemetry
) -> None:
    ground = raw_session(endpoint, pki, pki.ground)
    intruder = raw_session(endpoint, pki, pki.intruder)  # connected: its CA is the fleet's
    try:
        stolen, seen = Received(), Received()
        intruder_sub = intruder.declare_subscriber("fplir/*/state", stolen)
        ground_sub = ground.declare_subscriber("fplir/*/state", seen)
        commands = Received()
        ground_cmd = ground.declare_subscriber(f"fplir/{VEHICLE}/command", commands)
        # The permitted station has had 2 s of the vehicle's state since both subscribed.
        wait_until_blocking(lambda: seen.count() >= 41, WAIT_S, "the ground station's samples")
        assert stolen.count() == 0

        # Queries: the ground station's answered, the intruder's not.
        assert [r.ok is not None for r in ground.get(f"fplir/{VEHICLE}/status", timeout=5.0)] == [
            True
        ]
        assert list(intruder.get(f"fplir/{VEHICLE}/status", timeout=2.0)) == []
        assert list(intruder.get("fplir/**", timeout=2.0)) == []

        # A put of the intruder's, then one of the vehicle (allowed to put on its own keys): once
        # the vehicle's has arrived, the intruder's would have too.
        intruder.put(f"fplir/{VEHICLE}/command", json.dumps({"command": "abort", "by": "intruder"}))
        owner = raw_session(endpoint, pki, pki.vehicle)

        def owner_put_arrived() -> bool:
            owner.put(f"fplir/{VEHICLE}/command", json.dumps({"by": VEHICLE}))
            return commands.count() > 0

        try:
            wait_until_blocking(owner_put_arrived, WAIT_S, "the vehicle's own put", poll_s=0.1)
        finally:
            owner.close()
        assert {p["by"] for p in commands.payloads} == {VEHICLE}
        intruder_sub.undeclare()
        ground_sub.undeclare()
        ground_cmd.undeclare()
    finally:
        intruder.close()
        ground.close()


# --- the command line: router and watch ---------------------------------------------------


def start_router(config: Path) -> tuple[subprocess.Popen[str], str]:
    """``fplir-companion router --config`` in a child process, and its first line (bounded)."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "fplir_companion", "router", "--config", str(config)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    lines: list[str] = []
    reader = threading.Thread(
        target=lambda: lines.append(proc.stdout.readline() if proc.stdout else "")
    )
    reader.start()
    reader.join(WAIT_S)
    if not lines or not lines[0]:
        proc.kill()
        _, err = proc.communicate(timeout=10.0)
        pytest.fail(f"the router did not start: {err}")
    return proc, lines[0].strip()


def watch_once(
    endpoint: str, pki: Pki, cert: Cert, timeout_s: float
) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [
            sys.executable, "-m", "fplir_companion", "watch", "--connect", endpoint,
            "--once", "--json", "--timeout", f"{timeout_s:g}",
            "--tls-ca", str(pki.ca.cert), "--tls-cert", str(cert.cert), "--tls-key", str(cert.key),
        ],
        capture_output=True,
        text=True,
        timeout=timeout_s + 20.0,
    )  # fmt: skip


def test_router_command_serves_watch_with_its_certificate_until_sigterm(
    tmp_path: Path, pki: Pki, endpoint: str
) -> None:
    config = write_config(tmp_path / "router", pki, pki.router, f'listen = ["{endpoint}"]', True)
    proc, first = start_router(config)
    try:
        assert first.startswith(f"zenoh router listening on {endpoint}: mutual TLS"), first
        assert "access control" in first and "fplir1, ground" in first, first
        keys = f'mode = "client"\nlisten = []\nconnect = ["{endpoint}"]'
        tel = ZenohTelemetry.open(
            zenoh_section(tmp_path / "vehicle", pki, pki.vehicle, keys, False), VEHICLE
        )
        stop = threading.Event()
        thread = publish_until(tel, stop, STATE, GUIDANCE)
        try:
            seen = watch_once(endpoint, pki, pki.ground, 15.0)
            assert seen.returncode == 0, seen.stderr
            row = json.loads(seen.stdout.strip().splitlines()[-1])["vehicles"][VEHICLE]
            assert row["alive"] is True and row["samples"]["state"] > 0
            # The intruder's watch sees no vehicle at all: exit 1 after its timeout.
            denied = watch_once(endpoint, pki, pki.intruder, 3.0)
            assert denied.returncode == 1, denied.stderr
            assert json.loads(denied.stdout.strip().splitlines()[-1]) == {"vehicles": {}}
        finally:
            stop.set()
            thread.join(5.0)
            tel.close()
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=10.0) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10.0)
        if proc.stdout:
            proc.stdout.close()
        if proc.stderr:
            proc.stderr.close()


def test_router_on_a_port_in_use_is_one_line_exit_2(
    tmp_path: Path, pki: Pki, endpoint: str, router: Router
) -> None:
    config = write_config(tmp_path / "second", pki, pki.router, f'listen = ["{endpoint}"]', True)
    done = subprocess.run(
        [sys.executable, "-m", "fplir_companion", "router", "--config", str(config)],
        capture_output=True,
        text=True,
        timeout=30.0,
    )
    assert done.returncode == 2
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("fplir-companion: [zenoh]: listen: "), lines


def test_router_with_an_acl_file_that_does_not_parse_is_one_line_exit_2(
    tmp_path: Path, pki: Pki, endpoint: str
) -> None:
    config = write_config(tmp_path / "bad", pki, pki.router, f'listen = ["{endpoint}"]', True)
    (tmp_path / "bad" / "access.toml").write_text("[[allow]\ncommon_names = [\n")
    done = subprocess.run(
        [sys.executable, "-m", "fplir_companion", "router", "--config", str(config)],
        capture_output=True,
        text=True,
        timeout=30.0,
    )
    assert done.returncode == 2
    lines = done.stderr.strip().splitlines()
    where = tmp_path / "bad" / "access.toml"
    assert len(lines) == 1 and lines[0].startswith(f"fplir-companion: {where}: bad TOML"), lines


def test_a_peer_vehicle_holding_the_acl_serves_the_ground_station_and_not_the_intruder(
    tmp_path: Path, pki: Pki, endpoint: str, caplog: pytest.LogCaptureFixture
) -> None:
    # No router: the ground connects to the vehicle, which enforces the same file itself.
    caplog.set_level(logging.INFO, "fplir_companion.telemetry.publisher")
    keys = f'mode = "peer"\nlisten = ["{endpoint}"]'
    tel = open_telemetry(zenoh_section(tmp_path / "peer", pki, pki.vehicle, keys, True), VEHICLE)
    assert isinstance(tel, ZenohTelemetry)
    stop = threading.Event()
    thread = publish_until(tel, stop, STATE, GUIDANCE)
    ground = raw_session(endpoint, pki, pki.ground)
    intruder = raw_session(endpoint, pki, pki.intruder)
    try:
        stolen, seen = Received(), Received()
        intruder_sub = intruder.declare_subscriber("fplir/*/state", stolen)
        ground_sub = ground.declare_subscriber("fplir/*/state", seen)
        wait_until_blocking(lambda: seen.count() >= 41, WAIT_S, "the ground station's samples")
        assert stolen.count() == 0
        replies = list(ground.get(f"fplir/{VEHICLE}/status", timeout=5.0))
        assert [r.ok is not None for r in replies] == [True]
        assert list(intruder.get(f"fplir/{VEHICLE}/status", timeout=2.0)) == []
        intruder_sub.undeclare()
        ground_sub.undeclare()
    finally:
        intruder.close()
        ground.close()
        stop.set()
        thread.join(5.0)
        tel.close()
    said = [r.getMessage() for r in caplog.records if "zenoh telemetry" in r.getMessage()]
    assert len(said) == 1 and said[0].startswith("zenoh telemetry over mutual TLS"), said
    assert "(alice, fplir1, ground)" in said[0]


def test_without_tls_the_log_says_once_that_telemetry_is_unencrypted(
    caplog: pytest.LogCaptureFixture,
) -> None:
    caplog.set_level(logging.INFO, "fplir_companion.telemetry.publisher")
    plain = f"tcp/127.0.0.1:{free_tcp_port()}"
    tel = open_telemetry(ZenohConfig(listen=(plain,)), VEHICLE)
    tel.close()
    said = [r.getMessage() for r in caplog.records if "zenoh telemetry" in r.getMessage()]
    assert said == [
        "zenoh telemetry is unencrypted and unauthenticated (no [zenoh.tls]): anyone on the "
        "network can read it and query the vehicle"
    ]


# --- the command line: command, through the router --------------------------------------


def flying_vehicle() -> Vehicle:
    """The mission logic of a vehicle following ``PATH``, as the service's loop holds it."""
    cfg = CompanionConfig(vehicle_id=VEHICLE)
    logic = make_logic(params=service_params(cfg, None, None), safety=cfg.safety)
    return flying(PATH.waypoints_ned_m[0], logic=logic)


@dataclass
class Commanded:
    """The router (``fplir-companion router``), the vehicle's command adapter behind it, and
    the events it published, as the permitted ground station receives them."""

    endpoint: str
    vehicle: Vehicle
    events: Received


@pytest.fixture
def commanded(tmp_path: Path, pki: Pki, endpoint: str) -> Iterator[Commanded]:
    config = write_config(tmp_path / "router", pki, pki.router, f'listen = ["{endpoint}"]', True)
    proc, _ = start_router(config)
    keys = f'mode = "client"\nlisten = []\nconnect = ["{endpoint}"]'
    tel = ZenohTelemetry.open(
        zenoh_section(tmp_path / "vehicle", pki, pki.vehicle, keys, False), VEHICLE
    )
    vehicle = flying_vehicle()
    loop = ServiceLoop(tel, vehicle)
    ground = raw_session(endpoint, pki, pki.ground)
    events = Received()
    sub = ground.declare_subscriber(f"fplir/{VEHICLE}/events", events)
    try:
        yield Commanded(endpoint, vehicle, events)
    finally:
        sub.undeclare()
        ground.close()
        loop.close()
        tel.close()
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=10.0)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait(10.0)
            for stream in (proc.stdout, proc.stderr):
                if stream:
                    stream.close()


def command(
    capsys: pytest.CaptureFixture[str], name: str, endpoint: str, *more: str
) -> tuple[int, str, list[str]]:
    rc = cli_main(["command", name, "--vehicle", VEHICLE, "--connect", endpoint, *more])
    out = capsys.readouterr()
    return rc, out.out, out.err.strip().splitlines()


def certificate_args(pki: Pki, cert: Cert) -> list[str]:
    return ["--tls-ca", str(pki.ca.cert), "--tls-cert", str(cert.cert), "--tls-key", str(cert.key)]


def test_abort_with_the_permitted_certificate_is_acknowledged_and_told_under_its_name(
    commanded: Commanded, pki: Pki, capsys: pytest.CaptureFixture[str]
) -> None:
    # No --operator: over TLS the operator is the certificate's common name, the name the
    # router lets alice's certificate command under.
    rc, out, err = command(capsys, "abort", commanded.endpoint, *certificate_args(pki, pki.alice))
    assert (rc, err) == (0, []), err
    assert out.startswith(f"{VEHICLE}: abort: ok: "), out
    assert commanded.vehicle.logic.phase == Phase.HOLD

    def told() -> list[str]:
        with commanded.events.lock:
            return [p["detail"] for p in commanded.events.payloads if p["event"] == "command"]

    wait_until_blocking(lambda: told() != [], WAIT_S, "the command event at the ground station")
    (detail,) = told()
    assert detail.startswith("abort by alice: accepted: "), detail


def test_the_certificate_cannot_command_under_another_name(
    commanded: Commanded, pki: Pki, capsys: pytest.CaptureFixture[str]
) -> None:
    rc, out, err = command(
        capsys,
        "pause",
        commanded.endpoint,
        *certificate_args(pki, pki.alice),
        "--operator",
        "bob",
        "--timeout",
        "2",
    )
    assert (rc, out) == (1, "")
    assert len(err) == 1 and err[0].startswith("fplir-companion: no vehicle on "), err
    assert err[0].endswith("(or the access control denies 'bob')"), err
    assert not commanded.vehicle.logic.paused


def test_command_without_a_certificate_is_one_line_and_nothing_is_applied(
    commanded: Commanded, capsys: pytest.CaptureFixture[str]
) -> None:
    # To the TLS endpoint: refused before anything is sent (the router would refuse it).
    rc, out, err = command(capsys, "abort", commanded.endpoint)
    assert (rc, out) == (2, "")
    assert err == [
        f"fplir-companion: --connect: {commanded.endpoint!r} is mutual TLS: give this "
        "station's --tls-ca, --tls-cert and --tls-key"
    ]
    # Plain TCP to the TLS port: no session opens, one line, exit 1.
    plain = commanded.endpoint.replace("tls/", "tcp/")
    rc, out, err = command(capsys, "abort", plain, "--timeout", "2")
    assert (rc, out) == (1, "")
    assert len(err) == 1 and err[0].startswith(f"fplir-companion: no session on {plain}"), err
    assert commanded.vehicle.logic.phase == Phase.FOLLOW
