"""MAVLink 2 signing against the real ``fplir-sitl --signing-key`` process, over loopback.

The SITL signs and checks as ArduCopter with a key does: on its ``--out`` (UDP) link it acts
only on frames signed with the key; its ``--serve`` TCP clients are its first channel and may
send unsigned frames. The service's link takes only frames signed with its key: a forger on the
service's port, unsigned, never becomes the autopilot and its positions never reach guidance.
``signing setup`` gives a key over the first channel, refuses an armed autopilot, and says
when the autopilot did not confirm. A ``demo`` whose config names a key flies signed both ways.
"""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import threading
from collections.abc import Iterator
from pathlib import Path

import pytest

from fplir_companion.errors import MissionError
from fplir_companion.files.config import parse_config
from fplir_companion.mavlink import constants as c
from fplir_companion.mavlink._dialect import mavlink2
from fplir_companion.mavlink.connection import MavlinkLink, open_link
from fplir_companion.mavlink.messages import Heartbeat, LocalPosition
from fplir_companion.mavlink.signing import Signer
from fplir_companion.service.link import SIGNING_TIMESTAMP_FILE, open_service_link
from tests.integration.sitl_helpers import SitlHandle, free_udp_port, start_sitl
from tests.integration.waits import wait_until

pytestmark = [pytest.mark.integration, pytest.mark.timeout(60)]

FORGED_NORTH_M = 66.0


def write_key(folder: Path, name: str = "signing.key", fill: int | None = None) -> Path:
    f = folder / name
    f.write_bytes(bytes(range(fill, fill + 32)) if fill is not None else bytes(range(32)))
    f.chmod(0o600)
    return f


def ask(link: MavlinkLink) -> object:
    """A command every autopilot answers: REQUEST_MESSAGE(AUTOPILOT_VERSION), short retries."""
    return link.command_long(
        c.MAV_CMD_REQUEST_MESSAGE,
        (float(c.MSG_ID_AUTOPILOT_VERSION),),
        timeout_s=0.5,
        retries=2,
        name="REQUEST_MESSAGE",
    )


@pytest.fixture
def key(tmp_path: Path) -> Path:
    return write_key(tmp_path)


@pytest.fixture
def signed_sitl(tmp_path: Path, key: Path) -> Iterator[SitlHandle]:
    sitl = start_sitl(tmp_path, udp_ports=[free_udp_port()], extra_args=["--signing-key", str(key)])
    try:
        yield sitl
    finally:
        sitl.stop()


async def test_the_sitl_acts_only_on_signed_frames_on_its_udp_link(
    signed_sitl: SitlHandle, key: Path
) -> None:
    async with open_link(signed_sitl.service_url) as unsigned:
        await unsigned.wait_heartbeat(timeout_s=10.0)  # an unsigned link reads anything
        with pytest.raises(MissionError, match="no COMMAND_ACK"):
            await ask(unsigned)
    async with open_link(signed_sitl.service_url, signing_key=key.read_bytes()) as signed:
        await signed.wait_heartbeat(timeout_s=10.0)  # only a signed one passes
        ack = await ask(signed)
        assert ack.result == c.MAV_RESULT_ACCEPTED
        assert signed.stats.accepted > 0
        assert signed.stats.unsigned == signed.stats.bad_signature == 0


async def test_the_first_channel_takes_unsigned_commands(signed_sitl: SitlHandle) -> None:
    async with open_link(signed_sitl.tcp_url) as unsigned:
        await unsigned.wait_heartbeat(timeout_s=10.0)
        assert (await ask(unsigned)).result == c.MAV_RESULT_ACCEPTED


class Forger:
    """Unsigned HEARTBEATs of an autopilot and LOCAL_POSITION_NED 66 m north, from its own
    socket, to the service's port, until stopped."""

    def __init__(self, port: int) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.port = port
        self.sent = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)

    def __enter__(self) -> Forger:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)
        self.sock.close()

    def _run(self) -> None:
        t_ms = 0
        while not self._stop.is_set():
            t_ms += 20
            for msg in (
                mavlink2.MAVLink_heartbeat_message(13, 3, 0xD9, c.COPTER_MODE_GUIDED, 4, 3),
                mavlink2.MAVLink_local_position_ned_message(
                    t_ms, FORGED_NORTH_M, 0.0, -3.0, 0.0, 0.0, 0.0
                ),
            ):
                self.sock.sendto(msg.pack(self._mav), ("127.0.0.1", self.port))
                self._mav.seq = (self._mav.seq + 1) & 0xFF
                self.sent += 1
            self._stop.wait(0.02)


@pytest.mark.parametrize("signed", [True, False], ids=["signed", "unsigned"])
async def test_a_forger_first_on_the_port_never_becomes_the_autopilot(
    tmp_path: Path, key: Path, signed: bool
) -> None:
    """The forger talks first (before the autopilot): without signing its HEARTBEAT makes it
    the autopilot and its position reaches guidance, which is what signing stops."""
    port = free_udp_port()
    cfg = parse_config(
        {"mavlink": {"connection": f"udpin:127.0.0.1:{port}"}}
        | ({"mavlink": {"signing_key_file": key.name}} if signed else {}),
        source="test.toml",
        base_dir=tmp_path,
    )
    environ = {"STATE_DIRECTORY": str(tmp_path)}
    async with open_service_link(cfg, f"udpin:127.0.0.1:{port}", environ) as link:
        q = link.subscribe()
        with Forger(port) as forger:
            if not signed:
                hb = await link.wait_heartbeat(timeout_s=5.0)
                pos = await link.wait_for(LocalPosition, timeout_s=5.0)
                assert pos.pos_ned_m[0] == FORGED_NORTH_M  # the forgery reached guidance
                assert hb.armed
                return
            await wait_until(lambda: link.stats.unsigned >= 50, 10.0, "50 unsigned frames")
            assert link.latest(Heartbeat) is None and link.latest(LocalPosition) is None
            args = ["--signing-key", str(key)]
            sitl = start_sitl(tmp_path, udp_ports=[port], extra_args=args)
            try:
                hb = await link.wait_heartbeat(timeout_s=10.0)
                assert not hb.armed  # the SITL's, on the ground
                await link.request_message_interval(c.MSG_ID_LOCAL_POSITION_NED, 20.0)
                for _ in range(20):
                    await link.wait_for(LocalPosition, timeout_s=2.0)
                assert (await ask(link)).result == c.MAV_RESULT_ACCEPTED
            finally:
                sitl.stop()
        seen = [q.get_nowait() for _ in range(q.qsize())]
        norths = [m.pos_ned_m[0] for m in seen if isinstance(m, LocalPosition)]
        assert len(norths) >= 20 and FORGED_NORTH_M not in norths
        st = link.stats
        # every forged frame was dropped: unread from a stranger's address, or unsigned
        await wait_until(
            lambda: st.unsigned + st.strangers == forger.sent, 5.0, "every forged frame read"
        )
        assert st.unsigned >= 50 and st.strangers > 0
    assert (tmp_path / SIGNING_TIMESTAMP_FILE).exists()


async def test_signing_setup_refuses_an_armed_autopilot(tmp_path: Path) -> None:
    # At speed-up 1 the SITL's auto-disarm on the ground (DISARM_DELAY, 10 s) outlasts the setup.
    sitl = start_sitl(tmp_path, speedup=1.0, udp_ports=[free_udp_port()])
    try:
        async with open_link(sitl.tcp_url) as pilot:
            await pilot.wait_heartbeat(timeout_s=10.0)
            await pilot.arm(force=True)
            await pilot.wait_for(Heartbeat, lambda h: h.armed, timeout_s=5.0)
            proc = cli(
                tmp_path, "--connection", sitl.tcp_url, "--key-file", "new.key", "--generate"
            )
    finally:
        sitl.stop()
    assert proc.returncode == 2, proc.stderr
    (line,) = proc.stderr.strip().splitlines()
    assert "is armed: disarm it to set a key" in line
    assert not (tmp_path / "new.key").exists()  # nothing written for a refused setup


def cli(cwd: Path, *args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "fplir_companion", "signing", "setup", *args, "--timeout", "3"],
        capture_output=True,
        text=True,
        timeout=40,
        cwd=cwd,
    )


async def test_signing_setup_gives_the_key_over_the_first_channel(tmp_path: Path) -> None:
    sitl = start_sitl(tmp_path, udp_ports=[free_udp_port()])
    try:
        proc = cli(tmp_path, "--connection", sitl.tcp_url, "--key-file", "new.key", "--generate")
        assert proc.returncode == 0, proc.stderr
        key = (tmp_path / "new.key").read_bytes()
        assert (tmp_path / "new.key").stat().st_mode & 0o777 == 0o600
        # the UDP link now takes only frames signed with the new key
        async with open_link(sitl.service_url) as unsigned:
            await unsigned.wait_heartbeat(timeout_s=10.0)
            with pytest.raises(MissionError, match="no COMMAND_ACK"):
                await ask(unsigned)
        async with open_link(sitl.service_url, signing_key=key) as signed:
            await signed.wait_heartbeat(timeout_s=10.0)
            assert (await ask(signed)).result == c.MAV_RESULT_ACCEPTED
    finally:
        sitl.stop()


def test_signing_setup_says_when_the_autopilot_does_not_confirm(
    signed_sitl: SitlHandle, tmp_path: Path
) -> None:
    """Over a channel that is not the first, an unsigned SETUP_SIGNING is ignored: the check
    with the new key finds no signed HEARTBEAT."""
    other = write_key(tmp_path, "other.key", fill=7)
    proc = cli(tmp_path, "--connection", signed_sitl.service_url, "--key-file", str(other))
    assert proc.returncode == 1, proc.stderr
    # the link's own warning about the frames it dropped, then the one line of the verdict
    *_, last = proc.stderr.strip().splitlines()
    assert last.startswith("fplir-companion: the autopilot did not confirm the key: no HEARTBEAT")


def test_signing_setup_refuses_a_loose_key_file_with_one_line(tmp_path: Path) -> None:
    loose = write_key(tmp_path, "loose.key")
    loose.chmod(0o644)
    proc = cli(tmp_path, "--connection", "udpin:127.0.0.1:9", "--key-file", str(loose))
    assert proc.returncode == 2
    assert proc.stderr.strip() == (
        f"fplir-companion: --key-file: {loose} is readable or writable by group or others "
        f"(mode 0644); chmod 600 {loose}"
    )


@pytest.mark.timeout(180)
def test_a_demo_whose_config_names_a_key_flies_signed_both_ways(tmp_path: Path) -> None:
    key = write_key(tmp_path)
    config = tmp_path / "signed.toml"
    config.write_text(f'[mavlink]\nsigning_key_file = "{key.name}"\n[zenoh]\nenabled = false\n')
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "fplir_companion",
            "demo",
            "--config",
            str(config),
            "--json",
            "--speed",
            "0.5",
            "--speedup",
            "20",
            "--lockstep",  # signed setpoints answer the SITL's positions as unsigned ones do
        ],
        capture_output=True,
        text=True,
        timeout=170,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    s = json.loads(proc.stdout.strip().splitlines()[-1])
    # The SITL acts only on signed frames on this link, and the service takes only signed
    # ones: a flight that completes was signed both ways.
    assert s["completed"] is True


def test_the_sitl_refuses_a_bad_key_with_one_line(tmp_path: Path) -> None:
    short = tmp_path / "short.key"
    short.write_bytes(b"x" * 16)
    short.chmod(0o600)
    proc = subprocess.run(
        [sys.executable, "-m", "sitl.server", "--signing-key", str(short)],
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert proc.returncode == 2
    assert proc.stderr.strip() == (
        f"fplir-sitl: error: --signing-key: {short} must hold exactly 32 bytes, it holds 16"
    )


def test_signer_state_is_what_the_sitl_checks() -> None:
    """The signing helper the SITL signs with is pymavlink's state (the SITL's check is
    pymavlink's own): a frame it signs passes pymavlink's check with the same key."""
    enc = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    Signer(bytes(range(32))).install(enc)
    buf = mavlink2.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3).pack(enc)
    parser = mavlink2.MAVLink(None)
    parser.signing.secret_key = bytes(range(32))
    (m,) = parser.parse_buffer(buf)
    assert m.get_type() == "HEARTBEAT" and m._signed
