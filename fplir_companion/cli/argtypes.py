"""Command-line value types: a bad value is one argparse error line naming the option."""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable

from fplir_companion.errors import ConfigError

#: The SITL's wind range (its SIM_WIND_N, _E and _D parameters), m/s.
MAX_WIND_NE_M_S = 30.0
MAX_WIND_D_M_S = 10.0


def positive(unit: str = "") -> Callable[[str], float]:
    """An argparse ``type`` accepting a finite number > 0; ``unit`` goes in the error text."""
    suffix = f" {unit}" if unit else ""

    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
        if not math.isfinite(v) or v <= 0.0:
            raise argparse.ArgumentTypeError(f"must be a finite number > 0{suffix}, got {text!r}")
        return v

    return parse


def positive_int(text: str) -> int:
    """An argparse ``type`` accepting a whole number > 0."""
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a whole number: {text!r}") from None
    if v <= 0:
        raise argparse.ArgumentTypeError(f"must be a whole number > 0, got {text!r}")
    return v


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
