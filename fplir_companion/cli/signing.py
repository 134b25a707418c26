"""``signing setup``: give the autopilot the MAVLink 2 signing key, and check it signs.

::

    fplir-companion signing setup --connection tcp:127.0.0.1:5760 --key-file /etc/fplir/signing.key
    fplir-companion signing setup --connection /dev/ttyACM0 --key-file signing.key --generate

The autopilot's HEARTBEAT is read first: an armed autopilot is refused (ArduPilot ignores
SETUP_SIGNING while armed, and changing keys in flight would cut the companion off). Then
SETUP_SIGNING carries the key and the current timestamp; ArduPilot keeps both in its storage
and from then on signs what it sends and, on every channel but its first (SERIAL0, USB),
ignores what is not signed with the key. Give the key over that first channel: it accepts
unsigned frames, so this works whatever key the autopilot held before.

The autopilot does not acknowledge SETUP_SIGNING, so the check is a new, signed connection: a
HEARTBEAT signed with the key, and a signed command acknowledged. Exit codes: 0 done, 2 a
mistake (one line: a key file that is wrong, exists already with ``--generate``, an armed
autopilot), 1 the autopilot did not answer or did not confirm.
"""

from __future__ import annotations

import argparse
import asyncio
import sys
import time
from pathlib import Path

from fplir_companion.cli.argtypes import positive, whole_number
from fplir_companion.errors import ConfigError, LinkError, MissionError, NoHeartbeat
from fplir_companion.files.keyfile import key_file_problem, read_key, write_new_key
from fplir_companion.mavlink import codec
from fplir_companion.mavlink import constants as c
from fplir_companion.mavlink.connection import open_link
from fplir_companion.mavlink.signing import timestamp_10us

#: How many times SETUP_SIGNING is sent (it is not acknowledged; a datagram may be lost), and
#: the pause between two (s).
SETUP_SENDS = 3
SETUP_PAUSE_S = 0.2


def add_signing_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """``signing setup`` on the command line."""
    s = sub.add_parser("signing", help="MAVLink 2 signing: give the autopilot its key")
    s.add_argument(
        "action",
        choices=("setup",),
        metavar="setup",
        help="setup: send SETUP_SIGNING with the key, then check the autopilot signs with it",
    )
    s.add_argument(
        "--connection",
        required=True,
        help="pymavlink URL of the autopilot's first channel (SERIAL0: USB, or SITL's TCP)",
    )
    s.add_argument("--key-file", required=True, help="file of the 32-byte key (mode 0600)")
    s.add_argument(
        "--generate",
        action="store_true",
        help="write a new random key to --key-file first (never over an existing file)",
    )
    s.add_argument(
        "--target-sysid",
        type=whole_number(1, 255),
        default=1,
        help="the autopilot's sysid (default 1)",
    )
    s.add_argument(
        "--target-compid",
        type=whole_number(1, 255),
        default=1,
        help="the autopilot's compid (default 1)",
    )
    s.add_argument(
        "--timeout",
        type=positive("s"),
        default=10.0,
        help="wait for each answer of the autopilot, s (default 10)",
    )
    s.set_defaults(func=cmd_signing_setup)


def cmd_signing_setup(args: argparse.Namespace) -> int:
    """``signing setup``: see the module's docstring."""
    key_file = Path(args.key_file)
    if args.generate:
        if key_file.exists():
            raise ConfigError("--key-file", "", f"{key_file} exists already; not overwriting a key")
    else:
        problem = key_file_problem(key_file)
        if problem is not None:
            raise ConfigError("--key-file", "", problem)
    return asyncio.run(_setup(args, key_file))


def _say(line: str) -> None:
    print(line, flush=True)


async def _setup(args: argparse.Namespace, key_file: Path) -> int:
    url, timeout_s = args.connection, args.timeout
    ids = {
        "sysid": 255,
        "compid": c.MAV_COMP_ID_MISSIONPLANNER,
        "target_sysid": args.target_sysid,
        "target_compid": args.target_compid,
        "flavour": "auto",
    }
    async with open_link(url, **ids) as link:
        try:
            hb = await link.wait_heartbeat(timeout_s)
        except NoHeartbeat as exc:
            print(f"fplir-companion: {exc}", file=sys.stderr)
            return 1
        if hb.armed:
            raise ConfigError(
                "--connection", "", f"the autopilot on {url} is armed: disarm it to set a key"
            )
        try:
            key = write_new_key(key_file) if args.generate else read_key(key_file)
        except ValueError as exc:
            raise ConfigError("--key-file", "", str(exc)) from None
        if args.generate:
            _say(f"wrote a new signing key to {key_file} (mode 0600)")
        msg = codec.setup_signing_message(
            args.target_sysid, args.target_compid, key, timestamp_10us(time.time())
        )
        for _ in range(SETUP_SENDS):
            link.send_message(msg)
            await asyncio.sleep(SETUP_PAUSE_S)
        _say(f"sent SETUP_SIGNING to sysid {args.target_sysid} on {url}")
    async with open_link(url, signing_key=key, **ids) as link:
        try:
            await link.wait_heartbeat(timeout_s)
            await link.command_long(
                c.MAV_CMD_REQUEST_MESSAGE,
                (float(c.MSG_ID_AUTOPILOT_VERSION),),
                timeout_s=timeout_s / 4.0,
                name="a signed REQUEST_MESSAGE",
            )
        except (NoHeartbeat, MissionError, LinkError) as exc:
            print(f"fplir-companion: the autopilot did not confirm the key: {exc}", file=sys.stderr)
            return 1
    _say(f"the autopilot on {url} signs with the key in {key_file} and answers signed commands")
    return 0
