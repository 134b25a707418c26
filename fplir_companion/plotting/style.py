"""How every figure looks: colours, widths and drawing order of the lines, ticks, labels, legend.

One home for the look, so the overview, the corner zooms and ``plot`` agree:

- The method of interest (``improved``, or the flown track of ``plot``) is solid, the widest line
  and drawn on top of everything else, so it is what the eye finds first.
- The reference is thin, dashed and black, drawn above the other methods (it shows where they
  leave it) and beneath the method of interest.
- Every other method has its own colour (Okabe-Ito, readable with colour-blindness; fixed per
  known method so a method looks the same in every figure), dash pattern and a width that falls
  with its order, so traces lying on one another stay told apart.
- One legend per figure, under the panels (``figure_legend``; above them, matplotlib would
  place it over the title).
- A handful of ticks per axis, no offset notation, small tick labels.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from fplir_companion.errors import ConfigError
from fplir_companion.plotting.geometry import Array

#: The method the figures are about: drawn solid, widest and on top.
METHOD_OF_INTEREST = "improved"

EAST_LABEL = "east (m)"
NORTH_LABEL = "north (m)"
UP_LABEL = "up (m)"
ALONG_LABEL = "along-track s (m)"
TIME_LABEL = "time (s)"
REFERENCE_LABEL = "reference"
WAYPOINTS_LABEL = "waypoints"

#: At most this many tick intervals on an axis (overview; zooms use one fewer).
TICK_BINS = 5

#: Drawing order, bottom to top: other methods, the reference, the method of interest, marks.
METHOD_ZORDER = 2.0
REFERENCE_ZORDER = 5.0
FOCUS_ZORDER = 8.0
MARK_ZORDER = 10.0

FOCUS_COLOUR = "#D55E00"
FOCUS_WIDTH = 2.8
#: Widths of the other methods, widest first (all thinner than the method of interest).
_OTHER_WIDEST = 2.1
_OTHER_THINNEST = 1.2
REFERENCE_WIDTH = 0.9

#: Colours of the known methods, so that each looks alike in every figure (Okabe-Ito).
_METHOD_COLOURS = {
    "traditional": "#0072B2",
    "paper": "#009E73",
    "adaptive-heading": "#CC79A7",
    "auto": "#E69F00",
}
#: For any other label, in order (never the method of interest's vermillion).
_SPARE_COLOURS = ("#0072B2", "#009E73", "#CC79A7", "#E69F00", "#56B4E9", "#882255", "#666666")
_OTHER_LINESTYLES: tuple[Any, ...] = (
    (0, (6.0, 2.0)),
    (0, (1.2, 1.2)),
    (0, (6.0, 1.5, 1.5, 1.5)),
    (0, (8.0, 1.5, 1.5, 1.5, 1.5, 1.5)),
    (0, (3.0, 3.0)),
)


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


class LineStyles:
    """The line properties of every labelled line of one figure (traces and error curves).

    ``focus`` is the label drawn as the method of interest: ``METHOD_OF_INTEREST`` when it is
    among ``labels`` unless another is given; None draws every label as another method. The
    others get their styles in the order of ``labels``.
    """

    def __init__(self, labels: Sequence[str], focus: str | None = METHOD_OF_INTEREST) -> None:
        unique = list(dict.fromkeys(labels))
        self.focus = focus if focus in unique else None
        others = [label for label in unique if label != self.focus]
        self._styles: dict[str, dict[str, Any]] = {}
        # A known method keeps its colour; any other label takes the first colour no label of
        # this figure has (nor will have).
        used = {_METHOD_COLOURS[label] for label in others if label in _METHOD_COLOURS}
        for i, label in enumerate(others):
            colour = _METHOD_COLOURS.get(label)
            if colour is None:
                colour = next((c for c in _SPARE_COLOURS if c not in used), "#666666")
                used.add(colour)
            n = len(others)
            width = _OTHER_WIDEST - (_OTHER_WIDEST - _OTHER_THINNEST) * (
                i / (n - 1) if n > 1 else 0
            )
            self._styles[label] = {
                "color": colour,
                "linestyle": _OTHER_LINESTYLES[i % len(_OTHER_LINESTYLES)],
                "linewidth": width,
                "zorder": METHOD_ZORDER + 0.01 * i,
                "solid_capstyle": "butt",
                "dash_capstyle": "butt",
            }
        if self.focus is not None:
            self._styles[self.focus] = {
                "color": FOCUS_COLOUR,
                "linestyle": "-",
                "linewidth": FOCUS_WIDTH,
                "zorder": FOCUS_ZORDER,
                "solid_capstyle": "round",
            }

    def __call__(self, label: str) -> dict[str, Any]:
        """Line properties of ``label`` (one of the labels given), its label included."""
        return {**self._styles[label], "label": label}


def reference_style(label: str = REFERENCE_LABEL) -> dict[str, Any]:
    """Line properties of the reference path: thin, dashed, black, under the method of interest."""
    return {
        "color": "black",
        "linestyle": (0, (4.0, 2.0)),
        "linewidth": REFERENCE_WIDTH,
        "zorder": REFERENCE_ZORDER,
        "label": label,
    }


def waypoint_style() -> dict[str, Any]:
    """Marker properties of the waypoints: small black-edged white dots above every line."""
    return {
        "linestyle": "none",
        "marker": "o",
        "markersize": 4.5,
        "markerfacecolor": "white",
        "markeredgecolor": "black",
        "markeredgewidth": 1.0,
        "zorder": MARK_ZORDER,
        "label": WAYPOINTS_LABEL,
    }


def corner_text_style() -> dict[str, Any]:
    """Text properties of a corner's letter: bold, on a white patch, above every line."""
    return {
        "fontweight": "bold",
        "zorder": MARK_ZORDER + 1,
        "bbox": {"boxstyle": "round,pad=0.15", "facecolor": "white", "edgecolor": "none"},
    }


def tidy(ax: Any, bins: int) -> None:
    """At most ``bins`` tick intervals per axis, no offset notation, a light grid."""
    from matplotlib.ticker import MaxNLocator, ScalarFormatter

    for axis in (ax.xaxis, ax.yaxis):
        axis.set_major_locator(MaxNLocator(nbins=bins, steps=[1, 2, 2.5, 5, 10], min_n_ticks=3))
        axis.set_major_formatter(ScalarFormatter(useOffset=False))
    ax.tick_params(labelsize="small")
    ax.grid(True, linewidth=0.5, alpha=0.6)


def tidy_3d(ax: Any, enu_m: Array) -> None:
    """3-D ticks and view.

    An axis gets tick intervals in proportion to its share of the equal-scale box (one tick when
    it is under a tenth of the widest, where labels would collide); tick labels sit close to the
    axis and the axis label further out, so neither runs into the other; the view looks across
    the longer horizontal axis.
    """
    from matplotlib.ticker import FixedLocator, MaxNLocator, ScalarFormatter

    spans = np.ptp(enu_m, axis=0) if len(enu_m) else np.ones(3)
    widest = max(float(spans.max()), 1e-9)
    for axis, span, column in zip((ax.xaxis, ax.yaxis, ax.zaxis), spans, range(3), strict=True):
        share = float(span) / widest
        if share < 0.1 and len(enu_m):
            mid = float(enu_m[:, column].min() + enu_m[:, column].max()) / 2.0
            step = 10.0 ** math.floor(math.log10(max(float(span), 1e-3)))
            axis.set_major_locator(FixedLocator([round(mid / step) * step]))
        else:
            bins = max(1, min(TICK_BINS - 2, round((TICK_BINS - 2) * share)))
            axis.set_major_locator(MaxNLocator(nbins=bins, steps=[1, 2, 2.5, 5, 10], min_n_ticks=2))
        axis.set_major_formatter(ScalarFormatter(useOffset=False))
    ax.tick_params(labelsize="small", pad=1)
    for axis, span in zip((ax.xaxis, ax.yaxis, ax.zaxis), spans, strict=True):
        # mplot3d pushes the label of an axis seen end-on far out of the box; keep it close.
        axis.labelpad = 10 if float(span) / widest >= 0.1 else 0
    ax.view_init(elev=28.0, azim=-62.0 if spans[0] >= spans[1] else -28.0)


def figure_legend(fig: Any, axes: Sequence[Any], ncols: int | None = None) -> Any:
    """The figure's one legend: every labelled line of ``axes``, once each, under the panels.

    Lines are taken in the order of ``axes`` and then of drawing; a label seen before is not
    repeated (the traces of the plan view and the error curves of the same methods share one
    entry).
    """
    handles: dict[str, Any] = {}
    for ax in axes:
        for h, label in zip(*ax.get_legend_handles_labels(), strict=True):
            handles.setdefault(label, h)
    n = len(handles)
    return fig.legend(
        list(handles.values()),
        list(handles),
        loc="outside lower center",
        ncols=ncols or n,
        frameon=False,
        handlelength=3.5,
        fontsize="medium",
    )
