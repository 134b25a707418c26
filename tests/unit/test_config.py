"""config/companion.toml -> CompanionConfig: defaults, the shipped file, and every kind of
mistake becoming a ConfigError that names the file and the key."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from fplir_companion.errors import ConfigError
from fplir_companion.files.config import (
    CompanionConfig,
    load_config,
    parse_config,
)

REPO = Path(__file__).resolve().parents[2]
SHIPPED = REPO / "config" / "companion.toml"


def write(tmp_path: Path, text: str) -> Path:
    (tmp_path / "paths").mkdir(exist_ok=True)
    (tmp_path / "paths" / "p.toml").write_text("name = 'p'\n", encoding="utf-8")
    f = tmp_path / "companion.toml"
    f.write_text(text, encoding="utf-8")
    return f


def raises_at(f: Path, key: str) -> pytest.RaisesContext[ConfigError]:
    return pytest.raises(ConfigError, match=re.escape(f"{f}: {key}:"))


def test_shipped_file_loads_with_safe_defaults() -> None:
    cfg = load_config(SHIPPED)
    assert cfg.mission.auto_start is False
    assert cfg.mavlink.compid == 191
    assert cfg.mavlink.connection == "udpin:127.0.0.1:14540"
    assert cfg.rates.setpoint_rate_hz >= 10.0
    assert cfg.safety.telemetry_timeout_s == pytest.approx(0.5)
    assert cfg.safety.max_join_distance_m == pytest.approx(30.0)
    assert cfg.guidance.profile == "ardupilot"  # the shipped file is for a real ArduCopter
    assert cfg.safety.join_divergence_m == pytest.approx(1.0)
    assert cfg.safety.min_height_m == pytest.approx(0.3)
    assert cfg.guidance.method == "improved"
    assert cfg.guidance.params.method == "improved"
    assert cfg.guidance.params.lookahead_m == pytest.approx(0.5)
    assert cfg.mission.path == SHIPPED.parent / "paths" / "paper-abc.toml"
    assert cfg.zenoh.listen == ("tcp/127.0.0.1:7447",)
    assert cfg.zenoh.multicast_scouting is False
    assert cfg.source == str(SHIPPED)


def test_empty_file_gives_the_defaults(tmp_path: Path) -> None:
    cfg = load_config(write(tmp_path, ""))
    d = CompanionConfig()
    assert cfg.mavlink == d.mavlink
    assert cfg.safety == d.safety
    assert cfg.rates == d.rates
    assert cfg.mission == d.mission
    assert cfg.guidance.params == d.guidance.params
    assert cfg.mavlink.flavour == "auto"
    assert cfg.mavlink.heartbeat_rate_hz == pytest.approx(1.0)
    assert cfg.mavlink.stream_rate_hz == pytest.approx(20.0)
    assert (cfg.mavlink.sysid, cfg.mavlink.target_sysid, cfg.mavlink.target_compid) == (1, 1, 1)


def test_values_are_read(tmp_path: Path) -> None:
    f = write(
        tmp_path,
        """
vehicle_id = "line-7"
[mavlink]
connection = "tcp:127.0.0.1:5760"
flavour = "px4"
command_retries = 0
[guidance]
method = "traditional"
speed_m_s = 0.5
r0_m = 0.8
corner_speed = true
[rates]
setpoint_rate_hz = 50
[mission]
auto_start = true
on_done = "land"
path = "paths/p.toml"
[zenoh]
mode = "client"
connect = ["tcp/127.0.0.1:7448"]
""",
    )
    cfg = load_config(f)
    assert cfg.vehicle_id == "line-7"
    assert cfg.mavlink.connection == "tcp:127.0.0.1:5760"
    assert cfg.mavlink.flavour == "px4"
    assert cfg.mavlink.command_retries == 0
    assert cfg.guidance.params.method == "traditional"
    assert cfg.guidance.params.speed_m_s == pytest.approx(0.5)
    assert cfg.guidance.params.r0_m == pytest.approx(0.8)
    assert cfg.guidance.params.corner_speed is True
    assert dict(cfg.guidance.overrides) == {"r0_m": 0.8, "corner_speed": True}
    assert cfg.rates.setpoint_rate_hz == pytest.approx(50.0)
    assert cfg.mission.auto_start is True
    assert cfg.mission.on_done == "land"
    assert cfg.mission.path == tmp_path / "paths" / "p.toml"
    assert cfg.zenoh.mode == "client"
    assert cfg.zenoh.connect == ("tcp/127.0.0.1:7448",)
    assert cfg.zenoh.tls is None and cfg.zenoh.access_control is None


def test_params_for_keeps_overrides(tmp_path: Path) -> None:
    cfg = load_config(write(tmp_path, "[guidance]\nr0_m = 0.9\n"))
    p = cfg.guidance.params_for(method="paper", speed_m_s=0.5)
    assert (p.method, p.speed_m_s, p.r0_m) == ("paper", 0.5, 0.9)


def test_config_is_frozen() -> None:
    cfg = CompanionConfig()
    with pytest.raises(AttributeError):
        cfg.vehicle_id = "x"  # type: ignore[misc]


BAD: list[tuple[str, str]] = [
    # unknown keys and sections
    ("colour = 1", "colour"),
    ("[mavlink]\nsysidd = 1", "mavlink.sysidd"),
    ("[safety]\nmax_speed = 1.0", "safety.max_speed"),
    ("[zenoh]\ntls_ca = 'x'", "zenoh.tls_ca"),
    ("[zenoh.tls]\nroot_ca_certificate = 'x'", "zenoh.tls.root_ca_certificate"),
    ("[guidance]\nmethod_name = 'paper'", "guidance.method_name"),
    ("[bogus]\nx = 1", "bogus"),
    ("mavlink = 3", "mavlink"),
    # wrong types
    ("vehicle_id = 7", "vehicle_id"),
    ("vehicle_id = 'has space'", "vehicle_id"),
    ("[mavlink]\nsysid = '1'", "mavlink.sysid"),
    ("[mavlink]\nsysid = 1.0", "mavlink.sysid"),
    ("[mavlink]\nsysid = true", "mavlink.sysid"),
    ("[mavlink]\ncommand_timeout_s = '1'", "mavlink.command_timeout_s"),
    ("[mavlink]\nstream_rate_hz = true", "mavlink.stream_rate_hz"),
    ("[mission]\nauto_start = 'no'", "mission.auto_start"),
    ("[mission]\nauto_start = 0", "mission.auto_start"),
    ("[zenoh]\nlisten = 'tcp/127.0.0.1:7447'", "zenoh.listen"),
    ("[zenoh]\nlisten = [7447]", "zenoh.listen[0]"),
    ("[zenoh]\nconnect = ['127.0.0.1:7447']", "zenoh.connect[0]"),
    ("[zenoh.tls]\nca = [1]\ncertificate = 'c.pem'\nkey = 'k.pem'", "zenoh.tls.ca"),
    ("[zenoh.tls]\nca = 'ca.pem'", "zenoh.tls.certificate"),
    ("[zenoh.tls]\nca = 'no.pem'\ncertificate = 'no.pem'\nkey = 'no.pem'", "zenoh.tls.ca"),
    ("[zenoh]\naccess_control = 7", "zenoh.access_control"),
    ("[guidance]\ncorner_speed = 1", "guidance.corner_speed"),
    ("[guidance]\nswitcher = 3", "guidance.switcher"),
    # non-finite
    ("[guidance]\nspeed_m_s = nan", "guidance.speed_m_s"),
    ("[guidance]\nlookahead_m = inf", "guidance.lookahead_m"),
    ("[safety]\ntelemetry_timeout_s = nan", "safety.telemetry_timeout_s"),
    ("[safety]\nmax_accel_m_s2 = -inf", "safety.max_accel_m_s2"),
    ("[mission]\ntakeoff_altitude_m = nan", "mission.takeoff_altitude_m"),
    # out of range
    ("[mavlink]\nsysid = 0", "mavlink.sysid"),
    ("[mavlink]\ncompid = 256", "mavlink.compid"),
    ("[mavlink]\ntarget_sysid = -1", "mavlink.target_sysid"),
    ("[mavlink]\ncommand_retries = -1", "mavlink.command_retries"),
    ("[mavlink]\ncommand_timeout_s = 0", "mavlink.command_timeout_s"),
    ("[mavlink]\nheartbeat_rate_hz = 0", "mavlink.heartbeat_rate_hz"),
    ("[mavlink]\nstream_rate_hz = 5", "mavlink.stream_rate_hz"),
    ("[rates]\nsetpoint_rate_hz = 9.9", "rates.setpoint_rate_hz"),
    ("[safety]\ntelemetry_timeout_s = 0", "safety.telemetry_timeout_s"),
    ("[safety]\nmax_speed_m_s = 0", "safety.max_speed_m_s"),
    ("[safety]\nmax_following_error_m = -1", "safety.max_following_error_m"),
    ("[safety]\nmin_clearance_m = -0.1", "safety.min_clearance_m"),
    ("[safety]\nmax_join_distance_m = -1", "safety.max_join_distance_m"),
    ("[safety]\nmax_join_distance_m = nan", "safety.max_join_distance_m"),
    ("[safety]\njoin_divergence_m = 0", "safety.join_divergence_m"),
    ("[safety]\nmin_height_m = -0.1", "safety.min_height_m"),
    ("[safety]\nmin_height_m = 121", "safety.min_height_m"),
    ("[safety]\nmin_height_m = nan", "safety.min_height_m"),
    ("[safety]\nmin_height_m = '1 m'", "safety.min_height_m"),
    ("[guidance]\nspeed_m_s = 0", "guidance.speed_m_s"),
    ("[guidance]\nspeed_m_s = 2.0", "guidance.speed_m_s"),  # above safety.max_speed_m_s
    ("[mission]\ntakeoff_altitude_m = 0", "mission.takeoff_altitude_m"),
    # choices
    ("[mavlink]\nflavour = 'inav'", "mavlink.flavour"),
    ("[guidance]\nmethod = 'pure-pursuit'", "guidance.method"),
    ("[guidance]\nprofile = 'px4'", "guidance.profile"),
    ("[guidance]\nswitcher = 'sometimes'", "guidance.switcher"),
    ("[guidance]\nsetpoints = 'position'", "guidance.setpoints"),
    ("[guidance]\nmethod = 'paper'\nsetpoints = 'trajectory'", "guidance.setpoints"),
    ("[guidance]\ntrajectory_lead_max_m = 0", "guidance.trajectory_lead_max_m"),
    ("[mission]\non_done = 'rtl'", "mission.on_done"),
    ("[zenoh]\nmode = 'router'", "zenoh.mode"),
    # GuidanceError from method_params becomes a ConfigError naming the key
    ("[guidance]\nlookahead_m = -0.5", "guidance.lookahead_m"),
    ("[guidance]\nheading_blend = 1.5", "guidance.heading_blend"),
    ("[guidance]\ndamping = 5.0", "guidance.damping"),
    # connection URLs pymavlink would misread as a serial device
    ("[mavlink]\nconnection = 'localhost'", "mavlink.connection"),
    ("[mavlink]\nconnection = 'udp:127.0.0.1'", "mavlink.connection"),
    ("[mavlink]\nconnection = 'udpin:127.0.0.1:99999'", "mavlink.connection"),
    ("[mavlink]\nconnection = 'http://127.0.0.1:80'", "mavlink.connection"),
    ("[mavlink]\nconnection = '/dev/ttyACM0,fast'", "mavlink.connection"),
    # path file
    ("[mission]\npath = 'paths/missing.toml'", "mission.path"),
    ("[mission]\npath = ''", "mission.path"),
    ("[mission]\npath = 3", "mission.path"),
]


@pytest.mark.parametrize(("text", "key"), BAD, ids=[k + ":" + t for t, k in BAD])
def test_bad_value_names_file_and_key(tmp_path: Path, text: str, key: str) -> None:
    f = write(tmp_path, text + "\n")
    with raises_at(f, key) as info:
        load_config(f)
    assert info.value.source == str(f)
    assert info.value.key == key
    assert "\n" not in str(info.value)


def test_serial_and_tcp_urls_are_accepted(tmp_path: Path) -> None:
    for url in ("/dev/ttyACM0,921600", "/dev/ttyUSB0", "tcpin:127.0.0.1:5760", "udpout:h:14550"):
        cfg = parse_config({"mavlink": {"connection": url}}, source="x.toml")
        assert cfg.mavlink.connection == url


def test_bad_toml_names_the_file(tmp_path: Path) -> None:
    f = write(tmp_path, "[mavlink\nsysid = 1\n")
    with pytest.raises(ConfigError, match=re.escape(f"{f}: bad TOML")):
        load_config(f)


def test_missing_file_names_the_file(tmp_path: Path) -> None:
    f = tmp_path / "nope.toml"
    with pytest.raises(ConfigError, match=re.escape(f"{f}: cannot read")):
        load_config(f)


def test_parse_config_uses_base_dir(tmp_path: Path) -> None:
    write(tmp_path, "")
    cfg = parse_config({"mission": {"path": "paths/p.toml"}}, "mem", base_dir=tmp_path)
    assert cfg.mission.path == tmp_path / "paths" / "p.toml"


def test_the_profile_picks_improveds_vehicle_profile(tmp_path: Path) -> None:
    from fplir_companion.guidance.params import ARDUPILOT_PROFILE, VEHICLE_PROFILE
    from fplir_companion.service.planning import service_params

    for name, profile in (("ardupilot", ARDUPILOT_PROFILE), ("builtin", VEHICLE_PROFILE)):
        cfg = load_config(write(tmp_path, f"[guidance]\nprofile = '{name}'\n"))
        params = service_params(cfg, None, None)
        assert params.lead_time_s == pytest.approx(float(profile["lead_time_s"]))
    # A value set in the file wins over the profile's.
    cfg = load_config(write(tmp_path, "[guidance]\nprofile = 'ardupilot'\nlead_time_s = 0.05\n"))
    assert service_params(cfg, None, None).lead_time_s == pytest.approx(0.05)
