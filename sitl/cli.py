"""The command line of ``fplir-sitl``: parsed and checked into a :class:`ServerConfig`.

Every mistake is a :class:`UsageError` with a one-line message (the entry point prints it and
exits with code 2), never a usage dump or a traceback. The built-in autopilot runs from
:mod:`sitl.server`; ``--autopilot ardupilot`` from ``fplir_companion.sim.ardupilot_sitl``.
"""

from __future__ import annotations

import argparse
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from fplir_companion.errors import ConfigError
from fplir_companion.files.conductorfile import load_conductors
from fplir_companion.files.keyfile import read_key
from fplir_companion.mission.wheels import WALK_DEADMAN_S
from sitl.line import LineModel
from sitl.sim import SimConfig
from sitl.wind import Wind

DEFAULT_OUTS = ("udpout:127.0.0.1:14540", "udpout:127.0.0.1:14550")
DEFAULT_SERVE = "tcpin:127.0.0.1:5760"
AUTOPILOTS = ("builtin", "ardupilot")


class UsageError(ValueError):
    """A bad command-line argument: reported on one line, exit code 2."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> Any:  # one line, no usage dump
        raise UsageError(message)


def _triple(text: str) -> tuple[float, float, float]:
    parts = text.split(",")
    if len(parts) != 3:
        raise argparse.ArgumentTypeError(f"expected three comma-separated numbers, got {text!r}")
    try:
        vals = tuple(float(p) for p in parts)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number in {text!r}") from None
    if not all(math.isfinite(v) for v in vals):
        raise argparse.ArgumentTypeError(f"non-finite value in {text!r}")
    return (vals[0], vals[1], vals[2])


def _positive(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not (math.isfinite(v) and v > 0.0):
        raise argparse.ArgumentTypeError(f"must be a positive number, got {text!r}")
    return v


def _deadman(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not v > 0.0:  # inf allowed: a wheel command then stays set for ever
        raise argparse.ArgumentTypeError(f"must be a positive number or inf, got {text!r}")
    return v


def _host_port(url: str, schemes: tuple[str, ...]) -> tuple[str, int]:
    scheme, sep, rest = url.partition(":")
    host, sep2, port_text = rest.rpartition(":")
    if not sep or not sep2 or scheme not in schemes or not host:
        raise UsageError(f"bad URL {url!r}: expected {' or '.join(schemes)}:HOST:PORT")
    try:
        port = int(port_text)
    except ValueError:
        raise UsageError(f"bad port in {url!r}") from None
    if not 0 <= port <= 65535:
        raise UsageError(f"port out of range in {url!r}")
    return host, port


@dataclass(frozen=True)
class ServerConfig:
    """Validated command line."""

    outs: tuple[tuple[str, int], ...]
    serve: tuple[str, int] | None
    speedup: float
    sim: SimConfig
    home_lat_lon_alt: tuple[float, float, float]
    sysid: int
    autopilot: str = "builtin"
    ardupilot_bin: str | None = None
    ardupilot_defaults: str | None = None
    signing_key: bytes | None = field(default=None, repr=False)
    lockstep: bool = False


def parse_args(argv: list[str] | None) -> ServerConfig:
    """Parse and validate the command line; raises UsageError with a one-line message."""
    p = _Parser(prog="fplir-sitl", description="FPLIR hexarotor SITL speaking ArduCopter MAVLink")
    p.add_argument("--out", action="append", help="udpout:HOST:PORT (repeatable)")
    p.add_argument(
        "--serve",
        default=None,
        help=f"tcpin:HOST:PORT (port 0: a free one), or 'none' (default {DEFAULT_SERVE})",
    )
    p.add_argument("--speedup", type=_positive, default=1.0, help="simulated / wall time")
    p.add_argument("--start", type=_triple, default=(0.0, 0.0, 0.0), help="N,E,D start (m)")
    p.add_argument("--wind", type=_triple, default=(0.0, 0.0, 0.0), help="N,E,D wind (m/s)")
    p.add_argument(
        "--gust",
        type=float,
        default=0.0,
        help="horizontal intensity of the Dryden gusts, m/s (sitl.wind; vertical: 0.52 of it)",
    )
    p.add_argument(
        "--home",
        type=_triple,
        default=(-35.363261, 149.165230, 584.0),
        help="lat,lon,alt of the local origin (deg, deg, m AMSL)",
    )
    p.add_argument("--sysid", type=int, default=1, help="MAVLink system id (1-255)")
    p.add_argument("--seed", type=int, default=0, help="gust seed")
    p.add_argument("--rate-hz", type=_positive, default=400.0, help="physics rate (>= 250)")
    p.add_argument(
        "--conductors",
        default=None,
        help="conductor file: the robot can land and walk on its conductors",
    )
    p.add_argument(
        "--walk-deadman-s",
        type=_deadman,
        default=None,
        help="with --conductors: a wheel command not refreshed for this long brakes the wheels "
        f"(s of vehicle time, default {WALK_DEADMAN_S:g}; inf: never)",
    )
    p.add_argument(
        "--autopilot",
        choices=AUTOPILOTS,
        default="builtin",
        help="builtin: our ArduCopter-like autopilot; ardupilot: the ArduCopter SITL binary",
    )
    p.add_argument(
        "--ardupilot-bin", default=None, help="ArduCopter SITL binary (default $ARDUCOPTER_BIN)"
    )
    p.add_argument(
        "--ardupilot-defaults",
        default=None,
        help="ArduPilot .parm files A,B loaded before the FPLIR's (default $ARDUPILOT_DEFAULTS)",
    )
    p.add_argument(
        "--signing-key",
        default=None,
        help="file of a 32-byte MAVLink 2 key: sign, and on the --out links take only frames "
        "signed with it (builtin only)",
    )
    p.add_argument(
        "--lockstep",
        action="store_true",
        help="while a companion streams setpoints, wait after each position for its setpoint "
        "before simulating on (at most --speedup; with ardupilot: ArduCopter's physics held "
        "for the service on the first --out): flights alike however loaded the host",
    )
    ns = p.parse_args(argv)
    if not 1 <= ns.sysid <= 255:
        raise UsageError(f"--sysid must be 1..255, got {ns.sysid}")
    if ns.rate_hz < 250.0:
        raise UsageError(f"--rate-hz must be at least 250, got {ns.rate_hz:g}")
    if not (math.isfinite(ns.gust) and ns.gust >= 0.0):
        raise UsageError(f"--gust must be >= 0, got {ns.gust}")
    lat, lon, _ = ns.home
    if not (-90.0 < lat < 90.0 and -180.0 <= lon <= 180.0):
        raise UsageError(f"--home latitude/longitude out of range: {lat},{lon}")
    if ns.start[2] > 0.0:
        raise UsageError(f"--start down {ns.start[2]:g} m is below the ground (down must be <= 0)")
    outs = tuple(_host_port(u, ("udpout", "udp")) for u in (ns.out or DEFAULT_OUTS))
    if ns.autopilot == "ardupilot":
        _check_ardupilot_args(ns, outs)
    else:
        if ns.ardupilot_bin is not None:
            raise UsageError("--ardupilot-bin needs --autopilot ardupilot")
        if ns.ardupilot_defaults is not None:
            raise UsageError("--ardupilot-defaults needs --autopilot ardupilot")
    if ns.walk_deadman_s is not None and ns.conductors is None:
        raise UsageError("--walk-deadman-s needs --conductors (the wheels walk on the line)")
    if ns.walk_deadman_s is not None and ns.autopilot == "ardupilot":
        raise UsageError(
            "--walk-deadman-s needs --autopilot builtin (under ArduCopter the walk's deadman "
            "is its RC_OVERRIDE_TIME)"
        )
    signing_key = _signing_key(ns.signing_key, ns.autopilot)
    serve_text = DEFAULT_SERVE if ns.serve is None else ns.serve
    serve = None if serve_text == "none" else _host_port(serve_text, ("tcpin",))
    sim = SimConfig(
        rate_hz=ns.rate_hz,
        start_ned_m=(ns.start[0], ns.start[1], 0.0),
        wind=Wind(ns.wind, ns.gust, ns.seed),
        line=_line(ns.conductors),
        walk_deadman_s=WALK_DEADMAN_S if ns.walk_deadman_s is None else ns.walk_deadman_s,
    )
    return ServerConfig(
        outs,
        serve,
        ns.speedup,
        sim,
        ns.home,
        ns.sysid,
        ns.autopilot,
        ns.ardupilot_bin,
        ns.ardupilot_defaults,
        signing_key,
        ns.lockstep,
    )


def _signing_key(path: str | None, autopilot: str) -> bytes | None:
    """The key of ``--signing-key FILE``; UsageError naming the file and what is wrong."""
    if path is None:
        return None
    if autopilot != "builtin":
        raise UsageError(
            "--signing-key needs --autopilot builtin (give ArduCopter its key with "
            "fplir-companion signing setup)"
        )
    try:
        return read_key(Path(path))
    except ValueError as exc:
        raise UsageError(f"--signing-key: {exc}") from None


def _line(conductors: str | None) -> LineModel | None:
    """The line of ``--conductors FILE``; UsageError naming the file and the key."""
    if conductors is None:
        return None
    try:
        obstacles = load_conductors(conductors)
    except ConfigError as exc:
        raise UsageError(str(exc)) from None
    return LineModel.of(obstacles)


def _check_ardupilot_args(ns: argparse.Namespace, outs: tuple[tuple[str, int], ...]) -> None:
    """UsageError for a flag that ``--autopilot ardupilot`` cannot honour."""
    if len(outs) > 2:
        raise UsageError(
            f"--autopilot ardupilot bridges at most two --out addresses, got {len(outs)}"
        )
    for host, port in outs:
        if host != "127.0.0.1":
            raise UsageError(
                f"--autopilot ardupilot sends only to 127.0.0.1, not {host}:{port} in --out"
            )
    if len({port for _, port in outs}) != len(outs):
        raise UsageError("--autopilot ardupilot needs two different --out ports")
    if ns.rate_hz > 800.0:
        raise UsageError(
            f"--rate-hz {ns.rate_hz:g} cannot be honoured with --autopilot ardupilot "
            "(at most 800: ArduCopter's loop runs at half of it, at most 400 Hz)"
        )
