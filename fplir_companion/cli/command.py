"""``command``: a ground station's command to one vehicle (abort, pause, resume, a new path).

The zenoh side is ``telemetry.commander``; the request and what the vehicle does with it are
``mission.commands`` and ``MissionLogic``. Prints the vehicle's answer; exit 0 when it
accepted, 1 when it refused or no vehicle answered within ``--timeout``, 2 for a mistake of the
user's (a path file that does not load, a malformed vehicle or operator name), checked before
anything is sent.
"""

from __future__ import annotations

import argparse
import getpass
import re
import sys
from typing import Any

from fplir_companion.cli.argtypes import add_session_args, positive
from fplir_companion.errors import ConfigError
from fplir_companion.files.tomlfile import read_text
from fplir_companion.mission.commands import (
    OPERATOR_RE,
    CommandName,
    load_path_text,
    request_body,
)
from fplir_companion.telemetry.commander import send_command
from fplir_companion.telemetry.ground import DEFAULT_ENDPOINT

_positive = positive()
#: As the config's ``vehicle_id``.
_VEHICLE_RE = re.compile(r"^[A-Za-z0-9_-]{1,64}$")


def add_command_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``command`` on an ``add_subparsers()`` object; its ``func`` returns the exit code."""
    p: argparse.ArgumentParser = subparsers.add_parser(
        "command", help="ground station: abort, pause, resume or give a new path to a vehicle"
    )
    p.add_argument(
        "command",
        choices=[c.value for c in CommandName],
        help="abort: brake, then the hold mode; pause: hold where it is; resume: go on from "
        "there; path: fly FILE, joined from where the vehicle is",
    )
    p.add_argument("file", nargs="?", metavar="FILE", help="path: the TOML path file to fly")
    p.add_argument("--vehicle", required=True, metavar="ID", help="the vehicle's vehicle_id")
    add_session_args(p)
    p.add_argument(
        "--operator",
        metavar="NAME",
        help="who commands, in the key a router's access control binds to a certificate's "
        "common name (default: the login name)",
    )
    p.add_argument(
        "--timeout",
        type=_positive,
        default=5.0,
        help="longest wait for the vehicle's answer, connection and retries included, s "
        "(default 5)",
    )
    p.set_defaults(func=cmd_command)
    return p


def _operator(name: str | None) -> str:
    if name is None:
        try:
            name = getpass.getuser()
        except (KeyError, OSError) as exc:
            raise ConfigError("--operator", "", "no login name: give --operator NAME") from exc
        source = "--operator (the login name)"
    else:
        source = "--operator"
    if not OPERATOR_RE.match(name):
        raise ConfigError(source, "", f"{name!r}: use 1-64 letters, digits, '_', '.', '@' or '-'")
    return name


def cmd_command(args: argparse.Namespace) -> int:
    """``command``: check the request, send it, print the answer (see the module doc)."""
    name = CommandName(args.command)
    if not _VEHICLE_RE.match(args.vehicle):
        raise ConfigError(
            "--vehicle", "", f"{args.vehicle!r}: use 1-64 letters, digits, '_' or '-'"
        )
    operator = _operator(args.operator)
    text: str | None = None
    if name == CommandName.PATH:
        if args.file is None:
            raise ConfigError("FILE", "", "path needs the path file to fly: command path FILE")
        text = read_text(args.file)
        load_path_text(text, args.file)  # the file's own mistakes, before anything is sent
    elif args.file is not None:
        raise ConfigError(args.file, "", f"only the path command takes a file, not {name}")
    body = request_body(name, operator, text, args.file)
    endpoints = args.connect or [DEFAULT_ENDPOINT]
    answer = send_command(endpoints, args.mode, args.vehicle, operator, body, args.timeout)
    if answer.reply is None:
        where = ", ".join(endpoints)
        what = "no vehicle" if answer.connected else "nothing listening"
        print(
            f"fplir-companion: {what} on {where}: no answer from {args.vehicle} to {name} "
            f"within {args.timeout:g} s",
            file=sys.stderr,
        )
        return 1
    verdict = "ok" if answer.reply["ok"] else "refused"
    print(f"{args.vehicle}: {name}: {verdict}: {answer.reply['detail']}")
    return 0 if answer.reply["ok"] else 1
