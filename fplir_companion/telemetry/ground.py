"""The ground station: every vehicle's telemetry live (``watch``) and figures of a recording (``plot``).

``watch`` subscribes to ``fplir/*/state``, ``fplir/*/guidance``, ``fplir/*/events`` and the
liveliness tokens ``fplir/*/alive`` (a vehicle appears when its token does and is marked gone
when it is withdrawn), keeps one row per vehicle and redraws a plain-ANSI table. A
``Listener`` (the Foxglove bridge) is handed every sample too, in the zenoh thread: it must
not wait. ``GroundStation.query_plan`` fetches a vehicle's ``fplir/<id>/plan``. ``--record``
writes every sample as a JSON line ``{"t_rx_s", "key", "payload"}`` (liveliness changes as
``{"alive": true|false}`` on the ``alive`` key); ``plot`` turns such a file into PNG figures.

A ground station is often started before the vehicles and their router: ``open_station``
retries the connection while nothing listens at the endpoint (``NothingListening``), so that
``watch`` waits for the first vehicle instead of failing.

Segments are numbered from 1 wherever they are shown or published: segment k is the leg from
waypoint k to waypoint k + 1 (the path's first segment is 1). Waypoints in event texts are
numbered from 1 too. Inside the service, guidance and the mission logic count from 0.

Payload fields (JSON objects, UTF-8; every one has ``t_s`` and ``vehicle_id``; NED metres,
seconds, radians; non-finite numbers are sent as ``null``):

``fplir/<id>/state``
    ``t_s``, ``pos_ned_m`` [n, e, d], ``vel_ned_m_s`` [n, e, d], ``attitude_rad``
    [roll, pitch, yaw], ``mode`` (str), ``armed`` (bool), ``phase`` (str).
``fplir/<id>/guidance``
    ``t_s``, ``segment`` (int, from 1: segment k joins waypoints k and k + 1; while joining,
    the segment being joined), ``proj_ned_m`` (P', the projection on the segment),
    ``los_ned_m`` (P_LOS), ``d_e_m`` (cross-track), ``h_e_m`` (vertical), ``psi_e_rad``,
    ``gamma_e_rad``, ``acceptance_radius_m``, ``dist_to_wp_m``, ``vel_sp_ned_m_s``,
    ``accel_sp_ned_m_s2``, ``yaw_sp_rad``, ``pos_sp_ned_m`` (the position target sent with
    ``trajectory`` setpoints, the velocity and acceleration above going with it; ``null``
    with ``velocity`` setpoints).
``fplir/<id>/events``
    ``t_s``, ``event`` (str), ``detail`` (str), plus free fields.
``fplir/<id>/plan`` (queryable)
    ``t_s``, ``path`` {``name``, ``waypoints_ned_m``, ``labels``, ``corner_angles_deg``,
    ``hold_s``}, ``conductors`` [{``name``, ``points_ned_m``, ``attachments_ned_m``,
    ``sag_m``}], ``towers`` [{``name``, ``base_ned_m``, ``size_m``}]
    (``telemetry.plan``); no reply before the vehicle has a plan. The event ``plan``
    announces a new one.
``fplir/<id>/status`` (queryable)
    the service's status dict (its ``segment`` counted from 1, as in ``guidance``; ``null``
    before guidance flies), plus ``vehicle_id``, ``t_s`` and ``telemetry``
    {``published``, ``dropped``, ``errors``, ``queued``, ``connected``}.
"""

from __future__ import annotations

import json
import math
import threading
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any, Protocol

from fplir_companion.errors import ConfigError, LinkError
from fplir_companion.files.config import TlsConfig, ZenohConfig
from fplir_companion.telemetry.closing import close_within

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
#: Where ``watch --foxglove`` serves by default (Foxglove's own default address).
FOXGLOVE_HOST = "127.0.0.1"
FOXGLOVE_PORT = 8765
#: Longest wait for one ``query_plan`` (s).
PLAN_QUERY_TIMEOUT_S = 1.0
#: The default endpoint with a certificate: the router's name, as its certificate gives it.
DEFAULT_TLS_ENDPOINT = "tls/localhost:7447"
EXIT_USAGE = 2
_KINDS = ("state", "guidance", "events")
#: Pause between two attempts to reach an endpoint where nothing listens yet (s).
CONNECT_RETRY_S = 0.5


#: How long closing a ground station's zenoh session is waited for (s).
CLOSE_TIMEOUT_S = 2.0


class NothingListening(LinkError):
    """Client mode: nothing answers at the endpoint (yet); the connection may be retried."""


class Listener(Protocol):
    """Handed every sample the ground station receives, in a zenoh thread: never waits."""

    def sample(self, vehicle_id: str, kind: str, payload: dict[str, Any]) -> None:
        """A ``state``, ``guidance`` or ``events`` payload of ``vehicle_id``."""

    def alive(self, vehicle_id: str, alive: bool) -> None:
        """The liveliness token of ``vehicle_id`` appeared (True) or went away."""


def _num(x: Any) -> float | None:
    return float(x) if isinstance(x, int | float) and not isinstance(x, bool) else None


def _vec3(x: Any) -> tuple[float, float, float] | None:
    if isinstance(x, list) and len(x) == 3:
        a, b, c = (_num(v) for v in x)
        if a is not None and b is not None and c is not None:
            return (a, b, c)
    return None


def split_key(key: str) -> tuple[str, str] | None:
    """``("fplir1", "state")`` from ``"fplir/fplir1/state"``; ``None`` for other keys."""
    parts = key.split("/")
    if len(parts) != 3 or parts[0] != "fplir" or not parts[1]:
        return None
    return parts[1], parts[2]


# --------------------------------------------------------------------------------------------
# the table


@dataclass
class VehicleRow:
    """What the ground station knows about one vehicle.

    ``rx_s`` is the ground station's monotonic clock at the last sample (s); ``link_age_s`` in
    snapshots is measured from it.
    """

    vehicle_id: str
    alive: bool = False
    phase: str | None = None
    mode: str | None = None
    armed: bool | None = None
    segment: int | None = None
    cross_track_m: float | None = None
    vertical_error_m: float | None = None
    speed_m_s: float | None = None
    pos_ned_m: tuple[float, float, float] | None = None
    t_s: float | None = None
    last_event: str | None = None
    rx_s: float | None = None
    samples: dict[str, int] = field(default_factory=lambda: dict.fromkeys(_KINDS, 0))

    def snapshot(self, now_s: float) -> dict[str, Any]:
        """JSON-ready view; ``link_age_s`` is ``None`` before the first sample."""
        return {
            "vehicle_id": self.vehicle_id,
            "alive": self.alive,
            "phase": self.phase,
            "mode": self.mode,
            "armed": self.armed,
            "segment": self.segment,
            "cross_track_m": self.cross_track_m,
            "vertical_error_m": self.vertical_error_m,
            "speed_m_s": self.speed_m_s,
            "pos_ned_m": list(self.pos_ned_m) if self.pos_ned_m else None,
            "t_s": self.t_s,
            "last_event": self.last_event,
            "link_age_s": None if self.rx_s is None else max(0.0, now_s - self.rx_s),
            "samples": dict(self.samples),
        }


class VehicleTable:
    """Per-vehicle rows fed by samples; safe to update from zenoh threads.

    Parameters
    ----------
    vehicle:
        Only this vehicle id is kept (``None``: all).
    """

    def __init__(self, vehicle: str | None = None) -> None:
        self._vehicle = vehicle
        self._rows: dict[str, VehicleRow] = {}
        self._lock = threading.Lock()
        self.changed = threading.Condition(self._lock)

    def _row(self, vehicle_id: str) -> VehicleRow:
        row = self._rows.get(vehicle_id)
        if row is None:
            row = self._rows[vehicle_id] = VehicleRow(vehicle_id)
        return row

    def set_alive(self, vehicle_id: str, alive: bool) -> None:
        """A liveliness token of ``vehicle_id`` appeared (``True``) or went away."""
        if self._vehicle is not None and vehicle_id != self._vehicle:
            return
        with self._lock:
            self._row(vehicle_id).alive = alive
            self.changed.notify_all()

    def update(self, vehicle_id: str, kind: str, payload: Mapping[str, Any], rx_s: float) -> None:
        """Apply one ``state``/``guidance``/``events`` sample received at ``rx_s`` (s)."""
        if kind not in _KINDS or (self._vehicle is not None and vehicle_id != self._vehicle):
            return
        with self._lock:
            row = self._row(vehicle_id)
            row.rx_s = rx_s
            row.samples[kind] += 1
            t_s = _num(payload.get("t_s"))
            if t_s is not None:
                row.t_s = t_s
            if kind == "state":
                self._apply_state(row, payload)
            elif kind == "guidance":
                seg = payload.get("segment")
                row.segment = seg if isinstance(seg, int) and not isinstance(seg, bool) else None
                row.cross_track_m = _num(payload.get("d_e_m"))
                row.vertical_error_m = _num(payload.get("h_e_m"))
            else:
                event = payload.get("event")
                detail = payload.get("detail")
                row.last_event = f"{event}: {detail}" if detail else str(event)
                if isinstance(payload.get("phase"), str):
                    row.phase = payload["phase"]
            self.changed.notify_all()

    @staticmethod
    def _apply_state(row: VehicleRow, payload: Mapping[str, Any]) -> None:
        for name in ("phase", "mode"):
            value = payload.get(name)
            if isinstance(value, str):
                setattr(row, name, value)
        armed = payload.get("armed")
        row.armed = armed if isinstance(armed, bool) else row.armed
        row.pos_ned_m = _vec3(payload.get("pos_ned_m"))
        vel = _vec3(payload.get("vel_ned_m_s"))
        row.speed_m_s = None if vel is None else math.sqrt(sum(v * v for v in vel))

    def snapshot(self, now_s: float) -> dict[str, Any]:
        """``{"vehicles": {id: row}}`` at the monotonic time ``now_s`` (s)."""
        with self._lock:
            return {
                "vehicles": {k: self._rows[k].snapshot(now_s) for k in sorted(self._rows)},
            }

    def count(self) -> int:
        """How many vehicles the table knows."""
        with self._lock:
            return len(self._rows)

    def ready(self) -> bool:
        """At least one vehicle has sent its state, and every live one has."""
        with self._lock:
            return self._ready_locked()

    def _ready_locked(self) -> bool:
        rows = self._rows.values()
        return any(r.samples["state"] > 0 for r in rows) and all(
            r.samples["state"] > 0 for r in rows if r.alive
        )

    def wait_ready(self, timeout_s: float) -> bool:
        """Wait until ``ready()``, at most ``timeout_s`` (s); whether it became ready."""
        with self.changed:
            return self.changed.wait_for(self._ready_locked, timeout_s)


# --------------------------------------------------------------------------------------------
# the zenoh side of watch


class SampleRecorder(Protocol):
    """Where ``watch --record`` writes every sample: ``Recorder`` (JSON lines) or
    ``telemetry.recordings.McapRecorder``; called from zenoh threads."""

    lines: int

    def write(self, key: str, payload: Any) -> None:
        """One sample (or liveliness change) of ``key``."""

    def flush(self) -> None:
        """Hand what is buffered to the file."""


class Recorder:
    """Appends one JSON line per sample; shared by zenoh threads."""

    def __init__(self, stream: IO[str]) -> None:
        self._stream = stream
        self._lock = threading.Lock()
        self.lines = 0

    def write(self, key: str, payload: Any) -> None:
        line = json.dumps({"t_rx_s": time.time(), "key": key, "payload": payload})
        with self._lock:
            self._stream.write(line + "\n")
            self.lines += 1

    def flush(self) -> None:
        with self._lock:
            self._stream.flush()


class GroundStation:
    """A zenoh session subscribed to every vehicle's telemetry, feeding a ``VehicleTable``.

    Parameters
    ----------
    connect:
        Zenoh endpoints to connect to (a vehicle in peer mode, or a router).
    vehicle:
        Subscribe to this vehicle only (``None``: ``*``).
    mode:
        ``client`` (default: one connection to the given endpoint) or ``peer``.
    recorder:
        Where to write every sample, if anywhere.
    listener:
        Handed every sample and liveliness change too, if given.
    tls:
        The station's own certificate (mutual TLS), checked by the caller; ``None``: none.

    Raises
    ------
    ConfigError
        For an endpoint zenoh rejects.
    NothingListening
        When nothing answers at ``connect`` (client mode).
    LinkError
        When zenoh cannot open the session for another reason.
    """

    def __init__(
        self,
        connect: Sequence[str],
        vehicle: str | None = None,
        mode: str = "client",
        recorder: SampleRecorder | None = None,
        clock: Callable[[], float] = time.monotonic,
        listener: Listener | None = None,
        tls: TlsConfig | None = None,
    ) -> None:
        import zenoh

        from fplir_companion.telemetry.publisher import _zenoh_reason, zenoh_config

        self.table = VehicleTable(vehicle)
        self.recorder = recorder
        self.listener = listener
        self._clock = clock
        cfg = ZenohConfig(
            enabled=True,
            mode="peer" if mode == "peer" else "client",
            listen=(),
            connect=tuple(connect),
            multicast_scouting=False,
            tls=tls,
        )
        conf = zenoh_config(cfg)
        # Typed loosely: zenoh's stubs leave close() unannotated.
        self._session: Any
        try:
            self._session = zenoh.open(conf)
        except zenoh.ZError as exc:
            text = f"zenoh: cannot connect to {', '.join(connect)}: {_zenoh_reason(exc)}"
            if cfg.mode == "client" and "unable to connect" in str(exc).lower():
                raise NothingListening(text) from exc
            raise LinkError(text) from exc
        who = vehicle or "*"
        self._sample_put = zenoh.SampleKind.PUT
        try:
            # Vehicles first, data second: the tokens alive now are fetched before any sample
            # can arrive, so "every live vehicle has reported" (--once) cannot be judged on the
            # first vehicle heard alone.
            self._alive = self._session.liveliness().declare_subscriber(
                f"fplir/{who}/alive", self._on_alive, history=True
            )
            for reply in self._session.liveliness().get(f"fplir/{who}/alive", timeout=1.0):
                ok = reply.ok
                parsed = split_key(str(ok.key_expr)) if ok is not None else None
                if parsed is not None:
                    self.table.set_alive(parsed[0], True)
                    if listener is not None:
                        listener.alive(parsed[0], True)
            self._subs = [
                self._session.declare_subscriber(f"fplir/{who}/{kind}", self._on_sample)
                for kind in _KINDS
            ]
        except zenoh.ZError as exc:
            self._session.close()
            raise ConfigError("--vehicle", "", _zenoh_reason(exc, vehicle)) from exc

    def _on_sample(self, sample: Any) -> None:
        key = str(sample.key_expr)
        parsed = split_key(key)
        if parsed is None:
            return
        try:
            payload = json.loads(sample.payload.to_bytes().decode("utf-8"))
        except (UnicodeDecodeError, ValueError):
            payload = None
        if self.recorder is not None:
            self.recorder.write(key, payload)
        if isinstance(payload, dict):
            self.table.update(parsed[0], parsed[1], payload, self._clock())
            if self.listener is not None:
                self.listener.sample(parsed[0], parsed[1], payload)

    def _on_alive(self, sample: Any) -> None:
        key = str(sample.key_expr)
        parsed = split_key(key)
        if parsed is None:
            return
        alive = sample.kind == self._sample_put
        if self.recorder is not None:
            self.recorder.write(key, {"alive": alive})
        self.table.set_alive(parsed[0], alive)
        if self.listener is not None:
            self.listener.alive(parsed[0], alive)

    def query_plan(
        self, vehicle_id: str, timeout_s: float = PLAN_QUERY_TIMEOUT_S
    ) -> dict[str, Any] | None:
        """The ``plan`` payload of ``vehicle_id`` (``fplir/<id>/plan``), or None when it has
        none, does not answer within ``timeout_s`` (s) or answers something else than a JSON
        object. Blocks up to ``timeout_s``: never call it from a zenoh callback."""
        try:
            replies = self._session.get(f"fplir/{vehicle_id}/plan", timeout=timeout_s)
            for reply in replies:
                ok = reply.ok
                if ok is None:
                    continue
                try:
                    payload = json.loads(ok.payload.to_bytes().decode("utf-8"))
                except (UnicodeDecodeError, ValueError):
                    continue
                if isinstance(payload, dict):
                    return payload
        except Exception:
            # A session closing under the query: no plan, the caller asks again later.
            return None
        return None

    def wait_ready(self, timeout_s: float, settle_s: float = 0.5) -> bool:
        """Wait until ``table.ready()`` and no new vehicle appeared for ``settle_s``.

        Vehicles are heard one by one (through a router, their tokens and first samples arrive
        over some tenths of a second), so a snapshot waits for the list to stop growing; the
        whole wait is at most ``timeout_s`` (s).
        """
        end_s = time.monotonic() + timeout_s
        if not self.table.wait_ready(timeout_s):
            return False
        while True:
            n = self.table.count()
            left_s = end_s - time.monotonic()
            if left_s <= 0.0:
                return self.table.ready()
            time.sleep(min(settle_s, left_s))
            if self.table.count() == n and self.table.ready():
                return True

    def close(self) -> None:
        """Undeclare everything and close the session, waiting at most ``CLOSE_TIMEOUT_S``
        (``telemetry.closing``: a Ctrl-C ends the command however long zenoh takes)."""
        close_within(self._session.close, CLOSE_TIMEOUT_S, "ground station")


def open_station(
    connect: Sequence[str],
    vehicle: str | None = None,
    mode: str = "client",
    recorder: SampleRecorder | None = None,
    *,
    listener: Listener | None = None,
    timeout_s: float | None = None,
    on_waiting: Callable[[], None] | None = None,
    retry_s: float = CONNECT_RETRY_S,
    tls: TlsConfig | None = None,
) -> GroundStation | None:
    """A ``GroundStation`` on ``connect``, retried while nothing listens there (client mode).

    Parameters
    ----------
    connect, vehicle, mode, recorder, listener, tls:
        As for ``GroundStation``.
    timeout_s:
        Give up after this long (s) and return None; None retries until interrupted.
    on_waiting:
        Called at the first attempt that finds nothing listening (``watch`` says it waits).
    retry_s:
        Pause between two attempts (s).

    Raises
    ------
    ConfigError, LinkError
        As ``GroundStation``, except ``NothingListening``, which is retried.
    """
    end_s = math.inf if timeout_s is None else time.monotonic() + timeout_s
    waiting = False
    while True:
        try:
            return GroundStation(connect, vehicle, mode, recorder, listener=listener, tls=tls)
        except NothingListening:
            if not waiting:
                waiting = True
                if on_waiting is not None:
                    on_waiting()
        left_s = end_s - time.monotonic()
        if left_s <= 0.0:
            return None
        time.sleep(min(retry_s, left_s))


# --------------------------------------------------------------------------------------------
# plot


@dataclass
class Track:
    """One vehicle's recorded flight: state positions and guidance errors over ``t_s``."""

    t_state_s: list[float] = field(default_factory=list)
    pos_ned_m: list[tuple[float, float, float]] = field(default_factory=list)
    t_guid_s: list[float] = field(default_factory=list)
    cross_track_m: list[float] = field(default_factory=list)
    vertical_m: list[float] = field(default_factory=list)
    proj_ned_m: list[tuple[float, float, float]] = field(default_factory=list)


def _records(path: Path) -> Iterator[tuple[int, dict[str, Any]]]:
    try:
        stream = path.open(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(str(path), "", f"cannot read the file: {exc}") from exc
    with stream:
        try:
            for n, line in enumerate(stream, start=1):
                if not line.strip():
                    continue
                try:
                    rec = json.loads(line)
                except ValueError as exc:
                    raise ConfigError(str(path), f"line {n}", f"not JSON: {exc}") from exc
                if not isinstance(rec, dict) or not isinstance(rec.get("key"), str):
                    raise ConfigError(
                        str(path), f"line {n}", 'expected {"key": ..., "payload": ...}'
                    )
                yield n, rec
        except UnicodeDecodeError as exc:
            raise ConfigError(str(path), "", f"not UTF-8 text: {exc}") from exc


def load_recording(path: Path) -> dict[str, Track]:
    """The tracks of every vehicle in a ``watch --record`` file (JSON lines, or MCAP by its
    ``.mcap`` suffix) or an onboard flight log (MCAP).

    Raises
    ------
    ConfigError
        Naming the file (and line) for an unreadable file, a line that is not a record, or a
        file without any state sample.
    """
    tracks: dict[str, Track] = {}
    if path.suffix == ".mcap":
        from fplir_companion.telemetry.recordings import mcap_records

        records: Iterator[tuple[str, Any]] = mcap_records(path)
    else:
        records = ((rec["key"], rec.get("payload")) for _, rec in _records(path))
    for key, payload in records:
        parsed = split_key(key)
        if parsed is None or not isinstance(payload, dict):
            continue
        vehicle, kind = parsed
        t_s = _num(payload.get("t_s"))
        if t_s is None:
            continue
        if kind == "state":
            pos = _vec3(payload.get("pos_ned_m"))
            if pos is not None:
                tr = tracks.setdefault(vehicle, Track())
                tr.t_state_s.append(t_s)
                tr.pos_ned_m.append(pos)
        elif kind == "guidance":
            tr = tracks.setdefault(vehicle, Track())
            d_e = _num(payload.get("d_e_m"))
            h_e = _num(payload.get("h_e_m"))
            if d_e is not None:
                tr.t_guid_s.append(t_s)
                tr.cross_track_m.append(d_e)
                tr.vertical_m.append(math.nan if h_e is None else h_e)
            proj = _vec3(payload.get("proj_ned_m"))
            if proj is not None:
                tr.proj_ned_m.append(proj)
    tracks = {k: v for k, v in tracks.items() if v.pos_ned_m}
    if not tracks:
        raise ConfigError(str(path), "", "no fplir/<vehicle_id>/state sample with pos_ned_m")
    return tracks
