"""The ground station's zenoh router, in this process: ``fplir-companion router``.

Vehicles (client mode, ``connect``) and ground tools (``watch``, ``command``) meet at a router;
this one is zenoh's own router mode opened from Python, so the ground station needs nothing
but this package. It listens on ``[zenoh] listen``, links to other routers at ``connect``, and
with ``[zenoh.tls]`` and ``access_control`` admits only sessions whose certificate the CA
signed and lets each do only what the access-control file allows its common name
(``telemetry.zenoh_config``). ``mode`` and ``enabled`` of the section do not apply: a router
is always a router.
"""

from __future__ import annotations

from typing import Any

from fplir_companion.errors import ConfigError
from fplir_companion.files.config import ZenohConfig
from fplir_companion.telemetry.publisher import (
    CONFIG_SECTION,
    _open_error_key,
    _zenoh_reason,
    zenoh_config,
)


class Router:
    """A zenoh session in router mode configured from ``[zenoh]``; close it to stop routing.

    Raises
    ------
    ConfigError
        ``("[zenoh]", key, reason)``: no listen endpoint, an endpoint zenoh rejects, a listen
        port already in use, TLS files zenoh cannot use.
    """

    def __init__(self, cfg: ZenohConfig) -> None:
        import zenoh

        if not cfg.listen:
            raise ConfigError(CONFIG_SECTION, "listen", "a router needs a listen endpoint")
        conf = zenoh_config(cfg)
        try:
            conf.insert_json5("mode", '"router"')
        except zenoh.ZError as exc:  # pragma: no cover - a constant zenoh always takes
            raise ConfigError(CONFIG_SECTION, "mode", _zenoh_reason(exc)) from exc
        try:
            # Typed loosely: zenoh's stubs leave close() unannotated.
            self._session: Any = zenoh.open(conf)
        except zenoh.ZError as exc:
            message = str(exc)
            key = _open_error_key(message, cfg) or "listen"
            raise ConfigError(CONFIG_SECTION, key, _zenoh_reason(exc)) from exc
        self.cfg = cfg

    def describe(self) -> str:
        """One line: where it listens, and its TLS and access control."""
        where = ", ".join(self.cfg.listen)
        if self.cfg.tls is None:
            return f"zenoh router listening on {where}: unencrypted, open to anyone"
        acl = self.cfg.acl
        rules = (
            "no access control"
            if acl is None
            else f"access control {acl.source} ({', '.join(acl.common_names())})"
        )
        return (
            f"zenoh router listening on {where}: mutual TLS (CA {self.cfg.tls.ca}, "
            f"certificate {self.cfg.tls.certificate}), {rules}"
        )

    def close(self) -> None:
        """Stop routing and release the ports (idempotent)."""
        self._session.close()
