"""``watch`` (every vehicle's telemetry live) and ``plot`` (figures of a recording: a ``watch
--record`` file or an onboard flight log).

The zenoh side (subscriptions, the per-vehicle table, the recorder, reading a recording) is
``telemetry.ground``; this module is the command line over it.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any

from fplir_companion.cli.argtypes import host_port, positive
from fplir_companion.cli.format import format_vehicles
from fplir_companion.cli.sessionargs import add_session_args, session_of
from fplir_companion.errors import ConfigError
from fplir_companion.guidance.path import WaypointPath
from fplir_companion.telemetry.ground import (
    FOXGLOVE_HOST,
    FOXGLOVE_PORT,
    PLAN_QUERY_TIMEOUT_S,
    GroundStation,
    Recorder,
    SampleRecorder,
    VehicleTable,
    load_recording,
    open_station,
)
from fplir_companion.telemetry.recordings import McapRecorder

if TYPE_CHECKING:
    from fplir_companion.telemetry.bridge import FoxgloveBridge

_positive = positive()
#: The Foxglove layout of ``watch --foxglove`` (and of the flight logs), in the repository.
LAYOUT_FILE = "config/foxglove/fplir-layout.json"


def cmd_watch(args: argparse.Namespace) -> int:
    """``watch``: the live table, or with ``--once`` one snapshot after a bounded wait.

    Started before any vehicle or router, it says once on stderr ``waiting for vehicles on
    <endpoint> …`` and keeps waiting, retrying the connection while nothing listens there, until
    the first vehicle appears; Ctrl-C ends it with exit 0. With ``--once`` the whole wait, the
    connection included, is bounded by ``--timeout``: exit 1 when no vehicle reported in time.
    ``--duration`` bounds the live table the same way (exit 0).

    ``--foxglove`` also serves every vehicle to Foxglove (``telemetry.bridge``) while the table
    runs; the server is started first, so that a port in use is one line and exit 2 before
    anything else happens.
    """
    bridge = _start_bridge(args.foxglove) if args.foxglove is not None else None
    try:
        return _watch_with(args, bridge)
    finally:
        if bridge is not None:
            bridge.close()


def _start_bridge(where: tuple[str, int]) -> FoxgloveBridge:
    from fplir_companion.telemetry.bridge import FoxgloveBridge

    bridge = FoxgloveBridge(*where)
    # One line: where it serves, the link that opens Foxglove on it, the layout to import.
    print(
        f"foxglove: serving on {bridge.url}; open {bridge.app_url} (or in Foxglove: Open "
        f"connection, Foxglove WebSocket, {bridge.url}); layout {LAYOUT_FILE}",
        file=sys.stderr,
        flush=True,
    )
    return bridge


def _watch_with(args: argparse.Namespace, bridge: FoxgloveBridge | None) -> int:
    record: IO[str] | None = None
    recorder: SampleRecorder | None = None
    mcap: McapRecorder | None = None
    if args.record is not None and Path(args.record).suffix == ".mcap":
        recorder = mcap = McapRecorder(Path(args.record))
    elif args.record is not None:
        try:
            record = open(args.record, "a", encoding="utf-8")  # noqa: SIM115 - closed below
        except OSError as exc:
            raise ConfigError("--record", "", f"cannot write {args.record}: {exc}") from exc
        recorder = Recorder(record)
    endpoints, tls = session_of(args, "watch")
    where = ", ".join(endpoints)
    said: list[bool] = []

    def say_waiting() -> None:
        if not said:
            said.append(True)
            print(f"waiting for vehicles on {where} …", file=sys.stderr, flush=True)

    limit_s = args.timeout if args.once else args.duration
    end_s = math.inf if limit_s is None else time.monotonic() + limit_s
    try:
        station = open_station(
            endpoints,
            args.vehicle,
            args.mode,
            recorder,
            listener=bridge,
            timeout_s=limit_s,
            on_waiting=say_waiting,
            tls=tls,
        )
        if station is None:
            if args.once:
                _print_snapshot(VehicleTable(args.vehicle).snapshot(time.monotonic()), args)
                return 1
            return 0
        if bridge is not None:
            query = station.query_plan
            bridge.query_plan = lambda vehicle_id: query(vehicle_id, PLAN_QUERY_TIMEOUT_S)
        try:
            if station.table.count() == 0:
                say_waiting()
            return _watch(station, args, end_s, where)
        finally:
            station.close()
    except KeyboardInterrupt:
        return 0
    finally:
        if record is not None:
            record.close()
        if mcap is not None:
            mcap.close()


def _print_snapshot(snapshot: dict[str, Any], args: argparse.Namespace) -> None:
    print(json.dumps(snapshot) if args.json else format_vehicles(snapshot), flush=True)


def _watch(station: GroundStation, args: argparse.Namespace, end_s: float, where: str) -> int:
    if args.once:
        ok = station.wait_ready(max(0.0, end_s - time.monotonic()))
        _print_snapshot(station.table.snapshot(time.monotonic()), args)
        return 0 if ok else 1
    tty = sys.stdout.isatty()
    period_s = 1.0 / args.refresh_hz
    while True:
        now_s = time.monotonic()
        snapshot = station.table.snapshot(now_s)
        text = format_vehicles(snapshot, waiting_on=where)
        if tty:
            # Home + clear: redraw in place without a curses dependency.
            sys.stdout.write("\x1b[H\x1b[2J" + text + "\n")
        elif args.json:
            sys.stdout.write(json.dumps(snapshot) + "\n")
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


def add_watch_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``watch`` on an ``add_subparsers()`` object; its ``func`` returns the exit code."""
    p: argparse.ArgumentParser = subparsers.add_parser(
        "watch", help="ground station: every vehicle's telemetry live"
    )
    add_session_args(p)
    p.add_argument("--vehicle", metavar="ID", help="show this vehicle only")
    p.add_argument(
        "--record",
        metavar="FILE",
        help="record every sample: FILE.mcap as MCAP (a new file; Foxglove opens it), any "
        "other name appended to as JSON lines",
    )
    p.add_argument("--once", action="store_true", help="print one snapshot and exit")
    p.add_argument("--json", action="store_true", help="snapshots as JSON")
    p.add_argument(
        "--timeout",
        type=_positive,
        default=5.0,
        help="--once: longest wait for data, connection included, s (default 5)",
    )
    p.add_argument(
        "--refresh-hz", type=_positive, default=2.0, help="redraws per second (default 2)"
    )
    p.add_argument("--duration", type=_positive, help="stop after this many seconds")
    p.add_argument(
        "--foxglove",
        nargs="?",
        const=(FOXGLOVE_HOST, FOXGLOVE_PORT),
        type=host_port,
        metavar="HOST:PORT",
        help=f"also serve the 3-D scene and time series to Foxglove over WebSocket "
        f"(default {FOXGLOVE_HOST}:{FOXGLOVE_PORT}; layout {LAYOUT_FILE})",
    )
    p.set_defaults(func=cmd_watch)
    return p


def plot_recording(path: Path, out_dir: Path, path_file: Path | None = None) -> list[Path]:
    """Write per-vehicle PNGs (3-D view, plan, profile, errors vs time) of a recording.

    Panels, axes and styles are those of ``compare --out`` (``plotting.figures``). The
    recording holds no waypoints: with ``path_file`` (``plot --path``) the reference is that path
    with its waypoints and corners a, b, c ...; without, it is the path as guidance saw it, its
    projections P'.
    """
    tracks = load_recording(path)
    from fplir_companion.plotting.figures import recording_figure, save
    from fplir_companion.plotting.panels import Series

    flown = _load_plot_path(path_file)
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError("--out", "", f"cannot create {out_dir}: {exc}") from exc
    files: list[Path] = []
    for vehicle, tr in sorted(tracks.items()):
        fig = recording_figure(
            f"{vehicle}: {path.name}",
            vehicle,
            tr.pos_ned_m,
            [
                Series("cross-track d_e", tr.t_guid_s, tr.cross_track_m),
                Series("vertical h_e", tr.t_guid_s, tr.vertical_m),
            ],
            tr.proj_ned_m,
            flown,
        )
        files.append(save(fig, out_dir / f"{path.stem}-{vehicle}.png"))
    return files


def _load_plot_path(path_file: Path | None) -> WaypointPath | None:
    """The path ``plot --path`` names (TOML, QGroundControl .plan or QGC WPL 110), or None."""
    if path_file is None:
        return None
    from fplir_companion.files.pathimport import load_any_path

    return load_any_path(path_file)


def cmd_plot(args: argparse.Namespace) -> int:
    """``plot FILE [--out DIR] [--path FILE]``: figures of a recorded flight (JSON lines or
    MCAP)."""
    path = Path(args.file)
    out_dir = Path(args.out) if args.out is not None else path.parent
    path_file = Path(args.path) if args.path is not None else None
    files = plot_recording(path, out_dir, path_file)
    print(f"wrote {len(files)} figure(s) to {out_dir}: {', '.join(f.name for f in files)}")
    return 0


def add_plot_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``plot`` on an ``add_subparsers()`` object; its ``func`` returns the exit code."""
    p: argparse.ArgumentParser = subparsers.add_parser(
        "plot", help="figures of a recorded flight: watch --record or the onboard flight log"
    )
    p.add_argument(
        "file",
        metavar="FILE",
        help="a recording of watch --record (JSON lines, or .mcap) or a flight log file (.mcap)",
    )
    p.add_argument("--out", metavar="DIR", help="folder for PNGs (default: the file's)")
    p.add_argument(
        "--path",
        metavar="FILE",
        help="the path flown (TOML, QGroundControl .plan or QGC WPL 110): draws its waypoints "
        "and corners a, b, c ...; a recording holds none, so without it the reference is the "
        "projections P' guidance published",
    )
    p.set_defaults(func=cmd_plot)
    return p
