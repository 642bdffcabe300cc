"""Blobs: foot pixel by geometry, principal colours by construction, two engines agree."""
from __future__ import annotations

import numpy as np
import pytest

from agents.vision.blobs import BlobConfig, find_blobs, principal_colours

H, W = 200, 260
CENTRE = (130.0, 100.0)


def scene():
    """Two objects: a 3-band rectangle (known colours/areas) and a disc; the mask is exact."""
    bgr = np.full((H, W, 3), 90, np.uint8)
    fg = np.zeros((H, W), np.uint8)
    # rectangle x 170..199, y 40..99 : bands of 30, 20, 10 rows (RGB red, blue, yellow)
    bands = [((255, 0, 0), 40, 70), ((0, 0, 255), 70, 90), ((255, 255, 0), 90, 100)]
    for rgb, y0, y1 in bands:
        bgr[y0:y1, 170:200] = rgb[::-1]
    fg[40:100, 170:200] = 255
    v, u = np.mgrid[0:H, 0:W]
    disc = (u - 60) ** 2 + (v - 150) ** 2 <= 15**2
    bgr[disc] = (0, 200, 0)
    fg[disc] = 255
    return bgr, fg, disc


def test_foot_pixel_is_the_object_pixel_closest_to_the_centre():
    bgr, fg, disc = scene()
    blobs = find_blobs(bgr, fg, CENTRE, BlobConfig(open_px=0, close_px=0, min_area_px=50))
    assert len(blobs) == 2
    rect = next(b for b in blobs if b.bbox_px == (170, 40, 30, 60))
    # closest point of the rectangle [170,199]x[40,99] to (130, 100) is its corner (170, 99)
    assert rect.foot_px == (170.0, 99.0)
    assert rect.area_px == 30 * 60
    d = next(b for b in blobs if b is not rect)
    v, u = np.nonzero(disc)
    r = np.hypot(u - CENTRE[0], v - CENTRE[1])
    assert d.foot_radius_px == pytest.approx(r.min())
    assert d.area_px == disc.sum()


def test_three_principal_colours_sorted_by_frequency():
    bgr, fg, _ = scene()
    rect = next(b for b in find_blobs(bgr, fg, CENTRE, BlobConfig(open_px=0, close_px=0))
                if b.bbox_px[0] == 170)
    assert rect.colours_rgb.tolist() == [[255, 0, 0], [0, 0, 255], [255, 255, 0]]
    np.testing.assert_allclose(rect.colour_fractions, [0.5, 1 / 3, 1 / 6], atol=0.06)  # sampled pixels


def test_principal_colours_of_noisy_clusters():
    rng = np.random.default_rng(0)
    true = np.array([[200, 30, 30], [30, 60, 150], [230, 200, 40]])
    n = [500, 300, 100]
    px = np.concatenate([rng.normal(c, 6, (k, 3)) for c, k in zip(true, n)])
    colours, frac = principal_colours(px)
    np.testing.assert_allclose(colours, true, atol=3)
    np.testing.assert_allclose(frac, np.array(n) / sum(n), atol=0.01)


def test_engines_agree_and_size_filter():
    rng = np.random.default_rng(1)
    bgr = rng.integers(0, 255, (H, W, 3), dtype=np.uint8)
    fg = ((rng.random((H, W)) < 0.08) * 255).astype(np.uint8)
    fg[20:60, 20:90] = 255
    fg[30:40, 40:60] = 0  # a hole
    a = find_blobs(bgr, fg, CENTRE, BlobConfig(engine="contours", min_area_px=30))
    b = find_blobs(bgr, fg, CENTRE, BlobConfig(engine="two_pass", min_area_px=30))
    assert [(x.area_px, x.bbox_px, x.foot_px) for x in a] == [(x.area_px, x.bbox_px, x.foot_px) for x in b]
    assert all(x.area_px >= 30 for x in a)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x.colours_rgb, y.colours_rgb)


def test_isolated_noise_pixels_are_cleaned_away():
    rng = np.random.default_rng(2)
    fg = ((rng.random((H, W)) < 0.01) * 255).astype(np.uint8)
    assert find_blobs(np.zeros((H, W, 3), np.uint8), fg, CENTRE) == []
