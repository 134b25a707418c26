"""Figures of runs like the paper's Figs. 9-14 (Guo et al. 2023).

``compare --out`` writes an overview of a set of runs on one path (3-D view, plan view, profile
view and the following error against time, as Fig. 9) and a zoom per corner (plan, profile and
error around the switch, as Figs. 10-14); ``plot`` draws a ``watch --record`` file with the same
panels and styles through :func:`overview_figure`.

Axis convention, the same in every panel of every figure (local NED positions shown as east,
north and ``up = -down``, all in metres):

- 3-D view: east on x, north on y, up on z, one scale on all three.
- plan view (the paper's xoy): east horizontal, north vertical, one scale on both, as a map.
- profile view (the paper's xoz): along-track distance s horizontal, up vertical. s is the
  distance along the reference path from its first waypoint (``AlongTrack``: exact on the path,
  continuous off it). An axis fixed in the world (north or east) would fold each leg that runs
  across it into a point: paper-abc's last leg runs due east, most of climb-then-level due north;
  s shows every leg.

Styles: every method has its own colour (Okabe-Ito, readable with colour-blindness), line style
and width, the first drawn widest, so traces lying on one another all stay visible; the
reference is thin, dashed, black and drawn above them. Corners are lettered a, b, c ... in path
order, as in the paper and the README's tables, and shown with their angle θ.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from fplir_companion.errors import ConfigError
from fplir_companion.guidance.vec import Vec3
from fplir_companion.sim.experiments import Run

Array = npt.NDArray[np.float64]

#: Distance scale (m) over which the along-track axis blends the s of two nearby segments.
BLEND_M = 0.5
#: Smallest half-width of a corner zoom (m); it grows with the largest error at that corner.
ZOOM_HALF_WIDTH_M = 1.0
#: Smallest span of a zoom axis (m), so a straight leg does not become a degenerate panel.
ZOOM_MIN_SPAN_M = 0.2
#: At most this many tick intervals on an axis (overview; zooms use one fewer).
TICK_BINS = 5
#: Error shown before the first and after the last switch at a corner (s).
ZOOM_BEFORE_S = 5.0
ZOOM_AFTER_S = 15.0

EAST_LABEL = "east (m)"
NORTH_LABEL = "north (m)"
UP_LABEL = "up (m)"
ALONG_LABEL = "along-track s (m)"
TIME_LABEL = "time (s)"
REFERENCE_LABEL = "reference"
#: Above every method's trace.
REFERENCE_ZORDER = 10.0
METHOD_ZORDER = 2.0

_COLOURS = ("#0072B2", "#D55E00", "#009E73", "#CC79A7", "#E69F00", "#56B4E9", "#F0E442")
_LINESTYLES: tuple[Any, ...] = (
    "-",
    (0, (6.0, 1.5, 1.5, 1.5)),
    (0, (1.2, 1.2)),
    (0, (8.0, 1.5, 1.5, 1.5, 1.5, 1.5)),
)
_WIDEST = 3.2
_THINNEST = 1.6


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
class Corner:
    """An interior waypoint as the figures show it.

    Attributes
    ----------
    index:
        Waypoint index in the path (1 for the first corner), as in the run summary.
    letter:
        The paper's name of the corner: a, b, c ... in path order.
    angle_deg:
        θ between the two legs (180 when the path goes straight through).
    pos_ned_m:
        The waypoint.
    s_m:
        Its along-track distance.
    switch_times_s:
        When each run switched past it (runs that did).
    max_error_m:
        The largest following error of any run after the switch, or None.
    """

    index: int
    letter: str
    angle_deg: float
    pos_ned_m: Vec3
    s_m: float
    switch_times_s: tuple[float, ...] = ()
    max_error_m: float | None = None

    @property
    def name(self) -> str:
        """``corner b, 81°``: the title of its panels."""
        return f"corner {self.letter}, {self.angle_deg:.0f}°"


def corner_letter(index: int) -> str:
    """The letter of waypoint ``index`` (1-based): 1 → a, 26 → z, 27 → aa."""
    letters = ""
    n = index
    while n > 0:
        n, r = divmod(n - 1, 26)
        letters = chr(ord("a") + r) + letters
    return letters


class AlongTrack:
    """Along-track distance s (m) of any position, measured along a polyline.

    A position on the polyline gets its distance from the first vertex along it, so the profile
    view draws the reference undistorted, with a kink at each corner. A position off it gets the
    mean of its along-track distances on every segment (nearest point of each), weighted by the
    inverse square of its distance d to that segment and by ``exp(-(d - d_min) / BLEND_M)``:
    where one segment is much nearer than any other this is the nearest point's s, and a track
    cutting a corner moves smoothly from one leg's s to the next instead of jumping where its
    nearest point changes legs, as the nearest point alone would. The exponential keeps a
    position far from the path (a take-off below the first waypoint) on its nearest segment.
    """

    def __init__(self, points_ned_m: Sequence[Vec3]) -> None:
        raw = np.asarray(points_ned_m, dtype=float).reshape(-1, 3)
        keep = [0, *(i for i in range(1, len(raw)) if np.linalg.norm(raw[i] - raw[i - 1]) > 1e-9)]
        pts = raw[keep] if len(raw) else np.zeros((1, 3))
        if len(pts) == 1:
            pts = np.vstack((pts, pts + np.array([1e-9, 0.0, 0.0])))
        d = np.diff(pts, axis=0)
        self._lengths = np.linalg.norm(d, axis=1)
        self._starts = pts[:-1]
        self._units = d / self._lengths[:, None]
        cumulative = np.concatenate([[0.0], np.cumsum(self._lengths)])
        self._s0 = cumulative[:-1]
        self.vertex_s_m: tuple[float, ...] = tuple(float(x) for x in cumulative)
        self.length_m = float(cumulative[-1])

    def of(self, points_ned_m: Sequence[Vec3] | Array) -> Array:
        """s of each position (m)."""
        p = np.asarray(points_ned_m, dtype=float).reshape(-1, 3)
        rows = max(1, 200_000 // len(self._lengths))
        if len(p) > rows:
            return np.concatenate([self._of(p[i : i + rows]) for i in range(0, len(p), rows)])
        return self._of(p)

    def _of(self, p: Array) -> Array:
        rel = p[:, None, :] - self._starts[None, :, :]
        t = np.clip(np.einsum("nmk,mk->nm", rel, self._units), 0.0, self._lengths)
        foot = self._starts[None, :, :] + t[:, :, None] * self._units[None, :, :]
        dist2 = np.sum((p[:, None, :] - foot) ** 2, axis=2)
        excess = np.sqrt(dist2) - np.sqrt(dist2.min(axis=1, keepdims=True))
        weight = np.exp(-excess / BLEND_M) / (dist2 + 1e-18)
        s: Array = np.sum(weight * (self._s0 + t), axis=1) / np.sum(weight, axis=1)
        return s


def simplify(points_ned_m: Sequence[Vec3], tolerance_m: float) -> list[Vec3]:
    """The vertices of ``points_ned_m`` (a dense track) that keep it within ``tolerance_m``.

    Ramer-Douglas-Peucker: the along-track axis of a recording, whose path is known only as the
    dense sequence of projections P', needs the corners, not every sample.
    """
    pts = np.asarray(points_ned_m, dtype=float).reshape(-1, 3)
    if len(pts) <= 2:
        return [(float(x), float(y), float(z)) for x, y, z in pts]
    keep = np.zeros(len(pts), dtype=bool)
    keep[0] = keep[-1] = True
    stack = [(0, len(pts) - 1)]
    while stack:
        i, j = stack.pop()
        if j <= i + 1:
            continue
        a, b = pts[i], pts[j]
        ab = b - a
        span = float(np.linalg.norm(ab))
        mid = pts[i + 1 : j]
        if span < 1e-9:
            dist = np.linalg.norm(mid - a, axis=1)
        else:
            dist = np.linalg.norm(np.cross(mid - a, ab / span), axis=1)
        k = int(np.argmax(dist))
        if dist[k] > tolerance_m:
            keep[i + 1 + k] = True
            stack += [(i, i + 1 + k), (i + 1 + k, j)]
    return [(float(x), float(y), float(z)) for x, y, z in pts[keep]]


def densify(points_ned_m: Sequence[Vec3], step_m: float = 0.02) -> Array:
    """The polyline through ``points_ned_m`` sampled every ``step_m`` or closer (N x 3)."""
    pts = np.asarray(points_ned_m, dtype=float).reshape(-1, 3)
    parts = [pts[:1]]
    for a, b in itertools.pairwise(pts):
        n = max(1, math.ceil(float(np.linalg.norm(b - a)) / step_m))
        parts.append(a + np.linspace(0.0, 1.0, n + 1)[1:, None] * (b - a))
    return np.concatenate(parts)


def pyplot() -> Any:
    """matplotlib's pyplot on the file-only Agg backend.

    Raises
    ------
    ConfigError
        Naming ``--out`` when matplotlib is not installed: plotting is the optional ``plot``
        extra, which the service on the robot does without.
    """
    try:
        import matplotlib
    except ModuleNotFoundError:
        raise ConfigError(
            "--out", "", "figures need matplotlib: pip install 'fplir-companion[plot]'"
        ) from None
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def method_style(i: int, n: int) -> dict[str, Any]:
    """Line properties of the ``i``-th of ``n`` traces: colour, style, width (widest first)."""
    width = _WIDEST if n <= 1 else _WIDEST - (_WIDEST - _THINNEST) * i / (n - 1)
    return {
        "color": _COLOURS[i % len(_COLOURS)],
        "linestyle": _LINESTYLES[i % len(_LINESTYLES)],
        "linewidth": width,
        "zorder": METHOD_ZORDER + 0.01 * i,
        "solid_capstyle": "butt",
        "dash_capstyle": "butt",
    }


def reference_style(label: str = REFERENCE_LABEL) -> dict[str, Any]:
    """Line properties of the reference path: thin, dashed, black, above every trace."""
    return {
        "color": "black",
        "linestyle": (0, (4.0, 2.0)),
        "linewidth": 0.9,
        "zorder": REFERENCE_ZORDER,
        "label": label,
    }


def _tidy(ax: Any, bins: int) -> None:
    """At most ``bins`` tick intervals per axis, no offset notation, a light grid."""
    from matplotlib.ticker import MaxNLocator, ScalarFormatter

    for axis in (ax.xaxis, ax.yaxis):
        axis.set_major_locator(MaxNLocator(nbins=bins, steps=[1, 2, 2.5, 5, 10], min_n_ticks=3))
        axis.set_major_formatter(ScalarFormatter(useOffset=False))
    ax.tick_params(labelsize="small")
    ax.grid(True, linewidth=0.5, alpha=0.6)


def _tidy_3d(ax: Any, enu: Array) -> None:
    """3-D ticks and view: an axis gets tick intervals in proportion to its share of the
    equal-scale box (one tick when it is under a tenth of the widest, where labels would
    collide), and the view looks across the longer horizontal axis."""
    from matplotlib.ticker import FixedLocator, MaxNLocator, ScalarFormatter

    spans = np.ptp(enu, axis=0) if len(enu) else np.ones(3)
    widest = max(float(spans.max()), 1e-9)
    for axis, span, column in zip((ax.xaxis, ax.yaxis, ax.zaxis), spans, range(3), strict=True):
        share = float(span) / widest
        if share < 0.1 and len(enu):
            mid = float(enu[:, column].min() + enu[:, column].max()) / 2.0
            step = 10.0 ** math.floor(math.log10(max(float(span), 1e-3)))
            axis.set_major_locator(FixedLocator([round(mid / step) * step]))
        else:
            bins = max(1, min(TICK_BINS - 2, round((TICK_BINS - 2) * share)))
            axis.set_major_locator(MaxNLocator(nbins=bins, steps=[1, 2, 2.5, 5, 10], min_n_ticks=2))
        axis.set_major_formatter(ScalarFormatter(useOffset=False))
    ax.tick_params(labelsize="small")
    for axis in (ax.xaxis, ax.yaxis, ax.zaxis):
        axis.labelpad = 6
    ax.view_init(elev=28.0, azim=-62.0 if spans[0] >= spans[1] else -28.0)


def _enu(points: Sequence[Vec3] | Array) -> Array:
    """Columns east, north, up of NED rows."""
    p = np.asarray(points, dtype=float).reshape(-1, 3)
    return np.column_stack((p[:, 1], p[:, 0], -p[:, 2]))


def _outward(corner: Corner, reference: Sequence[Vec3] | None) -> tuple[float, float]:
    """Unit plan-view direction away from the inside of ``corner`` (where its letter goes)."""
    default = (0.71, 0.71)
    if reference is None or len(reference) < 3:
        return default
    enu = _enu(reference)
    v = _enu([corner.pos_ned_m])[0]
    k = int(np.argmin(np.linalg.norm(enu - v, axis=1)))
    if k == 0 or k == len(enu) - 1:
        return default
    inside = (enu[k - 1, :2] - v[:2]) / max(float(np.linalg.norm(enu[k - 1, :2] - v[:2])), 1e-9)
    inside += (enu[k + 1, :2] - v[:2]) / max(float(np.linalg.norm(enu[k + 1, :2] - v[:2])), 1e-9)
    h = float(np.linalg.norm(inside))
    if h < 1e-6:
        return default
    return (-float(inside[0]) / h, -float(inside[1]) / h)


def _legend(ax: Any, where: str) -> None:
    """The panel's legend: ``below`` the axes (clear of the data) or at a matplotlib ``loc``."""
    if where == "below":
        n = len(ax.get_legend_handles_labels()[1])
        ax.legend(
            fontsize="small",
            loc="upper center",
            bbox_to_anchor=(0.5, -0.15),
            ncols=n if n <= 4 else math.ceil(n / 2),
            frameon=False,
            handlelength=3.0,
        )
    else:
        ax.legend(fontsize="small", loc=where, framealpha=0.85, handlelength=3.0)


def _draw_lines(
    ax: Any,
    reference_ned_m: Sequence[Vec3] | None,
    traces: Sequence[Trace],
    reference_label: str,
    coords: Callable[[Sequence[Vec3]], tuple[Array, ...]],
    reference_coords: Callable[[Sequence[Vec3]], tuple[Array, ...]] | None = None,
) -> None:
    """Every trace in its method's style, then the reference above them, in one panel.

    ``coords`` maps NED points to the panel's coordinate arrays (x, y, and z in 3-D);
    ``reference_coords``, when given, maps the reference instead (the profile densifies it).
    One home for the drawing order and the styles, so every view shows them alike.
    """
    for i, tr in enumerate(traces):
        ax.plot(*coords(tr.pos_ned_m), label=tr.label, **method_style(i, len(traces)))
    if reference_ned_m:
        ax.plot(*(reference_coords or coords)(reference_ned_m), **reference_style(reference_label))


def draw_3d(
    ax: Any,
    reference_ned_m: Sequence[Vec3] | None,
    traces: Sequence[Trace],
    corners: Sequence[Corner] = (),
    reference_label: str = REFERENCE_LABEL,
) -> None:
    """The 3-D view: east, north, up on one scale, every trace, the reference on top.

    ``ax`` must have been made with ``computed_zorder=False``, or mplot3d reorders the lines
    by depth and hides the reference under the traces.
    """
    _draw_lines(ax, reference_ned_m, traces, reference_label, lambda p: tuple(_enu(p).T))
    for c in corners:
        e, n, u = _enu([c.pos_ned_m])[0]
        ax.text(e, n, u, f"  {c.letter}", fontweight="bold", zorder=REFERENCE_ZORDER + 1)
    ax.set_xlabel(EAST_LABEL)
    ax.set_ylabel(NORTH_LABEL)
    ax.set_zlabel(UP_LABEL)
    ax.set_aspect("equal", adjustable="box")
    everything = [_enu(t.pos_ned_m) for t in traces]
    if reference_ned_m:
        everything.append(_enu(reference_ned_m))
    _tidy_3d(ax, np.concatenate(everything) if everything else np.zeros((0, 3)))
    _legend(ax, "upper left")


def draw_plan(
    ax: Any,
    reference_ned_m: Sequence[Vec3] | None,
    traces: Sequence[Trace],
    corners: Sequence[Corner] = (),
    reference_label: str = REFERENCE_LABEL,
    bins: int = TICK_BINS,
    legend: str = "best",
) -> None:
    """The plan view (xoy): east horizontal, north vertical, one scale, the reference on top."""
    _draw_lines(ax, reference_ned_m, traces, reference_label, lambda p: tuple(_enu(p)[:, :2].T))
    for c in corners:
        e, n, _ = _enu([c.pos_ned_m])[0]
        dx, dy = _outward(c, reference_ned_m)
        ax.annotate(
            c.letter,
            (e, n),
            xytext=(12 * dx, 12 * dy),
            textcoords="offset points",
            ha="center",
            va="center",
            fontweight="bold",
            zorder=REFERENCE_ZORDER + 1,
            bbox={"boxstyle": "round,pad=0.15", "facecolor": "white", "edgecolor": "none"},
        )
    ax.set_xlabel(EAST_LABEL)
    ax.set_ylabel(NORTH_LABEL)
    ax.margins(0.1)
    ax.set_aspect("equal", adjustable="datalim")
    _tidy(ax, bins)
    _legend(ax, legend)


def draw_profile(
    ax: Any,
    along: AlongTrack,
    reference_ned_m: Sequence[Vec3] | None,
    traces: Sequence[Trace],
    corners: Sequence[Corner] = (),
    reference_label: str = REFERENCE_LABEL,
    bins: int = TICK_BINS,
    legend: str = "best",
) -> None:
    """The profile view (xoz): along-track s horizontal, up vertical, the reference on top."""

    def reference(p: Sequence[Vec3]) -> tuple[Array, ...]:
        dense = densify(p)
        return (along.of(dense), -dense[:, 2])

    _draw_lines(
        ax,
        reference_ned_m,
        traces,
        reference_label,
        lambda p: (along.of(p), _enu(p)[:, 2]),
        reference,
    )
    for c in corners:
        ax.annotate(
            c.letter,
            (c.s_m, -c.pos_ned_m[2]),
            xytext=(0, 10),
            textcoords="offset points",
            ha="center",
            va="bottom",
            fontweight="bold",
            zorder=REFERENCE_ZORDER + 1,
        )
    ax.set_xlabel(ALONG_LABEL)
    ax.set_ylabel(UP_LABEL)
    ax.margins(x=0.03, y=0.1)
    _tidy(ax, bins)
    _legend(ax, legend)


def draw_errors(
    ax: Any,
    series: Sequence[Series],
    ylabel: str,
    corners: Sequence[Corner] = (),
    bins: int = TICK_BINS,
    legend: str = "upper right",
) -> None:
    """Error against time, one curve per series; each corner marked at its mean switch time."""
    from matplotlib.transforms import blended_transform_factory

    for i, s in enumerate(series):
        ax.plot(s.times_s, s.values_m, label=s.label, **method_style(i, len(series)))
    if corners:
        lo, hi = ax.get_ylim()
        ax.set_ylim(lo, hi + 0.1 * (hi - lo))
    top = blended_transform_factory(ax.transData, ax.transAxes)
    for c in corners:
        if c.switch_times_s:
            t = sum(c.switch_times_s) / len(c.switch_times_s)
            ax.axvline(t, color="0.6", linewidth=0.7, linestyle=":", zorder=1)
            ax.text(t, 0.98, f" {c.letter}", transform=top, ha="left", va="top", fontweight="bold")
    ax.set_xlabel(TIME_LABEL)
    ax.set_ylabel(ylabel)
    _tidy(ax, bins)
    _legend(ax, legend)


def overview_figure(
    title: str,
    reference_ned_m: Sequence[Vec3] | None,
    traces: Sequence[Trace],
    errors: Sequence[Series],
    along: AlongTrack,
    corners: Sequence[Corner] = (),
    error_label: str = "following error (m)",
    error_title: str = "following error",
    reference_label: str = REFERENCE_LABEL,
) -> Any:
    """The four-panel overview (Fig. 9): 3-D, plan (xoy), profile (xoz), error against time.

    Axes in ``fig.axes`` order: 3-D, plan, profile, error.
    """
    plt = pyplot()
    fig = plt.figure(figsize=(13, 10), layout="constrained")
    ax3 = fig.add_subplot(2, 2, 1, projection="3d", computed_zorder=False)
    axp = fig.add_subplot(2, 2, 2)
    axs = fig.add_subplot(2, 2, 3)
    axe = fig.add_subplot(2, 2, 4)
    draw_3d(ax3, reference_ned_m, traces, corners, reference_label)
    ax3.set_title("3-D view")
    draw_plan(axp, reference_ned_m, traces, corners, reference_label)
    axp.set_title("plan view (xoy)")
    draw_profile(axs, along, reference_ned_m, traces, corners, reference_label)
    axs.set_title("profile view (xoz)")
    draw_errors(axe, errors, error_label, corners)
    axe.set_title(error_title)
    fig.suptitle(title)
    return fig


def zoom_limits(lo: float, hi: float, min_span: float, margin: float = 0.08) -> tuple[float, float]:
    """``lo..hi`` widened by ``margin`` of its span each side, then to ``min_span`` about its middle."""
    span = hi - lo
    lo, hi = lo - margin * span, hi + margin * span
    if hi - lo < min_span:
        mid = (lo + hi) / 2.0
        lo, hi = mid - min_span / 2.0, mid + min_span / 2.0
    return (lo, hi)


def zoom_half_width_m(corner: Corner) -> float:
    """Half-width of a corner's zoom (m): ``ZOOM_HALF_WIDTH_M``, or 4x its worst error if more."""
    return max(ZOOM_HALF_WIDTH_M, 4.0 * (corner.max_error_m or 0.0))


def _bounds(
    x: Array, y: Array, keep: npt.NDArray[np.bool_], fallback: tuple[float, float]
) -> Array:
    if not keep.any():
        return np.array([fallback[0], fallback[0], fallback[1], fallback[1]])
    return np.array([x[keep].min(), x[keep].max(), y[keep].min(), y[keep].max()])


def corner_figure(
    title: str,
    reference_ned_m: Sequence[Vec3],
    traces: Sequence[Trace],
    errors: Sequence[Series],
    along: AlongTrack,
    corner: Corner,
    error_label: str = "following error (m)",
) -> Any:
    """The zoom on one corner (Figs. 10-14): plan (xoy), profile (xoz), error around the switch.

    Limits come from the reference and the traces near the corner (within
    ``zoom_half_width_m`` of it) with a margin and a span of at least ``ZOOM_MIN_SPAN_M``; the
    plan view keeps one scale and is at most 2:1, so a straight leg is a line across a panel.
    Axes in ``fig.axes`` order: plan, profile, error.
    """
    plt = pyplot()
    fig, (axp, axs, axe) = plt.subplots(1, 3, figsize=(15, 5.4), layout="constrained")
    bins = TICK_BINS - 1
    half = zoom_half_width_m(corner)
    ned = np.concatenate(
        [densify(reference_ned_m), *(np.asarray(t.pos_ned_m, float).reshape(-1, 3) for t in traces)]
    )
    enu = _enu(ned)
    ce, cn, cu = _enu([corner.pos_ned_m])[0]

    draw_plan(axp, reference_ned_m, traces, (), bins=bins, legend="below")
    near = (np.abs(enu[:, 0] - ce) <= half) & (np.abs(enu[:, 1] - cn) <= half)
    x0, x1, y0, y1 = _bounds(enu[:, 0], enu[:, 1], near, (ce, cn))
    xlim = zoom_limits(x0, x1, ZOOM_MIN_SPAN_M)
    ylim = zoom_limits(y0, y1, max(ZOOM_MIN_SPAN_M, 0.5 * (xlim[1] - xlim[0])))
    xlim = zoom_limits(*xlim, 0.5 * (ylim[1] - ylim[0]), margin=0.0)
    axp.set_xlim(*xlim)
    axp.set_ylim(*ylim)
    axp.set_aspect("equal", adjustable="box")
    axp.plot([ce], [cn], "o", color="black", markersize=3.5, zorder=REFERENCE_ZORDER)
    axp.set_title(f"{corner.name}: plan view (xoy)")

    draw_profile(axs, along, reference_ned_m, traces, (), bins=bins, legend="below")
    s = along.of(ned)
    near = (np.abs(s - corner.s_m) <= half) & (
        np.linalg.norm(ned - np.asarray(corner.pos_ned_m), axis=1) <= 2.0 * half
    )
    _, _, y0, y1 = _bounds(s, enu[:, 2], near, (corner.s_m, cu))
    axs.set_xlim(corner.s_m - half, corner.s_m + half)
    axs.set_ylim(*zoom_limits(y0, y1, ZOOM_MIN_SPAN_M))
    axs.plot([corner.s_m], [cu], "o", color="black", markersize=3.5, zorder=REFERENCE_ZORDER)
    axs.set_title(f"{corner.name}: profile view (xoz)")

    shown = list(errors)
    if corner.switch_times_s:
        t0 = min(corner.switch_times_s) - ZOOM_BEFORE_S
        t1 = max(corner.switch_times_s) + ZOOM_AFTER_S
        shown = []
        for e in errors:
            sel = [j for j, t in enumerate(e.times_s) if t0 <= t <= t1]
            shown.append(Series(e.label, [e.times_s[j] for j in sel], [e.values_m[j] for j in sel]))
    draw_errors(axe, shown, error_label, [corner], bins=bins, legend="below")
    if corner.switch_times_s:
        axe.set_xlim(t0, t1)
    axe.set_ylim(bottom=0.0)
    axe.set_title(f"{corner.name}: following error")
    fig.suptitle(title)
    return fig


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


def _traces(runs: Sequence[Run]) -> list[Trace]:
    return [Trace(r.params.method, r.pos_ned_m) for r in runs]


def _errors(runs: Sequence[Run]) -> list[Series]:
    return [Series(r.params.method, r.times_s, r.errors_m) for r in runs]


def _runs_panels(
    runs: Sequence[Run],
) -> tuple[str, Sequence[Vec3], list[Trace], list[Series], AlongTrack]:
    """What every figure of ``runs`` shows: title, reference, traces, errors, along-track axis."""
    return (
        _runs_title(runs),
        runs[0].path.waypoints_ned_m,
        _traces(runs),
        _errors(runs),
        runs_along(runs),
    )


def runs_overview(runs: Sequence[Run]) -> Any:
    """The overview figure of ``runs`` (one path, one speed, any methods)."""
    return overview_figure(*_runs_panels(runs), runs_corners(runs))


def runs_corner(runs: Sequence[Run], corner: Corner) -> Any:
    """The zoom figure of ``runs`` at ``corner`` (one of ``runs_corners(runs)``)."""
    return corner_figure(*_runs_panels(runs), corner)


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
