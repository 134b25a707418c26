"""The systemd notify protocol (``sd_notify(3)``), without a dependency on libsystemd.

Under ``Type=notify`` systemd passes a unix datagram socket in ``NOTIFY_SOCKET`` (a path, or an
abstract socket written with a leading ``@``) and, with ``WatchdogSec=``, the watchdog period in
``WATCHDOG_USEC`` (for the process ``WATCHDOG_PID``, when set). The service sends

* ``EXTEND_TIMEOUT_USEC=<us>`` while it waits for the autopilot's first HEARTBEAT, with every
  watchdog ping: the start lasts as long as the wait does, and no longer than a few seconds
  after the wait stops (systemd's watchdog is not armed before READY=1),
* ``READY=1`` once per process, when the autopilot link is up,
* ``WATCHDOG=1`` from the control loop itself (``service.loop``), in every phase, at least
  twice per period, so that a stalled loop (not just a dead process) gets the service killed
  and restarted,
* ``STATUS=<text>`` with the mission phase (shown by ``systemctl status``),
* ``STOPPING=1`` once, when the process is about to exit (``run`` sends it).

Outside systemd (``NOTIFY_SOCKET`` unset) every call does nothing. A ``NOTIFY_SOCKET`` path
that is not a socket (a regular file, a directory, nothing) is a user's mistake ``check``
refuses in one line before anything flies. A failed send is counted in ``errors`` and never
raised: the control loop must not die because the manager went away.
"""

from __future__ import annotations

import os
import socket
import stat
from collections.abc import Mapping

from fplir_companion.errors import ConfigError


def _socket_address(raw: str) -> str | bytes | None:
    """The ``sendto`` address of a ``NOTIFY_SOCKET`` value, or ``None`` if it is not usable."""
    if raw.startswith("@"):
        # Abstract namespace: a leading NUL instead of the '@' (sd_notify(3)).
        return b"\0" + raw[1:].encode()
    if raw.startswith("/"):
        return raw
    # vsock: addresses (systemd >= 253, for VMs) are not for an onboard service.
    return None


def _watchdog_interval_s(env: Mapping[str, str]) -> float | None:
    """The watchdog period for this process (s), or ``None`` when there is none."""
    usec = env.get("WATCHDOG_USEC", "")
    if not usec.isdigit() or int(usec) == 0:
        return None
    pid = env.get("WATCHDOG_PID", "")
    if pid and (not pid.isdigit() or int(pid) != os.getpid()):
        # The watchdog belongs to another process (e.g. a wrapper that exec'd us was not us).
        return None
    return int(usec) / 1e6


class SystemdNotifier:
    """Send state changes to the service manager.

    Parameters
    ----------
    env:
        The environment to read ``NOTIFY_SOCKET``, ``WATCHDOG_USEC`` and ``WATCHDOG_PID`` from
        (default: ``os.environ``).

    Attributes
    ----------
    sent:
        Datagrams sent successfully.
    errors:
        Datagrams that could not be sent.
    """

    def __init__(self, env: Mapping[str, str] | None = None) -> None:
        environ: Mapping[str, str] = os.environ if env is None else env
        raw = environ.get("NOTIFY_SOCKET", "")
        self._raw = raw
        self._address = _socket_address(raw) if raw else None
        self._watchdog_s = _watchdog_interval_s(environ) if self._address is not None else None
        self._sock: socket.socket | None = None
        self.sent = 0
        self.errors = 0

    @classmethod
    def from_env(cls, env: Mapping[str, str] | None = None) -> SystemdNotifier:
        """The notifier for this process's environment (``os.environ`` by default)."""
        return cls(env)

    @property
    def enabled(self) -> bool:
        """Whether a notify socket was given."""
        return self._address is not None

    @property
    def watchdog_interval_s(self) -> float | None:
        """``WatchdogSec`` of the unit (s), or ``None``: send ``watchdog()`` at half of it."""
        return self._watchdog_s

    def check(self) -> None:
        """Refuse a ``NOTIFY_SOCKET`` path that is not a socket, before anything starts.

        Raises
        ------
        ConfigError
            The path does not exist, or is a regular file, a directory or anything but a
            socket (an abstract ``@name`` cannot be looked at and is taken as given).
        """
        if not isinstance(self._address, str):
            return
        try:
            mode = os.stat(self._address).st_mode
        except OSError as exc:
            raise ConfigError(
                "NOTIFY_SOCKET", "", f"{self._address}: {exc.strerror or exc}"
            ) from None
        if not stat.S_ISSOCK(mode):
            kind = (
                "a directory"
                if stat.S_ISDIR(mode)
                else "a regular file"
                if stat.S_ISREG(mode)
                else "not a socket"
            )
            raise ConfigError(
                "NOTIFY_SOCKET",
                "",
                f"{self._address} is {kind}, not the service manager's notify socket",
            )

    def ready(self) -> None:
        """``READY=1``: start-up is complete (the unit becomes active)."""
        self.notify("READY=1")

    def status(self, text: str) -> None:
        """``STATUS=text``: one line shown by ``systemctl status``."""
        self.notify("STATUS=" + " ".join(text.split()))

    def watchdog(self) -> None:
        """``WATCHDOG=1``: the control loop is alive."""
        self.notify("WATCHDOG=1")

    def extend_timeout(self, timeout_s: float) -> None:
        """``EXTEND_TIMEOUT_USEC``: the start (or stop) may take ``timeout_s`` more from now."""
        self.notify(f"EXTEND_TIMEOUT_USEC={round(timeout_s * 1e6)}")

    def stopping(self) -> None:
        """``STOPPING=1``: shutting down (systemd then waits for the exit)."""
        self.notify("STOPPING=1")

    def notify(self, message: str) -> bool:
        """Send one raw notify datagram; ``True`` if sent, ``False`` if disabled or failed."""
        if self._address is None:
            return False
        try:
            if self._sock is None:
                self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
                # A full socket buffer must not stall the control loop.
                self._sock.setblocking(False)
            self._sock.sendto(message.encode("utf-8"), self._address)
        except OSError:
            self.errors += 1
            return False
        self.sent += 1
        return True

    def close(self) -> None:
        """Release the socket (later calls open it again)."""
        if self._sock is not None:
            self._sock.close()
            self._sock = None
