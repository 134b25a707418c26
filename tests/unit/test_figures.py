"""The figures of ``compare --out`` and ``plot``: their structure, not their pixels.

Every panel showing positions has a legend naming every method and the reference, and draws the
reference above the traces; the 3-D and plan views keep one scale; every panel uses the same
east/north/up (or along-track/up) axes in metres; corner zooms are lettered a, b, c ... with their
angle, their limits hold the data near the corner with a span that does not collapse, and no axis
carries more than a handful of ticks. Figures are built on kinematic runs (fast) with Agg.
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest

matplotlib = pytest.importorskip("matplotlib")
matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from fplir_companion.cli import figures  # noqa: E402
from fplir_companion.files.pathfile import default_path_file, load_path  # noqa: E402
from fplir_companion.guidance.params import method_params  # noqa: E402
from fplir_companion.guidance.path import WaypointPath  # noqa: E402
from fplir_companion.sim.experiments import Run, simulate_kinematic  # noqa: E402

#: Each figure renders flights of several methods: seconds, so ``make check`` leaves them out.
pytestmark = pytest.mark.slow

METHODS = ("traditional", "paper", "improved")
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
MAX_TICKS = figures.TICK_BINS + 1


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


def _corner_figs(runs: list[Run]) -> Iterator[tuple[figures.Corner, Any]]:
    for c in figures.runs_corners(runs):
        fig = figures.runs_corner(runs, c)
        fig.canvas.draw()
        try:
            yield c, fig
        finally:
            plt.close(fig)


def _legend(ax: Any) -> list[str]:
    leg = ax.get_legend()
    assert leg is not None, ax.get_title()
    return [t.get_text() for t in leg.get_texts()]


def _lines(ax: Any) -> dict[str, Any]:
    return {ln.get_label(): ln for ln in ax.get_lines()}


def _visible_ticks(axis: Any, lo: float, hi: float) -> list[float]:
    a, b = min(lo, hi), max(lo, hi)
    eps = 1e-9 * max(1.0, abs(a), abs(b))
    return [t for t in axis.get_majorticklocs() if a - eps <= t <= b + eps]


# ------------------------------------------------------------------------------- overview


def test_overview_panels_and_legends(overview: Any) -> None:
    ax3, axp, axs, axe = overview.axes
    assert ax3.name == "3d"
    for ax in (ax3, axp, axs):
        assert _legend(ax) == [*METHODS, "reference"]
    assert _legend(axe) == list(METHODS)


def test_reference_is_drawn_above_every_method(overview: Any, abc_runs: list[Run]) -> None:
    ax3, axp, axs, _ = overview.axes
    assert ax3.computed_zorder is False  # else mplot3d sorts by depth and ignores zorder
    for ax in (ax3, axp, axs):
        lines = _lines(ax)
        ref = lines["reference"]
        assert ref.get_zorder() > max(lines[m].get_zorder() for m in METHODS)
        assert ref.get_color() == "black" and ref.get_linewidth() < 1.5
        assert ref.get_linestyle() not in ("-", "solid")


def test_methods_are_told_apart_by_colour_style_and_width(overview: Any) -> None:
    styles = [figures.method_style(i, len(METHODS)) for i in range(len(METHODS))]
    assert len({str(st["linestyle"]) for st in styles}) == len(METHODS)
    for ax in overview.axes:
        lines = [_lines(ax)[m] for m in METHODS]
        assert len({ln.get_color() for ln in lines}) == len(METHODS)
        widths = [ln.get_linewidth() for ln in lines]
        assert widths == sorted(widths, reverse=True) and len(set(widths)) == len(METHODS)


def test_3d_and_plan_views_keep_one_scale(overview: Any) -> None:
    ax3, axp, _, _ = overview.axes
    assert axp.get_aspect() == 1.0
    assert ax3.get_aspect() == "equal"
    spans = np.array([np.ptp(ax3.get_xlim3d()), np.ptp(ax3.get_ylim3d()), np.ptp(ax3.get_zlim3d())])
    box = np.asarray(ax3.get_box_aspect())
    assert box / box.max() == pytest.approx(spans / spans.max(), rel=1e-6)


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
    for axis, lim in (
        (ax3.xaxis, ax3.get_xlim3d()),
        (ax3.yaxis, ax3.get_ylim3d()),
        (ax3.zaxis, ax3.get_zlim3d()),
    ):
        assert 1 <= len(_visible_ticks(axis, *lim)) <= MAX_TICKS
    for ax in overview.axes[1:]:
        assert 2 <= len(_visible_ticks(ax.xaxis, *ax.get_xlim())) <= MAX_TICKS
        assert 2 <= len(_visible_ticks(ax.yaxis, *ax.get_ylim())) <= MAX_TICKS


def test_overview_marks_the_corners_by_letter(overview: Any) -> None:
    _, axp, axs, axe = overview.axes
    for ax in (axp, axs, axe):
        texts = {t.get_text().strip() for t in ax.texts}
        assert {"a", "b", "c"} <= texts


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
        assert _legend(axp) == [*METHODS, "reference"]
        assert _legend(axs) == [*METHODS, "reference"]
        assert _legend(axe) == list(METHODS)
        for ax in (axp, axs):
            lines = _lines(ax)
            assert lines["reference"].get_zorder() > max(lines[m].get_zorder() for m in METHODS)
        assert axp.get_aspect() == 1.0
        assert (axp.get_xlabel(), axp.get_ylabel()) == ("east (m)", "north (m)")
        assert (axs.get_xlabel(), axs.get_ylabel()) == ("along-track s (m)", "up (m)")
        for ax in fig.axes:
            assert 2 <= len(_visible_ticks(ax.xaxis, *ax.get_xlim())) <= MAX_TICKS
            assert 2 <= len(_visible_ticks(ax.yaxis, *ax.get_ylim())) <= MAX_TICKS
        _assert_limits_hold_the_data(runs, along, c, axp, axs, axe)
    assert seen == [
        figures.corner_letter(k) for k in range(1, len(runs[0].path.waypoints_ned_m) - 1)
    ]


def _assert_limits_hold_the_data(
    runs: list[Run], along: figures.AlongTrack, c: figures.Corner, axp: Any, axs: Any, axe: Any
) -> None:
    """Positions within half a zoom half-width of the corner are inside the panel; spans are
    at least the minimum; the plan view is no more than 2:1; the switches are in the error
    window."""
    near_m = 0.5 * figures.zoom_half_width_m(c)
    ned = np.concatenate(
        [figures.densify(runs[0].path.waypoints_ned_m)]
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
    assert min(spans) >= figures.ZOOM_MIN_SPAN_M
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
    assert min(x1 - x0, y1 - y0) >= figures.ZOOM_MIN_SPAN_M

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
        assert x1 - x0 >= 0.5 * (y1 - y0) >= 0.5 * figures.ZOOM_MIN_SPAN_M
        assert np.ptp(axs.get_ylim()) >= figures.ZOOM_MIN_SPAN_M
    finally:
        plt.close(fig)


# ------------------------------------------------------------------- the pieces, plot


def test_corner_letters() -> None:
    assert [figures.corner_letter(k) for k in (1, 2, 3, 26, 27, 28, 52, 53)] == [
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
    along = figures.AlongTrack(path.waypoints_ned_m)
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
    pts = [tuple(p) for p in figures.densify(LEVEL.waypoints_ned_m, 0.05)]
    got = figures.simplify(pts, 0.01)  # type: ignore[arg-type]
    want = [LEVEL.waypoints_ned_m[i] for i in (0, 1, 3, 4)]  # the straight-through one goes
    assert np.asarray(got) == pytest.approx(np.asarray(want), abs=1e-9)


def test_overview_figure_of_one_vehicle(abc_runs: list[Run]) -> None:
    """The ``plot`` layout: one trace, two error series and P' as the reference."""
    r = abc_runs[-1]
    proj = [o.proj_ned_m for o in r.outputs]
    fig = figures.overview_figure(
        "fplir1: flight.jsonl",
        proj,
        [figures.Trace("fplir1", r.pos_ned_m)],
        [
            figures.Series("cross-track d_e", r.times_s, [o.d_e_m for o in r.outputs]),
            figures.Series("vertical h_e", r.times_s, [o.h_e_m for o in r.outputs]),
        ],
        figures.AlongTrack(figures.simplify(proj, 0.01)),
        error_label="error (m)",
        reference_label="path (P')",
    )
    try:
        fig.canvas.draw()
        ax3, axp, axs, axe = fig.axes
        for ax in (ax3, axp, axs):
            assert _legend(ax) == ["fplir1", "path (P')"]
            lines = _lines(ax)
            assert lines["path (P')"].get_zorder() > lines["fplir1"].get_zorder()
        assert _legend(axe) == ["cross-track d_e", "vertical h_e"]
        assert axp.get_aspect() == 1.0 and ax3.get_aspect() == "equal"
        assert {axp.get_xlabel(), axp.get_ylabel(), axs.get_xlabel(), axs.get_ylabel()} <= SPATIAL
    finally:
        plt.close(fig)
