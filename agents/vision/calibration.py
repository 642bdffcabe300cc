"""Calibration of the omnidirectional camera from floor point correspondences.

Estimates the unified-projection intrinsics (``xi``, ``gamma_x``, ``gamma_y``, ``cx``, ``cy``) and the
camera pose in the site frame (``x_m``, ``y_m``, ``height_m``, ``yaw_rad``) of an
:class:`agents.vision.omnicam.OmniCameraModel` from N pixel <-> site floor correspondences, by
non-linear least squares on the reprojection error (scipy ``least_squares``, trust-region
reflective with bounds)::

    theta* = argmin_theta  sum_i || project(theta, [x_i, y_i, 0]) - [u_i, v_i] ||^2

which is the maximum-likelihood estimate for i.i.d. Gaussian pixel noise. Initial guess: the
given (or default) intrinsics, then the pose from a 2-D similarity fit (Umeyama) of the floor
points those intrinsics predict onto the site points; the similarity's scale corrects the height.

Points file (JSON): a list of ``{"pixel": [u, v], "site": [x_m, y_m]}``, or an object
``{"points": [...], "width_px": W, "height_px": H}``.

Identifiability: the floor-only radial profile ``r(rho) = gamma rho / (h + xi sqrt(rho^2 + h^2))``
fixes ``gamma``, ``h`` and ``xi`` only through its curvature, so points should span the whole
usable radius (near the camera and out to the rim); parameters known independently (height by
tape, ``xi`` from the mirror data sheet) can be held fixed (``fixed``).
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from agents.vision.omnicam import OmniCameraModel, pixel_to_floor, project

#: Parameters estimated by default, in the order of the parameter vector.
PARAMS = ("xi", "gamma_x", "gamma_y", "cx", "cy", "x_m", "y_m", "height_m", "yaw_rad")
_LOWER = {"xi": 0.0, "gamma_x": 1.0, "gamma_y": 1.0, "height_m": 0.05}
_UPPER = {"xi": 1.0}


class CalibrationError(ValueError):
    """Bad correspondences or a failed fit; the message names the field/point."""


@dataclass
class CalibrationResult:
    """A fitted camera with its residuals.

    rms_px: reprojection RMS (pixels); rms_m: RMS of the floor back-projection of the observed
    pixels against the site points (m); std: 1-sigma standard errors of the fitted parameters from
    the Gauss-Newton covariance ``s^2 (J^T J)^-1`` (NaN when not identifiable).
    """

    camera: OmniCameraModel
    rms_px: float
    rms_m: float
    n_points: int
    residuals_px: np.ndarray  # (N,) per-point reprojection error, px
    std: dict[str, float] = field(default_factory=dict)
    fitted: tuple[str, ...] = PARAMS
    success: bool = True
    message: str = ""

    def summary(self) -> dict:
        return {
            "rms_px": float(self.rms_px),
            "rms_m": float(self.rms_m),
            "max_px": float(np.max(self.residuals_px)) if self.n_points else 0.0,
            "n_points": int(self.n_points),
            "fitted": list(self.fitted),
            "std": {k: float(v) for k, v in self.std.items()},
            "success": bool(self.success),
            "message": self.message,
        }


def load_points(path: str | Path) -> tuple[np.ndarray, np.ndarray, dict]:
    """Read a correspondences JSON file.

    Returns (pixels (N, 2) float64 (u, v), site (N, 2) float64 (x_m, y_m), extra dict with optional
    ``width_px``/``height_px``). Raises CalibrationError naming the bad entry.
    """
    try:
        data = json.loads(Path(path).read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise CalibrationError(f"{path}: cannot read points JSON: {exc}") from exc
    extra: dict = {}
    if isinstance(data, dict):
        extra = {k: data[k] for k in ("width_px", "height_px") if k in data}
        data = data.get("points")
    if not isinstance(data, list):
        raise CalibrationError(f"{path}: expected a list of {{'pixel': [u, v], 'site': [x, y]}}")
    px, site = [], []
    for i, p in enumerate(data):
        try:
            u, v = (float(a) for a in p["pixel"])
            x, y = (float(a) for a in p["site"])
        except (KeyError, TypeError, ValueError) as exc:
            raise CalibrationError(
                f"{path}: points[{i}]: need 'pixel': [u, v] and 'site': [x, y] numbers ({exc})"
            ) from exc
        if not np.all(np.isfinite([u, v, x, y])):
            raise CalibrationError(f"{path}: points[{i}]: non-finite value")
        px.append((u, v))
        site.append((x, y))
    return np.array(px, float).reshape(-1, 2), np.array(site, float).reshape(-1, 2), extra


def save_points(path: str | Path, pixels: np.ndarray, site: np.ndarray) -> None:
    """Write correspondences in the format of :func:`load_points`."""
    pts = [
        {"pixel": [float(u), float(v)], "site": [float(x), float(y)]}
        for (u, v), (x, y) in zip(np.asarray(pixels), np.asarray(site))
    ]
    Path(path).write_text(json.dumps(pts, indent=1))


def _umeyama_2d(src: np.ndarray, dst: np.ndarray) -> tuple[float, float, np.ndarray]:
    """Similarity dst ~ s R(theta) src + t (Umeyama 1991). Returns (s, theta_rad, t (2,))."""
    ms, md = src.mean(axis=0), dst.mean(axis=0)
    a, b = src - ms, dst - md
    cov = b.T @ a / len(src)
    U, S, Vt = np.linalg.svd(cov)
    d = np.sign(np.linalg.det(U @ Vt))
    D = np.diag([1.0, d])
    Rm = U @ D @ Vt
    var_s = (a**2).sum() / len(src)
    s = float(np.trace(np.diag(S) @ D) / var_s) if var_s > 0 else 1.0
    theta = float(np.arctan2(Rm[1, 0], Rm[0, 0]))
    return s, theta, md - s * Rm @ ms


def initial_guess(
    pixels: np.ndarray, site: np.ndarray, intrinsics: OmniCameraModel
) -> OmniCameraModel:
    """Pose from the given intrinsics: floor points at pose (0, 0, yaw 0), similarity onto site.

    With the camera at the origin and yaw 0, ``pixel_to_floor`` gives q = diag(1, -1) q_cam; the
    true floor point is ``R(yaw) q * (h_true / h) + C``, so the similarity's rotation is the yaw,
    its translation the camera position and its scale multiplies the height.
    """
    cam0 = intrinsics.model_copy(update={"x_m": 0.0, "y_m": 0.0, "yaw_rad": 0.0})
    q = pixel_to_floor(cam0, pixels)
    ok = np.all(np.isfinite(q), axis=1)
    if ok.sum() < 3:
        return intrinsics
    s, theta, t = _umeyama_2d(q[ok], site[ok])
    return intrinsics.model_copy(
        update={
            "x_m": float(t[0]),
            "y_m": float(t[1]),
            "yaw_rad": theta,
            "height_m": float(np.clip(intrinsics.height_m * s, 0.1, 50.0)),
        }
    )


def calibrate(
    pixels: np.ndarray,
    site: np.ndarray,
    initial: OmniCameraModel | None = None,
    fixed: tuple[str, ...] = (),
    pose_from_similarity: bool = True,
) -> CalibrationResult:
    """Fit the camera to floor correspondences (least squares on the reprojection error).

    pixels: (N, 2) observed (u, v) px; site: (N, 2) floor points (x_m, y_m), z = 0.
    initial: starting intrinsics/pose (default: omnicam defaults); fixed: parameter names (from
    ``PARAMS``) held at their initial value. Needs N >= 5 and more residuals than free parameters.
    """
    pixels = np.asarray(pixels, float).reshape(-1, 2)
    site = np.asarray(site, float).reshape(-1, 2)
    if pixels.shape != site.shape:
        raise CalibrationError(f"pixels {pixels.shape} and site {site.shape} differ in length")
    bad = [f for f in fixed if f not in PARAMS]
    if bad:
        raise CalibrationError(f"fixed: unknown parameter(s) {bad}; choose from {PARAMS}")
    free = tuple(p for p in PARAMS if p not in fixed)
    n = len(pixels)
    if n < 5 or 2 * n <= len(free):
        raise CalibrationError(f"points: {n} correspondences are too few for {len(free)} parameters")
    cam = initial or OmniCameraModel()
    if pose_from_similarity:
        guess = initial_guess(pixels, site, cam)
        keep = {p: getattr(cam, p) for p in fixed}
        cam = guess.model_copy(update=keep)
    site3 = np.column_stack([site, np.zeros(n)])
    base = cam.model_dump()

    def make(theta: np.ndarray) -> OmniCameraModel:
        d = dict(base)
        d.update({p: float(v) for p, v in zip(free, theta)})
        return OmniCameraModel.model_construct(**d)

    def residual(theta: np.ndarray) -> np.ndarray:
        r = project(make(theta), site3) - pixels
        return np.nan_to_num(r.ravel(), nan=1e4)

    x0 = np.array([base[p] for p in free], float)
    lo = np.array([_LOWER.get(p, -np.inf) for p in free])
    hi = np.array([_UPPER.get(p, np.inf) for p in free])
    x0 = np.clip(x0, lo + 1e-9 * (np.isfinite(lo)), hi - 1e-9 * (np.isfinite(hi)))
    scale = np.array([{"xi": 0.1, "gamma_x": 50.0, "gamma_y": 50.0, "cx": 5.0, "cy": 5.0,
                       "height_m": 0.5, "yaw_rad": 0.1}.get(p, 0.5) for p in free])
    from scipy.optimize import least_squares  # here: scipy.optimize costs the agents ~0.7 s of start-up

    sol = least_squares(residual, x0, bounds=(lo, hi), x_scale=scale, method="trf",
                        xtol=1e-14, ftol=1e-14, gtol=1e-14, max_nfev=2000)
    fitted = make(sol.x)
    wrap = float(np.angle(np.exp(1j * fitted.yaw_rad)))
    fitted = OmniCameraModel.model_validate({**fitted.model_dump(), "yaw_rad": wrap})
    res = (project(fitted, site3) - pixels)
    err_px = np.linalg.norm(res, axis=1)
    back = pixel_to_floor(fitted, pixels)
    err_m = np.linalg.norm(back - site, axis=1)
    dof = max(2 * n - len(free), 1)
    s2 = float(np.sum(sol.fun**2) / dof)
    try:
        cov = np.linalg.inv(sol.jac.T @ sol.jac) * s2
        std = {p: float(np.sqrt(max(cov[i, i], 0.0))) for i, p in enumerate(free)}
    except np.linalg.LinAlgError:
        std = {p: float("nan") for p in free}
    return CalibrationResult(
        camera=fitted,
        rms_px=float(np.sqrt(np.nanmean(err_px**2))),
        rms_m=float(np.sqrt(np.nanmean(err_m**2))),
        n_points=n,
        residuals_px=err_px,
        std=std,
        fitted=free,
        success=bool(sol.success),
        message=str(sol.message),
    )


def save_calibration(path: str | Path, result: CalibrationResult) -> None:
    """Write ``{camera: {...}, calibration: {rms_px, rms_m, ...}}`` (``OmniCameraModel.load_yaml``
    reads the ``camera`` mapping)."""
    doc = {"camera": result.camera.model_dump(), "calibration": result.summary()}
    Path(path).write_text(yaml.safe_dump(doc, sort_keys=False))


def load_camera(path: str | Path) -> OmniCameraModel:
    """Camera model from a calibration YAML (flat or under ``camera:``); errors name the file."""
    try:
        return OmniCameraModel.load_yaml(path)
    except (OSError, yaml.YAMLError) as exc:
        raise CalibrationError(f"{path}: cannot read calibration: {exc}") from exc
    except ValueError as exc:
        raise CalibrationError(f"{path}: invalid calibration: {exc}") from exc
