"""``command``: a ground station's command to one vehicle (abort, pause, resume, a new path).

The zenoh side is ``telemetry.commander``; the request and what the vehicle does with it are
``mission.commands`` and ``MissionLogic``. Prints the vehicle's answer; exit 0 when it
accepted, 1 when it refused or no vehicle answered within ``--timeout``, 2 for a mistake of the
user's (a path file that does not load, a malformed vehicle or operator name, the session's
options: ``cli.sessionargs``), checked before anything is sent.

The operator is the last chunk of the key the query goes to (``mission.commands``), which a
router's access control binds to a certificate's common name. Over mutual TLS it is therefore
the certificate's common name unless ``--operator`` says otherwise (a certificate whose rules let
it query for other names, such as a shared ground station's); without TLS the login name.
"""

from __future__ import annotations

import argparse
import getpass
import re
import sys
from typing import Any

from fplir_companion.cli.argtypes import positive
from fplir_companion.cli.sessionargs import add_session_args, session_of
from fplir_companion.errors import ConfigError
from fplir_companion.files.config import TlsConfig
from fplir_companion.files.tlsfiles import common_name
from fplir_companion.files.tomlfile import read_text
from fplir_companion.mission.commands import (
    OPERATOR_RE,
    CommandName,
    load_path_text,
    request_body,
)
from fplir_companion.telemetry.commander import send_command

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
        "common name (default: the common name of --tls-cert; without TLS the login name)",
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


def command_operator(name: str | None, tls: TlsConfig | None) -> str:
    """``--operator``, or by default the certificate's common name (TLS) or the login name."""
    if name is not None:
        source = "--operator"
    elif tls is not None:
        source = "--tls-cert"
        try:
            cn = common_name(tls.certificate)
        except ValueError as exc:
            raise ConfigError(source, "", f"{exc}: give --operator NAME") from exc
        if cn is None:
            raise ConfigError(
                source, "", f"{tls.certificate} names no common name: give --operator NAME"
            )
        if not OPERATOR_RE.match(cn):
            raise ConfigError(
                source,
                "",
                f"common name {cn!r} of {tls.certificate} is not an operator name (1-64 "
                "letters, digits, '_', '.', '@' or '-'): give --operator NAME",
            )
        return cn
    else:
        try:
            name = getpass.getuser()
        except (KeyError, OSError) as exc:
            raise ConfigError("--operator", "", "no login name: give --operator NAME") from exc
        source = "--operator (the login name)"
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
    endpoints, tls = session_of(args, "command")
    operator = command_operator(args.operator, tls)
    text: str | None = None
    if name == CommandName.PATH:
        if args.file is None:
            raise ConfigError("FILE", "", "path needs the path file to fly: command path FILE")
        text = read_text(args.file)
        load_path_text(text, args.file)  # the file's own mistakes, before anything is sent
    elif args.file is not None:
        raise ConfigError(args.file, "", f"only the path command takes a file, not {name}")
    body = request_body(name, operator, text, args.file)
    answer = send_command(endpoints, args.mode, args.vehicle, operator, body, args.timeout, tls=tls)
    if answer.reply is None:
        where = ", ".join(endpoints)
        if answer.connected:
            what = f"no vehicle on {where}"
            # A query the access control denies is dropped: it looks like no vehicle at all.
            hint = "" if tls is None else f" (or the access control denies {operator!r})"
        else:
            # A router that refuses the station's certificate looks like none at all.
            what = f"no session on {where} (nothing listening, or not letting this station in)"
            hint = ""
        print(
            f"fplir-companion: {what}: no answer from {args.vehicle} to {name} "
            f"within {args.timeout:g} s{hint}",
            file=sys.stderr,
        )
        return 1
    verdict = "ok" if answer.reply["ok"] else "refused"
    print(f"{args.vehicle}: {name}: {verdict}: {answer.reply['detail']}")
    return 0 if answer.reply["ok"] else 1
