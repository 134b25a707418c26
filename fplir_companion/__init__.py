"""fplir-companion: improved line-of-sight guidance for a flying-walking power-line inspection robot.

The service reads the vehicle state from the autopilot over MAVLink, runs the improved
line-of-sight guidance of Guo et al. (2023) made robust, streams velocity setpoints back and
publishes telemetry over Eclipse Zenoh.
"""

__version__ = "0.1.0"
