"""The site's floor as the fusion server knows it: a polygon (site frame, m). A position measured outside the
walls by more than its own uncertainty plus a margin is no person: a blob seen through a window or a doorway, a
floor projection gone wrong far behind a wall, a broken or hostile sender's phantom off the site. Pure
functions; the polygon comes from the tracker config (``site_polygon_m``; None: no check).

(It does not catch a projection error that stays within the margin of a wall: in the demo, a person standing
still, partly absorbed into the camera's background, was reported 1.7 m behind herself but only 0.39 m beyond
the wall.)
"""

from __future__ import annotations

import numpy as np


def signed_distance_m(P: np.ndarray, polygon_m: np.ndarray) -> np.ndarray:
    """Distance (m) of each point of P (N, 2) to the polygon (K, 2) boundary, negative inside, positive outside
    (even-odd rule for inside; the polygon is closed implicitly)."""
    P = np.asarray(P, float).reshape(-1, 2)
    A = np.asarray(polygon_m, float)
    B = np.roll(A, -1, axis=0)
    AB = B - A  # (K, 2)
    AP = P[:, None, :] - A[None]  # (N, K, 2)
    L2 = np.maximum((AB * AB).sum(axis=1), 1e-18)
    u = np.clip((AP * AB[None]).sum(axis=2) / L2[None], 0.0, 1.0)  # projection on each edge
    D = AP - u[..., None] * AB[None]
    dist = np.sqrt((D * D).sum(axis=2)).min(axis=1)
    # even-odd crossing test: edges straddling the horizontal line through the point, crossing to its right
    ya, yb = A[None, :, 1], B[None, :, 1]
    py = P[:, 1, None]
    straddle = (ya > py) != (yb > py)
    with np.errstate(divide="ignore", invalid="ignore"):
        x_cross = A[None, :, 0] + (py - ya) * (B[None, :, 0] - A[None, :, 0]) / (yb - ya)
    inside = (straddle & (P[:, 0, None] < x_cross)).sum(axis=1) % 2 == 1
    return np.where(inside, -dist, dist)


def outside_rows(Z: np.ndarray, R: np.ndarray, polygon_m: np.ndarray, margin_m: float, n_sigma: float = 3.0) -> np.ndarray:
    """(M,) bool: positions Z (M, 2) with covariances R (M, 2, 2) farther outside the polygon than
    ``margin_m + n_sigma * sqrt(largest eigenvalue of R)``."""
    lam = np.linalg.eigvalsh(R)[:, -1]
    return signed_distance_m(Z, polygon_m) > margin_m + n_sigma * np.sqrt(np.maximum(lam, 0.0))
