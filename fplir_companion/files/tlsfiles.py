"""The certificate files of zenoh's mutual TLS, checked before zenoh sees them.

Zenoh reads its certificate files only when a link is opened, and says little about a wrong
one: a client retries for ever as if the router were down. So a TLS triple (the CA that signs
every certificate of the fleet, this node's certificate and its private key) is checked when
the config is loaded: each file exists and is readable PEM, the key is not open to other users
of the computer, the certificate is the key's own, and the CA accepts it (signed by it, not
expired). Every mistake is one ``ConfigError`` naming the key the user gave and the file at
fault. Python's own ``ssl`` does the checks: no other package is needed.
"""

from __future__ import annotations

import base64
import os
import re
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
    problem = _chain_problem(ca, certificate, key)
    if problem:
        raise ConfigError(source, keys[1], f"{certificate} {problem}")


#: OpenSSL's verify code for a certificate signed as it should be but not for this use.
_X509_V_ERR_INVALID_PURPOSE = 26
#: Handshake rounds between the two in-memory ends; TLS 1.3 needs about three.
_HANDSHAKE_ROUNDS = 10


def _chain_problem(ca: Path, certificate: Path, key: Path) -> str:
    """Why a peer trusting ``ca`` would refuse ``certificate``, or ``""``.

    A TLS handshake in memory (no socket) between a server showing the certificate and a
    client trusting the CA only: the CA's own verification, so an unsigned, foreign or
    expired certificate is found at load rather than as a link that never comes up.
    """
    server_ctx = ssl.SSLContext(ssl.PROTOCOL_TLS_SERVER)
    server_ctx.load_cert_chain(str(certificate), str(key))
    client_ctx = ssl.SSLContext(ssl.PROTOCOL_TLS_CLIENT)
    client_ctx.check_hostname = False  # names are zenoh's to check, per endpoint
    client_ctx.load_verify_locations(cafile=str(ca))
    to_server, to_client = ssl.MemoryBIO(), ssl.MemoryBIO()
    from_server, from_client = ssl.MemoryBIO(), ssl.MemoryBIO()
    server = server_ctx.wrap_bio(to_server, from_server, server_side=True)
    client = client_ctx.wrap_bio(to_client, from_client, server_side=False)
    done = {"client": False, "server": False}
    for _ in range(_HANDSHAKE_ROUNDS):
        for name, end in (("client", client), ("server", server)):
            if done[name]:
                continue
            try:
                end.do_handshake()
                done[name] = True
            except ssl.SSLWantReadError:
                pass
            except ssl.SSLCertVerificationError as exc:
                if exc.verify_code == _X509_V_ERR_INVALID_PURPOSE:
                    # Signed by the CA; whether it may serve or connect is zenoh's to judge
                    # per link (a ground station's certificate may be for connecting only).
                    return ""
                return f"is not accepted by the CA {ca}: {exc.verify_message}"
            except ssl.SSLError:
                # The server end sees the client give up; the client's reason is reported.
                done[name] = True
        to_server.write(from_client.read())
        to_client.write(from_server.read())
        if all(done.values()):
            return ""
    return ""


def unencrypted_endpoint(endpoints: tuple[str, ...] | list[str]) -> tuple[int, str] | None:
    """The first endpoint (index, text) that zenoh would not encrypt, or None."""
    for i, ep in enumerate(endpoints):
        if ep.partition("/")[0] not in ENCRYPTED_PROTOCOLS:
            return i, ep
    return None


#: The X.509 attribute type of a common name (2.5.4.3), DER-encoded.
_OID_COMMON_NAME = bytes((0x55, 0x04, 0x03))
#: DER string tags an X.509 name may use, and their encodings.
_STRING_ENCODINGS = {
    0x0C: "utf-8",  # UTF8String
    0x13: "ascii",  # PrintableString
    0x16: "ascii",  # IA5String
    0x14: "latin-1",  # TeletexString, as OpenSSL reads it
    0x1E: "utf-16-be",  # BMPString
}
_PEM_CERTIFICATE = re.compile(
    rb"-----BEGIN CERTIFICATE-----\s*(.+?)\s*-----END CERTIFICATE-----", re.DOTALL
)


def common_name(certificate: Path) -> str | None:
    """The first common name (CN) in the subject of the first certificate in ``certificate``
    (PEM), as zenoh's access control reads it; None when the subject names none.

    Python's ``ssl`` decodes a certificate only once a handshake has verified it, so the
    subject is read here from the DER encoding (RFC 5280: Certificate, tbsCertificate, its
    fifth field, or sixth after an explicit version). ``check_tls_files`` has read the file as
    PEM first.

    Raises
    ------
    ValueError
        No PEM certificate in the file, or a DER encoding that is not a certificate's.
    """
    match = _PEM_CERTIFICATE.search(certificate.read_bytes())
    if match is None:
        raise ValueError(f"{certificate}: no PEM certificate")
    try:
        der = base64.b64decode(match.group(1), validate=False)
        _, start, end = _tlv(der, 0)  # Certificate
        _, start, end = _tlv(der, start)  # tbsCertificate
        fields = _children(der, start, end)
        subject = fields[5] if fields[0][0] == 0xA0 else fields[4]
        for _, set_start, set_end in _children(der, subject[1], subject[2]):
            for _, seq_start, seq_end in _children(der, set_start, set_end):
                (oid_tag, oid_start, oid_end), value = _children(der, seq_start, seq_end)[:2]
                if oid_tag == 0x06 and der[oid_start:oid_end] == _OID_COMMON_NAME:
                    encoding = _STRING_ENCODINGS.get(value[0])
                    if encoding is None:
                        raise ValueError(f"{certificate}: common name of tag {value[0]:#x}")
                    return der[value[1] : value[2]].decode(encoding)
    except (IndexError, ValueError, UnicodeDecodeError) as exc:
        raise ValueError(f"{certificate}: not an X.509 certificate: {exc}") from exc
    return None


def _tlv(der: bytes, at: int) -> tuple[int, int, int]:
    """The DER element at ``at``: (tag, start of its content, end of its content)."""
    tag, length = der[at], der[at + 1]
    start = at + 2
    if length & 0x80:
        size = length & 0x7F
        length = int.from_bytes(der[start : start + size], "big")
        start += size
    end = start + length
    if end > len(der):
        raise ValueError("element longer than the encoding")
    return tag, start, end


def _children(der: bytes, start: int, end: int) -> list[tuple[int, int, int]]:
    """The DER elements one after another from ``start`` to ``end``."""
    out: list[tuple[int, int, int]] = []
    while start < end:
        element = _tlv(der, start)
        out.append(element)
        start = element[2]
    return out
