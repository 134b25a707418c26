"""The figures of ``compare --out`` and ``plot``: their structure, not their pixels.

Every figure has one legend (the figure's, naming every method and the reference once) and no
panel legend; the method of interest (``improved``, the flown track in ``plot``) is the widest
line and drawn on top, the reference thin, dashed and black, above the other methods and beneath
it; the 3-D and plan views keep one scale; every panel uses the same east/north/up (or
along-track/up) axes in metres; corners are lettered a, b, c ... with their angle, their zoom
limits hold the data near the corner with a span that does not collapse; no axis carries more
than a handful of ticks, and no two texts of a figure (tick labels, axis labels, titles, corner
letters, legend) overlap once drawn. ``plot --path`` marks the waypoints and letters the corners.
Figures are built on kinematic runs (fast) and drawn with Agg.
"""

from __future__ import annotations

import itertools
import math
import re
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest

matplotlib = pytest.importorskip("matplotlib")
matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from fplir_companion.files.pathfile import default_path_file, load_path  # noqa: E402
from fplir_companion.guidance.params import method_params  # noqa: E402
from fplir_companion.guidance.path import WaypointPath  # noqa: E402
from fplir_companion.plotting import figures, geometry, style  # noqa: E402
from fplir_companion.plotting.panels import Series  # noqa: E402
from fplir_companion.sim.experiments import Run, simulate_kinematic  # noqa: E402

#: Each figure renders flights of several methods: seconds, so ``make check`` leaves them out.
pytestmark = pytest.mark.slow

METHODS = ("traditional", "paper", "improved")
OTHERS = ("traditional", "paper")
FOCUS = "improved"
#: A level path: straight through at b (180°), a right angle at a, a hairpin-like 30° at c.
LEVEL = WaypointPath(
    "level",
    (
        (0.0, 0.0, -2.0),
        (6.0, 0.0, -2.0),
        (6.0, 4.0, -2.0),
        (6.0, 8.0, -2.0),
        (0.0, 8.0 + 6.0 * math.tan(math.radians(30.0)), -2.0),
    ),
)
SPATIAL = {"east (m)", "north (m)", "up (m)", "along-track s (m)"}
MAX_TICKS = style.TICK_BINS + 1
LEGEND = [*METHODS, "reference", "waypoints"]


def _runs(path: WaypointPath, speed: float = 0.5) -> list[Run]:
    return [simulate_kinematic(path, method_params(m, speed)) for m in METHODS]


@pytest.fixture(scope="module")
def abc_runs() -> list[Run]:
    return _runs(load_path(default_path_file()))


@pytest.fixture(scope="module")
def level_runs() -> list[Run]:
    return _runs(LEVEL)


@pytest.fixture
def overview(abc_runs: list[Run]) -> Iterator[Any]:
    fig = figures.runs_overview(abc_runs)
    fig.canvas.draw()
    yield fig
    plt.close(fig)


def _corner_figs(runs: list[Run]) -> Iterator[tuple[geometry.Corner, Any]]:
    for c in figures.runs_corners(runs):
        fig = figures.runs_corner(runs, c)
        fig.canvas.draw()
        try:
            yield c, fig
        finally:
            plt.close(fig)


def _recording_figure(run: Run, path: WaypointPath | None) -> Any:
    """The ``plot`` figure of one vehicle that flew ``run``, with or without its path file."""
    fig = figures.recording_figure(
        "fplir1: flight.jsonl",
        "fplir1",
        run.pos_ned_m,
        [
            Series("cross-track d_e", run.times_s, [o.d_e_m for o in run.outputs]),
            Series("vertical h_e", run.times_s, [o.h_e_m for o in run.outputs]),
        ],
        [o.proj_ned_m for o in run.outputs],
        path,
    )
    fig.canvas.draw()
    return fig


def _legend(fig: Any) -> list[str]:
    """The texts of the figure's one legend; no panel has its own."""
    assert len(fig.legends) == 1
    assert all(ax.get_legend() is None for ax in fig.axes)
    return [t.get_text() for t in fig.legends[0].get_texts()]


def _lines(ax: Any) -> dict[str, Any]:
    return {ln.get_label(): ln for ln in ax.get_lines()}


def _visible_ticks(axis: Any, lo: float, hi: float) -> list[float]:
    a, b = min(lo, hi), max(lo, hi)
    eps = 1e-9 * max(1.0, abs(a), abs(b))
    return [t for t in axis.get_majorticklocs() if a - eps <= t <= b + eps]


def _axes_limits(ax: Any) -> list[tuple[Any, tuple[float, float]]]:
    if ax.name == "3d":
        return [
            (ax.xaxis, ax.get_xlim3d()),
            (ax.yaxis, ax.get_ylim3d()),
            (ax.zaxis, ax.get_zlim3d()),
        ]
    return [(ax.xaxis, ax.get_xlim()), (ax.yaxis, ax.get_ylim())]


def _drawn_texts(fig: Any) -> list[Any]:
    """Every text the figure shows: tick labels of the ticks inside the limits (the others are
    not drawn), axis labels, titles, texts and annotations of the panels, title, legend."""
    texts = []
    for ax in fig.axes:
        for axis, (lo, hi) in _axes_limits(ax):
            a, b = min(lo, hi), max(lo, hi)
            eps = 1e-9 * max(1.0, abs(a), abs(b))
            for tick in axis.get_major_ticks():
                if a - eps <= tick.get_loc() <= b + eps:
                    texts += [tick.label1, tick.label2]
            texts.append(axis.label)
        texts += [ax.title, *ax.texts]
    texts.append(fig._suptitle)
    texts += fig.legends[0].get_texts() if fig.legends else []
    return [t for t in texts if t and t.get_visible() and t.get_text().strip()]


def _extent(t: Any, renderer: Any) -> Any:
    """Where ``t`` was drawn. A 3-D text keeps its projected position only while mplot3d draws
    it: it is projected here as mplot3d does."""
    if not hasattr(t, "get_position_3d"):
        return t.get_window_extent(renderer)
    ax = t.axes
    x, y, z = t.get_position_3d()
    p = np.asarray(ax.get_proj()) @ np.array([x, y, z, 1.0])
    xy = t.get_position()
    t.set_position((p[0] / p[3], p[1] / p[3]))
    try:
        return t.get_window_extent(renderer)
    finally:
        t.set_position(xy)


def _assert_no_text_overlaps(fig: Any) -> None:
    renderer = fig.canvas.get_renderer()
    boxes = [(t.get_text(), _extent(t, renderer)) for t in _drawn_texts(fig)]
    page = fig.bbox
    for text, box in boxes:
        assert page.x0 <= box.x0 and box.x1 <= page.x1, (text, box.bounds)
        assert page.y0 <= box.y0 and box.y1 <= page.y1, (text, box.bounds)
    assert len(boxes) > 20
    for (ta, a), (tb, b) in itertools.combinations(boxes, 2):
        # One pixel of slack each side: touching is not overlapping.
        a1 = a.expanded(1.0, 1.0).padded(-1.0)
        b1 = b.expanded(1.0, 1.0).padded(-1.0)
        assert not a1.overlaps(b1), f"{ta!r} at {a.bounds} overlaps {tb!r} at {b.bounds}"


def _assert_focus_on_top(ax: Any, focus: str, others: tuple[str, ...]) -> None:
    lines = _lines(ax)
    top = lines[focus]
    assert top.get_zorder() > max((lines[m].get_zorder() for m in others), default=-math.inf)
    assert top.get_linewidth() > max((lines[m].get_linewidth() for m in others), default=-math.inf)
    if "reference" in lines:
        assert top.get_zorder() > lines["reference"].get_zorder()


# ------------------------------------------------------------------------------- overview


def test_overview_has_one_legend_naming_every_line(overview: Any) -> None:
    assert [ax.name for ax in overview.axes] == ["3d", "rectilinear", "rectilinear", "rectilinear"]
    assert _legend(overview) == LEGEND


def test_the_method_of_interest_is_widest_and_on_top(overview: Any) -> None:
    for ax in overview.axes:
        _assert_focus_on_top(ax, FOCUS, OTHERS)
    widths = {m: _lines(overview.axes[1])[m].get_linewidth() for m in METHODS}
    assert max(widths, key=lambda m: widths[m]) == FOCUS


def test_reference_is_above_the_other_methods_and_beneath_the_one_of_interest(
    overview: Any,
) -> None:
    ax3, axp, axs, _ = overview.axes
    assert ax3.computed_zorder is False  # else mplot3d sorts by depth and ignores zorder
    for ax in (ax3, axp, axs):
        lines = _lines(ax)
        ref = lines["reference"]
        assert max(lines[m].get_zorder() for m in OTHERS) < ref.get_zorder()
        assert ref.get_zorder() < lines[FOCUS].get_zorder()
        assert ref.get_color() == "black" and ref.get_linewidth() < 1.5
        assert ref.get_linestyle() not in ("-", "solid")
        assert ref.get_linewidth() < min(lines[m].get_linewidth() for m in METHODS)


def test_methods_are_told_apart_by_colour_style_and_width(overview: Any) -> None:
    styles = style.LineStyles(METHODS)
    assert len({str(styles(m)["linestyle"]) for m in METHODS}) == len(METHODS)
    for ax in overview.axes:
        lines = [_lines(ax)[m] for m in METHODS]
        assert len({ln.get_color() for ln in lines}) == len(METHODS)
        assert len({ln.get_linewidth() for ln in lines}) == len(METHODS)


def test_a_method_keeps_its_style_whatever_the_others() -> None:
    a = style.LineStyles(["traditional", "paper", "improved"])
    b = style.LineStyles(["paper", "improved", "auto"])
    assert a("paper")["color"] == b("paper")["color"]
    assert a("improved") == b("improved")
    assert style.LineStyles(["traditional", "paper"]).focus is None
    other = style.LineStyles(["x", "y"], focus="x")
    assert other("x")["zorder"] == style.FOCUS_ZORDER > other("y")["zorder"]


def test_3d_and_plan_views_keep_one_scale(overview: Any) -> None:
    ax3, axp, _, _ = overview.axes
    assert axp.get_aspect() == 1.0
    assert ax3.get_aspect() == "equal"
    spans = np.array([np.ptp(ax3.get_xlim3d()), np.ptp(ax3.get_ylim3d()), np.ptp(ax3.get_zlim3d())])
    box = np.asarray(ax3.get_box_aspect())
    assert box / box.max() == pytest.approx(spans / spans.max(), rel=1e-6)


def test_the_3d_view_is_the_largest(overview: Any) -> None:
    """The 3-D view has the largest panel, and its path is drawn wider than the plan view's."""
    ax3, axp, _, _ = overview.axes
    renderer = overview.canvas.get_renderer()

    def extent(ax: Any) -> tuple[float, float]:
        boxes = [ln.get_window_extent(renderer) for ln in ax.get_lines()]
        x0, y0 = min(b.x0 for b in boxes), min(b.y0 for b in boxes)
        x1, y1 = max(b.x1 for b in boxes), max(b.y1 for b in boxes)
        return (x1 - x0, y1 - y0)

    (w3, _), (wp, _) = extent(ax3), extent(axp)
    assert w3 > 1.2 * wp
    panel3, panelp = ax3.get_position(original=True), axp.get_position(original=True)
    assert panel3.width * panel3.height > 1.5 * panelp.width * panelp.height


def test_axis_labels_are_one_convention(overview: Any) -> None:
    ax3, axp, axs, axe = overview.axes
    assert (ax3.get_xlabel(), ax3.get_ylabel(), ax3.get_zlabel()) == (
        "east (m)",
        "north (m)",
        "up (m)",
    )
    assert (axp.get_xlabel(), axp.get_ylabel()) == ("east (m)", "north (m)")
    assert (axs.get_xlabel(), axs.get_ylabel()) == ("along-track s (m)", "up (m)")
    assert (axe.get_xlabel(), axe.get_ylabel()) == ("time (s)", "following error (m)")


def test_overview_ticks_are_bounded(overview: Any) -> None:
    ax3 = overview.axes[0]
    for axis, lim in _axes_limits(ax3):
        assert 1 <= len(_visible_ticks(axis, *lim)) <= MAX_TICKS
    for ax in overview.axes[1:]:
        assert 2 <= len(_visible_ticks(ax.xaxis, *ax.get_xlim())) <= MAX_TICKS
        assert 2 <= len(_visible_ticks(ax.yaxis, *ax.get_ylim())) <= MAX_TICKS


def test_overview_texts_do_not_overlap(overview: Any) -> None:
    _assert_no_text_overlaps(overview)


def test_texts_do_not_overlap_on_a_thin_path_with_a_short_segment() -> None:
    """short-segment: a 0.3 m side-step (corners a and b 0.3 m apart) on a 12 m leg, a box
    0.3 m wide: the 3-D letters and the labels of an axis seen end-on crowd there."""
    runs = _runs(load_path(default_path_file().with_name("short-segment.toml")))
    fig = figures.runs_overview(runs)
    try:
        fig.canvas.draw()
        _assert_no_text_overlaps(fig)
        assert "  a, b" in {t.get_text() for t in fig.axes[0].texts}
    finally:
        plt.close(fig)


def test_3d_labels_stay_in_their_panel(overview: Any) -> None:
    """The box is scaled past mplot3d's square; its tick and axis labels stay in the panel."""
    ax3 = overview.axes[0]
    panel = ax3.get_position(original=True).transformed(overview.transFigure)
    renderer = overview.canvas.get_renderer()
    texts = [
        t
        for axis, (lo, hi) in _axes_limits(ax3)
        for t in [
            *(
                k.label1
                for k in axis.get_major_ticks()
                if min(lo, hi) <= k.get_loc() <= max(lo, hi)
            ),
            axis.label,
        ]
    ]
    assert len(texts) >= 6
    for t in texts:
        e = t.get_window_extent(renderer)
        assert panel.x0 <= e.x0 and e.x1 <= panel.x1, t.get_text()
        assert panel.y0 <= e.y0 and e.y1 <= panel.y1, t.get_text()


def test_overview_marks_the_corners_by_letter_and_the_waypoints(
    overview: Any, abc_runs: list[Run]
) -> None:
    ax3, axp, axs, axe = overview.axes
    for ax in (ax3, axp, axs, axe):
        texts = {t.get_text().strip() for t in ax.texts}
        assert {"a", "b", "c"} <= texts
    wp = np.asarray(abc_runs[0].path.waypoints_ned_m)
    marks = _lines(axp)["waypoints"]
    assert marks.get_xdata() == pytest.approx(wp[:, 1])
    assert marks.get_ydata() == pytest.approx(wp[:, 0])
    assert marks.get_zorder() > _lines(axp)[FOCUS].get_zorder()


def test_the_check_of_overlaps_can_fail(abc_runs: list[Run]) -> None:
    """A text put on a tick label of the plan view is found."""
    from matplotlib.transforms import IdentityTransform

    fig = figures.runs_overview(abc_runs)
    try:
        fig.canvas.draw()
        axp = fig.axes[1]
        lo, hi = axp.get_xlim()
        tick = next(t for t in axp.xaxis.get_major_ticks() if lo <= t.get_loc() <= hi)
        x, y = tick.label1.get_window_extent().p0
        axp.text(x + 2.0, y + 2.0, "X", transform=IdentityTransform())
        fig.canvas.draw()
        with pytest.raises(AssertionError, match="overlaps"):
            _assert_no_text_overlaps(fig)
    finally:
        plt.close(fig)


# ------------------------------------------------------------------------------ corners


def test_corners_are_lettered_in_path_order_with_their_angle(abc_runs: list[Run]) -> None:
    path = abc_runs[0].path
    corners = figures.runs_corners(abc_runs)
    assert [c.letter for c in corners] == ["a", "b", "c"]
    assert [c.index for c in corners] == [1, 2, 3]
    for c in corners:
        assert c.angle_deg == pytest.approx(math.degrees(path.corner_angles_rad[c.index]))
        assert c.name == f"corner {c.letter}, {c.angle_deg:.0f}°"


@pytest.mark.parametrize("which", ["abc_runs", "level_runs"])
def test_corner_panels(which: str, request: pytest.FixtureRequest) -> None:
    runs: list[Run] = request.getfixturevalue(which)
    along = figures.runs_along(runs)
    seen = []
    for c, fig in _corner_figs(runs):
        seen.append(c.letter)
        axp, axs, axe = fig.axes
        for ax in (axp, axs, axe):
            assert re.fullmatch(rf"corner {c.letter}, \d+°: .+", ax.get_title()), ax.get_title()
            assert f"{round(c.angle_deg)}°" in ax.get_title()
            _assert_focus_on_top(ax, FOCUS, OTHERS)
        assert _legend(fig) == LEGEND
        for ax in (axp, axs):
            lines = _lines(ax)
            assert lines["reference"].get_zorder() > max(lines[m].get_zorder() for m in OTHERS)
        assert axp.get_aspect() == 1.0
        assert (axp.get_xlabel(), axp.get_ylabel()) == ("east (m)", "north (m)")
        assert (axs.get_xlabel(), axs.get_ylabel()) == ("along-track s (m)", "up (m)")
        for ax in fig.axes:
            assert 2 <= len(_visible_ticks(ax.xaxis, *ax.get_xlim())) <= MAX_TICKS
            assert 2 <= len(_visible_ticks(ax.yaxis, *ax.get_ylim())) <= MAX_TICKS
        _assert_limits_hold_the_data(runs, along, c, axp, axs, axe)
        _assert_no_text_overlaps(fig)
    assert seen == [
        geometry.corner_letter(k) for k in range(1, len(runs[0].path.waypoints_ned_m) - 1)
    ]


def _assert_limits_hold_the_data(
    runs: list[Run], along: geometry.AlongTrack, c: geometry.Corner, axp: Any, axs: Any, axe: Any
) -> None:
    """Positions within half a zoom half-width of the corner are inside the panel; spans are
    at least the minimum; the plan view is no more than 2:1; the switches are in the error
    window."""
    near_m = 0.5 * geometry.zoom_half_width_m(c)
    ned = np.concatenate(
        [geometry.densify(runs[0].path.waypoints_ned_m)]
        + [np.asarray(r.pos_ned_m, dtype=float) for r in runs]
    )
    east, north, up = ned[:, 1], ned[:, 0], -ned[:, 2]
    cn, ce, cd = c.pos_ned_m
    near = (np.abs(east - ce) <= near_m) & (np.abs(north - cn) <= near_m)
    assert near.any()
    (x0, x1), (y0, y1) = axp.get_xlim(), axp.get_ylim()
    assert x0 <= east[near].min() and east[near].max() <= x1
    assert y0 <= north[near].min() and north[near].max() <= y1
    spans = (x1 - x0, y1 - y0)
    assert min(spans) >= geometry.ZOOM_MIN_SPAN_M
    assert max(spans) <= 2.0 * min(spans) + 1e-9

    s = along.of(ned)
    near = (np.abs(s - c.s_m) <= near_m) & (
        np.linalg.norm(ned - np.asarray(c.pos_ned_m), axis=1) <= near_m
    )
    assert near.any()
    (x0, x1), (y0, y1) = axs.get_xlim(), axs.get_ylim()
    assert x0 <= s[near].min() and s[near].max() <= x1
    assert y0 <= up[near].min() and up[near].max() <= y1
    assert x0 <= c.s_m <= x1 and y0 <= -cd <= y1
    assert min(x1 - x0, y1 - y0) >= geometry.ZOOM_MIN_SPAN_M

    t0, t1 = axe.get_xlim()
    assert c.switch_times_s and all(t0 < t < t1 for t in c.switch_times_s)
    assert axe.get_ylim()[0] == 0.0


def test_a_straight_through_waypoint_is_not_a_degenerate_panel(level_runs: list[Run]) -> None:
    straight = figures.runs_corners(level_runs)[1]
    assert straight.angle_deg == pytest.approx(180.0)
    fig = figures.runs_corner(level_runs, straight)
    try:
        fig.canvas.draw()
        axp, axs, _ = fig.axes
        (x0, x1), (y0, y1) = axp.get_xlim(), axp.get_ylim()
        assert x1 - x0 >= 0.5 * (y1 - y0) >= 0.5 * geometry.ZOOM_MIN_SPAN_M
        assert np.ptp(axs.get_ylim()) >= geometry.ZOOM_MIN_SPAN_M
    finally:
        plt.close(fig)


# ------------------------------------------------------------------- the pieces, plot


def test_corner_letters() -> None:
    assert [geometry.corner_letter(k) for k in (1, 2, 3, 26, 27, 28, 52, 53)] == [
        "a",
        "b",
        "c",
        "z",
        "aa",
        "ab",
        "az",
        "ba",
    ]


def test_along_track_is_exact_on_the_path_and_continuous_off_it(abc_runs: list[Run]) -> None:
    path = abc_runs[0].path
    along = geometry.AlongTrack(path.waypoints_ned_m)
    lengths = np.concatenate([[0.0], np.cumsum([s.length_m for s in path.segments])])
    assert along.of(path.waypoints_ned_m) == pytest.approx(lengths, abs=1e-9)
    assert along.vertex_s_m == pytest.approx(tuple(lengths))
    assert along.length_m == pytest.approx(path.length_m)
    for r in abc_runs:
        s = along.of(r.pos_ned_m)
        step = np.linalg.norm(np.diff(np.asarray(r.pos_ned_m), axis=0), axis=1)
        # A track cutting a corner moves on in s a few times faster than in space at most; the
        # nearest point alone would jump by metres where it changes legs.
        assert np.max(np.abs(np.diff(s)) - 4.0 * step) < 0.02, r.params.method


def test_simplify_recovers_the_corners() -> None:
    pts = [tuple(p) for p in geometry.densify(LEVEL.waypoints_ned_m, 0.05)]
    got = geometry.simplify(pts, 0.01)
    want = [LEVEL.waypoints_ned_m[i] for i in (0, 1, 3, 4)]  # the straight-through one goes
    assert np.asarray(got) == pytest.approx(np.asarray(want), abs=1e-9)


def test_plot_figure_without_the_path_draws_p_prime(abc_runs: list[Run]) -> None:
    """A recording holds no waypoints: one trace, two error series and P' as the reference."""
    fig = _recording_figure(abc_runs[-1], None)
    try:
        ax3, axp, axs, _ = fig.axes
        assert _legend(fig) == ["fplir1", "path (P')", "cross-track d_e", "vertical h_e"]
        for ax in (ax3, axp, axs):
            lines = _lines(ax)
            assert "waypoints" not in lines
            assert lines["path (P')"].get_zorder() < lines["fplir1"].get_zorder()
            assert not ax.texts
        _assert_focus_on_top(axp, "fplir1", ())
        assert axp.get_aspect() == 1.0 and ax3.get_aspect() == "equal"
        assert {axp.get_xlabel(), axp.get_ylabel(), axs.get_xlabel(), axs.get_ylabel()} <= SPATIAL
        _assert_no_text_overlaps(fig)
    finally:
        plt.close(fig)


def test_plot_figure_with_the_path_marks_waypoints_and_corners(abc_runs: list[Run]) -> None:
    path = abc_runs[-1].path
    fig = _recording_figure(abc_runs[-1], path)
    try:
        ax3, axp, axs, _ = fig.axes
        assert _legend(fig) == [
            "fplir1",
            f"path {path.name}",
            "waypoints",
            "cross-track d_e",
            "vertical h_e",
        ]
        wp = np.asarray(path.waypoints_ned_m)
        plan = _lines(axp)["waypoints"]
        assert plan.get_xdata() == pytest.approx(wp[:, 1])
        assert plan.get_ydata() == pytest.approx(wp[:, 0])
        profile = _lines(axs)["waypoints"]
        assert profile.get_xdata() == pytest.approx(
            geometry.AlongTrack(path.waypoints_ned_m).vertex_s_m
        )
        assert profile.get_ydata() == pytest.approx(-wp[:, 2])
        assert "waypoints" in _lines(ax3)
        letters = [geometry.corner_letter(k) for k in range(1, len(wp) - 1)]
        assert letters == ["a", "b", "c"]
        for ax in (ax3, axp, axs):
            assert sorted(t.get_text().strip() for t in ax.texts) == letters
        # The letters sit at their waypoints (the plan's a little outside the turn).
        for t, k in zip(axp.texts, range(1, len(wp) - 1), strict=True):
            assert t.xy == pytest.approx((wp[k, 1], wp[k, 0]))
        _assert_focus_on_top(axp, "fplir1", ())
        _assert_no_text_overlaps(fig)
    finally:
        plt.close(fig)
