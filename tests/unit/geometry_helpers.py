"""Brute-force geometry for the distance tests: sampled segments and sampled least distances.

The exact distances of ``guidance.conductors`` are checked against these: the least distance
between sample sets is an upper bound of the true one, and within half a sample spacing (per
set) of it, since distance is 1-Lipschitz in each point.
"""

from __future__ import annotations

import math

import numpy as np

from fplir_companion.guidance.vec import Vec3


def segment_samples(a: Vec3, b: Vec3, n: int) -> np.ndarray:
    """``n`` points evenly spaced from ``a`` to ``b``, both included, as rows."""
    s = np.linspace(0.0, 1.0, n)[:, None]
    out: np.ndarray = np.asarray(a) + s * np.subtract(b, a)
    return out


def sampled_distance_m(p: np.ndarray, q: np.ndarray | Vec3) -> float:
    """The least distance between a row of ``p`` and a row of ``q`` (or the point ``q``)."""
    qs = np.asarray(q, dtype=float).reshape(-1, 3)
    diff = p[:, None, :] - qs[None, :, :]
    return float(np.sqrt((diff * diff).sum(axis=2)).min())


def on_segment(x: Vec3, a: Vec3, b: Vec3) -> bool:
    """Whether ``x`` lies on the segment a-b (to a nanometre)."""
    return math.dist(a, x) + math.dist(x, b) <= math.dist(a, b) + 1e-9
