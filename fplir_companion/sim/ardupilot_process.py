"""Start the real ArduCopter SITL firmware as a child process, reachable only over loopback.

::

    netns (private, only lo)                          root namespace
    arducopter --serial1 udpclient:127.0.0.1:14551 -> UdpBridge -> service udpin:127.0.0.1:<P>
               --serial0 udpclient:127.0.0.1:14550 -> UdpBridge -> ground station udpin:127.0.0.1:<Q>
               --serial2 udpclient:127.0.0.1:14552 -> TcpServeBridge -> TCP clients of HOST:<R>
                                                      (only with ``serve``)

The service is on SERIAL1, as a companion computer is on a telemetry port: SERIAL0 also carries
ArduCopter's console text (plain, non-MAVLink datagrams) around start-up. SERIAL2, when served,
goes to any number of TCP clients (``ardupilot_bridges.TcpServeBridge``: whole MAVLink frames
both ways, so the messages of several clients never interleave).

ArduCopter binds its own ports (SERIAL2's TCP server, RC input, ...) on all interfaces, so when
we are root it runs inside a private network namespace that has only a loopback interface: no
port it opens is reachable from outside, and several instances never collide (each runs with
``-I0``). A :class:`UdpBridge` thread owns one socket inside that namespace per serial port (the
address ArduCopter sends to) and one in the root namespace (a kernel-chosen port on 127.0.0.1)
that talks to the service or ground station; datagrams are forwarded unchanged both ways.

Without root (or without ``ip``) there is no namespace: ArduCopter runs directly, its serial
ports send to bridge sockets on free 127.0.0.1 ports, SERIAL2 becomes a UDP client too, and ``-I``
is chosen so that the ports it still binds on all interfaces (RC input on UDP 5501 + 10·I and the
TCP base ports 5760 + 10·I) were free; those are then reachable from outside for as long as it
runs.

ArduCopter writes ``eeprom.bin``, logs and ``terrain/`` into its working directory: each start
gets a fresh temporary one named after this process (``sitl_process.make_workdir``), removed
by :meth:`ArduCopterProcess.stop`; one left by a process killed with SIGKILL is removed by the
next start, or by ``SitlProcess.stop`` of the killed ``fplir-sitl``. Every wait is bounded, and
``stop`` leaves no process, namespace or directory behind, also after a start that failed half
way. The child gets SIGTERM when this process dies (``PR_SET_PDEATHSIG``; ``ip netns exec`` execs
the binary, so the hook reaches ArduCopter itself).
"""

from __future__ import annotations

import atexit
import contextlib
import os
import pathlib
import shutil
import socket
import subprocess
import time
import weakref
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from fplir_companion.errors import ConfigError, LinkError
from fplir_companion.sim.ardupilot_binary import (
    ARDUPILOT_DEFAULTS_ENV,
    check_binary,
    check_defaults,
)
from fplir_companion.sim.ardupilot_bridges import (
    GCS,
    SERVICE,
    TcpServeBridge,
    UdpBridge,
    close_quietly,
)
from fplir_companion.sim.ardupilot_params import parm_text, with_sysid
from fplir_companion.sim.netns import LOOPBACK, can_use_netns, create_netns, delete_netns
from fplir_companion.sim.sitl_process import (
    _pdeathsig_hook,
    free_udp_port,
    make_workdir,
    stop_process,
)

#: Where ArduCopter's SERIAL0 and SERIAL1 send, inside its namespace.
NETNS_SERIAL_PORTS = {SERVICE: 14551, GCS: 14550}
#: Where its SERIAL2 sends inside the namespace when it is served over TCP.
NETNS_SERVE_PORT = 14552
LOG_NAME = "arducopter.log"
EXTRA_PARM_NAME = "extra.parm"

_live: weakref.WeakSet[ArduCopterProcess] = weakref.WeakSet()


@dataclass(eq=False)
class ArduCopterProcess:
    """A running ArduCopter SITL and the bridge that carries its MAVLink.

    Attributes
    ----------
    process:
        The child (ArduCopter itself; ``ip netns exec`` execs it).
    netns:
        Its private network namespace, or None when it runs in the root namespace.
    workdir:
        Its working directory (``eeprom.bin``, logs, :data:`LOG_NAME` with its output).
    service_url:
        ``udpin:127.0.0.1:P``: where the service listens to talk to it (its SERIAL1).
    gcs_url:
        ``udpin:127.0.0.1:Q``: a second MAVLink endpoint, for a ground station or a test
        (its SERIAL0).
    bridge:
        The :class:`UdpBridge` between its serial ports and those two URLs (``cut``/``restore``).
    serve:
        The :class:`TcpServeBridge` of its SERIAL2 when it was started with ``serve``.
    """

    process: subprocess.Popen[bytes]
    netns: str | None
    workdir: pathlib.Path
    service_url: str
    gcs_url: str
    bridge: UdpBridge
    serve: TcpServeBridge | None = None
    _stopped: bool = field(default=False, init=False, repr=False)

    def __post_init__(self) -> None:
        _live.add(self)

    @property
    def service_port(self) -> int:
        """The service's ``udpin`` port on 127.0.0.1."""
        return self.bridge.peer_port(SERVICE)

    @property
    def gcs_port(self) -> int:
        """The ground station's ``udpin`` port on 127.0.0.1."""
        return self.bridge.peer_port(GCS)

    @property
    def serve_port(self) -> int | None:
        """The port TCP clients connect to (SERIAL2), or None when it is not served."""
        return None if self.serve is None else self.serve.address[1]

    @property
    def log_path(self) -> pathlib.Path:
        """ArduCopter's stdout and stderr (gone after :meth:`stop`)."""
        return self.workdir / LOG_NAME

    def last_output_line(self) -> str:
        """The last line ArduCopter printed so far ("" when none, or once stopped)."""
        return _last_line(self.log_path)

    def stop(self, timeout_s: float = 5.0) -> int | None:
        """End ArduCopter and clean up everything; its exit code. Idempotent.

        SIGTERM, a bounded wait, SIGKILL as a last resort; then the bridges are closed (the TCP
        clients with them), the namespace deleted (anything left in it killed first) and the
        working directory removed. Each step runs even when an earlier one fails.
        """
        if self._stopped:
            return self.process.returncode
        self._stopped = True
        _live.discard(self)
        try:
            return stop_process(self.process, timeout_s)
        finally:
            try:
                try:
                    if self.serve is not None:
                        self.serve.close()
                finally:
                    self.bridge.close()
            finally:
                if self.netns is not None:
                    delete_netns(self.netns)
                shutil.rmtree(self.workdir, ignore_errors=True)

    def __enter__(self) -> ArduCopterProcess:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


def stop_all(timeout_s: float = 5.0) -> None:
    """Stop every ArduCopter this process started and has not stopped (also run at exit)."""
    for ac in list(_live):
        with contextlib.suppress(Exception):
            ac.stop(timeout_s)


atexit.register(stop_all)


@contextlib.contextmanager
def arducopter(**kwargs: Any) -> Iterator[ArduCopterProcess]:
    """:func:`start_arducopter` as a context manager that always stops it."""
    ac = start_arducopter(**kwargs)
    try:
        yield ac
    finally:
        ac.stop()


def _fmt(x: float) -> str:
    return repr(float(x))


def start_arducopter(
    *,
    binary: pathlib.Path,
    defaults: Sequence[pathlib.Path],
    speedup: float = 10.0,
    home: tuple[float, float, float, float] = (-35.363261, 149.165230, 584.0, 353.0),
    model: str = "hexa",
    extra_params: Mapping[str, float] | None = None,
    service_port: int | None = None,
    gcs_port: int | None = None,
    ready_timeout_s: float = 30.0,
    on_netns: Callable[[str | None], object] | None = None,
    sysid: int = 1,
    serve: socket.socket | None = None,
) -> ArduCopterProcess:
    """Start ArduCopter SITL, bridged to loopback, and wait (bounded) for its first HEARTBEAT.

    As root (with ``ip``), it runs in a new private network namespace with only ``lo``, as
    ``-I0`` with SERIAL0/SERIAL1 (and SERIAL2 when served) sending to 127.0.0.1:14550/14551
    (/14552) inside it; otherwise directly,
    with a free ``-I`` and its serial ports sending to free 127.0.0.1 ports (see the module doc:
    then some of its own ports are bound on all interfaces).

    Parameters
    ----------
    binary:
        The ArduCopter SITL executable.
    defaults:
        ``.parm`` files for ``--defaults``, in order (later ones win).
    speedup:
        ``--speedup``: simulated seconds per real second (lock-stepped).
    home:
        ``--home``: latitude (deg), longitude (deg), altitude (m AMSL), heading (deg).
    model:
        ``--model``, e.g. ``"hexa"`` or ``"JSON:127.0.0.1"``.
    extra_params:
        Parameters (e.g. ``SIM_WIND_SPD``, ``GUID_TIMEOUT``, ``WPNAV_SPEED``) written to a
        ``.parm`` file in the working directory, loaded after ``defaults``.
    service_port, gcs_port:
        The root-namespace ports on 127.0.0.1 where the service and the ground station listen
        (``udpin``); free ports when None.
    ready_timeout_s:
        Bound on the wait for the first HEARTBEAT (``sysid``, compid 1) through the bridge.
    on_netns:
        Called with ArduCopter's namespace (None: it runs in the root namespace) once that
        exists and before ArduCopter starts, e.g. to bind an external physics backend's socket
        there (``model="JSON:127.0.0.1"``), which must answer while this waits for the
        HEARTBEAT. An exception from it aborts the start, leaving nothing behind.
    sysid:
        The MAVLink system id ArduCopter runs as: MAV_SYSID, added to ``extra_params``
        unless they already set it (to the same value), and the HEARTBEAT the start waits for.
    serve:
        A listening TCP socket (root namespace) whose clients, any number, get SERIAL2
        (:class:`TcpServeBridge`, the returned process's ``serve``). Owned from the call on:
        closed by :meth:`ArduCopterProcess.stop`, or before this raises.

    Returns
    -------
    ArduCopterProcess
        Running, its first HEARTBEAT forwarded to ``service_port``; stop it (or use ``with``).

    Raises
    ------
    ConfigError
        The binary cannot run, a defaults file is missing, an extra parameter is bad, or
        ``sysid`` is not 1-255 or disagrees with ``extra_params``' MAV_SYSID (before
        anything is started).
    LinkError
        It exited or sent no HEARTBEAT within ``ready_timeout_s`` (its last output line is in
        the message), or the namespace or bridge could not be set up; nothing is left behind.
    """
    try:
        binary = check_binary(binary)
        parms = check_defaults(defaults, ARDUPILOT_DEFAULTS_ENV)
        extra_text = parm_text(with_sysid(extra_params or {}, sysid))
        svc_port = service_port if service_port is not None else free_udp_port()
        gcs = gcs_port if gcs_port is not None else free_udp_port()
        if gcs == svc_port:
            raise ConfigError("gcs_port", "", f"must differ from service_port ({svc_port})")
    except BaseException:
        if serve is not None:
            serve.close()
        raise
    with contextlib.ExitStack() as cleanup:
        if serve is not None:
            cleanup.callback(serve.close)
        workdir = make_workdir()
        cleanup.callback(shutil.rmtree, workdir, ignore_errors=True)
        if extra_text:
            extra = workdir / EXTRA_PARM_NAME
            extra.write_text(extra_text, encoding="ascii")
            parms.append(extra)
        netns: str | None = None
        if can_use_netns():
            netns = create_netns()
            cleanup.callback(delete_netns, netns)
            routes = {
                SERVICE: (NETNS_SERIAL_PORTS[SERVICE], svc_port),
                GCS: (NETNS_SERIAL_PORTS[GCS], gcs),
            }
        else:
            routes = {SERVICE: (0, svc_port), GCS: (0, gcs)}
        bridge = UdpBridge(routes, netns, sysid=sysid)
        cleanup.callback(close_quietly, bridge)
        bridge.start()
        served: TcpServeBridge | None = None
        if serve is not None:
            served = TcpServeBridge(serve, NETNS_SERVE_PORT if netns is not None else 0, netns)
            cleanup.callback(close_quietly, served)
            served.start()
        if on_netns is not None:
            on_netns(netns)
        cmd = [
            str(binary),
            "--model",
            model,
            "--speedup",
            f"{speedup:g}",
            "-I" + ("0" if netns is not None else str(_free_instance())),
            "-w",
            "--home",
            ",".join(_fmt(x) for x in home),
            "--defaults",
            ",".join(str(p) for p in parms),
            "--serial0",
            f"udpclient:{LOOPBACK}:{bridge.inner_port(GCS)}",
            "--serial1",
            f"udpclient:{LOOPBACK}:{bridge.inner_port(SERVICE)}",
        ]
        if served is not None:
            cmd += ["--serial2", f"udpclient:{LOOPBACK}:{served.inner_port}"]
        elif netns is None:
            # No namespace: keep SERIAL2 off a TCP server on all interfaces.
            cmd += ["--serial2", f"udpclient:{LOOPBACK}:{free_udp_port()}"]
        cmd.append(f"--sim-address={LOOPBACK}")
        if netns is not None:
            cmd = ["ip", "netns", "exec", netns, *cmd]
        log_path = workdir / LOG_NAME
        # Output to a file, not a pipe: a chatty child must never block on a full pipe.
        with log_path.open("wb") as log:
            proc = subprocess.Popen(
                cmd,
                cwd=workdir,
                stdin=subprocess.DEVNULL,
                stdout=log,
                stderr=subprocess.STDOUT,
                preexec_fn=_pdeathsig_hook(),
            )
        # Registered last, so it runs first: the process ends before its namespace goes.
        cleanup.callback(stop_process, proc, 5.0)
        deadline = time.monotonic() + ready_timeout_s
        why = f"no HEARTBEAT within {ready_timeout_s:g} s"
        while True:
            if bridge.wait_heartbeat(SERVICE, 0.05):
                cleanup.pop_all()
                return ArduCopterProcess(
                    proc,
                    netns,
                    workdir,
                    f"udpin:{LOOPBACK}:{svc_port}",
                    f"udpin:{LOOPBACK}:{gcs}",
                    bridge,
                    served,
                )
            if proc.poll() is not None:
                why = f"it exited with code {proc.returncode}"
                break
            if bridge.error is not None:
                why = f"the bridge failed: {bridge.error!r}"
                break
            if served is not None and served.error is not None:
                why = f"the TCP serve bridge failed: {served.error!r}"
                break
            if time.monotonic() >= deadline:
                break
        stop_process(proc, 5.0)
        last = _last_line(log_path)
        raise LinkError(f"ArduCopter SITL did not start ({why}): {last or 'no output'}")
    raise AssertionError("unreachable")  # pragma: no cover - the with block returns or raises


def _last_line(path: pathlib.Path) -> str:
    """The last non-empty line of a log file ("" when there is none)."""
    try:
        with path.open("rb") as f:
            f.seek(0, os.SEEK_END)
            f.seek(max(0, f.tell() - 4096))
            tail = f.read().decode("utf-8", "replace")
    except OSError:
        return ""
    lines = [ln.strip() for ln in tail.splitlines() if ln.strip()]
    return lines[-1] if lines else ""


def _ports_free(ports: Sequence[tuple[int, int]]) -> bool:
    """Whether every ``(socket type, port)`` can be bound on all interfaces right now."""
    for kind, port in ports:
        with socket.socket(socket.AF_INET, kind) as s:
            try:
                s.bind(("", port))
            except OSError:
                return False
    return True


def _free_instance() -> int:
    """An ``-I`` whose ports ArduCopter binds on all interfaces were free a moment ago."""
    start = os.getpid() % 50
    for k in range(200):
        i = 1 + (start + k) % 200
        tcp = [(socket.SOCK_STREAM, 5760 + 10 * i + j) for j in range(4)]
        if _ports_free([(socket.SOCK_DGRAM, 5501 + 10 * i), *tcp]):
            return i
    raise LinkError("no free ArduCopter instance (-I 1..200): their ports are all taken")
