"""The gammatone filterbank of seed 000 against the ERB formula and the gammatone's own delays."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.signal import hilbert

from agents.robot.head import gammatone as gt

FS = 16000.0


def test_centre_frequencies_and_bandwidths_follow_the_erb_scale():
    fb = gt.GammatoneFilterbank(FS, 128, 80.0, 5000.0)
    fc = fb.centre_hz
    assert fc.shape == (128,)
    assert fc[0] == pytest.approx(80.0) and fc[-1] == pytest.approx(5000.0)
    # uniform steps of ERB-number (Glasberg & Moore 1990: 21.4 log10(4.37 f/1000 + 1)), independent formula
    cams = 21.4 * np.log10(4.37 * fc / 1000.0 + 1.0)
    np.testing.assert_allclose(np.diff(cams), (cams[-1] - cams[0]) / 127, rtol=1e-9)
    np.testing.assert_allclose(fb.erb_bandwidth_hz, 24.7 * (4.37 * fc / 1000.0 + 1.0), rtol=1e-12)
    # the -3 dB bandwidth of an n-th order gammatone is 2 b sqrt(2^(1/n) - 1) (0.887 b for n = 4)
    n = 1 << 16
    H = np.abs(np.fft.rfft(fb.kernels.astype(float), n, axis=-1))
    f = np.fft.rfftfreq(n, 1 / FS)
    for i in (10, 64, 120):
        above = f[H[i] >= H[i].max() / np.sqrt(2)]
        bw3 = above.max() - above.min()
        assert bw3 == pytest.approx(2 * fb.b_hz[i] * np.sqrt(2 ** 0.25 - 1), rel=0.03)
        assert f[np.argmax(H[i])] == pytest.approx(fc[i], abs=max(2.0, 0.02 * fc[i]))
        assert H[i].max() == pytest.approx(1.0, abs=0.05)   # unit gain near the centre frequency


def test_impulse_response_peaks_where_the_delays_say():
    fb = gt.GammatoneFilterbank(FS, 32, 100.0, 4000.0)
    x = np.zeros(4000)
    x[0] = 1.0
    y = fb.filter(x).astype(float)
    for i in (0, 8, 16, 31):
        env = np.abs(hilbert(y[i]))
        t_peak = np.argmax(env) / FS
        # envelope t^3 exp(-2 pi b t) peaks at (n-1)/(2 pi b)
        assert t_peak == pytest.approx(gt.envelope_peak_s(fb.b_hz[i]), abs=2.0 / FS + 0.05 * t_peak)
        # a long tone burst at the centre frequency is delayed by the group delay n/(2 pi b)
        t = np.arange(int(0.6 * FS)) / FS
        burst_env = np.exp(-0.5 * ((t - 0.25) / 0.04) ** 2)
        out = fb.filter(burst_env * np.cos(2 * np.pi * fb.centre_hz[i] * t)).astype(float)[i]
        delay = np.argmax(np.abs(hilbert(out))) / FS - 0.25
        assert delay == pytest.approx(gt.group_delay_s(fb.b_hz[i]), rel=0.1, abs=2.0 / FS)


def test_streaming_equals_whole_signal_and_hair_cell():
    rng = np.random.default_rng(3)
    x = rng.standard_normal((2, 4800))
    fb = gt.GammatoneFilterbank(FS, 16, 100.0, 3000.0)
    whole = fb.filter(x)
    parts = [fb.process(x[:, i:i + 700]) for i in range(0, 4800, 700)]   # blocks shorter than the kernels
    np.testing.assert_allclose(np.concatenate(parts, axis=-1), whole, atol=1e-5)
    r = gt.hair_cell(whole)
    np.testing.assert_allclose(r, np.sqrt(np.clip(whole, 0, None)), rtol=1e-6)
    assert r.min() >= 0


def test_bad_input_names_the_field():
    with pytest.raises(ValueError, match="f_high_hz"):
        gt.GammatoneFilterbank(FS, 128, 80.0, 9000.0)
    with pytest.raises(ValueError, match="n_channels"):
        gt.erb_space(80.0, 5000.0, 0)
    fb = gt.GammatoneFilterbank(FS, 8, 100.0, 3000.0)
    with pytest.raises(ValueError, match="x:"):
        fb.filter(np.zeros((2, 2, 10)))
