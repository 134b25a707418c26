"""Recordings as MCAP: ``watch --record FILE.mcap`` writes one, ``plot`` reads it, as it reads the
onboard flight log (``telemetry.flightlog``), which has the same topics
(``telemetry.logchannels``: ``/fplir/<vehicle_id>/state``, ``/guidance``, ``/events``,
``/path``, and ``/alive`` from a ground station). A JSON-lines recording is read by
``telemetry.ground``.

Reading needs the ``mcap`` package (the ``plot`` extra); writing uses foxglove-sdk, as the
service does.
"""

from __future__ import annotations

import json
import struct
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from fplir_companion.errors import ConfigError
from fplir_companion.telemetry.logchannels import LogChannels, log_to
from fplir_companion.telemetry.logsets import CHANNEL_SETS

#: ``McapRecorder.flush`` ends an MCAP chunk at most this often (s): ``watch`` flushes at
#: every redraw, and a chunk per redraw would make a file of tiny chunks.
FLUSH_PERIOD_S = 2.0


def _split(key: str) -> tuple[str, str] | None:
    parts = key.split("/")
    if len(parts) != 3 or parts[0] != "fplir" or not parts[1]:
        return None
    return parts[1], parts[2]


class McapRecorder:
    """``watch``'s recorder writing MCAP: every sample on the flight log's topics, at its
    receive time (UTC), with the flight log's JSON schemas; shared by zenoh threads.

    Parameters
    ----------
    path:
        The new file (an MCAP file cannot be appended to: an existing one is refused).
    clock_ns:
        UTC time (ns since the epoch) of a sample's arrival, the MCAP log time.

    Raises
    ------
    ConfigError
        ``--record``: the file exists or cannot be written.
    """

    def __init__(self, path: Path, clock_ns: Callable[[], int] = time.time_ns) -> None:
        import foxglove

        self.path = Path(path)
        self._clock_ns = clock_ns
        self._lock = threading.Lock()
        self._context = foxglove.Context()
        self._vehicles: dict[str, list[LogChannels]] = {}
        self._next_flush_s = time.monotonic() + FLUSH_PERIOD_S
        self.lines = 0
        if self.path.exists():
            raise ConfigError(
                "--record", "", f"{self.path} exists: an MCAP file cannot be appended to"
            )
        try:
            self._writer: Any = foxglove.open_mcap(self.path, context=self._context)
        except (OSError, RuntimeError) as exc:
            raise ConfigError("--record", "", f"cannot write {self.path}: {exc}") from exc

    def write(self, key: str, payload: Any) -> None:
        """Log ``payload`` (a decoded sample) of the zenoh ``key`` (``fplir/<id>/<kind>``);
        anything else is left out."""
        parsed = _split(key)
        if parsed is None or not isinstance(payload, dict):
            return
        vehicle, kind = parsed
        t_ns = self._clock_ns()
        with self._lock:
            sets = self._vehicles.get(vehicle)
            if sets is None:
                sets = [factory(self._context, vehicle) for factory in CHANNEL_SETS]
                self._vehicles[vehicle] = sets
            body = {k: v for k, v in payload.items() if k != "vehicle_id"}
            try:
                if not log_to(sets, kind, body, t_ns):
                    return
            except (TypeError, ValueError):
                return
            self.lines += 1

    def flush(self) -> None:
        """End the current chunk, at most every ``FLUSH_PERIOD_S``."""
        now_s = time.monotonic()
        with self._lock:
            if now_s < self._next_flush_s:
                return
            self._next_flush_s = now_s + FLUSH_PERIOD_S
            self._writer.flush()

    def close(self) -> None:
        """Finish the file (its summary, so that readers can seek)."""
        with self._lock:
            self._writer.close()


def mcap_records(path: Path) -> Iterator[tuple[str, Any]]:
    """Every message of an MCAP recording or flight log as (zenoh key, decoded JSON payload),
    in log-time order; a message that is not JSON has payload None.

    A file cut short (the robot lost power before the log was finished) is read up to its
    last whole record.

    Raises
    ------
    ConfigError
        Naming the file when it cannot be read or is not MCAP.
    """
    from mcap.exceptions import EndOfFile, McapError
    from mcap.reader import NonSeekingReader, make_reader

    try:
        stream = path.open("rb")
    except OSError as exc:
        raise ConfigError(str(path), "", f"cannot read the file: {exc}") from exc
    with stream:
        try:
            messages = list(make_reader(stream).iter_messages(log_time_order=True))
        except (McapError, struct.error, ValueError):
            stream.seek(0)
            messages = []
            try:
                messages.extend(NonSeekingReader(stream).iter_messages(log_time_order=False))
            except EndOfFile:
                pass  # cut short: what it holds
            except (McapError, struct.error, ValueError) as exc:
                raise ConfigError(str(path), "", f"not an MCAP file: {exc}") from exc
    for _, channel, message in messages:
        if channel.message_encoding != "json":
            continue  # the 3-D scene's channels (protobuf): Foxglove's, not a payload
        try:
            payload = json.loads(message.data)
        except (UnicodeDecodeError, ValueError):
            payload = None
        yield channel.topic.lstrip("/"), payload
