"""The ground station's side of the command queryable: one command to one vehicle, retried
within a bounded time until the vehicle answers.

The query goes to ``fplir/<vehicle_id>/command/<operator>`` (the operator in the key, where a
router's access control can bind it to a certificate: ``mission.commands``). Zenoh answers a
query that no queryable matches at once, with no reply: the vehicle is not (yet) there, so the
query is sent again every ``retry_s`` until ``timeout_s`` is over, the connection included
(nothing listening at the endpoint is retried the same way). A command is sent again only when
no vehicle answered: abort and pause are idempotent, a resume or a path sent twice is answered
(``not paused``, the path joined again) without harm.
"""

from __future__ import annotations

import json
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from fplir_companion.errors import LinkError
from fplir_companion.files.config import TlsConfig, ZenohConfig
from fplir_companion.telemetry.publisher import COMMAND, _zenoh_reason, key_expr, zenoh_config

#: Pause between two attempts while no vehicle answers (s).
COMMAND_RETRY_S = 0.2


@dataclass(frozen=True, slots=True)
class Answer:
    """What came back: the vehicle's reply (None when none came in time) and whether a zenoh
    session was open at all (nothing listening at the endpoint for the whole time: False)."""

    reply: dict[str, Any] | None
    connected: bool


def send_command(
    connect: Sequence[str],
    mode: str,
    vehicle_id: str,
    operator: str,
    body: Mapping[str, Any],
    timeout_s: float,
    retry_s: float = COMMAND_RETRY_S,
    tls: TlsConfig | None = None,
) -> Answer:
    """Send ``body`` (``mission.commands.request_body``) to ``vehicle_id`` as ``operator``;
    the first reply, within ``timeout_s`` (s) in all; over mutual TLS with ``tls`` (the
    station's certificate, checked by the caller).

    A reply that is not a JSON object with ``ok`` and ``detail`` (or a zenoh error reply) is
    returned as a refusal naming what came.

    Raises
    ------
    ConfigError
        An endpoint zenoh rejects.
    LinkError
        Zenoh cannot open a session for another reason than nothing listening.
    """
    import zenoh

    cfg = ZenohConfig(
        enabled=True,
        mode="peer" if mode == "peer" else "client",
        listen=(),
        connect=tuple(connect),
        multicast_scouting=False,
        tls=tls,
    )
    conf = zenoh_config(cfg)
    end_s = time.monotonic() + timeout_s
    data = json.dumps(dict(body)).encode("utf-8")
    key = f"{key_expr(vehicle_id, COMMAND)}/{operator}"
    session: Any = None
    try:
        while True:
            if session is None:
                try:
                    session = zenoh.open(conf)
                except zenoh.ZError as exc:
                    if cfg.mode != "client" or "unable to connect" not in str(exc).lower():
                        raise LinkError(
                            f"zenoh: cannot connect to {', '.join(connect)}: {_zenoh_reason(exc)}"
                        ) from exc
            if session is not None:
                left_s = end_s - time.monotonic()
                for reply in session.get(key, payload=data, timeout=max(left_s, 0.05)):
                    return Answer(_reply(reply), True)
            left_s = end_s - time.monotonic()
            if left_s <= 0.0:
                return Answer(None, session is not None)
            time.sleep(min(retry_s, left_s))
    finally:
        if session is not None:
            session.close()


def _reply(reply: Any) -> dict[str, Any]:
    """A zenoh reply as ``{"ok", "detail"}``."""
    if reply.ok is None:
        text = _text(reply.err.payload.to_bytes() if reply.err is not None else b"")
        return {"ok": False, "detail": f"error reply: {text}"}
    raw = reply.ok.payload.to_bytes()
    try:
        body = json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, ValueError):
        body = None
    if (
        not isinstance(body, dict)
        or not isinstance(body.get("ok"), bool)
        or not isinstance(body.get("detail"), str)
    ):
        return {"ok": False, "detail": f"unreadable reply: {_text(raw)}"}
    return body


def _text(raw: bytes) -> str:
    text = raw.decode("utf-8", "replace")
    return text if len(text) <= 200 else text[:200] + "…"
