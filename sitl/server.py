"""``fplir-sitl``: the MAVLink 2 endpoint of the simulator, speaking like ArduCopter.

One process, one thread: the physics advances in whole fixed steps locked to the wall clock
times ``--speedup``; between batches of steps the sockets are polled with ``select``. The
physics never waits on I/O (sends are non-blocking; a slow TCP client loses messages, not the
vehicle). Commands act at the next physics step. All MAVLink time fields are simulated time.

Transports: ``--out udpout:HOST:PORT`` (repeatable; datagrams go to that address and replies
from it are read) and ``--serve tcpin:HOST:PORT`` (any number of TCP clients). Every link gets
every stream and every reply.

The command line is :mod:`sitl.cli`, the links :mod:`sitl.links`, the telemetry
:mod:`sitl.streams`, what incoming messages do :mod:`sitl.commands`; this module owns the
sockets and the loop. ``--autopilot ardupilot`` (the real ArduCopter SITL flying the same
physics) is run from above, by ``fplir_companion.sim.ardupilot_sitl``.

``--signing-key FILE`` (built-in autopilot) signs and checks like ArduCopter with a key in its
storage: every frame sent is signed; the ``--serve`` TCP clients are its first channel
(SERIAL0), which takes unsigned frames too; on the ``--out`` links only frames signed with the
key (and RADIO_STATUS, a radio's own) are read. SETUP_SIGNING changes the key (or, all zeros,
turns signing off), except while armed, as ArduCopter does; it starts without a key unless
``--signing-key`` gives one.
"""

from __future__ import annotations

import gc
import math
import os
import select
import signal
import socket
import sys
import time
from types import FrameType
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from fplir_companion.mavlink.signing import Signer
from sitl.cli import ServerConfig, UsageError, parse_args
from sitl.commands import SETPOINT_TYPES, Commands
from sitl.links import COMP_ID, FanOut, Link, open_listener
from sitl.sim import Simulation
from sitl.streams import Streams

#: The module that runs ``fplir-sitl`` for every autopilot (``--autopilot ardupilot`` too).
FPLIR_SITL_MAIN = "fplir_companion.sim.sitl_main"
#: How long ``--lockstep`` holds the physics for a companion's setpoint (s of wall time): far
#: above a companion's answer on a loaded host (milliseconds), short enough that one that has
#: stopped streaming is flown on at about its pace.
LOCKSTEP_WAIT_S = 0.25


class SitlServer:
    """The simulation plus its MAVLink endpoint."""

    def __init__(self, config: ServerConfig) -> None:
        self.config = config
        self.sim = Simulation(config.sim)
        self.sysid = config.sysid
        self.fanout = FanOut()
        self.mav = mavlink2.MAVLink(self.fanout, srcSystem=self.sysid, srcComponent=COMP_ID)
        self.signing_key: bytes | None = None
        self.stop_requested = False
        self._udp: list[Link] = []
        self._listen: socket.socket | None = None
        self.tcp_port: int | None = None
        #: ``--lockstep``: a position went out and its setpoint has not come back (since when,
        #: monotonic s; None once the pace has started again).
        self._awaiting = False
        self._awaiting_since: float | None = None
        #: ``--lockstep``: a wait timed out, so no position waits again until the companion's
        #: next setpoint (a companion busy with something else, an acknowledgement it waits
        #: for, is not held one ``LOCKSTEP_WAIT_S`` per position until GUID_TIMEOUT).
        self._given_up = False
        #: ``--lockstep``: positions held, and holds that timed out (printed at the stop).
        self.holds = 0
        self.hold_timeouts = 0
        self.streams = Streams(self.sim, self.mav, self.sysid, config.home_lat_lon_alt)
        self.commands = Commands(self.sim, self.mav, self.sysid, self.streams, self.use_signing_key)

    # -------------------------------------------------------------- sockets

    def open(self) -> None:
        """Create the sockets; raises OSError when an address cannot be used."""
        for host, port in self.config.outs:
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.setblocking(False)
            s.bind(("127.0.0.1" if host.startswith("127.") else "0.0.0.0", 0))
            link = Link(s, (host, port), self.sysid)
            self._udp.append(link)
            self.fanout.links.append(link)
        if self.config.serve is not None:
            self._listen = open_listener(self.config.serve)
            self.tcp_port = self._listen.getsockname()[1]
        self.use_signing_key(self.config.signing_key)

    def use_signing_key(self, key: bytes | None) -> None:
        """Sign with ``key`` and check with it on every link (None: neither)."""
        self.signing_key = key
        if key is None:
            self.mav.signing = mavlink2.MAVLinkSigning()
        else:
            Signer(key).install(self.mav)  # timestamps that follow the wall clock
        for link in self.fanout.links:
            link.use_key(key)

    def close(self) -> None:
        """Close every socket."""
        for link in self.fanout.links:
            link.sock.close()
        self.fanout.links.clear()
        if self._listen is not None:
            self._listen.close()
            self._listen = None

    # -------------------------------------------------------------- main loop

    def run(self, max_wall_s: float = math.inf) -> None:
        """Run until ``stop_requested`` (signal) or ``max_wall_s`` of wall time.

        The physics keeps pace with the wall clock times ``speedup``. With ``lockstep``, while
        a companion streams setpoints (``Autopilot.streamed``), each LOCAL_POSITION_NED sent
        holds the physics until a setpoint (SET_POSITION_TARGET_LOCAL_NED or SET_ATTITUDE_TARGET) arrives (or
        ``LOCKSTEP_WAIT_S`` of wall time passes: a companion that stopped answering is then
        flown as without lockstep until its next setpoint), and the pace starts again from there, never catching up
        in a burst: the companion's answer is in the same simulated instant however long the
        host took to schedule it, so a flight is the same on a loaded host as on an idle one.
        """
        sim = self.sim
        streams = self.streams
        rate = 1.0 / sim.dt_s
        speedup = self.config.speedup
        lockstep = self.config.lockstep
        start = time.monotonic()
        t0 = start
        # Bounded batches keep commands flowing even when the physics has to catch up.
        max_batch = max(1, round(0.02 * rate))
        while not self.stop_requested:
            now = time.monotonic()
            if now - start > max_wall_s:
                break
            if self._awaiting_since is not None:
                if self._awaiting and now - self._awaiting_since < LOCKSTEP_WAIT_S:
                    self._poll(LOCKSTEP_WAIT_S - (now - self._awaiting_since))
                    continue
                # Answered (or given up on): the pace goes on from this simulated instant.
                self._given_up = self._awaiting
                self.hold_timeouts += self._awaiting
                self._awaiting, self._awaiting_since = False, None
                t0 = time.monotonic() - sim.steps / (rate * speedup)
            target = math.floor((time.monotonic() - t0) * speedup * rate)
            n = 0
            while sim.steps < target and n < max_batch:
                sim.step()
                n += 1
                due = sim.time_s >= streams.next_any_s
                # Sent first, always: the lockstep only decides whether to wait after it.
                if (
                    due
                    and streams.send_due()
                    and lockstep
                    and not self._given_up
                    and sim.autopilot.streamed(sim.time_s)
                ):
                    self._awaiting, self._awaiting_since = True, time.monotonic()
                    self.holds += 1
                    break
            streams.flush_statustexts()
            if self._awaiting_since is not None:
                continue
            wait = (sim.steps + 1) / (rate * speedup) - (time.monotonic() - t0)
            self._poll(min(max(wait, 0.0), 0.05) if sim.steps >= target else 0.0)

    def _poll(self, timeout_s: float) -> None:
        socks: list[Any] = [link.sock for link in self.fanout.links]
        if self._listen is not None:
            socks.append(self._listen)
        try:
            ready, _, _ = select.select(socks, [], [], timeout_s)
        except (InterruptedError, ValueError):
            return
        for sock in ready:
            if sock is self._listen:
                self._accept()
                continue
            for link in self.fanout.links:
                if link.sock is sock:
                    for msg in link.receive():
                        self.commands.handle(msg)
                        if msg.get_type() in SETPOINT_TYPES:
                            self._awaiting = self._given_up = False
        dead = [link for link in self.fanout.links if not link.alive]
        for link in dead:
            link.sock.close()
            self.fanout.links.remove(link)

    def _accept(self) -> None:
        assert self._listen is not None
        try:
            conn, _ = self._listen.accept()
        except OSError:
            return
        conn.setblocking(False)
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        link = Link(conn, None, self.sysid, first_channel=True)
        link.use_key(self.signing_key)
        self.fanout.links.append(link)
        # A new client learns the vehicle at once rather than at the next 1 Hz heartbeat.
        self.streams.send_heartbeat()


def freeze_startup_objects() -> None:
    """Collect once and freeze what is alive (``gc.freeze``) before simulating: later full
    collections walk only what the simulation allocates, a pause of a millisecond or so instead
    of one that stalls the simulated vehicle and then makes it catch up in a burst."""
    gc.collect()
    gc.freeze()


def main(argv: list[str] | None = None) -> int:
    """``fplir-sitl`` with the built-in autopilot; returns the exit code.

    ``--autopilot ardupilot`` is run by ``fplir_companion.sim.sitl_main`` (the entry point of
    ``fplir-sitl``): this process is replaced by ``python -m fplir_companion.sim.sitl_main``
    with the same arguments (``exec``: the same pid, output and exit code), so that ``python -m
    sitl.server`` and scripts installed for ``sitl.server:main`` keep working, while nothing
    in ``sitl`` imports the package above it.
    """
    try:
        config = parse_args(argv)
    except UsageError as exc:
        print(f"fplir-sitl: error: {exc}", file=sys.stderr)
        return 2
    if config.autopilot == "ardupilot":
        args = sys.argv[1:] if argv is None else argv
        sys.stdout.flush()
        sys.stderr.flush()
        os.execv(sys.executable, [sys.executable, "-m", FPLIR_SITL_MAIN, *args])
    return run_builtin(config)


def run_builtin(config: ServerConfig) -> int:
    """The built-in autopilot serving ``config`` until SIGINT or SIGTERM; the exit code
    (2, one line on stderr, when a socket cannot be opened)."""
    server = SitlServer(config)
    try:
        server.open()
    except OSError as exc:
        server.close()
        print(f"fplir-sitl: error: cannot open socket: {exc.strerror or exc}", file=sys.stderr)
        return 2

    def _stop(signum: int, frame: FrameType | None) -> None:
        del signum, frame
        server.stop_requested = True

    signal.signal(signal.SIGINT, _stop)
    signal.signal(signal.SIGTERM, _stop)
    outs = " ".join(f"udpout:{h}:{p}" for h, p in config.outs)
    serve = f"tcpin:127.0.0.1:{server.tcp_port}" if server.tcp_port is not None else "none"
    if config.serve is not None:
        serve = f"tcpin:{config.serve[0]}:{server.tcp_port}"
    freeze_startup_objects()
    print(
        f"fplir-sitl ready sysid={config.sysid} serve={serve} out={outs} "
        f"speedup={config.speedup:g}",
        flush=True,
    )
    try:
        server.run()
    finally:
        server.close()
    held = ""
    if config.lockstep:
        held = f" (lockstep: {server.holds} holds, {server.hold_timeouts} timed out)"
    print(f"fplir-sitl stopped{held}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
