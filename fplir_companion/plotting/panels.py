"""The panels of the figures: the 3-D view, the plan view (xoy), the profile (xoz), error vs time.

Axis convention, the same in every panel of every figure (local NED positions shown as east,
north and ``up = -down``, all in metres):

- 3-D view: east on x, north on y, up on z, one scale on all three.
- plan view (the paper's xoy): east horizontal, north vertical, one scale on both, as a map.
- profile view (the paper's xoz): along-track distance s horizontal, up vertical. s is the
  distance along the reference path from its first waypoint (``AlongTrack``: exact on the path,
  continuous off it). An axis fixed in the world (north or east) would fold each leg that runs
  across it into a point: paper-abc's last leg runs due east, most of climb-then-level due north;
  s shows every leg.

A panel draws no legend: the figure has one (``style.figure_legend``).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from fplir_companion.guidance.vec import Vec3
from fplir_companion.plotting.geometry import AlongTrack, Array, Corner, densify, enu, outward
from fplir_companion.plotting.style import (
    ALONG_LABEL,
    EAST_LABEL,
    MARK_ZORDER,
    NORTH_LABEL,
    REFERENCE_LABEL,
    TICK_BINS,
    TIME_LABEL,
    UP_LABEL,
    LineStyles,
    corner_text_style,
    reference_style,
    tidy,
    tidy_3d,
    waypoint_style,
)


@dataclass(frozen=True)
class Trace:
    """One flown track: its legend label and positions (local NED, m)."""

    label: str
    pos_ned_m: Sequence[Vec3]


@dataclass(frozen=True)
class Series:
    """One curve of an error panel: its legend label, times (s) and values (m)."""

    label: str
    times_s: Sequence[float]
    values_m: Sequence[float]


@dataclass(frozen=True)
class Reference:
    """What a panel draws of the path: the reference line, its waypoints, its corners.

    ``line_ned_m`` is the reference as drawn (the path's waypoints, or a recording's P');
    ``waypoints_ned_m`` are marked when known (None: a recording without its path file).
    """

    line_ned_m: Sequence[Vec3] | None
    waypoints_ned_m: Sequence[Vec3] | None = None
    corners: Sequence[Corner] = ()
    label: str = REFERENCE_LABEL


#: Corners nearer than this share of the 3-D box's widest side share one label (``a, b``): the
#: view is too small to tell their letters apart.
LETTERS_APART_3D = 0.04
#: Largest scale of the 3-D box in its panel (mplot3d's default, 1, fits any box in any view).
MAX_BOX_ZOOM_3D = 3.0
#: Share of the 3-D panel's width and height the fitted box may take (its labels need the rest).
BOX_FILL_3D = 0.8
#: Each try scales a box whose labels stand out of the panel by this much, at most this often.
BOX_SHRINK_3D = 0.9
BOX_SHRINK_TRIES_3D = 6

Coords = Callable[[Sequence[Vec3]], tuple[Array, ...]]


def _draw_lines(
    ax: Any,
    ref: Reference,
    traces: Sequence[Trace],
    styles: LineStyles,
    coords: Coords,
    reference_coords: Coords | None = None,
) -> None:
    """Every trace in its style, the reference and the waypoints, in one panel.

    ``coords`` maps NED points to the panel's coordinate arrays (x, y, and z in 3-D);
    ``reference_coords``, when given, maps the reference line instead (the profile densifies
    it). The order on the page is the styles' zorders, not the drawing order.
    """
    for tr in traces:
        ax.plot(*coords(tr.pos_ned_m), **styles(tr.label))
    if ref.line_ned_m:
        ax.plot(*(reference_coords or coords)(ref.line_ned_m), **reference_style(ref.label))
    if ref.waypoints_ned_m:
        ax.plot(*coords(ref.waypoints_ned_m), **waypoint_style())


def _close_corners(corners: Sequence[Corner], apart_m: float) -> list[list[Corner]]:
    """``corners`` in runs of consecutive ones less than ``apart_m`` from the run's first."""
    groups: list[list[Corner]] = []
    for c in corners:
        if groups and math.dist(groups[-1][0].pos_ned_m, c.pos_ned_m) < apart_m:
            groups[-1].append(c)
        else:
            groups.append([c])
    return groups


def draw_3d(ax: Any, ref: Reference, traces: Sequence[Trace], styles: LineStyles) -> None:
    """The 3-D view: east, north, up on one scale.

    ``ax`` must have been made with ``computed_zorder=False``, or mplot3d reorders the lines
    by depth and ignores the styles' drawing order. Corners too near one another for two
    letters share one label.
    """
    _draw_lines(ax, ref, traces, styles, lambda p: tuple(enu(p).T))
    everything = [enu(t.pos_ned_m) for t in traces]
    if ref.line_ned_m:
        everything.append(enu(ref.line_ned_m))
    points = np.concatenate(everything) if everything else np.zeros((0, 3))
    widest_m = float(np.ptp(points, axis=0).max()) if len(points) else 0.0
    for group in _close_corners(ref.corners, LETTERS_APART_3D * widest_m):
        e, n, u = enu([group[0].pos_ned_m])[0]
        letters = ", ".join(c.letter for c in group)
        ax.text(e, n, u, f"  {letters}", fontweight="bold", zorder=MARK_ZORDER + 1)
    ax.set_xlabel(EAST_LABEL)
    ax.set_ylabel(NORTH_LABEL)
    ax.set_zlabel(UP_LABEL)
    ax.set_aspect("equal", adjustable="box")
    tidy_3d(ax, points)


def fill_panel_3d(fig: Any, ax: Any) -> float:
    """Scale the 3-D box of ``ax`` to fill its panel; returns the zoom.

    mplot3d draws into the largest square of its panel and sizes the box by its diagonal, so
    that any box fits in any view: the equal-scale box of a long, flat path (paper-abc: 18 x 6 x
    3 m) then takes a third of a wide panel. The zoom here scales the box (kept to one scale)
    until its projection in this view takes ``BOX_FILL_3D`` of the panel's width or height, then
    down until its tick and axis labels are inside the panel, and the lines and letters are
    drawn unclipped, past the square. Call it when every panel is drawn (it lays out the figure
    to learn the panel's size).
    """
    fig.draw_without_rendering()
    panel = ax.get_position(original=True)
    width_in, height_in = panel.width * fig.get_figwidth(), panel.height * fig.get_figheight()
    side_in = min(width_in, height_in)
    corners = np.array(
        [(x, y, z, 1.0) for x in ax.get_xlim3d() for y in ax.get_ylim3d() for z in ax.get_zlim3d()]
    )
    projected = corners @ np.asarray(ax.get_proj()).T
    px, py = projected[:, 0] / projected[:, 3], projected[:, 1] / projected[:, 3]
    # The projection's 2-D coordinates span ``viewLim`` across the square.
    used_w_in = float(np.ptp(px)) / ax.viewLim.width * side_in
    used_h_in = float(np.ptp(py)) / ax.viewLim.height * side_in
    zoom = min(
        MAX_BOX_ZOOM_3D,
        BOX_FILL_3D * width_in / max(used_w_in, 1e-9),
        BOX_FILL_3D * height_in / max(used_h_in, 1e-9),
    )
    zoom = max(zoom, 1.0)
    for artist in (*ax.get_lines(), *ax.texts):
        artist.set_clip_on(False)
    # The box alone is measured above; its tick and axis labels stand out of it by an amount
    # that depends on the view. Shrink until they are inside the panel too.
    box = ax.get_box_aspect()
    for _ in range(BOX_SHRINK_TRIES_3D):
        ax.set_box_aspect(box, zoom=zoom)
        if zoom <= 1.0:
            break
        fig.draw_without_rendering()
        if _labels_inside(fig, ax):
            break
        zoom = max(1.0, zoom * BOX_SHRINK_3D)
    return zoom


def _labels_inside(fig: Any, ax: Any) -> bool:
    """Whether the drawn tick labels and axis labels of the 3-D ``ax`` lie in its panel.

    The corner letters are left out: they sit at waypoints, inside the box, and mplot3d keeps
    their projected position only while drawing them.
    """
    panel = ax.get_position(original=True).transformed(fig.transFigure)
    texts = []
    for axis, (lo, hi) in zip(
        (ax.xaxis, ax.yaxis, ax.zaxis),
        (ax.get_xlim3d(), ax.get_ylim3d(), ax.get_zlim3d()),
        strict=True,
    ):
        a, b = min(lo, hi), max(lo, hi)
        texts += [t.label1 for t in axis.get_major_ticks() if a <= t.get_loc() <= b]
        texts.append(axis.label)
    for t in texts:
        if t.get_visible() and t.get_text().strip():
            e = t.get_window_extent()
            if e.x0 < panel.x0 or e.x1 > panel.x1 or e.y0 < panel.y0 or e.y1 > panel.y1:
                return False
    return True


def draw_plan(
    ax: Any,
    ref: Reference,
    traces: Sequence[Trace],
    styles: LineStyles,
    bins: int = TICK_BINS,
    letters: bool = True,
) -> None:
    """The plan view (xoy): east horizontal, north vertical, one scale.

    Each corner's letter sits outside the turn (``outward``), when ``letters``.
    """
    _draw_lines(ax, ref, traces, styles, lambda p: tuple(enu(p)[:, :2].T))
    for c in ref.corners if letters else ():
        e, n, _ = enu([c.pos_ned_m])[0]
        dx, dy = outward(c, ref.waypoints_ned_m or ref.line_ned_m)
        ax.annotate(
            c.letter,
            (e, n),
            xytext=(13 * dx, 13 * dy),
            textcoords="offset points",
            ha="center",
            va="center",
            **corner_text_style(),
        )
    ax.set_xlabel(EAST_LABEL)
    ax.set_ylabel(NORTH_LABEL)
    # Room for the letters outside the turns at the path's extremes.
    ax.margins(x=0.1, y=0.15)
    ax.set_aspect("equal", adjustable="datalim")
    tidy(ax, bins)


def draw_profile(
    ax: Any,
    along: AlongTrack,
    ref: Reference,
    traces: Sequence[Trace],
    styles: LineStyles,
    bins: int = TICK_BINS,
    letters: bool = True,
) -> None:
    """The profile view (xoz): along-track s horizontal, up vertical."""

    def reference(p: Sequence[Vec3]) -> tuple[Array, ...]:
        dense = densify(p)
        return (along.of(dense), -dense[:, 2])

    _draw_lines(
        ax, ref, traces, styles, lambda p: (along.of(p), enu(p)[:, 2]), reference_coords=reference
    )
    for c in ref.corners if letters else ():
        ax.annotate(
            c.letter,
            (c.s_m, -c.pos_ned_m[2]),
            xytext=(0, 9),
            textcoords="offset points",
            ha="center",
            va="bottom",
            **corner_text_style(),
        )
    ax.set_xlabel(ALONG_LABEL)
    ax.set_ylabel(UP_LABEL)
    ax.margins(x=0.03, y=0.12)
    tidy(ax, bins)


def draw_errors(
    ax: Any,
    series: Sequence[Series],
    styles: LineStyles,
    ylabel: str,
    corners: Sequence[Corner] = (),
    bins: int = TICK_BINS,
) -> None:
    """Error against time, one curve per series; each corner marked at its mean switch time."""
    from matplotlib.transforms import blended_transform_factory

    for s in series:
        ax.plot(s.times_s, s.values_m, **styles(s.label))
    switched = [c for c in corners if c.switch_times_s]
    if switched:
        lo, hi = ax.get_ylim()
        ax.set_ylim(lo, hi + 0.12 * (hi - lo))
    top = blended_transform_factory(ax.transData, ax.transAxes)
    for c in switched:
        t = sum(c.switch_times_s) / len(c.switch_times_s)
        ax.axvline(t, color="0.6", linewidth=0.7, linestyle=":", zorder=1)
        ax.text(t, 0.98, f" {c.letter}", transform=top, ha="left", va="top", fontweight="bold")
    ax.set_xlabel(TIME_LABEL)
    ax.set_ylabel(ylabel)
    tidy(ax, bins)
