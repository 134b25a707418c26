"""What a flight is flown with: the service's guidance parameters and a mission's plan, from the
config (``plan``, ``demo``, ``run`` and ``run --mission`` all take them from here)."""

from __future__ import annotations

from pathlib import Path

from fplir_companion.files.config import CompanionConfig
from fplir_companion.files.missionfile import Mission, load_mission
from fplir_companion.guidance.params import GuidanceParams
from fplir_companion.mission.plan import PlanLimits, PlannedStep, plan_mission


def service_params(
    cfg: CompanionConfig, method: str | None, speed_m_s: float | None
) -> GuidanceParams:
    """Guidance parameters the service flies with: the config's, ``improved`` with the vehicle
    profile of ``guidance.profile`` (``guidance.params.for_vehicle``, a built-in profile or a
    profile file's) except where the config sets a value itself."""
    return cfg.guidance.vehicle_params(method, speed_m_s)


def plan_mission_file(
    cfg: CompanionConfig, mission_file: str | Path
) -> tuple[Mission, tuple[PlannedStep, ...]]:
    """A mission file, loaded with walks stopping ``safety.min_clearance_m`` short of towers,
    and its plan to ``plan_limits(cfg)``: what ``plan``, ``demo --mission`` and ``run --mission``
    fly."""
    mission = load_mission(mission_file, tower_stop_m=cfg.safety.min_clearance_m)
    return mission, plan_mission(mission, plan_limits(cfg))


def plan_limits(cfg: CompanionConfig) -> PlanLimits:
    """What a mission's flights are planned to: the config's safety limits and the guidance
    the service flies them with (``service_params``)."""
    s = cfg.safety
    return PlanLimits(
        min_clearance_m=s.min_clearance_m,
        guidance=service_params(cfg, None, None),
        default_speed_m_s=cfg.guidance.speed_m_s,
        max_speed_m_s=s.max_speed_m_s,
        max_accel_m_s2=s.max_accel_m_s2,
    )
