"""The onboard flight log: every state, guidance output (its setpoint included), event, the
planned path and (once the service hands them over) every setpoint as sent, written as MCAP
files in the service's state directory, and on request the raw MAVLink traffic as a tlog
beside each.

The service publishes through ``FlightLog`` as through the zenoh publisher (a
``TelemetrySink``), so the same rule holds: logging never slows guidance down, and a log that
cannot be written never stops it. The caller's thread only stamps the message with the UTC time
and appends it to a bounded queue; when the queue is full the message is dropped and counted.
One writer thread owns every file: it drains the queue onto the channels of its own
``foxglove.Context`` (``telemetry.logchannels``), whose MCAP sink writes the current file.

Files
-----
``<vehicle_id>-<UTC start, YYYYMMDDTHHMMSSZ>-<sequence>.mcap`` (and ``.tlog``), the sequence
counted from 001 in each run (``telemetry.logfiles``). A new file is started once the current one passes
``max_file_bytes``; the planned path is logged again at the start of every file, so each one
replays on its own. The oldest files of the directory (earlier runs' included) are removed so
that the total stays within ``max_total_bytes``, room kept for the file being written.

Faults
------
A directory that cannot be created or written, a full disk, any write that fails: one ERROR
line naming the file and the reason (logger ``fplir_companion.telemetry.flightlog``), the log
turns itself off (``stats()["on"]`` 0, ``errors`` counted) and every later message is counted
as dropped. The flight goes on. ``close`` says in one line what was written and lost.
"""

from __future__ import annotations

import contextlib
import logging
import math
import threading
import time
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, BinaryIO

from fplir_companion.telemetry.logchannels import (
    EVENTS,
    GUIDANCE,
    PATH,
    SCENE_PLAN,
    SETPOINT,
    STATE,
    LogChannels,
    log_to,
)
from fplir_companion.telemetry.logfiles import CountedFile, file_name, remove_oldest
from fplir_companion.telemetry.logsets import CHANNEL_SETS, ChannelSetFactory
from fplir_companion.telemetry.tlog import TlogWriter

log = logging.getLogger("fplir_companion.telemetry.flightlog")

#: Opens a new log file for binary writing; raises ``OSError`` (``FileExistsError`` when the
#: name is taken). A seam for the tests: a full disk, a writer that is held up.
FileOpener = Callable[[Path], BinaryIO]

#: The queue's kinds: those of the channels, and the raw MAVLink frames of the tlog.
_PLAN, _STATE, _GUIDANCE, _EVENT, _SETPOINT = PATH, STATE, GUIDANCE, EVENTS, SETPOINT
_RAW = "raw"


def _open_new(path: Path) -> BinaryIO:
    return path.open("xb")


@dataclass(frozen=True, slots=True)
class LogOptions:
    """Sizing and timing of a flight log.

    Attributes
    ----------
    tlog:
        Also write the raw MAVLink frames handed to ``on_raw`` as a tlog beside each MCAP file.
    capacity:
        Messages queued while the writer is behind; past it, new ones are dropped (counted).
    flush_period_s:
        At most this long (s) between two flushes of the files to the operating system: what a
        power cut can lose. Each flush ends an MCAP chunk, so shorter is larger.
    close_timeout_s:
        Upper bound of ``close()`` (s): the queue written out, the files finished.
    drain_period_s:
        The writer takes what is queued this often (s), or sooner once the queue is half full:
        one wake-up per batch, not one per message, so that it takes the interpreter from the
        service's thread seldom.
    """

    tlog: bool = False
    capacity: int = 4096
    flush_period_s: float = 5.0
    close_timeout_s: float = 5.0
    drain_period_s: float = 0.05


class _LogOff(Exception):
    """The log cannot go on; the message is the ERROR line's reason."""


class _Files:
    """One MCAP file (and its tlog) being written: the foxglove writer over a counted file."""

    def __init__(self, mcap_path: Path, mcap: CountedFile, writer: Any) -> None:
        self.mcap_path = mcap_path
        self.mcap = mcap
        self.writer = writer
        self.tlog_path: Path | None = None
        self.tlog_stream: BinaryIO | None = None
        self.tlog: TlogWriter | None = None

    @property
    def size_bytes(self) -> int:
        """The larger of the two files (each is held to ``max_file_bytes``)."""
        return max(self.mcap.bytes_written, self.tlog.bytes_written if self.tlog else 0)

    def check(self) -> None:
        """Raise ``_LogOff`` for the first failed write of either file."""
        if self.mcap.error is not None:
            raise _LogOff(f"cannot write {self.mcap_path}: {_reason(self.mcap.error)}")


def _reason(exc: BaseException) -> str:
    if isinstance(exc, OSError) and exc.strerror:
        return exc.strerror
    return str(exc) or type(exc).__name__


class FlightLog:
    """A ``TelemetrySink`` writing MCAP files (module doc).

    Parameters
    ----------
    directory:
        Where the files go (created if missing): the service's state directory.
    vehicle_id:
        Added to every message and to the file names.
    max_file_bytes:
        A new file once the current one passes this size.
    max_total_bytes:
        The oldest log files of ``directory`` are removed to keep their total within this; at
        least twice ``max_file_bytes``.
    plan:
        The ``path`` message (``logchannels.plan_payload``), logged at the start of every file.
    options:
        Queue size, flush period, tlog.
    clock_ns:
        UTC time (ns since the epoch): the MCAP log times and the file names.
    open_file:
        Opens a new file (a seam for the tests).
    channel_sets:
        What the messages are logged through (``logsets.CHANNEL_SETS``).

    Raises
    ------
    ValueError
        For sizes that are not positive, or a total below twice the file size.
    """

    def __init__(
        self,
        directory: Path,
        vehicle_id: str,
        max_file_bytes: int,
        max_total_bytes: int,
        *,
        plan: Mapping[str, Any] | None = None,
        options: LogOptions | None = None,
        clock_ns: Callable[[], int] = time.time_ns,
        open_file: FileOpener = _open_new,
        channel_sets: Sequence[ChannelSetFactory] = CHANNEL_SETS,
    ) -> None:
        if max_file_bytes < 1 or max_total_bytes < 2 * max_file_bytes:
            raise ValueError(
                f"max_file_bytes {max_file_bytes} and max_total_bytes {max_total_bytes}: "
                "the total must be at least twice the file size"
            )
        self.directory = Path(directory)
        self.vehicle_id = vehicle_id
        self.max_file_bytes = max_file_bytes
        self.max_total_bytes = max_total_bytes
        self._opts = options or LogOptions()
        if self._opts.capacity < 1:
            raise ValueError("capacity must be at least 1")
        self._clock_ns = clock_ns
        self._open_file = open_file
        self._channel_sets = tuple(channel_sets)
        # MCAP chunks small enough that a file passes its size by little before it is rotated,
        # and that compressing one, which the foxglove writer does holding the interpreter
        # lock, is a millisecond or two of the event loop's time (bench/bench_flightlog.py).
        self._chunk_bytes = max(4096, min(1 << 18, max_file_bytes // 16))
        self._wake_at = max(1, self._opts.capacity // 2)
        self._cv = threading.Condition()
        self._queue: deque[tuple[str, int, Any]] = deque()
        self._status: dict[str, Any] = {}
        self._written = 0
        self._dropped = 0
        self._errors = 0
        self._files_opened = 0
        self._on = True
        self._stopping = False
        self._closed = False
        self._flush_deadline_s = math.inf
        self._paths: list[Path] = []
        if plan is not None:
            self._queue.append((_PLAN, self._clock_ns(), dict(plan)))
        self._thread = threading.Thread(
            target=self._run, name=f"flightlog-{vehicle_id}", daemon=True
        )
        self._thread.start()

    # ---------------------------------------------------------------- caller side (never blocks)

    def publish_state(self, payload: dict[str, Any]) -> None:
        """Queue a ``state`` for ``/fplir/<vehicle_id>/state``."""
        self._enqueue(_STATE, payload)

    def publish_guidance(self, payload: dict[str, Any]) -> None:
        """Queue a ``guidance`` sample (with its setpoint) for ``/fplir/<vehicle_id>/guidance``."""
        self._enqueue(_GUIDANCE, payload)

    def publish_event(self, payload: dict[str, Any]) -> None:
        """Queue an event for ``/fplir/<vehicle_id>/events``."""
        self._enqueue(_EVENT, payload)

    def publish_setpoint(self, payload: dict[str, Any]) -> None:
        """Queue a setpoint as sent (``t_s``, ``vel_ned_m_s``, ``accel_ned_m_s2``, ``yaw_rad``,
        ``brake``) for ``/fplir/<vehicle_id>/setpoint``: every one, after the limits, brakes
        included (the ``guidance`` payload has guidance's own, at the telemetry rate)."""
        self._enqueue(_SETPOINT, payload)

    def log_plan(self, plan: Mapping[str, Any]) -> None:
        """Queue a new plan for ``/fplir/<vehicle_id>/path`` (and the start of later files)."""
        self._enqueue(_PLAN, plan)

    def set_plan(self, plan: dict[str, Any]) -> None:
        """Queue the live view's ``plan`` payload (``telemetry.plan``): the 3-D scene's path,
        conductors and towers, as a ground station's Foxglove view draws them."""
        self._enqueue(SCENE_PLAN, plan)

    def on_raw(self, frame: bytes) -> None:
        """Queue one raw MAVLink frame, in or out, for the tlog (ignored without ``tlog``)."""
        if self._opts.tlog:
            self._enqueue(_RAW, frame)

    def set_status(self, status: dict[str, Any]) -> None:
        """Keep the service's status: written into each file's metadata when it is finished."""
        with self._cv:
            self._status = status

    def stats(self) -> dict[str, int]:
        """``written``, ``dropped``, ``errors``, ``queued``, ``files`` (opened) and ``on`` (0/1)."""
        with self._cv:
            return {
                "written": self._written,
                "dropped": self._dropped,
                "errors": self._errors,
                "queued": len(self._queue),
                "files": self._files_opened,
                "on": int(self._on),
            }

    @property
    def paths(self) -> list[Path]:
        """The MCAP files this log has opened, in order (removed ones included)."""
        with self._cv:
            return list(self._paths)

    def close(self) -> None:
        """Write out the queue, finish the files, stop the writer; bounded by the options'
        ``close_timeout_s``; idempotent. Says in one line what was written and lost."""
        with self._cv:
            if self._closed:
                return
            self._closed = True
            self._stopping = True
            self._flush_deadline_s = time.monotonic() + 0.8 * self._opts.close_timeout_s
            self._cv.notify_all()
        self._thread.join(self._opts.close_timeout_s)
        with self._cv:
            self._dropped += len(self._queue)
            self._queue.clear()
            written, dropped, errors = self._written, self._dropped, self._errors
            files, on = self._files_opened, self._on
        line = (
            f"flight log: {written} messages in {files} file(s) in {self.directory}; "
            f"{dropped} dropped, {errors} errors"
        )
        # Messages lost by a log that ran are news; those of a log turned off were announced
        # by its ERROR line, which stays the one line the operator must read.
        if on and (dropped or errors):
            log.warning("%s", line)
        else:
            log.info("%s", line)

    def _enqueue(self, kind: str, payload: Any) -> None:
        try:
            item = (kind, self._clock_ns(), bytes(payload) if kind == _RAW else dict(payload))
        except Exception:
            with self._cv:
                self._errors += 1
            return
        with self._cv:
            if not self._on or self._closed or len(self._queue) >= self._opts.capacity:
                self._dropped += 1
                return
            self._queue.append(item)
            if len(self._queue) == self._wake_at:
                self._cv.notify()

    # ---------------------------------------------------------------- writer thread

    def _run(self) -> None:
        files: list[_Files | None] = [None]
        try:
            import foxglove

            ctx = foxglove.Context()
            sets = [factory(ctx, self.vehicle_id) for factory in self._channel_sets]
            self._prepare_directory()
            files[0] = self._open_next(ctx)
            self._drain(ctx, sets, files)
        except _LogOff as exc:
            self._turn_off(str(exc))
        except Exception as exc:  # the log's own fault: it must not take anything else down
            self._turn_off(f"{type(exc).__name__}: {_reason(exc)}")
        finally:
            current = files[0]
            if current is not None:
                try:
                    self._finish(current)
                except _LogOff as exc:
                    self._turn_off(str(exc))

    def _turn_off(self, reason: str) -> None:
        with self._cv:
            if not self._on:
                return
            self._on = False
            self._errors += 1
            lost = len(self._queue)
            self._dropped += lost
            self._queue.clear()
        log.error(
            "flight log off: %s; guidance goes on, nothing more is logged (%d queued lost)",
            reason,
            lost,
        )

    def _prepare_directory(self) -> None:
        try:
            self.directory.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise _LogOff(f"cannot use {self.directory} as its directory: {_reason(exc)}") from exc
        if not self.directory.is_dir():
            raise _LogOff(f"cannot use {self.directory} as its directory: not a directory")
        self._apply_cap(keep=None)

    def _drain(self, ctx: Any, sets: list[LogChannels], files: list[_Files | None]) -> None:
        plan: Mapping[str, Any] | None = None
        next_flush_s = time.monotonic() + self._opts.flush_period_s
        while True:
            with self._cv:
                wake_s = min(next_flush_s, time.monotonic() + self._opts.drain_period_s)
                self._cv.wait_for(
                    lambda: len(self._queue) >= self._wake_at or self._stopping,
                    timeout=max(0.0, wake_s - time.monotonic()),
                )
                if self._stopping and (
                    not self._queue or time.monotonic() >= self._flush_deadline_s
                ):
                    return
                batch = list(self._queue)
                self._queue.clear()
            written = errors = 0
            try:
                for kind, t_ns, payload in batch:
                    current = files[0]
                    assert current is not None
                    if kind == _PLAN:
                        plan = payload
                    ok = self._write(current, sets, kind, t_ns, payload)
                    current.check()
                    written += ok
                    errors += not ok
                    if current.size_bytes > self.max_file_bytes:
                        files[0] = None
                        self._finish(current)
                        files[0] = fresh = self._open_next(ctx)
                        if plan is not None:
                            # At the time of the last message of the file before: no later
                            # than anything of this one, so that it replays first.
                            self._write(fresh, sets, _PLAN, t_ns, plan)
            finally:
                with self._cv:
                    self._written += written
                    self._errors += errors
                    # What a fault left unwritten is lost: counted, so that the numbers add up.
                    self._dropped += len(batch) - written - errors
            if time.monotonic() >= next_flush_s:
                current = files[0]
                assert current is not None
                self._flush(current)
                next_flush_s = time.monotonic() + self._opts.flush_period_s

    def _write(
        self, files: _Files, sets: list[LogChannels], kind: str, t_ns: int, payload: Any
    ) -> bool:
        """One message onto every channel set (or the tlog); whether it was written. A payload
        JSON cannot hold is counted as an error, not a fault of the log."""
        try:
            if kind == _RAW:
                tlog = self._open_tlog(files)
                try:
                    tlog.write(payload, t_ns // 1000)
                except OSError as exc:
                    raise _LogOff(f"cannot write {files.tlog_path}: {_reason(exc)}") from exc
                return True
            log_to(sets, kind, payload, t_ns)
        except (TypeError, ValueError):
            return False
        return True

    def _flush(self, files: _Files) -> None:
        files.writer.flush()
        files.check()
        if files.tlog is not None:
            try:
                files.tlog.flush()
            except OSError as exc:
                raise _LogOff(f"cannot write {files.tlog_path}: {_reason(exc)}") from exc

    def _open_next(self, ctx: Any) -> _Files:
        """Open the next MCAP file (and tlog), after making room for it under the cap."""
        from foxglove import open_mcap
        from foxglove.mcap import MCAPWriteOptions

        t_ns = self._clock_ns()
        seq = self._files_opened + 1
        while True:
            path = self.directory / file_name(self.vehicle_id, t_ns, seq)
            try:
                stream = self._open_file(path)
            except FileExistsError:
                seq += 1  # a run started within the same second as an earlier one
                if seq > 99999:
                    raise _LogOff(f"cannot name a file in {self.directory}") from None
                continue
            except OSError as exc:
                raise _LogOff(f"cannot write {path}: {_reason(exc)}") from exc
            break
        counted = CountedFile(stream)
        options = MCAPWriteOptions(chunk_size=self._chunk_bytes)
        writer = open_mcap(counted, context=ctx, writer_options=options)
        files = _Files(path, counted, writer)
        with self._cv:
            self._files_opened += 1
            self._paths.append(path)
        files.check()
        self._apply_cap(keep=path.stem)
        return files

    def _open_tlog(self, files: _Files) -> TlogWriter:
        """The tlog beside ``files``' MCAP file, opened with its first frame (no empty tlog
        where the link hands over none)."""
        if files.tlog is None:
            tlog_path = files.mcap_path.with_suffix(".tlog")
            try:
                files.tlog_stream = self._open_file(tlog_path)
            except OSError as exc:
                raise _LogOff(f"cannot write {tlog_path}: {_reason(exc)}") from exc
            files.tlog_path = tlog_path
            files.tlog = TlogWriter(files.tlog_stream)
        return files.tlog

    def _finish(self, files: _Files) -> None:
        """Close the files: the MCAP summary, with the log's counters and the last status as
        metadata."""
        with self._cv:
            counters = {
                "vehicle_id": self.vehicle_id,
                "written": str(self._written),
                "dropped": str(self._dropped),
                "errors": str(self._errors),
            }
            status = {str(k): str(v) for k, v in self._status.items()}
        try:
            if files.mcap.error is None:
                files.writer.write_metadata("fplir.flight_log", counters)
                files.writer.write_metadata("fplir.status", status)
            files.writer.close()
        except RuntimeError as exc:  # the foxglove writer's I/O error, already kept below
            files.mcap.error = files.mcap.error or OSError(str(exc))
        finally:
            files.mcap.close()
            if files.tlog_stream is not None:
                with contextlib.suppress(OSError):
                    files.tlog_stream.close()
        files.check()

    def _apply_cap(self, keep: str | None) -> None:
        """Remove the oldest log files of the directory until they leave room, within
        ``max_total_bytes``, for the file being written (``keep``, the stem) to grow to its
        size (and its tlog, and the few chunks and summary it may pass it by)."""
        per_file = self.max_file_bytes + 2 * self._chunk_bytes + self.max_file_bytes // 8
        room = per_file * (2 if self._opts.tlog else 1)
        try:
            removed = remove_oldest(self.directory, keep, room, self.max_total_bytes)
        except OSError as exc:
            listing = exc.filename in (None, str(self.directory))
            what = f"list {self.directory}" if listing else f"remove {exc.filename}"
            raise _LogOff(f"cannot {what} to stay under the cap: {_reason(exc)}") from exc
        for p in removed:
            log.info(
                "flight log: removed %s (the total is kept under %d bytes)",
                p.name,
                self.max_total_bytes,
            )
