"""Figures of runs like the paper's Figs. 9-14 (Guo et al. 2023), and of a recorded flight.

``compare --out`` writes an overview of a set of runs on one path (3-D view, plan view, profile
view and the following error against time, as Fig. 9; ``runs_overview``) and a zoom per corner
(plan, profile and error around the switch, as Figs. 10-14; ``runs_corner``); ``plot`` draws a
``watch --record`` file with the same panels and styles (``recording_figure``). Corners are
lettered a, b, c ... in path order, as in the paper and the run summary's tables, and shown with
their angle θ. Panels are in ``panels``, the look in ``style``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from fplir_companion.errors import ConfigError
from fplir_companion.guidance.path import WaypointPath, corner_letter
from fplir_companion.guidance.vec import Vec3
from fplir_companion.plotting.geometry import (
    ZOOM_MIN_SPAN_M,
    AlongTrack,
    Corner,
    bounds,
    densify,
    enu,
    path_corners,
    simplify,
    zoom_half_width_m,
    zoom_limits,
)
from fplir_companion.plotting.panels import (
    Reference,
    Series,
    Trace,
    draw_3d,
    draw_errors,
    draw_plan,
    draw_profile,
    fill_panel_3d,
)
from fplir_companion.plotting.style import (
    METHOD_OF_INTEREST,
    TICK_BINS,
    LineStyles,
    figure_legend,
    pyplot,
)
from fplir_companion.sim.experiments import Run

#: Error shown before the first and after the last switch at a corner (s).
ZOOM_BEFORE_S = 5.0
ZOOM_AFTER_S = 15.0
#: The recording's reference when its path is not given: the projections P' guidance published.
PROJECTION_LABEL = "path (P')"


def overview_figure(
    title: str,
    ref: Reference,
    traces: Sequence[Trace],
    errors: Sequence[Series],
    along: AlongTrack,
    error_label: str = "following error (m)",
    error_title: str = "following error",
    focus: str | None = METHOD_OF_INTEREST,
) -> Any:
    """The four-panel overview (Fig. 9): 3-D, plan (xoy), profile (xoz), error against time.

    The 3-D view spans the width of the figure (paths are long and flat, and so is their
    equal-scale box), the plan and the profile share the row below, the error runs under them;
    one legend under the panels.
    ``focus`` is the label drawn as the method of interest (``style.LineStyles``).
    Axes in ``fig.axes`` order: 3-D, plan, profile, error.
    """
    plt = pyplot()
    fig = plt.figure(figsize=(14, 13), layout="constrained")
    grid = fig.add_gridspec(3, 2, height_ratios=(1.35, 1.0, 0.8))
    ax3 = fig.add_subplot(grid[0, :], projection="3d", computed_zorder=False)
    axp = fig.add_subplot(grid[1, 0])
    axs = fig.add_subplot(grid[1, 1])
    axe = fig.add_subplot(grid[2, :])
    styles = LineStyles([*(t.label for t in traces), *(s.label for s in errors)], focus)
    draw_3d(ax3, ref, traces, styles)
    ax3.set_title("3-D view")
    draw_plan(axp, ref, traces, styles)
    axp.set_title("plan view (xoy)")
    draw_profile(axs, along, ref, traces, styles)
    axs.set_title("profile view (xoz)")
    draw_errors(axe, errors, styles, error_label, ref.corners)
    axe.set_title(error_title)
    fig.suptitle(title)
    figure_legend(fig, (axp, axe))
    fill_panel_3d(fig, ax3)
    return fig


def corner_figure(
    title: str,
    ref: Reference,
    traces: Sequence[Trace],
    errors: Sequence[Series],
    along: AlongTrack,
    corner: Corner,
    error_label: str = "following error (m)",
    focus: str | None = METHOD_OF_INTEREST,
) -> Any:
    """The zoom on one corner (Figs. 10-14): plan (xoy), profile (xoz), error around the switch.

    Limits come from the reference and the traces near the corner (within
    ``zoom_half_width_m`` of it) with a margin and a span of at least ``ZOOM_MIN_SPAN_M``; the
    plan view keeps one scale and is at most 2:1, so a straight leg is a line across a panel.
    ``ref.line_ned_m`` must be the path. Axes in ``fig.axes`` order: plan, profile, error.
    """
    assert ref.line_ned_m is not None
    plt = pyplot()
    fig, (axp, axs, axe) = plt.subplots(1, 3, figsize=(15, 5.6), layout="constrained")
    styles = LineStyles([*(t.label for t in traces), *(s.label for s in errors)], focus)
    bins = TICK_BINS - 1
    half = zoom_half_width_m(corner)
    ned = np.concatenate(
        [densify(ref.line_ned_m), *(np.asarray(t.pos_ned_m, float).reshape(-1, 3) for t in traces)]
    )
    pts = enu(ned)
    ce, cn, cu = enu([corner.pos_ned_m])[0]
    # The zoom marks its own corner only: the waypoint dot, no letters (the title names it).
    draw_plan(axp, ref, traces, styles, bins=bins, letters=False)
    near = (np.abs(pts[:, 0] - ce) <= half) & (np.abs(pts[:, 1] - cn) <= half)
    x0, x1, y0, y1 = bounds(pts[:, 0], pts[:, 1], near, (ce, cn))
    xlim = zoom_limits(x0, x1, ZOOM_MIN_SPAN_M)
    ylim = zoom_limits(y0, y1, max(ZOOM_MIN_SPAN_M, 0.5 * (xlim[1] - xlim[0])))
    xlim = zoom_limits(*xlim, 0.5 * (ylim[1] - ylim[0]), margin=0.0)
    axp.set_xlim(*xlim)
    axp.set_ylim(*ylim)
    axp.set_aspect("equal", adjustable="box")
    axp.set_title(f"{corner.name}: plan view (xoy)")

    draw_profile(axs, along, ref, traces, styles, bins=bins, letters=False)
    s = along.of(ned)
    near = (np.abs(s - corner.s_m) <= half) & (
        np.linalg.norm(ned - np.asarray(corner.pos_ned_m), axis=1) <= 2.0 * half
    )
    _, _, y0, y1 = bounds(s, pts[:, 2], near, (corner.s_m, cu))
    axs.set_xlim(corner.s_m - half, corner.s_m + half)
    axs.set_ylim(*zoom_limits(y0, y1, ZOOM_MIN_SPAN_M))
    axs.set_title(f"{corner.name}: profile view (xoz)")

    shown = list(errors)
    if corner.switch_times_s:
        t0 = min(corner.switch_times_s) - ZOOM_BEFORE_S
        t1 = max(corner.switch_times_s) + ZOOM_AFTER_S
        shown = []
        for e in errors:
            sel = [j for j, t in enumerate(e.times_s) if t0 <= t <= t1]
            shown.append(Series(e.label, [e.times_s[j] for j in sel], [e.values_m[j] for j in sel]))
    draw_errors(axe, shown, styles, error_label, [corner], bins=bins)
    if corner.switch_times_s:
        axe.set_xlim(t0, t1)
    axe.set_ylim(bottom=0.0)
    axe.set_title(f"{corner.name}: following error")
    fig.suptitle(title)
    figure_legend(fig, (axp, axe))
    return fig


def recording_figure(
    title: str,
    vehicle: str,
    pos_ned_m: Sequence[Vec3],
    errors: Sequence[Series],
    projections_ned_m: Sequence[Vec3],
    path: WaypointPath | None = None,
) -> Any:
    """The overview of one vehicle's recorded flight (``plot``), its track the method of interest.

    With ``path`` (the path file flown) the reference is that path, its waypoints are marked,
    its corners lettered a, b, c ... as in ``compare``, and the profile's along-track axis runs
    along it. Without, the reference is the path as guidance saw it, its projections P', and the
    along-track axis runs along P' (along the flown track when the recording has no P'): a
    recording holds no waypoints.
    """
    if path is not None:
        along = AlongTrack(path.waypoints_ned_m)
        ref = Reference(
            path.waypoints_ned_m,
            path.waypoints_ned_m,
            path_corners(path.waypoints_ned_m, path.corner_angles_rad, along),
            f"path {path.name}",
        )
    else:
        along = AlongTrack(
            simplify(projections_ned_m, 0.01) if projections_ned_m else simplify(pos_ned_m, 0.1)
        )
        ref = Reference(projections_ned_m or None, label=PROJECTION_LABEL)
    return overview_figure(
        title,
        ref,
        [Trace(vehicle, pos_ned_m)],
        errors,
        along,
        error_label="error (m)",
        error_title="cross-track and vertical error",
        focus=vehicle,
    )


def runs_along(runs: Sequence[Run]) -> AlongTrack:
    """The along-track axis of the runs' path."""
    return AlongTrack(runs[0].path.waypoints_ned_m)


def runs_corners(runs: Sequence[Run]) -> list[Corner]:
    """The corners of the runs' path (all runs fly the same one), lettered in path order."""
    path = runs[0].path
    along = runs_along(runs)
    corners = []
    for k in range(1, len(path.waypoints_ned_m) - 1):
        switches = tuple(r.switch_times_s[k] for r in runs if k in r.switch_times_s)
        worst = [
            c.max_error_m
            for r in runs
            for c in r.metrics.corners
            if c.index == k and c.max_error_m is not None
        ]
        corners.append(
            Corner(
                k,
                corner_letter(k),
                math.degrees(path.corner_angles_rad[k]),
                path.waypoints_ned_m[k],
                along.vertex_s_m[k],
                switches,
                max(worst) if worst else None,
            )
        )
    return corners


def _runs_title(runs: Sequence[Run]) -> str:
    r = runs[0]
    return f"{r.path.name} at {r.params.speed_m_s:g} m/s, {r.model} model"


def _runs_reference(runs: Sequence[Run], corners: Sequence[Corner]) -> Reference:
    waypoints = runs[0].path.waypoints_ned_m
    return Reference(waypoints, waypoints, tuple(corners))


def _traces(runs: Sequence[Run]) -> list[Trace]:
    return [Trace(r.params.method, r.pos_ned_m) for r in runs]


def _errors(runs: Sequence[Run]) -> list[Series]:
    return [Series(r.params.method, r.times_s, r.errors_m) for r in runs]


def runs_overview(runs: Sequence[Run]) -> Any:
    """The overview figure of ``runs`` (one path, one speed, any methods)."""
    ref = _runs_reference(runs, runs_corners(runs))
    return overview_figure(_runs_title(runs), ref, _traces(runs), _errors(runs), runs_along(runs))


def runs_corner(runs: Sequence[Run], corner: Corner) -> Any:
    """The zoom figure of ``runs`` at ``corner`` (one of ``runs_corners(runs)``)."""
    ref = _runs_reference(runs, [corner])
    return corner_figure(
        _runs_title(runs), ref, _traces(runs), _errors(runs), runs_along(runs), corner
    )


def save(fig: Any, file: Path) -> Path:
    """Write ``fig`` to ``file`` as PNG and close it.

    Raises
    ------
    ConfigError
        Naming ``--out`` when the file cannot be written.
    """
    plt = pyplot()
    try:
        fig.savefig(file, dpi=110)
    except OSError as exc:
        raise ConfigError("--out", "", f"cannot write {file}: {exc}") from exc
    finally:
        plt.close(fig)
    return file


def plot_runs(runs: Sequence[Run], out_dir: Path) -> list[Path]:
    """Write the comparison figures of ``runs`` (same path) as PNG files into ``out_dir``.

    ``<path>-<speed>ms-overview.png`` and ``<path>-<speed>ms-corner-<letter>.png`` for each
    corner, lettered as the figures title it (``corner_letter``: waypoint 1 is corner a).
    """
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError("--out", "", f"cannot create {out_dir}: {exc}") from exc
    stem = f"{runs[0].path.name}-{runs[0].params.speed_m_s:g}ms"
    files = [save(runs_overview(runs), out_dir / f"{stem}-overview.png")]
    for c in runs_corners(runs):
        files.append(save(runs_corner(runs, c), out_dir / f"{stem}-corner-{c.letter}.png"))
    return files
