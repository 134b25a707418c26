"""The air the vehicle flies in: a steady wind plus Dryden turbulence (MIL-F-8785C, low
altitude), seeded and pure.

Every model flies the same air: ``fplir-sitl`` (``sitl.sim``), the FPLIR physics under
ArduCopter (``sitl.ardupilot_json``) and the kinematic model of ``compare`` (a drift, see
``sitl.kinematic.drift``) all ask :meth:`Wind.at` for the air's velocity at a simulated time.

Steady wind
-----------
``steady_ned_m_s``: the mean velocity of the air (where it moves *to*), local NED, m/s.

Gusts: the Dryden model
-----------------------
The gust is a stationary Gaussian process on three axes: ``u`` along the mean wind's horizontal
direction (north when there is none), ``v`` horizontal to its right, ``w`` down. Each axis is
white noise through the Dryden forming filter of MIL-F-8785C (§3.7.2.2, "Dryden form"), with
``V`` the speed at which the frozen turbulence field is carried past the vehicle::

    H_u(s) = σ_u · sqrt(2 L_u / (π V)) / (1 + (L_u / V) s)
    H_v(s) = σ_v · sqrt(L_v / (π V)) · (1 + sqrt(3) (L_v / V) s) / (1 + (L_v / V) s)²
    H_w(s) = σ_w · sqrt(L_w / (π V)) · (1 + sqrt(3) (L_w / V) s) / (1 + (L_w / V) s)²

whose autocorrelations are, with T = L / V (the scale length's time constant)::

    R_u(τ) = σ_u² e^(−τ/T_u)
    R_v(τ) = σ_v² e^(−τ/T_v) (1 − τ / (2 T_v)),   R_w likewise with T_w.

Low-altitude parameters (MIL-F-8785C §3.7.2.3, h in feet, 10 ≤ h ≤ 1000)::

    L_w = h,   L_u = L_v = h / (0.177 + 0.000823 h)^1.2
    σ_w = 0.1 W20,   σ_u / σ_w = σ_v / σ_w = 1 / (0.177 + 0.000823 h)^0.4

where W20 is the wind speed at 20 ft (6.1 m). ``gust_std_m_s`` is the horizontal intensity
σ_u = σ_v; σ_w follows from the ratio. At the reference height h = 20 ft (``altitude_m``'s
default): L_u = L_v = 43.8 m, L_w = 6.1 m, σ_w = 0.518 σ_u; a W20 of 5 m/s gives
σ_w = 0.5 m/s and σ_u = 0.97 m/s (:func:`sigma_for_wind20`): about the 1 m/s gust of a 5 m/s
wind (the standard's "light" turbulence is W20 = 15 kt, 7.7 m/s). The scale
lengths are taken at the fixed ``altitude_m``, not at the vehicle's height: the air is then the
same whatever the vehicle does, so every model and method flies the same gusts for a seed.

The vehicle hovers or flies at most about 1 m/s, so the field is carried past it by the mean
wind: ``V`` is the steady wind's horizontal speed, at least ``MIN_CONVECTION_M_S`` (1 m/s: a
gust with no mean wind still passes at the vehicle's own pace).

Discretisation
--------------
The gust is sampled every ``sample_s`` (10 ms) of simulated time and held in between, whatever
the physics step (400 Hz in ``fplir-sitl``, ArduCopter's frame rate in the JSON physics, the
0.1 s control period of the kinematic model): every model sees the same samples. The filters
are discretised exactly (not Euler): the states are kept at unit variance, and with r = h / T,
e = exp(−r) for a sample period h:

- ``u``: x ← e x + sqrt(1 − e²) n  (AR(1), the exact sampling of the first-order filter);
- ``v``, ``w``: two cascaded first-order lags of time constant T, x2 = n / (1 + T s),
  x1 = x2 / (1 + T s); the output is (1 + sqrt(3) T s) x1 = (1 − sqrt(3)) x1 + sqrt(3) x2.
  Exactly, x ← Φ x + L n with Φ = e [[1, r], [0, 1]] and L the Cholesky factor of
  Q = P − Φ P Φᵀ, P = [[1/2, 1/2], [1/2, 1]] the stationary covariance:
  Q11 = 1/2 − e² (1/2 + r + r²), Q12 = 1/2 − e² (1/2 + r), Q22 = 1 − e².
  The output's variance is 2, so the gust is σ / sqrt(2) · ((1 − sqrt(3)) x1 + sqrt(3) x2),
  whose autocorrelation is exactly Dryden's R_v above.

The filters start in their stationary distribution (the statistics hold from t = 0).

Noise and purity
----------------
No clock, no global generator. The white noise is drawn from a ``random.Random(seed)`` passed
in (:meth:`Wind.generator`): five normals per sample (Box–Muller on its uniforms), in order,
so sample k's noise is fixed by the seed. The whole gust state is :class:`GustState` (the sample index and five filter
states), advanced by the pure recursion :meth:`Wind.advance`; :meth:`Wind.at` is that
recursion evaluated at a time, remembering the last sample and its generator so that calls at
increasing times cost one step per sample (an earlier time starts again from sample 0 with a
fresh generator: the answer is the same, only slower).
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass, field
from typing import NamedTuple

Vec3 = tuple[float, float, float]

ZERO3: Vec3 = (0.0, 0.0, 0.0)
FT_M = 0.3048
#: MIL-F-8785C's low-altitude model holds from 10 ft; below, its values at 10 ft are used.
MIN_ALTITUDE_M = 10.0 * FT_M
#: ... and up to 1000 ft.
MAX_ALTITUDE_M = 1000.0 * FT_M
#: The reference height of the low-altitude intensities (W20: the wind at 20 ft).
REFERENCE_ALTITUDE_M = 20.0 * FT_M
#: Slowest speed at which the turbulence field passes the vehicle (m/s).
MIN_CONVECTION_M_S = 1.0
#: Gust sample period (s of simulated time).
SAMPLE_S = 0.01

_SQRT3 = math.sqrt(3.0)
_SQRT_HALF = math.sqrt(0.5)
_TWO_PI = 2.0 * math.pi


def _normals(rng: random.Random) -> tuple[float, float, float, float, float]:
    """Five independent standard normals from ``rng``: Box–Muller on its uniforms (three
    pairs, the sixth value unused; ``1 - random()`` is in (0, 1], so the log is finite)."""
    rand, log, sqrt, cos, sin = rng.random, math.log, math.sqrt, math.cos, math.sin
    a = sqrt(-2.0 * log(1.0 - rand()))
    b = _TWO_PI * rand()
    c = sqrt(-2.0 * log(1.0 - rand()))
    d = _TWO_PI * rand()
    e = sqrt(-2.0 * log(1.0 - rand()))
    return (a * cos(b), a * sin(b), c * cos(d), c * sin(d), e * cos(_TWO_PI * rand()))


def dryden_scales(altitude_m: float) -> tuple[float, float, float]:
    """MIL-F-8785C low-altitude scale lengths (L_u, L_v, L_w) in m at ``altitude_m`` (held
    at its bounds outside 10–1000 ft)."""
    h_ft = min(max(altitude_m, MIN_ALTITUDE_M), MAX_ALTITUDE_M) / FT_M
    l_u_ft = h_ft / (0.177 + 0.000823 * h_ft) ** 1.2
    return (l_u_ft * FT_M, l_u_ft * FT_M, h_ft * FT_M)


def vertical_ratio(altitude_m: float) -> float:
    """σ_w / σ_u of MIL-F-8785C's low-altitude model at ``altitude_m``: (0.177 + 0.000823 h)^0.4."""
    h_ft = min(max(altitude_m, MIN_ALTITUDE_M), MAX_ALTITUDE_M) / FT_M
    return float((0.177 + 0.000823 * h_ft) ** 0.4)


def sigma_for_wind20(wind20_m_s: float, altitude_m: float = REFERENCE_ALTITUDE_M) -> float:
    """The horizontal intensity σ_u = σ_v (m/s) MIL-F-8785C gives for a wind of ``wind20_m_s``
    at 20 ft: σ_w = 0.1 W20, σ_u = σ_w / (0.177 + 0.000823 h)^0.4."""
    return 0.1 * wind20_m_s / vertical_ratio(altitude_m)


class GustState(NamedTuple):
    """The whole state of the gust: the sample index and the unit-variance filter states.

    Attributes
    ----------
    k : sample index (the gust holds it from ``k * sample_s`` to the next sample).
    u : the longitudinal filter's state.
    v1, v2 : the lateral filter's two states.
    w1, w2 : the vertical filter's two states.
    """

    k: int
    u: float
    v1: float
    v2: float
    w1: float
    w2: float


@dataclass(frozen=True, slots=True)
class _Discrete:
    """Per-sample constants of the three filters (see the module docstring)."""

    a_u: float
    b_u: float
    e_v: float
    r_v: float
    l11_v: float
    l21_v: float
    l22_v: float
    e_w: float
    r_w: float
    l11_w: float
    l21_w: float
    l22_w: float
    # The output: sigma_u, sigma_v (1 - sqrt 3) / sqrt 2, sigma_v sqrt 3 / sqrt 2, the same
    # for w, and the u axis (cos, sin of the mean wind's direction).
    s_u: float
    s_v1: float
    s_v2: float
    s_w1: float
    s_w2: float
    axis_c: float
    axis_s: float


def _second_order(h_s: float, t_s: float) -> tuple[float, float, float, float, float]:
    """e, r and the Cholesky factor (l11, l21, l22) of one second-order Dryden filter."""
    r = h_s / t_s
    e = math.exp(-r)
    e2 = e * e
    q11 = 0.5 - e2 * (0.5 + r + r * r)
    q12 = 0.5 - e2 * (0.5 + r)
    q22 = 1.0 - e2
    l11 = math.sqrt(max(q11, 0.0))
    l21 = q12 / l11 if l11 > 0.0 else 0.0
    l22 = math.sqrt(max(q22 - l21 * l21, 0.0))
    return e, r, l11, l21, l22


class _Memo:
    """The last sample :meth:`Wind.at` computed (one tuple, replaced whole)."""

    __slots__ = ("discrete", "last")

    def __init__(self) -> None:
        self.last: tuple[GustState, Vec3, random.Random] | None = None
        self.discrete: _Discrete | None = None


@dataclass(frozen=True)
class Wind:
    """Steady wind plus seeded Dryden gusts (see the module docstring).

    Parameters
    ----------
    steady_ned_m_s : tuple of float
        Mean velocity of the air, NED, m/s.
    gust_std_m_s : float
        Horizontal gust intensity σ_u = σ_v (m/s); σ_w = ``vertical_ratio`` × it; 0: no gusts.
    seed : int
        Seed of the gust's white noise.
    altitude_m : float
        Height at which the scale lengths and σ_w / σ_u are taken (m; default 20 ft).
    sample_s : float
        Gust sample period (s).
    """

    steady_ned_m_s: Vec3 = ZERO3
    gust_std_m_s: float = 0.0
    seed: int = 0
    altitude_m: float = REFERENCE_ALTITUDE_M
    sample_s: float = SAMPLE_S
    _memo: _Memo = field(default_factory=_Memo, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        for name in ("gust_std_m_s", "altitude_m", "sample_s"):
            v = getattr(self, name)
            if not math.isfinite(v) or v < 0.0 or (name == "sample_s" and v == 0.0):
                raise ValueError(f"Wind.{name} must be finite and >= 0 (sample_s > 0), got {v}")
        if not all(math.isfinite(x) for x in self.steady_ned_m_s):
            raise ValueError(f"Wind.steady_ned_m_s must be finite, got {self.steady_ned_m_s}")

    # --- the model's constants ---

    @property
    def convection_m_s(self) -> float:
        """V: the speed the turbulence field passes the vehicle at (m/s)."""
        n, e, _ = self.steady_ned_m_s
        return max(math.hypot(n, e), MIN_CONVECTION_M_S)

    @property
    def scales_m(self) -> tuple[float, float, float]:
        """Scale lengths (L_u, L_v, L_w), m."""
        return dryden_scales(self.altitude_m)

    @property
    def time_constants_s(self) -> tuple[float, float, float]:
        """(T_u, T_v, T_w) = L / V, s."""
        v = self.convection_m_s
        lu, lv, lw = self.scales_m
        return (lu / v, lv / v, lw / v)

    @property
    def sigmas_m_s(self) -> Vec3:
        """(σ_u, σ_v, σ_w), m/s."""
        s = self.gust_std_m_s
        return (s, s, s * vertical_ratio(self.altitude_m))

    @property
    def _axes(self) -> tuple[float, float]:
        """cos and sin of the mean wind's horizontal direction (the u axis); north if none."""
        n, e, _ = self.steady_ned_m_s
        h = math.hypot(n, e)
        return (1.0, 0.0) if h < 1e-9 else (n / h, e / h)

    def discrete(self) -> _Discrete:
        """The per-sample constants of the three filters."""
        t_u, t_v, t_w = self.time_constants_s
        h = self.sample_s
        a_u = math.exp(-h / t_u)
        ev, rv, v11, v21, v22 = _second_order(h, t_v)
        ew, rw, w11, w21, w22 = _second_order(h, t_w)
        su, sv, sw = self.sigmas_m_s
        c1 = (1.0 - _SQRT3) * _SQRT_HALF
        c2 = _SQRT3 * _SQRT_HALF
        c, s = self._axes
        return _Discrete(a_u, math.sqrt(1.0 - a_u * a_u), ev, rv, v11, v21, v22,
                         ew, rw, w11, w21, w22,
                         su, sv * c1, sv * c2, sw * c1, sw * c2, c, s)  # fmt: skip

    def generator(self) -> random.Random:
        """A fresh generator of the gust's white noise, seeded with ``seed``: pass it to
        :meth:`initial`, then to every :meth:`advance`, in order."""
        return random.Random(self.seed)

    def initial(self, rng: random.Random) -> GustState:
        """Sample 0: the filters drawn from their stationary distribution (``rng``'s first
        five normals)."""
        n0, n1, n2, n3, n4 = _normals(rng)
        r2 = _SQRT_HALF
        return GustState(0, n0, r2 * n1, r2 * (n1 + n2), r2 * n3, r2 * (n3 + n4))

    def advance(
        self, state: GustState, rng: random.Random, d: _Discrete | None = None
    ) -> GustState:
        """The next sample's state (exact discretisation over ``sample_s``), drawing five
        normals from ``rng``; ``d``: the constants of ``discrete()``, when kept."""
        if d is None:
            d = self.discrete()
        n0, n1, n2, n3, n4 = _normals(rng)
        _, u, v1, v2, w1, w2 = state
        return GustState(
            state.k + 1,
            d.a_u * u + d.b_u * n0,
            d.e_v * (v1 + d.r_v * v2) + d.l11_v * n1,
            d.e_v * v2 + d.l21_v * n1 + d.l22_v * n2,
            d.e_w * (w1 + d.r_w * w2) + d.l11_w * n3,
            d.e_w * w2 + d.l21_w * n3 + d.l22_w * n4,
        )

    def gust_uvw_m_s(self, state: GustState, d: _Discrete | None = None) -> Vec3:
        """The gust of ``state`` on the Dryden axes (u along the mean wind, v right, w down)."""
        if d is None:
            d = self.discrete()
        return (d.s_u * state.u, d.s_v1 * state.v1 + d.s_v2 * state.v2,
                d.s_w1 * state.w1 + d.s_w2 * state.w2)  # fmt: skip

    def velocity_ned_m_s(self, state: GustState, d: _Discrete | None = None) -> Vec3:
        """Steady wind plus the gust of ``state``, NED, m/s."""
        if d is None:
            d = self.discrete()
        u, v, w = self.gust_uvw_m_s(state, d)
        c, s = d.axis_c, d.axis_s
        n, e, down = self.steady_ned_m_s
        return (n + c * u - s * v, e + s * u + c * v, down + w)

    # --- as a function of time ---

    def sample_index(self, t_s: float) -> int:
        """The sample in force at ``t_s`` (a hair of rounding is forgiven at the boundaries)."""
        return max(0, math.floor(t_s / self.sample_s + 1e-9))

    def at(self, t_s: float) -> Vec3:
        """Air velocity (NED, m/s) at simulated time ``t_s``."""
        if self.gust_std_m_s == 0.0:
            return self.steady_ned_m_s
        k = self.sample_index(t_s)
        memo = self._memo
        last = memo.last
        if last is not None and last[0].k == k:
            return last[1]
        if last is not None and last[0].k < k:
            state, rng = last[0], last[2]
        else:
            rng = self.generator()
            state = self.initial(rng)
        d = memo.discrete
        if d is None:
            d = memo.discrete = self.discrete()
        while state.k < k:
            state = self.advance(state, rng, d)
        vel = self.velocity_ned_m_s(state, d)
        memo.last = (state, vel, rng)
        return vel

    def displacement_m(self, t0_s: float, t1_s: float) -> Vec3:
        """∫ wind dt from ``t0_s`` to ``t1_s`` (m, NED): what the air carries a point mass
        by. Exact for the held samples (a sum over the samples between the two times)."""
        if self.gust_std_m_s == 0.0 or t1_s <= t0_s:
            dt = max(t1_s - t0_s, 0.0)
            s = self.steady_ned_m_s
            return (s[0] * dt, s[1] * dt, s[2] * dt)
        out = [0.0, 0.0, 0.0]
        t = t0_s
        h = self.sample_s
        while t < t1_s:
            k = self.sample_index(t)
            t_next = min((k + 1) * h, t1_s)
            if t_next <= t:  # rounding at a boundary
                t_next = min(t + h, t1_s)
            w = self.at(t)
            for i in range(3):
                out[i] += w[i] * (t_next - t)
            t = t_next
        return (out[0], out[1], out[2])
