"""Catadioptric omnidirectional camera: the unified projection model (Mei / Geyer-Daniilidis) and its pose.

002 section 3 uses a perspective camera and a hyperbolic mirror; any central catadioptric camera with a
single effective viewpoint is modelled exactly by the *unified projection model*: project the 3-D point on
the unit sphere centred at the viewpoint, shift the sphere by ``xi`` along its axis, then project
perspectively with generalized focal lengths:

    X_s = X_c / ||X_c||                               (point on the unit sphere, camera frame)
    m   = (X_s,x / (X_s,z + xi), X_s,y / (X_s,z + xi))  (normalised image point)
    u   = gamma_x * m_x + cx,   v = gamma_y * m_y + cy   (pixels; no skew, radial distortion off)

``xi`` in [0, 1] is the mirror parameter (0 = perspective, 1 = parabolic, between = hyperbolic:
``xi = d / sqrt(d^2 + 4 p^2)`` for focal distance ``d`` and latus rectum ``4p``).

Frame conventions
-----------------
- Site frame: x east, y north, z up, metres; the floor is the plane z = 0 (common/messages.py).
- The effective viewpoint (mirror focus) is at ``(x_m, y_m, height_m)`` in the site frame.
- The mirror axis is vertical and the model's (virtual) optical axis ``z_c`` looks **straight down**
  (nadir), so the image centre looks at the floor under the camera and a person's feet are the pixel of
  the body closest to the image centre (the foot-point rule of 002 section 3). Physically the
  perspective camera sits on the vertical mirror axis at the mirror's outer focus and looks along it into
  the convex hyperbolic mirror, whose inner focus is the viewpoint; its own reflection is the dark disc
  at the image centre (``inner_radius_px``). tests/sim/test_omnicam.py traces that mirror explicitly
  and checks it against this model with ``xi = d / sqrt(d^2 + 4 p^2)``.
- Camera axes in the site frame: ``x_c = (cos yaw, sin yaw, 0)`` (image +u direction),
  ``z_c = (0, 0, -1)``, ``y_c = z_c x x_c = (sin yaw, -cos yaw, 0)`` (image +v direction). With
  ``yaw_rad = 0`` the image is a map seen from above: +u = east, -v = north (not mirrored).
- Pixels: (u, v) = (column, row), origin at the centre of the top-left pixel.
- Valid pixels lie in the ring ``inner_radius_px <= |(u, v) - (cx, cy)| <= rim_radius_px`` (the
  camera's own reflection inside, the mirror rim outside); these radii are image-space masks only.

The robot's camera (002 Fig. 15: a custom multi-part mirror, mounted low on the robot) is the same model
with other parameters: ``xi`` near 1 (near-parabolic profile) and a smaller focal so that the view reaches
~30 degrees above the horizon (a standing person's torso and head from a camera 0.6 m high), and a pose
that follows the robot (yaw = robot heading). See :func:`robot_camera_default`.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import yaml
from pydantic import BaseModel, ConfigDict, Field, model_validator


class OmniCameraModel(BaseModel):
    """Intrinsics (unified model) and site-frame pose of one omnidirectional camera."""

    model_config = ConfigDict(extra="forbid")

    xi: float = Field(0.9, ge=0.0, le=1.0, description="mirror parameter of the unified model (0..1)")
    gamma_x: float = Field(230.0, gt=0.0, description="generalized focal length along u, pixels")
    gamma_y: float = Field(230.0, gt=0.0, description="generalized focal length along v, pixels")
    cx: float = Field(319.5, description="principal point u, pixels")
    cy: float = Field(239.5, description="principal point v, pixels")
    width_px: int = Field(640, gt=0, le=8192, description="image width, pixels")
    height_px: int = Field(480, gt=0, le=8192, description="image height, pixels")
    rim_radius_px: float = Field(235.0, gt=0.0, description="radius of the mirror rim in the image, pixels")
    inner_radius_px: float = Field(12.0, ge=0.0, description="radius of the camera's own reflection, pixels")
    x_m: float = Field(4.0, description="viewpoint x in the site frame, m")
    y_m: float = Field(3.0, description="viewpoint y in the site frame, m")
    height_m: float = Field(2.4, gt=0.0, description="viewpoint height above the floor, m")
    yaw_rad: float = Field(0.0, description="angle of the image +u axis from the site x axis, CCW, rad")

    @model_validator(mode="after")
    def _check_radii(self) -> "OmniCameraModel":
        if self.inner_radius_px >= self.rim_radius_px:
            raise ValueError("inner_radius_px must be smaller than rim_radius_px")
        return self

    # --- YAML -----------------------------------------------------------------------------------------
    @classmethod
    def load_yaml(cls, path: str | Path) -> "OmniCameraModel":
        """Load a calibration YAML (a mapping of the fields above; an optional top-level ``camera:`` key)."""
        data = yaml.safe_load(Path(path).read_text())
        if isinstance(data, dict) and "camera" in data and isinstance(data["camera"], dict):
            data = data["camera"]
        if not isinstance(data, dict):
            raise ValueError(f"{path}: expected a mapping of camera parameters")
        return cls.model_validate(data)

    def save_yaml(self, path: str | Path) -> None:
        """Write the parameters as a flat YAML mapping."""
        Path(path).write_text(yaml.safe_dump(self.model_dump(), sort_keys=False))

    def with_pose(self, x_m: float, y_m: float, yaw_rad: float, height_m: float | None = None) -> "OmniCameraModel":
        """A copy at another pose (the robot's camera follows the robot)."""
        upd = {"x_m": float(x_m), "y_m": float(y_m), "yaw_rad": float(yaw_rad)}
        if height_m is not None:
            upd["height_m"] = float(height_m)
        return self.model_copy(update=upd)

    # --- convenience wrappers over the pure functions ----------------------------------------------------
    def project(self, points_site_xyz: np.ndarray) -> np.ndarray:
        return project(self, points_site_xyz)

    def pixel_to_floor(self, pixels: np.ndarray) -> np.ndarray:
        return pixel_to_floor(self, pixels)

    def floor_jacobian(self, pixel: np.ndarray) -> np.ndarray:
        return floor_jacobian(self, pixel)


def camera_rotation(cam: OmniCameraModel) -> np.ndarray:
    """Rotation camera -> site, (3, 3): columns are x_c, y_c, z_c expressed in the site frame."""
    c, s = np.cos(cam.yaw_rad), np.sin(cam.yaw_rad)
    return np.array([[c, s, 0.0], [s, -c, 0.0], [0.0, 0.0, -1.0]])


def camera_centre(cam: OmniCameraModel) -> np.ndarray:
    """Viewpoint in the site frame, (3,) m."""
    return np.array([cam.x_m, cam.y_m, cam.height_m])


def project(cam: OmniCameraModel, points_site_xyz: np.ndarray) -> np.ndarray:
    """Project site points to pixels with the unified model.

    points_site_xyz: (N, 3) m, site frame. Returns (N, 2) float64 pixels (u, v); NaN for points that have
    no image (at the viewpoint, or behind the shifted sphere: ``X_s,z + xi <= 0``).
    """
    P = np.asarray(points_site_xyz, dtype=np.float64).reshape(-1, 3)
    R = camera_rotation(cam)
    Xc = (P - camera_centre(cam)) @ R  # X_c = R^T (X - C), row-wise
    norm = np.linalg.norm(Xc, axis=1)
    out = np.full((P.shape[0], 2), np.nan)
    ok = norm > 1e-12
    Xs = Xc[ok] / norm[ok, None]
    den = Xs[:, 2] + cam.xi
    good = den > 1e-9
    idx = np.flatnonzero(ok)[good]
    m = Xs[good, :2] / den[good, None]
    out[idx, 0] = cam.gamma_x * m[:, 0] + cam.cx
    out[idx, 1] = cam.gamma_y * m[:, 1] + cam.cy
    return out


def lift(cam: OmniCameraModel, pixels: np.ndarray) -> np.ndarray:
    """Back-project pixels to unit rays in the *camera* frame (inverse of the unified model).

    pixels: (..., 2) (u, v). Returns (..., 3) unit vectors X_s with
    ``X_s = (eta m_x, eta m_y, eta - xi)``, ``eta = (xi + sqrt(1 + (1 - xi^2) r^2)) / (1 + r^2)``.
    """
    px = np.asarray(pixels, dtype=np.float64)
    mx = (px[..., 0] - cam.cx) / cam.gamma_x
    my = (px[..., 1] - cam.cy) / cam.gamma_y
    r2 = mx * mx + my * my
    xi = cam.xi
    eta = (xi + np.sqrt(1.0 + (1.0 - xi * xi) * r2)) / (1.0 + r2)
    return np.stack([eta * mx, eta * my, eta - xi], axis=-1)


def pixel_rays_site(cam: OmniCameraModel, pixels: np.ndarray) -> np.ndarray:
    """Unit ray directions in the site frame for pixels (..., 2) -> (..., 3)."""
    return lift(cam, pixels) @ camera_rotation(cam).T


def pixel_to_floor(cam: OmniCameraModel, pixels: np.ndarray) -> np.ndarray:
    """Intersect the pixels' rays with the floor z = 0.

    pixels: (N, 2). Returns (N, 2) site (x_m, y_m); NaN where the ray does not go down (at or above the
    horizon: X_s,z <= 0 in the camera frame).
    """
    px = np.asarray(pixels, dtype=np.float64).reshape(-1, 2)
    Xs = lift(cam, px)
    out = np.full((px.shape[0], 2), np.nan)
    down = Xs[:, 2] > 1e-9
    t = cam.height_m / Xs[down, 2]  # camera-frame z_c points down: the floor is z_c = height_m
    cam_xy = Xs[down, :2] * t[:, None]
    R = camera_rotation(cam)
    out[down] = cam_xy @ R[:2, :2].T + np.array([cam.x_m, cam.y_m])
    return out


def floor_jacobian(cam: OmniCameraModel, pixel: np.ndarray) -> np.ndarray:
    """d(site_xy)/d(pixel) of :func:`pixel_to_floor`, analytic: (2,) pixel -> (2, 2); (N, 2) -> (N, 2, 2), m/px.

    With ``m`` the normalised point, ``r2 = |m|^2`` and ``eta(r2)`` from :func:`lift`, the floor point in
    camera axes is ``f(m) = h m g(r2)`` with ``g = eta / (eta - xi)``, so
    ``df/dm = h (g I + 2 g'(r2) m m^T)``, ``g' = -xi eta' / (eta - xi)^2``. Then
    ``J = A df/dm diag(1/gamma_x, 1/gamma_y)`` with ``A`` the camera-to-site rotation of the floor axes.
    Propagate pixel noise as ``R_xy = J R_px J^T``. NaN for pixels at or above the horizon.
    """
    px = np.asarray(pixel, dtype=np.float64)
    single = px.ndim == 1
    px = px.reshape(-1, 2)
    xi, h = cam.xi, cam.height_m
    m = np.stack([(px[:, 0] - cam.cx) / cam.gamma_x, (px[:, 1] - cam.cy) / cam.gamma_y], axis=1)
    r2 = np.sum(m * m, axis=1)
    s = np.sqrt(1.0 + (1.0 - xi * xi) * r2)
    eta = (xi + s) / (1.0 + r2)
    below = eta - xi > 1e-9
    den = np.where(below, eta - xi, 1.0)
    deta = ((1.0 - xi * xi) / (2.0 * s) * (1.0 + r2) - (xi + s)) / (1.0 + r2) ** 2
    g = eta / den
    dg = -xi * deta / den**2
    dfdm = h * (g[:, None, None] * np.eye(2) + 2.0 * dg[:, None, None] * m[:, :, None] * m[:, None, :])
    A = camera_rotation(cam)[:2, :2]
    J = A @ dfdm @ np.diag([1.0 / cam.gamma_x, 1.0 / cam.gamma_y])
    J[~below] = np.nan
    return J[0] if single else J


def valid_pixel_mask(cam: OmniCameraModel) -> np.ndarray:
    """(H, W) bool: pixels inside the mirror ring (inner_radius_px <= r <= rim_radius_px)."""
    v, u = np.mgrid[0 : cam.height_px, 0 : cam.width_px]
    r = np.hypot(u - cam.cx, v - cam.cy)
    return (r >= cam.inner_radius_px) & (r <= cam.rim_radius_px)


def static_camera_default(x_m: float = 4.0, y_m: float = 3.0) -> OmniCameraModel:
    """The static vision agent's camera: hyperbolic mirror (xi 0.9, rim ~86 deg from the nadir), viewpoint
    2.4 m high, 640x480."""
    return OmniCameraModel(x_m=x_m, y_m=y_m)


def robot_camera_default() -> OmniCameraModel:
    """The robot's camera: near-parabolic custom mirror (xi 0.97, sees ~33 deg above the horizon), 0.6 m high,
    480x480, pose follows the robot."""
    return OmniCameraModel(
        xi=0.97, gamma_x=120.0, gamma_y=120.0, cx=239.5, cy=239.5, width_px=480, height_px=480,
        rim_radius_px=236.0, inner_radius_px=30.0, height_m=0.6, x_m=0.0, y_m=0.0,
    )
