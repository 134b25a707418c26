"""The MAVLink links of the built-in SITL: one socket and one parser per peer, and the fan-out.

``--out udpout:HOST:PORT`` links are datagram sockets; ``--serve tcpin:HOST:PORT`` clients are
TCP streams (a slow one loses messages, the physics never waits). Each link parses its own
bytes; with a signing key it checks signatures as ArduCopter does (``first_channel``: SERIAL0,
which takes unsigned frames too).
"""

from __future__ import annotations

import socket
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

COMP_ID = 1
_M = mavlink2

#: What ArduCopter takes unsigned on every channel once it has a key: a radio's own reports.
_UNSIGNED_ACCEPTED = frozenset({_M.MAVLINK_MSG_ID_RADIO_STATUS, _M.MAVLINK_MSG_ID_RADIO})


class Link:
    """One MAVLink peer: a socket plus its own parser (streams of bytes are per peer).

    ``first_channel``: the link takes unsigned frames even with a key, as ArduCopter's SERIAL0.
    """

    def __init__(
        self,
        sock: socket.socket,
        addr: tuple[str, int] | None,
        sysid: int,
        first_channel: bool = False,
    ) -> None:
        self.sock = sock
        self.addr = addr
        self.first_channel = first_channel
        self.parser = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=COMP_ID)
        self.parser.robust_parsing = True
        self.alive = True

    def use_key(self, key: bytes | None) -> None:
        """Check incoming signatures with ``key`` (pymavlink's check); None: take anything.

        A frame that fails is parsed as bad data, never handled.
        """
        signing = mavlink2.MAVLinkSigning()
        if key is not None:
            signing.secret_key = key
            first = self.first_channel
            signing.allow_unsigned_callback = lambda _mav, msg_id: (
                first or msg_id in _UNSIGNED_ACCEPTED
            )
        self.parser.signing = signing

    def send(self, buf: bytes) -> None:
        try:
            if self.addr is not None:
                self.sock.sendto(buf, self.addr)
            else:
                self.sock.send(buf, socket.MSG_DONTWAIT)
        except (BlockingIOError, InterruptedError):
            pass  # a slow peer loses this message; the physics never waits
        except OSError:
            if self.addr is None:
                self.alive = False  # TCP peer gone; UDP errors (nobody listening) are normal

    def receive(self) -> list[Any]:
        try:
            data = self.sock.recv(65536)
        except (BlockingIOError, InterruptedError):
            return []
        except OSError:
            data = b""
            if self.addr is not None:
                return []
        if not data and self.addr is None:
            self.alive = False
            return []
        try:
            msgs = self.parser.parse_buffer(data)
        except Exception:  # corrupt input must never take the vehicle down
            return []
        return list(msgs or [])


def open_listener(address: tuple[str, int]) -> socket.socket:
    """The listening, non-blocking TCP socket of ``--serve`` (port 0: a free one); OSError
    when the address cannot be used."""
    ls = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    try:
        ls.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        ls.bind(address)
        ls.listen(8)
        ls.setblocking(False)
    except BaseException:
        ls.close()
        raise
    return ls


class FanOut:
    """File-like sink for the encoder: every packed message goes to every live link."""

    def __init__(self) -> None:
        self.links: list[Link] = []

    def write(self, buf: bytes) -> None:
        for link in self.links:
            link.send(bytes(buf))
