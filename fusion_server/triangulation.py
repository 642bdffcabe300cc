"""Two-bearing triangulation used to start tracks from bearing-only sensors (acoustic arrays).

Rays are in the site frame: ``s_i + r_i [cos a_i, sin a_i]``, ``r_i > 0`` in front of the sensor.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(slots=True)
class Pending:
    """A bearing waiting for a partner from another sensor."""

    t: float
    agent: str
    sensor: tuple
    angle_site_rad: float
    var_rad2: float
    attrs: dict


def triangulate(
    s1: tuple, a1_rad: float, s2: tuple, a2_rad: float
) -> tuple[np.ndarray, float, float] | None:
    """Intersection of two site-frame rays ``s_i + r_i [cos a_i, sin a_i]``.

    Returns (p (2,), r1_m, r2_m) or None when parallel. ``s_i`` are (x_m, y_m, ...) tuples.
    """
    u1 = np.array([math.cos(a1_rad), math.sin(a1_rad)])
    u2 = np.array([math.cos(a2_rad), math.sin(a2_rad)])
    A = np.column_stack([u1, -u2])
    det = A[0, 0] * A[1, 1] - A[0, 1] * A[1, 0]
    if abs(det) < 1e-9:
        return None
    b = np.array([s2[0] - s1[0], s2[1] - s1[1]])
    r1, r2 = np.linalg.solve(A, b)
    return np.array([s1[0], s1[1]]) + r1 * u1, float(r1), float(r2)


def triangulation_cov(s1: tuple, a1: float, v1: float, s2: tuple, a2: float, v2: float) -> np.ndarray:
    """Covariance (2, 2) of :func:`triangulate` from bearing variances v1, v2 (rad^2), numeric Jacobian."""
    J = np.zeros((2, 2))
    h = 1e-6
    for k, (da1, da2) in enumerate(((h, 0.0), (0.0, h))):
        p_plus = triangulate(s1, a1 + da1, s2, a2 + da2)
        p_minus = triangulate(s1, a1 - da1, s2, a2 - da2)
        J[:, k] = (p_plus[0] - p_minus[0]) / (2 * h)
    return J @ np.diag([v1, v2]) @ J.T
