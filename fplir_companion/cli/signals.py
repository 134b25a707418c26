"""The commands' stop: SIGINT and SIGTERM set one ``asyncio.Event``, on which the service brakes,
hands over to the hold mode and returns (``service.runner``)."""

from __future__ import annotations

import asyncio
import signal


def install_stop(stop: asyncio.Event) -> None:
    """Have SIGINT and SIGTERM set ``stop`` (call from inside the running event loop)."""
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
