"""Metrics by hand: error to the polyline, corner windows, convergence times."""

from __future__ import annotations

import math

import pytest

from fplir_companion.guidance.metrics import convergence_time_s, following_error, run_metrics
from fplir_companion.guidance.path import WaypointPath

L = WaypointPath("L", ((0, 0, 0), (10, 0, 0), (10, 10, 0)))


def test_following_error_parts() -> None:
    e = following_error(L, (5.0, 3.0, -4.0))
    assert e.error_m == pytest.approx(5.0)
    assert e.horizontal_m == pytest.approx(3.0)
    assert e.vertical_m == pytest.approx(4.0)
    # Inside the corner, the nearest point is on the second segment.
    assert following_error(L, (9.0, 5.0, 0.0)).error_m == pytest.approx(1.0)


def test_convergence_time() -> None:
    t = [0.0, 1.0, 2.0, 3.0, 4.0]
    assert convergence_time_s(t, [0.0, 0.2, 0.1, 0.04, 0.01], 0.05) == pytest.approx(3.0)
    assert convergence_time_s(t, [0.0, 0.2, 0.01, 0.2, 0.01], 0.05) == pytest.approx(4.0)
    assert convergence_time_s(t, [0.0, 0.2, 0.1, 0.04, 0.06], 0.05) is None


def test_run_metrics_corner_window() -> None:
    t = [float(k) for k in range(10)]
    e = [0.0, 0.0, 0.0, 0.10, 0.20, 0.08, 0.009, 0.005, 0.0, 0.0]
    m = run_metrics(L, t, e, {1: 3.0, 2: 9.0}, {1: 0.5}, completed=True)
    assert m.rms_error_m == pytest.approx(math.sqrt(sum(x * x for x in e) / 10))
    assert m.max_error_m == pytest.approx(0.2)
    (c,) = m.corners
    assert c.index == 1 and c.angle_deg == pytest.approx(90.0)
    assert c.max_error_m == pytest.approx(0.2)
    assert c.switch_time_s == 3.0
    # Band 5 % of 0.2 = 0.01: inside from t = 6 on -> 3 s; 5 cm band from t = 6 -> 3 s.
    assert c.convergence_time_5pct_s == pytest.approx(3.0)
    assert c.convergence_time_5cm_s == pytest.approx(3.0)
