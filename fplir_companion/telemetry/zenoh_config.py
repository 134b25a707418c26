"""``[zenoh.tls]`` and the access-control file in zenoh's own config form.

Zenoh 1.x reads mutual TLS from ``transport/link/tls`` and access control from
``access_control`` (``rules``, ``subjects``, ``policies``). Both are built here from the
checked config, so that what the user writes stays small (one CA, one certificate, one key;
four actions) while zenoh gets every message type it filters on.

Access control is enforced by the session that holds it (the ground router, or a vehicle in
peer mode that the ground connects to) on the messages it exchanges with the sessions
connected to it, known by the common name of their certificate. What each action of the file
allows on its keys K, as zenoh's messages seen from that session:

==================== ========================================== ==============================
action               from the other session (ingress)           to the other session (egress)
==================== ========================================== ==============================
put                  put and liveliness_token on K              declare_subscriber on ``**``
declare_subscriber   declare_subscriber,                        put and liveliness_token on K
                     declare_liveliness_subscriber and
                     liveliness_query on K
query                query on K                                 reply on K
reply                declare_queryable and reply on K           query on ``**``
==================== ========================================== ==============================

The egress rules on ``**`` tell a publisher that someone subscribes (to ``fplir/*/state``,
which no narrower K would include: zenoh matches a declaration only within a rule's keys) and
hand a queryable the queries routed to it (only those its declared keys match reach it).
Everything else is denied.
"""

from __future__ import annotations

from typing import Any

from fplir_companion.files.aclfile import AccessControl
from fplir_companion.files.config import TlsConfig

#: Zenoh messages per action and flow: (ingress on K, egress on K, egress on ``**``).
_MESSAGES: dict[str, tuple[tuple[str, ...], tuple[str, ...], tuple[str, ...]]] = {
    "put": (("put", "liveliness_token"), (), ("declare_subscriber",)),
    "declare_subscriber": (
        ("declare_subscriber", "declare_liveliness_subscriber", "liveliness_query"),
        ("put", "liveliness_token"),
        (),
    ),
    "query": (("query",), ("reply",), ()),
    "reply": (("declare_queryable", "reply"), (), ("query",)),
}


def tls_json(tls: TlsConfig) -> dict[str, Any]:
    """Zenoh's ``transport/link/tls`` for ``tls``: the same certificate to listen and to
    connect, mutual TLS on (a peer without a certificate the CA signed is refused)."""
    ca, cert, key = (str(p) for p in (tls.ca, tls.certificate, tls.key))
    return {
        "root_ca_certificate": ca,
        "listen_certificate": cert,
        "listen_private_key": key,
        "connect_certificate": cert,
        "connect_private_key": key,
        "enable_mtls": True,
        "verify_name_on_connect": tls.verify_name_on_connect,
    }


def access_control_json(acl: AccessControl) -> dict[str, Any]:
    """Zenoh's ``access_control`` for ``acl``: default deny, one subject and one policy per
    ``[[allow]]`` table, its rules per action and flow (module docstring)."""
    rules: list[dict[str, Any]] = []
    subjects: list[dict[str, Any]] = []
    policies: list[dict[str, Any]] = []
    for i, allow in enumerate(acl.allow, start=1):
        subject = f"allow[{i}]"
        subjects.append({"id": subject, "cert_common_names": list(allow.common_names)})
        keys = list(allow.key_exprs)
        ingress = [m for a in allow.actions for m in _MESSAGES[a][0]]
        egress = [m for a in allow.actions for m in _MESSAGES[a][1]]
        anywhere = [m for a in allow.actions for m in _MESSAGES[a][2]]
        ids: list[str] = []
        for suffix, flow, messages, key_exprs in (
            ("ingress", "ingress", ingress, keys),
            ("egress", "egress", egress, keys),
            ("egress-any", "egress", anywhere, ["**"]),
        ):
            if not messages:
                continue
            rule_id = f"{subject}.{suffix}"
            ids.append(rule_id)
            rules.append(
                {
                    "id": rule_id,
                    "permission": "allow",
                    "flows": [flow],
                    "messages": list(dict.fromkeys(messages)),
                    "key_exprs": key_exprs,
                }
            )
        policies.append({"id": subject, "rules": ids, "subjects": [subject]})
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


def security_items(tls: TlsConfig | None, acl: AccessControl | None) -> list[tuple[str, str, Any]]:
    """``(key, zenoh path, value)`` to insert into a ``zenoh.Config`` for TLS and the ACL;
    with TLS, links of other protocols are refused too (``transport/link/protocols``)."""
    items: list[tuple[str, str, Any]] = []
    if tls is not None:
        items.append(("tls", "transport/link/tls", tls_json(tls)))
        items.append(("tls", "transport/link/protocols", ["tls", "quic"]))
    if acl is not None:
        items.append(("access_control", "access_control", access_control_json(acl)))
    return items
