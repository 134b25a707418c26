"""The line's geometry: conductors (polylines and catenary spans), towers, and clearance to them.

Everything the vehicle must keep ``min_clearance_m`` from is an ``Obstacle``: a name, the
distance from a point and the distance from a straight leg. Two kinds exist, in local NED
metres:

- ``Conductor``: a phase or earth wire. Either a polyline through its points (enough points to
  follow its sag), or, with ``sag_m``, the exact catenary hanging between its two attachment
  points.
- ``Tower``: an axis-aligned box standing on its base, the pylon with its cross-arms.

Towers are obstacles for the vehicle only: a conductor attaches to its tower (touches the box)
by construction, and no distance between conductors and towers is ever computed or reported.

Clearance is the Euclidean distance to the nearest point of any obstacle, the quantity the
``min_clearance_m`` safety rule is about:

- ``clearance_m``: from one position, every guidance step (20 Hz) against every obstacle;
  closed forms and a few Newton steps, no sampling, no state between calls.
- ``path_clearance``: the minimum distance between the path polyline and the obstacles, so a
  path (or a join leg) can be refused before it is flown (``fplir-companion check --conductors``).

Tolerances (the distance reported is always one that is reached by a pair of real points, so it
is never below the true minimum):

- polyline and tower distances: exact up to rounding (closed forms);
- point to catenary: the stationary points of the squared distance along the span, found
  exactly by a split into monotone pieces and a safeguarded Newton iteration to 1e-10 m in the
  curve parameter: the distance is exact to well under 1e-9 m;
- segment to catenary: branch and bound over pieces of the span with exact chord deviations
  (sagittas), stopped when no piece can be closer by ``SEGMENT_TOL_M`` (1 µm);
- ``point_along`` on a catenary: closed-form arc length and its inverse, to about 1e-9 m.
"""

from __future__ import annotations

import bisect
import heapq
import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Protocol

from fplir_companion.errors import GuidanceError
from fplir_companion.guidance.path import WaypointPath
from fplir_companion.guidance.vec import Vec3, add_scaled, dist, dot, is_finite, sub

#: Below this, 1 - cos² of the angle between two segments counts as parallel (no unique
#: closest pair inside; the boundary candidates cover that case exactly).
_PARALLEL_EPS = 1e-12

#: The segment-to-catenary distance is within this of the true minimum (m), from above.
SEGMENT_TOL_M = 1e-6

#: Newton on the curve parameter stops below this step (m along the span's horizontal).
_ROOT_TOL_M = 1e-10
_ROOT_MAX_ITER = 100
#: Bound on the pieces the branch and bound looks at (never reached by spans of real lines:
#: a 60 m span with 1.5 m sag takes a few dozen).
_BB_MAX_PIECES = 20_000
#: Largest initial tangent-angle range of a piece: under π/2 a piece projects onto its chord.
_PIECE_ANGLE_RAD = math.pi / 4
#: The catenary parameter k = L / (2a) is solved within (0, _K_MAX]: a sag of about
#: 1e19 spans, far past any wire, and cosh of the curve's coordinate stays finite.
_K_MAX = 50.0


class Obstacle(Protocol):
    """What the vehicle keeps its clearance from (a conductor, a tower)."""

    @property
    def name(self) -> str:
        """What the operator calls it; reported with a clearance."""
        ...

    def distance_m(self, pos_ned_m: Vec3) -> float:
        """Distance from a position (local NED m) to the obstacle; 0 on or inside it."""
        ...

    def segment_distance_m(self, a_ned_m: Vec3, b_ned_m: Vec3) -> tuple[float, Vec3]:
        """Minimum distance from the closed segment a-b to the obstacle, and where on a-b."""
        ...


# ------------------------------------------------------------------------------ plain segments


def closest_on_segment(a: Vec3, b: Vec3, p: Vec3) -> Vec3:
    """The point of the closed segment a-b nearest p (a when a = b)."""
    d = sub(b, a)
    dd = dot(d, d)
    t = 0.0 if dd == 0.0 else min(max(dot(sub(p, a), d) / dd, 0.0), 1.0)
    return add_scaled(a, d, t)


def segment_distance(p0: Vec3, p1: Vec3, q0: Vec3, q1: Vec3) -> tuple[float, Vec3, Vec3]:
    """Exact distance between the closed 3-D segments p0-p1 and q0-q1.

    |p(s) - q(t)|² with p(s) = p0 + s(p1 - p0), q(t) = q0 + t(q1 - q0) is a convex quadratic
    on the square [0, 1]². Its minimum is either the stationary point, when that lies inside
    the square, or on one of the four edges; each edge is an end point against the other
    segment, a point-segment distance. Taking the least of these five candidates is exact for
    skew, parallel, intersecting and degenerate (point) segments alike, without the case
    analysis of clamping schemes. Within a microradian of parallel the stationary point is
    ill-conditioned and left out: the result is then exact to about a micrometre per metre of
    segment length, far below any clearance that matters.

    Parameters
    ----------
    p0, p1:
        End points of the first segment (m, any frame; NED here).
    q0, q1:
        End points of the second segment (m, same frame).

    Returns
    -------
    tuple
        (distance m, the nearest point on p0-p1, the nearest point on q0-q1). When the
        minimum is not unique (parallel overlap), one minimising pair.
    """
    d1 = sub(p1, p0)
    d2 = sub(q1, q0)
    r = sub(p0, q0)
    a = dot(d1, d1)
    e = dot(d2, d2)
    b = dot(d1, d2)
    c = dot(d1, r)
    f = dot(d2, r)
    cands: list[tuple[Vec3, Vec3]] = [
        (p0, closest_on_segment(q0, q1, p0)),
        (p1, closest_on_segment(q0, q1, p1)),
        (closest_on_segment(p0, p1, q0), q0),
        (closest_on_segment(p0, p1, q1), q1),
    ]
    denom = a * e - b * b
    if denom > _PARALLEL_EPS * a * e:
        # Stationary point: d/ds = c + a·s - b·t = 0 and d/dt = f + b·s - e·t = 0.
        s = (b * f - c * e) / denom
        t = (a * f - b * c) / denom
        if 0.0 < s < 1.0 and 0.0 < t < 1.0:
            cands.append((add_scaled(p0, d1, s), add_scaled(q0, d2, t)))
    best_d = math.inf
    best = cands[0]
    for pp, qq in cands:
        dd = dist(pp, qq)
        if dd < best_d:
            best_d, best = dd, (pp, qq)
    return best_d, best[0], best[1]


# ------------------------------------------------------------------------------ catenary spans


def _sag_of_k(k: float, span_m: float, rise_m: float) -> float:
    """Mid-span sag (m) of the catenary with k = L / (2a) over horizontal ``span_m``, ``rise_m``.

    With x the curve's own coordinate (height a·cosh x above its directrix), the attachments
    sit at x = δ ∓ k, sinh δ = rise / (2a sinh k), and the chord's height minus the curve's at
    the horizontal mid-point is a·cosh δ·(cosh k - 1) =
    sqrt((a (cosh k - 1))² + (rise/2 · tanh(k/2))²), here with cosh k - 1 = 2 sinh²(k/2) so
    that a shallow span keeps its digits.
    """
    sh = math.sinh(0.5 * k)
    return math.hypot(span_m * sh * sh / k, 0.5 * rise_m * math.tanh(0.5 * k))


def _solve_k(span_m: float, rise_m: float, sag_m: float) -> float:
    """The k = L / (2a) whose catenary has ``sag_m``: bracketing, then bisection to rounding.

    The sag grows strictly with k (both terms of ``_sag_of_k`` do), from 0 at k → 0, so the
    root is unique; the parabola's k ≈ 4·sag / chord starts the bracket.
    """
    chord_m = math.hypot(span_m, rise_m)
    guess = min(4.0 * sag_m / chord_m, _K_MAX)
    hi = guess
    while _sag_of_k(hi, span_m, rise_m) < sag_m:
        if hi >= _K_MAX:
            raise GuidanceError(f"sag {sag_m:g} m is too deep for a span of {span_m:g} m")
        hi = min(2.0 * hi, _K_MAX)
    lo = guess
    for _ in range(1100):  # sag ~ k·chord/4 near 0: a few halvings; 1100 reach subnormals
        if _sag_of_k(lo, span_m, rise_m) <= sag_m:
            break
        lo *= 0.5
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if not lo < mid < hi:
            break
        if _sag_of_k(mid, span_m, rise_m) < sag_m:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


@dataclass(frozen=True, slots=True)
class _Catenary:
    """A catenary in the vertical plane through two attachment points, local NED (m).

    Coordinates in the plane: u, the horizontal distance from the first point towards the
    second (0..L), and y, the height above the first point. The curve is
    y(u) = a·(cosh x(u) - cosh x0) with x(u) = (u - L/2)/a + δ, x0 = x(0), written as
    2a·sinh((x + x0)/2)·sinh(u/(2a)) so that y(0) = 0 exactly and shallow spans (a of
    hundreds of km) lose no digits.
    """

    p0: Vec3
    heading: tuple[float, float]  # unit horizontal (north, east) from p0 towards p1
    span_m: float  # L
    a_m: float
    delta: float
    x0: float
    length_m: float

    @staticmethod
    def through(p0: Vec3, p1: Vec3, sag_m: float) -> _Catenary:
        dn, de = p1[0] - p0[0], p1[1] - p0[1]
        span_m = math.hypot(dn, de)
        rise_m = p0[2] - p1[2]  # up is -down
        k = _solve_k(span_m, rise_m, sag_m)
        a_m = span_m / (2.0 * k)
        delta = math.asinh(rise_m / (2.0 * a_m * math.sinh(k)))
        length_m = 2.0 * a_m * math.cosh(delta) * math.sinh(k)
        return _Catenary(p0, (dn / span_m, de / span_m), span_m, a_m, delta, delta - k, length_m)

    def x_of(self, u: float) -> float:
        return (u - 0.5 * self.span_m) / self.a_m + self.delta

    def y_of(self, u: float) -> float:
        a = self.a_m
        return 2.0 * a * math.sinh(0.5 * (self.x_of(u) + self.x0)) * math.sinh(0.5 * u / a)

    def point(self, u: float, y: float) -> Vec3:
        hn, he = self.heading
        p0 = self.p0
        return (p0[0] + u * hn, p0[1] + u * he, p0[2] - y)

    # ---- point distance

    def distance_sq(self, pos: Vec3) -> float:
        """Squared distance from ``pos`` to the span, exact to the root tolerance.

        In the plane, f(u) = (u - u_p)² + (y(u) - z_p)² (plus the squared offset out of the
        plane). Its derivative is 2·g(u), g = (u - u_p) + (y - z_p)·sinh x, and
        g' = cosh x·(2 cosh x - Z_p/a) with Z_p the point's height above the directrix: g
        falls only where cosh x < Z_p/(2a), one interval about the vertex. So [0, L] splits
        into at most three monotone pieces; the minima of f are the roots of g on the rising
        pieces and the ends, at most four candidates, each exact: no sampling, no local
        minimum missed.
        """
        hn, he = self.heading
        p0 = self.p0
        rn, re = pos[0] - p0[0], pos[1] - p0[1]
        up = rn * hn + re * he
        w = re * hn - rn * he
        zp = p0[2] - pos[2]
        a = self.a_m
        span = self.span_m
        c_star = 0.5 * (zp / a + math.cosh(self.x0))
        pieces: tuple[tuple[float, float], ...]
        if c_star <= 1.0:
            pieces = ((0.0, span),)
        else:
            xs = math.acosh(c_star)
            u_lo = 0.5 * span + a * (-xs - self.delta)
            u_hi = 0.5 * span + a * (xs - self.delta)
            pieces = tuple(
                (lo, hi) for lo, hi in ((0.0, min(u_lo, span)), (max(u_hi, 0.0), span)) if lo < hi
            )
        if len(pieces) == 1 and pieces[0] == (0.0, span):
            # g rises along the whole span: one minimum, at an end or at the root of g.
            g0 = self._g(0.0, up, zp)
            if g0 >= 0.0:
                cands = [0.0]
            else:
                g1 = self._g(span, up, zp)
                cands = [span] if g1 <= 0.0 else [self._root(0.0, span, g0, g1, up, zp)]
        else:
            cands = [0.0, span]
            for lo, hi in pieces:
                g_lo = self._g(lo, up, zp)
                if g_lo >= 0.0:
                    continue
                g_hi = self._g(hi, up, zp)
                if g_hi <= 0.0:
                    continue
                cands.append(self._root(lo, hi, g_lo, g_hi, up, zp))
        best = math.inf
        for u in cands:
            dz = self.y_of(u) - zp
            du = u - up
            sq = du * du + dz * dz
            if sq < best:
                best = sq
        return best + w * w

    def _g(self, u: float, up: float, zp: float) -> float:
        a = self.a_m
        x = (u - 0.5 * self.span_m) / a + self.delta
        y = 2.0 * a * math.sinh(0.5 * (x + self.x0)) * math.sinh(0.5 * u / a)
        return (u - up) + (y - zp) * math.sinh(x)

    def _root(self, lo: float, hi: float, g_lo: float, g_hi: float, up: float, zp: float) -> float:
        """The root of the rising g in (lo, hi), g(lo) < 0 < g(hi): Newton kept in the bracket."""
        a = self.a_m
        half = 0.5 * self.span_m
        x0 = self.x0
        delta = self.delta
        u = lo - g_lo * (hi - lo) / (g_hi - g_lo)
        for _ in range(_ROOT_MAX_ITER):
            x = (u - half) / a + delta
            sx, cx = math.sinh(x), math.cosh(x)
            r = 2.0 * a * math.sinh(0.5 * (x + x0)) * math.sinh(0.5 * u / a) - zp
            g = (u - up) + r * sx
            if g < 0.0:
                lo = u
            elif g > 0.0:
                hi = u
            else:
                return u
            dg = cx * (cx + r / a)
            if dg > 0.0:
                step = g / dg
                if abs(step) <= _ROOT_TOL_M:
                    return min(max(u - step, lo), hi)
                nxt = u - step
                if not lo < nxt < hi:
                    nxt = 0.5 * (lo + hi)
            else:
                nxt = 0.5 * (lo + hi)
            if hi - lo <= _ROOT_TOL_M:
                return nxt
            u = nxt
        return u

    # ---- segment distance

    def segment_distance(self, a: Vec3, b: Vec3) -> tuple[float, Vec3]:
        """Minimum distance from the segment a-b to the span, within ``SEGMENT_TOL_M``.

        Branch and bound over pieces [u0, u1] of the span. A piece whose tangent turns by less
        than π/2 projects onto its chord, and lies within its sagitta σ (its largest distance
        from the chord, reached where the tangent is parallel to the chord: exact, closed form)
        of it; so the segment-chord distance minus σ bounds the piece from below. Each piece
        also yields a real distance (the curve point under the chord's nearest point, to the
        segment), an upper bound. The least-bound piece is split until no piece can beat the
        best real distance by more than the tolerance.
        """
        span = self.span_m
        # Initial pieces: equal steps of tangent angle (Gudermannian), at most π/4 each.
        th0 = math.atan(math.sinh(self.x0))
        th1 = math.atan(math.sinh(self.x_of(span)))
        n0 = max(1, math.ceil((th1 - th0) / _PIECE_ANGLE_RAD))
        us = [0.0]
        for i in range(1, n0):
            x = math.asinh(math.tan(th0 + (th1 - th0) * i / n0))
            us.append(min(max(0.5 * span + self.a_m * (x - self.delta), 0.0), span))
        us.append(span)
        ys = [self.y_of(u) for u in us]
        best_d = math.inf
        best_on = a
        heap: list[tuple[float, float, float, float, float]] = []
        for (u0, y0), (u1, y1) in itertools.pairwise(zip(us, ys, strict=True)):
            if u1 <= u0:
                continue
            lb, d, on = self._piece(a, b, u0, y0, u1, y1)
            if d < best_d:
                best_d, best_on = d, on
            heapq.heappush(heap, (lb, u0, y0, u1, y1))
        looked = 0
        while heap and looked < _BB_MAX_PIECES:
            lb, u0, y0, u1, y1 = heapq.heappop(heap)
            if lb >= best_d - SEGMENT_TOL_M:
                break
            um = 0.5 * (u0 + u1)
            if not u0 < um < u1:
                continue
            ym = self.y_of(um)
            for piece in ((u0, y0, um, ym), (um, ym, u1, y1)):
                looked += 1
                lb, d, on = self._piece(a, b, *piece)
                if d < best_d:
                    best_d, best_on = d, on
                if lb < best_d - SEGMENT_TOL_M:
                    heapq.heappush(heap, (lb, *piece))
        return best_d, best_on

    def _piece(
        self, a: Vec3, b: Vec3, u0: float, y0: float, u1: float, y1: float
    ) -> tuple[float, float, Vec3]:
        """(lower bound, a real distance, its point on a-b) for the piece [u0, u1]."""
        c0 = self.point(u0, y0)
        c1 = self.point(u1, y1)
        d_chord, _, on_chord = segment_distance(a, b, c0, c1)
        du = u1 - u0
        slope = (y1 - y0) / du
        uc = min(max(0.5 * self.span_m + self.a_m * (math.asinh(slope) - self.delta), u0), u1)
        sag = max(0.0, y0 + slope * (uc - u0) - self.y_of(uc)) / math.sqrt(1.0 + slope * slope)
        chord = sub(c1, c0)
        cc = dot(chord, chord)
        t = 0.0 if cc == 0.0 else min(max(dot(sub(on_chord, c0), chord) / cc, 0.0), 1.0)
        uq = u0 + t * du
        q = self.point(uq, self.y_of(uq))
        on_ab = closest_on_segment(a, b, q)
        return d_chord - sag, dist(q, on_ab), on_ab

    # ---- along the span

    def along(self, at_m: float) -> tuple[Vec3, Vec3]:
        """The point at arc length ``at_m`` from the first point, and the unit tangent there.

        Arc length from u = 0 is a·(sinh x - sinh x0): its inverse is closed form.
        """
        x = math.asinh(at_m / self.a_m + math.sinh(self.x0))
        u = min(max(0.5 * self.span_m + self.a_m * (x - self.delta), 0.0), self.span_m)
        cx = math.cosh(x)
        hn, he = self.heading
        return self.point(u, self.y_of(u)), (hn / cx, he / cx, -math.tanh(x))


# ------------------------------------------------------------------------------ conductors


@dataclass(frozen=True, slots=True)
class Conductor:
    """One conductor: a named polyline or catenary span, local NED (m).

    Attributes
    ----------
    name:
        What the operator calls it (``phase-A``); reported with a clearance.
    points_ned_m:
        At least 2 points, local NED (m). Repeated points are harmless (a zero-length piece
        is a point). With ``sag_m`` > 0: exactly the two attachment points.
    sag_m:
        0 (default): the conductor is the polyline through its points. > 0: it is the
        catenary hanging between its two attachment points, in the vertical plane through
        them, whose sag is ``sag_m``: the vertical distance from the chord (the straight line
        between the attachments) down to the curve at the horizontal mid-point of the span.
        With the attachments at one height that is the lowest point, ``sag_m`` below them.
        The attachments must be apart horizontally.
    """

    name: str
    points_ned_m: tuple[Vec3, ...]
    sag_m: float = 0.0
    # (start, end, start -> end, |start -> end|²) per polyline segment, for the hot path.
    _segments: tuple[tuple[Vec3, Vec3, Vec3, float], ...] = field(
        init=False, repr=False, compare=False
    )
    # Arc length from the first point to each point (polyline).
    _cum_m: tuple[float, ...] = field(init=False, repr=False, compare=False)
    _catenary: _Catenary | None = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not self.name:
            raise GuidanceError("conductor: needs a name")
        pts = self.points_ned_m
        if len(pts) < 2:
            raise GuidanceError(f"conductor {self.name!r}: needs at least 2 points, got {len(pts)}")
        for i, p in enumerate(pts):
            if not is_finite(p):
                raise GuidanceError(f"conductor {self.name!r}: point {i + 1} is not finite: {p}")
        if not (math.isfinite(self.sag_m) and self.sag_m >= 0.0):
            raise GuidanceError(
                f"conductor {self.name!r}: sag_m must be a finite number >= 0, got {self.sag_m}"
            )
        segs = []
        cum = [0.0]
        for a, b in itertools.pairwise(pts):
            d = sub(b, a)
            segs.append((a, b, d, dot(d, d)))
            cum.append(cum[-1] + math.sqrt(dot(d, d)))
        object.__setattr__(self, "_segments", tuple(segs))
        object.__setattr__(self, "_cum_m", tuple(cum))
        cat = None
        if self.sag_m > 0.0:
            if len(pts) != 2:
                raise GuidanceError(
                    f"conductor {self.name!r}: a sag needs exactly 2 points (one span), "
                    f"got {len(pts)}"
                )
            if math.hypot(pts[1][0] - pts[0][0], pts[1][1] - pts[0][1]) == 0.0:
                raise GuidanceError(
                    f"conductor {self.name!r}: a sag needs the 2 points apart horizontally"
                )
            cat = _Catenary.through(pts[0], pts[1], self.sag_m)
        object.__setattr__(self, "_catenary", cat)

    @property
    def is_catenary(self) -> bool:
        """True for a catenary span (``sag_m`` > 0), False for a polyline."""
        return self._catenary is not None

    @property
    def length_m(self) -> float:
        """Length along the conductor (m): the arc length of the catenary, or of the polyline."""
        return self._cum_m[-1] if self._catenary is None else self._catenary.length_m

    @property
    def catenary_a_m(self) -> float | None:
        """The catenary parameter a = H/w (m, the radius of curvature at its vertex), or None."""
        return None if self._catenary is None else self._catenary.a_m

    def distance_m(self, pos_ned_m: Vec3) -> float:
        """Distance from a position (local NED m) to the conductor (m)."""
        if self._catenary is not None:
            return math.sqrt(self._catenary.distance_sq(pos_ned_m))
        best_sq = math.inf
        px, py, pz = pos_ned_m
        for (ax, ay, az), _, (dx, dy, dz), dd in self._segments:
            wx, wy, wz = px - ax, py - ay, pz - az
            t = 0.0 if dd == 0.0 else min(max((wx * dx + wy * dy + wz * dz) / dd, 0.0), 1.0)
            ex, ey, ez = wx - t * dx, wy - t * dy, wz - t * dz
            sq = ex * ex + ey * ey + ez * ez
            if sq < best_sq:
                best_sq = sq
        return math.sqrt(best_sq)

    def segment_distance_m(self, a_ned_m: Vec3, b_ned_m: Vec3) -> tuple[float, Vec3]:
        """Minimum distance from the segment a-b to the conductor, and the point on a-b.

        Exact for a polyline; within ``SEGMENT_TOL_M`` (never below the truth) for a
        catenary. Ties keep the first conductor segment.
        """
        if self._catenary is not None:
            return self._catenary.segment_distance(a_ned_m, b_ned_m)
        best_d = math.inf
        best_on = a_ned_m
        for p, q, _, _ in self._segments:
            d, on_ab, _ = segment_distance(a_ned_m, b_ned_m, p, q)
            if d < best_d:
                best_d, best_on = d, on_ab
        return best_d, best_on


def point_along(conductor: Conductor, at_m: float) -> tuple[Vec3, Vec3]:
    """The point of ``conductor`` at distance ``at_m`` along it, and its unit tangent there.

    Distance is arc length from the first point (0 .. ``conductor.length_m``); the tangent
    points towards the last point. On a polyline, a point at a vertex takes the tangent of the
    piece that starts there (the last piece at the end); zero-length pieces are skipped.

    Raises
    ------
    GuidanceError
        ``at_m`` is not finite or not within [0, length] (to 1e-9 m), or the conductor has
        no length (all its points equal).
    """
    length = conductor.length_m
    if not math.isfinite(at_m) or not -1e-9 <= at_m <= length + 1e-9:
        raise GuidanceError(
            f"conductor {conductor.name!r}: {at_m} m is not along it (0 .. {length:.3f} m)"
        )
    if length == 0.0:
        raise GuidanceError(f"conductor {conductor.name!r}: has no length")
    at_m = min(max(at_m, 0.0), length)
    cat = conductor._catenary
    if cat is not None:
        return cat.along(at_m)
    cum = conductor._cum_m
    # The piece with cum[i] <= at_m < cum[i + 1] (so of non-zero length); at the end the last
    # piece of non-zero length.
    i = bisect.bisect_right(cum, at_m) - 1
    if i >= len(cum) - 1:
        i = max(j for j in range(len(cum) - 1) if cum[j + 1] > cum[j])
    a, _, d, dd = conductor._segments[i]
    n = math.sqrt(dd)
    t = min(max((at_m - cum[i]) / n, 0.0), 1.0)
    return add_scaled(a, d, t), (d[0] / n, d[1] / n, d[2] / n)


def arc_length_at(conductor: Conductor, point_ned_m: Vec3, guess_m: float, steps: int = 3) -> float:
    """The arc length along ``conductor`` nearest ``point_ned_m`` (m), from ``guess_m``: Newton
    steps on ``point_along``, each moving the guess by the point's offset along the tangent.
    Near the conductor (a wheel on it, a robot walking it) a few steps converge; the result is
    clamped to the span only inside each step, so a point past an end reads past it."""
    at = guess_m
    for _ in range(steps):
        q, t = point_along(conductor, min(max(at, 0.0), conductor.length_m))
        at += sum((point_ned_m[k] - q[k]) * t[k] for k in range(3))
    return at


# ------------------------------------------------------------------------------ towers


@dataclass(frozen=True, slots=True)
class Tower:
    """A tower (pylon with its cross-arms) as an axis-aligned box, local NED (m).

    An obstacle for the vehicle, not for the conductors: the conductors attached to it touch
    it, and no distance between the two is computed.

    Attributes
    ----------
    name:
        What the operator calls it (``T1``); reported with a clearance.
    base_ned_m:
        The centre of the base, local NED (m).
    size_m:
        (north extent, east extent, height) (m), each > 0: the box spans
        north ± extent/2 and east ± extent/2 about the base, and from the base's down
        coordinate up to ``height`` above it (down from base_d - height to base_d).
    """

    name: str
    base_ned_m: Vec3
    size_m: Vec3
    _lo: Vec3 = field(init=False, repr=False, compare=False)
    _hi: Vec3 = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not self.name:
            raise GuidanceError("tower: needs a name")
        if not is_finite(self.base_ned_m):
            raise GuidanceError(f"tower {self.name!r}: base is not finite: {self.base_ned_m}")
        if not (is_finite(self.size_m) and min(self.size_m) > 0.0):
            raise GuidanceError(f"tower {self.name!r}: size must be > 0, got {self.size_m}")
        (n, e, d), (sn, se, h) = self.base_ned_m, self.size_m
        object.__setattr__(self, "_lo", (n - 0.5 * sn, e - 0.5 * se, d - h))
        object.__setattr__(self, "_hi", (n + 0.5 * sn, e + 0.5 * se, d))

    @property
    def box_ned_m(self) -> tuple[Vec3, Vec3]:
        """(least corner, greatest corner) of the box, local NED (m)."""
        return self._lo, self._hi

    def contains(self, pos_ned_m: Vec3) -> bool:
        """True when ``pos_ned_m`` is strictly inside the box (not on its faces)."""
        lo, hi = self._lo, self._hi
        return all(lo[k] < pos_ned_m[k] < hi[k] for k in range(3))

    def distance_m(self, pos_ned_m: Vec3) -> float:
        """Distance from a position to the box (m); 0 on and inside it."""
        lo, hi = self._lo, self._hi
        sq = 0.0
        for k in range(3):
            v = pos_ned_m[k]
            e = lo[k] - v if v < lo[k] else (v - hi[k] if v > hi[k] else 0.0)
            sq += e * e
        return math.sqrt(sq)

    def segment_distance_m(self, a_ned_m: Vec3, b_ned_m: Vec3) -> tuple[float, Vec3]:
        """Exact minimum distance from the segment a-b to the box, and the point on a-b.

        Along the segment, p(t) = a + t(b - a), the squared distance to the box is a sum of
        per-axis terms, each 0 inside the slab lo_k..hi_k and a square outside it: between
        the parameters where p(t) crosses a slab face it is one convex quadratic in t. Its
        minimum on each such interval (clamped vertex) is exact; the least over the at most
        seven intervals is the answer (0 when the segment enters the box).
        """
        lo, hi = self._lo, self._hi
        d = sub(b_ned_m, a_ned_m)
        ts = [0.0, 1.0]
        for k in range(3):
            if d[k] != 0.0:
                for face in (lo[k], hi[k]):
                    t = (face - a_ned_m[k]) / d[k]
                    if 0.0 < t < 1.0:
                        ts.append(t)
        ts.sort()
        best_d = math.inf
        best_on = a_ned_m
        for t0, t1 in itertools.pairwise(ts):
            tm = 0.5 * (t0 + t1)
            qa = 0.0  # quadratic qa·t² + 2·qb·t + const over the axes outside their slab
            qb = 0.0
            for k in range(3):
                v = a_ned_m[k] + tm * d[k]
                out = lo[k] if v < lo[k] else (hi[k] if v > hi[k] else None)
                if out is not None:
                    qa += d[k] * d[k]
                    qb += (a_ned_m[k] - out) * d[k]
            t = t0 if qa == 0.0 else min(max(-qb / qa, t0), t1)
            on = add_scaled(a_ned_m, d, t)
            dd = self.distance_m(on)
            if dd < best_d:
                best_d, best_on = dd, on
        return best_d, best_on


# ------------------------------------------------------------------------------ clearance


def clearance_m(obstacles: Sequence[Obstacle], pos_ned_m: Vec3) -> tuple[float, str]:
    """Distance from a position to the nearest obstacle (conductor or tower).

    Parameters
    ----------
    obstacles:
        The conductors and towers (local NED m).
    pos_ned_m:
        The position, local NED (m).

    Returns
    -------
    tuple
        (distance m, name of the nearest obstacle); ``(inf, "")`` without obstacles. Ties keep
        the first obstacle.
    """
    best = math.inf
    best_name = ""
    for ob in obstacles:
        d = ob.distance_m(pos_ned_m)
        if d < best:
            best, best_name = d, ob.name
    return best, best_name


def path_clearance(path: WaypointPath, obstacles: Sequence[Obstacle]) -> tuple[float, str, Vec3]:
    """Minimum distance between the path polyline and the obstacles (conductors, towers).

    Exact for polylines and towers, within ``SEGMENT_TOL_M`` for catenary spans.

    Parameters
    ----------
    path:
        The waypoint path (local NED m).
    obstacles:
        The conductors and towers (local NED m).

    Returns
    -------
    tuple
        (distance m, name of the nearest obstacle, the point of the path where it is
        reached, local NED m). ``(inf, "", first waypoint)`` without obstacles. Ties keep the
        first pair found, in path order then obstacle order.
    """
    best_d = math.inf
    best_name = ""
    best_where = path.waypoints_ned_m[0]
    for seg in path.segments:
        for ob in obstacles:
            d, on_path = ob.segment_distance_m(seg.start_ned_m, seg.end_ned_m)
            if d < best_d:
                best_d, best_name, best_where = d, ob.name, on_path
    return best_d, best_name, best_where
