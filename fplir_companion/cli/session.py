"""What the flying commands share: the stop (SIGINT and SIGTERM set one ``asyncio.Event``, on
which the service brakes, hands over to the hold mode and returns, ``service.path_service``), the
service's log format, and zenoh telemetry open for the length of a flight."""

from __future__ import annotations

import asyncio
import contextlib
import logging
import signal
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from fplir_companion.files.config import CompanionConfig
    from fplir_companion.telemetry.publisher import Telemetry


def install_stop(stop: asyncio.Event) -> None:
    """Have SIGINT and SIGTERM set ``stop`` (call from inside the running event loop)."""
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)


def service_logging() -> None:
    """The service's log lines on standard error (under systemd, the journal): time, level, text."""
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(message)s")


def telemetry(cfg: CompanionConfig) -> contextlib.closing[Telemetry]:
    """The config's zenoh telemetry, closed when the ``with`` block ends."""
    from fplir_companion.telemetry.publisher import open_telemetry

    return contextlib.closing(open_telemetry(cfg.zenoh, cfg.vehicle_id))
