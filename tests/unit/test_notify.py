"""The systemd notify protocol against a real unix datagram socket standing in for systemd."""

from __future__ import annotations

import os
import socket
import uuid
from collections.abc import Iterator
from pathlib import Path

import pytest

from fplir_companion.cli.main import main
from fplir_companion.errors import ConfigError
from fplir_companion.service.notify import SystemdNotifier

pytestmark = pytest.mark.timeout(10)


@pytest.fixture
def manager(tmp_path: Path) -> Iterator[tuple[socket.socket, str]]:
    """A bound unix datagram socket, like the one systemd passes in NOTIFY_SOCKET."""
    path = tmp_path / "notify"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(str(path))
    sock.settimeout(2.0)  # every receive is bounded
    try:
        yield sock, str(path)
    finally:
        sock.close()


def _recv(sock: socket.socket) -> str:
    return sock.recv(4096).decode("utf-8")


def test_messages_reach_the_manager(manager: tuple[socket.socket, str]) -> None:
    sock, path = manager
    n = SystemdNotifier({"NOTIFY_SOCKET": path})
    assert n.enabled
    n.ready()
    n.status("phase cruise\nsegment 2")
    n.watchdog()
    n.stopping()
    got = [_recv(sock) for _ in range(4)]
    assert got == ["READY=1", "STATUS=phase cruise segment 2", "WATCHDOG=1", "STOPPING=1"]
    assert (n.sent, n.errors) == (4, 0)
    n.close()


def test_abstract_socket() -> None:
    name = f"fplir-notify-test-{uuid.uuid4().hex}"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(b"\0" + name.encode())
    sock.settimeout(2.0)
    try:
        n = SystemdNotifier({"NOTIFY_SOCKET": "@" + name})
        n.ready()
        assert _recv(sock) == "READY=1"
        assert n.sent == 1
        n.close()
    finally:
        sock.close()


def test_everything_is_a_no_op_without_notify_socket() -> None:
    n = SystemdNotifier({"WATCHDOG_USEC": "2000000"})
    assert not n.enabled
    assert n.watchdog_interval_s is None
    n.ready()
    n.status("x")
    n.watchdog()
    n.stopping()
    assert n.notify("READY=1") is False
    assert (n.sent, n.errors) == (0, 0)


def test_reads_os_environ_by_default(
    monkeypatch: pytest.MonkeyPatch, manager: tuple[socket.socket, str]
) -> None:
    sock, path = manager
    monkeypatch.setenv("NOTIFY_SOCKET", path)
    monkeypatch.setenv("WATCHDOG_USEC", "2000000")
    monkeypatch.delenv("WATCHDOG_PID", raising=False)
    n = SystemdNotifier.from_env()
    assert n.watchdog_interval_s == pytest.approx(2.0)
    n.watchdog()
    assert _recv(sock) == "WATCHDOG=1"
    n.close()


@pytest.mark.parametrize(
    ("env", "expected_s"),
    [
        ({"WATCHDOG_USEC": "2000000"}, 2.0),
        ({"WATCHDOG_USEC": "500000", "WATCHDOG_PID": str(os.getpid())}, 0.5),
        ({"WATCHDOG_USEC": "2000000", "WATCHDOG_PID": str(os.getpid() + 1)}, None),
        ({"WATCHDOG_USEC": "0"}, None),
        ({"WATCHDOG_USEC": "soon"}, None),
        ({}, None),
    ],
)
def test_watchdog_interval(env: dict[str, str], expected_s: float | None) -> None:
    n = SystemdNotifier({"NOTIFY_SOCKET": "/run/systemd/notify", **env})
    if expected_s is None:
        assert n.watchdog_interval_s is None
    else:
        assert n.watchdog_interval_s == pytest.approx(expected_s)


def test_send_errors_are_counted_not_raised(tmp_path: Path) -> None:
    n = SystemdNotifier({"NOTIFY_SOCKET": str(tmp_path / "nobody-listens")})
    n.ready()
    n.watchdog()
    assert (n.sent, n.errors) == (0, 2)
    n.close()


def test_manager_going_away_is_counted(manager: tuple[socket.socket, str]) -> None:
    sock, path = manager
    n = SystemdNotifier({"NOTIFY_SOCKET": path})
    n.ready()
    assert _recv(sock) == "READY=1"
    sock.close()
    os.unlink(path)
    n.watchdog()
    assert (n.sent, n.errors) == (1, 1)
    n.close()


def test_unusable_address_disables() -> None:
    n = SystemdNotifier({"NOTIFY_SOCKET": "vsock:2:1234"})
    assert not n.enabled
    n.ready()
    assert (n.sent, n.errors) == (0, 0)


def test_extend_timeout_reaches_the_manager(manager: tuple[socket.socket, str]) -> None:
    sock, path = manager
    n = SystemdNotifier({"NOTIFY_SOCKET": path})
    n.extend_timeout(5.0)
    assert _recv(sock) == "EXTEND_TIMEOUT_USEC=5000000"
    n.close()


def test_check_takes_a_socket_and_an_abstract_name(manager: tuple[socket.socket, str]) -> None:
    _sock, path = manager
    SystemdNotifier({"NOTIFY_SOCKET": path}).check()
    SystemdNotifier({"NOTIFY_SOCKET": "@fplir-nobody"}).check()
    SystemdNotifier({}).check()


@pytest.mark.parametrize("kind", ["regular file", "directory", "missing"])
def test_check_refuses_a_path_that_is_not_a_socket(tmp_path: Path, kind: str) -> None:
    path = tmp_path / "notify"
    if kind == "regular file":
        path.write_text("", encoding="utf-8")
    elif kind == "directory":
        path.mkdir()
    n = SystemdNotifier({"NOTIFY_SOCKET": str(path)})
    with pytest.raises(ConfigError, match="NOTIFY_SOCKET") as err:
        n.check()
    text = str(err.value)
    assert str(path) in text and "\n" not in text
    if kind != "missing":
        assert f"a {kind}" in text


def test_run_refuses_a_notify_socket_that_is_not_one_before_anything_else(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    not_a_socket = tmp_path / "notify"
    not_a_socket.write_text("", encoding="utf-8")
    monkeypatch.setenv("NOTIFY_SOCKET", str(not_a_socket))
    # The config does not exist either: the notify socket is refused first, nothing opened.
    for argv in (
        ["run", "--config", str(tmp_path / "none.toml")],
        ["run", "--config", str(tmp_path / "none.toml"), "--mission", "none.toml"],
    ):
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1
        assert err.startswith("fplir-companion: NOTIFY_SOCKET: ") and "a regular file" in err
