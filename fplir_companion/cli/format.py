"""Plain-text tables of the command line: runs, corners, a fleet and the live vehicle table.

Every number is printed with a fixed number of decimals, and a missing one (``None``) as ``-``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from fplir_companion.mission.logic import Phase

#: Width of the ``watch`` table's phase column: the longest phase name, never cut.
PHASE_WIDTH = max(len(p.value) for p in Phase)


def fmt(x: float | None, nd: int = 3) -> str:
    """``x`` with ``nd`` decimals, ``-`` when it is missing."""
    return "-" if x is None else f"{x:.{nd}f}"


def txt(x: Any) -> str:
    """``x`` as text, ``-`` when it is missing."""
    return "-" if x is None else str(x)


def corner_table(rows: Sequence[Mapping[str, Any]], label: str, width: int) -> list[str]:
    """One header and one line per corner of every row; ``row[label]`` names the row."""
    lines = [
        f"{label:<{width}} {'corner':>6} {'angle°':>7} {'R m':>6} {'switch s':>8} "
        f"{'max m':>7} {'conv5% s':>8} {'conv5cm s':>9}"
    ]
    for r in rows:
        for c in r["corners"]:
            lines.append(
                f"{r[label]:<{width}} {c['index']:>6} {fmt(c['angle_deg'], 1):>7} "
                f"{fmt(c['acceptance_radius_m'], 2):>6} {fmt(c['switch_time_s'], 1):>8} "
                f"{fmt(c['max_error_m']):>7} {fmt(c['convergence_time_5pct_s'], 1):>8} "
                f"{fmt(c['convergence_time_5cm_s'], 1):>9}"
            )
    return lines


def format_table(summaries: Sequence[Mapping[str, Any]]) -> str:
    """The runs of ``compare``/``demo``: one line per run, then one per corner.

    ``time s`` is the summary's ``duration_s``, the time flying; ``hold s`` its ``hold_s``,
    the time held at waypoints besides (``guidance.metrics``).
    """
    lines = [
        f"{'method':<17} {'speed':>6} {'done':>5} {'time s':>7} {'hold s':>6} {'rms m':>7} "
        f"{'max m':>7}",
    ]
    for s in summaries:
        lines.append(
            f"{s['method']:<17} {s['speed_m_s']:>6.2f} {('yes' if s['completed'] else 'NO'):>5} "
            f"{fmt(s['duration_s'], 1):>7} {fmt(s['hold_s'], 1):>6} "
            f"{fmt(s['rms_error_m'], 4):>7} {fmt(s['max_error_m']):>7}"
        )
    return "\n".join([*lines, "", *corner_table(summaries, "method", 17)])


def format_fleet_table(rows: Sequence[Mapping[str, Any]]) -> str:
    """A fleet: one line per vehicle (summary and setpoint figures), then one per corner.

    ``ok`` is the fleet verdict of the vehicle (``yes`` when ``row["problems"]`` is empty,
    ``NO`` otherwise, ``-`` when the row carries no verdict); ``done`` is only whether it
    reached the end of the path.
    """
    lines = [
        f"{'vehicle':<8} {'sysid':>5} {'east m':>6} {'ok':>3} {'done':>4} {'time s':>7} "
        f"{'rms m':>7} {'max m':>6} {'setpts':>6} {'rate Hz':>7} {'gap s':>6} {'wall s':>6}"
        "  failsafes"
    ]
    for r in rows:
        problems = r.get("problems")
        ok = "-" if problems is None else ("NO" if problems else "yes")
        lines.append(
            f"{r['vehicle_id']:<8} {r['sysid']:>5} {r['east_offset_m']:>6.1f} {ok:>3} "
            f"{('yes' if r['completed'] else 'NO'):>4} {fmt(r['duration_s'], 1):>7} "
            f"{fmt(r['rms_error_m'], 4):>7} {fmt(r['max_error_m'], 3):>6} "
            f"{r['setpoints_sent']:>6} {fmt(r['setpoint_rate_hz'], 1):>7} "
            f"{fmt(r['max_step_gap_s'], 3):>6} {fmt(r['wall_s'], 1):>6}  "
            f"{', '.join(r['failsafes']) or '-'}"
        )
    return "\n".join([*lines, "", *corner_table(rows, "vehicle_id", 8)])


def format_vehicles(snapshot: Mapping[str, Any], waiting_on: str | None = None) -> str:
    """The ``watch`` table of a ``VehicleTable.snapshot``: one header, one line per vehicle.

    The phase column is as wide as the longest ``Phase`` name (``WAIT_HANDOVER``), so no phase
    is cut. ``seg`` is the published segment number, counted from 1 (segment k joins
    waypoints k and k + 1). With no vehicle, the one line says what is awaited:
    ``(waiting for vehicles on <waiting_on> …)`` when given, else ``(no vehicle yet)``.
    """
    vehicles = snapshot["vehicles"]
    w = PHASE_WIDTH
    header = (
        f"{'vehicle':<12} {'alive':<5} {'phase':<{w}} {'mode':<10} {'armed':<5} "
        f"{'seg':>4} {'xte m':>7} {'vert m':>7} {'speed':>6} {'link s':>7}  last event"
    )
    lines = [header, "-" * len(header)]
    for v in vehicles.values():
        armed = None if v["armed"] is None else ("yes" if v["armed"] else "no")
        lines.append(
            f"{v['vehicle_id']:<12.12} {('yes' if v['alive'] else 'GONE'):<5} "
            f"{txt(v['phase']):<{w}.{w}} {txt(v['mode']):<10.10} {txt(armed):<5} "
            f"{txt(v['segment']):>4} {fmt(v['cross_track_m'], 3):>7} "
            f"{fmt(v['vertical_error_m'], 3):>7} {fmt(v['speed_m_s'], 2):>6} "
            f"{fmt(v['link_age_s'], 1):>7}  {txt(v['last_event'])[:40]}"
        )
    if not vehicles:
        lines.append(
            "(no vehicle yet)"
            if waiting_on is None
            else f"(waiting for vehicles on {waiting_on} …)"
        )
    return "\n".join(lines)
