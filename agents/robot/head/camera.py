"""The head camera's model: a forward pinhole camera on the pan head (issue 23, item 1).

This is an **interface module** of the robot (like ``sphere.py``): the simulator renders the head camera's frames
with it (``agents/sim/face_camera.py``) and the face detector (``faces.py``) turns pixels back into azimuths with
the same model.

Conventions: image columns ``u`` grow to the right, rows ``v`` downwards, pixel centres at integers; the optical
axis is the head's forward axis through the principal point ``(cx, cy)``. Azimuth is positive to the LEFT (as in
``sphere.py``), so a point left of the axis lands at ``u < cx``; elevation is positive up.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class HeadCameraModel:
    """Pinhole camera: ``width_px`` x ``height_px``, horizontal field of view ``hfov_deg`` (seed 000's Bob: about
    43 deg; the issue asks 43-60), square pixels, no distortion (a calibrated real camera is undistorted first)."""

    width_px: int = 800
    height_px: int = 600
    hfov_deg: float = 50.0

    def __post_init__(self):
        if not (16 <= int(self.width_px) <= 8192 and 16 <= int(self.height_px) <= 8192):
            raise ValueError(f"width_px/height_px: must be within 16..8192, got {self.width_px}x{self.height_px}")
        if not (math.isfinite(self.hfov_deg) and 10.0 <= self.hfov_deg <= 120.0):
            raise ValueError(f"hfov_deg: must be within 10..120 deg, got {self.hfov_deg}")

    @property
    def focal_px(self) -> float:
        """Focal length in pixels, ``(W / 2) / tan(hfov / 2)``."""
        return (self.width_px / 2.0) / math.tan(math.radians(self.hfov_deg) / 2.0)

    @property
    def cx(self) -> float:
        return (self.width_px - 1) / 2.0

    @property
    def cy(self) -> float:
        return (self.height_px - 1) / 2.0

    def azimuth_deg(self, u_px: float) -> float:
        """Azimuth (deg, + left) of the ray through column ``u_px``: ``atan((cx - u) / f)``."""
        return math.degrees(math.atan2(self.cx - float(u_px), self.focal_px))

    def elevation_deg(self, u_px: float, v_px: float) -> float:
        """Elevation (deg, + up) of the ray through pixel ``(u_px, v_px)``."""
        return math.degrees(math.atan2(self.cy - float(v_px), math.hypot(self.focal_px, float(u_px) - self.cx)))

    def project(self, forward_m: float, left_m: float, up_m: float) -> tuple[float, float] | None:
        """Pixel ``(u, v)`` of a point in the camera frame (x forward, y left, z up, m); None behind the camera."""
        if forward_m <= 1e-6:
            return None
        f = self.focal_px
        return self.cx - f * left_m / forward_m, self.cy - f * up_m / forward_m

    def in_view(self, azimuth_deg: float) -> bool:
        """True when the azimuth (deg, relative to the head) is inside the horizontal field of view."""
        return abs(azimuth_deg) <= self.hfov_deg / 2.0
