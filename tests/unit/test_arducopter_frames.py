"""Cutting ArduCopter's MAVLink stream into whole frames for its TCP clients (no socket)."""

from __future__ import annotations

import pytest

from fplir_companion.mavlink._dialect import mavlink2
from fplir_companion.sim.ardupilot_bridges import split_mavlink_frames

pytestmark = pytest.mark.timeout(10)


def _frames() -> list[bytes]:
    """A HEARTBEAT and a PARAM_VALUE (MAVLink 2), and a MAVLink 1 HEARTBEAT, packed."""
    mav = mavlink2.MAVLink(None, srcSystem=7, srcComponent=1)
    hb = bytes(mav.heartbeat_encode(13, 3, 81, 4, 3).pack(mav))
    pv = bytes(mav.param_value_encode(b"MAV_SYSID", 7.0, 9, 900, 12).pack(mav))
    v1 = mavlink2.MAVLink(None, srcSystem=7, srcComponent=1)
    v1.WIRE_PROTOCOL_VERSION = "1.0"
    msg = v1.heartbeat_encode(13, 3, 81, 4, 3)
    old = bytes(msg.pack(v1, force_mavlink1=True))
    assert hb[0] == 0xFD and pv[0] == 0xFD and old[0] == 0xFE
    return [hb, pv, old]


def test_whole_frames_are_cut_at_their_boundaries() -> None:
    frames = _frames()
    chunks, rest = split_mavlink_frames(b"".join(frames))
    assert chunks == frames
    assert rest == b""


def test_an_incomplete_frame_waits_for_the_rest() -> None:
    hb, pv, _ = _frames()
    data = hb + pv
    for cut in (len(hb) + 1, len(hb) + 2, len(hb) + 10, len(data) - 1):
        chunks, rest = split_mavlink_frames(data[:cut])
        assert chunks == [hb]
        assert rest == data[len(hb) : cut]
        more, rest2 = split_mavlink_frames(rest + data[cut:])
        assert more == [pv] and rest2 == b""


def test_a_signed_frame_includes_its_signature() -> None:
    hb, _, _ = _frames()
    signed = bytearray(hb)
    signed[2] |= 0x01  # incompat flag MAVLINK_IFLAG_SIGNED: 13 bytes of signature follow
    signed += bytes(range(13))
    chunks, rest = split_mavlink_frames(bytes(signed) + hb)
    assert chunks == [bytes(signed), hb] and rest == b""


def test_bytes_that_start_no_frame_pass_through_in_order() -> None:
    hb, pv, _ = _frames()
    data = b"console text\n" + hb + b"xy" + pv
    chunks, rest = split_mavlink_frames(data)
    assert chunks == [b"console text\n", hb, b"xy", pv]
    assert b"".join(chunks) + rest == data
