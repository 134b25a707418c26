"""A vehicle's side of the zenoh tests: free endpoints, a peer-mode telemetry config, and a
vehicle publishing state and guidance at 20 Hz until told to stop.

All on 127.0.0.1 with multicast scouting off, so the tests reach only what they start.
"""

from __future__ import annotations

import threading
from collections.abc import Mapping
from typing import Any

from fplir_companion.files.config import ZenohConfig
from fplir_companion.telemetry.publisher import ZenohTelemetry
from tests.integration.sitl_helpers import free_tcp_port


def free_endpoint() -> str:
    """A zenoh TCP endpoint on 127.0.0.1 whose port was free a moment ago."""
    return f"tcp/127.0.0.1:{free_tcp_port()}"


def peer_config(endpoint: str) -> ZenohConfig:
    """Peer mode listening on ``endpoint`` only: a vehicle an outside client connects to."""
    return ZenohConfig(mode="peer", listen=(endpoint,), connect=(), multicast_scouting=False)


def publish_until(
    tel: ZenohTelemetry,
    stop: threading.Event,
    state: Mapping[str, Any],
    guidance: Mapping[str, Any],
) -> threading.Thread:
    """Start a thread publishing ``state`` and ``guidance`` at 20 Hz of vehicle time until
    ``stop`` is set; the tests wait on what the other side shows, never on this thread."""

    def fly() -> None:
        t_s = 0.0
        while not stop.is_set():
            tel.publish_state({"t_s": t_s, **state})
            tel.publish_guidance({"t_s": t_s, **guidance})
            t_s += 0.05
            stop.wait(0.05)

    thread = threading.Thread(target=fly, daemon=True)
    thread.start()
    return thread
