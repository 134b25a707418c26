"""Telling an autopilot reboot from a late message, from the times the autopilot stamps.

Pure: every time is an argument. ``BootWatch.on_stamped`` judges each LOCAL_POSITION_NED and
ATTITUDE by its ``time_boot_ms`` against the last one delivered of its kind:

- not older: deliver;
- older by at most ``tolerance_ms``: a datagram overtaken by a newer one (UDP may reorder),
  dropped, so guidance never steps backwards in time;
- older by more: the autopilot started again (its clock restarted from 0).

``on_heartbeat`` calls a HEARTBEAT that follows a silence longer than ``heartbeat_timeout_s``
(receive time, the link's clock) a reboot too: the autopilot may have restarted before any
stamped message showed it, and after a silence that long the streams it was asked for are not
to be trusted either. Either way the watch forgets the old boot's times, so the next boot's
first messages are delivered and one reboot is reported once.
"""

from __future__ import annotations

import enum

#: How far back a stamped message may be and still be a late one of the same boot (ms). An
#: autopilot streams within about a second of its boot starting, and a reboot takes longer:
#: any jump back this large is a new boot.
REBOOT_TOLERANCE_MS = 1000


class Verdict(enum.Enum):
    """What to do with a stamped message."""

    DELIVER = "deliver"
    LATE = "late"
    REBOOT = "reboot"


class BootWatch:
    """Reboots and late messages of one autopilot (see the module's docstring).

    Parameters
    ----------
    heartbeat_timeout_s:
        A HEARTBEAT after a longer silence than this (s) is a reboot.
    tolerance_ms:
        Largest step back in ``time_boot_ms`` still taken for a late message (ms).
    """

    def __init__(self, heartbeat_timeout_s: float, tolerance_ms: int = REBOOT_TOLERANCE_MS) -> None:
        if not heartbeat_timeout_s > 0.0:
            raise ValueError(f"heartbeat_timeout_s must be > 0, got {heartbeat_timeout_s!r}")
        self.heartbeat_timeout_s = heartbeat_timeout_s
        self.tolerance_ms = tolerance_ms
        #: Reboots seen so far.
        self.boots = 0
        #: What showed the last reboot.
        self.reason = ""
        self._last_ms: dict[str, int] = {}
        self._last_heartbeat_s: float | None = None

    def on_stamped(self, kind: str, time_boot_ms: int) -> Verdict:
        """Judge a message of ``kind`` stamped ``time_boot_ms`` (see the module's docstring)."""
        last = self._last_ms.get(kind)
        if last is not None and time_boot_ms < last:
            if last - time_boot_ms <= self.tolerance_ms:
                return Verdict.LATE
            self._rebooted(f"{kind} time_boot_ms went back from {last} to {time_boot_ms} ms")
            self._last_ms[kind] = time_boot_ms
            return Verdict.REBOOT
        self._last_ms[kind] = time_boot_ms
        return Verdict.DELIVER

    def on_heartbeat(self, now_s: float) -> bool:
        """A HEARTBEAT received at ``now_s``; whether it ends a silence long enough to count as
        a reboot."""
        last, self._last_heartbeat_s = self._last_heartbeat_s, now_s
        if last is None or now_s - last <= self.heartbeat_timeout_s:
            return False
        self._rebooted(f"HEARTBEAT again after {now_s - last:.1f} s of silence")
        self._last_heartbeat_s = now_s
        return True

    def _rebooted(self, reason: str) -> None:
        self.boots += 1
        self.reason = reason
        self._last_ms.clear()
        # The new boot's heartbeat is not a second reboot after the old boot's silence.
        self._last_heartbeat_s = None
