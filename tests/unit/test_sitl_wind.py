"""The air of every model (``sitl/wind.py``): Dryden gusts, MIL-F-8785C low altitude, seeded.

Statistics over long seeded runs against the model's own: each axis's standard deviation
within 10 % of its σ, its autocorrelation at the scale length's time constant T = L / V within
the estimator's spread of Dryden's (e⁻¹ for u, e⁻¹/2 for v and w). The tolerances are about
three times the spread measured over ten seeds (the estimator's own noise: a run of N time
constants estimates a variance to about sqrt(2/N)); the seeds below are fixed, so the tests
are deterministic, and a wrong filter (another spectrum, another σ) misses them by far.
"""

from __future__ import annotations

import math

import pytest

from sitl.autopilot import LandedState, Mode
from sitl.sim import SimConfig, Simulation
from sitl.wind import (
    REFERENCE_ALTITUDE_M,
    SAMPLE_S,
    Wind,
    dryden_scales,
    sigma_for_wind20,
    vertical_ratio,
)

E1 = math.exp(-1.0)


def _series(wind: Wind, duration_s: float) -> list[tuple[float, float, float]]:
    """The gust on the Dryden axes (u, v, w) at every sample of ``duration_s``."""
    rng = wind.generator()
    d = wind.discrete()
    state = wind.initial(rng)
    out = []
    for _ in range(round(duration_s / wind.sample_s)):
        state = wind.advance(state, rng, d)
        out.append(wind.gust_uvw_m_s(state, d))
    return out


def _std_and_autocorrelation(x: list[float], lag: int) -> tuple[float, float]:
    n = len(x)
    mean = sum(x) / n
    dev = [a - mean for a in x]
    var = sum(a * a for a in dev) / n
    cov = sum(dev[i] * dev[i + lag] for i in range(n - lag)) / (n - lag)
    return math.sqrt(var), cov / var


def test_the_low_altitude_parameters_are_mil_f_8785c() -> None:
    # h = 20 ft: L_u = L_v = 20 / (0.177 + 0.000823 * 20)^1.2 ft, L_w = 20 ft,
    # sigma_w / sigma_u = (0.177 + 0.01646)^0.4.
    lu, lv, lw = dryden_scales(REFERENCE_ALTITUDE_M)
    assert lu == pytest.approx(20.0 / 0.19346**1.2 * 0.3048, rel=1e-12)
    assert lu == pytest.approx(43.77, abs=0.01)
    assert lv == lu
    assert lw == pytest.approx(6.096, abs=1e-9)
    assert vertical_ratio(REFERENCE_ALTITUDE_M) == pytest.approx(0.19346**0.4, rel=1e-12)
    # sigma_w = 0.1 W20: a 5 m/s wind at 20 ft gives sigma_w = 0.5, sigma_u = 0.5 / 0.518.
    assert sigma_for_wind20(5.0) == pytest.approx(0.5 / 0.19346**0.4, rel=1e-12)
    # Below 10 ft the standard's values at 10 ft.
    assert dryden_scales(1.0) == dryden_scales(10 * 0.3048)
    wind = Wind((0.0, 5.0, 0.0), 1.0)
    assert wind.time_constants_s == pytest.approx((lu / 5.0, lv / 5.0, lw / 5.0))
    assert wind.sigmas_m_s == pytest.approx((1.0, 1.0, 0.19346**0.4))
    # Calm air: the field still passes at 1 m/s.
    assert Wind((0.0, 0.0, 0.0), 1.0).convection_m_s == 1.0


def test_the_vertical_gust_has_its_sigma_and_dryden_autocorrelation_over_600_s() -> None:
    wind = Wind((0.0, 5.0, 0.0), 1.0, seed=3)
    w = [g[2] for g in _series(wind, 600.0)]
    t_w = wind.time_constants_s[2]
    std, rho = _std_and_autocorrelation(w, round(t_w / SAMPLE_S))
    assert std == pytest.approx(wind.sigmas_m_s[2], rel=0.10)
    assert rho == pytest.approx(0.5 * E1, abs=0.07)
    # Past a few T the gust has forgotten: Dryden's R_w(3 T) = e^-3 (1 - 1.5) < 0, small.
    _, rho3 = _std_and_autocorrelation(w, round(3 * t_w / SAMPLE_S))
    assert rho3 == pytest.approx(-0.5 * math.exp(-3.0), abs=0.07)


def test_the_horizontal_gusts_have_their_sigma_and_dryden_autocorrelation() -> None:
    # A stiff 20 m/s wind shortens T_u = T_v to 2.2 s: 1200 s hold 550 time constants.
    wind = Wind((20.0, 0.0, 0.0), 1.0, seed=5)
    series = _series(wind, 1200.0)
    t_u, t_v, _ = wind.time_constants_s
    std_u, rho_u = _std_and_autocorrelation([g[0] for g in series], round(t_u / SAMPLE_S))
    std_v, rho_v = _std_and_autocorrelation([g[1] for g in series], round(t_v / SAMPLE_S))
    assert std_u == pytest.approx(1.0, rel=0.10)
    assert std_v == pytest.approx(1.0, rel=0.10)
    assert rho_u == pytest.approx(E1, abs=0.10)
    assert rho_v == pytest.approx(0.5 * E1, abs=0.08)
    # u and v are different processes: v's correlation falls faster (the (1 - tau/2T) term).
    assert rho_v < rho_u - 0.1


def test_the_gust_is_on_the_mean_winds_axes() -> None:
    # Wind towards the east: u (along the wind) is the east component, v (its right) south.
    wind = Wind((0.0, 5.0, 0.0), 1.0, seed=2)
    rng, d = wind.generator(), wind.discrete()
    state = wind.advance(wind.initial(rng), rng, d)
    u, v, w = wind.gust_uvw_m_s(state, d)
    n, e, down = wind.velocity_ned_m_s(state, d)
    assert (n, e, down) == pytest.approx((-v, 5.0 + u, w), abs=1e-12)


def test_the_same_seed_gives_the_same_gusts_and_another_seed_others() -> None:
    a, b, c = (
        Wind((1.0, 0.0, 0.0), 1.0, seed=7),
        Wind((1.0, 0.0, 0.0), 1.0, seed=7),
        Wind((1.0, 0.0, 0.0), 1.0, seed=8),
    )
    times = [0.0, 0.004, 1.0, 12.3, 12.3, 40.0]
    assert [a.at(t) for t in times] == [b.at(t) for t in times]
    assert a.at(12.3) != c.at(12.3)
    # Asked out of order (an earlier time starts again from sample 0): the same answers.
    assert [a.at(t) for t in reversed(times)] == [b.at(t) for t in reversed(times)]
    # A function of time: held for a sample, the next sample's value after it.
    assert a.at(12.301) == a.at(12.309)
    assert a.at(12.311) != a.at(12.309)
    # No gust: the steady wind exactly.
    assert Wind((1.0, 2.0, 0.0)).at(5.0) == (1.0, 2.0, 0.0)


def test_the_gusts_displacement_is_the_integral_of_the_held_samples() -> None:
    wind = Wind((0.0, 2.0, 0.0), 0.8, seed=4)
    d = wind.displacement_m(3.0, 3.1)
    by_sample = [wind.at(3.0 + (k + 0.5) * SAMPLE_S) for k in range(10)]
    for axis in range(3):
        assert d[axis] == pytest.approx(sum(w[axis] for w in by_sample) * SAMPLE_S, abs=1e-12)
    # Steady wind alone: w * T.
    assert Wind((1.0, -2.0, 0.5)).displacement_m(1.0, 3.5) == pytest.approx((2.5, -5.0, 1.25))


@pytest.mark.parametrize(
    "bad",
    [
        {"gust_std_m_s": -1.0},
        {"gust_std_m_s": math.nan},
        {"steady_ned_m_s": (math.inf, 0.0, 0.0)},
        {"sample_s": 0.0},
    ],
)
def test_a_bad_wind_is_refused(bad: dict[str, object]) -> None:
    with pytest.raises(ValueError, match="Wind"):
        Wind(**bad)  # type: ignore[arg-type]


@pytest.mark.slow
def test_the_sitl_holds_its_position_in_a_5_m_s_crosswind_with_gusts() -> None:
    """A hover in a 5 m/s east wind with 1 m/s Dryden gusts (MIL-F-8785C's intensity for that
    wind): the built-in autopilot's position loop leans into the wind and holds the point."""
    sim = Simulation(SimConfig(wind=Wind((0.0, 5.0, 0.0), 1.0, seed=1)))
    ap = sim.autopilot
    assert ap.set_mode(Mode.GUIDED, 0.0).accepted
    assert ap.arm(0.0).accepted
    assert ap.takeoff(3.0, 0.0).accepted
    sim.run_for(15.0)
    assert ap.landed_state == LandedState.IN_AIR
    target = (0.0, 0.0, -3.0)
    errs, east = [], []
    for _ in range(400 * 30):
        sim.step()
        errs.append(math.dist(sim.state.pos_ned_m, target))
        east.append(sim.state.pos_ned_m[1])
    # The gusts move it (measured: at most 0.21-0.28 m over three seeds, 8-11 cm on average),
    # the autopilot brings it back: no drift downwind.
    assert max(errs) < 0.5
    assert sum(errs) / len(errs) < 0.2
    assert abs(sum(east) / len(east)) < 0.05
    assert max(errs) > 0.05  # the air did push it
