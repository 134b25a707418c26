"""What the flying commands share: the stop (SIGINT and SIGTERM set one ``asyncio.Event``, on
which the service brakes, hands over to the hold mode and returns, ``service.path_service``), the
service's log format, and the telemetry open for the length of a flight: zenoh and the onboard
flight log."""

from __future__ import annotations

import asyncio
import contextlib
import logging
import os
import signal
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from fplir_companion.files.config import CompanionConfig
    from fplir_companion.telemetry.flightlog import FlightLog
    from fplir_companion.telemetry.publisher import Telemetry

#: The flight log's own logger: what an operator greps for.
log = logging.getLogger("fplir_companion.telemetry.flightlog")


def install_stop(stop: asyncio.Event) -> None:
    """Have SIGINT and SIGTERM set ``stop`` (call from inside the running event loop)."""
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)


def service_logging() -> None:
    """The service's log lines on standard error (under systemd, the journal): time, level, text."""
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(message)s")


def telemetry(
    cfg: CompanionConfig, plan: Mapping[str, Any] | None = None
) -> contextlib.closing[Telemetry]:
    """The config's zenoh telemetry and, where the service has a state directory, the flight
    log (``plan``, ``logchannels.plan_payload``, at the start of each of its files); closed
    when the ``with`` block ends."""
    from fplir_companion.service.progress import state_directory
    from fplir_companion.telemetry.publisher import open_telemetry

    tel = open_telemetry(cfg.zenoh, cfg.vehicle_id)
    flight_log = open_flight_log(cfg, state_directory(cfg, os.environ), plan)
    if flight_log is None:
        return contextlib.closing(tel)
    from fplir_companion.telemetry.tee import TeeTelemetry

    return contextlib.closing(TeeTelemetry(tel, flight_log))


def open_flight_log(
    cfg: CompanionConfig, directory: Path | None, plan: Mapping[str, Any] | None = None
) -> FlightLog | None:
    """The flight log of ``cfg``'s ``[log]`` section in ``directory``, or None (one INFO line
    saying why) when it is off or there is no directory. A directory that cannot be written is
    the log's own ERROR line, from its writer thread: the flight goes on."""
    if not cfg.log.enabled:
        log.info("flight log off: log.enabled = false in %s", cfg.source)
        return None
    if directory is None:
        log.info(
            "flight log off: no state directory (STATE_DIRECTORY is not set; systemd sets it "
            "from the unit's StateDirectory=) and no [service] state_directory in %s",
            cfg.source,
        )
        return None
    from fplir_companion.telemetry.flightlog import FlightLog, LogOptions

    lg = cfg.log
    log.info(
        "flight log in %s: files of %g MB, %g MB in all%s",
        directory,
        lg.max_file_mb,
        lg.max_total_mb,
        ", with the MAVLink tlog" if lg.tlog else "",
    )
    return FlightLog(
        directory,
        cfg.vehicle_id,
        lg.max_file_bytes,
        lg.max_total_bytes,
        plan=plan,
        options=LogOptions(tlog=lg.tlog),
    )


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
