"""``router``: the ground station's zenoh router (``telemetry.router``) until SIGINT or SIGTERM."""

from __future__ import annotations

import argparse
import signal
import sys
import threading
from types import FrameType
from typing import Any


def cmd_router(args: argparse.Namespace) -> int:
    """``router --config FILE``: route with the file's ``[zenoh]`` listen, TLS and access
    control; one line on stdout once it listens; exit 0 on SIGINT or SIGTERM."""
    from fplir_companion.files.config import load_config
    from fplir_companion.telemetry.router import Router

    cfg = load_config(args.config)
    stop = threading.Event()

    def on_signal(signum: int, frame: FrameType | None) -> None:
        stop.set()

    previous = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        router = Router(cfg.zenoh)
        try:
            print(router.describe(), flush=True)
            while not stop.wait(1.0):
                pass
            print("zenoh router stopped", file=sys.stderr, flush=True)
        finally:
            router.close()
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    return 0


def add_router_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``router`` on an ``add_subparsers()`` object; its ``func`` returns the exit code."""
    p: argparse.ArgumentParser = subparsers.add_parser(
        "router", help="ground station: a zenoh router (TLS, access control) for the vehicles"
    )
    p.add_argument(
        "--config",
        required=True,
        metavar="FILE",
        help="config file (TOML) whose [zenoh] section gives listen, connect, [zenoh.tls] and "
        "access_control; its other sections are checked but not used",
    )
    p.set_defaults(func=cmd_router)
    return p
