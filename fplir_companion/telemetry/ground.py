"""The ground station: every vehicle's telemetry live (``watch``) and figures of a recording (``plot``).

``watch`` subscribes to ``fplir/*/state``, ``fplir/*/guidance``, ``fplir/*/events`` and the
liveliness tokens ``fplir/*/alive`` (a vehicle appears when its token does and is marked gone
when it is withdrawn), keeps one row per vehicle and redraws a plain-ANSI table. ``--record``
writes every sample as a JSON line ``{"t_rx_s", "key", "payload"}`` (liveliness changes as
``{"alive": true|false}`` on the ``alive`` key); ``plot`` turns such a file into PNG figures.

Payload fields (JSON objects, UTF-8; every one has ``t_s`` and ``vehicle_id``; NED metres,
seconds, radians; non-finite numbers are sent as ``null``):

``fplir/<id>/state``
    ``t_s``, ``pos_ned_m`` [n, e, d], ``vel_ned_m_s`` [n, e, d], ``attitude_rad``
    [roll, pitch, yaw], ``mode`` (str), ``armed`` (bool), ``phase`` (str).
``fplir/<id>/guidance``
    ``t_s``, ``segment`` (int), ``proj_ned_m`` (P', the projection on the segment),
    ``los_ned_m`` (P_LOS), ``d_e_m`` (cross-track), ``h_e_m`` (vertical), ``psi_e_rad``,
    ``gamma_e_rad``, ``acceptance_radius_m``, ``dist_to_wp_m``, ``vel_sp_ned_m_s``,
    ``accel_sp_ned_m_s2``, ``yaw_sp_rad``.
``fplir/<id>/events``
    ``t_s``, ``event`` (str), ``detail`` (str), plus free fields.
``fplir/<id>/status`` (queryable)
    the service's status dict, plus ``vehicle_id``, ``t_s`` and ``telemetry``
    {``published``, ``dropped``, ``errors``, ``queued``, ``connected``}.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import threading
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

from fplir_companion.argtypes import positive
from fplir_companion.config import ZenohConfig
from fplir_companion.errors import ConfigError, LinkError

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
EXIT_USAGE = 2
_KINDS = ("state", "guidance", "events")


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

    def render(self, now_s: float) -> str:
        """The table as plain text (one header, one line per vehicle)."""
        snap = self.snapshot(now_s)["vehicles"]
        header = (
            f"{'vehicle':<12} {'alive':<5} {'phase':<12} {'mode':<10} {'armed':<5} "
            f"{'seg':>4} {'xte m':>7} {'vert m':>7} {'speed':>6} {'link s':>7}  last event"
        )
        lines = [header, "-" * len(header)]
        for v in snap.values():
            lines.append(
                f"{v['vehicle_id']:<12.12} {('yes' if v['alive'] else 'GONE'):<5} "
                f"{_txt(v['phase']):<12.12} {_txt(v['mode']):<10.10} "
                f"{_txt(None if v['armed'] is None else ('yes' if v['armed'] else 'no')):<5} "
                f"{_txt(v['segment']):>4} {_fmt(v['cross_track_m'], 3):>7} "
                f"{_fmt(v['vertical_error_m'], 3):>7} {_fmt(v['speed_m_s'], 2):>6} "
                f"{_fmt(v['link_age_s'], 1):>7}  {_txt(v['last_event'])[:40]}"
            )
        if not snap:
            lines.append("(no vehicle yet)")
        return "\n".join(lines)


def _txt(x: Any) -> str:
    return "-" if x is None else str(x)


def _fmt(x: float | None, nd: int) -> str:
    return "-" if x is None else f"{x:.{nd}f}"


# --------------------------------------------------------------------------------------------
# the zenoh side of watch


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

    Raises
    ------
    ConfigError
        For an endpoint zenoh rejects.
    LinkError
        When nothing answers at ``connect`` (client mode).
    """

    def __init__(
        self,
        connect: Sequence[str],
        vehicle: str | None = None,
        mode: str = "client",
        recorder: Recorder | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        import zenoh

        from fplir_companion.telemetry.publisher import _zenoh_reason, zenoh_config

        self.table = VehicleTable(vehicle)
        self.recorder = recorder
        self._clock = clock
        cfg = ZenohConfig(
            enabled=True,
            mode="peer" if mode == "peer" else "client",
            listen=(),
            connect=tuple(connect),
            multicast_scouting=False,
        )
        conf = zenoh_config(cfg)
        # Typed loosely: zenoh's stubs leave close() unannotated.
        self._session: Any
        try:
            self._session = zenoh.open(conf)
        except zenoh.ZError as exc:
            raise LinkError(
                f"zenoh: cannot connect to {', '.join(connect)}: {_zenoh_reason(exc)}"
            ) from exc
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

    def _on_alive(self, sample: Any) -> None:
        key = str(sample.key_expr)
        parsed = split_key(key)
        if parsed is None:
            return
        alive = sample.kind == self._sample_put
        if self.recorder is not None:
            self.recorder.write(key, {"alive": alive})
        self.table.set_alive(parsed[0], alive)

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
        """Undeclare everything and close the session."""
        self._session.close()


# --------------------------------------------------------------------------------------------
# commands


_positive = positive()


def cmd_watch(args: argparse.Namespace) -> int:
    """``watch``: the live table, or with ``--once`` one snapshot after a bounded wait."""
    record: IO[str] | None = None
    if args.record is not None:
        try:
            record = open(args.record, "a", encoding="utf-8")  # noqa: SIM115 - closed below
        except OSError as exc:
            raise ConfigError("--record", "", f"cannot write {args.record}: {exc}") from exc
    recorder = Recorder(record) if record is not None else None
    try:
        station = GroundStation(
            args.connect or [DEFAULT_ENDPOINT], args.vehicle, args.mode, recorder
        )
        try:
            return _watch(station, args)
        finally:
            station.close()
    finally:
        if record is not None:
            record.close()


def _watch(station: GroundStation, args: argparse.Namespace) -> int:
    if args.once:
        ok = station.wait_ready(args.timeout)
        now_s = time.monotonic()
        if args.json:
            print(json.dumps(station.table.snapshot(now_s)))
        else:
            print(station.table.render(now_s))
        return 0 if ok else 1
    tty = sys.stdout.isatty()
    period_s = 1.0 / args.refresh_hz
    end_s = math.inf if args.duration is None else time.monotonic() + args.duration
    try:
        while True:
            now_s = time.monotonic()
            text = station.table.render(now_s)
            if tty:
                # Home + clear: redraw in place without a curses dependency.
                sys.stdout.write("\x1b[H\x1b[2J" + text + "\n")
            elif args.json:
                sys.stdout.write(json.dumps(station.table.snapshot(now_s)) + "\n")
            else:
                sys.stdout.write(text + "\n\n")
            sys.stdout.flush()
            if station.recorder is not None:
                station.recorder.flush()
            if now_s >= end_s:
                return 0
            with station.table.changed:
                # Wake at the refresh period (or the end); samples do not force a redraw.
                station.table.changed.wait(min(period_s, max(0.0, end_s - now_s)))
    except KeyboardInterrupt:
        return 0


def add_watch_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``watch`` on an ``add_subparsers()`` object; its ``func`` returns the exit code."""
    p: argparse.ArgumentParser = subparsers.add_parser(
        "watch", help="ground station: every vehicle's telemetry live"
    )
    p.add_argument(
        "--connect",
        action="append",
        metavar="ENDPOINT",
        help=f"zenoh endpoint of a vehicle or router, repeatable (default {DEFAULT_ENDPOINT})",
    )
    p.add_argument("--vehicle", metavar="ID", help="show this vehicle only")
    p.add_argument("--mode", choices=("client", "peer"), default="client")
    p.add_argument("--record", metavar="FILE.jsonl", help="append every sample as a JSON line")
    p.add_argument("--once", action="store_true", help="print one snapshot and exit")
    p.add_argument("--json", action="store_true", help="snapshots as JSON")
    p.add_argument(
        "--timeout", type=_positive, default=5.0, help="--once: longest wait for data, s"
    )
    p.add_argument("--refresh-hz", type=_positive, default=2.0, help="table refresh rate")
    p.add_argument("--duration", type=_positive, help="stop after this many seconds")
    p.set_defaults(func=cmd_watch)
    return p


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
    """The tracks of every vehicle in a ``watch --record`` file.

    Raises
    ------
    ConfigError
        Naming the file (and line) for an unreadable file, a line that is not a record, or a
        file without any state sample.
    """
    tracks: dict[str, Track] = {}
    for _, rec in _records(path):
        parsed = split_key(rec["key"])
        payload = rec.get("payload")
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


def plot_recording(path: Path, out_dir: Path) -> list[Path]:
    """Write per-vehicle PNGs (3-D path, xoy, xoz, errors vs time) of a recording.

    Plots show north/east and altitude = -down, labelled; the dashed line is the path as
    guidance saw it (its projections P').
    """
    tracks = load_recording(path)
    from fplir_companion.plots import label_overview, pyplot

    plt = pyplot()

    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError("--out", "", f"cannot create {out_dir}: {exc}") from exc
    files: list[Path] = []
    for vehicle, tr in sorted(tracks.items()):
        n = [p[0] for p in tr.pos_ned_m]
        e = [p[1] for p in tr.pos_ned_m]
        u = [-p[2] for p in tr.pos_ned_m]
        fig = plt.figure(figsize=(12, 9))
        ax3 = fig.add_subplot(2, 2, 1, projection="3d")
        axy = fig.add_subplot(2, 2, 2)
        axz = fig.add_subplot(2, 2, 3)
        axe = fig.add_subplot(2, 2, 4)
        if tr.proj_ned_m:
            pn = [p[0] for p in tr.proj_ned_m]
            pe = [p[1] for p in tr.proj_ned_m]
            pu = [-p[2] for p in tr.proj_ned_m]
            ax3.plot(pe, pn, pu, "k--", label="path (P')")
            axy.plot(pe, pn, "k--", label="path (P')")
            axz.plot(pn, pu, "k--", label="path (P')")
        ax3.plot(e, n, u, label=vehicle)
        axy.plot(e, n, label=vehicle)
        axz.plot(n, u, label=vehicle)
        axe.plot(tr.t_guid_s, tr.cross_track_m, label="cross-track d_e")
        axe.plot(tr.t_guid_s, tr.vertical_m, label="vertical h_e")
        label_overview(ax3, axy, axz, axe, "error (m)", "cross-track and vertical error")
        fig.suptitle(f"{vehicle}: {path.name}")
        fig.tight_layout()
        f = out_dir / f"{path.stem}-{vehicle}.png"
        try:
            fig.savefig(f, dpi=110)
        except OSError as exc:
            raise ConfigError("--out", "", f"cannot write {f}: {exc}") from exc
        finally:
            plt.close(fig)
        files.append(f)
    return files


def cmd_plot(args: argparse.Namespace) -> int:
    """``plot FILE.jsonl [--out DIR]``: figures of a recorded flight."""
    path = Path(args.file)
    out_dir = Path(args.out) if args.out is not None else path.parent
    files = plot_recording(path, out_dir)
    print(f"wrote {len(files)} figure(s) to {out_dir}: {', '.join(f.name for f in files)}")
    return 0


def add_plot_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``plot`` on an ``add_subparsers()`` object; its ``func`` returns the exit code."""
    p: argparse.ArgumentParser = subparsers.add_parser(
        "plot", help="figures of a flight recorded by watch --record"
    )
    p.add_argument("file", metavar="FILE.jsonl")
    p.add_argument("--out", metavar="DIR", help="folder for PNGs (default: the file's)")
    p.set_defaults(func=cmd_plot)
    return p
