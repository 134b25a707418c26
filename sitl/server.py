"""``fplir-sitl``: the MAVLink 2 endpoint of the simulator, speaking like ArduCopter.

One process, one thread: the physics advances in whole fixed steps locked to the wall clock
times ``--speedup``; between batches of steps the sockets are polled with ``select``. The
physics never waits on I/O (sends are non-blocking; a slow TCP client loses messages, not the
vehicle). Commands act at the next physics step. All MAVLink time fields are simulated time.

Transports: ``--out udpout:HOST:PORT`` (repeatable; datagrams go to that address and replies
from it are read) and ``--serve tcpin:HOST:PORT`` (any number of TCP clients). Every link gets
every stream and every reply.

``--autopilot ardupilot`` flies the same physics under the real ArduCopter SITL instead of the
built-in autopilot: ArduCopter (``--model JSON``) runs in a private loopback-only network
namespace, :mod:`sitl.ardupilot_json` answers its servo packets there (lock-stepped, on a
thread), and its MAVLink endpoints are its own serial ports, bridged to the addresses the flags
give: SERIAL1 and SERIAL0 to the ``--out`` addresses, SERIAL2 to the ``--serve`` TCP clients
(any number, whole MAVLink frames both ways: ``sim.arducopter.TcpServeBridge``).

``--signing-key FILE`` (built-in autopilot) signs and checks like ArduCopter with a key in its
storage: every frame sent is signed; the ``--serve`` TCP clients are its first channel
(SERIAL0), which takes unsigned frames too; on the ``--out`` links only frames signed with the
key (and RADIO_STATUS, a radio's own) are read. SETUP_SIGNING changes the key (or, all zeros,
turns signing off), except while armed, as ArduCopter does; it starts without a key unless
``--signing-key`` gives one.
"""

from __future__ import annotations

import argparse
import contextlib
import gc
import math
import os
import select
import signal
import socket
import struct
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from types import FrameType
from typing import Any, ClassVar

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from fplir_companion.errors import ConfigError
from fplir_companion.files.conductorfile import load_conductors
from fplir_companion.files.keyfile import read_key
from fplir_companion.guidance.conductors import Conductor, Tower
from fplir_companion.mavlink.signing import Signer
from sitl.ardupilot_json import JSON_PORT, JsonPhysics
from sitl.autopilot import FORCE_MAGIC, Mode, decode_position_target
from sitl.dynamics import euler_from_quat
from sitl.line import LineModel
from sitl.sim import SimConfig, Simulation
from sitl.wind import Wind

EARTH_RADIUS_M = 6378137.0
DEFAULT_OUTS = ("udpout:127.0.0.1:14540", "udpout:127.0.0.1:14550")
DEFAULT_SERVE = "tcpin:127.0.0.1:5760"
AUTOPILOTS = ("builtin", "ardupilot")
#: ArduCopter parameters of the FPLIR, loaded after the ArduPilot defaults.
FPLIR_PARM = Path(__file__).resolve().parent / "ardupilot" / "fplir-hexa.parm"
COMP_ID = 1
_M = mavlink2

# Default stream rates (Hz of simulated time); MAV_CMD_SET_MESSAGE_INTERVAL changes them.
DEFAULT_RATES_HZ: dict[int, float] = {
    _M.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    _M.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
    _M.MAVLINK_MSG_ID_ATTITUDE: 10.0,
    _M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 10.0,
    _M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 10.0,
    _M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 10.0,
    _M.MAVLINK_MSG_ID_GPS_RAW_INT: 2.0,
    _M.MAVLINK_MSG_ID_HOME_POSITION: 0.5,
    _M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 1.0,
    _M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED: 4.0,
    _M.MAVLINK_MSG_ID_VFR_HUD: 4.0,
}


class UsageError(ValueError):
    """A bad command-line argument: reported on one line, exit code 2."""


# ---------------------------------------------------------------------- arguments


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
        help="conductor file: the robot can land and walk on its conductors (builtin only)",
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
    signing_key = _signing_key(ns.signing_key, ns.autopilot)
    serve_text = DEFAULT_SERVE if ns.serve is None else ns.serve
    serve = None if serve_text == "none" else _host_port(serve_text, ("tcpin",))
    sim = SimConfig(
        rate_hz=ns.rate_hz,
        start_ned_m=(ns.start[0], ns.start[1], 0.0),
        wind=Wind(ns.wind, ns.gust, ns.seed),
        line=_line(ns.conductors, ns.autopilot),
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


def _line(conductors: str | None, autopilot: str) -> LineModel | None:
    """The line of ``--conductors FILE``; UsageError naming the file and the key."""
    if conductors is None:
        return None
    if autopilot != "builtin":
        raise UsageError("--conductors needs --autopilot builtin")
    try:
        obstacles = load_conductors(conductors)
    except ConfigError as exc:
        raise UsageError(str(exc)) from None
    return LineModel(
        [o for o in obstacles if isinstance(o, Conductor)],
        [o for o in obstacles if isinstance(o, Tower)],
    )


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


# ---------------------------------------------------------------------- links


#: What ArduCopter takes unsigned on every channel once it has a key: a radio's own reports.
_UNSIGNED_ACCEPTED = frozenset({_M.MAVLINK_MSG_ID_RADIO_STATUS, _M.MAVLINK_MSG_ID_RADIO})


class _Link:
    """One MAVLink peer: a socket plus its own parser (streams of bytes are per peer).

    ``first_channel``: the link takes unsigned frames even with a key, as ArduCopter's SERIAL0.
    """

    def __init__(
        self,
        sock: socket.socket,
        addr: tuple[str, int] | None,
        sysid: int,
        first_channel: bool = False,
    ) -> None:
        self.sock = sock
        self.addr = addr
        self.first_channel = first_channel
        self.parser = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=COMP_ID)
        self.parser.robust_parsing = True
        self.alive = True

    def use_key(self, key: bytes | None) -> None:
        """Check incoming signatures with ``key`` (pymavlink's check); None: take anything.

        A frame that fails is parsed as bad data, never handled.
        """
        signing = mavlink2.MAVLinkSigning()
        if key is not None:
            signing.secret_key = key
            first = self.first_channel
            signing.allow_unsigned_callback = lambda _mav, msg_id: (
                first or msg_id in _UNSIGNED_ACCEPTED
            )
        self.parser.signing = signing

    def send(self, buf: bytes) -> None:
        try:
            if self.addr is not None:
                self.sock.sendto(buf, self.addr)
            else:
                self.sock.send(buf, socket.MSG_DONTWAIT)
        except (BlockingIOError, InterruptedError):
            pass  # a slow peer loses this message; the physics never waits
        except OSError:
            if self.addr is None:
                self.alive = False  # TCP peer gone; UDP errors (nobody listening) are normal

    def receive(self) -> list[Any]:
        try:
            data = self.sock.recv(65536)
        except (BlockingIOError, InterruptedError):
            return []
        except OSError:
            data = b""
            if self.addr is not None:
                return []
        if not data and self.addr is None:
            self.alive = False
            return []
        try:
            msgs = self.parser.parse_buffer(data)
        except Exception:  # corrupt input must never take the vehicle down
            return []
        return list(msgs or [])


def open_listener(address: tuple[str, int]) -> socket.socket:
    """The listening, non-blocking TCP socket of ``--serve`` (port 0: a free one); OSError
    when the address cannot be used."""
    ls = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    try:
        ls.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        ls.bind(address)
        ls.listen(8)
        ls.setblocking(False)
    except BaseException:
        ls.close()
        raise
    return ls


class _FanOut:
    """File-like sink for the encoder: every packed message goes to every live link."""

    def __init__(self) -> None:
        self.links: list[_Link] = []

    def write(self, buf: bytes) -> None:
        for link in self.links:
            link.send(bytes(buf))


# ---------------------------------------------------------------------- parameters


@dataclass(frozen=True)
class _Param:
    name: str
    field: str  # AutopilotParams field, or "wind.N" etc.
    scale: float  # MAVLink value = SI value * scale
    low: float
    high: float


PARAMS: tuple[_Param, ...] = (
    _Param("ANGLE_MAX", "angle_max_rad", 18000.0 / math.pi, 1000.0, 8000.0),
    _Param("DISARM_DELAY", "disarm_delay_s", 1.0, 0.0, 127.0),
    _Param("GUID_TIMEOUT", "guid_timeout_s", 1.0, 0.1, 5.0),
    _Param("LAND_SPEED", "land_speed_m_s", 100.0, 30.0, 200.0),
    _Param("RTL_ALT", "rtl_alt_m", 100.0, 200.0, 300000.0),
    _Param("SIM_WIND_D", "wind.2", 1.0, -10.0, 10.0),
    _Param("SIM_WIND_E", "wind.1", 1.0, -30.0, 30.0),
    _Param("SIM_WIND_GUST", "wind.gust", 1.0, 0.0, 10.0),
    _Param("SIM_WIND_N", "wind.0", 1.0, -30.0, 30.0),
    _Param("WPNAV_ACCEL", "accel_xy_m_s2", 100.0, 50.0, 500.0),
    _Param("WPNAV_SPEED", "speed_xy_m_s", 100.0, 20.0, 2000.0),
    _Param("WPNAV_SPEED_DN", "speed_down_m_s", 100.0, 10.0, 500.0),
    _Param("WPNAV_SPEED_UP", "speed_up_m_s", 100.0, 10.0, 1000.0),
)
_PARAM_INDEX = {p.name: i for i, p in enumerate(PARAMS)}


# ---------------------------------------------------------------------- server


class SitlServer:
    """The simulation plus its MAVLink endpoint."""

    def __init__(self, config: ServerConfig) -> None:
        self.config = config
        self.sim = Simulation(config.sim)
        self.sysid = config.sysid
        self.fanout = _FanOut()
        self.mav = mavlink2.MAVLink(self.fanout, srcSystem=self.sysid, srcComponent=COMP_ID)
        self.signing_key: bytes | None = None
        self.stop_requested = False
        self._udp: list[_Link] = []
        self._listen: socket.socket | None = None
        self.tcp_port: int | None = None
        self._intervals_s = {k: 1.0 / v for k, v in DEFAULT_RATES_HZ.items()}
        self._next_due_s = dict.fromkeys(self._intervals_s, 0.0)
        self._next_any_s = 0.0
        lat, lon, alt = config.home_lat_lon_alt
        self._lat0, self._lon0, self._alt0 = lat, lon, alt
        self._coslat0 = math.cos(math.radians(lat))
        self._senders: dict[int, Callable[[], None]] = {
            _M.MAVLINK_MSG_ID_HEARTBEAT: self._send_heartbeat,
            _M.MAVLINK_MSG_ID_SYS_STATUS: self._send_sys_status,
            _M.MAVLINK_MSG_ID_ATTITUDE: self._send_attitude,
            _M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: self._send_attitude_quaternion,
            _M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: self._send_local_position,
            _M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: self._send_global_position,
            _M.MAVLINK_MSG_ID_GPS_RAW_INT: self._send_gps_raw,
            _M.MAVLINK_MSG_ID_HOME_POSITION: self._send_home,
            _M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: self._send_extended_sys_state,
            _M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED: self._send_position_target,
            _M.MAVLINK_MSG_ID_VFR_HUD: self._send_vfr_hud,
            _M.MAVLINK_MSG_ID_AUTOPILOT_VERSION: self._send_autopilot_version,
        }

    # -------------------------------------------------------------- sockets

    def open(self) -> None:
        """Create the sockets; raises OSError when an address cannot be used."""
        for host, port in self.config.outs:
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.setblocking(False)
            s.bind(("127.0.0.1" if host.startswith("127.") else "0.0.0.0", 0))
            link = _Link(s, (host, port), self.sysid)
            self._udp.append(link)
            self.fanout.links.append(link)
        if self.config.serve is not None:
            self._listen = open_listener(self.config.serve)
            self.tcp_port = self._listen.getsockname()[1]
        self.use_signing_key(self.config.signing_key)

    def use_signing_key(self, key: bytes | None) -> None:
        """Sign with ``key`` and check with it on every link (None: neither)."""
        self.signing_key = key
        if key is None:
            self.mav.signing = mavlink2.MAVLinkSigning()
        else:
            Signer(key).install(self.mav)  # timestamps that follow the wall clock
        for link in self.fanout.links:
            link.use_key(key)

    def close(self) -> None:
        """Close every socket."""
        for link in self.fanout.links:
            link.sock.close()
        self.fanout.links.clear()
        if self._listen is not None:
            self._listen.close()
            self._listen = None

    # -------------------------------------------------------------- main loop

    def run(self, max_wall_s: float = math.inf) -> None:
        """Run until ``stop_requested`` (signal) or ``max_wall_s`` of wall time."""
        sim = self.sim
        rate = 1.0 / sim.dt_s
        speedup = self.config.speedup
        t0 = time.monotonic()
        # Bounded batches keep commands flowing even when the physics has to catch up.
        max_batch = max(1, round(0.02 * rate))
        while not self.stop_requested:
            elapsed = time.monotonic() - t0
            if elapsed > max_wall_s:
                break
            target = math.floor(elapsed * speedup * rate)
            n = 0
            while sim.steps < target and n < max_batch:
                sim.step()
                n += 1
                if sim.time_s >= self._next_any_s:
                    self._send_due_streams()
            self._flush_statustexts()
            wait = (sim.steps + 1) / (rate * speedup) - (time.monotonic() - t0)
            self._poll(min(max(wait, 0.0), 0.05) if sim.steps >= target else 0.0)

    def _poll(self, timeout_s: float) -> None:
        socks: list[Any] = [link.sock for link in self.fanout.links]
        if self._listen is not None:
            socks.append(self._listen)
        try:
            ready, _, _ = select.select(socks, [], [], timeout_s)
        except (InterruptedError, ValueError):
            return
        for sock in ready:
            if sock is self._listen:
                self._accept()
                continue
            for link in self.fanout.links:
                if link.sock is sock:
                    for msg in link.receive():
                        self._handle(msg)
        dead = [link for link in self.fanout.links if not link.alive]
        for link in dead:
            link.sock.close()
            self.fanout.links.remove(link)

    def _accept(self) -> None:
        assert self._listen is not None
        try:
            conn, _ = self._listen.accept()
        except OSError:
            return
        conn.setblocking(False)
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        link = _Link(conn, None, self.sysid, first_channel=True)
        link.use_key(self.signing_key)
        self.fanout.links.append(link)
        # A new client learns the vehicle at once rather than at the next 1 Hz heartbeat.
        self._send_heartbeat()

    # -------------------------------------------------------------- streams

    @property
    def time_boot_ms(self) -> int:
        """Simulated milliseconds since boot."""
        return int(self.sim.time_s * 1000.0) & 0xFFFFFFFF

    def _send_due_streams(self) -> None:
        t = self.sim.time_s
        nxt = math.inf
        for msg_id, due in self._next_due_s.items():
            if t >= due:
                self._senders[msg_id]()
                interval = self._intervals_s[msg_id]
                due += interval
                if due <= t:  # behind (e.g. rate raised): skip, never burst
                    due = t + interval
                self._next_due_s[msg_id] = due
            nxt = min(nxt, self._next_due_s[msg_id])
        self._next_any_s = nxt

    def _set_interval(self, msg_id: int, interval_us: float) -> bool:
        if msg_id not in self._senders or msg_id == _M.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            return False
        if interval_us < 0:
            self._intervals_s.pop(msg_id, None)
            self._next_due_s.pop(msg_id, None)
        else:
            if interval_us == 0:
                if msg_id not in DEFAULT_RATES_HZ:
                    return False
                interval_s = 1.0 / DEFAULT_RATES_HZ[msg_id]
            else:
                interval_s = max(interval_us * 1e-6, self.sim.dt_s)
            self._intervals_s[msg_id] = interval_s
            self._next_due_s[msg_id] = self.sim.time_s
        self._next_any_s = min(self._next_due_s.values(), default=math.inf)
        return True

    def _flush_statustexts(self) -> None:
        for severity, text in self.sim.pop_statustexts():
            self.mav.statustext_send(severity, text.encode()[:50])

    def _send_heartbeat(self) -> None:
        ap = self.sim.autopilot
        base = _M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | _M.MAV_MODE_FLAG_STABILIZE_ENABLED
        if ap.mode == Mode.GUIDED:
            base |= _M.MAV_MODE_FLAG_GUIDED_ENABLED
        if ap.armed:
            base |= _M.MAV_MODE_FLAG_SAFETY_ARMED
        status = _M.MAV_STATE_ACTIVE if ap.armed else _M.MAV_STATE_STANDBY
        self.mav.heartbeat_send(
            _M.MAV_TYPE_HEXAROTOR, _M.MAV_AUTOPILOT_ARDUPILOTMEGA, base, int(ap.mode), status
        )

    def _send_sys_status(self) -> None:
        sensors = (
            _M.MAV_SYS_STATUS_SENSOR_3D_GYRO
            | _M.MAV_SYS_STATUS_SENSOR_3D_ACCEL
            | _M.MAV_SYS_STATUS_SENSOR_3D_MAG
            | _M.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
            | _M.MAV_SYS_STATUS_SENSOR_GPS
            | _M.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
            | _M.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
            | _M.MAV_SYS_STATUS_SENSOR_YAW_POSITION
            | _M.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
            | _M.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
            | _M.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
            | _M.MAV_SYS_STATUS_AHRS
            | _M.MAV_SYS_STATUS_PREARM_CHECK
        )
        # 12S pack at 50.4 V; the current follows the collective thrust.
        current_ca = int(self.sim.autopilot.throttle_pct * 60.0)
        self.mav.sys_status_send(
            sensors, sensors, sensors, 200, 50400, current_ca, 100, 0, 0, 0, 0, 0, 0
        )

    def _send_attitude(self) -> None:
        st = self.sim.state
        roll, pitch, yaw = euler_from_quat(st.quat_wxyz)
        p, q, r = st.rate_frd_rad_s
        self.mav.attitude_send(self.time_boot_ms, roll, pitch, yaw, p, q, r)

    def _send_attitude_quaternion(self) -> None:
        st = self.sim.state
        w, x, y, z = st.quat_wxyz
        p, q, r = st.rate_frd_rad_s
        self.mav.attitude_quaternion_send(self.time_boot_ms, w, x, y, z, p, q, r)

    def _send_local_position(self) -> None:
        st = self.sim.state
        (n, e, d), (vn, ve, vd) = st.pos_ned_m, st.vel_ned_m_s
        self.mav.local_position_ned_send(self.time_boot_ms, n, e, d, vn, ve, vd)

    def _lat_lon_e7(self, north_m: float, east_m: float) -> tuple[int, int]:
        lat = self._lat0 + math.degrees(north_m / EARTH_RADIUS_M)
        lon = self._lon0 + math.degrees(east_m / (EARTH_RADIUS_M * self._coslat0))
        return round(lat * 1e7), round(lon * 1e7)

    def _send_global_position(self) -> None:
        st = self.sim.state
        (n, e, d), (vn, ve, vd) = st.pos_ned_m, st.vel_ned_m_s
        lat, lon = self._lat_lon_e7(n, e)
        yaw = euler_from_quat(st.quat_wxyz)[2]
        hdg = round(math.degrees(yaw) % 360.0 * 100.0) % 36000
        self.mav.global_position_int_send(
            self.time_boot_ms,
            lat,
            lon,
            round((self._alt0 - d) * 1000.0),
            round(-d * 1000.0),
            round(vn * 100.0),
            round(ve * 100.0),
            round(vd * 100.0),
            hdg,
        )

    def _send_gps_raw(self) -> None:
        st = self.sim.state
        (n, e, d), (vn, ve, _) = st.pos_ned_m, st.vel_ned_m_s
        lat, lon = self._lat_lon_e7(n, e)
        speed = math.hypot(vn, ve)
        cog = round(math.degrees(math.atan2(ve, vn)) % 360.0 * 100.0) % 36000 if speed > 0.1 else 0
        self.mav.gps_raw_int_send(
            int(self.sim.time_s * 1e6),
            _M.GPS_FIX_TYPE_3D_FIX,
            lat,
            lon,
            round((self._alt0 - d) * 1000.0),
            70,
            110,
            round(speed * 100.0),
            cog,
            16,
        )

    def _send_home(self) -> None:
        lat, lon = self._lat_lon_e7(0.0, 0.0)
        self.mav.home_position_send(
            lat,
            lon,
            round(self._alt0 * 1000.0),
            0.0,
            0.0,
            0.0,
            [1.0, 0.0, 0.0, 0.0],
            0.0,
            0.0,
            0.0,
            int(self.sim.time_s * 1e6),
        )

    def _send_extended_sys_state(self) -> None:
        self.mav.extended_sys_state_send(
            _M.MAV_VTOL_STATE_UNDEFINED, int(self.sim.autopilot.landed_state)
        )

    def _send_position_target(self) -> None:
        pt = self.sim.autopilot.position_target()
        (x, y, z), (vx, vy, vz), (ax, ay, az) = pt.pos_ned_m, pt.vel_ned_m_s, pt.acc_ned_m_s2
        self.mav.position_target_local_ned_send(
            self.time_boot_ms,
            _M.MAV_FRAME_LOCAL_NED,
            pt.type_mask,
            x,
            y,
            z,
            vx,
            vy,
            vz,
            ax,
            ay,
            az,
            pt.yaw_rad,
            pt.yaw_rate_rad_s,
        )

    def _send_vfr_hud(self) -> None:
        st = self.sim.state
        (_, _, d), (vn, ve, vd) = st.pos_ned_m, st.vel_ned_m_s
        w = self.sim.wind.at(self.sim.time_s)
        air = math.hypot(vn - w[0], ve - w[1])
        hdg = round(math.degrees(euler_from_quat(st.quat_wxyz)[2])) % 360
        self.mav.vfr_hud_send(
            air,
            math.hypot(vn, ve),
            hdg,
            round(self.sim.autopilot.throttle_pct),
            self._alt0 - d,
            -vd,
        )

    def _send_autopilot_version(self) -> None:
        caps = (
            _M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
            | _M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
            | _M.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
            | _M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
        )
        version = (4 << 24) | (5 << 16) | (0 << 8) | 255  # reports itself as Copter 4.5.0
        self.mav.autopilot_version_send(
            caps,
            version,
            0,
            0,
            0,
            [0] * 8,
            [0] * 8,
            [0] * 8,
            0,
            0,
            0x4650_4C49_5200 + self.sysid,
        )

    # -------------------------------------------------------------- incoming

    def _for_us(self, target_system: int, target_component: int | None = None) -> bool:
        if target_system not in (0, self.sysid):
            return False
        return target_component is None or target_component in (0, COMP_ID)

    def _handle(self, msg: Any) -> None:
        try:
            kind = msg.get_type()
        except Exception:
            return
        handler = self._handlers.get(kind)
        if handler is None:
            return
        # Malformed fields in a well-framed message: ignore it, change nothing.
        with contextlib.suppress(ValueError, TypeError, OverflowError, AttributeError):
            handler(self, msg)
        self._flush_statustexts()

    def _on_command_long(self, msg: Any) -> None:
        if not self._for_us(msg.target_system, msg.target_component):
            return
        params = (
            msg.param1,
            msg.param2,
            msg.param3,
            msg.param4,
            msg.param5,
            msg.param6,
            msg.param7,
        )
        self._command(msg, msg.command, params)

    def _on_command_int(self, msg: Any) -> None:
        if not self._for_us(msg.target_system, msg.target_component):
            return
        params = (msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x), float(msg.y), msg.z)
        self._command(msg, msg.command, params)

    def _ack(self, msg: Any, command: int, result: int) -> None:
        self.mav.command_ack_send(
            command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
        )

    def _command(self, msg: Any, command: int, p: tuple[float, ...]) -> None:
        ap = self.sim.autopilot
        now = self.sim.time_s
        ok, failed = _M.MAV_RESULT_ACCEPTED, _M.MAV_RESULT_FAILED
        result = _M.MAV_RESULT_UNSUPPORTED
        after: Callable[[], None] | None = None
        if command == _M.MAV_CMD_COMPONENT_ARM_DISARM:
            force = p[1] == FORCE_MAGIC
            if p[0] == 1.0:
                result = ok if ap.arm(now, force=force).accepted else failed
            elif p[0] == 0.0:
                result = ok if ap.disarm(now, force=force).accepted else failed
            else:
                result = _M.MAV_RESULT_DENIED
        elif command == _M.MAV_CMD_DO_SET_MODE:
            if int(p[0]) & _M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED and math.isfinite(p[1]):
                result = ok if ap.set_mode(int(p[1]), now).accepted else failed
            else:
                result = failed
        elif command == _M.MAV_CMD_NAV_TAKEOFF:
            result = ok if ap.takeoff(p[6], now).accepted else failed
        elif command == _M.MAV_CMD_NAV_LAND:
            result = ok if ap.land(now).accepted else failed
        elif command == _M.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            result = ok if ap.set_mode(Mode.RTL, now).accepted else failed
        elif command == _M.MAV_CMD_SET_MESSAGE_INTERVAL:
            if math.isfinite(p[0]) and math.isfinite(p[1]):
                result = ok if self._set_interval(int(p[0]), p[1]) else failed
            else:
                result = failed
        elif command == _M.MAV_CMD_REQUEST_MESSAGE:
            msg_id = int(p[0]) if math.isfinite(p[0]) else -1
            sender = self._senders.get(msg_id)
            result = ok if sender is not None else failed
            after = sender
        elif command == _M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            result, after = ok, self._send_autopilot_version
        elif command == _M.MAV_CMD_GET_HOME_POSITION:
            result, after = ok, self._send_home
        elif command == _M.MAV_CMD_DO_SET_ACTUATOR:
            # The walking wheels: param1 in [-1, 1] of the line's max walking speed (0 brakes),
            # positive toward increasing arc length of the conductor (docs/sitl.md).
            if self.sim.config.line is not None and math.isfinite(p[0]) and abs(p[0]) <= 1.0:
                self.sim.walk_cmd = p[0]
                result = ok
            else:
                result = _M.MAV_RESULT_DENIED
        self._ack(msg, command, result)
        self._flush_statustexts()
        if after is not None:
            after()

    def _on_set_mode(self, msg: Any) -> None:
        if not self._for_us(msg.target_system):
            return
        ap = self.sim.autopilot
        if msg.base_mode & _M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            accepted = ap.set_mode(msg.custom_mode, self.sim.time_s).accepted
        else:
            accepted = False
        # ArduPilot acknowledges SET_MODE with the message id in the command field.
        res = _M.MAV_RESULT_ACCEPTED if accepted else _M.MAV_RESULT_FAILED
        self._ack(msg, _M.MAVLINK_MSG_ID_SET_MODE, res)

    def _on_set_position_target(self, msg: Any) -> None:
        if not self._for_us(msg.target_system, msg.target_component):
            return
        target = decode_position_target(
            msg.coordinate_frame,
            msg.type_mask,
            (msg.x, msg.y, msg.z),
            (msg.vx, msg.vy, msg.vz),
            (msg.afx, msg.afy, msg.afz),
            msg.yaw,
            msg.yaw_rate,
            self.sim.state,
        )
        self.sim.autopilot.set_position_target(target, self.sim.time_s)

    # parameters --------------------------------------------------------

    def _param_value(self, index: int) -> float:
        prm = PARAMS[index]
        wind = self.sim.wind
        if prm.field == "wind.gust":
            si = wind.gust_std_m_s
        elif prm.field.startswith("wind."):
            si = wind.steady_ned_m_s[int(prm.field[-1])]
        else:
            si = float(getattr(self.sim.autopilot.params, prm.field))
        return si * prm.scale

    def _send_param(self, index: int) -> None:
        self.mav.param_value_send(
            PARAMS[index].name.encode(),
            self._param_value(index),
            _M.MAV_PARAM_TYPE_REAL32,
            len(PARAMS),
            index,
        )

    def _on_param_request_list(self, msg: Any) -> None:
        if self._for_us(msg.target_system, msg.target_component):
            for i in range(len(PARAMS)):
                self._send_param(i)

    @staticmethod
    def _param_name(raw: Any) -> str:
        if isinstance(raw, bytes):
            raw = raw.decode("ascii", "replace")
        return str(raw).split("\x00", 1)[0]

    def _on_param_request_read(self, msg: Any) -> None:
        if not self._for_us(msg.target_system, msg.target_component):
            return
        if msg.param_index >= 0:
            index = msg.param_index if msg.param_index < len(PARAMS) else None
        else:
            index = _PARAM_INDEX.get(self._param_name(msg.param_id))
        if index is not None:
            self._send_param(index)

    def _on_param_set(self, msg: Any) -> None:
        if not self._for_us(msg.target_system, msg.target_component):
            return
        index = _PARAM_INDEX.get(self._param_name(msg.param_id))
        if index is None:
            return  # unknown names are ignored, as ArduPilot does
        prm = PARAMS[index]
        value = float(msg.param_value)
        if math.isfinite(value) and prm.low <= value <= prm.high:
            si = value / prm.scale
            if prm.field.startswith("wind."):
                w = self.sim.wind
                steady = list(w.steady_ned_m_s)
                gust = w.gust_std_m_s
                if prm.field == "wind.gust":
                    gust = si
                else:
                    steady[int(prm.field[-1])] = si
                self.sim.wind = Wind((steady[0], steady[1], steady[2]), gust, w.seed)
            else:
                self.sim.autopilot.set_params(replace(self.sim.autopilot.params, **{prm.field: si}))
        # Out-of-range values are refused by answering with the unchanged value.
        self._send_param(index)

    def _on_setup_signing(self, msg: Any) -> None:
        """ArduCopter's handling: refused while armed; all zeros turn signing off."""
        if not self._for_us(msg.target_system, msg.target_component):
            return
        if self.sim.autopilot.armed:
            self.mav.statustext_send(
                _M.MAV_SEVERITY_WARNING, b"ERROR: Won't setup signing when armed"
            )
            return
        key = bytes(msg.secret_key)
        if len(key) != 32:
            return
        if not any(key) and msg.initial_timestamp == 0:
            self.use_signing_key(None)
        else:
            self.use_signing_key(key)
            self.mav.signing.timestamp = msg.initial_timestamp

    _handlers: ClassVar[dict[str, Callable[[SitlServer, Any], None]]] = {
        "COMMAND_LONG": _on_command_long,
        "COMMAND_INT": _on_command_int,
        "SET_MODE": _on_set_mode,
        "SET_POSITION_TARGET_LOCAL_NED": _on_set_position_target,
        "PARAM_REQUEST_LIST": _on_param_request_list,
        "PARAM_REQUEST_READ": _on_param_request_read,
        "PARAM_SET": _on_param_set,
        "SETUP_SIGNING": _on_setup_signing,
    }


# ---------------------------------------------------------------------- ArduCopter


class _Interrupted(Exception):
    """SIGINT or SIGTERM while ArduCopter is starting."""


class JsonBackendThread:
    """The socket side of :class:`~sitl.ardupilot_json.JsonPhysics`, on its own thread.

    ArduCopter's JSON backend sends each servo packet to UDP 9002 and blocks until the reply:
    this thread answers every datagram at once (``recvfrom``, ``handle_datagram``, ``sendto``
    to the sender), so the pair runs in lock-step as fast as both can go. Warnings of the
    frame bookkeeping (lost frames, an ArduCopter restart) go to stderr, one line each;
    nothing else is printed or logged per frame.

    The socket is blocking with a kernel receive timeout (SO_RCVTIMEO, so that :meth:`close`
    is seen within it), not a Python one: with a Python timeout every ``recvfrom`` and
    ``sendto`` first polls the socket, two more system calls per frame, each letting another
    thread take the GIL while ArduCopter waits for the reply.
    """

    #: How often the thread looks at the stop flag while no frame comes.
    POLL_S = 0.2

    def __init__(self, physics: JsonPhysics) -> None:
        self.physics = physics
        self.error: BaseException | None = None
        self._stop = threading.Event()
        self._sock: socket.socket | None = None
        self._thread: threading.Thread | None = None

    def start(self, sock: socket.socket) -> None:
        """Serve ArduCopter on ``sock`` (bound to its JSON port) until :meth:`close`."""
        sock.settimeout(None)
        usec = round(self.POLL_S * 1e6)
        sock.setsockopt(
            socket.SOL_SOCKET,
            socket.SO_RCVTIMEO,
            struct.pack("@ll", usec // 1000000, usec % 1000000),
        )
        self._sock = sock
        self._thread = threading.Thread(
            target=self._run, args=(sock,), name="json-physics", daemon=True
        )
        self._thread.start()

    def alive(self) -> bool:
        """Whether the thread is serving."""
        return self._thread is not None and self._thread.is_alive()

    def close(self, timeout_s: float = 2.0) -> None:
        """Stop the thread (bounded join) and close the socket; idempotent."""
        self._stop.set()
        if self._thread is not None and self._thread.is_alive():
            self._thread.join(timeout_s)
        if self._sock is not None:
            self._sock.close()

    def _run(self, sock: socket.socket) -> None:
        physics = self.physics
        # The per-frame path: bound methods looked up once.
        handle = physics.handle_datagram
        recvfrom = sock.recvfrom
        sendto = sock.sendto
        stopped = self._stop.is_set
        warnings = physics.warnings
        try:
            while not stopped():
                try:
                    data, addr = recvfrom(512)
                except OSError:
                    continue  # the receive timeout, or ICMP from a reply to an ArduCopter gone
                reply = handle(data)
                if reply is not None:
                    try:  # noqa: SIM105 - no context manager per frame
                        sendto(reply, addr)
                    except OSError:
                        pass  # ArduCopter gone: it re-sends the frame when it is back
                if warnings:
                    for line in warnings:
                        print(f"fplir-sitl: warning: {line}", file=sys.stderr, flush=True)
                    warnings.clear()
        except BaseException as exc:  # reported by run_ardupilot
            self.error = exc


def ardupilot_run_params(rate_hz: float, sysid: int = 1) -> dict[str, float]:
    """SITL-run parameters for ArduCopter: physics at ``rate_hz``, its main loop at half that,
    MAVLink system id ``sysid`` (MAV_SYSID; SYSID_THISMAV before ArduPilot 4.7), so that
    ``--sysid`` means what it means for the built-in autopilot.

    ArduCopter refuses to arm unless its gyro rate (the JSON frame rate) is at least 1.8 × its
    loop rate, so ``--rate-hz 400`` (the physics step of the built-in SITL) runs its loop at
    200 Hz and ``--rate-hz 800`` at its usual 400 Hz. Its logs are off: the working directory
    is deleted at the end anyway, and writing them costs speed.
    """
    return {
        "SIM_RATE_HZ": rate_hz,
        "SCHED_LOOP_RATE": float(round(rate_hz / 2.0)),
        "LOG_BACKEND_TYPE": 0.0,
        "MAV_SYSID": float(sysid),
    }


def run_ardupilot(config: ServerConfig) -> int:
    """``--autopilot ardupilot``: ArduCopter SITL flying our physics; returns the exit code.

    ArduCopter gets ``--defaults`` = ``--ardupilot-defaults`` or ARDUPILOT_DEFAULTS (or the
    ``params/`` beside the binary) followed by :data:`FPLIR_PARM`, ``--model JSON:127.0.0.1``,
    ``--speedup``, ``--home`` (heading 0, the robot's start yaw), SIM_RATE_HZ = ``--rate-hz``
    and MAV_SYSID = ``--sysid``; it runs in a private network namespace where the physics
    backend's socket is bound (UDP 9002). Its SERIAL1 is bridged to the first ``--out`` port on
    127.0.0.1, SERIAL0 to the second (a free port when only one is given), SERIAL2 to the TCP
    clients of ``--serve`` (its socket is bound first, in the root namespace). Start-up problems
    are one line on stderr and exit code 2, with nothing left running; SIGINT/SIGTERM stop
    ArduCopter, close the clients and delete the namespace (exit 0).
    """
    from fplir_companion.errors import ConfigError, LinkError
    from fplir_companion.sim import arducopter as ac

    def fail(message: str) -> int:
        print(f"fplir-sitl: error: {message}", file=sys.stderr, flush=True)
        return 2

    env = dict(os.environ)
    if config.ardupilot_bin is not None:
        env[ac.ARDUCOPTER_BIN_ENV] = config.ardupilot_bin
    if config.ardupilot_defaults is not None:
        env[ac.ARDUPILOT_DEFAULTS_ENV] = config.ardupilot_defaults
    try:
        found = ac.arducopter_from_env(env)
    except ConfigError as exc:
        if config.ardupilot_bin is not None and exc.source == ac.ARDUCOPTER_BIN_ENV:
            return fail(f"--ardupilot-bin: {exc.reason}")
        if config.ardupilot_defaults is not None and exc.source == ac.ARDUPILOT_DEFAULTS_ENV:
            return fail(f"--ardupilot-defaults: {exc.reason}")
        return fail(str(exc))
    if found is None:
        return fail(f"--autopilot ardupilot needs --ardupilot-bin or {ac.ARDUCOPTER_BIN_ENV}")
    binary, defaults = found
    if not FPLIR_PARM.is_file():
        return fail(f"the FPLIR parameter file {FPLIR_PARM} is missing")
    if not ac._can_use_netns():
        return fail("--autopilot ardupilot needs root and ip(8): ArduCopter runs in a netns")
    listener = None
    if config.serve is not None:
        try:
            listener = open_listener(config.serve)
        except OSError as exc:
            host, port = config.serve
            return fail(f"cannot open socket: --serve tcpin:{host}:{port}: {exc.strerror or exc}")

    physics = JsonPhysics(
        vehicle=config.sim.vehicle,
        wind=config.sim.wind,
        start_ned_m=config.sim.start_ned_m,
        start_yaw_rad=config.sim.start_yaw_rad,
    )
    backend = JsonBackendThread(physics)
    stop = threading.Event()
    starting = True

    def on_signal(signum: int, frame: FrameType | None) -> None:
        # Interrupts the start once: a second signal must not cut short the clean-up the
        # first one began (stopping ArduCopter, deleting the namespace).
        nonlocal starting
        del signum, frame
        stop.set()
        if starting:
            starting = False
            raise _Interrupted

    def on_netns(netns: str | None) -> None:
        if netns is None:
            raise LinkError("ArduCopter is not in a private network namespace")
        backend.start(ac._socket_in_netns(netns, JSON_PORT))

    ports = [port for _, port in config.outs]
    lat, lon, alt = config.home_lat_lon_alt
    heading_deg = math.degrees(config.sim.start_yaw_rad) % 360.0
    old_int = signal.signal(signal.SIGINT, on_signal)
    old_term = signal.signal(signal.SIGTERM, on_signal)
    proc = None
    try:
        try:
            proc = ac.start_arducopter(
                binary=binary,
                defaults=[*defaults, FPLIR_PARM],
                speedup=config.speedup,
                home=(lat, lon, alt, heading_deg),
                model=f"JSON:{ac.LOOPBACK}",
                extra_params=ardupilot_run_params(config.sim.rate_hz, config.sysid),
                service_port=ports[0],
                gcs_port=ports[1] if len(ports) > 1 else None,
                ready_timeout_s=60.0,
                on_netns=on_netns,
                sysid=config.sysid,
                serve=listener,
            )
        except _Interrupted:
            print("fplir-sitl stopped", flush=True)
            return 0
        except (ConfigError, LinkError, OSError) as exc:
            return fail(f"cannot start ArduCopter: {exc}")
        finally:
            starting = False
        outs = " ".join(f"udpout:{h}:{p}" for h, p in config.outs)
        serve = "none"
        if config.serve is not None and proc.serve_port is not None:
            serve = f"tcpin:{config.serve[0]}:{proc.serve_port}"
        _freeze_startup_objects()
        print(
            f"fplir-sitl ready sysid={config.sysid} serve={serve} out={outs} "
            f"speedup={config.speedup:g} autopilot=ardupilot netns={proc.netns}",
            flush=True,
        )
        code = 0
        while not stop.wait(0.2):
            if proc.process.poll() is not None:
                print(
                    f"fplir-sitl: error: ArduCopter exited with code {proc.process.returncode}: "
                    f"{proc.last_output_line() or 'no output'}",
                    file=sys.stderr,
                    flush=True,
                )
                code = 1
                break
            if not backend.alive():
                print(
                    f"fplir-sitl: error: the physics backend failed: {backend.error!r}",
                    file=sys.stderr,
                    flush=True,
                )
                code = 1
                break
            if proc.serve is not None and proc.serve.error is not None:
                print(
                    f"fplir-sitl: error: the TCP server failed: {proc.serve.error!r}",
                    file=sys.stderr,
                    flush=True,
                )
                code = 1
                break
        return code
    finally:
        try:
            if proc is not None:
                with contextlib.suppress(LinkError):
                    proc.stop()
        finally:
            backend.close()
            signal.signal(signal.SIGINT, old_int)
            signal.signal(signal.SIGTERM, old_term)
        if proc is not None:
            print("fplir-sitl stopped", flush=True)


def _freeze_startup_objects() -> None:
    """Collect once and freeze what is alive (``gc.freeze``) before simulating: later full
    collections walk only what the simulation allocates, a pause of a millisecond or so instead
    of one that stalls the simulated vehicle and then makes it catch up in a burst."""
    gc.collect()
    gc.freeze()


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``fplir-sitl``; returns the exit code."""
    try:
        config = parse_args(argv)
    except UsageError as exc:
        print(f"fplir-sitl: error: {exc}", file=sys.stderr)
        return 2
    if config.autopilot == "ardupilot":
        return run_ardupilot(config)
    server = SitlServer(config)
    try:
        server.open()
    except OSError as exc:
        server.close()
        print(f"fplir-sitl: error: cannot open socket: {exc.strerror or exc}", file=sys.stderr)
        return 2

    def _stop(signum: int, frame: FrameType | None) -> None:
        del signum, frame
        server.stop_requested = True

    signal.signal(signal.SIGINT, _stop)
    signal.signal(signal.SIGTERM, _stop)
    outs = " ".join(f"udpout:{h}:{p}" for h, p in config.outs)
    serve = f"tcpin:127.0.0.1:{server.tcp_port}" if server.tcp_port is not None else "none"
    if config.serve is not None:
        serve = f"tcpin:{config.serve[0]}:{server.tcp_port}"
    _freeze_startup_objects()
    print(
        f"fplir-sitl ready sysid={config.sysid} serve={serve} out={outs} "
        f"speedup={config.speedup:g}",
        flush=True,
    )
    try:
        server.run()
    finally:
        server.close()
    print("fplir-sitl stopped", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
