"""Reading a file of the user's: one place for the errors every loader gives."""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any

from fplir_companion.errors import ConfigError


def read_text(
    file: str | Path, error: type[ConfigError] = ConfigError, encoding: str = "utf-8"
) -> str:
    """The text of ``file``, decoded with ``encoding`` (``utf-8-sig`` also drops a BOM).

    Raises
    ------
    ConfigError
        (or the ``error`` subclass given) naming the file, for an unreadable file or text that
        is not UTF-8.
    """
    src = str(file)
    try:
        return Path(file).read_bytes().decode(encoding)
    except OSError as exc:
        raise error(src, "", f"cannot read: {exc.strerror or exc}") from exc
    except UnicodeDecodeError as exc:
        raise error(src, "", "not UTF-8 text") from exc


def read_toml(file: str | Path, error: type[ConfigError] = ConfigError) -> dict[str, Any]:
    """The parsed TOML document of ``file``.

    Raises
    ------
    ConfigError
        (or the ``error`` subclass given) naming the file, for an unreadable file, text that is
        not UTF-8, or bad TOML.
    """
    text = read_text(file, error)
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise error(str(file), "", f"bad TOML: {exc}") from exc
