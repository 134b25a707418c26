"""The raw MAVLink traffic as a tlog: what QGroundControl, MAVProxy and pymavlink read.

A tlog is a plain sequence of records, each an 8-byte big-endian unsigned count of
microseconds since the Unix epoch (UTC) followed by one MAVLink frame exactly as it crossed the
link (MAVLink 1 or 2, checksum and signature included). There is no header and no index, so a
file cut short by a power loss is readable up to its last whole record.
"""

from __future__ import annotations

import struct
from typing import BinaryIO

#: The record's timestamp: big-endian uint64, µs since the epoch.
_STAMP = struct.Struct(">Q")


class TlogWriter:
    """Appends tlog records to a binary stream.

    Parameters
    ----------
    stream:
        Where the records go (a file opened for binary writing); the caller closes it.
    """

    def __init__(self, stream: BinaryIO) -> None:
        self._stream = stream
        self.bytes_written = 0
        self.frames = 0

    def write(self, frame: bytes, time_us: int) -> int:
        """Append ``frame`` stamped ``time_us`` (µs since the epoch); the bytes written.

        Raises
        ------
        ValueError
            For an empty frame or a time outside 0 .. 2**64 - 1.
        OSError
            As the stream's ``write`` does (a full disk).
        """
        if not frame:
            raise ValueError("an empty MAVLink frame")
        if not 0 <= time_us < 1 << 64:
            raise ValueError(f"time {time_us} µs is outside a tlog's 64-bit stamp")
        record = _STAMP.pack(time_us) + bytes(frame)
        self._stream.write(record)
        self.bytes_written += len(record)
        self.frames += 1
        return len(record)

    def flush(self) -> None:
        """Hand what is buffered to the operating system."""
        self._stream.flush()
