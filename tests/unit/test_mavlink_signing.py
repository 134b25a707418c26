"""MAVLink 2 signing: frames signed and checked on the codec level, and the link taking only
frames signed with its key (unsigned, badly signed, replayed and MAVLink 1 ones dropped and
counted), its timestamp kept across a restart, and key files refused with one line."""

from __future__ import annotations

import logging
import os
import re
from pathlib import Path
from typing import Any

import pytest

from fplir_companion.errors import ConfigError
from fplir_companion.files.config import load_config
from fplir_companion.files.keyfile import KEY_BYTES, read_key, write_new_key
from fplir_companion.mavlink._dialect import mavlink2
from fplir_companion.mavlink.connection import SIGNING_LOG_PERIOD_S
from fplir_companion.mavlink.messages import LocalPosition
from fplir_companion.mavlink.signing import (
    EPOCH_2015_S,
    NEW_STREAM_WINDOW_10US,
    RESTART_MARGIN_10US,
    Drop,
    Signer,
    TimestampStore,
    start_timestamp,
    timestamp_10us,
)
from tests.unit.test_mavlink_faults import (
    FakeClock,
    Opener,
    Wire,
    drain,
    heartbeat,
    link_on,
    position,
    until,
    warnings_of,
)

pytestmark = pytest.mark.timeout(20)

KEY = bytes(range(32))
OTHER_KEY = bytes(range(1, 33))
WALL_S = EPOCH_2015_S + 11 * 365 * 86400.0  # some time in 2026


class Wall:
    """A settable wall clock (Unix seconds)."""

    def __init__(self, now_s: float = WALL_S) -> None:
        self.now_s = now_s

    def __call__(self) -> float:
        return self.now_s


def encoder(key: bytes | None, wall: Wall, sysid: int = 1, compid: int = 1, **kw: Any) -> Any:
    enc = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    if key is not None:
        Signer(key, wall_clock=wall, **kw).install(enc)
    return enc


def frame(msg: Any, enc: Any, *, mavlink1: bool = False) -> bytes:
    buf = bytes(msg.pack(enc, force_mavlink1=mavlink1))
    enc.seq = (enc.seq + 1) & 0xFF
    return buf


def parsed(buf: bytes) -> Any:
    parser = mavlink2.MAVLink(None)
    parser.robust_parsing = True
    (m,) = parser.parse_buffer(buf)
    return m


# --- the codec level ------------------------------------------------------------------------


def test_a_signed_frame_carries_link_id_timestamp_and_signature_and_checks() -> None:
    wall = Wall()
    enc = encoder(KEY, wall, link_id=7)
    buf = frame(position(1234, north_m=3.5), enc)
    assert buf[2] & 0x01  # MAVLINK_IFLAG_SIGNED
    assert buf[-13] == 7
    assert int.from_bytes(buf[-12:-6], "little") == timestamp_10us(WALL_S)
    m = parsed(buf)
    assert Signer(KEY, wall_clock=wall).check(m) is None
    assert (m.time_boot_ms, m.x) == (1234, 3.5)


def test_timestamps_of_a_burst_go_up_by_one_and_follow_the_wall_clock() -> None:
    wall = Wall()
    enc = encoder(KEY, wall)
    stamps = [int.from_bytes(frame(heartbeat(), enc)[-12:-6], "little") for _ in range(3)]
    now = timestamp_10us(WALL_S)
    assert stamps == [now, now + 1, now + 2]
    wall.now_s += 2.0
    later = int.from_bytes(frame(heartbeat(), enc)[-12:-6], "little")
    assert later == now + 200_000


def test_unsigned_badly_signed_replayed_and_mavlink1_frames_are_told_apart() -> None:
    wall = Wall()
    checker = Signer(KEY, wall_clock=wall)
    good = frame(position(1), encoder(KEY, wall))
    assert checker.check(parsed(good)) is None
    assert checker.check(parsed(good)) is Drop.REPLAYED  # the same timestamp again
    assert checker.check(parsed(frame(position(2), encoder(None, wall)))) is Drop.UNSIGNED
    forged = frame(position(3), encoder(OTHER_KEY, wall))
    assert checker.check(parsed(forged)) is Drop.BAD_SIGNATURE
    v1 = frame(position(4), encoder(KEY, wall), mavlink1=True)
    assert v1[0] == 0xFE
    assert checker.check(parsed(v1)) is Drop.MAVLINK1
    # a tampered payload breaks the signature (its CRC made right again by the parser's view)
    tampered = bytearray(good)
    tampered[-13] ^= 0x01  # the link id is signed too
    assert checker.check(parsed(bytes(tampered))) is Drop.BAD_SIGNATURE


def test_a_new_stream_more_than_a_minute_behind_is_a_replay() -> None:
    wall = Wall()
    checker = Signer(KEY, wall_clock=wall)
    old_wall = Wall(WALL_S - NEW_STREAM_WINDOW_10US / 100_000 - 1.0)
    assert checker.check(parsed(frame(position(1), encoder(KEY, old_wall)))) is Drop.REPLAYED
    recent = Wall(WALL_S - 30.0)
    assert checker.check(parsed(frame(position(1), encoder(KEY, recent)))) is None


def test_the_restart_margin_does_not_narrow_the_new_streams_window() -> None:
    """After a restart the link signs a minute or more ahead of the wall clock; an autopilot
    that has not heard it yet signs with the wall clock's time, and is taken."""
    wall = Wall()
    checker = Signer(KEY, wall_clock=wall, initial_timestamp_10us=timestamp_10us(WALL_S + 600))
    recent = Wall(WALL_S - 30.0)
    assert checker.check(parsed(frame(position(1), encoder(KEY, recent)))) is None


def test_the_newest_good_timestamp_received_moves_the_window() -> None:
    wall = Wall()
    checker = Signer(KEY, wall_clock=wall)
    ahead = Wall(WALL_S + 3600.0)
    assert checker.check(parsed(frame(position(1), encoder(KEY, ahead)))) is None
    # another stream at the wall clock's time is now more than a minute behind the newest
    assert checker.check(parsed(frame(position(2), encoder(KEY, wall, sysid=2)))) is Drop.REPLAYED


def test_a_badly_signed_frame_does_not_move_its_stream_ahead() -> None:
    wall = Wall()
    checker = Signer(KEY, wall_clock=wall)
    ahead = frame(position(1), encoder(OTHER_KEY, Wall(WALL_S + 3600.0)))
    assert checker.check(parsed(ahead)) is Drop.BAD_SIGNATURE
    assert checker.check(parsed(frame(position(2), encoder(KEY, wall)))) is None


def test_each_stream_has_its_own_last_timestamp() -> None:
    wall = Wall()
    checker = Signer(KEY, wall_clock=wall)
    a = frame(position(1), encoder(KEY, wall, link_id=0))
    b = frame(position(1), encoder(KEY, wall, link_id=1))  # same timestamp, another link id
    c = frame(position(1), encoder(KEY, wall, sysid=2))
    assert [checker.check(parsed(x)) for x in (a, b, c)] == [None, None, None]


def test_start_timestamp_never_goes_back() -> None:
    now = timestamp_10us(WALL_S)
    assert start_timestamp(None, WALL_S) == now
    assert start_timestamp(now + 10**9, WALL_S) == now + 10**9 + RESTART_MARGIN_10US
    assert start_timestamp(now - 10**9, WALL_S) == now


def test_timestamp_store_round_trip_is_atomic(tmp_path: Path) -> None:
    store = TimestampStore(tmp_path / "ts")
    assert store.load() is None
    store.save(123456789)
    assert store.load() == 123456789
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ts"]  # no temporary left
    (tmp_path / "ts").write_text("garbage")
    assert store.load() is None


# --- the link -------------------------------------------------------------------------------


def feed_raw(wire: Wire, buf: bytes) -> None:
    wire.inbox.append(buf)
    os.write(wire._w, b"x")


async def test_the_link_takes_only_frames_signed_with_its_key(
    caplog: pytest.LogCaptureFixture,
) -> None:
    caplog.set_level(logging.WARNING)
    wire, clock, wall = Wire(), FakeClock(), Wall()
    autopilot = encoder(KEY, wall)
    async with link_on(Opener(wire), clock, signing_key=KEY, wall_clock=wall) as link:
        q = link.subscribe()
        feed_raw(wire, frame(position(100, north_m=1.0), autopilot))
        await until(lambda: link.stats.accepted == 1, "the signed position")
        good = frame(position(200, north_m=2.0), autopilot)
        forged = [
            frame(position(300, north_m=66.0), encoder(None, wall)),
            frame(position(301, north_m=66.0), encoder(OTHER_KEY, wall)),
            good,
            frame(position(302, north_m=66.0), encoder(KEY, wall), mavlink1=True),
        ]
        for buf in forged:
            feed_raw(wire, buf)
        feed_raw(wire, good)  # the replay of a frame already taken
        await until(lambda: link.stats.replayed == 1, "the replay")
        st = link.stats
        assert (st.unsigned, st.bad_signature, st.replayed, st.mavlink1) == (1, 1, 1, 1)
        positions = [m for m in drain(q) if isinstance(m, LocalPosition)]
        assert [p.pos_ned_m[0] for p in positions] == [1.0, 2.0]
        assert st.accepted == 2
        # logged once for the burst, again only after the period
        assert len(warnings_of(caplog, "the key does not sign")) == 1
        feed_raw(wire, frame(position(400), encoder(None, wall)))
        await until(lambda: link.stats.unsigned == 2, "another unsigned")
        assert len(warnings_of(caplog, "the key does not sign")) == 1
        clock.now_s += SIGNING_LOG_PERIOD_S
        feed_raw(wire, frame(position(401), encoder(None, wall)))
        await until(lambda: link.stats.unsigned == 3, "a third unsigned")
        lines = warnings_of(caplog, "the key does not sign")
        assert len(lines) == 2
        assert "dropped 6 frames" in lines[1] and "(5 since the last report)" in lines[1]


async def test_the_link_signs_what_it_sends() -> None:
    wire, clock, wall = Wire(), FakeClock(), Wall()
    async with link_on(Opener(wire), clock, signing_key=KEY, wall_clock=wall) as link:
        assert link.signed
        await until(lambda: wire.of_type("HEARTBEAT"), "the first HEARTBEAT")
        link.send_setpoint((0.1, 0.0, 0.0), yaw_rad=0.0)
    checker = Signer(KEY, wall_clock=wall)
    assert wire.sent
    assert [checker.check(m) for m in wire.sent] == [None] * len(wire.sent)


async def test_an_unsigned_link_takes_unsigned_frames_and_signs_nothing() -> None:
    wire, clock = Wire(), FakeClock()
    async with link_on(Opener(wire), clock) as link:
        assert not link.signed
        wire.feed(position(100))
        await until(lambda: link.stats.accepted == 1, "the position")
        await until(lambda: wire.of_type("HEARTBEAT"), "the first HEARTBEAT")
    assert all(not m.get_msgbuf()[2] & 0x01 for m in wire.sent)


async def test_a_restart_signs_past_every_timestamp_sent_before(tmp_path: Path) -> None:
    stamps = tmp_path / "mavlink-signing-timestamp"
    clock = FakeClock()
    wall = Wall()
    first = Wire()
    async with link_on(
        Opener(first), clock, signing_key=KEY, wall_clock=wall, timestamp_file=stamps
    ) as link:
        await until(lambda: stamps.exists(), "the first save")
        for _ in range(50):
            link.send_setpoint((0.1, 0.0, 0.0), yaw_rad=0.0)
    last_sent = max(int.from_bytes(m.get_msgbuf()[-12:-6], "little") for m in first.sent)
    assert TimestampStore(stamps).load() == last_sent + 1  # saved at close
    wall.now_s -= 3600.0  # the computer's clock went back an hour across the restart
    second = Wire()
    async with link_on(
        Opener(second), clock, signing_key=KEY, wall_clock=wall, timestamp_file=stamps
    ):
        await until(lambda: second.of_type("HEARTBEAT"), "the first HEARTBEAT after it")
    first_after = int.from_bytes(second.sent[0].get_msgbuf()[-12:-6], "little")
    assert first_after >= last_sent + RESTART_MARGIN_10US


# --- key files ------------------------------------------------------------------------------


def key_file(tmp_path: Path, data: bytes, mode: int = 0o600) -> Path:
    f = tmp_path / "signing.key"
    f.write_bytes(data)
    f.chmod(mode)
    return f


def config_naming(tmp_path: Path, key: Path | str) -> Path:
    cfg = tmp_path / "companion.toml"
    cfg.write_text(f'[mavlink]\nsigning_key_file = "{key}"\n')
    return cfg


def refusal(cfg: Path) -> str:
    with pytest.raises(ConfigError) as err:
        load_config(cfg)
    line = str(err.value)
    assert "\n" not in line
    assert line.startswith(f"{cfg}: mavlink.signing_key_file: ")
    return line


def test_a_good_key_file_is_read(tmp_path: Path) -> None:
    key = key_file(tmp_path, KEY)
    cfg = load_config(config_naming(tmp_path, key.name))
    assert cfg.mavlink.signing_key_file == key
    assert read_key(key) == KEY
    (tmp_path / "plain.toml").write_text("[mavlink]\n")
    assert load_config(tmp_path / "plain.toml").mavlink.signing_key_file is None


@pytest.mark.parametrize("size", [0, 31, 33, 64])
def test_a_key_file_of_the_wrong_size_is_refused(tmp_path: Path, size: int) -> None:
    key_file(tmp_path, b"k" * size)
    line = refusal(config_naming(tmp_path, "signing.key"))
    assert line.endswith(f"must hold exactly 32 bytes, it holds {size}")


@pytest.mark.parametrize("mode", [0o640, 0o604, 0o620, 0o602, 0o644])
def test_a_key_file_others_can_read_or_write_is_refused(tmp_path: Path, mode: int) -> None:
    key_file(tmp_path, KEY, mode)
    line = refusal(config_naming(tmp_path, "signing.key"))
    assert re.search(rf"by group or others \(mode {mode:04o}\); chmod 600 ", line)


def test_a_missing_key_file_is_refused(tmp_path: Path) -> None:
    line = refusal(config_naming(tmp_path, "nowhere.key"))
    assert line.endswith(f"no such file: {tmp_path / 'nowhere.key'}")


def test_a_generated_key_is_private_and_never_overwritten(tmp_path: Path) -> None:
    f = tmp_path / "new.key"
    key = write_new_key(f)
    assert len(key) == KEY_BYTES and f.read_bytes() == key
    assert f.stat().st_mode & 0o777 == 0o600
    with pytest.raises(ValueError, match="exists already"):
        write_new_key(f)
    assert f.read_bytes() == key


async def test_ten_thousand_forged_frames_none_delivered() -> None:
    """The issue's goal: 0 of 10 000 forged or unsigned frames acted on."""
    wire, clock, wall = Wire(), FakeClock(), Wall()
    forgers = [
        encoder(None, wall),
        encoder(OTHER_KEY, wall),
        encoder(OTHER_KEY, wall, link_id=3),
    ]
    recorded = frame(position(1, north_m=5.0), encoder(KEY, wall))
    async with link_on(Opener(wire), clock, signing_key=KEY, wall_clock=wall) as link:
        q = link.subscribe(maxsize=20000)
        feed_raw(wire, recorded)
        await until(lambda: link.stats.accepted == 1, "the one signed frame")
        n = 10_000
        for i in range(n):
            if i % 4 == 3:
                buf = recorded  # a replay
            elif i % 7 == 6:
                buf = frame(position(i, north_m=66.0), encoder(KEY, wall), mavlink1=True)
            else:
                buf = frame(position(i, north_m=66.0), forgers[i % 3])
            feed_raw(wire, buf)
            if i % 500 == 499:
                await until(lambda: not wire.inbox, "the link to read them")
        await until(lambda: not wire.inbox, "the link to read them all")
        st = link.stats
        assert st.accepted == 1
        assert st.unsigned + st.bad_signature + st.replayed + st.mavlink1 == n
        assert min(st.unsigned, st.bad_signature, st.replayed, st.mavlink1) > 0
        delivered = [m for m in drain(q) if isinstance(m, LocalPosition)]
        assert [p.pos_ned_m[0] for p in delivered] == [5.0]


def test_the_service_link_says_whether_it_is_signed(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    from fplir_companion.files.config import parse_config
    from fplir_companion.service.link import open_service_link, signing_timestamp_file

    caplog.set_level(logging.INFO, logger="fplir_companion.service.link")
    url = "udpin:127.0.0.1:14540"
    open_service_link(parse_config({}), url)  # not entered: nothing is opened
    key = key_file(tmp_path, KEY)
    cfg = parse_config(
        {"mavlink": {"signing_key_file": key.name}}, source="c.toml", base_dir=tmp_path
    )
    open_service_link(cfg, url, {"STATE_DIRECTORY": f"{tmp_path}:/elsewhere"})
    open_service_link(cfg, url, {})
    lines = [r.getMessage() for r in caplog.records]
    assert lines == [
        f"MAVLink link {url} is unsigned (mavlink.signing_key_file is not set)",
        f"MAVLink link {url} is signed with the key in {key}; signing timestamp kept in "
        f"{tmp_path / 'mavlink-signing-timestamp'}",
        f"MAVLink link {url} is signed with the key in {key}; signing timestamp not kept "
        "(no state directory)",
    ]
    assert signing_timestamp_file(parse_config({}), {}) is None
    key.chmod(0o644)  # loosened after the config was read: refused when the link is opened
    with pytest.raises(ConfigError, match=r"^c\.toml: mavlink\.signing_key_file: .*mode 0644"):
        open_service_link(cfg, url, {})
