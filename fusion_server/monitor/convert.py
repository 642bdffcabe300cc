"""Message fields to JSON-ready display values: confidence ellipses, colour swatches, plain attrs.

Pure functions used by :mod:`fusion_server.monitor.state`; nothing here keeps state.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

#: 95 % quantile of chi-square with 2 degrees of freedom: the ellipse ``d' P^-1 d = 5.991`` holds 95 %.
CHI2_2DOF_95 = 5.991

def ellipse_from_cov(P_xy: np.ndarray, chi2: float = CHI2_2DOF_95) -> tuple[float, float, float]:
    """Semi-axes and orientation of the confidence ellipse ``d' P^-1 d = chi2``.

    Args:
        P_xy: (2, 2) position covariance, m^2.
        chi2: chi-square threshold (5.991 = 95 % for 2 dof).

    Returns:
        (a_m, b_m, angle_rad): major and minor semi-axes (m) and the major axis angle, CCW from +x.
        The semi-axes are ``sqrt(chi2 * lambda_i)`` of the eigenvalues of ``P_xy``.
    """
    P = np.asarray(P_xy, dtype=float).reshape(2, 2)
    P = 0.5 * (P + P.T)
    lam, V = np.linalg.eigh(P)  # ascending
    lam = np.clip(lam, 0.0, None)
    a_m = math.sqrt(chi2 * lam[1])
    b_m = math.sqrt(chi2 * lam[0])
    angle_rad = math.atan2(V[1, 1], V[0, 1])
    return a_m, b_m, angle_rad


def finite(v: Any) -> float:
    """``float(v)``, raising ValueError when it is NaN or infinite."""
    f = float(v)
    if not math.isfinite(f):
        raise ValueError("not finite")
    return f


def rgb_list(colours: Any) -> list[list[int]]:
    """Up to three [r, g, b] 0-255 triplets from a track's ``attrs["colours"]``; junk entries dropped."""
    out: list[list[int]] = []
    if not isinstance(colours, (list, tuple)):
        return out
    for c in colours[:3]:
        try:
            rgb = [int(max(0, min(255, round(float(v))))) for v in c]
        except (TypeError, ValueError):
            continue
        if len(rgb) == 3:
            out.append(rgb)
    return out


def jsonable(v: Any, depth: int = 0) -> Any:
    """Plain-JSON copy of an attrs value (numpy to lists, bytes dropped, depth-limited)."""
    if depth > 4:
        return None
    if isinstance(v, (str, bool)) or v is None:
        return v
    if isinstance(v, (int, np.integer)):
        return int(v)
    if isinstance(v, (float, np.floating)):
        f = float(v)
        return f if math.isfinite(f) else None
    if isinstance(v, np.ndarray):
        return jsonable(v.tolist(), depth + 1)
    if isinstance(v, dict):
        return {str(k): jsonable(x, depth + 1) for k, x in list(v.items())[:50]}
    if isinstance(v, (list, tuple)):
        return [jsonable(x, depth + 1) for x in list(v)[:100]]
    return None
