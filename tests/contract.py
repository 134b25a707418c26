"""The run summary's fields as docs/architecture.md fixes them: what every summary test expects."""

from __future__ import annotations

SUMMARY_KEYS = frozenset(
    {
        "path",
        "method",
        "speed_m_s",
        "model",
        "completed",
        "duration_s",
        "hold_s",
        "rms_error_m",
        "max_error_m",
        "corners",
    }
)
CORNER_KEYS = frozenset(
    {
        "index",
        "angle_deg",
        "acceptance_radius_m",
        "switch_time_s",
        "max_error_m",
        "convergence_time_5pct_s",
        "convergence_time_5cm_s",
    }
)
