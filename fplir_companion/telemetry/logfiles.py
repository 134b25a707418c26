"""The flight log's files on disk: their names, the file the MCAP writer writes through, and
the cap on their total size.

``<vehicle_id>-<UTC start, YYYYMMDDTHHMMSSZ>-<sequence>.mcap`` (and ``.tlog`` beside it): the
names sort by time, then sequence, so the oldest is found by name alone, and nothing else in
the directory (the service's other state) is ever taken for a log file.
"""

from __future__ import annotations

import re
from datetime import UTC, datetime
from pathlib import Path
from typing import BinaryIO

#: The file names the flight log writes, and removes when over the cap.
NAME_RE = re.compile(r"^(?P<vid>[A-Za-z0-9_-]+)-(?P<ts>\d{8}T\d{6}Z)-(?P<seq>\d{3,})\.(mcap|tlog)$")


def file_name(vehicle_id: str, t_ns: int, seq: int, suffix: str = ".mcap") -> str:
    """The name of ``vehicle_id``'s file number ``seq`` started at UTC ``t_ns``."""
    stamp = datetime.fromtimestamp(t_ns / 1e9, UTC).strftime("%Y%m%dT%H%M%SZ")
    return f"{vehicle_id}-{stamp}-{seq:03d}{suffix}"


def log_files(directory: Path) -> list[tuple[Path, int]]:
    """The log files of ``directory`` with their sizes (bytes), oldest first.

    Raises
    ------
    OSError
        When the directory cannot be listed.
    """
    found: list[tuple[tuple[str, int, str], Path, int]] = []
    for p in directory.iterdir():
        m = NAME_RE.match(p.name)
        if m is None:
            continue
        try:
            if not p.is_file():
                continue
            size = p.stat().st_size
        except OSError:
            continue  # gone meanwhile
        found.append(((m["ts"], int(m["seq"]), p.name), p, size))
    found.sort()
    return [(p, size) for _, p, size in found]


def remove_oldest(
    directory: Path, keep: str | None, room_bytes: int, max_total_bytes: int
) -> list[Path]:
    """Remove the oldest log files of ``directory`` (never those of the stem ``keep``, being
    written) until they and ``room_bytes`` fit in ``max_total_bytes``; the files removed.

    Raises
    ------
    OSError
        When the directory cannot be listed or a file cannot be removed (its ``filename``).
    """
    older = [(p, size) for p, size in log_files(directory) if p.stem != keep]
    total = sum(size for _, size in older)
    removed: list[Path] = []
    for p, size in older:
        if total + room_bytes <= max_total_bytes:
            break
        p.unlink()
        total -= size
        removed.append(p)
    return removed


class CountedFile:
    """The MCAP writer's file: knows its size, and keeps the first ``OSError`` instead of
    raising it into the foxglove writer (which would warn once per message); the writer thread
    checks ``error`` after every call and turns the log off. After an error it only keeps
    count of the position, so that the writer, which is then only finished, stays consistent.
    """

    def __init__(self, stream: BinaryIO) -> None:
        self._stream = stream
        self._pos = 0
        self.bytes_written = 0  # the file's size: the end of what was written
        self.error: OSError | None = None

    def _failed(self, exc: OSError) -> None:
        self.error = self.error or exc

    def write(self, data: bytes | bytearray) -> int:
        if self.error is None:
            try:
                self._stream.write(data)
            except OSError as exc:
                self._failed(exc)
        self._pos += len(data)
        self.bytes_written = max(self.bytes_written, self._pos)
        return len(data)

    def seek(self, offset: int, whence: int = 0) -> int:
        base = (0, self._pos, self.bytes_written)[whence]
        target = base + offset
        if self.error is None:
            try:
                target = self._stream.seek(offset, whence)
            except OSError as exc:
                self._failed(exc)
        self._pos = target
        return target

    def flush(self) -> None:
        if self.error is None:
            try:
                self._stream.flush()
            except OSError as exc:
                self._failed(exc)

    def close(self) -> None:
        try:
            self._stream.close()
        except OSError as exc:
            self._failed(exc)
