"""The ground station's local NED -> global conversion, checked against ArduPilot's own maths."""

from __future__ import annotations

import math

import pytest

from fplir_companion.mavlink.groundstation import (
    LOCATION_SCALING_FACTOR_M,
    GlobalOrigin,
    ned_to_global_e7,
)

ORIGIN = GlobalOrigin(-353632610, 1491652300, 584000)


def test_one_metre_north_is_90_e7_degrees_of_latitude() -> None:
    # 1 m / (0.0111318845 m per 1e-7 deg) = 89.83 -> 90.
    lat, lon = ned_to_global_e7(ORIGIN, 1.0, 0.0)
    assert (lat - ORIGIN.lat_e7, lon - ORIGIN.lon_e7) == (90, 0)


def test_east_is_scaled_by_the_cosine_of_the_latitude() -> None:
    # At -35.36°, cos = 0.8155: 100 m east = 100 / 0.0111318845 / 0.8155 = 11016 e-7 deg.
    lat, lon = ned_to_global_e7(ORIGIN, 0.0, 100.0)
    assert lat == ORIGIN.lat_e7
    assert lon - ORIGIN.lon_e7 == 11016


@pytest.mark.parametrize(("north_m", "east_m"), [(6.0, 8.0), (1.0, 12.0), (-20.0, 23.2)])
def test_ardupilots_distance_back_is_within_the_e7_rounding(north_m: float, east_m: float) -> None:
    lat, lon = ned_to_global_e7(ORIGIN, north_m, east_m)
    # ArduPilot's Location::get_distance_NE: scale at the mean latitude.
    scale = math.cos(math.radians((lat + ORIGIN.lat_e7) / 2.0 * 1e-7))
    back_n = (lat - ORIGIN.lat_e7) * LOCATION_SCALING_FACTOR_M
    back_e = (lon - ORIGIN.lon_e7) * LOCATION_SCALING_FACTOR_M * scale
    # Half a unit of 1e-7 degree: 5.6 mm north, 4.5 mm east at this latitude.
    assert back_n == pytest.approx(north_m, abs=0.0056)
    assert back_e == pytest.approx(east_m, abs=0.0046)
