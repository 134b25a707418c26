"""The operator in the command key can be bound to an authenticated identity by a router's
access control: zenoh 1.x gives a queryable no identity of the querier, so this binding is what
the command's operator rests on (``mission.commands``).

A zenoh router on a free loopback port with user/password authentication (the same ACL
subjects take a TLS certificate's common names, ``cert_common_names``) and rules letting
``alice`` query only ``fplir/*/command/alice``; the vehicle's command queryable is declared on
the key our publisher declares (``CommandDesk.command_key + "/**"``), the queries on the key
``telemetry.commander`` sends. Every wait is bounded by the query's timeout.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import zenoh

from fplir_companion.telemetry.publisher import COMMAND, CommandDesk, key_expr
from tests.integration.zenoh_helpers import free_endpoint

pytestmark = [pytest.mark.integration, pytest.mark.timeout(30)]

_MESSAGES = [
    "put",
    "delete",
    "declare_subscriber",
    "declare_queryable",
    "reply",
    "query",
    "liveliness_token",
    "declare_liveliness_subscriber",
    "liveliness_query",
]
ACL = {
    "enabled": True,
    "default_permission": "deny",
    "rules": [
        {"id": "vehicle", "permission": "allow", "messages": _MESSAGES, "key_exprs": ["**"]},
        {
            "id": "replies",
            "permission": "allow",
            "flows": ["egress"],
            "messages": ["reply"],
            "key_exprs": ["fplir/**"],
        },
        {
            "id": "alice-commands",
            "permission": "allow",
            "flows": ["ingress"],
            "messages": ["query"],
            "key_exprs": ["fplir/*/command/alice"],
        },
    ],
    "subjects": [
        {"id": "vehicle", "usernames": ["veh"]},
        {"id": "alice", "usernames": ["alice"]},
        {"id": "bob", "usernames": ["bob"]},
    ],
    "policies": [
        {"rules": ["vehicle"], "subjects": ["vehicle"]},
        {"rules": ["alice-commands", "replies"], "subjects": ["alice"]},
        {"rules": ["replies"], "subjects": ["bob"]},
    ],
}


def config(mode: str, endpoint: str, user: str, users: Path, acl: bool = False) -> Any:
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    conf.insert_json5("scouting/multicast/enabled", "false")
    key = "listen/endpoints" if mode == "router" else "connect/endpoints"
    conf.insert_json5(key, json.dumps([endpoint]))
    auth = {"user": user, "password": f"pw-{user}", "dictionary_file": str(users)}
    conf.insert_json5("transport/auth/usrpwd", json.dumps(auth))
    if acl:
        conf.insert_json5("access_control", json.dumps(ACL))
    return conf


@pytest.fixture
def network(tmp_path: Path) -> Iterator[str]:
    """A router with the ACL and a vehicle ``v1`` answering every command it gets with ok."""
    users = tmp_path / "users.txt"
    users.write_text("".join(f"{u}:pw-{u}\n" for u in ("veh", "alice", "bob")))
    endpoint = free_endpoint()
    router = zenoh.open(config("router", endpoint, "veh", users, acl=True))
    vehicle = zenoh.open(config("client", endpoint, "veh", users))

    def answer(query: Any) -> None:
        with query:
            query.reply(str(query.key_expr), b'{"ok": true, "detail": "taken"}')

    vehicle.declare_queryable(CommandDesk("v1").command_key + "/**", answer)
    try:
        yield f"{endpoint}|{users}"
    finally:
        vehicle.close()
        router.close()


def replies(network: str, user: str, operator: str) -> list[bytes]:
    endpoint, users = network.split("|")
    session = zenoh.open(config("client", endpoint, user, Path(users)))
    try:
        key = f"{key_expr('v1', COMMAND)}/{operator}"
        return [r.ok.payload.to_bytes() for r in session.get(key, timeout=2.0) if r.ok]
    finally:
        session.close()


def test_alice_commands_as_alice_only(network: str) -> None:
    assert replies(network, "alice", "alice") == [b'{"ok": true, "detail": "taken"}']
    assert replies(network, "alice", "bob") == []
    assert replies(network, "alice", "*") == []


def test_bob_cannot_command_under_any_name(network: str) -> None:
    assert replies(network, "bob", "bob") == []
    assert replies(network, "bob", "alice") == []
