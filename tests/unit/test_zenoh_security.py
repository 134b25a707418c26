"""Mutual TLS and access control of the zenoh sessions, without a network: the certificate
checks at load (``files.tlsfiles``), the access-control file (``files.aclfile``), their
translation into zenoh's config (``telemetry.zenoh_config``), the start-up line, the ground
tools' ``--tls-*`` options' one-line errors (``watch`` and ``command`` alike) and the
operator ``command`` names over TLS (the certificate's common name).

Certificates are made with the openssl command (``tests.certs``).
"""

from __future__ import annotations

import argparse
import json
import logging
import subprocess
from pathlib import Path

import pytest

from fplir_companion.cli.command import command_operator
from fplir_companion.cli.main import main as cli_main
from fplir_companion.cli.sessionargs import add_session_args, session_of
from fplir_companion.errors import ConfigError
from fplir_companion.files.aclfile import load_access_control
from fplir_companion.files.config import CompanionConfig, TlsConfig, ZenohConfig, load_config
from fplir_companion.files.tlsfiles import common_name
from fplir_companion.telemetry.ground import DEFAULT_ENDPOINT, DEFAULT_TLS_ENDPOINT
from fplir_companion.telemetry.publisher import open_telemetry, security_line, zenoh_config
from fplir_companion.telemetry.zenoh_config import access_control_json, tls_json
from tests.certs import Cert, make_ca, make_cert

ACL = """\
[[allow]]
common_names = ["fplir1", "fplir2"]
key_exprs = ["fplir/fplir1/**", "fplir/fplir2/**"]
actions = ["put", "reply"]

[[allow]]
common_names = ["ground"]
key_exprs = ["fplir/**"]
actions = ["declare_subscriber", "query"]
"""


@pytest.fixture(scope="module")
def certs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Cert]:
    ca = make_ca(tmp_path_factory.mktemp("pki"))
    return {"ca": ca, "fplir1": make_cert(ca, "fplir1"), "ground": make_cert(ca, "ground")}


def write_config(folder: Path, ca: Path, cert: Path, key: Path, extra: str = "") -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "companion.toml"
    path.write_text(
        f'[zenoh]\nlisten = ["tls/127.0.0.1:7447"]\n{extra}'
        f'[zenoh.tls]\nca = "{ca}"\ncertificate = "{cert}"\nkey = "{key}"\n'
    )
    return path


def load_error(path: Path) -> ConfigError:
    with pytest.raises(ConfigError) as info:
        load_config(path)
    return info.value


# --- the certificate files, checked at load ------------------------------------------------


def test_a_good_triple_and_acl_load(tmp_path: Path, certs: dict[str, Cert]) -> None:
    (tmp_path / "access.toml").write_text(ACL)
    v = certs["fplir1"]
    cfg = load_config(
        write_config(tmp_path, certs["ca"].cert, v.cert, v.key, 'access_control = "access.toml"\n')
    ).zenoh
    assert cfg.tls == TlsConfig(ca=certs["ca"].cert, certificate=v.cert, key=v.key)
    assert cfg.acl is not None and cfg.acl.common_names() == ("fplir1", "fplir2", "ground")


def test_a_key_readable_by_others_is_refused_naming_the_key(
    tmp_path: Path, certs: dict[str, Cert]
) -> None:
    v = certs["fplir1"]
    key = tmp_path / "open-key.pem"
    key.write_bytes(v.key.read_bytes())
    key.chmod(0o644)
    path = write_config(tmp_path, certs["ca"].cert, v.cert, key)
    err = load_error(path)
    assert (err.source, err.key) == (str(path), "zenoh.tls.key")
    assert "open to other users (mode 0644)" in err.reason and str(key) in err.reason


def test_a_certificate_that_is_not_the_keys_is_refused_naming_the_key(
    tmp_path: Path, certs: dict[str, Cert]
) -> None:
    path = write_config(tmp_path, certs["ca"].cert, certs["fplir1"].cert, certs["ground"].key)
    err = load_error(path)
    assert err.key == "zenoh.tls.key"
    assert err.reason == (
        f"{certs['ground'].key} is not the key of the certificate {certs['fplir1'].cert}"
    )
    assert "\n" not in str(err)


@pytest.mark.parametrize(
    ("which", "key", "reason"),
    [
        ("ca", "zenoh.tls.ca", "is not a PEM certificate"),
        ("certificate", "zenoh.tls.certificate", "is not a PEM certificate"),
        ("key", "zenoh.tls.key", "is not a PEM private key"),
    ],
)
def test_a_file_that_is_not_pem_is_named(
    tmp_path: Path, certs: dict[str, Cert], which: str, key: str, reason: str
) -> None:
    junk = tmp_path / "junk.pem"
    junk.write_text("not a certificate\n")
    junk.chmod(0o600)
    files = {"ca": certs["ca"].cert, "certificate": certs["fplir1"].cert}
    files["key"] = certs["fplir1"].key
    files[which] = junk
    err = load_error(write_config(tmp_path, files["ca"], files["certificate"], files["key"]))
    assert err.key == key and reason in err.reason


def test_an_unreadable_file_is_named(tmp_path: Path, certs: dict[str, Cert]) -> None:
    err = load_error(write_config(tmp_path, tmp_path, certs["fplir1"].cert, certs["fplir1"].key))
    assert err.key == "zenoh.tls.ca"


def test_with_tls_every_endpoint_must_be_encrypted(tmp_path: Path, certs: dict[str, Cert]) -> None:
    v = certs["fplir1"]
    err = load_error(
        write_config(tmp_path, certs["ca"].cert, v.cert, v.key, 'connect = ["tcp/10.0.0.1:7447"]\n')
    )
    assert err.key == "zenoh.connect[0]" and "not encrypted" in err.reason


def test_access_control_without_tls_is_refused(tmp_path: Path) -> None:
    (tmp_path / "access.toml").write_text(ACL)
    path = tmp_path / "companion.toml"
    path.write_text('[zenoh]\naccess_control = "access.toml"\n')
    err = load_error(path)
    assert err.key == "zenoh.access_control" and "needs [zenoh.tls]" in err.reason


# --- the access-control file ---------------------------------------------------------------


@pytest.mark.parametrize(
    ("text", "key"),
    [
        ("[[allow]\ncommon_names = [", ""),  # not TOML
        ("allow = []\n", "allow"),
        ("[[allow]]\ncommon_names = ['a']\nkey_exprs = ['fplir/**']\n", "allow[1].actions"),
        (
            "[[allow]]\ncommon_names = ['a']\nkey_exprs = ['fplir/**']\nactions = ['get']\n",
            "allow[1].actions[0]",
        ),
        (
            "[[allow]]\ncommon_names = []\nkey_exprs = ['fplir/**']\nactions = ['put']\n",
            "allow[1].common_names",
        ),
        (
            "[[allow]]\ncommon_names = ['a']\nkey_exprs = ['/fplir//x']\nactions = ['put']\n",
            "allow[1].key_exprs[0]",
        ),
        (
            "[[allow]]\ncommon_names = ['a']\nkey_exprs = ['f/**']\nactions = ['put', 'put']\n",
            "allow[1].actions",
        ),
        ("[[allow]]\ncommon_names = ['a']\nkeys = ['f/**']\nactions = ['put']\n", "allow[1].keys"),
        ("[[deny]]\nx = 1\n", "deny"),
    ],
)
def test_an_acl_mistake_is_one_line_naming_the_file(tmp_path: Path, text: str, key: str) -> None:
    path = tmp_path / "access.toml"
    path.write_text(text)
    with pytest.raises(ConfigError) as info:
        load_access_control(path)
    assert info.value.source == str(path)
    assert info.value.key == key, str(info.value)
    assert "\n" not in str(info.value)


def test_the_acl_becomes_zenohs_rules_subjects_and_policies(tmp_path: Path) -> None:
    path = tmp_path / "access.toml"
    path.write_text(ACL)
    out = access_control_json(load_access_control(path))
    assert out["enabled"] is True and out["default_permission"] == "deny"
    assert out["subjects"] == [
        {"id": "allow[1]", "cert_common_names": ["fplir1", "fplir2"]},
        {"id": "allow[2]", "cert_common_names": ["ground"]},
    ]
    rules = {r["id"]: r for r in out["rules"]}
    vehicle_keys = ["fplir/fplir1/**", "fplir/fplir2/**"]
    assert rules["allow[1].ingress"] == {
        "id": "allow[1].ingress",
        "permission": "allow",
        "flows": ["ingress"],
        "messages": ["put", "liveliness_token", "declare_queryable", "reply"],
        "key_exprs": vehicle_keys,
    }
    assert rules["allow[1].egress-any"]["messages"] == ["declare_subscriber", "query"]
    assert rules["allow[1].egress-any"]["key_exprs"] == ["**"]
    assert "allow[1].egress" not in rules  # a vehicle is sent nothing else
    assert rules["allow[2].ingress"]["messages"] == [
        "declare_subscriber",
        "declare_liveliness_subscriber",
        "liveliness_query",
        "query",
    ]
    assert rules["allow[2].egress"]["messages"] == ["put", "liveliness_token", "reply"]
    assert rules["allow[2].egress"]["key_exprs"] == ["fplir/**"]
    assert out["policies"] == [
        {
            "id": "allow[1]",
            "rules": ["allow[1].ingress", "allow[1].egress-any"],
            "subjects": ["allow[1]"],
        },
        {
            "id": "allow[2]",
            "rules": ["allow[2].ingress", "allow[2].egress"],
            "subjects": ["allow[2]"],
        },
    ]


def test_zenoh_takes_the_tls_and_acl_config(tmp_path: Path, certs: dict[str, Cert]) -> None:
    (tmp_path / "access.toml").write_text(ACL)
    v = certs["fplir1"]
    cfg = load_config(
        write_config(tmp_path, certs["ca"].cert, v.cert, v.key, 'access_control = "access.toml"\n')
    ).zenoh
    conf = zenoh_config(cfg)
    assert cfg.tls is not None and cfg.acl is not None
    given = json.loads(conf.get_json("transport/link/tls"))
    assert {k: given[k] for k in tls_json(cfg.tls)} == tls_json(cfg.tls)
    assert given["listen_certificate"] == given["connect_certificate"] == str(v.cert)
    assert json.loads(conf.get_json("transport/link/tls/enable_mtls")) is True
    assert json.loads(conf.get_json("transport/link/protocols")) == ["tls", "quic"]
    acl = json.loads(conf.get_json("access_control"))
    assert acl["default_permission"] == "deny" and len(acl["policies"]) == 2


# --- the start-up line -----------------------------------------------------------------------


def test_with_zenoh_disabled_nothing_is_said_about_encryption(
    caplog: pytest.LogCaptureFixture,
) -> None:
    # The line with zenoh on is tested where a session opens (tests/integration/test_zenoh_tls).
    caplog.set_level(logging.INFO, "fplir_companion.telemetry.publisher")
    tel = open_telemetry(ZenohConfig(enabled=False), "fplir1")  # nothing opened, nothing said
    tel.close()
    assert caplog.records == []
    assert security_line(CompanionConfig().zenoh).startswith("zenoh telemetry is unencrypted")


# --- the ground tools' --tls-* (watch, command: cli.sessionargs) ------------------------------

#: Each ground tool's arguments before the session's, as far as its checks need them.
TOOLS = {"watch": ["watch", "--once"], "command": ["command", "abort", "--vehicle", "fplir1"]}


def tool_error(capsys: pytest.CaptureFixture[str], tool: str, *argv: str) -> str:
    """The one line a ground tool prints for a mistake (asserted: exit 2, nothing else)."""
    rc = cli_main([*TOOLS[tool], *argv])
    out = capsys.readouterr()
    lines = out.err.strip().splitlines()
    assert (rc, out.out, len(lines)) == (2, "", 1), (rc, out)
    return lines[0]


def tls_args(ca: Path, cert: Path, key: Path) -> list[str]:
    return ["--tls-ca", str(ca), "--tls-cert", str(cert), "--tls-key", str(key)]


@pytest.mark.parametrize("tool", sorted(TOOLS))
@pytest.mark.parametrize(
    ("given", "missing"),
    [(("--tls-ca",), "--tls-cert"), (("--tls-ca", "--tls-cert"), "--tls-key"),
     (("--tls-key",), "--tls-ca")],
)  # fmt: skip
def test_a_ground_tool_needs_all_three_tls_options(
    capsys: pytest.CaptureFixture[str],
    certs: dict[str, Cert],
    tool: str,
    given: tuple[str, ...],
    missing: str,
) -> None:
    files = {"--tls-ca": certs["ca"].cert, "--tls-cert": certs["ground"].cert,
             "--tls-key": certs["ground"].key}  # fmt: skip
    argv = [a for option in given for a in (option, str(files[option]))]
    assert tool_error(capsys, tool, *argv) == (
        f"fplir-companion: {missing}: missing: give --tls-ca, --tls-cert and --tls-key"
    )


@pytest.mark.parametrize("tool", sorted(TOOLS))
def test_a_ground_tool_with_an_unreadable_file_names_the_tool_and_option(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], certs: dict[str, Cert], tool: str
) -> None:
    g = certs["ground"]
    absent = tmp_path / "absent.pem"
    line = tool_error(capsys, tool, *tls_args(absent, g.cert, g.key))
    assert line == (
        f"fplir-companion: {tool}: --tls-ca: cannot read {absent}: No such file or directory"
    )


@pytest.mark.parametrize("tool", sorted(TOOLS))
def test_a_ground_tool_refuses_a_key_other_users_may_read(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], certs: dict[str, Cert], tool: str
) -> None:
    g = certs["ground"]
    key = tmp_path / "ground-key.pem"
    key.write_bytes(g.key.read_bytes())
    key.chmod(0o644)
    line = tool_error(capsys, tool, *tls_args(certs["ca"].cert, g.cert, key))
    assert line == (
        f"fplir-companion: {tool}: --tls-key: {key} is open to other users (mode 0644): a "
        f"private key must not be; chmod o-rwx {key}"
    )


@pytest.mark.parametrize("tool", sorted(TOOLS))
def test_a_ground_tool_with_a_mismatched_key_is_one_line_exit_2(
    capsys: pytest.CaptureFixture[str], certs: dict[str, Cert], tool: str
) -> None:
    g = certs["ground"]
    line = tool_error(capsys, tool, *tls_args(certs["ca"].cert, g.cert, certs["fplir1"].key))
    assert line == (
        f"fplir-companion: {tool}: --tls-key: {certs['fplir1'].key} is not the key of the "
        f"certificate {g.cert}"
    )


@pytest.mark.parametrize("tool", sorted(TOOLS))
def test_a_ground_tool_with_a_certificate_refuses_an_unencrypted_endpoint(
    capsys: pytest.CaptureFixture[str], certs: dict[str, Cert], tool: str
) -> None:
    g = certs["ground"]
    line = tool_error(
        capsys, tool, "--connect", "tcp/127.0.0.1:7447", *tls_args(certs["ca"].cert, g.cert, g.key)
    )
    assert line == (
        "fplir-companion: --connect: 'tcp/127.0.0.1:7447' is not encrypted: with --tls-cert use "
        "tls/HOST:PORT"
    )


@pytest.mark.parametrize("tool", sorted(TOOLS))
def test_a_ground_tool_without_a_certificate_refuses_a_tls_endpoint(
    capsys: pytest.CaptureFixture[str], tool: str
) -> None:
    line = tool_error(capsys, tool, "--connect", "tls/127.0.0.1:7447")
    assert line == (
        "fplir-companion: --connect: 'tls/127.0.0.1:7447' is mutual TLS: give this station's "
        "--tls-ca, --tls-cert and --tls-key"
    )


def session_args(*argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    add_session_args(parser)
    return parser.parse_args(list(argv))


def test_the_default_endpoint_is_tls_with_a_certificate_and_tcp_without(
    certs: dict[str, Cert],
) -> None:
    g = certs["ground"]
    endpoints, tls = session_of(session_args(*tls_args(certs["ca"].cert, g.cert, g.key)), "watch")
    assert (endpoints, tls) == (
        [DEFAULT_TLS_ENDPOINT],
        TlsConfig(ca=certs["ca"].cert, certificate=g.cert, key=g.key),
    )
    assert session_of(session_args(), "watch") == ([DEFAULT_ENDPOINT], None)
    given = session_args("--connect", "tcp/10.0.0.1:7447", "--connect", "tcp/10.0.0.2:7447")
    assert session_of(given, "watch") == (["tcp/10.0.0.1:7447", "tcp/10.0.0.2:7447"], None)


# --- command's operator over TLS ---------------------------------------------------------------


def test_the_common_name_is_read_from_the_certificate(
    tmp_path: Path, certs: dict[str, Cert]
) -> None:
    assert common_name(certs["ground"].cert) == "ground"
    assert common_name(certs["ca"].cert) == "fplir-test-ca"
    # Among other attributes, and non-ASCII (UTF8String).
    other = self_signed(tmp_path, "/O=Réseau/CN=opérateur.1/OU=lines")
    assert common_name(other) == "opérateur.1"
    assert common_name(self_signed(tmp_path, "/O=fplir")) is None
    junk = tmp_path / "junk.pem"
    junk.write_text("-----BEGIN CERTIFICATE-----\nAAAA\n-----END CERTIFICATE-----\n")
    with pytest.raises(ValueError, match=r"not an X\.509 certificate"):
        common_name(junk)


def self_signed(folder: Path, subject: str) -> Path:
    """A self-signed certificate with ``subject`` (openssl's -subj form)."""
    out = folder / f"self-signed-{len(list(folder.glob('*.pem')))}.pem"
    subprocess.run(
        ["openssl", "req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:P-256",
         "-nodes", "-keyout", str(out.with_suffix(".key")), "-out", str(out), "-days", "1",
         "-utf8", "-subj", subject],
        check=True, capture_output=True, timeout=30.0,
    )  # fmt: skip
    return out


def test_the_operator_over_tls_is_the_certificates_common_name(certs: dict[str, Cert]) -> None:
    g = certs["ground"]
    tls = TlsConfig(ca=certs["ca"].cert, certificate=g.cert, key=g.key)
    assert command_operator(None, tls) == "ground"
    assert command_operator("alice", tls) == "alice"  # a station its rules let speak for others


def test_a_certificate_without_an_operator_name_needs_operator(tmp_path: Path) -> None:
    for subject, reason in (
        ("/O=fplir", "names no common name"),
        ("/CN=Ground Station", "common name 'Ground Station' of "),
    ):
        cert = self_signed(tmp_path, subject)
        tls = TlsConfig(ca=cert, certificate=cert, key=cert.with_suffix(".key"))
        with pytest.raises(ConfigError) as info:
            command_operator(None, tls)
        assert info.value.source == "--tls-cert"
        assert reason in info.value.reason and info.value.reason.endswith("give --operator NAME")


def test_the_shipped_access_control_file_parses() -> None:
    from fplir_companion.files.pathfile import config_dir

    acl = load_access_control(config_dir() / "access-control.toml")
    assert acl.common_names() == ("fplir1", "ground")
    assert access_control_json(acl)["default_permission"] == "deny"


def test_the_demo_line_says_mutual_tls_and_how_watch_connects() -> None:
    from dataclasses import replace

    from fplir_companion.cli.session import telemetry_line

    tls = TlsConfig(ca=Path("ca.pem"), certificate=Path("v.pem"), key=Path("v-key.pem"))
    cfg = replace(CompanionConfig(), zenoh=ZenohConfig(listen=("tls/localhost:17447",), tls=tls))
    line = telemetry_line(cfg, "c.toml")
    assert "listening on tls/localhost:17447, mutual TLS, keys fplir/fplir1/*" in line
    assert "watch --connect tls/localhost:17447 --tls-ca CA --tls-cert CERT --tls-key KEY" in line


def test_a_certificate_another_ca_signed_is_refused_naming_the_certificate(
    tmp_path: Path, certs: dict[str, Cert]
) -> None:
    stranger = make_cert(make_ca(tmp_path / "other", "other-ca"), "fplir1")
    path = write_config(tmp_path, certs["ca"].cert, stranger.cert, stranger.key)
    err = load_error(path)
    assert err.key == "zenoh.tls.certificate"
    assert err.reason == (
        f"{stranger.cert} is not accepted by the CA {certs['ca'].cert}: "
        "unable to get local issuer certificate"
    )
