"""Ground-station commands: a request parsed into a typed command, a new path's checks, and what
the mission logic answers (pure).

A ground station sends a JSON request on the vehicle's ``command`` queryable (key expressions in
``telemetry.publisher``)::

    {"command": "abort" | "pause" | "resume" | "path",
     "operator": "alice",          # who asks; see below
     "path": "<path file text>",   # "path" only: a TOML path file's content
     "file": "new.toml"}           # optional: the file's name, for the messages

and gets ``{"ok": bool, "detail": str}`` back. What each command does is ``MissionLogic``'s
(``abort``, ``pause``, ``resume``, ``new_path``); this module only reads the request and checks a
new path with the same checks and limits as ``check`` and ``run``.

The operator
------------
Zenoh 1.x does not tell a queryable who sent a query: ``Query`` carries its key expression,
parameters, payload and attachment; its ``source_info`` (unstable) is what the querier chose to
put there (nothing by default), and a session's links know a certificate's common name only for
the link they are on, which on a routed network is the router's. So the operator is named by the
querier, in the last chunk of the key expression (``fplir/<id>/command/<operator>``) and in the
request's ``operator`` field: the key is what a router's access control can bind to a
certificate (a rule letting common name ``alice`` query ``fplir/*/command/alice`` only), the
field is checked against it. Without such a rule the operator is what the ground station says.
"""

from __future__ import annotations

import json
import re
import tomllib
from collections.abc import Callable
from dataclasses import dataclass
from enum import StrEnum
from typing import Any

from fplir_companion.errors import ConfigError, PathFileError
from fplir_companion.files.config import SafetyConfig
from fplir_companion.files.limits import check_accel, check_heights, check_speed, flight_speed
from fplir_companion.files.pathfile import parse_path
from fplir_companion.guidance.conductors import Obstacle, path_clearance
from fplir_companion.guidance.params import GuidanceParams
from fplir_companion.guidance.path import WaypointPath

#: A request longer than this (bytes) is refused unread: a path file is a few kilobytes.
MAX_REQUEST_BYTES = 256 * 1024
#: An operator's name: what a certificate's common name usually is, and a key chunk.
OPERATOR_RE = re.compile(r"^[A-Za-z0-9_.@-]{1,64}$")
#: A request's file name (for messages only): short, printable.
_FILE_RE = re.compile(r"^[^\x00-\x1f]{1,200}$")


class CommandName(StrEnum):
    """What a ground station may ask."""

    ABORT = "abort"
    PAUSE = "pause"
    RESUME = "resume"
    PATH = "path"


class RequestError(ValueError):
    """A request that is not a command (bad JSON, unknown command, missing field)."""


@dataclass(frozen=True, slots=True)
class Command:
    """A parsed request.

    Attributes
    ----------
    name:
        The command.
    operator:
        Who sent it (see the module doc: bound by the router's access control, if any).
    path_text:
        ``path``: the TOML path file's text; None for the others.
    file:
        ``path``: the name of the file the text came from, for the messages.
    """

    name: CommandName
    operator: str
    path_text: str | None = None
    file: str = "<path>"


@dataclass(frozen=True, slots=True)
class CommandReply:
    """The answer to a command: accepted (``ok``) or refused, and why, in one line."""

    ok: bool
    detail: str

    def payload(self) -> dict[str, Any]:
        """The reply's JSON object."""
        return {"ok": self.ok, "detail": self.detail}


def key_operator(key_expr: str, command_key: str) -> str | None:
    """The operator named by the chunk after ``command_key`` in ``key_expr``, or None when the
    query was on ``command_key`` itself.

    Raises
    ------
    RequestError
        More than one chunk, or a chunk that is not a plain name (a wildcard would let one
        query speak for every operator an access-control rule names).
    """
    if key_expr == command_key:
        return None
    prefix = command_key + "/"
    rest = key_expr[len(prefix) :] if key_expr.startswith(prefix) else ""
    if not OPERATOR_RE.match(rest):
        raise RequestError(
            f"key {key_expr!r}: name one operator after {command_key}/ (1-64 letters, digits, "
            "'_', '.', '@' or '-'; no wildcards)"
        )
    return rest


def parse_request(data: bytes, key_operator_name: str | None) -> Command:
    """The command in a request's JSON ``data``.

    Parameters
    ----------
    data:
        The query's payload.
    key_operator_name:
        The operator named in the key expression (``key_operator``), or None.

    Raises
    ------
    RequestError
        The request is not a command: too long, not UTF-8 JSON, not an object, an unknown
        command or field, a missing or malformed operator, a ``path`` without its text, or an
        operator field that differs from the key's.
    """
    if len(data) > MAX_REQUEST_BYTES:
        raise RequestError(f"request of {len(data)} bytes, above {MAX_REQUEST_BYTES}")
    try:
        body = json.loads(data.decode("utf-8"))
    except (UnicodeDecodeError, ValueError) as exc:
        raise RequestError(f"not UTF-8 JSON: {exc}") from exc
    if not isinstance(body, dict):
        raise RequestError("not a JSON object")
    unknown = sorted(set(body) - {"command", "operator", "path", "file"})
    if unknown:
        raise RequestError(f"unknown field {unknown[0]!r}")
    raw = body.get("command")
    names = ", ".join(c.value for c in CommandName)
    if not isinstance(raw, str) or raw not in set(CommandName):
        raise RequestError(f"command: {raw!r} is not one of {names}")
    name = CommandName(raw)
    operator = body.get("operator", key_operator_name)
    if not isinstance(operator, str) or not OPERATOR_RE.match(operator):
        raise RequestError(
            f"operator: {operator!r}: give 1-64 letters, digits, '_', '.', '@' or '-'"
        )
    if key_operator_name is not None and operator != key_operator_name:
        raise RequestError(
            f"operator: {operator!r} differs from {key_operator_name!r} named by the key"
        )
    text = body.get("path")
    file = body.get("file", "<path>")
    if not isinstance(file, str) or not _FILE_RE.match(file):
        raise RequestError("file: give the path file's name (1-200 printable characters)")
    if name == CommandName.PATH:
        if not isinstance(text, str) or not text.strip():
            raise RequestError("path: give the path file's text")
        return Command(name, operator, text, file)
    if text is not None:
        raise RequestError(f"path: only the path command takes one, not {name}")
    return Command(name, operator)


def request_body(
    name: str, operator: str, path_text: str | None = None, file: str | None = None
) -> dict[str, Any]:
    """A request's JSON object (the ground station's side of ``parse_request``)."""
    body: dict[str, Any] = {"command": name, "operator": operator}
    if path_text is not None:
        body["path"] = path_text
    if file is not None:
        body["file"] = file
    return body


def load_path_text(text: str, file: str) -> WaypointPath:
    """A TOML path file's ``text`` (named ``file`` in the messages) as a path.

    Raises
    ------
    PathFileError
        Bad TOML, or any rule of ``files.pathfile`` broken: the message names ``file`` and key.
    """
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise PathFileError(file, "", f"bad TOML: {exc}") from exc
    return parse_path(data, file)


def checked_path(
    text: str,
    file: str,
    safety: SafetyConfig,
    config_source: str,
    default_speed_m_s: float,
    params_for: Callable[[float], GuidanceParams],
    conductors: tuple[Obstacle, ...],
) -> tuple[WaypointPath, GuidanceParams]:
    """A new path's text checked as ``check`` and ``run`` check a path file, and the guidance
    parameters that fly it.

    The checks: the file's own rules (``load_path_text``), the heights (``check_heights``), the
    cruise speed (the path's, else ``default_speed_m_s``: ``check_speed``), the corner arcs and
    the join's merge (``check_accel``) and the clearance to ``conductors`` (the config's).

    Parameters
    ----------
    text, file:
        The path file's text and name.
    safety, config_source:
        The config's limits and the file they came from.
    default_speed_m_s:
        ``guidance.speed_m_s`` of the config, for a path without ``speed_m_s``.
    params_for:
        The guidance parameters the service flies a speed with (``service.planning``).
    conductors:
        The conductors the service keeps ``safety.min_clearance_m`` from.

    Raises
    ------
    ConfigError
        The first check the path fails; the message names the file (or the config) and key.
    """
    path = load_path_text(text, file)
    check_heights(path, file, safety, config_source)
    origin = flight_speed(None, path, file, default_speed_m_s, config_source)
    check_speed(origin, safety, config_source)
    params = params_for(origin.speed_m_s)
    check_accel(path, file, params, origin, safety, config_source)
    if conductors:
        d_m, name, where = path_clearance(path, conductors)
        if d_m < safety.min_clearance_m:
            at = ", ".join(f"{x:.2f}" for x in where)
            raise ConfigError(
                file,
                "waypoint",
                f"path {path.name} passes {d_m:.2f} m from conductor {name} at NED ({at}); "
                f"safety.min_clearance_m is {safety.min_clearance_m:g} m",
            )
    return path, params
