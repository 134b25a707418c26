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


def telemetry_line(cfg: CompanionConfig, config_file: str | None) -> str:
    """Where a demo's telemetry goes, in one line: the zenoh endpoint and the vehicle's keys
    (and the ``watch`` that shows them), or that it is off and how to turn it on.

    ``config_file`` is the ``--config`` given, None for the built-in defaults (with which
    ``demo`` publishes nothing: it needs no router and must not collide with a running
    service).
    """
    z = cfg.zenoh
    if not z.enabled:
        if config_file is None:
            how = "give --config FILE with [zenoh] enabled = true (config/companion.toml has it)"
        else:
            how = f"set [zenoh] enabled = true in {config_file}"
        return f"telemetry: off (zenoh disabled); to publish it, {how}"
    if z.listen:
        where = f"listening on {', '.join(z.listen)}"
        watch = z.listen[0]
    elif z.connect:
        where = f"connected to {', '.join(z.connect)}"
        watch = z.connect[0]
    else:
        where = "multicast scouting" if z.multicast_scouting else "no endpoint"
        watch = ""
    tls = " --tls-ca CA --tls-cert CERT --tls-key KEY" if z.tls is not None else ""
    see = f" (fplir-companion watch --connect {watch}{tls})" if watch else ""
    over = ", mutual TLS" if z.tls is not None else ""
    return f"telemetry: zenoh {z.mode} {where}{over}, keys fplir/{cfg.vehicle_id}/*{see}"
