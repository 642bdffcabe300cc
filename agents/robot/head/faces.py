"""Faces and mouths in the head camera's image (issue 23, item 5; seed 000, Section II-C).

- Faces: OpenCV's frontal-face Haar cascade (Viola-Jones, seed 000's "[16] ... provided by the OpenCV library"),
  the ``haarcascade_frontalface_default.xml`` that opencv-contrib-python-headless ships in ``cv2.data`` (nothing
  is downloaded). Overlapping detections are merged (the larger kept).
- Azimuth of a face: the ray through its box centre column in the head camera's pinhole model
  (:class:`agents.robot.head.camera.HeadCameraModel`), distance from the box height (``FACE_BOX_HEIGHT_M``).
- Mouth region: the part of the face box below the eyes and nose, ``MOUTH_BOX`` (fractions of the box: a frontal
  Haar box has the eyes at ~40 % of its height and the mouth at ~75 %); seed 000 fits an active shape model for the
  lip contour, here the box geometry stands in for it.
- Mouth activity: the number of low-intensity pixels in the mouth region (seed 000: "we only use the number of
  pixels with low intensities in the mouth region", after [4]), low meaning below ``dark_rel`` times the median
  grey of the face's upper-middle part (so the threshold follows the lighting), and that count as a fraction.
- :func:`track_faces` joins the per-frame faces into per-person series by azimuth (nearest within ``gate_deg``),
  the input of Algorithm I (``av.py``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from agents.robot.head.camera import HeadCameraModel

FACE_BOX_HEIGHT_M = 0.20  # what a frontal Haar box spans on an adult face (brow-ish to chin), for the distance
MOUTH_BOX = (0.25, 0.65, 0.75, 0.93)  # x0, y0, x1, y1 as fractions of the face box
CASCADE_FILE = "haarcascade_frontalface_default.xml"


class FaceDetectorUnavailable(RuntimeError):
    """The OpenCV build has no Haar cascades (opencv-python-headless >= 5 without contrib): install
    opencv-contrib-python-headless (pyproject.toml's dependency)."""


@dataclass(frozen=True)
class FaceObservation:
    """One face in one frame: ``box`` (x, y, w, h) px, ``azimuth_deg`` (+ left) and ``elevation_deg`` of its
    centre relative to the head, ``distance_m`` from its size, ``mouth_dark_px`` the low-intensity pixel count
    of the mouth region and ``mouth_dark_frac`` that count over the region's area."""

    box: tuple[int, int, int, int]
    azimuth_deg: float
    elevation_deg: float
    distance_m: float
    mouth_dark_px: int
    mouth_dark_frac: float


@dataclass
class FaceSeries:
    """One person's face over frames: ``times_s`` (N,), ``azimuth_deg`` (N,) and ``mouth_dark_px`` (N,) with NaN
    where the face was not detected in that frame."""

    id: int
    times_s: np.ndarray
    azimuth_deg: np.ndarray
    mouth_dark_px: np.ndarray
    distance_m: np.ndarray = field(default_factory=lambda: np.zeros(0))

    @property
    def detected(self) -> np.ndarray:
        return np.isfinite(self.azimuth_deg)

    def mean_azimuth_deg(self) -> float:
        """Mean azimuth over the frames the face was seen (deg)."""
        return float(np.nanmean(self.azimuth_deg))


class FaceDetector:
    """Haar-cascade face detector with the head camera's model. ``min_face_px``: smallest face box side;
    ``scale_factor``/``min_neighbors``: OpenCV's detectMultiScale parameters; ``dark_rel``: the low-intensity
    threshold relative to the face's median grey."""

    def __init__(self, camera: HeadCameraModel | None = None, min_face_px: int = 40, scale_factor: float = 1.1,
                 min_neighbors: int = 4, dark_rel: float = 0.35):
        if not hasattr(cv2, "CascadeClassifier"):
            raise FaceDetectorUnavailable(
                f"cv2 {cv2.__version__} has no CascadeClassifier: install opencv-contrib-python-headless")
        path = getattr(getattr(cv2, "data", None), "haarcascades", "") + CASCADE_FILE
        self._cascade = cv2.CascadeClassifier(path)
        if self._cascade.empty():
            raise FaceDetectorUnavailable(f"cannot load the Haar cascade {path}")
        if not 8 <= min_face_px <= 2000:
            raise ValueError(f"min_face_px: must be within 8..2000, got {min_face_px}")
        if not 1.01 <= scale_factor <= 2.0:
            raise ValueError(f"scale_factor: must be within 1.01..2, got {scale_factor}")
        if not 0.05 <= dark_rel <= 0.95:
            raise ValueError(f"dark_rel: must be within 0.05..0.95, got {dark_rel}")
        self.camera = camera or HeadCameraModel()
        self.min_face_px = int(min_face_px)
        self.scale_factor = float(scale_factor)
        self.min_neighbors = int(min_neighbors)
        self.dark_rel = float(dark_rel)

    def detect(self, image: np.ndarray) -> list[FaceObservation]:
        """Faces of one frame (BGR (H, W, 3) or grey (H, W) uint8), left to right in the image."""
        grey = _grey(image)
        boxes = self._cascade.detectMultiScale(grey, scaleFactor=self.scale_factor, minNeighbors=self.min_neighbors,
                                               minSize=(self.min_face_px, self.min_face_px))
        boxes = _merge_overlaps([tuple(int(v) for v in b) for b in (boxes if len(boxes) else [])])
        return self.measure(grey, sorted(boxes))

    def measure(self, image: np.ndarray, boxes: list[tuple[int, int, int, int]]) -> list[FaceObservation]:
        """The observations of known face ``boxes`` in a new frame without running the cascade (between two
        detections faces barely move; the mouth is measured in every frame)."""
        grey = _grey(image)
        cam = self.camera
        sx, sy = cam.width_px / grey.shape[1], cam.height_px / grey.shape[0]
        out = []
        for x, y, w, h in boxes:
            u, v = (x + w / 2.0 - 0.5) * sx, (y + h / 2.0 - 0.5) * sy
            count, frac = mouth_darkness(grey, (x, y, w, h), self.dark_rel)
            out.append(FaceObservation((x, y, w, h), cam.azimuth_deg(u), cam.elevation_deg(u, v),
                                       FACE_BOX_HEIGHT_M * cam.focal_px / max(h * sy, 1.0), count, frac))
        return out

    def detect_series(self, frames, detect_every: int = 5, hold: int = 1) -> list[list[FaceObservation]]:
        """Faces of a sequence of frames: the cascade on every ``detect_every``-th frame, :meth:`measure` with the
        last boxes in between. A face the cascade misses is kept at its last box for ``hold`` more detection
        rounds (a wide-open mouth can break one detection; a face gone for longer is dropped)."""
        if detect_every < 1:
            raise ValueError(f"detect_every: must be >= 1, got {detect_every}")
        out: list[list[FaceObservation]] = []
        kept: list[tuple[tuple[int, int, int, int], int]] = []  # (box, detection rounds missed)
        for i, frame in enumerate(frames):
            if i % detect_every == 0:
                found = [o.box for o in self.detect(frame)]
                kept = [(b, 0) for b in found] + [(b, m + 1) for b, m in kept
                                                  if m < hold and all(_iou(b, f) < 0.3 for f in found)]
            out.append(self.measure(frame, sorted(b for b, _ in kept)))
        return out


def _grey(image: np.ndarray) -> np.ndarray:
    img = np.asarray(image)
    if img.dtype != np.uint8 or img.ndim not in (2, 3) or (img.ndim == 3 and img.shape[2] not in (3, 4)):
        raise ValueError(f"image: uint8 (H, W) or (H, W, 3) expected, got {img.dtype} {img.shape}")
    if img.ndim == 2:
        return img
    return cv2.cvtColor(img, cv2.COLOR_BGR2GRAY if img.shape[2] == 3 else cv2.COLOR_BGRA2GRAY)


def mouth_region(box: tuple[int, int, int, int]) -> tuple[int, int, int, int]:
    """The mouth region (x, y, w, h) px of a face box (``MOUTH_BOX`` fractions)."""
    x, y, w, h = box
    fx0, fy0, fx1, fy1 = MOUTH_BOX
    x0, y0 = int(round(x + fx0 * w)), int(round(y + fy0 * h))
    return x0, y0, max(1, int(round(x + fx1 * w)) - x0), max(1, int(round(y + fy1 * h)) - y0)


def mouth_darkness(grey: np.ndarray, box: tuple[int, int, int, int], dark_rel: float = 0.35) -> tuple[int, float]:
    """(count, fraction) of low-intensity pixels in the mouth region of ``box``: below ``dark_rel`` times the
    median grey of the face's cheek band (rows 45-65 %, columns 20-80 % of the box)."""
    x, y, w, h = box
    H, W = grey.shape
    cheeks = grey[max(0, y + int(0.45 * h)):min(H, y + int(0.65 * h)),
                  max(0, x + int(0.2 * w)):min(W, x + int(0.8 * w))]
    ref = float(np.median(cheeks)) if cheeks.size else 128.0
    mx, my, mw, mh = mouth_region(box)
    roi = grey[max(0, my):min(H, my + mh), max(0, mx):min(W, mx + mw)]
    if roi.size == 0:
        return 0, 0.0
    n = int(np.count_nonzero(roi < dark_rel * ref))
    return n, n / roi.size


def _merge_overlaps(boxes: list[tuple[int, int, int, int]], iou_min: float = 0.3) -> list[tuple[int, int, int, int]]:
    keep: list[tuple[int, int, int, int]] = []
    for b in sorted(boxes, key=lambda b: -b[2] * b[3]):
        if all(_iou(b, k) < iou_min for k in keep):
            keep.append(b)
    return keep


def _iou(a, b) -> float:
    ax1, ay1, bx1, by1 = a[0] + a[2], a[1] + a[3], b[0] + b[2], b[1] + b[3]
    iw, ih = max(0, min(ax1, bx1) - max(a[0], b[0])), max(0, min(ay1, by1) - max(a[1], b[1]))
    inter = iw * ih
    return inter / float(a[2] * a[3] + b[2] * b[3] - inter)


def track_faces(times_s, frames: list[list[FaceObservation]], gate_deg: float = 4.0) -> list[FaceSeries]:
    """Per-person series from per-frame faces: each face joins the series whose last azimuth is nearest within
    ``gate_deg`` (one face per series per frame), else starts a new series. Missing frames are NaN."""
    t = np.asarray(times_s, dtype=float)
    if len(t) != len(frames):
        raise ValueError(f"times_s: {len(t)} times for {len(frames)} frames")
    last: list[float] = []
    rows: list[dict[int, FaceObservation]] = []
    for i, faces in enumerate(frames):
        taken: set[int] = set()
        for f in sorted(faces, key=lambda f: f.azimuth_deg):
            best, best_d = None, gate_deg
            for k, az in enumerate(last):
                d = abs(f.azimuth_deg - az)
                if k not in taken and d <= best_d:
                    best, best_d = k, d
            if best is None:
                last.append(f.azimuth_deg)
                rows.append({})
                best = len(last) - 1
            taken.add(best)
            last[best] = f.azimuth_deg
            rows[best][i] = f
    out = []
    for k, row in enumerate(rows):
        az = np.full(len(t), math.nan)
        dark = np.full(len(t), math.nan)
        dist = np.full(len(t), math.nan)
        for i, f in row.items():
            az[i], dark[i], dist[i] = f.azimuth_deg, f.mouth_dark_px, f.distance_m
        out.append(FaceSeries(k, t.copy(), az, dark, dist))
    return out
