"""Test certificates made at test time with the ``openssl`` command: one CA and a certificate
per common name, each signed by it, valid for ``localhost`` and ``127.0.0.1``.

EC P-256 keys (quick to make), written with mode 0600 as a deployment would keep them.
"""

from __future__ import annotations

import shutil
import subprocess
from dataclasses import dataclass
from pathlib import Path

import pytest

#: Bound on one openssl call (s): each takes milliseconds.
OPENSSL_TIMEOUT_S = 30.0


@dataclass(frozen=True)
class Cert:
    """A certificate and its key (PEM files)."""

    cert: Path
    key: Path


def _openssl(*args: str | Path, cwd: Path) -> None:
    subprocess.run(
        ["openssl", *map(str, args)],
        cwd=cwd,
        check=True,
        capture_output=True,
        timeout=OPENSSL_TIMEOUT_S,
    )


def make_ca(folder: Path, name: str = "fplir-test-ca") -> Cert:
    """A self-signed CA in ``folder`` (``ca.pem``, ``ca-key.pem``)."""
    if shutil.which("openssl") is None:
        pytest.skip("the openssl command makes the test certificates: install it")
    folder.mkdir(parents=True, exist_ok=True)
    ca = Cert(folder / "ca.pem", folder / "ca-key.pem")
    _openssl(
        "req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:P-256", "-nodes",
        "-keyout", ca.key, "-out", ca.cert, "-days", "2", "-subj", f"/CN={name}",
        "-addext", "basicConstraints=critical,CA:TRUE",
        "-addext", "keyUsage=critical,keyCertSign,cRLSign",
        cwd=folder,
    )  # fmt: skip
    ca.key.chmod(0o600)
    return ca


def make_cert(ca: Cert, common_name: str) -> Cert:
    """A certificate for ``common_name`` signed by ``ca``, next to it (``<cn>.pem``,
    ``<cn>-key.pem``), valid for the names ``localhost`` and ``127.0.0.1``."""
    folder = ca.cert.parent
    out = Cert(folder / f"{common_name}.pem", folder / f"{common_name}-key.pem")
    csr = folder / f"{common_name}.csr"
    ext = folder / f"{common_name}.ext"
    ext.write_text(
        "subjectAltName=DNS:localhost,IP:127.0.0.1\n"
        "basicConstraints=CA:FALSE\n"
        "extendedKeyUsage=serverAuth,clientAuth\n"
    )
    _openssl(
        "req", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:P-256", "-nodes",
        "-keyout", out.key, "-out", csr, "-subj", f"/CN={common_name}",
        cwd=folder,
    )  # fmt: skip
    _openssl(
        "x509", "-req", "-in", csr, "-CA", ca.cert, "-CAkey", ca.key, "-CAcreateserial",
        "-out", out.cert, "-days", "2", "-extfile", ext,
        cwd=folder,
    )  # fmt: skip
    out.key.chmod(0o600)
    return out
