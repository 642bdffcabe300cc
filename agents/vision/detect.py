"""Frame -> floor-position detections with covariances (002 section 3).

Pipeline per frame (one ``VisionDetector`` per camera, it holds the background state):

1. foreground of the luminance against the historical background (002 Eq. 1-2,
   ``background.py``), restricted to the mirror ring of the image;
2. objects = cleaned connected components with their foot pixel (the pixel closest to the image
   centre) and three principal colours (``blobs.py``); ghosts (the old place of an object that left:
   static in the frame and with its outline edge only in the history, ``ghosts.py``) are dropped and
   merged into the history at once;
3. floor point of the foot pixel through the calibrated unified projection model
   (``omnicam.pixel_to_floor``), optionally pushed ``foot_offset_m`` further along the ray's floor
   direction (the foot pixel is the near edge of a person, the track is the body's centre);
4. covariance by first-order propagation of the foot-pixel uncertainty::

       Sigma_pix = Q diag(sigma_radial_px^2, sigma_tangential_px^2) Q^T   (Q: radial/tangential axes)
       R = J Sigma_pix J^T + sigma_floor_m^2 I,   J = d(x, y)/d(u, v)  (``omnicam.floor_jacobian``)

   J grows with the distance from the camera (a pixel covers more floor near the rim), so R does.

   A person standing (almost) under the camera hides its feet behind the camera's own reflection (the dark
   disc of ``inner_radius_px``): the blob is cut at the ring's inner edge, its "foot pixel" is just some pixel
   of that edge, and the floor point through it says neither range nor bearing (measured in the simulator: a
   fixed 0.43 m range with bearings 30-55 deg off while the person walked through the disc). Such a blob
   (foot within ``hidden_foot_tolerance_px`` of the usable ring's inner edge) is reported honestly for what
   is known, that the person is inside the disc of radius ``r_d`` (the inner edge's floor range plus
   ``foot_offset_m``) around the camera's nadir: z = nadir, R = (r_d^2 / 4 + sigma_floor_m^2) I (the
   covariance of a uniform disc), ``attrs["foot_hidden"] = True``.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from agents.vision.background import BackgroundConfig, HistoricalBackground
from agents.vision.blobs import Blob, BlobConfig, find_blobs
from agents.vision.ghosts import edge_ratio
from agents.vision.omnicam import OmniCameraModel, floor_jacobian, pixel_to_floor, valid_pixel_mask
from common.messages import Detection, Measurement, Pose2D


class DetectConfig(BaseModel):
    """Parameters from foreground to detections."""

    model_config = ConfigDict(extra="forbid")

    background: BackgroundConfig = Field(default_factory=BackgroundConfig)
    blobs: BlobConfig = Field(default_factory=BlobConfig)
    sigma_radial_px: float = Field(
        1.0, gt=0, description="1-sigma foot-pixel error along the image radius, px"
    )
    sigma_tangential_px: float = Field(
        1.0, gt=0, description="1-sigma foot-pixel error across the image radius, px"
    )
    sigma_floor_m: float = Field(
        0.02, ge=0, description="extra isotropic floor error (body size, pose), m"
    )
    foot_offset_m: float = Field(
        0.15, ge=0, le=1.0, description="shift of the floor point away from the camera, m"
    )
    ring_margin_px: float = Field(
        2.0, ge=0, description="foreground closer than this to the ring edges is ignored, px"
    )
    max_range_m: float = Field(
        30.0, gt=0, description="detections further than this from the camera are dropped, m"
    )
    hidden_foot_tolerance_px: float = Field(
        1.5, ge=0, description="a foot pixel this close to the usable ring's inner edge is hidden behind the "
        "camera's own reflection (see the module doc), px",
    )
    ghost_ratio: float = Field(
        1.3, ge=0, description="blobs whose border edge ratio frame/history (ghosts.py) is below are ghosts; 0 = off"
    )


def foot_covariance_px(
    foot_px: np.ndarray, centre_px: np.ndarray, sigma_radial_px: float, sigma_tangential_px: float
) -> np.ndarray:
    """Pixel covariance of a foot point, (2, 2) px^2: radial/tangential sigmas rotated to (u, v).

    foot_px, centre_px: (2,) (u, v). Sigma_pix = Q diag(s_r^2, s_t^2) Q^T, Q = [radial, tangential].
    """
    d = np.asarray(foot_px, float) - np.asarray(centre_px, float)
    r = float(np.hypot(d[0], d[1]))
    e_r = d / r if r > 1e-9 else np.array([1.0, 0.0])
    Q = np.column_stack([e_r, [-e_r[1], e_r[0]]])
    return Q @ np.diag([sigma_radial_px**2, sigma_tangential_px**2]) @ Q.T


def floor_position(
    cam: OmniCameraModel, foot_px: np.ndarray, config: DetectConfig
) -> tuple[np.ndarray, np.ndarray] | None:
    """Floor point z (2,) m (site frame) and its covariance R (2, 2) m^2 of one foot pixel.

    z = pixel_to_floor(foot) + foot_offset_m * (unit floor direction away from the camera);
    R = J Sigma_pix J^T + sigma_floor_m^2 I. None when the pixel does not see the floor.
    """
    foot = np.asarray(foot_px, float).reshape(2)
    xy = pixel_to_floor(cam, foot[None, :])[0]
    if not np.all(np.isfinite(xy)):
        return None
    centre = np.array([cam.x_m, cam.y_m])
    ray = xy - centre
    rng_m = float(np.hypot(ray[0], ray[1]))
    if rng_m > config.max_range_m:
        return None
    if rng_m > 1e-9 and config.foot_offset_m > 0:
        xy = xy + config.foot_offset_m * ray / rng_m
    J = floor_jacobian(cam, foot)
    if not np.all(np.isfinite(J)):
        return None
    S_px = foot_covariance_px(foot, (cam.cx, cam.cy), config.sigma_radial_px, config.sigma_tangential_px)
    R = J @ S_px @ J.T + config.sigma_floor_m**2 * np.eye(2)  # R = J Sigma_pix J' + s_f^2 I
    R = 0.5 * (R + R.T)
    return xy.astype(np.float64), R.astype(np.float64)


def hidden_foot_position(cam: OmniCameraModel, config: DetectConfig) -> tuple[np.ndarray, np.ndarray] | None:
    """Floor point z (2,) m and covariance R (2, 2) m^2 of a person whose feet the camera's own reflection hides:
    the nadir, with the covariance of a uniform disc of radius r_d (module doc): R = (r_d^2 / 4 + s_f^2) I.
    None when the inner edge does not see the floor."""
    r_px = cam.inner_radius_px + config.ring_margin_px
    edge = pixel_to_floor(cam, np.array([[cam.cx + r_px, cam.cy]]))[0]
    if not np.all(np.isfinite(edge)):
        return None
    r_d = float(np.hypot(edge[0] - cam.x_m, edge[1] - cam.y_m)) + config.foot_offset_m
    R = (r_d**2 / 4.0 + config.sigma_floor_m**2) * np.eye(2)  # uniform disc: var = r^2 / 4 per axis
    return np.array([cam.x_m, cam.y_m], dtype=np.float64), R


def blob_detection(blob: Blob, cam: OmniCameraModel, config: DetectConfig) -> Detection | None:
    """One "position" Detection of a blob (z, R in the site frame; colours in attrs) or None."""
    hidden = blob.foot_radius_px <= cam.inner_radius_px + config.ring_margin_px + config.hidden_foot_tolerance_px
    zR = hidden_foot_position(cam, config) if hidden else floor_position(cam, np.array(blob.foot_px), config)
    if zR is None:
        return None
    z, R = zR
    return Detection(
        kind="position",
        z=z,
        R=R,
        attrs={
            "colours": blob.colours_rgb.astype(int).tolist(),
            "colour_fractions": [round(float(f), 4) for f in blob.colour_fractions],
            "area_px": int(blob.area_px),
            "foot_px": [float(blob.foot_px[0]), float(blob.foot_px[1])],
            "range_m": float(np.hypot(z[0] - cam.x_m, z[1] - cam.y_m)),
            **({"foot_hidden": True} if hidden else {}),
        },
    )


def label_known_entities(
    detections: list[Detection],
    known: dict[str, tuple[np.ndarray, np.ndarray]],
    radius_m: float = 0.3,
    gate: float = 9.21,
    others: list[tuple[np.ndarray, np.ndarray]] | None = None,
) -> int:
    """Mark detections of known entities (the robot) with ``Detection.entity``, in place.

    known: entity -> (x (2,) m, P (2, 2) m^2), its predicted site position (e.g. the fused robot
    track). A detection is that entity's when ``e' S^-1 e < gate`` with ``e = z - x`` and
    ``S = P + R + radius_m^2 I`` (the foot pixel is on the body's edge); the nearest entity wins.
    ``gate`` 9.21 = chi2(2) 0.99. ``others``: predicted (x, P) of the intruder tracks; a detection that one of
    them explains better (``e' (P + R)^-1 e`` smaller than the entity's distance) stays unlabelled: a person
    standing beside a parked robot that the background has absorbed is that person, not the robot (measured:
    a person 0.7 m from the docked robot was labelled robot for seconds and her track starved). Returns how
    many were labelled.
    """
    n = 0
    for d in detections:
        best, best_m2 = None, gate
        for name, (x, P) in known.items():
            e = d.z - np.asarray(x, float)[:2]
            S = np.asarray(P, float)[:2, :2] + d.R + radius_m**2 * np.eye(2)  # S = P + R + r^2 I
            m2 = float(e @ np.linalg.solve(S, e))
            if m2 < best_m2:
                best, best_m2 = name, m2
        if best is not None and others:
            for x, P in others:
                e = d.z - np.asarray(x, float)[:2]
                S = np.asarray(P, float)[:2, :2] + d.R  # S = P + R
                if float(e @ np.linalg.solve(S, e)) < best_m2:
                    best = None
                    break
        if best is not None:
            d.entity = best
            n += 1
    return n


def sensor_pose(cam: OmniCameraModel) -> Pose2D:
    """The camera's pose in the site frame (heading = yaw of the image +u axis)."""
    return Pose2D(x_m=float(cam.x_m), y_m=float(cam.y_m), heading_rad=float(cam.yaw_rad))


@dataclass
class FrameResult:
    """Everything one frame produced: foreground (H, W) uint8, blobs, detections."""

    foreground: np.ndarray
    blobs: list[Blob]
    detections: list[Detection]
    warmed_up: bool
    attrs: dict = field(default_factory=dict)


class VisionDetector:
    """Background state + calibration of one static omnidirectional camera."""

    def __init__(self, cam: OmniCameraModel, config: DetectConfig | None = None) -> None:
        self.cam = cam
        self.config = config or DetectConfig()
        self.background = HistoricalBackground(self.config.background)
        m = self.config.ring_margin_px
        ring = cam.model_copy(
            update={
                "inner_radius_px": cam.inner_radius_px + m,
                "rim_radius_px": max(cam.rim_radius_px - m, cam.inner_radius_px + m + 1.0),
            }
        )
        self.ring_mask = valid_pixel_mask(ring).astype(np.uint8) * 255  # (H, W) 255 = usable
        self.n_frames = 0

    def process(self, bgr: np.ndarray) -> FrameResult:
        """Run one BGR frame (H, W, 3) uint8 through background, blobs and projection."""
        if bgr.ndim != 3 or bgr.shape[:2] != self.ring_mask.shape:
            raise ValueError(
                f"frame: expected ({self.cam.height_px}, {self.cam.width_px}, 3) from the calibration, "
                f"got {bgr.shape}"
            )
        fg = self.background.apply(bgr)
        fg = cv2.bitwise_and(fg, self.ring_mask)
        self.n_frames += 1
        if not self.background.warmed_up:
            return FrameResult(fg, [], [], False)
        blobs = find_blobs(bgr, fg, (self.cam.cx, self.cam.cy), self.config.blobs)
        n_ghosts = 0
        if self.config.ghost_ratio > 0 and blobs:
            bg = self.background
            real = []
            for b in blobs:
                if self._static(b) and edge_ratio(bg.last_luminance, bg.history, b) < self.config.ghost_ratio:
                    bg.absorb(b.roi, b.bbox_px)  # the history becomes the frame there
                    x, y, w, h = b.bbox_px
                    fg[y : y + h, x : x + w][b.roi] = 0
                    n_ghosts += 1
                else:
                    real.append(b)
            blobs = real
        dets = [d for d in (blob_detection(b, self.cam, self.config) for b in blobs) if d is not None]
        return FrameResult(fg, blobs, dets, True, {"n_ghosts": n_ghosts})

    def _static(self, blob: Blob) -> bool:
        """True when (almost) no pixel of the blob changed by more than floor_y since the last frame
        (a ghost is static; a moving object that the history holds - a robot leaving its dock - is not)."""
        ch2 = self.background.last_change2
        if ch2 is None:
            return True
        x, y, w, h = blob.bbox_px
        lim = 0.5 * self.config.background.floor_y**2  # (Y_t - Y_{t-1})^2 / 2 > floor^2 / 2
        moving = int(np.count_nonzero(ch2[y : y + h, x : x + w][blob.roi] > lim))
        return moving <= max(5, 0.01 * blob.area_px)

    def measurement(self, agent: str, seq: int, t: float, result: FrameResult) -> Measurement:
        """The frame's Measurement (capture time ``t`` UNIX s, sensor pose from the calibration)."""
        return Measurement(
            agent=agent,
            seq=seq,
            t=float(t),
            sensor=sensor_pose(self.cam),
            detections=list(result.detections),
            attrs={"n_blobs": len(result.blobs)},
        )
