"""Plain-float 3-vector helpers for the guidance hot path.

Guidance runs once per telemetry sample; numpy on 3-element arrays costs about ten times more
than tuple arithmetic in CPython, so the per-step code uses these small functions and the
``Vec3`` alias. Vectors are local NED metres (or any consistent frame).
"""

from __future__ import annotations

import math

Vec3 = tuple[float, float, float]


def sub(a: Vec3, b: Vec3) -> Vec3:
    """``a - b``."""
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])


def add_scaled(a: Vec3, b: Vec3, s: float) -> Vec3:
    """``a + s * b``."""
    return (a[0] + s * b[0], a[1] + s * b[1], a[2] + s * b[2])


def dot(a: Vec3, b: Vec3) -> float:
    """Scalar product."""
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def cross(a: Vec3, b: Vec3) -> Vec3:
    """Vector product ``a × b``."""
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def norm(a: Vec3) -> float:
    """Euclidean length."""
    return math.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2])


def dist(a: Vec3, b: Vec3) -> float:
    """Euclidean distance between two points."""
    dx = a[0] - b[0]
    dy = a[1] - b[1]
    dz = a[2] - b[2]
    return math.sqrt(dx * dx + dy * dy + dz * dz)


def unit(a: Vec3) -> Vec3:
    """``a / |a|``; raises ``ZeroDivisionError`` for the zero vector."""
    n = norm(a)
    return (a[0] / n, a[1] / n, a[2] / n)


def is_finite(a: Vec3) -> bool:
    """True when every component is a finite number."""
    return math.isfinite(a[0]) and math.isfinite(a[1]) and math.isfinite(a[2])


def wrap_pi(angle_rad: float) -> float:
    """``angle_rad`` wrapped to [-π, π)."""
    return (angle_rad + math.pi) % (2.0 * math.pi) - math.pi


def quat_from_euler(
    roll_rad: float, pitch_rad: float, yaw_rad: float
) -> tuple[float, float, float, float]:
    """The unit quaternion (w, x, y, z) of ZYX (yaw, pitch, roll) Euler angles (rad)."""
    cr, sr = math.cos(0.5 * roll_rad), math.sin(0.5 * roll_rad)
    cp, sp = math.cos(0.5 * pitch_rad), math.sin(0.5 * pitch_rad)
    cy, sy = math.cos(0.5 * yaw_rad), math.sin(0.5 * yaw_rad)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )
