"""The robot head's forward camera in simulation: the people in view as faces with animated mouths (issue 23, item 2).

Each talker of a :class:`agents.sim.binaural.BinauralScene` is drawn as a shaded frontal face (hair, eye sockets,
eyes, brows, nose, lips; a drawn face that OpenCV's frontal-face Haar cascade detects from about 60 px tall, checked
by ``tests/robot/test_faces.py``) on a torso, at its projection through the head camera's pinhole model
(:class:`agents.robot.head.camera.HeadCameraModel`), sized by its distance (``FACE_HEIGHT_M`` chin to crown). The
dark inner mouth opens with :func:`agents.sim.binaural.mouth_opening` (the speech envelope, or the sentence a
false-lip-movement talker only mouths), so the mouth region's dark-pixel fraction follows it. Talkers with
``visible`` False are hidden behind an occluding panel (heard, not seen). Faces are painted far to near (nearer
ones occlude). The wall behind is a seeded low-frequency texture; per frame Gaussian sensor noise seeded by
(seed, frame index). Frames are BGR uint8 (height, width, 3).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from agents.robot.head.camera import HeadCameraModel
from agents.sim.binaural import BinauralScene, HeadPose, Talker, mouth_curve

FACE_HEIGHT_M = 0.23  # chin to crown of the drawn face (the ellipse is 1.04 s tall, s = the face scale)
FACE_CENTRE_ABOVE_MOUTH_M = 0.07
#: a face nearer than this to the camera is not drawn: closer than a real camera focuses or a person stands,
#: and its patch grows as 1/distance^2 (one walker 2 cm in front of the lens took a 30 s frame and stalled
#: the robot's head for 60 blocks in the head_talkers demo)
NEAR_CLIP_M = 0.3
SKIN_BGR = np.array([0.74, 0.86, 1.0], dtype=np.float32)  # multiplies the grey shading


@dataclass(frozen=True)
class FaceTruth:
    """Where a talker's face is drawn: ``box`` (x, y, w, h) px of its ellipse's bounding box (clipped to the
    image), ``azimuth_deg`` of its centre relative to the head, ``opening`` 0..1, ``occluded``."""

    id: str
    box: tuple[int, int, int, int]
    azimuth_deg: float
    distance_m: float
    opening: float
    occluded: bool


def _face_base(scale_px: float) -> tuple[np.ndarray, np.ndarray]:
    """The face of :func:`_face_patch` without lips and mouth, before the blur: grey (H, W) and alpha (H, W)."""
    s = float(scale_px)
    H, W = int(round(1.4 * s)), int(round(s))
    yy, xx = np.mgrid[0:H, 0:W].astype(np.float32)
    img = np.zeros((H, W), np.float32)
    cx, cy = W / 2.0, H * 0.52
    d = ((xx - cx) / (0.40 * s)) ** 2 + ((yy - cy) / (0.52 * s)) ** 2
    skin = d < 1.0
    img[skin] = 185.0 - 45.0 * d[skin] ** 2  # darker toward the edge (a rounded face)
    hair = (d < 1.08) & (yy < cy - 0.30 * s)
    img[hair] = 45.0
    alpha = (skin | hair).astype(np.float32)
    ey = cy - 0.10 * s
    for side in (-1.0, 1.0):
        ex = cx + side * 0.17 * s
        m = ((xx - ex) / (0.13 * s)) ** 2 + ((yy - ey) / (0.07 * s)) ** 2
        sock = m < 1.0
        img[sock] = np.minimum(img[sock], 100.0 + 40.0 * m[sock])  # eye socket shadow
        _ellipse(img, ex, ey, 0.08 * s, 0.035 * s, 230.0)  # white of the eye
        _ellipse(img, ex, ey, 0.035 * s, 0.033 * s, 30.0)  # iris
        _ellipse(img, ex, ey - 0.09 * s, 0.11 * s, 0.018 * s, 50.0)  # brow
    _ellipse(img, cx, cy + 0.05 * s, 0.05 * s, 0.12 * s, 195.0)  # bright nose bridge
    for side in (-1.0, 1.0):
        _ellipse(img, cx + side * 0.04 * s, cy + 0.15 * s, 0.02 * s, 0.012 * s, 70.0)  # nostrils
    return img, alpha


def _ellipse(img: np.ndarray, x: float, y: float, rx: float, ry: float, value: float) -> None:
    """Paint ``value`` inside the ellipse (centre x, y; radii rx, ry px; pixel centres at integers), computed on
    its bounding rows and columns only."""
    rx, ry = max(rx, 0.5), max(ry, 0.5)
    H, W = img.shape
    r0, r1 = max(0, int(math.floor(y - ry))), min(H, int(math.ceil(y + ry)) + 1)
    c0, c1 = max(0, int(math.floor(x - rx))), min(W, int(math.ceil(x + rx)) + 1)
    if r1 <= r0 or c1 <= c0:
        return
    yy = np.arange(r0, r1, dtype=np.float32)[:, None]
    xx = np.arange(c0, c1, dtype=np.float32)[None, :]
    m = ((xx - np.float32(x)) / np.float32(rx)) ** 2 + ((yy - np.float32(y)) / np.float32(ry)) ** 2 < 1.0
    img[r0:r1, c0:c1][m] = value


def _face_patch(scale_px: float, opening: float,
                base: tuple[np.ndarray, ...] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Grey face (H, W) float32 and its alpha mask (H, W) in a patch 1.4 s tall, s wide (s = ``scale_px``); the
    lips and the dark mouth cavity opened by ``opening`` (0..1) on :func:`_face_base`, blurred. ``base``: the
    :func:`_blurred_base` of this scale, reused between frames: then only the mouth's neighbourhood is blurred
    anew (the blur is local: the same pixels as blurring the whole patch)."""
    s = float(scale_px)
    img, alpha, b_img, b_alpha = base if base is not None else (*_face_base(s), None, None)
    img = img.copy()
    H, W = img.shape
    cx, my = W / 2.0, H * 0.52 + 0.28 * s
    o = float(np.clip(opening, 0.0, 1.0))
    rx, ry = 0.14 * s, 0.02 * s + 0.045 * s * o
    _ellipse(img, cx, my, rx, ry, 120.0)  # lips
    _ellipse(img, cx, my, 0.12 * s, 0.004 * s + 0.038 * s * o, 25.0)  # the dark mouth cavity
    sigma = _blur_sigma(s)
    if b_img is None:
        return cv2.GaussianBlur(img, (0, 0), sigma), cv2.GaussianBlur(alpha, (0, 0), sigma)
    r = _blur_radius(sigma)
    rx, ry = max(rx, 0.5), max(ry, 0.5)  # the painted rows and columns (as _ellipse), grown by the kernel
    i0, i1 = max(0, int(math.floor(my - ry)) - r), min(H, int(math.ceil(my + ry)) + 1 + r)
    j0, j1 = max(0, int(math.floor(cx - rx)) - r), min(W, int(math.ceil(cx + rx)) + 1 + r)
    s0, s1 = max(0, i0 - r), min(H, i1 + r)  # the window blurred: their kernels' whole support
    t0, t1 = max(0, j0 - r), min(W, j1 + r)
    out = b_img.copy()
    if i1 > i0 and j1 > j0:
        part = cv2.GaussianBlur(np.ascontiguousarray(img[s0:s1, t0:t1]), (0, 0), sigma)
        out[i0:i1, j0:j1] = part[i0 - s0:i1 - s0, j0 - t0:j1 - t0]
    return out, b_alpha


def _blur_sigma(scale_px: float) -> float:
    return max(0.6, float(scale_px) / 120.0)


def _blur_radius(sigma: float) -> int:
    """Half the kernel OpenCV's GaussianBlur uses for a float image at ``sigma`` (ksize (0, 0))."""
    return (int(round(sigma * 4 * 2 + 1)) | 1) // 2


def _blurred_base(scale_px: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """:func:`_face_base` and its blur (grey without a mouth, alpha) for :func:`_face_patch`'s ``base``."""
    img, alpha = _face_base(scale_px)
    sigma = _blur_sigma(scale_px)
    return img, alpha, cv2.GaussianBlur(img, (0, 0), sigma), cv2.GaussianBlur(alpha, (0, 0), sigma)


class FaceCameraRenderer:
    """Renders the head camera of a scene. ``camera``: the pinhole model; ``seed``: wall texture and noise."""

    def __init__(self, scene: BinauralScene, camera: HeadCameraModel | None = None, seed: int = 0,
                 noise_sigma: float = 2.0, camera_height_m: float | None = None):
        self.scene = scene
        self.camera = camera or HeadCameraModel()
        self.seed = int(seed)
        self.noise_sigma = float(noise_sigma)
        self.camera_height_m = scene.head.z_m if camera_height_m is None else float(camera_height_m)
        rng = np.random.default_rng([self.seed & 0xFFFFFFFF, 230])
        h, w = self.camera.height_px, self.camera.width_px
        small = rng.standard_normal((h // 24 + 2, w // 24 + 2)).astype(np.float32)
        tex = 150.0 + 12.0 * cv2.resize(small, (w, h), interpolation=cv2.INTER_CUBIC)
        grad = np.linspace(-15.0, 15.0, h, dtype=np.float32)[:, None]
        self._wall = np.clip(tex + grad, 0, 255)[..., None] * np.array([1.0, 0.97, 0.92], np.float32)
        self._bases: dict[float, tuple[np.ndarray, ...]] = {}  # face scale (px) -> _face_base (a person
        # standing still keeps her scale: only her mouth is drawn anew)
        self._mouths: dict[str, tuple[np.ndarray, tuple | None]] = {}  # talker id -> (its signal, mouth_curve)

    def _opening(self, t: Talker, t_s: float) -> float:
        """:func:`agents.sim.binaural.mouth_opening` of ``t`` at ``t_s``, its envelope computed once per signal."""
        cached = self._mouths.get(t.id)
        if cached is None or cached[0] is not t.signal_pa:
            cached = (t.signal_pa, mouth_curve(t, self.scene.fs_hz))
            self._mouths[t.id] = cached
        curve = cached[1]
        return 0.0 if curve is None else float(np.interp(t_s - t.start_s, *curve, left=0.0, right=0.0))

    def _patch(self, s: float, opening: float) -> tuple[np.ndarray, np.ndarray]:
        base = self._bases.get(s)
        if base is None:
            if len(self._bases) >= 64:
                self._bases.clear()
            base = self._bases[s] = _blurred_base(s)
        return _face_patch(s, opening, base)

    def _camera_frame(self, head: HeadPose, p) -> tuple[float, float, float]:
        a = math.radians(head.azimuth_deg)
        dx, dy = p[0] - head.x_m, p[1] - head.y_m
        return (dx * math.cos(a) + dy * math.sin(a), -dx * math.sin(a) + dy * math.cos(a),
                p[2] - self.camera_height_m)

    def render(self, t_s: float, frame_index: int = 0, head: HeadPose | None = None) -> tuple[np.ndarray,
                                                                                              list[FaceTruth]]:
        """The frame at scene time ``t_s`` (BGR uint8) and the truth of every face drawn (or occluded)."""
        head = head or self.scene.head
        cam = self.camera
        img = self._wall.copy()
        truths: list[FaceTruth] = []
        placed = []
        for t in self.scene.talkers:
            fwd, left, up = self._camera_frame(head, (t.position_m[0], t.position_m[1],
                                                      t.position_m[2] + FACE_CENTRE_ABOVE_MOUTH_M))
            if fwd < NEAR_CLIP_M:
                continue
            uv = cam.project(fwd, left, up)
            if uv is None:
                continue
            s = FACE_HEIGHT_M / 1.04 * cam.focal_px / fwd
            placed.append((math.hypot(fwd, left), t, uv, s))
        for dist, t, (u, v), s in sorted(placed, key=lambda e: -e[0]):
            o = self._opening(t, t_s)
            box = self._draw_person(img, t, u, v, s, o)
            if box is None:
                continue
            az = math.degrees(math.atan2(t.position_m[1] - head.y_m, t.position_m[0] - head.x_m)) - head.azimuth_deg
            truths.append(FaceTruth(t.id, box, (az + 180.0) % 360.0 - 180.0, dist, o, not t.visible))
        if self.noise_sigma > 0:
            rng = np.random.default_rng([self.seed & 0xFFFFFFFF, 231, int(frame_index)])
            img += rng.normal(0.0, self.noise_sigma, img.shape[:2]).astype(np.float32)[..., None]
        return np.clip(img, 0, 255, out=img).astype(np.uint8), truths

    def _draw_person(self, img: np.ndarray, t: Talker, u: float, v: float, s: float, opening: float):
        H, W = img.shape[:2]
        face, alpha = self._patch(s, opening)
        ph, pw = face.shape
        x0, y0 = int(round(u - pw / 2.0)), int(round(v - 0.52 * ph))
        if x0 >= W or y0 >= H or x0 + pw <= 0 or y0 + ph <= 0:
            return None
        # torso (a shirt coloured from the id) under the face
        rgb = np.random.default_rng([sum(t.id.encode()) + 7]).uniform(40, 200, 3).astype(np.float32)
        tx0, tx1 = int(u - 0.75 * s), int(u + 0.75 * s)
        ty0 = int(y0 + 0.98 * ph)
        img[max(0, ty0):H, max(0, tx0):max(0, min(W, tx1))] = rgb
        img[max(0, int(y0 + 0.85 * ph)):max(0, min(H, ty0)), max(0, int(u - 0.15 * s)):max(0, int(u + 0.15 * s))] = \
            160.0 * SKIN_BGR  # neck
        fx0, fy0 = max(0, x0), max(0, y0)
        fx1, fy1 = min(W, x0 + pw), min(H, y0 + ph)
        f = face[fy0 - y0:fy1 - y0, fx0 - x0:fx1 - x0]
        a = alpha[fy0 - y0:fy1 - y0, fx0 - x0:fx1 - x0][..., None]
        skin = np.where(f[..., None] > 60.0, f[..., None] * SKIN_BGR, f[..., None])  # hair and dark stay grey
        img[fy0:fy1, fx0:fx1] = img[fy0:fy1, fx0:fx1] * (1.0 - a) + skin * a
        if not t.visible:  # an occluding panel in front of the face (the camera sees the panel only)
            img[fy0:fy1, max(0, x0 - pw // 4):min(W, x0 + pw + pw // 4)] = np.array([95.0, 100.0, 105.0])
        bx0, by0 = max(0, x0 + int(0.1 * pw)), max(0, y0 + int(round(0.52 * ph - 0.52 * s)))
        bx1, by1 = min(W, x0 + int(0.9 * pw)), min(H, y0 + int(round(0.52 * ph + 0.52 * s)))
        return bx0, by0, bx1 - bx0, by1 - by0


def render_frames(scene: BinauralScene, duration_s: float, fps: float = 25.0, camera: HeadCameraModel | None = None,
                  seed: int = 0) -> tuple[np.ndarray, list[np.ndarray], list[list[FaceTruth]]]:
    """Frame times (N,) s, the frames and their face truths for ``duration_s`` at ``fps``."""
    if not (math.isfinite(fps) and 1.0 <= fps <= 120.0):
        raise ValueError(f"fps: must be within 1..120, got {fps}")
    r = FaceCameraRenderer(scene, camera, seed)
    times = np.arange(0.0, duration_s, 1.0 / fps)
    frames, truths = [], []
    for i, t in enumerate(times):
        f, tr = r.render(float(t), i)
        frames.append(f)
        truths.append(tr)
    return times, frames, truths
