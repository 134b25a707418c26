"""MAVLink 2 signing against the real ArduCopter SITL firmware.

``signing setup`` gives ArduCopter a key over its first channel (SERIAL0, the ground station's
link, which takes unsigned frames); from then on, on SERIAL1 (the companion's link) ArduCopter
ignores unsigned commands and setpoints and acts on signed ones, and every frame it sends
there is signed.
The service's link, built from a config naming the key, is answered; stopped and started again
with the same key and timestamp file it goes on signing and ArduCopter goes on answering.

Skipped unless ``ARDUCOPTER_BIN`` names an ArduCopter SITL binary (see
``test_arducopter_service``).
"""

from __future__ import annotations

import asyncio
import contextlib
import subprocess
import sys
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any

import pytest

from fplir_companion.errors import ConfigError, MissionError
from fplir_companion.files.config import parse_config
from fplir_companion.mavlink import constants as c
from fplir_companion.mavlink.connection import MavlinkLink, open_link
from fplir_companion.mavlink.groundstation import GroundStation
from fplir_companion.mavlink.signing import TimestampStore
from fplir_companion.service.link import SIGNING_TIMESTAMP_FILE, open_service_link
from fplir_companion.sim.ardupilot_binary import ARDUCOPTER_BIN_ENV, arducopter_from_env
from fplir_companion.sim.ardupilot_process import start_arducopter

try:
    FOUND = arducopter_from_env()
except ConfigError as exc:
    pytest.fail(str(exc), pytrace=False)
if FOUND is None:
    pytest.skip(
        f"{ARDUCOPTER_BIN_ENV} is not set (point it at an ArduCopter SITL binary)",
        allow_module_level=True,
    )

pytestmark = [pytest.mark.integration, pytest.mark.timeout(120)]

LOOPBACK = "127.0.0.1"
SPEEDUP = 10.0
#: The pilot's RC_CHANNELS_OVERRIDE stays until released (as in test_arducopter_service).
EXTRA_PARAMS = {"RC_OVERRIDE_TIME": -1.0}
#: Setpoint sent on the companion's link: north at this speed (m/s).
NORTH_M_S = 1.0
#: Vehicle time each stream of setpoints lasts (s).
STREAM_S = 3.0


def signing_setup(url: str, cwd: Path) -> bytes:
    """``signing setup --generate`` on ``url`` as a user runs it: the new key."""
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "fplir_companion",
            "signing",
            "setup",
            "--connection",
            url,
            "--key-file",
            "signing.key",
            "--generate",
        ],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=cwd,
    )
    assert proc.returncode == 0, proc.stderr + proc.stdout
    assert "signs with the key" in proc.stdout
    return (cwd / "signing.key").read_bytes()


async def ask(link: MavlinkLink) -> int:
    """REQUEST_MESSAGE(AUTOPILOT_VERSION), which ArduCopter acknowledges: the result."""
    ack = await link.command_long(
        c.MAV_CMD_REQUEST_MESSAGE,
        (float(c.MSG_ID_AUTOPILOT_VERSION),),
        timeout_s=0.5,
        retries=3,
        name="REQUEST_MESSAGE",
    )
    return ack.result


async def test_signing_setup_then_only_signed_commands_on_the_companions_link(
    tmp_path: Path,
) -> None:
    assert FOUND is not None
    binary, defaults = FOUND
    ac = start_arducopter(binary=binary, defaults=defaults, speedup=10.0, ready_timeout_s=60.0)
    try:
        svc_url = f"udpin:{LOOPBACK}:{ac.service_port}"
        gcs_url = f"udpin:{LOOPBACK}:{ac.gcs_port}"
        # Before: the companion's link answers unsigned commands.
        async with open_link(svc_url) as unsigned:
            await unsigned.wait_heartbeat(timeout_s=30.0)
            assert await ask(unsigned) == c.MAV_RESULT_ACCEPTED

        key = signing_setup(gcs_url, tmp_path)

        # After: an unsigned command on SERIAL1 gets no answer ...
        async with open_link(svc_url) as unsigned:
            await unsigned.wait_heartbeat(timeout_s=10.0)
            with pytest.raises(MissionError, match="no COMMAND_ACK"):
                await ask(unsigned)
        # ... a signed one does, and all ArduCopter sends there is signed with the key.
        async with open_link(svc_url, signing_key=key) as signed:
            await signed.wait_heartbeat(timeout_s=10.0)
            assert await ask(signed) == c.MAV_RESULT_ACCEPTED
            st = signed.stats
            assert st.accepted > 0
            assert (st.unsigned, st.bad_signature, st.replayed, st.mavlink1) == (0, 0, 0, 0)

        # The service's link from a config naming the key, twice: a restart goes on signing.
        cfg = parse_config(
            {"mavlink": {"connection": svc_url, "signing_key_file": "signing.key"}},
            source="companion.toml",
            base_dir=tmp_path,
        )
        environ = {"STATE_DIRECTORY": str(tmp_path)}
        stamps = TimestampStore(tmp_path / SIGNING_TIMESTAMP_FILE)
        stored: list[int] = []
        for _ in range(2):
            async with open_service_link(cfg, svc_url, environ) as link:
                assert link.signed
                await link.wait_heartbeat(timeout_s=10.0)
                assert await ask(link) == c.MAV_RESULT_ACCEPTED
                assert link.stats.unsigned == link.stats.bad_signature == 0
            ts = stamps.load()
            assert ts is not None
            stored.append(ts)
        assert stored[1] > stored[0]
    finally:
        ac.stop()


@contextlib.asynccontextmanager
async def pilot(url: str) -> AsyncIterator[GroundStation]:
    """The pilot on SERIAL0 (unsigned: the first channel takes it): GUIDED, armed, sticks
    centred, 3 m up, hovering."""
    gcs = await asyncio.to_thread(GroundStation, url)
    try:
        await asyncio.to_thread(_hand_over, gcs)
        yield gcs
    finally:
        gcs.close()


def _hand_over(gcs: GroundStation) -> None:
    gcs.wait_ready_to_arm(60.0)
    gcs.request_streams({c.MSG_ID_LOCAL_POSITION_NED: 10.0})
    gcs.set_mode(c.COPTER_MODE_GUIDED)
    gcs.arm()
    gcs.request_streams({65: 5.0})  # RC_CHANNELS
    keep = 65535
    gcs.conn.mav.rc_channels_override_send(1, 1, 1500, 1500, 1500, 1500, keep, keep, keep, keep)
    gcs.wait("RC_CHANNELS", lambda m: m.chan3_raw == 1500, 5.0)
    gcs.takeoff(3.0)
    gcs.wait("LOCAL_POSITION_NED", lambda m: m.z < -2.7 and abs(m.vz) < 0.2, 30.0)


async def north_moved_m(link: MavlinkLink, gcs: GroundStation) -> float:
    """Stream north setpoints on ``link`` for ``STREAM_S`` of vehicle time: how far north the
    vehicle went meanwhile (the pilot's LOCAL_POSITION_NED, on SERIAL0)."""

    def position(pred: Any) -> Any:
        return gcs.wait("LOCAL_POSITION_NED", pred, 30.0)

    first = await asyncio.to_thread(position, lambda m: True)
    end_ms = first.time_boot_ms + STREAM_S * 1000.0

    async def stream() -> None:
        while True:
            link.send_setpoint((NORTH_M_S, 0.0, 0.0), yaw_rad=0.0)
            await asyncio.sleep(0.1 / SPEEDUP)  # 10 Hz of vehicle time

    sender = asyncio.create_task(stream())
    try:
        last = await asyncio.to_thread(position, lambda m: m.time_boot_ms >= end_ms)
    finally:
        sender.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await sender
    moved_m: float = last.x - first.x
    return moved_m


async def test_arducopter_follows_signed_setpoints_and_ignores_unsigned_ones(
    tmp_path: Path,
) -> None:
    assert FOUND is not None
    binary, defaults = FOUND
    ac = start_arducopter(
        binary=binary,
        defaults=defaults,
        speedup=SPEEDUP,
        extra_params=EXTRA_PARAMS,
        ready_timeout_s=60.0,
    )
    try:
        svc_url = f"udpin:{LOOPBACK}:{ac.service_port}"
        gcs_url = f"udpin:{LOOPBACK}:{ac.gcs_port}"
        key = signing_setup(gcs_url, tmp_path)
        async with pilot(gcs_url) as gcs:
            async with open_link(svc_url) as unsigned:
                await unsigned.wait_heartbeat(timeout_s=10.0)
                unsigned_m = await north_moved_m(unsigned, gcs)
            async with open_link(svc_url, signing_key=key) as signed:
                await signed.wait_heartbeat(timeout_s=10.0)
                signed_m = await north_moved_m(signed, gcs)
        # 3 s at 1 m/s asked for each time: the unsigned stream moves nothing (ArduCopter
        # holds), the signed one moves the vehicle (it accelerates first: 1.4-2.3 m seen, the
        # less the busier the host; a bound well clear of the unsigned one).
        assert abs(unsigned_m) < 0.3, unsigned_m
        assert signed_m > 1.0, signed_m
    finally:
        ac.stop()
