"""The access-control file: who may do what on the zenoh network, by certificate common name.

A TOML file of ``[[allow]]`` tables; anything no table allows is denied::

    [[allow]]                          # the vehicle: its own telemetry, its queryables
    common_names = ["fplir1"]
    key_exprs = ["fplir/fplir1/**"]
    actions = ["put", "reply"]

    [[allow]]                          # the ground station: every vehicle, read only
    common_names = ["ground"]
    key_exprs = ["fplir/**"]
    actions = ["declare_subscriber", "query"]

``common_names`` are the CN of the certificates sessions connect with (mutual TLS: a session
without a certificate signed by the CA is not even connected). ``actions``:

``put``
    publish on the keys (and declare liveliness tokens there: ``fplir/<id>/alive``);
``declare_subscriber``
    subscribe to the keys (and watch liveliness tokens there);
``query``
    ask the queryables on the keys (``fplir/<id>/status``, ``fplir/<id>/command``);
``reply``
    serve queries on the keys (declare a queryable and answer).

Zenoh's own form of these rules (``access_control`` of its config) is built from this by
``telemetry.zenoh_config``.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Literal

from msgspec import Meta

from fplir_companion.errors import ConfigError
from fplir_companion.files.schema import Says, convert
from fplir_companion.files.tomlfile import read_toml

Action = Literal["put", "declare_subscriber", "query", "reply"]
ACTIONS: tuple[Action, ...] = ("put", "declare_subscriber", "query", "reply")

#: A key expression's chunks: no empty chunk, no leading or trailing '/'.
_KEY_EXPR_RE = re.compile(r"^[^/\s]+(/[^/\s]+)*$")

_Names = Annotated[
    tuple[Annotated[str, Meta(pattern=r"^\S+$")], ...],
    Meta(min_length=1),
    Says("must be a non-empty list of common names (strings without spaces)"),
]
_KeyExprs = Annotated[
    tuple[Annotated[str, Meta(pattern=_KEY_EXPR_RE.pattern)], ...],
    Meta(min_length=1),
    Says("must be a non-empty list of key expressions like fplir/fplir1/**"),
]
_Actions = Annotated[
    tuple[Action, ...],
    Meta(min_length=1),
    Says(f"must be a non-empty list of {', '.join(ACTIONS)}"),
]


@dataclass(frozen=True, slots=True, kw_only=True)
class Allow:
    """One ``[[allow]]`` table: these common names may do these actions on these keys."""

    actions: _Actions
    common_names: _Names
    key_exprs: _KeyExprs


@dataclass(frozen=True, slots=True, kw_only=True)
class _AclFile:
    allow: Annotated[
        tuple[Allow, ...],
        Says("must be an array of tables ([[allow]])", missing="missing: give [[allow]] tables"),
    ]


@dataclass(frozen=True, slots=True)
class AccessControl:
    """A parsed access-control file.

    Attributes
    ----------
    source:
        The file it came from.
    allow:
        Its ``[[allow]]`` tables in file order.
    """

    source: str
    allow: tuple[Allow, ...]

    def common_names(self) -> tuple[str, ...]:
        """Every common name the file lists, sorted."""
        return tuple(sorted({n for a in self.allow for n in a.common_names}))


def load_access_control(path: str | Path) -> AccessControl:
    """Read and validate an access-control file.

    Raises
    ------
    ConfigError
        Naming the file (and the key) for an unreadable file, bad TOML, an unknown key, an
        empty list, an unknown action or a malformed key expression.
    """
    src = str(path)
    doc = convert(read_toml(path), _AclFile, src)
    for i, a in enumerate(doc.allow, start=1):
        if len(set(a.actions)) != len(a.actions):
            raise ConfigError(src, f"allow[{i}].actions", "lists an action twice")
    if not doc.allow:
        raise ConfigError(src, "allow", "no [[allow]] table: nobody could do anything")
    return AccessControl(src, doc.allow)
