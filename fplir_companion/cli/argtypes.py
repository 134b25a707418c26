"""Command-line value types: a bad value is one argparse error line naming the option."""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable
from typing import TypeVar

from fplir_companion.errors import ConfigError
from fplir_companion.files.config import SafetyConfig
from fplir_companion.files.limits import check_wind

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


#: The SITL's gust range (its SIM_WIND_GUST parameter), m/s.
MAX_GUST_M_S = 10.0


def gust_m_s(text: str, option: str = "--gust") -> float:
    """``SIGMA_M_S`` as the gust's horizontal intensity (m/s, Dryden σ_u = σ_v); anything but a
    finite number from 0 to the SITL's 10 m/s is a ``ConfigError`` naming ``option``."""
    try:
        v = float(text)
    except ValueError:
        raise ConfigError(option, "", f"not a number: {text!r}") from None
    if not math.isfinite(v) or v < 0.0 or v > MAX_GUST_M_S:
        raise ConfigError(
            option, "", f"must be a finite number from 0 to {MAX_GUST_M_S:g} m/s, got {text!r}"
        )
    return v


def add_air_args(parser: argparse.ArgumentParser, where: str) -> None:
    """``--wind N,E,D`` and ``--gust SIGMA_M_S`` on ``parser``; ``where`` says in the help what
    flies in that air. Both are read by ``air_of`` (one line and exit 2 when bad)."""
    parser.add_argument(
        "--wind",
        metavar="N,E,D",
        help=f"steady wind, m/s NED (the air's velocity; default 0,0,0) for {where}; a "
        "negative north needs the = form: --wind=-5,0,0",
    )
    parser.add_argument(
        "--gust",
        metavar="SIGMA_M_S",
        help="gust intensity on top of the wind, m/s (horizontal standard deviation of the "
        "Dryden turbulence, MIL-F-8785C low altitude; default 0: none)",
    )


def air_of(
    wind_text: str | None, gust_text: str | None
) -> tuple[tuple[float, float, float], float]:
    """The (steady wind NED m/s, gust m/s) of ``--wind`` and ``--gust`` (calm when absent)."""
    wind = (0.0, 0.0, 0.0) if wind_text is None else wind_ned_m_s(wind_text)
    gust = 0.0 if gust_text is None else gust_m_s(gust_text)
    return wind, gust


def checked_air(
    wind_text: str | None, gust_text: str | None, safety: SafetyConfig, config_source: str
) -> tuple[tuple[float, float, float], float]:
    """``air_of``, refused (``ConfigError``, one line) when stronger than
    ``safety.max_wind_m_s`` (``files.limits.check_wind``)."""
    wind, gust = air_of(wind_text, gust_text)
    check_wind(wind, gust, safety, config_source)
    return wind, gust


def air_text(wind: tuple[float, float, float], gust: float) -> str:
    """``, wind N 0 E 5 D 0 m/s, gust 1 m/s`` for the first line of a run; "" in calm air."""
    out = ""
    if any(wind):
        out += f", wind N {wind[0]:g} E {wind[1]:g} D {wind[2]:g} m/s"
    if gust > 0.0:
        out += f", gust {gust:g} m/s"
    return out


def check_autopilot_binary(autopilot: str) -> None:
    """ConfigError (one line, exit 2) for ``--autopilot ardupilot`` without ArduCopter."""
    if autopilot != "ardupilot":
        return
    from fplir_companion.errors import ConfigError
    from fplir_companion.sim.ardupilot_binary import ARDUCOPTER_BIN_ENV, arducopter_from_env

    if arducopter_from_env() is None:
        raise ConfigError(
            "--autopilot",
            "ardupilot",
            f"{ARDUCOPTER_BIN_ENV} is not set: point it at an ArduCopter SITL binary",
        )
