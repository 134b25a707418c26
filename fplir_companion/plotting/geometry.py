"""Track geometry of the figures: along-track distance, densifying, ENU, corners and zoom limits.

Positions come in local NED metres; figures show east, north and ``up = -down`` (``enu``). No
matplotlib here: these are the numbers the panels draw.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from fplir_companion.guidance.path import corner_letter
from fplir_companion.guidance.vec import Vec3

Array = npt.NDArray[np.float64]

#: Distance scale (m) over which the along-track axis blends the s of two nearby segments.
BLEND_M = 0.5
#: Smallest half-width of a corner zoom (m); it grows with the largest error at that corner.
ZOOM_HALF_WIDTH_M = 1.0
#: Smallest span of a zoom axis (m), so a straight leg does not become a degenerate panel.
ZOOM_MIN_SPAN_M = 0.2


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


def enu(points_ned_m: Sequence[Vec3] | Array) -> Array:
    """Columns east, north, up of NED rows."""
    p = np.asarray(points_ned_m, dtype=float).reshape(-1, 3)
    return np.column_stack((p[:, 1], p[:, 0], -p[:, 2]))


def outward(corner: Corner, reference_ned_m: Sequence[Vec3] | None) -> tuple[float, float]:
    """Unit plan-view direction away from the inside of ``corner`` (where its letter goes)."""
    default = (0.71, 0.71)
    if reference_ned_m is None or len(reference_ned_m) < 3:
        return default
    pts = enu(reference_ned_m)
    v = enu([corner.pos_ned_m])[0]
    k = int(np.argmin(np.linalg.norm(pts - v, axis=1)))
    if k == 0 or k == len(pts) - 1:
        return default
    inside = (pts[k - 1, :2] - v[:2]) / max(float(np.linalg.norm(pts[k - 1, :2] - v[:2])), 1e-9)
    inside += (pts[k + 1, :2] - v[:2]) / max(float(np.linalg.norm(pts[k + 1, :2] - v[:2])), 1e-9)
    h = float(np.linalg.norm(inside))
    if h < 1e-6:
        return default
    return (-float(inside[0]) / h, -float(inside[1]) / h)


def path_corners(
    waypoints_ned_m: Sequence[Vec3],
    corner_angles_rad: Sequence[float],
    along: AlongTrack,
) -> list[Corner]:
    """The interior waypoints of a path as corners, lettered in path order, without switches.

    ``corner_angles_rad`` is ``WaypointPath.corner_angles_rad`` (indexed by waypoint).
    """
    return [
        Corner(
            k,
            corner_letter(k),
            math.degrees(corner_angles_rad[k]),
            waypoints_ned_m[k],
            along.vertex_s_m[k],
        )
        for k in range(1, len(waypoints_ned_m) - 1)
    ]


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


def bounds(x: Array, y: Array, keep: npt.NDArray[np.bool_], fallback: tuple[float, float]) -> Array:
    """``[x_min, x_max, y_min, y_max]`` of the kept points, or the fallback point when none is."""
    if not keep.any():
        return np.array([fallback[0], fallback[0], fallback[1], fallback[1]])
    return np.array([x[keep].min(), x[keep].max(), y[keep].min(), y[keep].max()])
