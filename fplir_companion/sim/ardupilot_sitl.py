"""``fplir-sitl --autopilot ardupilot``: the real ArduCopter SITL flying our physics.

ArduCopter (``--model JSON``) runs in a private loopback-only network namespace
(:mod:`fplir_companion.sim.netns`), :mod:`sitl.ardupilot_json` answers its servo packets there
(lock-stepped, on a thread: :class:`JsonBackendThread`), and its MAVLink endpoints are its own
serial ports, bridged to the addresses the flags give: SERIAL1 and SERIAL0 to the ``--out``
addresses, SERIAL2 to the ``--serve`` TCP clients (any number, whole MAVLink frames both ways:
``ardupilot_bridges.TcpServeBridge``). This lives here, above ``sitl``, because it starts the
firmware with :mod:`fplir_companion.sim.ardupilot_process`; ``sitl`` never imports this
package.
"""

from __future__ import annotations

import contextlib
import math
import os
import signal
import socket
import struct
import sys
import threading
from collections.abc import Callable
from pathlib import Path
from types import FrameType

import sitl
from fplir_companion.errors import ConfigError, LinkError
from fplir_companion.sim.ardupilot_binary import (
    ARDUCOPTER_BIN_ENV,
    ARDUPILOT_DEFAULTS_ENV,
    arducopter_from_env,
)
from fplir_companion.sim.ardupilot_bridges import SERVICE, ServiceLockstep, statustext_frames
from fplir_companion.sim.ardupilot_origin import set_ekf_origin
from fplir_companion.sim.ardupilot_params import ardupilot_run_params
from fplir_companion.sim.ardupilot_process import start_arducopter
from fplir_companion.sim.netns import LOOPBACK, can_use_netns, socket_in_netns
from sitl.ardupilot_json import JSON_PORT, JsonPhysics
from sitl.cli import ServerConfig
from sitl.links import open_listener
from sitl.server import freeze_startup_objects

#: Bound on ArduCopter's EKF origin being set after its first HEARTBEAT (s of wall time).
ORIGIN_TIMEOUT_S = 60.0
#: ArduCopter parameters of the FPLIR, loaded after the ArduPilot defaults.
FPLIR_PARM = Path(sitl.__file__).resolve().parent / "ardupilot" / "fplir-hexa.parm"


class _Interrupted(Exception):
    """SIGINT or SIGTERM while ArduCopter is starting."""


class JsonBackendThread:
    """The socket side of :class:`~sitl.ardupilot_json.JsonPhysics`, on its own thread.

    ArduCopter's JSON backend sends each servo packet to UDP 9002 and blocks until the reply:
    this thread answers every datagram at once (``recvfrom``, ``handle_datagram``, ``sendto``
    to the sender), so the pair runs in lock-step as fast as both can go. Warnings of the
    frame bookkeeping (lost frames, an ArduCopter restart) go to stderr, one line each;
    nothing else is printed or logged per frame.

    The socket is blocking with a kernel receive timeout (SO_RCVTIMEO, so that :meth:`close`
    is seen within it), not a Python one: with a Python timeout every ``recvfrom`` and
    ``sendto`` first polls the socket, two more system calls per frame, each letting another
    thread take the GIL while ArduCopter waits for the reply.
    """

    #: How often the thread looks at the stop flag while no frame comes.
    POLL_S = 0.2

    def __init__(self, physics: JsonPhysics, lockstep: ServiceLockstep | None = None) -> None:
        self.physics = physics
        #: Called once, on this thread, with a collision's STATUSTEXT lines (what was hit and
        #: how) when the physics reports one.
        self.on_collision: Callable[[list[str]], None] | None = None
        #: ``--lockstep``: each reply waits for the service's answer to the last position.
        self.lockstep = lockstep
        self.error: BaseException | None = None
        self._stop = threading.Event()
        self._sock: socket.socket | None = None
        self._thread: threading.Thread | None = None

    def start(self, sock: socket.socket) -> None:
        """Serve ArduCopter on ``sock`` (bound to its JSON port) until :meth:`close`."""
        sock.settimeout(None)
        usec = round(self.POLL_S * 1e6)
        sock.setsockopt(
            socket.SOL_SOCKET,
            socket.SO_RCVTIMEO,
            struct.pack("@ll", usec // 1000000, usec % 1000000),
        )
        self._sock = sock
        self._thread = threading.Thread(
            target=self._run, args=(sock,), name="json-physics", daemon=True
        )
        self._thread.start()

    def alive(self) -> bool:
        """Whether the thread is serving."""
        return self._thread is not None and self._thread.is_alive()

    def close(self, timeout_s: float = 2.0) -> None:
        """Stop the thread (bounded join) and close the socket; idempotent."""
        self._stop.set()
        if self._thread is not None and self._thread.is_alive():
            self._thread.join(timeout_s)
        if self._sock is not None:
            self._sock.close()

    def _run(self, sock: socket.socket) -> None:
        physics = self.physics
        # The per-frame path: bound methods looked up once.
        handle = physics.handle_datagram
        recvfrom = sock.recvfrom
        sendto = sock.sendto
        stopped = self._stop.is_set
        warnings = physics.warnings
        hold = None if self.lockstep is None else self.lockstep.hold
        try:
            while not stopped():
                try:
                    data, addr = recvfrom(512)
                except OSError:
                    continue  # the receive timeout, or ICMP from a reply to an ArduCopter gone
                reply = handle(data)
                if reply is not None:
                    if hold is not None:
                        hold()
                    try:  # noqa: SIM105 - no context manager per frame
                        sendto(reply, addr)
                    except OSError:
                        pass  # ArduCopter gone: it re-sends the frame when it is back
                if warnings:
                    for line in warnings:
                        print(f"fplir-sitl: warning: {line}", file=sys.stderr, flush=True)
                    warnings.clear()
                    if physics.collision and self.on_collision is not None:
                        c = physics.contact
                        self.on_collision([c.collision, c.collision_detail])
                        self.on_collision = None
        except BaseException as exc:  # reported by run_ardupilot
            self.error = exc


def run_ardupilot(config: ServerConfig) -> int:
    """``--autopilot ardupilot``: ArduCopter SITL flying our physics; returns the exit code.

    ArduCopter gets ``--defaults`` = ``--ardupilot-defaults`` or ARDUPILOT_DEFAULTS (or the
    ``params/`` beside the binary) followed by :data:`FPLIR_PARM`, ``--model JSON:127.0.0.1``,
    ``--speedup``, ``--home`` (heading 0, the robot's start yaw), SIM_RATE_HZ = ``--rate-hz``
    and MAV_SYSID = ``--sysid``; it runs in a private network namespace where the physics
    backend's socket is bound (UDP 9002). Its SERIAL1 is bridged to the first ``--out`` port on
    127.0.0.1, SERIAL0 to the second (a free port when only one is given), SERIAL2 to the TCP
    clients of ``--serve`` (its socket is bound first, in the root namespace). Start-up problems
    are one line on stderr and exit code 2, with nothing left running; SIGINT/SIGTERM stop
    ArduCopter, close the clients and delete the namespace (exit 0).
    """

    def fail(message: str) -> int:
        print(f"fplir-sitl: error: {message}", file=sys.stderr, flush=True)
        return 2

    env = dict(os.environ)
    if config.ardupilot_bin is not None:
        env[ARDUCOPTER_BIN_ENV] = config.ardupilot_bin
    if config.ardupilot_defaults is not None:
        env[ARDUPILOT_DEFAULTS_ENV] = config.ardupilot_defaults
    try:
        found = arducopter_from_env(env)
    except ConfigError as exc:
        if config.ardupilot_bin is not None and exc.source == ARDUCOPTER_BIN_ENV:
            return fail(f"--ardupilot-bin: {exc.reason}")
        if config.ardupilot_defaults is not None and exc.source == ARDUPILOT_DEFAULTS_ENV:
            return fail(f"--ardupilot-defaults: {exc.reason}")
        return fail(str(exc))
    if found is None:
        return fail(f"--autopilot ardupilot needs --ardupilot-bin or {ARDUCOPTER_BIN_ENV}")
    binary, defaults = found
    if not FPLIR_PARM.is_file():
        return fail(f"the FPLIR parameter file {FPLIR_PARM} is missing")
    if not can_use_netns():
        return fail("--autopilot ardupilot needs root and ip(8): ArduCopter runs in a netns")
    listener = None
    if config.serve is not None:
        try:
            listener = open_listener(config.serve)
        except OSError as exc:
            host, port = config.serve
            return fail(f"cannot open socket: --serve tcpin:{host}:{port}: {exc.strerror or exc}")

    physics = JsonPhysics(
        vehicle=config.sim.vehicle,
        wind=config.sim.wind,
        start_ned_m=config.sim.start_ned_m,
        start_yaw_rad=config.sim.start_yaw_rad,
        line=config.sim.line,
    )
    lockstep = ServiceLockstep() if config.lockstep else None
    backend = JsonBackendThread(physics, lockstep)
    stop = threading.Event()
    starting = True

    def on_signal(signum: int, frame: FrameType | None) -> None:
        # Interrupts the start once: a second signal must not cut short the clean-up the
        # first one began (stopping ArduCopter, deleting the namespace).
        nonlocal starting
        del signum, frame
        stop.set()
        if starting:
            starting = False
            raise _Interrupted

    def on_netns(netns: str | None) -> None:
        if netns is None:
            raise LinkError("ArduCopter is not in a private network namespace")
        backend.start(socket_in_netns(netns, JSON_PORT))

    ports = [port for _, port in config.outs]
    lat, lon, alt = config.home_lat_lon_alt
    heading_deg = math.degrees(config.sim.start_yaw_rad) % 360.0
    old_int = signal.signal(signal.SIGINT, on_signal)
    old_term = signal.signal(signal.SIGTERM, on_signal)
    proc = None
    try:
        try:
            proc = start_arducopter(
                binary=binary,
                defaults=[*defaults, FPLIR_PARM],
                speedup=config.speedup,
                home=(lat, lon, alt, heading_deg),
                model=f"JSON:{LOOPBACK}",
                extra_params=ardupilot_run_params(config.sim.rate_hz, config.sysid),
                service_port=ports[0],
                gcs_port=ports[1] if len(ports) > 1 else None,
                ready_timeout_s=60.0,
                on_netns=on_netns,
                sysid=config.sysid,
                serve=listener,
            )
            # Its local frame is the physics' (sim.ardupilot_origin), before the ready line.
            set_ekf_origin(proc.bridge, config.sysid, lat, lon, alt, ORIGIN_TIMEOUT_S)
        except _Interrupted:
            print("fplir-sitl stopped", flush=True)
            return 0
        except (ConfigError, LinkError, OSError) as exc:
            return fail(f"cannot start ArduCopter: {exc}")
        finally:
            starting = False
        proc.bridge.lockstep = lockstep
        bridge, sysid = proc.bridge, config.sysid

        def on_collision(texts: list[str]) -> None:
            # What the built-in SITL's autopilot says of a collision, said for ArduCopter (which
            # knows nothing of the line) on the service's link: a robot's companion learns it
            # the hard way, a simulated one from this.
            bridge.send_to_peer(SERVICE, statustext_frames(sysid, [t for t in texts if t]))

        backend.on_collision = on_collision
        outs = " ".join(f"udpout:{h}:{p}" for h, p in config.outs)
        serve = "none"
        if config.serve is not None and proc.serve_port is not None:
            serve = f"tcpin:{config.serve[0]}:{proc.serve_port}"
        freeze_startup_objects()
        print(
            f"fplir-sitl ready sysid={config.sysid} serve={serve} out={outs} "
            f"speedup={config.speedup:g} autopilot=ardupilot netns={proc.netns}",
            flush=True,
        )
        code = 0
        while not stop.wait(0.2):
            if proc.process.poll() is not None:
                print(
                    f"fplir-sitl: error: ArduCopter exited with code {proc.process.returncode}: "
                    f"{proc.last_output_line() or 'no output'}",
                    file=sys.stderr,
                    flush=True,
                )
                code = 1
                break
            if not backend.alive():
                print(
                    f"fplir-sitl: error: the physics backend failed: {backend.error!r}",
                    file=sys.stderr,
                    flush=True,
                )
                code = 1
                break
            if proc.serve is not None and proc.serve.error is not None:
                print(
                    f"fplir-sitl: error: the TCP server failed: {proc.serve.error!r}",
                    file=sys.stderr,
                    flush=True,
                )
                code = 1
                break
        return code
    finally:
        try:
            if proc is not None:
                with contextlib.suppress(LinkError):
                    proc.stop()
        finally:
            backend.close()
            signal.signal(signal.SIGINT, old_int)
            signal.signal(signal.SIGTERM, old_term)
        if proc is not None:
            held = ""
            if lockstep is not None:
                held = f" (lockstep: {lockstep.holds} holds, {lockstep.timeouts} timed out)"
            print(f"fplir-sitl stopped{held}", flush=True)
