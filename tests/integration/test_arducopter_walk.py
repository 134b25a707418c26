"""The walk's RC override against the real ArduCopter SITL firmware: the service's own messages
(``service.walk_output.WalkOutput``) and its parameter check, on the wire.

Skipped unless ``ARDUCOPTER_BIN`` names an ArduCopter SITL binary (as
``test_arducopter_service.py``). ArduCopter is started at ``--speedup 10`` with the walk's
parameters as the FPLIR needs them (``SERVO9_FUNCTION`` 1, ``RC_OVERRIDE_TIME`` 0.3,
``MAV_GCS_SYSID`` 1), the service's link (sysid 1, compid 191, the shipped config's identity)
on its SERIAL1 and a ground station on SERIAL0 reading SERVO_OUTPUT_RAW:

- the check reads the three parameters back over PARAM_REQUEST_READ and passes;
- the wheel command 0.5 goes out as the override 1700 µs on channel 9, and servo 9 puts out
  1700 µs; with no refresh, ArduCopter drops it: servo 9 at 0 (no pulse, the SITL has no RC
  input on channel 9) within RC_OVERRIDE_TIME and a few output periods of vehicle time;
- set ``MAV_GCS_SYSID`` to 255 (PARAM_SET by the ground station) and the check refuses with
  its one line, and the same override then leaves servo 9 without a pulse.
"""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import Iterator
from typing import Any

import pytest

from fplir_companion.errors import AutopilotSetupError, ConfigError
from fplir_companion.files.config import parse_config
from fplir_companion.mavlink.groundstation import GroundStation
from fplir_companion.mission.wheels import WALK_DEADMAN_S
from fplir_companion.service.link import open_service_link
from fplir_companion.service.walk_output import WalkOutput
from fplir_companion.sim.ardupilot_binary import ARDUCOPTER_BIN_ENV, arducopter_from_env
from fplir_companion.sim.ardupilot_process import start_arducopter
from tests.integration.relay import LOOPBACK
from tests.integration.sitl_helpers import free_udp_port

FOUND: Any = None
FOUND_ERROR: ConfigError | None = None
try:
    FOUND = arducopter_from_env()
except ConfigError as exc:
    FOUND_ERROR = exc
if FOUND is None and FOUND_ERROR is None:
    pytest.skip(
        f"{ARDUCOPTER_BIN_ENV} is not set (point it at an ArduCopter SITL binary)",
        allow_module_level=True,
    )

pytestmark = [pytest.mark.integration, pytest.mark.timeout(120)]

#: The walk's setup, as the FPLIR's parameter file is to give it.
WALK_PARAMS = {"SERVO9_FUNCTION": 1.0, "RC_OVERRIDE_TIME": WALK_DEADMAN_S, "MAV_GCS_SYSID": 1.0}
#: SERVO_OUTPUT_RAW's message id, and the rate the ground station asks for it (Hz).
SERVO_OUTPUT_RAW = 36
SERVO_HZ = 50.0


@contextlib.contextmanager
def arducopter() -> Iterator[tuple[str, str]]:
    """ArduCopter (speed-up 10) with the walk's parameters: (service URL, ground station URL)."""
    if FOUND_ERROR is not None:
        pytest.fail(str(FOUND_ERROR), pytrace=False)
    binary, defaults = FOUND
    svc_port, gcs_port = free_udp_port(), free_udp_port()
    ac = start_arducopter(
        binary=binary,
        defaults=defaults,
        speedup=10.0,
        extra_params=WALK_PARAMS,
        service_port=svc_port,
        gcs_port=gcs_port,
    )
    try:
        yield f"udpin:{LOOPBACK}:{svc_port}", f"udpin:{LOOPBACK}:{gcs_port}"
    finally:
        ac.stop()


def _servo9(gcs: GroundStation, pred: Any, timeout_s: float) -> Any:
    return gcs.wait("SERVO_OUTPUT_RAW", lambda m: pred(m.servo9_raw), timeout_s)


async def test_the_service_s_override_drives_servo_9_and_arducopter_drops_it() -> None:
    with arducopter() as (svc_url, gcs_url):
        gcs = await asyncio.to_thread(GroundStation, gcs_url)
        try:
            cfg = parse_config({"mavlink": {"connection": svc_url}}, source="test")
            async with open_service_link(cfg, svc_url) as link:
                await link.wait_heartbeat(timeout_s=30.0)
                out = WalkOutput(link, cfg.mission.walk_rc_channel)
                assert out.by_rc_override
                await out.check(cfg.mavlink.sysid)  # as set up: passes
                await asyncio.to_thread(gcs.request_streams, {SERVO_OUTPUT_RAW: SERVO_HZ})
                await asyncio.to_thread(_servo9, gcs, lambda v: v != 1700, 10.0)
                out.send(0.5)
                on = await asyncio.to_thread(_servo9, gcs, lambda v: v == 1700, 2.0)
                off = await asyncio.to_thread(_servo9, gcs, lambda v: v != 1700, 5.0)
                held_s = (off.time_usec - on.time_usec) / 1e6
                print(
                    f"servo 9 at 1700 us for {held_s:.2f} s of vehicle time, then {off.servo9_raw}"
                )
                assert off.servo9_raw == 0  # no pulse: the motor controller brakes
                # Dropped RC_OVERRIDE_TIME after the override, within a few output periods.
                assert WALK_DEADMAN_S - 0.1 <= held_s <= WALK_DEADMAN_S + 0.1

                # MAV_GCS_SYSID another system's: refused before anything moves, and the
                # service's override no longer reaches servo 9.
                await asyncio.to_thread(gcs.set_param, "MAV_GCS_SYSID", 255.0)
                with pytest.raises(AutopilotSetupError) as err:
                    await out.check(cfg.mavlink.sysid)
                assert str(err.value) == (
                    "ArduCopter MAV_GCS_SYSID is 255: ArduCopter takes RC overrides only from "
                    "that system, so it needs 1 (the service's mavlink.sysid)"
                )
                out.send(0.5)
                later = [
                    await asyncio.to_thread(gcs.recv, "SERVO_OUTPUT_RAW", 1.0) for _ in range(10)
                ]
                assert all(m is not None and m.servo9_raw == 0 for m in later)
        finally:
            gcs.close()
