"""The head's rigid-sphere model (Duda and Martens 1998) and the two binaural localizers (seeds 000 and 001)."""

from __future__ import annotations

import numpy as np
import pytest

from agents.robot.head import sphere


def test_sphere_limits_and_shadow():
    # 0 Hz: no head effect; high frequency: +6 dB facing the source, shadowed ear well below (Duda-Martens Fig. 2)
    assert sphere.sphere_transfer(0.0, 45.0) == 1
    assert abs(sphere.sphere_transfer(20.0, 0.0)) == pytest.approx(1.0, abs=0.01)
    assert 20 * np.log10(abs(sphere.sphere_transfer(16000.0, 0.0))) == pytest.approx(6.0, abs=0.3)
    assert 20 * np.log10(abs(sphere.sphere_transfer(8000.0, 150.0))) < -5.0
    # the plane wave is the limit of a distant point source
    f = np.array([300.0, 2000.0, 6000.0])
    far = sphere.sphere_transfer(f, 60.0)
    near = sphere.sphere_transfer(f, 60.0, distance_m=200.0)
    np.testing.assert_allclose(near, far, atol=0.01)
    # low-frequency delay: Kuhn's limit 1.5 (a / c) cos(theta) ahead of the head centre
    h = sphere.sphere_transfer(30.0, 0.0, radius_m=0.09)
    delay_s = -np.angle(h) / (2 * np.pi * 30.0)
    assert delay_s == pytest.approx(-1.5 * 0.09 / 343.0, rel=0.02)


def test_ear_conventions():
    np.testing.assert_allclose(sphere.ear_positions(0.18), [[0.0, 0.09], [0.0, -0.09]])
    f = np.array([4000.0, 8000.0])
    hl, hr = sphere.ear_transfer(f, 60.0, 0.09)          # source on the LEFT: left ear louder
    assert np.all(abs(hl) > abs(hr) * 2)
    hl0, hr0 = sphere.ear_transfer(f, 0.0, 0.09)
    np.testing.assert_allclose(hl0, hr0, atol=1e-12)
    # ITD: Woodworth, positive on the left, mirrored behind, and the FIR responses agree within a sample
    assert sphere.itd_s(90.0, 0.09) == pytest.approx(0.09 / 343.0 * (np.pi / 2 + 1), rel=1e-12)
    assert sphere.itd_s(-30.0) == pytest.approx(-sphere.itd_s(30.0))
    assert sphere.itd_s(150.0) == pytest.approx(sphere.itd_s(30.0))
    fs = 48000
    for az in (-60.0, 20.0, 45.0):
        h = sphere.ear_impulse_responses(az, fs, 512)
        lag = np.argmax(np.correlate(h[1], h[0], "full")) - 511
        assert lag / fs == pytest.approx(sphere.itd_s(az), abs=1.5 / fs + 0.05 * abs(sphere.itd_s(az)))


def test_sphere_bad_input():
    with pytest.raises(ValueError, match="radius_m"):
        sphere.sphere_transfer(100.0, 0.0, radius_m=0.0)
    with pytest.raises(ValueError, match="distance_m"):
        sphere.sphere_transfer(100.0, 0.0, radius_m=0.1, distance_m=0.05)
    with pytest.raises(ValueError, match="freq_hz"):
        sphere.sphere_transfer(-1.0, 0.0)
