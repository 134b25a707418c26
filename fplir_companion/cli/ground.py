"""``watch`` (every vehicle's telemetry live) and ``plot`` (figures of a ``watch --record`` file).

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
from typing import IO, Any

from fplir_companion.cli.argtypes import positive
from fplir_companion.cli.format import format_vehicles
from fplir_companion.errors import ConfigError
from fplir_companion.telemetry.ground import (
    DEFAULT_ENDPOINT,
    GroundStation,
    Recorder,
    load_recording,
)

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
            print(format_vehicles(station.table.snapshot(now_s)))
        return 0 if ok else 1
    tty = sys.stdout.isatty()
    period_s = 1.0 / args.refresh_hz
    end_s = math.inf if args.duration is None else time.monotonic() + args.duration
    try:
        while True:
            now_s = time.monotonic()
            text = format_vehicles(station.table.snapshot(now_s))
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


def plot_recording(path: Path, out_dir: Path) -> list[Path]:
    """Write per-vehicle PNGs (3-D path, xoy, xoz, errors vs time) of a recording.

    Plots show north/east and altitude = -down, labelled; the dashed line is the path as
    guidance saw it (its projections P').
    """
    tracks = load_recording(path)
    from fplir_companion.cli.figures import label_overview, pyplot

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
