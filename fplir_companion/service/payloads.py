"""What the service publishes, and when: the ``state``, ``guidance``, event and status payloads
(their keys are an interface: docs/architecture.md) and the vehicle-time clock of the state.

The path service and the work cycle publish the same ``state`` shape, through one builder.
"""

from __future__ import annotations

from typing import Any

from fplir_companion.guidance.law import GuidanceOutput
from fplir_companion.mavlink.messages import Attitude, LocalPosition
from fplir_companion.mission.logic import MissionLogic


def state_due(due_s: float | None, t_s: float, period_s: float) -> float | None:
    """Whether the ``state`` at vehicle time ``t_s`` is due, with ``due_s`` the time it is due
    from (None before the first): the next due time when it is, None when it is not.

    Clocked by the positions themselves (not a wall-clock timer), so that the rate holds per
    simulated second in a sped-up SITL as it does per second on the robot; due times advance by
    whole periods, so the average never falls below the rate.
    """
    due = due_s
    if due is None or abs(t_s - due) > 2.0 * period_s:  # first, a gap, or a reboot
        due = t_s
    if t_s + 0.001 < due:  # 1 ms: time_boot_ms is truncated to whole milliseconds
        return None
    return due + period_s


def state_payload(
    t_s: float, lp: LocalPosition, att: Attitude | None, mode: str, armed: bool, phase: str
) -> dict[str, Any]:
    """A ``state`` sample: the position ``lp`` at vehicle time ``t_s``, the attitude (None
    before the first ATTITUDE), the autopilot's mode and arming, and the runner's phase."""
    return {
        "t_s": t_s,
        "pos_ned_m": list(lp.pos_ned_m),
        "vel_ned_m_s": list(lp.vel_ned_m_s),
        "attitude_rad": None if att is None else [att.roll_rad, att.pitch_rad, att.yaw_rad],
        "mode": mode,
        "armed": armed,
        "phase": phase,
    }


def guidance_payload(t_s: float, out: GuidanceOutput) -> dict[str, Any]:
    """A ``guidance`` sample: guidance's output at vehicle time ``t_s`` (segments from 1).

    ``pos_sp_ned_m`` is the position target sent with the velocity (``trajectory``
    setpoints: the planned reference's point, or the point a hold holds at), None with
    ``velocity`` setpoints; with a target, ``vel_sp_ned_m_s`` and ``accel_sp_ned_m_s2`` are
    the velocity and acceleration sent with it.
    """
    target = out.target_ned_m
    return {
        "t_s": t_s,
        "segment": out.segment + 1,
        "proj_ned_m": list(out.proj_ned_m),
        "los_ned_m": list(out.los_ned_m),
        "d_e_m": out.d_e_m,
        "h_e_m": out.h_e_m,
        "psi_e_rad": out.psi_e_rad,
        "gamma_e_rad": out.gamma_e_rad,
        "acceptance_radius_m": out.acceptance_radius_m,
        "dist_to_wp_m": out.dist_to_wp_m,
        "vel_sp_ned_m_s": list(out.vel_ned_m_s),
        "accel_sp_ned_m_s2": list(out.accel_ned_m_s2),
        "yaw_sp_rad": out.yaw_rad,
        "pos_sp_ned_m": None if target is None else list(target),
    }


def event_payload(t_s: float, service_t_s: float, event: str, detail: str) -> dict[str, Any]:
    """An event: ``t_s`` in vehicle time like state and guidance, so ground tools can line them
    up; the service's own clock rides along."""
    return {"t_s": t_s, "service_t_s": service_t_s, "event": event, "detail": detail}


def status_payload(
    t_s: float,
    logic: MissionLogic,
    *,
    link_age_s: float,
    heartbeat_age_s: float,
    method: str,
    path: str,
    setpoints_sent: int,
    config_digest: str,
) -> dict[str, Any]:
    """What the path service's status queryable answers, at service time ``t_s``."""
    out = logic.last_output
    return {
        "t_s": t_s,
        "phase": str(logic.phase),
        "mode": logic.mode,
        "armed": logic.armed,
        "segment": None if out is None else out.segment + 1,
        "d_e_m": None if out is None else out.d_e_m,
        "h_e_m": None if out is None else out.h_e_m,
        "link_age_s": link_age_s,
        "heartbeat_age_s": heartbeat_age_s,
        "method": method,
        "path": path,
        "failsafes": list(logic.failsafes),
        "setpoints_sent": setpoints_sent,
        "config_digest": config_digest,
    }
