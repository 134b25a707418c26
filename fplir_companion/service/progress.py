"""The service's progress on disk, so that a restart resumes (docs/architecture.md, "Restart and
resume"); the decisions themselves are ``mission.resume``'s.

- **Where**: ``state_directory``: systemd's ``$STATE_DIRECTORY`` (``StateDirectory=`` in the
  unit; the first of its colon-separated paths), else ``[service] state_directory``; neither:
  no progress is kept (one INFO line). The flight log will live in the same directory.
- **What**: ``progress.json`` there (``mission.resume.Progress``), replaced atomically: written
  to a temporary file in the same directory, flushed to the device (fsync), renamed over the
  old one (``os.replace``), the directory synced. A crash at any moment leaves the old file
  or the new one, never a mix.
- **When**: on every change of the segment flown and of the work cycle's step or phase; never
  per guidance step (the file is on flash). The write (about 1 kB; with its two fsyncs 7 ms
  median and 20 ms worst of 50 on the development machine's disk, an SD card can take longer)
  runs on one writer thread, in order, so guidance never waits for it. A completed path or cycle removes the file; a stop, a failsafe
  or a failure keeps it, so a restart picks up the step it stopped in.
- **Reading back** (``ProgressTracker.begin``, once per process): a file that is unreadable,
  from a newer schema, of another path or mission, or older than the autopilot's boot is
  ignored, with one WARNING naming the file and why, and the flight starts as without it.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import os
import tempfile
import time
from collections.abc import Callable, Mapping
from concurrent.futures import ThreadPoolExecutor
from dataclasses import replace
from pathlib import Path
from typing import Protocol

from fplir_companion.errors import LinkError, NoHeartbeat
from fplir_companion.files.config import CompanionConfig
from fplir_companion.mavlink.connection import MavlinkLink
from fplir_companion.mavlink.messages import ExtendedSysState, Heartbeat, LocalPosition
from fplir_companion.mission.cycle import CyclePhase, WorkCycle
from fplir_companion.mission.logic import MissionLogic, Phase
from fplir_companion.mission.resume import (
    Progress,
    ProgressError,
    ProgressKind,
    cycle_point,
    mismatch,
    older_than_boot,
    parse_progress,
    path_segment,
)

log = logging.getLogger("fplir_companion.service.progress")


class _Watchdog(Protocol):
    """The part of the systemd notifier (``service.contracts.Notifier``) used here."""

    def watchdog(self) -> None:
        """WATCHDOG=1."""


#: The progress file's name in the state directory.
PROGRESS_FILE = "progress.json"
#: Bound on the wait for the autopilot's HEARTBEAT and position when a progress file is there
#: (s of wall time): an autopilot that says nothing for this long after the service's restart
#: has rebooted (or is not there), and a progress from before is not resumed.
BEGIN_TIMEOUT_S = 5.0
#: Period of the watchdog pings while waiting (s), as the path service's.
_WATCHDOG_PERIOD_S = 0.25


def state_directory(cfg: CompanionConfig, environ: Mapping[str, str]) -> Path | None:
    """The service's state directory: ``$STATE_DIRECTORY`` (its first path), else
    ``[service] state_directory``, else None (no state kept)."""
    env = environ.get("STATE_DIRECTORY", "")
    first = env.split(":", 1)[0]
    if first:
        return Path(first)
    if cfg.service.state_directory is not None:
        return Path(cfg.service.state_directory)
    return None


def file_digest(*files: str | Path) -> str:
    """SHA-256 of the files' contents, in order (hex): what a progress is the progress of."""
    h = hashlib.sha256()
    for f in files:
        data = Path(f).read_bytes()
        h.update(len(data).to_bytes(8, "big"))
        h.update(data)
    return h.hexdigest()


class ProgressStore:
    """``progress.json`` in one directory: read, replaced atomically, removed."""

    def __init__(self, directory: Path) -> None:
        self.directory = directory
        self.path = directory / PROGRESS_FILE

    def read(self) -> Progress | None:
        """The saved progress; None when there is none.

        Raises
        ------
        ProgressError
            An unreadable, unparseable or newer-schema file (the reason).
        """
        try:
            text = self.path.read_text(encoding="utf-8")
        except FileNotFoundError:
            return None
        except (OSError, UnicodeDecodeError) as exc:
            raise ProgressError(f"cannot be read: {exc}") from exc
        try:
            doc = json.loads(text)
        except json.JSONDecodeError as exc:
            raise ProgressError(f"is not JSON ({exc})") from exc
        return parse_progress(doc)

    def write(self, progress: Progress) -> None:
        """Replace the file with ``progress``: temporary file, fsync, ``os.replace``, then the
        directory synced, so a crash at any point leaves the old content or the new."""
        data = json.dumps(progress.to_json(), indent=1, allow_nan=False).encode() + b"\n"
        self.directory.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=".progress.", suffix=".tmp", dir=self.directory)
        try:
            with os.fdopen(fd, "wb") as f:
                f.write(data)
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, self.path)
        except BaseException:
            with contextlib.suppress(OSError):
                os.unlink(tmp)
            raise
        self._sync_dir()

    def remove(self) -> None:
        """No progress kept any more (the path or cycle is complete)."""
        with contextlib.suppress(FileNotFoundError):
            self.path.unlink()
            self._sync_dir()

    def _sync_dir(self) -> None:
        dfd = os.open(self.directory, os.O_RDONLY | os.O_DIRECTORY)
        try:
            os.fsync(dfd)
        finally:
            os.close(dfd)


class ProgressTracker:
    """The progress of one ``run`` (a path or a mission's work cycle): loaded once at its start
    (``begin``), saved on every change of segment or step, removed when complete.

    Saving never blocks the caller: writes go, in order, to one writer thread. ``close`` waits
    for the last of them.
    """

    def __init__(self, store: ProgressStore, kind: ProgressKind, name: str, digest: str) -> None:
        self.store = store
        self.kind: ProgressKind = kind
        self.name = name
        self.digest = digest
        self._writer = ThreadPoolExecutor(max_workers=1, thread_name_prefix="progress")
        self._begun = False
        self._resumed: Progress | None = None
        self._segment: int | None = None
        self._pending_segment: int | None = None
        self._path_judged = False
        self._last: tuple[object, ...] | None = None
        self._current = Progress(kind, name, digest, 0, 0.0)
        self._finished = False
        self.write_errors = 0

    # --- start ---------------------------------------------------------------------------------

    async def begin(self, link: MavlinkLink, ntf: _Watchdog) -> Progress | None:
        """The saved progress to resume, judged once per process (later calls: the same).

        Waits, at most ``BEGIN_TIMEOUT_S`` and feeding the watchdog, for the autopilot's
        HEARTBEAT and a LOCAL_POSITION_NED: its clock says whether the progress is from this
        boot. Anything unusable is ignored with one WARNING naming the file and the reason.
        """
        if self._begun:
            return self._resumed
        self._begun = True
        where = str(self.store.path)
        try:
            saved = self.store.read()
        except ProgressError as exc:
            log.warning("progress %s ignored: %s", where, exc)
            return None
        if saved is None:
            log.info("no saved progress in %s: the %s starts from its beginning", where, self.kind)
            return None
        why = mismatch(saved, self.kind, self.name, self.digest)
        if why is not None:
            log.warning("progress %s ignored: %s", where, why)
            return None
        lp = await self._autopilot_clock(link, ntf)
        if lp is None:
            log.warning(
                "progress %s ignored: no autopilot HEARTBEAT and LOCAL_POSITION_NED within "
                "%g s to tell whether it rebooted since the save",
                where,
                BEGIN_TIMEOUT_S,
            )
            return None
        why = older_than_boot(saved, lp.time_boot_ms, time.time())
        if why is not None:
            log.warning("progress %s ignored: %s", where, why)
            return None
        self._resumed = saved
        self._current = replace(saved, boot_ms=lp.time_boot_ms, wall_s=time.time())
        seg = "-" if saved.segment is None else str(saved.segment + 1)
        if self.kind == "path":
            log.info("progress %s: path %s was at segment %s", where, self.name, seg)
        else:
            log.info(
                "progress %s: mission %s was at step %d %s (%s), segment %s",
                where,
                self.name,
                saved.step + 1,
                saved.step_key,
                saved.phase,
                seg,
            )
        return saved

    async def _autopilot_clock(self, link: MavlinkLink, ntf: _Watchdog) -> LocalPosition | None:
        deadline = time.monotonic() + BEGIN_TIMEOUT_S
        while time.monotonic() < deadline:
            ntf.watchdog()
            hb, lp = link.latest(Heartbeat), link.latest(LocalPosition)
            if hb is not None and lp is not None and link.flavour is not None:
                return lp
            with contextlib.suppress(TimeoutError, NoHeartbeat, LinkError):
                if link.flavour is None:
                    await link.wait_heartbeat(timeout_s=_WATCHDOG_PERIOD_S)
                else:
                    await link.wait_for(LocalPosition, timeout_s=_WATCHDOG_PERIOD_S)
        return None

    def set_flight_segment(self, segment: int | None) -> None:
        """The segment the work cycle's resumed flight starts at (``resume_cycle``)."""
        self._pending_segment = segment

    async def resume_flight(self, link: MavlinkLink, ntf: _Watchdog, logic: MissionLogic) -> None:
        """Before a flight's first position: give ``logic`` the segment to resume at, if any.

        A path: the saved segment, once, when the vehicle is armed in the control mode now
        (``mission.resume.path_segment``). A work cycle's flight: the segment ``resume_cycle``
        judged for the flight it resumed, once.
        """
        saved = await self.begin(link, ntf)
        if self.kind == "mission":
            logic.resume_segment, self._pending_segment = self._pending_segment, None
            return
        if saved is None or self._path_judged:
            return
        self._path_judged = True
        seg, why = path_segment(saved, logic.armed, logic.in_control_mode)
        if seg is None:
            log.info("progress %s: the path starts as usual: %s", self.store.path, why)
        logic.resume_segment = seg

    # --- saves ---------------------------------------------------------------------------------

    def on_flight(self, logic: MissionLogic, boot_ms: int) -> None:
        """After a guidance step: save when the segment flown changed; a path complete removes
        the file (a cycle's flight complete is the cycle's step, ``on_cycle``)."""
        if not self._begun:  # the saved progress is not read yet: keep it
            return
        if logic.phase == Phase.DONE:
            if self.kind == "path":
                self.complete()
            return
        seg = logic.current_segment
        if seg is None or seg == self._segment:
            return
        self._segment = seg
        self._save(replace(self._current, segment=seg), boot_ms)

    def on_cycle(self, cycle: WorkCycle, boot_ms: int) -> None:
        """After the work cycle moved: save its step and phase when they changed (a FAILED
        cycle keeps the step it failed in); DONE removes the file."""
        if not self._begun:  # the saved progress is not read yet: keep it
            return
        if cycle.phase == CyclePhase.DONE:
            self.complete()
            return
        if cycle.phase == CyclePhase.FAILED:
            return
        step = cycle.step
        key = (cycle.index, cycle.phase)
        if step is None or self._last == key:
            return
        self._last = key
        # A new step: its flight (if it is one) saves its own segment; a resumed flight's is
        # the one it resumes at.
        self._segment = self._pending_segment if cycle.phase == CyclePhase.FLY else None
        self._save(
            replace(
                self._current,
                segment=self._segment,
                step=cycle.index,
                step_key=step.key,
                phase=str(cycle.phase),
                done=tuple(s.key for s in cycle.steps[: cycle.index]),
                results=tuple(cycle.results),
                hover_accel_ne_m_s2=cycle.hover_accel_ne_m_s2,
            ),
            boot_ms,
        )

    def complete(self) -> None:
        """The path or cycle is complete: the progress file goes."""
        if self._finished:
            return
        self._finished = True
        self._submit(self.store.remove)

    def _save(self, progress: Progress, boot_ms: int) -> None:
        self._current = progress = replace(progress, boot_ms=boot_ms, wall_s=time.time())
        self._finished = False
        self._submit(lambda: self.store.write(progress))

    def _submit(self, job: Callable[[], None]) -> None:
        def run() -> None:
            try:
                job()
            except OSError as exc:
                self.write_errors += 1
                log.warning("progress %s not saved: %s", self.store.path, exc)

        self._writer.submit(run)

    def close(self) -> None:
        """Wait for the writes submitted so far."""
        self._writer.shutdown(wait=True)


def open_tracker(
    cfg: CompanionConfig,
    environ: Mapping[str, str],
    kind: ProgressKind,
    name: str,
    files: tuple[str | Path, ...],
) -> ProgressTracker | None:
    """The tracker of a ``run``, or None (one INFO line) when no state directory is set."""
    directory = state_directory(cfg, environ)
    if directory is None:
        log.info(
            "no state directory ($STATE_DIRECTORY or [service] state_directory in %s): "
            "progress is not kept, a restart starts the %s from its beginning",
            cfg.source,
            kind,
        )
        return None
    return ProgressTracker(ProgressStore(directory), kind, name, file_digest(*files))


async def resume_cycle(
    tracker: ProgressTracker, link: MavlinkLink, cycle: WorkCycle, ntf: _Watchdog
) -> str | None:
    """Resume ``cycle`` from the saved progress, if any applies (``mission.resume``): the
    ``resumed`` event's text, or None when it starts from its beginning."""
    saved = await tracker.begin(link, ntf)
    if saved is None:
        return None
    hb, lp = link.latest(Heartbeat), link.latest(LocalPosition)
    ext = link.latest(ExtendedSysState)
    fl = link.flavour
    assert hb is not None and lp is not None and fl is not None  # begin waited for them
    landed = -1 if ext is None else ext.landed_state
    point = cycle_point(saved, cycle.steps, hb.armed, fl.in_control(hb.custom_mode), landed)
    if isinstance(point, str):
        log.warning("progress %s ignored: %s", tracker.store.path, point)
        return None
    t_s = lp.time_boot_ms / 1000.0
    cycle.resume(t_s, point.step, point.phase, saved.results, saved.hover_accel_ne_m_s2)
    tracker.set_flight_segment(point.segment)
    return f"at step {point.step + 1}, {point.detail}, at t = {t_s:.3f} s (vehicle time)"
