"""Recognition of the intruder in the robot's own omnidirectional image by its three principal colours.

"Because the two mirrors of the omnidirectional cameras are different the appearance of the intruder in the two
vision sensor will be very different. So the robot identifies the intruder by locating in the image the three
blob of the colours transmitted by the static agent" (002 Sec. 6).

Pipeline:

1. people candidates in the robot frame: the robot moves, so a per-pixel background (as in the static agent)
   does not apply; instead a *colour* background model (a 3-D colour histogram of the site learnt while no
   track is near, ``ColourBackground``) marks pixels whose colour the empty site does not contain; their
   cleaned connected components with their three principal colours come from ``agents.vision.blobs``;
2. each candidate's colours are compared with the fused track's ``attrs["colours"]`` in CIELAB (CIE 1976
   Delta E, Euclidean in L*a*b*, a perceptual colour space) with nearest-colour pairing, not by rank: the
   order "most frequent first" differs between mirrors (they show different proportions of legs, torso and
   head), the robot's low camera often cuts the head off at the rim, and shading splits one band in two
   (:func:`robust_colour_distance`);
3. the best candidate wins when its distance is below ``max_delta_e``; ``score = exp(-d / score_scale_de)``;
4. a JPEG close-up of the winner's box goes to the monitor as an ``Image`` of kind ``closeup``.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field

import cv2
import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from agents.vision.blobs import Blob, BlobConfig, find_blobs

# sRGB (D65) -> XYZ, IEC 61966-2-1; reference white D65 (Xn, Yn, Zn) for L*a*b*
_M_RGB_XYZ = np.array([[0.412453, 0.357580, 0.180423],
                       [0.212671, 0.715160, 0.072169],
                       [0.019334, 0.119193, 0.950227]])
_WHITE_D65 = np.array([0.950456, 1.0, 1.088754])


def rgb_to_lab(rgb: np.ndarray) -> np.ndarray:
    """CIELAB (..., 3) [L* 0..100, a*, b*] of sRGB colours (..., 3) 0..255 (D65, CIE 1976 formula)."""
    c = np.asarray(rgb, dtype=np.float64) / 255.0
    lin = np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)
    xyz = lin @ _M_RGB_XYZ.T / _WHITE_D65
    eps, kappa = 216 / 24389, 24389 / 27
    f = np.where(xyz > eps, np.cbrt(xyz), (kappa * xyz + 16) / 116)
    L = 116 * f[..., 1] - 16
    a = 500 * (f[..., 0] - f[..., 1])
    b = 200 * (f[..., 1] - f[..., 2])
    return np.stack([L, a, b], axis=-1)


def colour_set_distance(colours_a: np.ndarray, colours_b: np.ndarray) -> float:
    """Mean CIE76 Delta E between two colour sets (k, 3) RGB 0..255 under the best one-to-one pairing.

    Sets of different sizes are compared on the smaller size (each colour of the smaller set paired with a
    distinct colour of the larger one).
    """
    la, lb = rgb_to_lab(np.asarray(colours_a).reshape(-1, 3)), rgb_to_lab(np.asarray(colours_b).reshape(-1, 3))
    if len(la) > len(lb):
        la, lb = lb, la
    if len(la) == 0:
        return math.inf
    D = np.linalg.norm(la[:, None, :] - lb[None, :, :], axis=2)  # (ka, kb) Delta E 1976
    best = math.inf
    for perm in itertools.permutations(range(len(lb)), len(la)):
        best = min(best, float(D[np.arange(len(la)), list(perm)].mean()))
    return best


def robust_colour_distance(candidate: np.ndarray, target: np.ndarray, fractions: np.ndarray | None = None,
                           keep: int = 2) -> float:
    """Colour distance (Delta E) of a candidate seen by the robot to a target's colours, tolerant to one
    missing colour (a head cut off by the mirror rim, legs hidden by a box) and to shading splits.

    ``d = (mean of the ``keep`` smallest target->candidate nearest Delta E
           + fraction-weighted mean of candidate->target nearest Delta E) / 2``

    candidate (k, 3), target (m, 3) RGB 0..255; fractions (k,) pixel shares of the candidate's colours.
    """
    lc, lt = rgb_to_lab(np.asarray(candidate).reshape(-1, 3)), rgb_to_lab(np.asarray(target).reshape(-1, 3))
    if len(lc) == 0 or len(lt) == 0:
        return math.inf
    D = np.linalg.norm(lt[:, None, :] - lc[None, :, :], axis=2)  # (m, k)
    t2c = np.sort(D.min(axis=1))[: max(1, min(keep, len(lt)))].mean()
    w = np.ones(len(lc)) if fractions is None else np.asarray(fractions, dtype=float).reshape(-1)
    w = w / w.sum() if w.sum() > 0 else np.ones(len(lc)) / len(lc)
    c2t = float(w @ D.min(axis=0))
    return 0.5 * (float(t2c) + c2t)


class RecognitionConfig(BaseModel):
    """Candidate extraction and matching thresholds."""

    model_config = ConfigDict(extra="forbid")
    bins_per_channel: int = Field(16, ge=4, le=64, description="colour histogram bins per RGB channel")
    spread_bins: int = Field(1, ge=0, le=4, description="background histogram dilated by this many bins")
    min_background_fraction: float = Field(2e-5, gt=0, lt=1, description="rarer colours are foreground")
    max_delta_e: float = Field(30.0, gt=0, description="best candidate accepted below this mean Delta E")
    score_scale_de: float = Field(15.0, gt=0, description="score = exp(-Delta E / scale)")
    closeup_margin_px: int = Field(12, ge=0, description="margin around the candidate box in the close-up")
    closeup_min_side_px: int = Field(96, ge=16, description="close-ups are upscaled to at least this side")
    jpeg_quality: int = Field(85, ge=10, le=100)
    blobs: BlobConfig = Field(default_factory=lambda: BlobConfig(min_area_px=60, max_area_px=60000))


class ColourBackground:
    """3-D colour histogram of the empty site as seen by the robot camera. State: the accumulated histogram."""

    def __init__(self, cfg: RecognitionConfig | None = None):
        self.cfg = cfg or RecognitionConfig()
        n = self.cfg.bins_per_channel
        self.hist = np.zeros((n, n, n), dtype=np.float64)
        self.frames = 0
        self._model: np.ndarray | None = None

    def _bins(self, bgr: np.ndarray) -> np.ndarray:
        return (bgr.astype(np.int32) * self.cfg.bins_per_channel) >> 8

    def learn(self, bgr: np.ndarray, valid: np.ndarray | None = None) -> None:
        """Accumulate a frame (H, W, 3) uint8 BGR; ``valid`` (H, W) bool restricts it to the mirror ring."""
        b = self._bins(bgr)
        if valid is not None:
            b = b[valid]
        b = b.reshape(-1, 3)
        np.add.at(self.hist, (b[:, 0], b[:, 1], b[:, 2]), 1.0)
        self.frames += 1
        self._model = None

    def _ensure_model(self) -> np.ndarray:
        if self._model is None:
            total = max(self.hist.sum(), 1.0)
            p = self.hist / total >= self.cfg.min_background_fraction
            s = self.cfg.spread_bins
            if s > 0:  # dilate the set of background colours (lighting drift, sensor noise)
                from scipy.ndimage import binary_dilation
                p = binary_dilation(p, structure=np.ones((2 * s + 1,) * 3, dtype=bool))
            self._model = p
        return self._model

    def foreground(self, bgr: np.ndarray, valid: np.ndarray | None = None) -> np.ndarray:
        """(H, W) uint8 0/255: pixels whose colour the empty site does not contain."""
        if self.frames == 0:
            raise RuntimeError("colour background has not learnt any frame")
        model = self._ensure_model()
        b = self._bins(bgr)
        fg = ~model[b[..., 0], b[..., 1], b[..., 2]]
        if valid is not None:
            fg &= valid
        return fg.astype(np.uint8) * 255


def people_exclusion_mask(cam, people_xy: list, radius_m: float = 0.6, height_m: float = 2.0) -> np.ndarray:
    """(H, W) bool: image regions where the given people (site (x_m, y_m)) may appear in camera ``cam``.

    Each person is a vertical cylinder (``radius_m`` covers the body and the track's error) projected with the
    unified model (``agents.vision.omnicam.project``); its region is the convex hull of the projected points.
    The colour background learns only outside these regions, so it can learn while people are on site.
    A person closer than ``radius_m + 0.2`` to the camera covers most of the view: the whole image is excluded.
    """
    from agents.vision.omnicam import project
    H, W = cam.height_px, cam.width_px
    out = np.zeros((H, W), dtype=np.uint8)
    ang = np.linspace(0, 2 * np.pi, 16, endpoint=False)
    zs = np.linspace(0.0, height_m, 6)
    for x, y in people_xy:
        if math.hypot(x - cam.x_m, y - cam.y_m) < radius_m + 0.2:
            out[:] = 1
            break
        pts = np.array([[x + radius_m * math.cos(a), y + radius_m * math.sin(a), z] for a in ang for z in zs])
        px = project(cam, pts)
        px = px[np.all(np.isfinite(px), axis=1)]
        if len(px) < 3:
            continue
        hull = cv2.convexHull(np.round(px).astype(np.int32))
        cv2.fillConvexPoly(out, hull, 1)
    return out.astype(bool)


@dataclass
class Recognition:
    """Result of matching one target's colours among the candidates of one frame."""

    candidates: list[Blob]
    distances_de: list[float]
    best: int | None  # index into candidates, None when no candidate is close enough
    score: float  # exp(-d_best / scale), 0 when nothing matched
    attrs: dict = field(default_factory=dict)


def match_colours(candidate_colours: list[np.ndarray], target_colours: np.ndarray,
                  cfg: RecognitionConfig | None = None,
                  candidate_fractions: list[np.ndarray] | None = None) -> tuple[list[float], int | None, float]:
    """Distances (:func:`robust_colour_distance`, Delta E) of each candidate to the target's colours (3, 3),
    the best index (None when above ``max_delta_e``) and its score ``exp(-d / score_scale_de)``."""
    cfg = cfg or RecognitionConfig()
    fr = candidate_fractions or [None] * len(candidate_colours)
    d = [robust_colour_distance(c, target_colours, f) for c, f in zip(candidate_colours, fr)]
    if not d:
        return d, None, 0.0
    k = int(np.argmin(d))
    if d[k] > cfg.max_delta_e:
        return d, None, 0.0
    return d, k, float(math.exp(-d[k] / cfg.score_scale_de))


def find_candidates(bgr: np.ndarray, background: ColourBackground, centre_px: tuple[float, float],
                    valid: np.ndarray | None = None, cfg: RecognitionConfig | None = None) -> list[Blob]:
    """People candidates of a robot frame: colour-foreground blobs with their principal colours."""
    cfg = cfg or background.cfg
    fg = background.foreground(bgr, valid)
    return find_blobs(bgr, fg, centre_px, cfg.blobs)


def recognise(bgr: np.ndarray, background: ColourBackground, centre_px: tuple[float, float],
              target_colours: np.ndarray, valid: np.ndarray | None = None,
              cfg: RecognitionConfig | None = None) -> Recognition:
    """Find the candidate of frame ``bgr`` whose three principal colours best match ``target_colours`` (3, 3)."""
    cfg = cfg or background.cfg
    cands = find_candidates(bgr, background, centre_px, valid, cfg)
    d, k, score = match_colours([c.colours_rgb for c in cands], np.asarray(target_colours), cfg,
                                [c.colour_fractions for c in cands])
    return Recognition(cands, d, k, score)


def upright_crop(bgr: np.ndarray, blob: Blob, centre_px: tuple[float, float], margin_px: int = 12) -> np.ndarray:
    """Crop of a person blob turned upright (BGR (h, w, 3)).

    In an omnidirectional image a standing person lies along a radius, feet toward the centre (002 Sec. 3:
    the foot pixel is the blob pixel closest to the centre). The frame is rotated about the mirror axis so the
    blob's centroid is straight above the centre - feet at the bottom, head at the top - and the crop spans the
    blob's radial extent (from its foot radius outward) and its width.
    """
    cu, cv = float(centre_px[0]), float(centre_px[1])
    du, dv = blob.centroid_px[0] - cu, blob.centroid_px[1] - cv
    phi_deg = math.degrees(math.atan2(dv, du))
    M = cv2.getRotationMatrix2D((cu, cv), phi_deg + 90.0, 1.0)  # centroid direction -> straight up
    H, W = bgr.shape[:2]
    rot = cv2.warpAffine(bgr, M, (W, H), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
    x, y, w, h = blob.bbox_px
    corners = np.array([[x, y], [x + w, y], [x, y + h], [x + w, y + h]], dtype=float)
    r_out = float(np.max(np.hypot(corners[:, 0] - cu, corners[:, 1] - cv)))
    r_in = max(0.0, blob.foot_radius_px)
    half_w = 0.5 * blob.area_px / max(r_out - r_in, 1.0) * 1.5
    x0, x1 = int(cu - half_w - margin_px), int(cu + half_w + margin_px)
    extra = 0.35 * (r_out - r_in)  # the legs may be missing from the blob (colour of the site): show them
    y0, y1 = int(cv - r_out - margin_px), int(cv - max(0.0, r_in - extra) + margin_px)
    x0, y0, x1, y1 = max(0, x0), max(0, y0), min(W, x1), min(H, y1)
    if x1 <= x0 or y1 <= y0:
        raise ValueError(f"blob at {blob.centroid_px} gives an empty upright crop")
    return rot[y0:y1, x0:x1]


def encode_jpeg(img: np.ndarray, cfg: RecognitionConfig | None = None) -> tuple[bytes, int, int]:
    """JPEG bytes, width, height of a BGR image, upscaled (cubic) to at least ``closeup_min_side_px``."""
    cfg = cfg or RecognitionConfig()
    side = min(img.shape[:2])
    if side < cfg.closeup_min_side_px:
        f = cfg.closeup_min_side_px / side
        img = cv2.resize(img, (round(img.shape[1] * f), round(img.shape[0] * f)), interpolation=cv2.INTER_CUBIC)
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, cfg.jpeg_quality])
    if not ok:
        raise RuntimeError("cv2.imencode failed")
    return buf.tobytes(), int(img.shape[1]), int(img.shape[0])


def closeup_jpeg(bgr: np.ndarray, bbox_px: tuple[int, int, int, int],
                 cfg: RecognitionConfig | None = None) -> tuple[bytes, int, int]:
    """JPEG bytes, width and height of the crop of ``bbox_px`` (x, y, w, h) plus a margin, clipped to the frame.

    Small crops are upscaled (cubic) so the operator sees something.
    """
    cfg = cfg or RecognitionConfig()
    H, W = bgr.shape[:2]
    x, y, w, h = (int(v) for v in bbox_px)
    m = cfg.closeup_margin_px
    x0, y0, x1, y1 = max(0, x - m), max(0, y - m), min(W, x + w + m), min(H, y + h + m)
    if x1 <= x0 or y1 <= y0:
        raise ValueError(f"bbox_px {bbox_px} lies outside the {W}x{H} frame")
    return encode_jpeg(bgr[y0:y1, x0:x1], cfg)
