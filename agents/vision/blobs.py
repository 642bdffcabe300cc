"""Foreground blobs: cleanup, connected components, foot pixel, three principal colours (002 sec. 3).

The foreground mask of the historical background (``background.py``) is cleaned with a
morphological opening (removes isolated noise pixels) and closing (fills small holes), then
clustered into 8-connected components (OpenCV's two-pass labelling, the paper's "two-sweep
connected component algorithm"). Components outside ``[min_area_px, max_area_px]`` are dropped.
Per remaining object:

- the *foot pixel*: the object's pixel closest to the image centre (the mirror axis); for an
  object standing on the floor of an omnidirectional image this is where it touches the floor,
  so its floor projection is the object's position (002 sec. 3);
- its three principal colours: k-means (k=3) of the object's RGB pixels, clusters sorted by the
  number of pixels, most frequent first - the paper's "blobs of similar colours" inside one
  connected object.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import cv2
import numpy as np
from pydantic import BaseModel, ConfigDict, Field


class BlobConfig(BaseModel):
    """Parameters of blob extraction."""

    model_config = ConfigDict(extra="forbid")

    open_px: int = Field(3, ge=0, le=31, description="opening kernel side (px); 0 = none")
    close_px: int = Field(3, ge=0, le=31, description="closing kernel side (px); 0 = none")
    min_area_px: int = Field(150, ge=1, description="smallest object kept (pixels)")
    max_area_px: int = Field(60000, ge=1, description="largest object kept (pixels)")
    n_colours: int = Field(3, ge=1, le=8, description="principal colours per object")
    colour_samples: int = Field(
        300, ge=8, description="pixels sampled per object for the colour clustering"
    )
    kmeans_iters: int = Field(8, ge=1, le=100, description="k-means iterations")
    seed: int = Field(0, description="seed of the pixel sampling and of k-means")
    engine: Literal["contours", "two_pass"] = Field(
        "contours", description="connected components: border following or two-pass labelling"
    )


_DEFAULT = BlobConfig()


@dataclass
class Blob:
    """One foreground object in image coordinates.

    foot_px: (u, v) pixel (column, row) of the object's pixel closest to the image centre.
    colours_rgb: (k, 3) int 0..255 RGB, most frequent first; colour_fractions: (k,) sums to 1.
    bbox_px: (x, y, w, h); centroid_px: (u, v); foot_radius_px: distance foot -> centre;
    roi: (h, w) bool pixels of the object in its bbox; border_px: (M, 2) outer border pixels (u, v).
    """

    area_px: int
    bbox_px: tuple[int, int, int, int]
    centroid_px: tuple[float, float]
    foot_px: tuple[float, float]
    foot_radius_px: float
    colours_rgb: np.ndarray
    colour_fractions: np.ndarray
    roi: np.ndarray | None = None  # (h, w) bool: the object's pixels inside bbox_px
    border_px: np.ndarray | None = None  # (M, 2) int (u, v): the object's outer border pixels
    attrs: dict = field(default_factory=dict)


_KERNELS: dict[int, np.ndarray] = {}


def _kernel(side_px: int) -> np.ndarray:
    k = _KERNELS.get(side_px)
    if k is None:
        k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (side_px, side_px))
        _KERNELS[side_px] = k
    return k


def clean_mask(fg: np.ndarray, config: BlobConfig | None = None) -> np.ndarray:
    """Morphological cleanup of a foreground mask.

    fg: (H, W) uint8, nonzero = foreground. Returns (H, W) uint8 0/255: opening with an
    ``open_px`` ellipse then closing with a ``close_px`` ellipse.
    """
    cfg = config or _DEFAULT
    out = fg
    if cfg.open_px > 1:
        out = cv2.morphologyEx(out, cv2.MORPH_OPEN, _kernel(cfg.open_px))
    if cfg.close_px > 1:
        out = cv2.morphologyEx(out, cv2.MORPH_CLOSE, _kernel(cfg.close_px))
    return out


def principal_colours(
    pixels_rgb: np.ndarray, k: int = 3, iters: int = 8, seed: int = 0
) -> tuple[np.ndarray, np.ndarray]:
    """The k principal colours of a set of pixels (k-means, sorted by frequency).

    pixels_rgb: (N, 3) RGB values 0..255. k-means++ initialisation with OpenCV's RNG seeded by
    ``seed`` (deterministic), at most ``iters`` Lloyd iterations (cv2.kmeans). Returns (colours
    (k, 3) int 0..255 RGB, most frequent first; fractions (k,) float summing to 1). With fewer
    pixels than k the missing clusters repeat the most frequent colour with fraction 0.
    """
    x = np.ascontiguousarray(np.asarray(pixels_rgb, np.float32).reshape(-1, 3))
    if x.shape[0] == 0:
        raise ValueError("pixels_rgb: no pixels")
    kk = min(k, x.shape[0])
    cv2.setRNGSeed(seed)
    crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, iters, 0.5)
    _, lab, c = cv2.kmeans(x, kk, None, crit, 1, cv2.KMEANS_PP_CENTERS)
    counts = np.bincount(lab.ravel(), minlength=kk).astype(np.float64)
    order = np.argsort(-counts, kind="stable")
    c, counts = c[order], counts[order]
    colours = np.repeat(c[:1], k, axis=0)
    fractions = np.zeros(k)
    colours[:kk] = c
    fractions[:kk] = counts / counts.sum()
    return np.clip(np.rint(colours), 0, 255).astype(int), fractions


def _components(mask: np.ndarray, cfg: BlobConfig):
    """Connected components as (x, y, w, h, roi_bool, border_points (M, 2) u,v or None).

    "two_pass": OpenCV's two-pass labelling (connectedComponentsWithStats, the paper's two-sweep
    algorithm). "contours": border following (findContours, 8-connected), the same components at a
    fraction of the cost; the border points speed up the foot search (the pixel of a region
    closest to an outside point lies on its outer border).
    """
    if cfg.engine == "two_pass":
        n, labels, stats, _ = cv2.connectedComponentsWithStatsWithAlgorithm(
            mask, 8, cv2.CV_32S, cv2.CCL_GRANA
        )
        for i in range(1, n):
            x, y, w, h, area = (int(s) for s in stats[i])
            if cfg.min_area_px <= area <= cfg.max_area_px:
                yield x, y, w, h, labels[y : y + h, x : x + w] == i, None
        return
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    for cnt in contours:
        x, y, w, h = cv2.boundingRect(cnt)
        if w * h < cfg.min_area_px:
            continue
        roi = np.zeros((h, w), np.uint8)
        cv2.drawContours(roi, [cnt], 0, 1, thickness=-1, offset=(-x, -y))
        roi = cv2.bitwise_and(roi, mask[y : y + h, x : x + w]) > 0  # holes stay out
        yield x, y, w, h, roi, cnt.reshape(-1, 2)


def find_blobs(
    bgr: np.ndarray,
    fg: np.ndarray,
    centre_px: tuple[float, float],
    config: BlobConfig | None = None,
    clean: bool = True,
) -> list[Blob]:
    """Objects of a foreground mask with their foot pixel and principal colours.

    bgr: (H, W, 3) uint8 BGR frame; fg: (H, W) uint8 foreground (nonzero = foreground);
    centre_px: (u, v) image centre (mirror axis) in pixels. ``clean`` applies ``clean_mask``
    first. Returns the objects sorted by area, largest first.
    """
    cfg = config or _DEFAULT
    if fg.shape != bgr.shape[:2]:
        raise ValueError(f"fg: shape {fg.shape} differs from frame {bgr.shape[:2]}")
    mask = clean_mask(fg, cfg) if clean else fg
    if mask.dtype != np.uint8:
        raise ValueError(f"fg: expected uint8 mask, got {mask.dtype}")
    cu, cv = float(centre_px[0]), float(centre_px[1])
    rng = np.random.default_rng(cfg.seed)
    blobs: list[Blob] = []
    for x, y, w, h, roi, border in _components(mask, cfg):
        rows, cols = np.nonzero(roi)
        area = int(rows.size)
        if area < cfg.min_area_px or area > cfg.max_area_px:
            continue
        if border is None:
            uu, vv = cols.astype(np.float64) + x, rows.astype(np.float64) + y
            cnts, _ = cv2.findContours(roi.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
            border = max(cnts, key=len).reshape(-1, 2) + np.array([x, y])
        else:
            uu, vv = border[:, 0].astype(np.float64), border[:, 1].astype(np.float64)
        r2 = (uu - cu) ** 2 + (vv - cv) ** 2
        # ties (equal distance) go to the smallest (v, u) so both engines agree
        best = np.flatnonzero(r2 == r2.min())
        j = best[np.lexsort((uu[best], vv[best]))[0]]
        if area > cfg.colour_samples:
            pick = rng.choice(area, cfg.colour_samples, replace=False)
        else:
            pick = slice(None)
        px_bgr = bgr[y : y + h, x : x + w][rows[pick], cols[pick]]
        colours, fractions = principal_colours(
            px_bgr[:, ::-1], cfg.n_colours, cfg.kmeans_iters, cfg.seed
        )
        blobs.append(
            Blob(
                area_px=area,
                bbox_px=(x, y, w, h),
                centroid_px=(float(cols.mean() + x), float(rows.mean() + y)),
                foot_px=(float(uu[j]), float(vv[j])),
                foot_radius_px=float(np.sqrt(r2[j])),
                colours_rgb=colours,
                colour_fractions=fractions,
                roi=roi,
                border_px=border,
            )
        )
    blobs.sort(key=lambda b: (-b.area_px, b.bbox_px))
    return blobs
