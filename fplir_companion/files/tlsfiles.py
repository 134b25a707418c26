"""The certificate files of zenoh's mutual TLS, checked before zenoh sees them.

Zenoh reads its certificate files only when a link is opened, and says little about a wrong
one: a client retries for ever as if the router were down. So a TLS triple (the CA that signs
every certificate of the fleet, this node's certificate and its private key) is checked when
the config is loaded: each file exists and is readable PEM, the key is not open to other users
of the computer, and the certificate is the key's own. Every mistake is one ``ConfigError``
naming the file the user gave and the file at fault.
"""

from __future__ import annotations

import os
import ssl
import stat
from pathlib import Path

from fplir_companion.errors import ConfigError

#: Protocols of endpoints zenoh encrypts (with the ``[zenoh.tls]`` files).
ENCRYPTED_PROTOCOLS: tuple[str, ...] = ("tls", "quic")


def check_tls_files(
    files: tuple[Path, Path, Path], source: str, keys: tuple[str, str, str]
) -> None:
    """Refuse a TLS triple that zenoh could not use, or that leaks its key.

    Parameters
    ----------
    files:
        The CA certificate, this node's certificate and its private key (PEM files).
    source:
        The config file (or ``--option``) they were given in, for the error.
    keys:
        Their keys in ``source``: ``zenoh.tls.ca``, ``zenoh.tls.certificate``,
        ``zenoh.tls.key`` in a config file; ``--tls-ca``, ``--tls-cert``, ``--tls-key`` on
        the command line.

    Raises
    ------
    ConfigError
        A file missing or unreadable, not PEM, a key that other users may read, or a
        certificate that does not match the key.
    """
    for name, path in zip(keys, files, strict=True):
        try:
            path.read_bytes()
        except OSError as exc:
            raise ConfigError(source, name, f"cannot read {path}: {exc.strerror or exc}") from exc
    ca, certificate, key = files
    mode = stat.S_IMODE(os.stat(key).st_mode)
    if mode & 0o007:
        raise ConfigError(
            source,
            keys[2],
            f"{key} is open to other users (mode {mode:04o}): a private key must not be; "
            f"chmod o-rwx {key}",
        )
    ctx = ssl.SSLContext(ssl.PROTOCOL_TLS_SERVER)
    for name, path in ((keys[0], ca), (keys[1], certificate)):
        try:
            ctx.load_verify_locations(cafile=str(path))
        except ssl.SSLError as exc:
            raise ConfigError(source, name, f"{path} is not a PEM certificate") from exc
    try:
        ctx.load_cert_chain(str(certificate), str(key))
    except ssl.SSLError as exc:
        if "KEY_VALUES_MISMATCH" in str(exc) or "key values mismatch" in str(exc):
            reason = f"{key} is not the key of the certificate {certificate}"
        else:
            reason = f"{key} is not a PEM private key"
        raise ConfigError(source, keys[2], reason) from exc


def unencrypted_endpoint(endpoints: tuple[str, ...] | list[str]) -> tuple[int, str] | None:
    """The first endpoint (index, text) that zenoh would not encrypt, or None."""
    for i, ep in enumerate(endpoints):
        if ep.partition("/")[0] not in ENCRYPTED_PROTOCOLS:
            return i, ep
    return None
