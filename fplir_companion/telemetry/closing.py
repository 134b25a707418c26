"""Closing zenoh sessions within a bound, and a process exit that does not wait on one.

zenoh's Python binding runs in native threads. Closing a session usually takes milliseconds,
but on a loaded host it has been seen to take longer than the command's own bound (a ``watch``
not ending 10 s after Ctrl-C; a service whose telemetry worker was still inside the close when
the interpreter finalized, which aborts the process: "FATAL: exception not rethrown", exit -6,
after a clean stop). So:

- ``close_within`` runs a close in a daemon thread and waits for it at most ``timeout_s``; one
  that has not returned by then is logged and remembered;
- ``track`` remembers a worker thread of ours that a bounded join left running;
- ``exit_code`` (the command's last step) gives every remembered thread ``EXIT_WAIT_S`` more to
  end, and if one still runs, flushes the standard streams and ends the process with the exit
  code without finalizing the interpreter (``os._exit``): nothing of the run is lost, it has
  all been written, and no finalization races native code.
"""

from __future__ import annotations

import contextlib
import logging
import os
import sys
import threading
import time
from collections.abc import Callable

log = logging.getLogger("fplir_companion.telemetry.closing")

#: How much longer the process waits at its exit for closes and workers still running (s).
EXIT_WAIT_S = 3.0

_lock = threading.Lock()
_running: list[threading.Thread] = []


def track(thread: threading.Thread) -> None:
    """Remember ``thread`` (a worker a bounded join left running) for ``exit_code``."""
    if thread.is_alive():
        with _lock:
            _running.append(thread)


def close_within(close: Callable[[], None], timeout_s: float, what: str) -> bool:
    """Run ``close`` in a daemon thread, waiting at most ``timeout_s``; whether it returned
    (an exception it raised is logged and counts as returned)."""
    done = threading.Event()

    def run() -> None:
        try:
            close()
        except Exception as exc:  # a close that fails is no reason to stay open
            log.warning("%s: close failed: %s", what, exc)
        finally:
            done.set()

    thread = threading.Thread(target=run, name=f"close-{what}", daemon=True)
    thread.start()
    if done.wait(timeout_s):
        return True
    log.warning("%s: not closed within %.1f s; the process will not wait for it", what, timeout_s)
    track(thread)
    return False


def still_running() -> list[threading.Thread]:
    """The remembered threads still alive."""
    with _lock:
        _running[:] = [t for t in _running if t.is_alive()]
        return list(_running)


def exit_code(rc: int, wait_s: float = EXIT_WAIT_S) -> int:
    """``rc``, once every remembered thread has ended (at most ``wait_s`` more); if one has not,
    the standard streams are flushed and the process ends here with ``rc`` (module doc)."""
    end_s = time.monotonic() + wait_s
    for thread in still_running():
        thread.join(max(0.0, end_s - time.monotonic()))
    left = still_running()
    if not left:
        return rc
    log.warning(
        "exiting with %s still in native code: the interpreter is not finalized",
        ", ".join(t.name for t in left),
    )
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):
            stream.flush()
    logging.shutdown()
    os._exit(rc)
