"""Command-line value types: a bad value is one argparse error line naming the option."""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable
from typing import TypeVar

from fplir_companion.errors import ConfigError

#: The SITL's wind range (its SIM_WIND_N, _E and _D parameters), m/s.
MAX_WIND_NE_M_S = 30.0
MAX_WIND_D_M_S = 10.0

_N = TypeVar("_N", int, float)


def _converted(text: str, convert: Callable[[str], _N], kind: str) -> _N:
    """``convert(text)``, or the argparse error ``not <kind>: 'text'``."""
    try:
        return convert(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not {kind}: {text!r}") from None


def positive(unit: str = "") -> Callable[[str], float]:
    """An argparse ``type`` accepting a finite number > 0; ``unit`` goes in the error text."""
    suffix = f" {unit}" if unit else ""

    def parse(text: str) -> float:
        v = _converted(text, float, "a number")
        if not math.isfinite(v) or v <= 0.0:
            raise argparse.ArgumentTypeError(f"must be a finite number > 0{suffix}, got {text!r}")
        return v

    return parse


def whole_number(low: int = 1, high: int | None = None, why: str = "") -> Callable[[str], int]:
    """An argparse ``type`` accepting a whole number from ``low`` to ``high`` (no upper bound
    when None); ``why`` says in the error text where the bounds come from."""
    bounds = f"{low}..{high}" if high is not None else f"a whole number >= {low}"
    note = f" ({why})" if why else ""

    def parse(text: str) -> int:
        n = _converted(text, int, "a whole number")
        if n < low or (high is not None and n > high):
            raise argparse.ArgumentTypeError(f"must be {bounds}{note}, got {text!r}")
        return n

    return parse


def wind_ned_m_s(text: str, option: str = "--wind") -> tuple[float, float, float]:
    """``N,E,D`` (m/s) as a wind for the SITL; anything else is a ``ConfigError`` naming
    ``option`` (one line, exit 2): not three numbers, not finite, or outside the SITL's range
    (±30 m/s north and east, ±10 m/s down)."""
    parts = text.split(",")
    if len(parts) != 3:
        raise ConfigError(option, "", f"expected N,E,D: three comma-separated m/s, got {text!r}")
    try:
        n, e, d = (float(x) for x in parts)
    except ValueError:
        raise ConfigError(option, "", f"not a number in {text!r}") from None
    if not all(math.isfinite(v) for v in (n, e, d)):
        raise ConfigError(option, "", f"non-finite value in {text!r}")
    if max(abs(n), abs(e)) > MAX_WIND_NE_M_S or abs(d) > MAX_WIND_D_M_S:
        raise ConfigError(
            option,
            "",
            f"{text!r} outside the SITL's wind range (±{MAX_WIND_NE_M_S:g} m/s north and east, "
            f"±{MAX_WIND_D_M_S:g} m/s down)",
        )
    return (n, e, d)


def host_port(text: str) -> tuple[str, int]:
    """An argparse ``type`` for ``HOST:PORT`` (port 0..65535; 0 lets the system choose)."""
    host, sep, port = text.rpartition(":")
    if not sep or not host:
        raise argparse.ArgumentTypeError(f"expected HOST:PORT, got {text!r}")
    if not port.isdigit() or not 0 <= int(port) <= 65535:
        raise argparse.ArgumentTypeError(f"port must be a number in 0..65535, got {text!r}")
    return host.strip("[]"), int(port)
