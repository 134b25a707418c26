"""``--lockstep``: where it is refused (one line, exit 2), and the ArduCopter bridge's hold
rule (``sim.ardupilot_bridges.ServiceLockstep``) on hand-made frames."""

from __future__ import annotations

import threading
from pathlib import Path

import pytest

from fplir_companion.cli.main import main
from fplir_companion.errors import ConfigError
from fplir_companion.mavlink._dialect import mavlink2
from fplir_companion.sim.ardupilot_bridges import ServiceLockstep, mavlink_message_ids
from fplir_companion.sim.flights import ArduPilotSitl


def test_compare_refuses_lockstep_on_the_kinematic_model(
    capsys: pytest.CaptureFixture[str],
) -> None:
    assert main(["compare", "--model", "kinematic", "--lockstep"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--lockstep" in err[0] and "--model sitl" in err[0], err


def test_lockstep_under_arducopter_needs_the_fplir_physics() -> None:
    with pytest.raises(ConfigError, match="only with --physics fplir"):
        ArduPilotSitl(Path("arducopter"), (), physics="hexa", lockstep=True)
    assert ArduPilotSitl(Path("arducopter"), (), physics="fplir", lockstep=True).lockstep


def _frames(*messages: object) -> bytes:
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    return b"".join(bytes(m.pack(mav)) for m in messages)  # type: ignore[attr-defined]


def test_message_ids_of_a_datagram_with_several_frames() -> None:
    pos = mavlink2.MAVLink_local_position_ned_message(1000, 0, 0, 0, 0, 0, 0)
    sp = mavlink2.MAVLink_set_position_target_local_ned_message(
        1000, 1, 1, 1, 0x0DC7, 0, 0, 0, 0.5, 0, 0, 0, 0, 0, 0, 0
    )
    hb = mavlink2.MAVLink_heartbeat_message(2, 3, 0, 4, 3, 3)
    assert mavlink_message_ids(_frames(hb, pos, sp)) == [0, 32, 84]
    assert mavlink_message_ids(b"\x00garbage") == []


def test_no_hold_until_the_service_streams_then_one_per_position() -> None:
    ls = ServiceLockstep()
    ls.position_sent()  # AUTO, or before the first setpoint: never held
    ls.hold()
    assert (ls.holds, ls.timeouts) == (0, 0)
    ls.setpoint_seen()
    ls.position_sent()
    threading.Timer(0.02, ls.setpoint_seen).start()
    ls.hold()  # released by the setpoint
    assert (ls.holds, ls.timeouts) == (1, 0)
    ls.hold()  # answered already: no second hold for the same position
    assert ls.holds == 1


def test_a_stream_that_stops_is_held_once_then_no_more() -> None:
    ls = ServiceLockstep()
    ls.WAIT_S = 0.01  # type: ignore[misc]
    ls.setpoint_seen()
    ls.position_sent()
    ls.hold()
    assert (ls.holds, ls.timeouts) == (1, 1)
    ls.position_sent()
    ls.hold()
    assert (ls.holds, ls.timeouts) == (1, 1)
