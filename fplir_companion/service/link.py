"""The service's side of the MAVLink link: opening it from the config, and handing the vehicle
over to the hold mode at a stop (the path service's and the work cycle's).

With ``mavlink.signing_key_file`` the link is signed, its signing timestamp kept in the state
directory (``$STATE_DIRECTORY``, which systemd's ``StateDirectory=`` sets) so a restart never
signs with a timestamp the autopilot has seen; one log line at the start says which it is.

On the robot the hand-over waits (bounded, ``HANDOVER_TIMEOUT_S``) for the autopilot's
acknowledgement, with the link's retries; a simulated flight whose simulator is torn down with
the service (``stop_handover="request"``) sends the request once and does not wait.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Literal

from fplir_companion.errors import AutopilotSetupError, ConfigError, LinkError, MissionError
from fplir_companion.files.config import CompanionConfig
from fplir_companion.files.keyfile import read_key
from fplir_companion.mavlink import codec
from fplir_companion.mavlink import constants as c
from fplir_companion.mavlink.connection import MavlinkLink, open_link
from fplir_companion.mavlink.flavour import Flavour
from fplir_companion.mavlink.messages import HomePosition
from fplir_companion.service.contracts import HANDOVER_TIMEOUT_S
from fplir_companion.service.progress import state_directory

log = logging.getLogger("fplir_companion.service.link")

#: The signing timestamp's file in the state directory.
SIGNING_TIMESTAMP_FILE = "mavlink-signing-timestamp"


def signing_timestamp_file(
    cfg: CompanionConfig, environ: Mapping[str, str] | None = None
) -> Path | None:
    """Where the signing timestamp is kept: in the service's state directory
    (``service.progress.state_directory``), or None when it has none."""
    state = state_directory(cfg, os.environ if environ is None else environ)
    return state / SIGNING_TIMESTAMP_FILE if state is not None else None


def open_service_link(
    cfg: CompanionConfig, url: str, environ: Mapping[str, str] | None = None
) -> contextlib.AbstractAsyncContextManager[MavlinkLink]:
    """The MAVLink link of ``cfg.mavlink`` on ``url`` (an async context manager).

    Raises
    ------
    ConfigError
        If ``mavlink.signing_key_file`` can no longer be read as a key (changed since the
        config was loaded), naming the config file and the key.
    """
    m = cfg.mavlink
    key: bytes | None = None
    stamps: Path | None = None
    if m.signing_key_file is None:
        log.info("MAVLink link %s is unsigned (mavlink.signing_key_file is not set)", url)
    else:
        try:
            key = read_key(m.signing_key_file)
        except ValueError as exc:
            raise ConfigError(cfg.source, "mavlink.signing_key_file", str(exc)) from None
        stamps = signing_timestamp_file(cfg, environ)
        log.info(
            "MAVLink link %s is signed with the key in %s; signing timestamp %s",
            url,
            m.signing_key_file,
            f"kept in {stamps}" if stamps is not None else "not kept (no state directory)",
        )
    return open_link(
        url,
        sysid=m.sysid,
        compid=m.compid,
        target_sysid=m.target_sysid,
        target_compid=m.target_compid,
        flavour=m.flavour,
        command_timeout_s=m.command_timeout_s,
        command_retries=m.command_retries,
        heartbeat_rate_hz=m.heartbeat_rate_hz,
        heartbeat_timeout_s=m.heartbeat_timeout_s,
        signing_key=key,
        timestamp_file=stamps,
    )


def request_mode(link: MavlinkLink, fl: Flavour, mode: str) -> None:
    """Send MAV_CMD_DO_SET_MODE for ``mode`` once, without waiting for its acknowledgement (a
    stop's hand-over to a simulator that is torn down with the service)."""
    link.send_message(
        codec.command_long_message(
            link.target_sysid, link.target_compid, c.MAV_CMD_DO_SET_MODE, fl.set_mode_params(mode)
        )
    )


#: How long the autopilot has to answer a HOME_POSITION request (s).
HOME_TIMEOUT_S = 5.0


async def home_position(link: MavlinkLink) -> HomePosition:
    """HOME_POSITION, asked for with MAV_CMD_REQUEST_MESSAGE (waited at most
    ``HOME_TIMEOUT_S``): where the autopilot has put home, which both ArduCopter and PX4 move
    to where the vehicle arms (a take-off altitude is measured from it).

    Raises
    ------
    MissionError
        No HOME_POSITION in time.
    """
    waiter = asyncio.ensure_future(link.wait_for(HomePosition, timeout_s=HOME_TIMEOUT_S))
    await asyncio.sleep(0)  # the waiter is listening before the request goes out
    try:
        await link.command_long(
            c.MAV_CMD_REQUEST_MESSAGE,
            (float(c.MSG_ID_HOME_POSITION),),
            name="REQUEST_MESSAGE(HOME_POSITION)",
        )
        return await waiter
    except TimeoutError:
        raise MissionError(
            f"no HOME_POSITION from the autopilot within {HOME_TIMEOUT_S:g} s: the take-off "
            "altitude is measured from home"
        ) from None
    finally:
        waiter.cancel()


async def takeoff_to(link: MavlinkLink, target_down_m: float) -> float:
    """NAV_TAKEOFF to the local height ``target_down_m`` (NED down, m) measured from the home
    the autopilot has now (``home_position``, asked for after the arm): ArduPilot reads the
    altitude above home, PX4 above mean sea level (the flavour's ``takeoff_mode``). After a
    landing on the conductor the robot arms on the wire, so home is there and not on the
    ground. The altitude above home sent (m).

    Raises
    ------
    MissionError
        No HOME_POSITION, the target is not above home, or the take-off was refused.
    """
    fl = link.flavour
    home = await home_position(link)
    above_home_m = home.pos_ned_m[2] - target_down_m
    if not above_home_m > 0.0:
        raise MissionError(
            f"take-off target {-target_down_m:.2f} m up is not above home "
            f"({-home.pos_ned_m[2]:.2f} m up)"
        )
    if fl is not None and fl.takeoff_mode is not None:
        await link.takeoff_amsl(home.alt_msl_m + above_home_m)
    else:
        await link.takeoff(above_home_m)
    return above_home_m


#: ArduCopter's climb limits that scale SET_ATTITUDE_TARGET's thrust as a climb rate (cm/s).
CLIMB_LIMIT_PARAMS = ("WPNAV_SPEED_UP", "WPNAV_SPEED_DN")
#: GUID_OPTIONS bit 3: SET_ATTITUDE_TARGET's thrust taken as a thrust, not a climb rate.
GUID_OPTIONS_THRUST_AS_THRUST = 8


async def _param(link: MavlinkLink, name: str) -> float:
    try:
        return (await link.read_param(name)).value
    except MissionError as exc:
        raise AutopilotSetupError(
            f"ArduCopter {name} cannot be read: {exc}; the lift-off by attitude depends on it, "
            f"nothing flown"
        ) from None


async def read_climb_limits(link: MavlinkLink) -> tuple[float, float]:
    """Before a mission that lifts off on ArduPilot: check that ArduCopter reads
    SET_ATTITUDE_TARGET's thrust as a climb rate (GUID_OPTIONS bit 3 clear: set, the
    lift-off's 0.56 would be 56 % of full thrust), and read WPNAV_SPEED_UP and WPNAV_SPEED_DN
    into ``link.climb_limits_m_s`` (m/s): the climb rate is sent as a share of them
    (``codec.climb_thrust``), so a lift-off on another value would climb at another speed.

    Raises
    ------
    AutopilotSetupError
        One cannot be read, or is wrong (one line naming it).
    """
    options = await _param(link, "GUID_OPTIONS")
    if int(options) & GUID_OPTIONS_THRUST_AS_THRUST:
        raise AutopilotSetupError(
            f"ArduCopter GUID_OPTIONS is {options:g}: its bit 3 (8) reads SET_ATTITUDE_TARGET's "
            f"thrust as a thrust, and the lift-off sends a climb rate; it needs bit 3 clear"
        )
    got: list[float] = []
    for name in CLIMB_LIMIT_PARAMS:
        value = await _param(link, name)
        if not value > 0.0:
            raise AutopilotSetupError(
                f"ArduCopter {name} is {value:g}: the lift-off climbs by a share of it, so it "
                f"needs > 0 cm/s"
            )
        got.append(value / 100.0)
    link.climb_limits_m_s = (got[0], got[1])
    log.info("ArduCopter climb limits %.2f m/s up, %.2f m/s down", got[0], got[1])
    return link.climb_limits_m_s


async def lock_home_here(link: MavlinkLink) -> None:
    """MAV_CMD_DO_SET_HOME, param1 = 1: home where the vehicle is, and (ArduPilot) kept there
    when it arms again. The work cycle sends it on the ground, armed, before its first take-off:
    without it ArduCopter moves home to the conductor at every arming on the line, and an RTL
    after a lift-off (a failsafe's) would fly back over the wire and land on it.

    Raises
    ------
    MissionError
        The autopilot refused it.
    """
    await link.command_long(c.MAV_CMD_DO_SET_HOME, (1.0,), name="DO_SET_HOME (here)")


async def hand_over(link: MavlinkLink, fl: Flavour, how: Literal["confirm", "request"]) -> None:
    """Hand the braked vehicle over to ``fl.hold_mode`` at a stop, as ``how`` says
    (``ServiceOptions.stop_handover``); never raises for a link that is down or an autopilot
    that does not answer.

    ``request``: the request is sent once. ``confirm``: it is sent with the link's retries and
    waited for, at most ``HANDOVER_TIMEOUT_S``; no acknowledgement is logged as an error.
    """
    if how == "request":
        with contextlib.suppress(LinkError, ValueError):
            request_mode(link, fl, fl.hold_mode)
        return
    try:
        await asyncio.wait_for(link.set_mode(fl.hold_mode), timeout=HANDOVER_TIMEOUT_S)
    except (MissionError, LinkError, ValueError, TimeoutError) as exc:
        # The brake is out and the request was sent; an unacknowledged hand-over (the link
        # is down, a SIGTERM during a failsafe) must not turn a stop into a crash.
        reason = str(exc) or f"no COMMAND_ACK within {HANDOVER_TIMEOUT_S:g} s"
        log.error("hand-over to %s not confirmed: %s", fl.hold_mode, reason)
