"""Historical background (002 Eq. 1-2) against closed-form predictions and the scene's known noise."""
from __future__ import annotations

import math

import numpy as np
import pytest

from agents.vision.background import BackgroundConfig, HistoricalBackground, absorption_frames, luminance
from agents.vision.blobs import BlobConfig, find_blobs

H, W = 120, 160


def textured_scene(seed: int = 0) -> np.ndarray:
    """A static BGR scene with texture (float, 0..255)."""
    rng = np.random.default_rng(seed)
    v, u = np.mgrid[0:H, 0:W]
    base = 110 + 40 * np.sin(u / 9.0) * np.cos(v / 13.0) + rng.normal(0, 10, (H, W))
    return np.stack([base * 0.9, base, base * 1.1], axis=2)


def noisy(scene: np.ndarray, sigma: float, rng: np.random.Generator) -> np.ndarray:
    return np.clip(np.rint(scene + rng.normal(0, sigma, scene.shape)), 0, 255).astype(np.uint8)


def test_luminance_is_bt601_y():
    rng = np.random.default_rng(1)
    bgr = rng.integers(0, 256, (7, 9, 3), dtype=np.uint8)
    b, g, r = (bgr[..., i].astype(float) for i in range(3))
    y_ref = 0.299 * r + 0.587 * g + 0.114 * b  # Y of YUV (BT.601)
    assert np.max(np.abs(luminance(bgr) - y_ref)) <= 0.51  # OpenCV rounds to uint8


def test_static_noisy_scene_has_no_foreground_after_warmup():
    rng = np.random.default_rng(2)
    scene = textured_scene()
    sigma_bgr = 5.0
    cfg = BackgroundConfig(alpha=0.02, c=3.0, floor_y=6.0, warmup_frames=30)
    bg = HistoricalBackground(cfg)
    for _ in range(60):  # warm-up and a little more so the variance settles
        bg.apply(noisy(scene, sigma_bgr, rng))
    fracs, n_blobs = [], 0
    for _ in range(100):
        f = noisy(scene, sigma_bgr, rng)
        fg = bg.apply(f)
        fracs.append(np.count_nonzero(fg) / fg.size)
        n_blobs += len(find_blobs(f, fg, (W / 2, H / 2), BlobConfig(min_area_px=20)))
    # noise of Y is sigma_bgr * |(0.299, 0.587, 0.114)| = 0.67 sigma_bgr; |d| > 3 sigma is ~0.3% (Gaussian)
    assert np.mean(fracs) < 0.01
    assert n_blobs == 0
    # the learned stdDev is the scene's luminance noise (Eq. 2's threshold is honest)
    sigma_y = sigma_bgr * math.sqrt(0.299**2 + 0.587**2 + 0.114**2)
    assert np.median(bg.std) == pytest.approx(sigma_y, rel=0.2)


def _absorption_frame(cfg: BackgroundConfig, step_y: float, seed: int = 3) -> tuple[int, float]:
    """Frames until a stationary step of +step_y stops being foreground (median over the patch)."""
    rng = np.random.default_rng(seed)
    scene = np.full((H, W, 3), 90.0)
    bg = HistoricalBackground(cfg)
    for _ in range(80):
        bg.apply(noisy(scene, 1.0, rng))
    moved = scene.copy()
    moved[40:80, 50:110] += step_y  # a box moved into the room, then stays
    for k in range(2000):
        fg = bg.apply(noisy(moved, 1.0, rng))
        frac = np.count_nonzero(fg[45:75, 55:105]) / fg[45:75, 55:105].size
        if k == 0:
            first = frac
        if frac < 0.5:
            return k, first
    raise AssertionError("never absorbed")


@pytest.mark.parametrize("fg_var_factor", [0.0, 0.5, 1.0])
def test_moved_object_is_absorbed_when_eq1_predicts(fg_var_factor):
    cfg = BackgroundConfig(alpha=0.02, c=3.0, floor_y=10.0, fg_var_factor=fg_var_factor, warmup_frames=30)
    step = 80.0
    k, first = _absorption_frame(cfg, step)
    assert first == 1.0  # it is foreground when it appears
    # Eq. 1 applied k times: |Y - history_k| = step (1 - alpha)^k; threshold = floor (c stdDev < floor:
    # the box is still, so its frame-to-frame change is noise and does not inflate stdDev)
    k_pred = absorption_frames(step, cfg.alpha, cfg.floor_y)
    assert k_pred == pytest.approx(math.log(10 / 80) / math.log(0.98))
    assert abs(k - k_pred) <= 2.0


def test_absorption_time_scales_with_alpha():
    for alpha in (0.01, 0.05):
        cfg = BackgroundConfig(alpha=alpha, c=3.0, floor_y=10.0, warmup_frames=30)
        k, _ = _absorption_frame(cfg, 60.0)
        assert abs(k - absorption_frames(60.0, alpha, 10.0)) <= 2.0


def test_flickering_region_stops_firing_once_its_stddev_is_learned():
    rng = np.random.default_rng(4)
    scene = textured_scene(5)
    cfg = BackgroundConfig(alpha=0.02, c=3.0, floor_y=8.0, warmup_frames=30)
    bg = HistoricalBackground(cfg)
    for _ in range(40):
        bg.apply(noisy(scene, 2.0, rng))
    region = (slice(20, 60), slice(20, 70))
    fired = []
    for _ in range(400):
        f = scene.copy()
        f[region] += rng.choice([-35.0, 35.0])  # waving clutter: +-35 grey levels at random
        fg = bg.apply(noisy(f, 2.0, rng))
        fired.append(np.count_nonzero(fg[region]) / fg[region].size)
    assert np.mean(fired[:5]) > 0.9  # it fires before its stdDev is learned
    assert np.mean(fired[-100:]) < 0.02  # and is quiet once learned
    # a real object (step of 120 over the clutter) is still foreground there
    f = scene.copy()
    f[region] += 120.0
    fg = bg.apply(noisy(f, 2.0, rng))
    assert np.count_nonzero(fg[region]) / fg[region].size > 0.9


def test_shape_change_is_a_clear_error():
    bg = HistoricalBackground()
    bg.apply(np.zeros((10, 12, 3), np.uint8))
    with pytest.raises(ValueError, match="frame"):
        bg.apply(np.zeros((11, 12, 3), np.uint8))


def test_global_lighting_drift_is_not_foreground_with_gain_compensation():
    rng = np.random.default_rng(6)
    scene = textured_scene(7)
    fired = {}
    for comp in (True, False):
        bg = HistoricalBackground(BackgroundConfig(alpha=0.005, floor_y=10.0, gain_compensation=comp))
        fr = []
        for k in range(200):
            gain = 1.0 + 0.3 * min(k, 150) / 150  # +30 % brightness over 10 s at 15 fps
            fg = bg.apply(noisy(scene * gain, 2.0, rng))
            if k >= 60:
                fr.append(np.count_nonzero(fg) / fg.size)
        fired[comp] = np.mean(fr)
    # Eq. 1 alone lags a ramp by slope / alpha = (0.3 * 110 / 150) / 0.005 ~ 44 grey levels: it fires
    assert fired[False] > 0.2
    assert fired[True] < 0.01


def test_fast_median_and_mad_equal_numpy_for_even_and_odd_frame_counts():
    from agents.vision.background import median_mad_u8

    rng = np.random.default_rng(3)
    for n in (1, 2, 7, 30):
        stack = rng.integers(0, 256, (n, 9, 11), dtype=np.uint8)
        med, mad = median_mad_u8(stack)
        ref = np.median(stack, axis=0)
        assert med.dtype == np.float32 and np.array_equal(med, ref)
        assert np.array_equal(mad, np.median(np.abs(stack.astype(np.float64) - ref), axis=0))
