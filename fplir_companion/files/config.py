"""The companion service's configuration: ``config/companion.toml`` -> frozen dataclasses.

One typed schema, validated completely at load so that a mistake is found before anything is
sent to a vehicle. Every error is a ``ConfigError(source_file, "section.key", reason)``; unknown
keys are rejected (a misspelt safety limit must not silently fall back to its default). The
schema is the dataclasses below: each field's bounds are on its type, read by ``schema.convert``.

::

    vehicle_id = "fplir1"
    [mavlink]    connection, sysid, compid, target_sysid, target_compid, flavour,
                 heartbeat_rate_hz, stream_rate_hz, command_timeout_s, command_retries,
                 heartbeat_timeout_s, signing_key_file
    [guidance]   method, speed_m_s, profile, and any GuidanceParams field as an override
    [rates]      setpoint_rate_hz, telemetry_rate_hz
    [safety]     telemetry_timeout_s, max_following_error_m, min_clearance_m,
                 max_speed_m_s, max_accel_m_s2, max_join_distance_m, join_divergence_m,
                 min_height_m, max_wind_m_s
    [mission]    auto_start, takeoff_altitude_m, on_done, path, conductors, walk_rc_channel
    [service]    state_directory
    [zenoh]      enabled, mode, listen, connect, multicast_scouting, access_control,
                 [zenoh.tls] ca, certificate, key, verify_name_on_connect
    [log]        enabled, max_file_mb, max_total_mb, tlog

Degrees, centimetres and "altitude up" never appear here except where a name says so
(``takeoff_altitude_m`` is a height above the take-off point, converted to NED by the service).
"""

from __future__ import annotations

import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from types import MappingProxyType
from typing import Annotated, Any, Literal

from msgspec import Meta

from fplir_companion.errors import ConfigError, GuidanceError
from fplir_companion.files.aclfile import AccessControl, load_access_control
from fplir_companion.files.keyfile import key_file_problem
from fplir_companion.files.profilefile import profile_problem, resolve_profile
from fplir_companion.files.schema import Check, Says, convert, keys, one_of, wrong_kind
from fplir_companion.files.tlsfiles import check_tls_files, unencrypted_endpoint
from fplir_companion.files.tomlfile import read_toml
from fplir_companion.guidance.params import (
    METHODS,
    VEHICLE_PROFILES,
    GuidanceParams,
    ProfileValue,
    for_vehicle,
    method_params,
)

Flavour = Literal["auto", "ardupilot", "px4"]
OnDone = Literal["hold", "land"]
ZenohMode = Literal["peer", "client"]
GuidanceOverride = float | bool | str

#: Connection schemes of pymavlink URLs this service accepts (serial devices are paths).
_URL_SCHEMES: tuple[str, ...] = ("udpin", "udpout", "udp", "udpbcast", "tcp", "tcpin")
_VEHICLE_ID_RE = re.compile(r"^[A-Za-z0-9_-]{1,64}$")


def _vehicle_id(name: str) -> str | None:
    return None if _VEHICLE_ID_RE.match(name) else "use 1-64 letters, digits, '_' or '-'"


def _url(url: str) -> str | None:
    """Refuse URLs pymavlink would misread (it treats unknown text as a serial device)."""
    if url.startswith("/") or url.upper().startswith("COM"):
        device, _, baud = url.partition(",")
        if not device or (baud and not (baud.isdigit() and int(baud) > 0)):
            return f"{url!r}: use a serial device like /dev/ttyACM0,921600"
        return None
    scheme, _, rest = url.partition(":")
    host, _, port = rest.rpartition(":")
    if scheme not in _URL_SCHEMES or not host or not port.isdigit() or not 0 < int(port) < 65536:
        return (
            f"{url!r}: use udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT, tcpin:HOST:PORT "
            "or a serial device like /dev/ttyACM0,921600"
        )
    return None


_MavId = Annotated[int, Meta(ge=1, le=255)]
#: ``[mission] walk_rc_channel``: ``mission.wheels.WALK_RC_CHANNELS`` (this layer is below it).
_WalkChannel = Annotated[
    int,
    Meta(ge=9, le=16),
    Says(
        "{value!r}: use an RC channel of 9..16 (1-8 are ArduCopter's flight inputs: roll, "
        "pitch, throttle, yaw and the modes)"
    ),
]
_Endpoint = Annotated[
    str, Meta(pattern=r"^[a-z]+/\S+$"), Says("{value!r}: use an endpoint like tcp/127.0.0.1:7447")
]
_Endpoints = Annotated[tuple[_Endpoint, ...], Says("must be a list of endpoints, got {kind}")]


@dataclass(frozen=True, slots=True)
class MavlinkConfig:
    """How the service talks to its autopilot (docs/architecture.md, MAVLink).

    Attributes
    ----------
    connection:
        pymavlink URL: ``udpin:HOST:PORT``, ``udpout:HOST:PORT``, ``tcp:HOST:PORT``,
        ``tcpin:HOST:PORT`` or a serial device ``/dev/ttyACM0,921600``.
    sysid, compid:
        The service's own MAVLink identity (sysid of the vehicle, MAV_COMP_ID_ONBOARD_COMPUTER).
    target_sysid, target_compid:
        The autopilot whose state is accepted; everything else is ignored.
    flavour:
        ``auto`` (learnt from the autopilot's HEARTBEAT), ``ardupilot`` or ``px4``.
    heartbeat_rate_hz:
        Rate of the service's own HEARTBEAT (Hz).
    stream_rate_hz:
        Rate requested for LOCAL_POSITION_NED and ATTITUDE (Hz).
    command_timeout_s:
        How long one COMMAND_LONG attempt waits for its COMMAND_ACK (s).
    command_retries:
        Extra attempts after the first one times out.
    heartbeat_timeout_s:
        No autopilot HEARTBEAT for this long means the link is lost (s).
    signing_key_file:
        A file of the 32-byte MAVLink 2 signing key (mode 0600 or stricter), relative to the
        config file's folder; None (the default) leaves the link unsigned. With a key, frames
        sent are signed and only frames signed with it are taken from the autopilot.
    """

    connection: Annotated[str, Check(_url)] = "udpin:127.0.0.1:14540"
    sysid: _MavId = 1
    compid: _MavId = 191
    target_sysid: _MavId = 1
    target_compid: _MavId = 1
    flavour: Flavour = "auto"
    heartbeat_rate_hz: Annotated[float, Meta(ge=0.2, le=10.0)] = 1.0
    stream_rate_hz: Annotated[float, Meta(ge=10.0, le=200.0)] = 20.0
    command_timeout_s: Annotated[float, Meta(ge=0.05, le=30.0)] = 1.0
    command_retries: Annotated[int, Meta(ge=0, le=10)] = 3
    heartbeat_timeout_s: Annotated[float, Meta(ge=0.5, le=60.0)] = 3.0
    signing_key_file: Path | None = None


def _default_params() -> GuidanceParams:
    return method_params("improved", 0.2)


@dataclass(frozen=True, slots=True)
class GuidanceConfig:
    """Which guidance method flies, at which speed, with which parameter overrides.

    Attributes
    ----------
    method:
        One of ``traditional``, ``adaptive-heading``, ``paper``, ``improved``.
    speed_m_s:
        Cruise speed (m/s) used when the path file gives none.
    profile:
        ``improved``'s vehicle profile (``guidance.params.for_vehicle``): ``ardupilot`` for
        ArduCopter's GUIDED, ``builtin`` for the built-in SITL (each measured against that
        autopilot), another NAME for ``profiles/NAME.toml`` beside the config file, or a
        ``FILE.toml`` relative to the config file's folder (``files.profilefile``; ``tune``
        writes such files).
    profile_values:
        The profile's values, read at load with ``profile`` (not a key of the file; code that
        replaces ``profile`` replaces these with it).
    overrides:
        ``GuidanceParams`` fields set in the file (as keys of ``[guidance]``), applied on top
        of the method's preset.
    params:
        The validated parameters of ``method`` at ``speed_m_s`` with ``overrides``.
    """

    method: Annotated[str, one_of(METHODS)] = "improved"
    speed_m_s: Annotated[float, Meta(gt=0.0, le=10.0)] = 0.2
    profile: Annotated[str, Check(profile_problem)] = "builtin"
    profile_values: Mapping[str, ProfileValue] = field(
        default_factory=lambda: MappingProxyType(dict(VEHICLE_PROFILES["builtin"])),
        metadata=keys(),
    )
    overrides: Mapping[str, GuidanceOverride] = field(
        default_factory=lambda: MappingProxyType({}),
        metadata=keys(*(f.name for f in fields(GuidanceParams))),
    )
    params: GuidanceParams = field(default_factory=_default_params, metadata=keys())

    def params_for(
        self, method: str | None = None, speed_m_s: float | None = None
    ) -> GuidanceParams:
        """The parameters for another method or speed (command-line overrides), same overrides.

        Raises
        ------
        GuidanceError
            If the method is unknown or the combination is out of range.
        """
        return method_params(
            self.method if method is None else method,
            self.speed_m_s if speed_m_s is None else speed_m_s,
            **dict(self.overrides),
        )

    def vehicle_params(
        self, method: str | None = None, speed_m_s: float | None = None
    ) -> GuidanceParams:
        """``params_for`` with the vehicle profile on ``improved`` (``for_vehicle``), except
        where the config sets a value itself: what the service flies."""
        return for_vehicle(
            self.params_for(method, speed_m_s),
            keep=frozenset(self.overrides),
            values=self.profile_values,
        )


@dataclass(frozen=True, slots=True)
class RatesConfig:
    """Loop rates.

    Attributes
    ----------
    setpoint_rate_hz:
        Minimum rate of SET_POSITION_TARGET_LOCAL_NED while in control (Hz, ≥ 10 as
        ArduPilot and PX4 offboard require).
    telemetry_rate_hz:
        Rate of the zenoh ``state`` and ``guidance`` publications (Hz).
    """

    setpoint_rate_hz: Annotated[float, Meta(ge=10.0, le=200.0)] = 20.0
    telemetry_rate_hz: Annotated[float, Meta(ge=1.0, le=100.0)] = 10.0


@dataclass(frozen=True, slots=True)
class SafetyConfig:
    """Failsafe thresholds and setpoint limits (docs/architecture.md, the mission state machine).

    Attributes
    ----------
    telemetry_timeout_s:
        No LOCAL_POSITION_NED for this long: brake until fresh data returns (s).
    max_following_error_m:
        Distance to the path above which the service brakes and holds (m).
    min_clearance_m:
        Smallest allowed distance to a conductor (m).
    max_speed_m_s:
        Bound on the commanded speed (m/s); a flight asking for more (``--speed``, the path's
        ``speed_m_s``, ``guidance.speed_m_s``) is refused before it starts (``files.limits``).
    max_accel_m_s2:
        Bound on the commanded acceleration feed-forward (m/s²); a path whose corner arcs
        (or the join's merge) need a larger centripetal acceleration v²/R is refused before it
        starts (``files.limits``). The default, 1 m/s², is a tilt of about 6° for the 38 kg
        hexarotor: gentle beside energised conductors, and well inside its thrust (hover at
        about half of it) so that attitude control keeps its margin for wind.
    max_join_distance_m:
        Farthest hand-over from the path that the service joins (m); farther, it refuses
        and holds.
    join_divergence_m:
        While joining, the error may exceed its minimum since the hand-over by this much
        before the service brakes and holds (m).
    min_height_m:
        Lowest height above the ground (m, up) of a waypoint the robot flies through: every
        waypoint after the first. The ground is the local origin's height (down = 0: the
        autopilot's home, the take-off point, on the ground; there is no terrain model). A
        path with such a waypoint lower is refused before it starts (``files.limits``); the
        first waypoint, where a path climbs from the take-off point, may be lower.
    max_wind_m_s:
        The strongest air a simulated flight is flown in (m/s): ``demo`` and ``compare`` refuse
        a ``--wind`` whose speed plus three times the ``--gust`` intensity exceeds it
        (``files.limits.check_wind``), before anything starts. The default, 10 m/s, leaves the
        38 kg hexarotor its tilt margin (drag about 2·v + 1.5·v² N: 170 N at 10 m/s, a lean
        of about 25°); the robot itself does not fly in more.
    """

    telemetry_timeout_s: Annotated[float, Meta(ge=0.05, le=5.0)] = 0.5
    max_following_error_m: Annotated[float, Meta(ge=0.05, le=50.0)] = 1.0
    min_clearance_m: Annotated[float, Meta(ge=0.0, le=100.0)] = 1.5
    max_speed_m_s: Annotated[float, Meta(gt=0.01, le=10.0)] = 1.0
    max_accel_m_s2: Annotated[float, Meta(gt=0.01, le=20.0)] = 1.0
    max_join_distance_m: Annotated[float, Meta(ge=0.0, le=1000.0)] = 30.0
    join_divergence_m: Annotated[float, Meta(ge=0.05, le=50.0)] = 1.0
    min_height_m: Annotated[float, Meta(ge=0.0, le=120.0)] = 0.3
    max_wind_m_s: Annotated[float, Meta(ge=0.0, le=30.0)] = 10.0


@dataclass(frozen=True, slots=True)
class MissionConfig:
    """What the service does with the path.

    Attributes
    ----------
    auto_start:
        Arm, take off and switch mode itself (SITL and tests only; a real robot is handed over
        by its pilot).
    takeoff_altitude_m:
        Take-off height above the take-off point (m, up), used by ``auto_start``. A path's
        own ``takeoff_altitude_m`` (a path file's key, an imported mission's NAV_TAKEOFF) wins
        over it; without one, a vehicle standing below the path's first waypoint takes off to
        that waypoint's height (``service.path_service``).
    on_done:
        At the end of the path: ``hold`` (loiter) or ``land``. A path's own ``on_done`` (a
        path file's key, an imported mission's last NAV_LAND) wins over it.
    path:
        The path file, resolved against the config file's folder, or ``None`` when it comes
        from the command line.
    conductors:
        A conductor file (resolved like ``path``): the path is checked against
        ``safety.min_clearance_m`` before flight, and every position while flying.
    walk_rc_channel:
        On ArduPilot, the RC channel whose override drives the walking motor (its servo output
        passes the channel through: ``SERVOn_FUNCTION`` 1 or 50 + n, checked before a mission
        that walks); 9..16, since 1-8 are ArduCopter's flight inputs. PX4 walks by
        MAV_CMD_DO_SET_ACTUATOR and does not use it.
    """

    auto_start: bool = False
    takeoff_altitude_m: Annotated[float, Meta(ge=0.5, le=120.0)] = 2.0
    on_done: OnDone = "hold"
    path: Path | None = None
    conductors: Path | None = None
    walk_rc_channel: _WalkChannel = 9


def _absolute_dir(value: str) -> str | None:
    if not value:
        return "must not be empty"
    return None if Path(value).is_absolute() else f"{value!r}: use an absolute path"


@dataclass(frozen=True, slots=True)
class ServiceConfig:
    """How the service keeps its own state on the computer.

    Attributes
    ----------
    state_directory:
        Where the service keeps its progress (``progress.json``), so that a restart resumes
        (``service.progress``), an absolute path; systemd's ``$STATE_DIRECTORY`` (the unit's
        ``StateDirectory=``) wins over it. Neither set: no progress is kept.
    """

    state_directory: Annotated[str, Check(_absolute_dir)] | None = None


@dataclass(frozen=True, slots=True, kw_only=True)
class TlsConfig:
    """Mutual TLS of the zenoh session: ``[zenoh.tls]`` (docs/deploy.md, TLS and access control).

    Every file is resolved against the config file's folder and checked at load
    (``files.tlsfiles``): readable PEM, the key open to no other user, the certificate the
    key's own.

    Attributes
    ----------
    ca:
        The certificate of the CA that signs every certificate of the fleet (PEM); a peer
        whose certificate it did not sign is refused.
    certificate:
        This node's certificate (PEM), shown both when it listens and when it connects; its
        common name is who the node is to the access control.
    key:
        The certificate's private key (PEM), readable by the service's user only.
    verify_name_on_connect:
        When connecting, the router's certificate must name the host of the endpoint
        (``tls/ground.local:7447``: ``ground.local``).
    """

    ca: Path
    certificate: Path
    key: Path
    verify_name_on_connect: bool = True


@dataclass(frozen=True, slots=True)
class ZenohConfig:
    """The zenoh session (docs/architecture.md, Zenoh).

    Attributes
    ----------
    enabled:
        Publish telemetry at all.
    mode:
        ``peer`` or ``client``.
    listen, connect:
        Zenoh endpoints (``tcp/127.0.0.1:7447``; ``tls/HOST:PORT`` with ``tls``).
    multicast_scouting:
        Discover peers by multicast (off on a robot: explicit endpoints only).
    access_control:
        An access-control file (``files.aclfile``), resolved against the config file's
        folder: which certificate common names may publish, subscribe, query and reply on
        which keys, enforced by this session on the sessions connected to it. Needs ``tls``.
    tls:
        ``[zenoh.tls]``: mutual TLS; every endpoint must then be ``tls/`` (or ``quic/``).
    acl:
        The parsed ``access_control`` file (not a key of its own).
    """

    enabled: bool = True
    mode: ZenohMode = "peer"
    listen: _Endpoints = ("tcp/127.0.0.1:7447",)
    connect: _Endpoints = ()
    multicast_scouting: bool = False
    access_control: Path | None = None
    tls: TlsConfig | None = None
    acl: AccessControl | None = field(default=None, metadata=keys())


def check_zenoh_security(z: ZenohConfig, source: str) -> ZenohConfig:
    """``z`` with its access-control file read, once its TLS files and endpoints are checked.

    Raises
    ------
    ConfigError
        Naming ``source`` and the key: a TLS file that zenoh could not use or that leaks its
        key (``files.tlsfiles``), an unencrypted endpoint with TLS on, an access-control file
        without TLS (common names come from certificates); naming the access-control file for
        a mistake in it.
    """
    if z.tls is not None:
        t = z.tls
        check_tls_files(
            (t.ca, t.certificate, t.key),
            source,
            ("zenoh.tls.ca", "zenoh.tls.certificate", "zenoh.tls.key"),
        )
        for name, endpoints in (("listen", z.listen), ("connect", z.connect)):
            bad = unencrypted_endpoint(endpoints)
            if bad is not None:
                i, ep = bad
                raise ConfigError(
                    source,
                    f"zenoh.{name}[{i}]",
                    f"{ep!r} is not encrypted: with [zenoh.tls] use tls/HOST:PORT",
                )
    if z.access_control is None:
        return z
    if z.tls is None:
        raise ConfigError(
            source,
            "zenoh.access_control",
            "needs [zenoh.tls]: the access control knows sessions by their certificate",
        )
    return replace(z, acl=load_access_control(z.access_control))


@dataclass(frozen=True, slots=True)
class LogConfig:
    """The onboard flight log (``telemetry.flightlog``): MCAP files in the service's state
    directory.

    Attributes
    ----------
    enabled:
        Write the log at all (it is written only where the service has a state directory).
    max_file_mb:
        A new file once the current one passes this size (MB, 10**6 bytes).
    max_total_mb:
        The oldest files are removed to keep all of them within this (MB); at least twice
        ``max_file_mb``.
    tlog:
        Also write the raw MAVLink traffic as a tlog beside each MCAP file.
    """

    enabled: bool = True
    max_file_mb: Annotated[float, Meta(ge=0.1, le=4096.0)] = 16.0
    max_total_mb: Annotated[float, Meta(ge=0.2, le=1_000_000.0)] = 512.0
    tlog: bool = False

    @property
    def max_file_bytes(self) -> int:
        """``max_file_mb`` in bytes."""
        return round(self.max_file_mb * 1e6)

    @property
    def max_total_bytes(self) -> int:
        """``max_total_mb`` in bytes."""
        return round(self.max_total_mb * 1e6)


@dataclass(frozen=True, slots=True)
class CompanionConfig:
    """The whole configuration of the companion service.

    Attributes
    ----------
    vehicle_id:
        Name of the vehicle in zenoh key expressions (``fplir/<vehicle_id>/state``).
    source:
        The file this came from (``"<defaults>"`` for the built-in defaults).
    """

    vehicle_id: Annotated[str, Check(_vehicle_id)] = "fplir1"
    mavlink: MavlinkConfig = field(default_factory=MavlinkConfig)
    guidance: GuidanceConfig = field(default_factory=GuidanceConfig)
    rates: RatesConfig = field(default_factory=RatesConfig)
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    mission: MissionConfig = field(default_factory=MissionConfig)
    service: ServiceConfig = field(default_factory=ServiceConfig)
    zenoh: ZenohConfig = field(default_factory=ZenohConfig)
    log: LogConfig = field(default_factory=LogConfig)
    source: str = field(default="<defaults>", metadata=keys())


def load_config(path: str | Path) -> CompanionConfig:
    """Read and validate a companion TOML file.

    Parameters
    ----------
    path:
        The TOML file; ``mission.path`` inside it is relative to its folder.

    Raises
    ------
    ConfigError
        Naming the file and the dotted key, for an unreadable file, bad TOML, an unknown key,
        a wrong type, a non-finite or out-of-range value.
    """
    file = Path(path)
    return parse_config(read_toml(file), source=str(file), base_dir=file.parent)


def parse_config(
    data: Mapping[str, Any], source: str = "<config>", base_dir: Path | None = None
) -> CompanionConfig:
    """Validate an already parsed TOML document (see ``load_config``).

    Parameters
    ----------
    data:
        The TOML document as a mapping.
    source:
        Name used in error messages.
    base_dir:
        Folder that ``mission.path`` is relative to (default: the current folder).
    """
    cfg = convert(data, CompanionConfig, source, dec_hook=_file_in(base_dir or Path(".")))
    key_file = cfg.mavlink.signing_key_file
    problem = None if key_file is None else key_file_problem(key_file)
    if problem is not None:
        raise ConfigError(source, "mavlink.signing_key_file", problem)
    g, max_speed = cfg.guidance, cfg.safety.max_speed_m_s
    if g.speed_m_s > max_speed:
        raise ConfigError(
            source,
            "guidance.speed_m_s",
            f"{g.speed_m_s} is above safety.max_speed_m_s = {max_speed}",
        )
    lg = cfg.log
    if lg.max_total_mb < 2.0 * lg.max_file_mb:
        raise ConfigError(
            source,
            "log.max_total_mb",
            f"{lg.max_total_mb:g} is below twice log.max_file_mb = {lg.max_file_mb:g}: "
            "room for the file being written and the one before it",
        )
    own, given = {f.name for f in fields(GuidanceConfig)}, data.get("guidance", {})
    names = (f.name for f in fields(GuidanceParams))  # in order: method_params checks in order
    table = {k: given[k] for k in names if k in given and k not in own}
    typed = convert(table, GuidanceParams, source, key="guidance")
    overrides: dict[str, GuidanceOverride] = {k: getattr(typed, k) for k in table}
    params = _guidance_params(g.method, g.speed_m_s, overrides, source)
    profile = resolve_profile(g.profile, base_dir or Path("."), source)
    guidance = replace(
        g,
        overrides=MappingProxyType(overrides),
        params=params,
        profile_values=MappingProxyType(profile),
    )
    zenoh = check_zenoh_security(cfg.zenoh, source)
    return replace(cfg, guidance=guidance, zenoh=zenoh, source=source)


def _guidance_params(
    method: str, speed_m_s: float, overrides: Mapping[str, GuidanceOverride], source: str
) -> GuidanceParams:
    """``method_params``, a GuidanceError naming the override that is out of range."""
    try:
        return method_params(method, speed_m_s, **overrides)
    except GuidanceError as exc:
        for name, value in overrides.items():  # the preset is valid: one override is not
            try:
                method_params(method, speed_m_s, **{name: value})
            except GuidanceError as one:
                raise ConfigError(source, f"guidance.{name}", str(one)) from exc
        raise ConfigError(source, f"guidance.{next(iter(overrides))}", str(exc)) from exc


def _file_in(base_dir: Path) -> Callable[[type, Any], Path]:
    """The msgspec hook reading a ``Path`` field: a file that exists, relative to ``base_dir``."""

    def file(tp: type, value: Any) -> Path:
        if tp is not Path:
            raise TypeError(f"no reader for {tp!r}")
        if not isinstance(value, str):
            raise ValueError(wrong_kind("a string", value))
        if not value:
            raise ValueError("must not be empty")
        if not (base_dir / value).is_file():
            raise ValueError(f"no such file: {base_dir / value}")
        return base_dir / value

    return file
