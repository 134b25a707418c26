"""The ``guidance`` payload: the setpoint guidance sends, with trajectory setpoints' position
target (``pos_sp_ned_m``) beside the velocity, as zenoh and the flight log carry it."""

from __future__ import annotations

import json
import math

import pytest

from fplir_companion.guidance.law import GuidanceOutput
from fplir_companion.service.payloads import guidance_payload
from fplir_companion.telemetry.logchannels import GUIDANCE, SCHEMAS
from fplir_companion.telemetry.publisher import encode_payload
from fplir_companion.telemetry.scene import GUIDANCE_SCHEMA


def output(target_ned_m: tuple[float, float, float] | None) -> GuidanceOutput:
    return GuidanceOutput(
        vel_ned_m_s=(0.48, 0.1, 0.0),
        accel_ned_m_s2=(0.0, 0.25, 0.0),
        yaw_rad=0.2,
        speed_m_s=0.49,
        segment=1,
        switched_at=-1,
        done=False,
        proj_ned_m=(3.0, 0.5, -3.0),
        los_ned_m=(3.4, 0.6, -3.0),
        d_e_m=0.02,
        h_e_m=0.0,
        psi_e_rad=0.01,
        gamma_e_rad=0.0,
        acceptance_radius_m=0.4,
        dist_to_wp_m=2.5,
        target_ned_m=target_ned_m,
    )


def test_trajectory_setpoints_publish_the_position_target_with_the_velocity_sent() -> None:
    p = guidance_payload(12.5, output((3.1, 0.52, -3.0)))
    assert p["pos_sp_ned_m"] == [3.1, 0.52, -3.0]
    assert p["vel_sp_ned_m_s"] == [0.48, 0.1, 0.0]
    assert p["accel_sp_ned_m_s2"] == [0.0, 0.25, 0.0]
    assert p["t_s"] == 12.5 and p["segment"] == 2  # segments from 1
    msg = json.loads(encode_payload(p, "fplir1"))
    assert msg["pos_sp_ned_m"] == [3.1, 0.52, -3.0] and msg["vehicle_id"] == "fplir1"


def test_velocity_setpoints_publish_no_position_target() -> None:
    p = guidance_payload(1.0, output(None))
    assert p["pos_sp_ned_m"] is None
    assert json.loads(encode_payload(p, "fplir1"))["pos_sp_ned_m"] is None


def test_a_non_finite_target_is_null_in_json() -> None:
    msg = json.loads(encode_payload(guidance_payload(1.0, output((math.nan, 0.0, -3.0))), "v"))
    assert msg["pos_sp_ned_m"] == [None, 0.0, -3.0]


@pytest.mark.parametrize("schema", [SCHEMAS[GUIDANCE], GUIDANCE_SCHEMA])
def test_the_schemas_name_every_key_of_the_payload(schema: dict[str, object]) -> None:
    props = schema["properties"]
    assert isinstance(props, dict)
    keys = set(guidance_payload(1.0, output((0.0, 0.0, -3.0))))
    assert keys <= set(props)
    assert "null" in props["pos_sp_ned_m"]["type"]
