"""The zenoh session of a ground tool (``watch``, ``command``): its options and their checks.

``--connect``, ``--mode`` and the mutual TLS triple ``--tls-ca/--tls-cert/--tls-key``, all on
one parser (``add_session_args``), read back by ``session_of`` into the endpoints and the
certificate the tool connects with. Every mistake is one ``ConfigError`` (one line, exit 2)
before any session is opened: one or two of the three files only, a file zenoh could not use
or a key other users may read (``files.tlsfiles``), a plain endpoint with a certificate (it
would go unencrypted), an encrypted endpoint without one (the router and the vehicles ask
every client for a certificate: the tool could never connect).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from fplir_companion.errors import ConfigError
from fplir_companion.files.config import TlsConfig
from fplir_companion.files.tlsfiles import ENCRYPTED_PROTOCOLS, check_tls_files
from fplir_companion.telemetry.ground import DEFAULT_ENDPOINT, DEFAULT_TLS_ENDPOINT

#: The options of the TLS triple, in ``check_tls_files``'s order (CA, certificate, key).
TLS_OPTIONS = ("--tls-ca", "--tls-cert", "--tls-key")


def add_session_args(p: argparse.ArgumentParser) -> None:
    """``--connect ENDPOINT ...``, ``--mode client|peer`` and ``--tls-ca/--tls-cert/--tls-key``
    on ``p``; read back by ``session_of``."""
    p.add_argument(
        "--connect",
        action="append",
        metavar="ENDPOINT",
        help=f"zenoh endpoint of a vehicle or router, repeatable (default {DEFAULT_ENDPOINT}; "
        f"{DEFAULT_TLS_ENDPOINT} with --tls-cert)",
    )
    p.add_argument(
        "--mode",
        choices=("client", "peer"),
        default="client",
        help="zenoh session mode (default client)",
    )
    p.add_argument(
        "--tls-ca",
        metavar="FILE",
        help="CA certificate (PEM) that signed the router's: connect over mutual TLS, with "
        f"--tls-cert and --tls-key (default endpoint then {DEFAULT_TLS_ENDPOINT})",
    )
    p.add_argument(
        "--tls-cert",
        metavar="FILE",
        help="this ground station's certificate (PEM); its common name is who it is to the "
        "router's access control",
    )
    p.add_argument(
        "--tls-key",
        metavar="FILE",
        help="the private key of --tls-cert (PEM), readable by no other user",
    )


def session_tls(args: argparse.Namespace, tool: str) -> TlsConfig | None:
    """The certificate of ``--tls-ca/--tls-cert/--tls-key`` (all three or none), checked like
    ``[zenoh.tls]`` with ``tool`` (``watch``, ``command``) named in the error; None without
    them.

    Raises
    ------
    ConfigError
        One or two of the three given; a file missing, unreadable or not PEM, a key open to
        other users, a certificate not the key's own or not signed by the CA.
    """
    given = (args.tls_ca, args.tls_cert, args.tls_key)
    if all(v is None for v in given):
        return None
    for option, value in zip(TLS_OPTIONS, given, strict=True):
        if value is None:
            raise ConfigError(option, "", "missing: give --tls-ca, --tls-cert and --tls-key")
    files = (Path(args.tls_ca), Path(args.tls_cert), Path(args.tls_key))
    check_tls_files(files, tool, TLS_OPTIONS)
    return TlsConfig(ca=files[0], certificate=files[1], key=files[2])


def session_endpoints(args: argparse.Namespace, tls: TlsConfig | None) -> list[str]:
    """``--connect``'s endpoints, or the default one (``tls/`` with a certificate).

    Raises
    ------
    ConfigError
        With a certificate, an endpoint zenoh would not encrypt; without one, an endpoint it
        would (mutual TLS: no router or vehicle of the fleet lets a client in without one).
    """
    endpoints: list[str] = args.connect or [
        DEFAULT_ENDPOINT if tls is None else DEFAULT_TLS_ENDPOINT
    ]
    for ep in endpoints:
        encrypted = ep.partition("/")[0] in ENCRYPTED_PROTOCOLS
        if tls is not None and not encrypted:
            raise ConfigError(
                "--connect", "", f"{ep!r} is not encrypted: with --tls-cert use tls/HOST:PORT"
            )
        if tls is None and encrypted:
            raise ConfigError(
                "--connect",
                "",
                f"{ep!r} is mutual TLS: give this station's --tls-ca, --tls-cert and --tls-key",
            )
    return endpoints


def session_of(args: argparse.Namespace, tool: str) -> tuple[list[str], TlsConfig | None]:
    """The endpoints and the certificate of a ground tool's session (``session_tls``,
    ``session_endpoints``): checked, before anything is opened."""
    tls = session_tls(args, tool)
    return session_endpoints(args, tls), tls
