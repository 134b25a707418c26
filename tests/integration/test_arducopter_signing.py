"""MAVLink 2 signing against the real ArduCopter SITL firmware.

``signing setup`` gives ArduCopter a key over its first channel (SERIAL0, the ground station's
link, which takes unsigned frames); from then on, on SERIAL1 (the companion's link) ArduCopter
ignores unsigned commands and answers signed ones, and every frame it sends there is signed.
The service's link, built from a config naming the key, is answered; stopped and started again
with the same key and timestamp file it goes on signing and ArduCopter goes on answering.

Skipped unless ``ARDUCOPTER_BIN`` names an ArduCopter SITL binary (see
``test_arducopter_service``).
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from fplir_companion.errors import ConfigError, MissionError
from fplir_companion.files.config import parse_config
from fplir_companion.mavlink import constants as c
from fplir_companion.mavlink.connection import MavlinkLink, open_link
from fplir_companion.mavlink.signing import TimestampStore
from fplir_companion.service.link import SIGNING_TIMESTAMP_FILE, open_service_link
from fplir_companion.sim.arducopter import ARDUCOPTER_BIN_ENV, arducopter_from_env, start_arducopter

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

        proc = subprocess.run(
            [
                sys.executable,
                "-m",
                "fplir_companion",
                "signing",
                "setup",
                "--connection",
                gcs_url,
                "--key-file",
                "signing.key",
                "--generate",
            ],
            capture_output=True,
            text=True,
            timeout=60,
            cwd=tmp_path,
        )
        assert proc.returncode == 0, proc.stderr + proc.stdout
        assert "signs with the key" in proc.stdout
        key = (tmp_path / "signing.key").read_bytes()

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
