"""The companion service's configuration: ``config/companion.toml`` -> frozen dataclasses.

One typed schema, validated completely at load so that a mistake is found before anything is
sent to a vehicle. Every error is a ``ConfigError(source_file, "section.key", reason)``; unknown
keys are rejected (a misspelt safety limit must not silently fall back to its default).

::

    vehicle_id = "fplir1"
    [mavlink]    connection, sysid, compid, target_sysid, target_compid, flavour,
                 heartbeat_rate_hz, stream_rate_hz, command_timeout_s, command_retries,
                 heartbeat_timeout_s
    [guidance]   method, speed_m_s, and any GuidanceParams field as an override
    [rates]      setpoint_rate_hz, telemetry_rate_hz
    [safety]     telemetry_timeout_s, max_following_error_m, min_clearance_m,
                 max_speed_m_s, max_accel_m_s2, max_join_distance_m, join_divergence_m
    [mission]    auto_start, takeoff_altitude_m, on_done, path
    [zenoh]      enabled, mode, listen, connect, multicast_scouting, [zenoh.tls]

Degrees, centimetres and "altitude up" never appear here except where a name says so
(``takeoff_altitude_m`` is a height above the take-off point, converted to NED by the service).
"""

from __future__ import annotations

import math
import re
import types
import typing
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from pathlib import Path
from types import MappingProxyType
from typing import Any, Literal

from fplir_companion.errors import ConfigError, GuidanceError
from fplir_companion.guidance.params import METHODS, GuidanceParams, method_params
from fplir_companion.tomlfile import read_toml

Flavour = Literal["auto", "ardupilot", "px4"]
OnDone = Literal["hold", "land"]
ZenohMode = Literal["peer", "client"]

FLAVOURS: tuple[str, ...] = ("auto", "ardupilot", "px4")
ON_DONE: tuple[str, ...] = ("hold", "land")
ZENOH_MODES: tuple[str, ...] = ("peer", "client")

#: Connection schemes of pymavlink URLs this service accepts (serial devices are paths).
_URL_SCHEMES: tuple[str, ...] = ("udpin", "udpout", "udp", "udpbcast", "tcp", "tcpin")
_VEHICLE_ID_RE = re.compile(r"^[A-Za-z0-9_-]{1,64}$")
#: Guidance parameters that are not overrides: they have their own keys.
_GUIDANCE_OWN_KEYS: tuple[str, ...] = ("method", "speed_m_s")

GuidanceOverride = float | bool | str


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
    """

    connection: str = "udpin:127.0.0.1:14540"
    sysid: int = 1
    compid: int = 191
    target_sysid: int = 1
    target_compid: int = 1
    flavour: Flavour = "auto"
    heartbeat_rate_hz: float = 1.0
    stream_rate_hz: float = 20.0
    command_timeout_s: float = 1.0
    command_retries: int = 3
    heartbeat_timeout_s: float = 3.0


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
    overrides:
        ``GuidanceParams`` fields set in the file, applied on top of the method's preset.
    params:
        The validated parameters of ``method`` at ``speed_m_s`` with ``overrides``.
    """

    method: str = "improved"
    speed_m_s: float = 0.2
    overrides: Mapping[str, GuidanceOverride] = field(default_factory=lambda: MappingProxyType({}))
    params: GuidanceParams = field(default_factory=_default_params)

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

    setpoint_rate_hz: float = 20.0
    telemetry_rate_hz: float = 10.0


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
        Bound on the commanded speed (m/s).
    max_accel_m_s2:
        Bound on the commanded acceleration feed-forward (m/s²).
    max_join_distance_m:
        Farthest hand-over from the path that the service joins (m); farther, it refuses
        and holds.
    join_divergence_m:
        While joining, the error may exceed its minimum since the hand-over by this much
        before the service brakes and holds (m).
    """

    telemetry_timeout_s: float = 0.5
    max_following_error_m: float = 1.0
    min_clearance_m: float = 1.5
    max_speed_m_s: float = 1.0
    max_accel_m_s2: float = 1.0
    max_join_distance_m: float = 30.0
    join_divergence_m: float = 1.0


@dataclass(frozen=True, slots=True)
class MissionConfig:
    """What the service does with the path.

    Attributes
    ----------
    auto_start:
        Arm, take off and switch mode itself (SITL and tests only; a real robot is handed over
        by its pilot).
    takeoff_altitude_m:
        Take-off height above the take-off point (m, up), used by ``auto_start``.
    on_done:
        At the end of the path: ``hold`` (loiter) or ``land``.
    path:
        The path file, resolved against the config file's folder, or ``None`` when it comes
        from the command line.
    conductors:
        A conductor file (resolved like ``path``): the path is checked against
        ``safety.min_clearance_m`` before flight, and every position while flying.
    """

    auto_start: bool = False
    takeoff_altitude_m: float = 2.0
    on_done: OnDone = "hold"
    path: Path | None = None
    conductors: Path | None = None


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
        Zenoh endpoints (``tcp/127.0.0.1:7447``).
    multicast_scouting:
        Discover peers by multicast (off on a robot: explicit endpoints only).
    tls:
        The ``[zenoh.tls]`` table, passed to zenoh as ``transport/link/tls`` unchanged.
    """

    enabled: bool = True
    mode: ZenohMode = "peer"
    listen: tuple[str, ...] = ("tcp/127.0.0.1:7447",)
    connect: tuple[str, ...] = ()
    multicast_scouting: bool = False
    tls: Mapping[str, str | int | bool] = field(default_factory=lambda: MappingProxyType({}))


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

    vehicle_id: str = "fplir1"
    mavlink: MavlinkConfig = field(default_factory=MavlinkConfig)
    guidance: GuidanceConfig = field(default_factory=GuidanceConfig)
    rates: RatesConfig = field(default_factory=RatesConfig)
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    mission: MissionConfig = field(default_factory=MissionConfig)
    zenoh: ZenohConfig = field(default_factory=ZenohConfig)
    source: str = "<defaults>"


# --------------------------------------------------------------------------------------------
# loading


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
    src = str(file)
    data = read_toml(file)
    return parse_config(data, source=src, base_dir=file.parent)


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
    r = _Reader(source)
    sections = ("mavlink", "guidance", "rates", "safety", "mission", "zenoh")
    r.check_keys("", data, ("vehicle_id", *sections))
    tables = {name: r.table(name, data.get(name, {})) for name in sections}

    vehicle_id = r.string("vehicle_id", data.get("vehicle_id", "fplir1"))
    if not _VEHICLE_ID_RE.match(vehicle_id):
        raise ConfigError(source, "vehicle_id", "use 1-64 letters, digits, '_' or '-'")

    mavlink = _mavlink(r, tables["mavlink"])
    rates = _rates(r, tables["rates"])
    safety = _safety(r, tables["safety"])
    guidance = _guidance(r, tables["guidance"], safety)
    mission = _mission(r, tables["mission"], base_dir or Path("."))
    zenoh = _zenoh(r, tables["zenoh"])
    return CompanionConfig(
        vehicle_id=vehicle_id,
        mavlink=mavlink,
        guidance=guidance,
        rates=rates,
        safety=safety,
        mission=mission,
        zenoh=zenoh,
        source=source,
    )


def _field_names(cls: type) -> tuple[str, ...]:
    return tuple(f.name for f in fields(cls))


def _mavlink(r: _Reader, t: Mapping[str, Any]) -> MavlinkConfig:
    d = MavlinkConfig()
    r.check_keys("mavlink", t, _field_names(MavlinkConfig))
    connection = r.string("mavlink.connection", t.get("connection", d.connection))
    _check_url(r, "mavlink.connection", connection)
    return MavlinkConfig(
        connection=connection,
        sysid=r.integer("mavlink.sysid", t.get("sysid", d.sysid), 1, 255),
        compid=r.integer("mavlink.compid", t.get("compid", d.compid), 1, 255),
        target_sysid=r.integer(
            "mavlink.target_sysid", t.get("target_sysid", d.target_sysid), 1, 255
        ),
        target_compid=r.integer(
            "mavlink.target_compid", t.get("target_compid", d.target_compid), 1, 255
        ),
        flavour=r.choice("mavlink.flavour", t.get("flavour", d.flavour), FLAVOURS),  # type: ignore[arg-type]
        heartbeat_rate_hz=r.number(
            "mavlink.heartbeat_rate_hz", t.get("heartbeat_rate_hz", d.heartbeat_rate_hz), 0.2, 10.0
        ),
        stream_rate_hz=r.number(
            "mavlink.stream_rate_hz", t.get("stream_rate_hz", d.stream_rate_hz), 10.0, 200.0
        ),
        command_timeout_s=r.number(
            "mavlink.command_timeout_s", t.get("command_timeout_s", d.command_timeout_s), 0.05, 30.0
        ),
        command_retries=r.integer(
            "mavlink.command_retries", t.get("command_retries", d.command_retries), 0, 10
        ),
        heartbeat_timeout_s=r.number(
            "mavlink.heartbeat_timeout_s",
            t.get("heartbeat_timeout_s", d.heartbeat_timeout_s),
            0.5,
            60.0,
        ),
    )


def _check_url(r: _Reader, key: str, url: str) -> None:
    """Reject URLs pymavlink would misread (it treats unknown text as a serial device)."""
    if url.startswith("/") or url.upper().startswith("COM"):
        device, _, baud = url.partition(",")
        if not device or (baud and not (baud.isdigit() and int(baud) > 0)):
            raise ConfigError(
                r.source, key, f"{url!r}: use a serial device like /dev/ttyACM0,921600"
            )
        return
    scheme, _, rest = url.partition(":")
    host, _, port = rest.rpartition(":")
    if scheme not in _URL_SCHEMES or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ConfigError(
            r.source,
            key,
            f"{url!r}: use udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT, tcpin:HOST:PORT "
            "or a serial device like /dev/ttyACM0,921600",
        )


def _rates(r: _Reader, t: Mapping[str, Any]) -> RatesConfig:
    d = RatesConfig()
    r.check_keys("rates", t, _field_names(RatesConfig))
    return RatesConfig(
        setpoint_rate_hz=r.number(
            "rates.setpoint_rate_hz", t.get("setpoint_rate_hz", d.setpoint_rate_hz), 10.0, 200.0
        ),
        telemetry_rate_hz=r.number(
            "rates.telemetry_rate_hz", t.get("telemetry_rate_hz", d.telemetry_rate_hz), 1.0, 100.0
        ),
    )


def _safety(r: _Reader, t: Mapping[str, Any]) -> SafetyConfig:
    d = SafetyConfig()
    r.check_keys("safety", t, _field_names(SafetyConfig))
    return SafetyConfig(
        telemetry_timeout_s=r.number(
            "safety.telemetry_timeout_s",
            t.get("telemetry_timeout_s", d.telemetry_timeout_s),
            0.05,
            5.0,
        ),
        max_following_error_m=r.number(
            "safety.max_following_error_m",
            t.get("max_following_error_m", d.max_following_error_m),
            0.05,
            50.0,
        ),
        min_clearance_m=r.number(
            "safety.min_clearance_m", t.get("min_clearance_m", d.min_clearance_m), 0.0, 100.0
        ),
        max_speed_m_s=r.number(
            "safety.max_speed_m_s",
            t.get("max_speed_m_s", d.max_speed_m_s),
            0.01,
            10.0,
            low_open=True,
        ),
        max_accel_m_s2=r.number(
            "safety.max_accel_m_s2",
            t.get("max_accel_m_s2", d.max_accel_m_s2),
            0.01,
            20.0,
            low_open=True,
        ),
        max_join_distance_m=r.number(
            "safety.max_join_distance_m",
            t.get("max_join_distance_m", d.max_join_distance_m),
            0.0,
            1000.0,
        ),
        join_divergence_m=r.number(
            "safety.join_divergence_m",
            t.get("join_divergence_m", d.join_divergence_m),
            0.05,
            50.0,
        ),
    )


def _guidance_types() -> dict[str, Any]:
    hints = typing.get_type_hints(GuidanceParams)
    return {k: v for k, v in hints.items() if k not in _GUIDANCE_OWN_KEYS}


def _guidance(r: _Reader, t: Mapping[str, Any], safety: SafetyConfig) -> GuidanceConfig:
    d = GuidanceConfig()
    types = _guidance_types()
    r.check_keys("guidance", t, (*_GUIDANCE_OWN_KEYS, *types))
    method = r.choice("guidance.method", t.get("method", d.method), METHODS)
    speed_m_s = r.number(
        "guidance.speed_m_s", t.get("speed_m_s", d.speed_m_s), 0.0, 10.0, low_open=True
    )
    if speed_m_s > safety.max_speed_m_s:
        raise ConfigError(
            r.source,
            "guidance.speed_m_s",
            f"{speed_m_s} is above safety.max_speed_m_s = {safety.max_speed_m_s}",
        )
    overrides: dict[str, GuidanceOverride] = {}
    for name, hint in types.items():
        if name in t:
            overrides[name] = _override(r, f"guidance.{name}", t[name], hint)
    try:
        params = method_params(method, speed_m_s, **overrides)
    except GuidanceError as exc:
        raise ConfigError(r.source, _guidance_key(str(exc), overrides), str(exc)) from exc
    return GuidanceConfig(
        method=method,
        speed_m_s=speed_m_s,
        overrides=MappingProxyType(overrides),
        params=params,
    )


def _override(r: _Reader, key: str, value: Any, hint: Any) -> GuidanceOverride:
    """One GuidanceParams override, checked against the field's annotation."""
    origin = typing.get_origin(hint)
    if hint is bool:
        return r.boolean(key, value)
    if hint is float:
        return r.number(key, value)
    if hint is int:
        return r.integer(key, value, -(2**31), 2**31 - 1)
    if origin is Literal:
        return r.choice(key, value, tuple(str(a) for a in typing.get_args(hint)))
    if origin in (typing.Union, types.UnionType):
        # TOML has no null: an optional field is either absent (its default) or a value.
        args = [a for a in typing.get_args(hint) if a is not type(None)]
        if len(args) == 1:
            return _override(r, key, value, args[0])
    raise ConfigError(r.source, key, f"cannot be set from a config file ({hint!r})")


def _guidance_key(message: str, overrides: Mapping[str, object]) -> str:
    """The config key a GuidanceError is about (its message names the parameter)."""
    match = re.search(r"guidance parameter (\w+)", message)
    if match:
        return f"guidance.{match.group(1)}"
    return "guidance.method" if not overrides else f"guidance.{next(iter(overrides))}"


def _mission(r: _Reader, t: Mapping[str, Any], base_dir: Path) -> MissionConfig:
    d = MissionConfig()
    r.check_keys("mission", t, _field_names(MissionConfig))
    files: dict[str, Path | None] = {"path": None, "conductors": None}
    for key in files:
        if key in t:
            raw = r.string(f"mission.{key}", t[key])
            if not raw:
                raise ConfigError(r.source, f"mission.{key}", "must not be empty")
            file = base_dir / raw
            if not file.is_file():
                raise ConfigError(r.source, f"mission.{key}", f"no such file: {file}")
            files[key] = file
    return MissionConfig(
        auto_start=r.boolean("mission.auto_start", t.get("auto_start", d.auto_start)),
        takeoff_altitude_m=r.number(
            "mission.takeoff_altitude_m",
            t.get("takeoff_altitude_m", d.takeoff_altitude_m),
            0.5,
            120.0,
        ),
        on_done=r.choice("mission.on_done", t.get("on_done", d.on_done), ON_DONE),  # type: ignore[arg-type]
        path=files["path"],
        conductors=files["conductors"],
    )


def _zenoh(r: _Reader, t: Mapping[str, Any]) -> ZenohConfig:
    d = ZenohConfig()
    r.check_keys("zenoh", t, _field_names(ZenohConfig))
    tls_table = r.table("zenoh.tls", t.get("tls", {}))
    tls: dict[str, str | int | bool] = {}
    for k, v in tls_table.items():
        if isinstance(v, bool | int | str):
            tls[k] = v
        else:
            raise ConfigError(r.source, f"zenoh.tls.{k}", "must be a string, integer or boolean")
    return ZenohConfig(
        enabled=r.boolean("zenoh.enabled", t.get("enabled", d.enabled)),
        mode=r.choice("zenoh.mode", t.get("mode", d.mode), ZENOH_MODES),  # type: ignore[arg-type]
        listen=r.endpoints("zenoh.listen", t.get("listen", list(d.listen))),
        connect=r.endpoints("zenoh.connect", t.get("connect", list(d.connect))),
        multicast_scouting=r.boolean(
            "zenoh.multicast_scouting", t.get("multicast_scouting", d.multicast_scouting)
        ),
        tls=MappingProxyType(tls),
    )


class _Reader:
    """Typed accessors that raise ConfigError naming ``source`` and the key."""

    def __init__(self, source: str) -> None:
        self.source = source

    def fail(self, key: str, reason: str) -> ConfigError:
        return ConfigError(self.source, key, reason)

    def check_keys(self, section: str, table: Mapping[str, Any], allowed: tuple[str, ...]) -> None:
        for k in table:
            if k not in allowed:
                key = f"{section}.{k}" if section else k
                raise self.fail(key, f"unknown key (allowed: {', '.join(allowed)})")

    def table(self, key: str, value: Any) -> Mapping[str, Any]:
        if not isinstance(value, dict):
            raise self.fail(key, f"must be a table [{key}], got {type(value).__name__}")
        return value

    def string(self, key: str, value: Any) -> str:
        if not isinstance(value, str):
            raise self.fail(key, f"must be a string, got {type(value).__name__} {value!r}")
        return value

    def boolean(self, key: str, value: Any) -> bool:
        if not isinstance(value, bool):
            raise self.fail(key, f"must be true or false, got {type(value).__name__} {value!r}")
        return value

    def choice(self, key: str, value: Any, allowed: tuple[str, ...]) -> str:
        s = self.string(key, value)
        if s not in allowed:
            raise self.fail(key, f"{s!r} is not one of {', '.join(allowed)}")
        return s

    def number(
        self,
        key: str,
        value: Any,
        low: float = -math.inf,
        high: float = math.inf,
        *,
        low_open: bool = False,
    ) -> float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise self.fail(key, f"must be a number, got {type(value).__name__} {value!r}")
        x = float(value)
        if not math.isfinite(x):
            raise self.fail(key, f"must be finite, got {value!r}")
        if x < low or x > high or (low_open and x == low):
            lo = "(" if low_open else "["
            raise self.fail(key, f"{value!r} is out of range {lo}{low}, {high}]")
        return x

    def integer(self, key: str, value: Any, low: int, high: int) -> int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.fail(key, f"must be an integer, got {type(value).__name__} {value!r}")
        if not low <= value <= high:
            raise self.fail(key, f"{value} is out of range [{low}, {high}]")
        return value

    def endpoints(self, key: str, value: Any) -> tuple[str, ...]:
        if not isinstance(value, list):
            raise self.fail(key, f"must be a list of endpoints, got {type(value).__name__}")
        out: list[str] = []
        for i, item in enumerate(value):
            if not isinstance(item, str) or not re.match(r"^[a-z]+/\S+$", item):
                raise self.fail(f"{key}[{i}]", f"{item!r}: use an endpoint like tcp/127.0.0.1:7447")
            out.append(item)
        return tuple(out)
