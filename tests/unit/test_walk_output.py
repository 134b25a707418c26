"""The wheel command's way to the walking motor (service/walk_output.py): the message of each
autopilot, and the check of ArduCopter's parameters before a mission that walks; the
``[mission] walk_rc_channel`` key; the RC override and PARAM_VALUE on the wire (codec).
"""

from __future__ import annotations

import asyncio
from typing import Any

import pytest

from fplir_companion.errors import AutopilotSetupError, ConfigError, MissionError
from fplir_companion.files.config import parse_config
from fplir_companion.mavlink import codec
from fplir_companion.mavlink import constants as c
from fplir_companion.mavlink._dialect import mavlink2
from fplir_companion.mavlink.flavour import ARDUPILOT, PX4, Flavour
from fplir_companion.mavlink.messages import ParamValue
from fplir_companion.mission.wheels import WALK_DEADMAN_S, WALK_RC_CHANNEL, WALK_RC_CHANNELS
from fplir_companion.service.walk_output import WalkOutput, walk_param_problem, walk_params


def wire(msg: Any, sysid: int = 1, compid: int = 191) -> Any:
    tx = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    buf = msg.pack(tx)
    assert buf[0] == 0xFD  # MAVLink 2
    (out,) = mavlink2.MAVLink(None).parse_buffer(buf)
    return out


# --- the wire ---------------------------------------------------------------------------------


def test_the_rc_override_sets_one_channel_and_leaves_every_other() -> None:
    m = wire(codec.rc_override_message(1, 1, 9, 1700))
    assert m.get_type() == "RC_CHANNELS_OVERRIDE"
    assert (m.target_system, m.target_component) == (1, 1)
    chans = [getattr(m, f"chan{i}_raw") for i in range(1, 19)]
    assert chans == [65535] * 8 + [1700] + [0] * 9
    m = wire(codec.rc_override_message(1, 1, 16, c.RC_OVERRIDE_RELEASE))
    assert m.chan16_raw == 65534 and m.chan9_raw == 0
    for channel, pwm in ((0, 1500), (19, 1500), (9, 0), (9, 65535)):
        with pytest.raises(ValueError):
            codec.rc_override_message(1, 1, channel, pwm)


def test_the_override_constants_match_pymavlink() -> None:
    assert c.MSG_ID_RC_CHANNELS_OVERRIDE == mavlink2.MAVLINK_MSG_ID_RC_CHANNELS_OVERRIDE
    assert c.MSG_ID_PARAM_VALUE == mavlink2.MAVLINK_MSG_ID_PARAM_VALUE
    assert c.RC_OVERRIDE_IGNORE == 2**16 - 1 and c.RC_OVERRIDE_RELEASE == 2**16 - 2


def test_param_request_read_and_param_value() -> None:
    m = wire(codec.param_request_read_message(1, 1, "SERVO16_FUNCTION"))  # all 16 characters
    assert (m.param_id, m.param_index) == ("SERVO16_FUNCTION", -1)
    for bad in ("", "A" * 17, "SERVO9_FUNCTIÖN"):
        with pytest.raises(ValueError, match="parameter id"):
            codec.param_request_read_message(1, 1, bad)
    pv = mavlink2.MAVLink_param_value_message(b"RC_OVERRIDE_TIME", 0.4, 9, 900, 12)
    got = codec.decode(wire(pv, compid=1))
    assert isinstance(got, ParamValue)
    assert got.name == "RC_OVERRIDE_TIME" and got.value == pytest.approx(0.4)
    assert (got.param_type, got.count, got.index) == (9, 900, 12)
    nan = mavlink2.MAVLink_param_value_message(b"X", float("nan"), 9, 1, 0)
    assert codec.decode(wire(nan, compid=1)) is None


# --- the key ----------------------------------------------------------------------------------


def test_walk_rc_channel_defaults_to_9_and_refuses_the_flight_inputs() -> None:
    assert parse_config({}).mission.walk_rc_channel == WALK_RC_CHANNEL == 9
    assert parse_config({"mission": {"walk_rc_channel": 16}}).mission.walk_rc_channel == 16
    assert range(9, 17) == WALK_RC_CHANNELS
    for bad in (1, 8, 17, 0, "9", 9.5):
        with pytest.raises(ConfigError) as err:
            parse_config({"mission": {"walk_rc_channel": bad}}, source="robot.toml")
        text = str(err.value)
        assert text.startswith("robot.toml: mission.walk_rc_channel: ")
        assert "9..16" in text and "\n" not in text


# --- the parameters' verdict (pure) -----------------------------------------------------------


def test_the_parameters_the_walk_needs() -> None:
    assert walk_params(9) == ("SERVO9_FUNCTION", "RC_OVERRIDE_TIME", "MAV_GCS_SYSID")
    assert walk_params(12)[0] == "SERVO12_FUNCTION"
    # Right: pass-through or RCINn; an override that ends within the deadman; our sysid.
    assert walk_param_problem("SERVO9_FUNCTION", 1.0, 9, 1) is None
    assert walk_param_problem("SERVO9_FUNCTION", 59.0, 9, 1) is None
    assert walk_param_problem("SERVO12_FUNCTION", 62.0, 12, 1) is None
    assert walk_param_problem("RC_OVERRIDE_TIME", 0.30000001192092896, 9, 1) is None  # REAL32
    assert walk_param_problem("RC_OVERRIDE_TIME", 0.2, 9, 1) is None
    assert walk_param_problem("MAV_GCS_SYSID", 1.0, 9, 1) is None
    assert walk_param_problem("MAV_GCS_SYSID", 7.0, 9, 7) is None


def test_each_wrong_parameter_is_one_line_naming_it_its_value_and_the_need() -> None:
    assert walk_param_problem("SERVO9_FUNCTION", 0.0, 9, 1) == (
        "ArduCopter SERVO9_FUNCTION is 0: the walking motor's output (walk_rc_channel 9) "
        "needs 1 (RC pass-through) or 59 (RCIN9)"
    )
    assert "needs 1 (RC pass-through) or 60 (RCIN10)" in str(
        walk_param_problem("SERVO10_FUNCTION", 59.0, 10, 1)
    )
    for value in (3.0, 0.0, -1.0, 0.41):
        text = walk_param_problem("RC_OVERRIDE_TIME", value, 9, 1)
        assert text is not None and text.startswith(f"ArduCopter RC_OVERRIDE_TIME is {value:g}: ")
        assert f"> 0 and <= {WALK_DEADMAN_S:g} s" in text
    assert walk_param_problem("MAV_GCS_SYSID", 255.0, 9, 1) == (
        "ArduCopter MAV_GCS_SYSID is 255: ArduCopter takes RC overrides only from that "
        "system, so it needs 1 (the service's mavlink.sysid)"
    )
    with pytest.raises(ValueError):
        walk_param_problem("ANGLE_MAX", 3000.0, 9, 1)


# --- the output, against a link that answers as told ------------------------------------------


class _Link:
    target_sysid = 1
    target_compid = 1

    def __init__(self, flavour: Flavour | None, params: dict[str, float]) -> None:
        self.flavour = flavour
        self.params = params
        self.read: list[str] = []
        self.sent: list[Any] = []

    def send_message(self, msg: Any) -> bool:
        self.sent.append(msg)
        return True

    async def read_param(self, name: str) -> ParamValue:
        self.read.append(name)
        if name not in self.params:
            raise MissionError(f"no PARAM_VALUE of {name} from sysid 1 after 4 attempts of 1 s")
        return ParamValue(name, self.params[name], 9, 0, 1)


GOOD = {"SERVO9_FUNCTION": 1.0, "RC_OVERRIDE_TIME": 0.3, "MAV_GCS_SYSID": 1.0}


def _check(flavour: Flavour | None, params: dict[str, float], channel: int = 9) -> _Link:
    link = _Link(flavour, params)
    asyncio.run(WalkOutput(link, channel).check(1))  # type: ignore[arg-type]
    return link


def test_a_set_up_arducopter_passes_and_px4_has_nothing_to_read() -> None:
    assert _check(ARDUPILOT, GOOD).read == list(walk_params(9))
    assert _check(PX4, {}).read == []


@pytest.mark.parametrize(
    ("name", "value", "says"),
    [
        ("SERVO9_FUNCTION", 0.0, "ArduCopter SERVO9_FUNCTION is 0: "),
        ("RC_OVERRIDE_TIME", 3.0, "ArduCopter RC_OVERRIDE_TIME is 3: "),
        ("MAV_GCS_SYSID", 255.0, "ArduCopter MAV_GCS_SYSID is 255: "),
    ],
)
def test_a_wrong_parameter_ends_the_check_with_its_line(name: str, value: float, says: str) -> None:
    with pytest.raises(AutopilotSetupError) as err:
        _check(ARDUPILOT, {**GOOD, name: value})
    assert str(err.value).startswith(says) and "\n" not in str(err.value)


def test_a_parameter_that_never_answers_is_one_line() -> None:
    params = {k: v for k, v in GOOD.items() if k != "RC_OVERRIDE_TIME"}
    with pytest.raises(AutopilotSetupError) as err:
        _check(ARDUPILOT, params)
    text = str(err.value)
    assert text == (
        "ArduCopter RC_OVERRIDE_TIME cannot be read: no PARAM_VALUE of RC_OVERRIDE_TIME from "
        "sysid 1 after 4 attempts of 1 s; the walking motor's output (walk_rc_channel 9) is "
        "unchecked, nothing flown"
    )


def test_the_channel_checked_is_walk_rc_channel() -> None:
    link = _check(ARDUPILOT, {**GOOD, "SERVO14_FUNCTION": 64.0}, channel=14)
    assert link.read[0] == "SERVO14_FUNCTION"


@pytest.mark.parametrize("flavour", [ARDUPILOT, PX4, None])
def test_every_wheel_command_takes_the_autopilot_s_way(flavour: Flavour | None) -> None:
    link = _Link(flavour, {})
    out = WalkOutput(link, 10)  # type: ignore[arg-type]
    out.send(-0.25)
    out.send(2.0)  # outside [-1, 1]: nothing sent, nothing raised (a stop must never fail)
    (msg,) = link.sent
    if flavour is ARDUPILOT:
        assert out.by_rc_override and msg.get_type() == "RC_CHANNELS_OVERRIDE"
        assert msg.chan10_raw == 1400 and msg.chan9_raw == 0 and msg.chan1_raw == 65535
    else:  # PX4, or not known yet
        assert not out.by_rc_override and msg.get_type() == "COMMAND_LONG"
        assert (msg.command, msg.param1) == (c.MAV_CMD_DO_SET_ACTUATOR, -0.25)
    with pytest.raises(ValueError):
        asyncio.run(out.command(float("nan")))


def test_a_flight_input_as_walk_rc_channel_is_one_line_and_exit_2(
    tmp_path: Any, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    from fplir_companion.cli.main import main

    monkeypatch.delenv("NOTIFY_SOCKET", raising=False)
    cfg = tmp_path / "robot.toml"
    cfg.write_text("[mission]\nauto_start = true\nwalk_rc_channel = 3\n", encoding="utf-8")
    mission = "tests/integration/data/short-cycle.toml"
    assert main(["run", "--config", str(cfg), "--mission", mission]) == 2
    err = capsys.readouterr().err
    assert err == (
        f"fplir-companion: {cfg}: mission.walk_rc_channel: 3: use an RC channel of 9..16 "
        "(1-8 are ArduCopter's flight inputs: roll, pitch, throttle, yaw and the modes)\n"
    )


# --- the attitude lift-off's climb scale (service.link.read_climb_limits) ---------------------


class _ClimbLink(_Link):
    climb_limits_m_s = (2.5, 1.5)


def test_the_climb_limits_are_read_in_m_s() -> None:
    from fplir_companion.service.link import read_climb_limits

    params = {"GUID_OPTIONS": 0.0, "WPNAV_SPEED_UP": 150.0, "WPNAV_SPEED_DN": 80.0}
    link = _ClimbLink(ARDUPILOT, params)
    got = asyncio.run(read_climb_limits(link))  # type: ignore[arg-type]
    assert got == link.climb_limits_m_s == (pytest.approx(1.5), pytest.approx(0.8))
    assert link.read == ["GUID_OPTIONS", "WPNAV_SPEED_UP", "WPNAV_SPEED_DN"]
    # Other GUID_OPTIONS bits are no concern of the lift-off.
    assert asyncio.run(read_climb_limits(_ClimbLink(ARDUPILOT, {**params, "GUID_OPTIONS": 7.0})))  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("params", "says"),
    [
        ({"GUID_OPTIONS": 8.0}, "ArduCopter GUID_OPTIONS is 8: its bit 3 (8) reads "),
        ({"GUID_OPTIONS": 0.0, "WPNAV_SPEED_UP": 0.0}, "ArduCopter WPNAV_SPEED_UP is 0: "),
        (
            {"GUID_OPTIONS": 0.0, "WPNAV_SPEED_UP": 250.0},
            "ArduCopter WPNAV_SPEED_DN cannot be read",
        ),
        ({}, "ArduCopter GUID_OPTIONS cannot be read: no PARAM_VALUE"),
    ],
)
def test_a_climb_limit_that_is_wrong_or_silent_is_one_line(
    params: dict[str, float], says: str
) -> None:
    from fplir_companion.service.link import read_climb_limits

    link = _ClimbLink(ARDUPILOT, params)
    with pytest.raises(AutopilotSetupError) as err:
        asyncio.run(read_climb_limits(link))  # type: ignore[arg-type]
    msg = str(err.value)
    assert msg.startswith(says) and "\n" not in msg
    assert link.climb_limits_m_s == (2.5, 1.5)  # nothing half-read kept
