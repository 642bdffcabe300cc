"""Coverage of an omnidirectional camera: the floor radius within which it really detects a person.

The fusion server counts a miss only from a sensor whose coverage holds the target (common/messages.py,
``COVERAGE_KINDS``). An omnidirectional camera sees all bearings (``fov_rad = 2 pi``); its range is where a
standing person still makes a blob the detector keeps, derived from the camera model:

A person is a vertical cylinder of radius ``person_radius_m`` and height ``person_height_m`` standing at
floor distance ``r`` from the viewpoint. The unified model keeps azimuths, so in the image the person is
the annular sector between the image radii of its feet ``rho_f`` and of its head ``rho_h`` (both from
``omnicam.project``) with angular width ``2 person_radius_m / r``; clipped to the usable ring
``[inner_radius_px + margin_px, rim_radius_px - margin_px]`` its area is::

    A(r) = (2 person_radius_m / r) * (rho_top^2 - rho_bottom^2) / 2        (pixels)

The camera resolves the person at ``r`` when the foot pixel is inside the ring (the floor position is the
foot pixel's) and ``A(r) >= min_area_px`` (the detector's smallest blob). The coverage range is the largest
such ``r`` up to ``max_range_m`` (the detector drops detections further away), searched on a
``step_m`` grid. For the default static camera (2.4 m high, rim 86 deg from the nadir) the foot reaches
the rim first; for the robot's camera (0.6 m high, xi 0.97) the shrinking blob ends it.
"""
from __future__ import annotations

import math

import numpy as np

from agents.vision.omnicam import OmniCameraModel, project


def person_blob_area_px(cam: OmniCameraModel, r_m: np.ndarray, person_radius_m: float = 0.2,
                        person_height_m: float = 1.75, margin_px: float = 2.0) -> np.ndarray:
    """Image area (px) of a standing person at floor distances ``r_m`` (N,) m from the camera, and 0 where
    the foot pixel is outside the usable ring. Returns (N,) float64."""
    r = np.asarray(r_m, dtype=np.float64).reshape(-1)
    c, s = math.cos(cam.yaw_rad), math.sin(cam.yaw_rad)  # along the image +u axis (any azimuth is the same)
    feet = np.stack([cam.x_m + r * c, cam.y_m + r * s, np.zeros_like(r)], axis=1)
    heads = feet + np.array([0.0, 0.0, person_height_m])
    cc = np.array([cam.cx, cam.cy])
    rho_f = np.linalg.norm(project(cam, feet) - cc, axis=1)
    rho_h = np.linalg.norm(project(cam, heads) - cc, axis=1)
    rho_h = np.where(np.isfinite(rho_h), rho_h, np.inf)  # above the model's horizon: clipped by the rim
    lo, hi = cam.inner_radius_px + margin_px, cam.rim_radius_px - margin_px
    bottom = np.clip(np.minimum(rho_f, rho_h), lo, hi)
    top = np.clip(np.maximum(rho_f, rho_h), lo, hi)
    width_rad = 2.0 * person_radius_m / np.maximum(r, 1e-6)
    area = width_rad * (top**2 - bottom**2) / 2.0
    foot_ok = np.isfinite(rho_f) & (rho_f >= lo) & (rho_f <= hi)
    return np.where(foot_ok, area, 0.0)


def floor_range_m(cam: OmniCameraModel, min_area_px: float, max_range_m: float = 30.0,
                  person_radius_m: float = 0.2, person_height_m: float = 1.75, margin_px: float = 2.0,
                  step_m: float = 0.05) -> float:
    """The largest floor distance (m, <= ``max_range_m``) at which a standing person makes a blob of at least
    ``min_area_px`` with its foot pixel in the usable ring (module docstring); 0 if nowhere."""
    r = np.arange(step_m, max_range_m + 0.5 * step_m, step_m)
    ok = person_blob_area_px(cam, r, person_radius_m, person_height_m, margin_px) >= min_area_px
    return float(r[np.flatnonzero(ok)[-1]]) if ok.any() else 0.0


def sector_coverage(range_m: float, fov_rad: float = 2.0 * math.pi) -> dict:
    """The coverage dict of common/messages.py (``kind`` "sector"), relative to the measurement's sensor pose."""
    return {"kind": "sector", "range_m": round(float(range_m), 2), "fov_rad": float(fov_rad)}
