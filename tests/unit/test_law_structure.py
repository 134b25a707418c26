"""The law's own bookkeeping: records built field by field, tables derived once per guidance."""

from __future__ import annotations

import dataclasses
import inspect
import math

import pytest

from fplir_companion.errors import GuidanceError
from fplir_companion.guidance import law
from fplir_companion.guidance.law import (
    GuidanceOutput,
    acceptance_radius_m,
    corner_speed_m_s,
    initial_state,
    make_guidance,
    step,
)
from fplir_companion.guidance.params import METHODS, method_params
from fplir_companion.guidance.path import WaypointPath

ZIGZAG = WaypointPath(
    "zigzag",
    ((0.0, 0.0, 0.0), (4.0, 0.0, 0.0), (4.0, 3.0, -1.0), (8.0, 3.0, -1.0), (8.0, 6.0, -1.0)),
)


def test_new_output_sets_each_field_from_its_own_keyword() -> None:
    names = GuidanceOutput._fields
    params = inspect.signature(law._new_output).parameters
    assert tuple(params) == names
    assert all(p.kind is inspect.Parameter.KEYWORD_ONLY for p in params.values())
    out = law._new_output(**{name: f"<{name}>" for name in names})  # type: ignore[arg-type]
    assert type(out) is GuidanceOutput
    assert out._asdict() == {name: f"<{name}>" for name in names}


@pytest.mark.parametrize("method", METHODS)
def test_track_fills_in_every_field(method: str) -> None:
    g = make_guidance(ZIGZAG, method_params(method, 0.3))
    for segment in range(len(ZIGZAG.segments)):
        track = law._track(g, segment, (2.0, 0.5, -0.2), 0.3)
        values = {f.name: getattr(track, f.name) for f in dataclasses.fields(track)}
        assert values["segment"] == segment
        assert 0.0 <= values["proj_along_m"] <= ZIGZAG.segments[segment].length_m


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("speed_m_s", [0.2, 1.5])
def test_corner_table_is_the_switching_rule(method: str, speed_m_s: float) -> None:
    p = method_params(method, speed_m_s, corner_speed=True, end_radius_m=0.1)
    g = make_guidance(ZIGZAG, p)
    last = len(ZIGZAG.waypoints_ned_m) - 1
    for wp, corner in enumerate(g._corners):
        angle = ZIGZAG.corner_angles_rad[wp]
        f = g.fillets[wp] if g.fillets else None
        assert corner.angle_rad == angle
        assert corner.speed_m_s == corner_speed_m_s(p, angle)
        assert corner.tangent_m == (f.tangent_m if f is not None else 0.0)
        if wp == last:
            assert (corner.fixed_radius_m, corner.lead_m) == (0.1, 0.0)
        elif f is not None:
            assert (corner.fixed_radius_m, corner.lead_m) == (f.tangent_m, f.tangent_m)
        elif p.switcher == "fixed":
            assert (corner.fixed_radius_m, corner.lead_m) == (p.r0_m, 0.0)
        else:
            assert corner.fixed_radius_m is None
            assert corner.lead_m == 0.0
            # Eq. 5 at the robot's speed, as the switcher computes it.
            track = law._track(g, wp - 1, ZIGZAG.waypoints_ned_m[wp - 1], 0.4)
            assert track.acceptance_radius_m == acceptance_radius_m(p, 0.4, angle)


def test_derived_tables_follow_the_parameters() -> None:
    g = make_guidance(ZIGZAG, method_params("paper", 0.2))
    assert g == make_guidance(ZIGZAG, method_params("paper", 0.2))
    assert "_limits" not in repr(g)
    faster = dataclasses.replace(g, params=method_params("paper", 0.8))
    assert faster._limits.speed_m_s == 0.8
    assert faster._corners[1].speed_m_s == 0.8
    assert g._limits.speed_m_s == 0.2
    assert [f.segment for f in g._frames] == list(ZIGZAG.segments)


def test_state_is_kept_until_a_switch() -> None:
    g = make_guidance(ZIGZAG, method_params("traditional", 0.2))
    st0 = initial_state(g)
    st1, out = step(g, st0, (1.0, 0.1, 0.0), (0.2, 0.0, 0.0), 0.1)
    assert st1 is st0
    assert out.switched_at == -1
    st2, out = step(g, st0, (3.9, 0.0, 0.0), (0.2, 0.0, 0.0), 0.1)
    assert (st2.segment, st2.done, out.switched_at, out.segment) == (1, False, 1, 1)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
@pytest.mark.parametrize("k", range(6))
def test_any_non_finite_input_is_refused(bad: float, k: int) -> None:
    g = make_guidance(ZIGZAG, method_params("traditional", 0.2))
    values = [1.0, 0.1, 0.0, 0.2, 0.0, 0.0]
    values[k] = bad
    pos = (values[0], values[1], values[2])
    vel = (values[3], values[4], values[5])
    with pytest.raises(GuidanceError, match="not finite"):
        step(g, initial_state(g), pos, vel, 0.1)


@pytest.mark.parametrize(
    ("pos", "vel"),
    [
        ((1.0e150, -1.0e150, 5.0e-324), (0.2, 0.0, 0.0)),
        ((1.0, 0.0, 0.0), (1.0e150, -1.0e150, 5.0e-324)),
    ],
)
def test_extreme_finite_inputs_are_not_refused(
    pos: tuple[float, float, float], vel: tuple[float, float, float]
) -> None:
    g = make_guidance(ZIGZAG, method_params("traditional", 0.2))
    _, out = step(g, initial_state(g), pos, vel, 0.1)
    assert all(math.isfinite(c) for c in out.vel_ned_m_s)
