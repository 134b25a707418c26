"""MAVLink 2 signing key files: exactly 32 secret bytes, readable by their owner only.

A key that others on the machine can read is no secret, and one they can write lets them
choose it: both are refused, like ssh refuses a private key with loose permissions. The file
holds the raw bytes (no encoding, no newline), as ``fplir-companion signing setup --generate``
writes them and MAVProxy's ``signing setup`` derives from a passphrase.
"""

from __future__ import annotations

import os
import secrets
import stat
from pathlib import Path

#: Bytes in a MAVLink 2 secret key.
KEY_BYTES = 32


def key_file_problem(path: Path) -> str | None:
    """What is wrong with a key file (one phrase), or None when it can be used."""
    try:
        st = path.stat()
    except FileNotFoundError:
        return f"no such file: {path}"
    except OSError as exc:
        return f"cannot read {path}: {exc.strerror or exc}"
    if not stat.S_ISREG(st.st_mode):
        return f"{path} is not a regular file"
    mode = stat.S_IMODE(st.st_mode)
    if mode & 0o077:
        return (
            f"{path} is readable or writable by group or others (mode {mode:04o}); chmod 600 {path}"
        )
    if st.st_size != KEY_BYTES:
        return f"{path} must hold exactly {KEY_BYTES} bytes, it holds {st.st_size}"
    return None


def read_key(path: Path) -> bytes:
    """The 32 bytes of a key file.

    Raises
    ------
    ValueError
        Naming what is wrong (``key_file_problem``): missing, wrong size, loose mode.
    """
    problem = key_file_problem(path)
    if problem is not None:
        raise ValueError(problem)
    try:
        key = path.read_bytes()
    except OSError as exc:
        raise ValueError(f"cannot read {path}: {exc.strerror or exc}") from None
    if len(key) != KEY_BYTES:  # changed since the check
        raise ValueError(f"{path} must hold exactly {KEY_BYTES} bytes, it holds {len(key)}")
    return key


def write_new_key(path: Path) -> bytes:
    """Write a new random key to ``path`` (mode 0600), never over an existing file.

    Raises
    ------
    ValueError
        If the file exists or cannot be created (naming it).
    """
    key = secrets.token_bytes(KEY_BYTES)
    try:
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    except FileExistsError:
        raise ValueError(f"{path} exists already; not overwriting a key") from None
    except OSError as exc:
        raise ValueError(f"cannot create {path}: {exc.strerror or exc}") from None
    try:
        os.fchmod(fd, 0o600)  # whatever the umask
        os.write(fd, key)
    finally:
        os.close(fd)
    return key
