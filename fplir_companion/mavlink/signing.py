"""MAVLink 2 message signing: signing what the link sends, judging what it receives.

A signed frame carries 13 bytes after its CRC: the link id (1 byte), a 48-bit timestamp in
10 µs units since 2015-01-01 00:00 UTC, and the first 6 bytes of SHA-256(key + the frame up to
and with the timestamp). With a key, the link accepts from the autopilot only frames that carry
a good signature with a timestamp newer than the last one seen on the same stream (link id,
sysid, compid); a stream not seen before is accepted when its timestamp is at most one minute
behind the current time (the MAVLink specification's rule: the wall clock's, or the newest
good timestamp received if that is later). Everything else is dropped:
``Drop`` says why. The streams' timestamps move only on a good signature, so frames signed
with another key cannot push a stream ahead and lock the autopilot out.

Outgoing timestamps are the wall clock's, never going back: at least one more than the last
one sent, and at least the newest good one received; on a start, at least the stored one plus
``RESTART_MARGIN_10US`` (``TimestampStore``), so a restart never reuses a timestamp the
autopilot has seen, even on a computer whose clock has no battery. That margin is left out of
the new streams' check: an autopilot that follows the service's timestamps (ArduPilot signs with
at least the newest one it received) but has not heard this run yet is not locked out by it.
"""

from __future__ import annotations

import contextlib
import enum
import hashlib
import hmac
import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from fplir_companion.files.keyfile import KEY_BYTES
from fplir_companion.mavlink._dialect import mavlink2

#: 2015-01-01 00:00 UTC in Unix seconds: the origin of signing timestamps.
EPOCH_2015_S = 1420070400
#: A new stream may be this far behind the link's own timestamp (10 µs units: one minute).
NEW_STREAM_WINDOW_10US = 60 * 100_000
#: Added to the stored timestamp on a start (10 µs units: one minute), more than the link can
#: advance between two saves (``SAVE_PERIOD_S``).
RESTART_MARGIN_10US = 60 * 100_000
#: How often the link stores its timestamp while it runs (s); and always when it closes.
SAVE_PERIOD_S = 10.0
#: Bytes of the signature block: link id, timestamp, signature.
SIGNATURE_BYTES = 13
_MAX_TIMESTAMP = (1 << 48) - 1
_STX_V1 = 0xFE
_IFLAG_SIGNED = 0x01


def timestamp_10us(wall_s: float) -> int:
    """The signing timestamp of a wall-clock time (Unix seconds): 10 µs units since 2015."""
    return max(0, int((wall_s - EPOCH_2015_S) * 100_000))


class Drop(enum.Enum):
    """Why a received frame was dropped by the signing check."""

    UNSIGNED = "unsigned"
    BAD_SIGNATURE = "bad_signature"
    REPLAYED = "replayed"
    MAVLINK1 = "mavlink1"


class _Signing(mavlink2.MAVLinkSigning):  # type: ignore[misc]
    """pymavlink's signing state with a timestamp that follows the wall clock.

    pymavlink signs with ``timestamp`` and adds one after each frame; reading it here gives at
    least the wall clock's time, so a link that sends little still signs with the current time
    (which a new stream's check on the other side needs).
    """

    def __init__(self, wall_clock: Callable[[], float]) -> None:
        self._wall_clock = wall_clock
        self._timestamp_10us = 0
        super().__init__()

    @property
    def timestamp(self) -> int:
        return max(self._timestamp_10us, timestamp_10us(self._wall_clock()))

    @timestamp.setter
    def timestamp(self, value: int) -> None:
        self._timestamp_10us = min(int(value), _MAX_TIMESTAMP)


class Signer:
    """The signing state of one link: the key, its outgoing timestamp, the streams heard.

    Parameters
    ----------
    key:
        The 32-byte secret key.
    link_id:
        The link id written into outgoing signatures.
    initial_timestamp_10us:
        The lowest timestamp to sign with (``start_timestamp``'s answer).
    wall_clock:
        Unix seconds, for the outgoing timestamps.
    """

    def __init__(
        self,
        key: bytes,
        *,
        link_id: int = 0,
        initial_timestamp_10us: int = 0,
        wall_clock: Callable[[], float] = time.time,
    ) -> None:
        if len(key) != KEY_BYTES:
            raise ValueError(f"a signing key has {KEY_BYTES} bytes, got {len(key)}")
        if not 0 <= link_id <= 255:
            raise ValueError(f"link_id must be 0..255, got {link_id}")
        self._key = bytes(key)
        self.state = _Signing(wall_clock)
        self.state.secret_key = self._key
        self.state.link_id = link_id
        self.state.sign_outgoing = True
        self.state.timestamp = initial_timestamp_10us
        self._wall_clock = wall_clock
        self._received_max_10us = 0
        self._streams: dict[tuple[int, int, int], int] = {}

    @property
    def timestamp_10us(self) -> int:
        """The next outgoing timestamp (the one to store)."""
        ts: int = self.state.timestamp
        return ts

    def install(self, encoder: Any) -> None:
        """Have a pymavlink ``MAVLink`` encoder sign every frame it packs with this state."""
        encoder.signing = self.state

    def check(self, msg: Any) -> Drop | None:
        """Judge one parsed frame: None when it is signed with the key and new, else why not."""
        buf = msg.get_msgbuf()
        if not buf or buf[0] == _STX_V1:
            return Drop.MAVLINK1
        if len(buf) < 10 + SIGNATURE_BYTES or not buf[2] & _IFLAG_SIGNED:
            return Drop.UNSIGNED
        signed = bytes(buf[:-6])
        expected = hashlib.sha256(self._key + signed).digest()[:6]
        if not hmac.compare_digest(expected, bytes(buf[-6:])):
            return Drop.BAD_SIGNATURE
        link_id = buf[-SIGNATURE_BYTES]
        ts = int.from_bytes(buf[-12:-6], "little")
        stream = (link_id, buf[5], buf[6])  # link id, sysid, compid of a MAVLink 2 header
        last = self._streams.get(stream)
        if last is None:
            now = max(timestamp_10us(self._wall_clock()), self._received_max_10us)
            if ts + NEW_STREAM_WINDOW_10US < now:
                return Drop.REPLAYED
        elif ts <= last:
            return Drop.REPLAYED
        self._streams[stream] = ts
        self._received_max_10us = max(self._received_max_10us, ts)
        if ts > self.state._timestamp_10us:
            self.state.timestamp = ts
        return None


def start_timestamp(stored_10us: int | None, wall_s: float) -> int:
    """The first outgoing timestamp: the wall clock's, or past the stored one if later."""
    now = timestamp_10us(wall_s)
    return now if stored_10us is None else max(now, stored_10us + RESTART_MARGIN_10US)


class TimestampStore:
    """The signing timestamp kept in a file (one decimal integer), replaced atomically."""

    def __init__(self, path: Path) -> None:
        self.path = path

    def load(self) -> int | None:
        """The stored timestamp, or None when there is none (or it does not parse)."""
        try:
            text = self.path.read_text(encoding="ascii").strip()
        except (OSError, UnicodeDecodeError):
            return None
        return int(text) if text.isdigit() else None

    def save(self, timestamp_10us: int) -> None:
        """Write the timestamp: a temporary file in the same folder, flushed, then renamed.

        Raises
        ------
        OSError
            If the folder cannot be written (the temporary file is removed).
        """
        tmp = self.path.with_name(f".{self.path.name}.tmp")
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        try:
            try:
                os.write(fd, f"{timestamp_10us}\n".encode("ascii"))
                os.fsync(fd)
            finally:
                os.close(fd)
            os.replace(tmp, self.path)
        except OSError:
            with contextlib.suppress(OSError):
                tmp.unlink()
            raise


__all__ = [
    "EPOCH_2015_S",
    "NEW_STREAM_WINDOW_10US",
    "RESTART_MARGIN_10US",
    "SAVE_PERIOD_S",
    "Drop",
    "Signer",
    "TimestampStore",
    "start_timestamp",
    "timestamp_10us",
]
