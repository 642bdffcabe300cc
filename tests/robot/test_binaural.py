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


# ------------------------------------------------------------------------------------------ the localizers
FS = 16000


def voiced(dur_s: float, f0_hz: float, seed: int, syllable_hz: float = 3.0, phase: float = 0.0) -> np.ndarray:
    """A synthetic voiced talker: harmonics of a gliding F0 (1/k roll-off) in on/off syllables, a little noise."""
    rng = np.random.default_rng(seed)
    t = np.arange(int(dur_s * FS)) / FS
    f = f0_hz * (1 + 0.04 * np.sin(2 * np.pi * 0.8 * t + phase))
    ph = 2 * np.pi * np.cumsum(f) / FS
    x = sum(np.sin(k * ph + rng.uniform(0, 2 * np.pi)) / k for k in range(1, 40) if k * f0_hz < 6000)
    env = (np.sin(2 * np.pi * syllable_hz * t + phase) > -0.3).astype(float)
    env = np.convolve(env, np.hanning(161) / np.hanning(161).sum(), mode="same")
    return x * env + 0.003 * rng.standard_normal(len(t))


def render(x: np.ndarray, azimuth_deg: float) -> np.ndarray:
    """Anechoic ear signals (2, n) of a far talker at ``azimuth_deg`` through the rigid-sphere head."""
    from scipy.signal import fftconvolve
    h = sphere.ear_impulse_responses(azimuth_deg, FS, 256)
    return fftconvolve(x[None, :], h, axes=-1)[:, : len(x)]


@pytest.mark.parametrize("method", ["bob", "sig"])
def test_single_anechoic_talker_found_within_2_deg(method):
    from agents.robot.head.binaural import BinauralConfig
    from agents.robot.head.localize import make_localizer
    loc = make_localizer(BinauralConfig(method=method, integration_s=0.6))
    x = voiced(0.6, 130.0, seed=1)
    for az in (-70.0, -35.0, -5.0, 0.0, 20.0, 50.0, 80.0):
        loc.reset()
        lr = render(x, az)
        out = loc.process(lr[0], lr[1])
        assert out.azimuth_deg.shape == (181,) and out.curve.shape == (out.n_frames, 181)
        assert out.n_frames == pytest.approx(60, abs=1)
        best_az, _ = out.peaks[-1][0]
        assert best_az == pytest.approx(az, abs=2.0), (method, az, out.peaks[-1])
        # a talker behind the head is its front/back mirror
    loc.reset()
    lr = render(x, 150.0)
    assert loc.process(lr[0], lr[1]).peaks[-1][0][0] == pytest.approx(30.0, abs=2.0)


@pytest.mark.parametrize("method", ["bob", "sig"])
def test_blocks_give_the_stream_result(method):
    from agents.robot.head.binaural import BinauralConfig
    from agents.robot.head.localize import make_localizer
    cfg = BinauralConfig(method=method, integration_s=0.3)
    lr = render(voiced(0.5, 150.0, seed=2), 30.0)
    whole = make_localizer(cfg).process(lr[0], lr[1])
    loc = make_localizer(cfg)
    parts = [loc.process(lr[0, i:i + 1234], lr[1, i:i + 1234]) for i in range(0, lr.shape[1], 1234)]
    curve = np.concatenate([p.curve for p in parts])
    times = np.concatenate([p.times_s for p in parts])
    np.testing.assert_allclose(times, whole.times_s[: len(times)], atol=1e-9)
    np.testing.assert_allclose(curve, whole.curve[: len(curve)], rtol=2e-3, atol=1e-6 * np.abs(whole.curve).max())
    assert np.all(np.diff(times) == pytest.approx(0.01))


def test_two_talkers_and_per_speaker_audio():
    """Two simultaneous talkers are both peaks (000 Eq. 5), and Eq. 6 extracts each one's syllable rhythm."""
    from agents.robot.head.binaural import BinauralConfig
    from agents.robot.head.localize import make_localizer
    from agents.robot.head.binaural_bob import extract_speaker
    a = voiced(1.0, 120.0, seed=4, syllable_hz=2.0)
    b = voiced(1.0, 210.0, seed=5, syllable_hz=3.3, phase=1.0)
    lr = render(a, -30.0) + render(b, 40.0)
    cfg = BinauralConfig(method="bob", integration_s=1.0, pe_threshold=1.0)   # 000: Thres_PE 1.0
    out = make_localizer(cfg).process(lr[0], lr[1])
    found = sorted(p[0] for p in out.peaks[-1][:2])
    assert found[0] == pytest.approx(-30.0, abs=3.0) and found[1] == pytest.approx(40.0, abs=3.0)
    assert np.all(out.extra["pe_threshold"] <= cfg.pe_threshold)
    pa, sig_a = extract_speaker(out, -30.0, 10.0)
    pb, _ = extract_speaker(out, 40.0, 10.0)
    assert sig_a.shape == (out.n_frames * 160,)
    env_a = np.add.reduceat(a ** 2, np.arange(0, 16000, 160))[: out.n_frames]
    env_b = np.add.reduceat(b ** 2, np.arange(0, 16000, 160))[: out.n_frames]

    def corr(u, v):
        return float(np.corrcoef(u, v)[0, 1])
    assert corr(pa, env_a) > corr(pa, env_b) + 0.2
    assert corr(pb, env_b) > corr(pb, env_a) + 0.2


def test_localizer_bad_input():
    from pydantic import ValidationError

    from agents.robot.head.binaural import BinauralConfig
    from agents.robot.head.localize import make_localizer
    with pytest.raises(ValidationError, match="method"):
        BinauralConfig(method="music")
    loc = make_localizer(BinauralConfig(method="sig"))
    with pytest.raises(ValueError, match="left/right"):
        loc.process(np.zeros(100), np.zeros(90))
    with pytest.raises(ValueError, match="finite"):
        loc.process(np.full(100, np.nan), np.zeros(100))
    silent = loc.process(np.zeros(3200), np.zeros(3200))     # silence: frames, no peaks, no crash
    assert silent.n_frames > 0 and all(p == [] for p in silent.peaks)
    bob = make_localizer(BinauralConfig(method="bob"))
    out = bob.process(np.zeros(3200), np.zeros(3200))
    assert out.n_frames > 0 and all(p == [] for p in out.peaks)


def test_precedence_threshold_keeps_a_quarter_of_the_energy():
    """000 Eq. 5's automatic control: the threshold drops until the units above it hold >= 25 % of the energy."""
    from agents.robot.head.binaural_bob import precedence_threshold
    rng = np.random.default_rng(7)
    w = rng.uniform(0.2, 1.5, (16, 50))
    e = rng.uniform(0.0, 1.0, (16, 50))
    assert precedence_threshold(w, e, 0.5, 0.25) == 0.5                   # enough above 0.5 already: unchanged
    thr = precedence_threshold(w, e, 1.4, 0.25)
    assert thr < 1.4
    share = e[w > thr].sum() / e.sum()
    assert share >= 0.25
    # and it is the highest such threshold: the next weight up would keep less than 25 %
    above = np.sort(w[w > thr])
    assert e[w > above[0]].sum() / e.sum() < 0.25


def test_find_peaks_refines_and_separates():
    from agents.robot.head.binaural import AZIMUTH_GRID_DEG, find_peaks
    az = AZIMUTH_GRID_DEG
    curve = np.exp(-0.5 * ((az - 20.3) / 3.0) ** 2) + 0.6 * np.exp(-0.5 * ((az - 26.0) / 1.5) ** 2) \
        + 0.5 * np.exp(-0.5 * ((az + 40.0) / 3.0) ** 2)
    pk = find_peaks(curve, 3, 0.2)
    assert pk[0][0] == pytest.approx(20.3, abs=0.6) and len(pk) == 3
    sep = find_peaks(curve, 3, 0.2, min_separation_deg=10.0)      # the 26 deg shoulder is one source with 20
    assert [round(p[0]) for p in sep] == [20, -40]
    assert find_peaks(np.zeros(181), 3, 0.2) == [] and find_peaks(np.full(181, np.nan), 3, 0.2) == []


def test_precedence_processing_localizes_the_lead_of_a_lead_lag_pair():
    """000 Eq. 1 correlates precedence-processed rates: with a reflection as loud as the direct sound arriving
    4-8 ms later from another side, the lead's azimuth wins; the plain rates (no inhibition, raw energies, plain
    window sum) report a phantom between the two."""
    from agents.robot.head.binaural import BinauralConfig
    from agents.robot.head.localize import make_localizer
    x = voiced(1.0, 140.0, seed=3)
    # the plain rates: no inhibition, raw energies, plain window sum, every channel, the weight cap of 10 (with a
    # cap of 30 the plain lead wins narrowly at 8 ms: 29.7 deg against a phantom at -0.8 of 0.66 its strength)
    plain = {"pe_inhibit_gain": 0.0, "skeleton_energy": "raw", "frame_compress": 1.0, "locate_min_hz": 0.0,
             "pe_max_weight": 10.0}
    for delay_ms, gain in ((4.0, 0.9), (6.0, 1.0), (8.0, 1.0)):
        d = int(delay_ms * FS / 1000)
        lr = render(x, 30.0) + render(np.concatenate([np.zeros(d), x[:-d]]) * gain, -40.0)
        lead = make_localizer(BinauralConfig(method="bob", integration_s=1.0)).process(lr[0], lr[1]).peaks[-1]
        assert lead[0][0] == pytest.approx(30.0, abs=2.0), (delay_ms, lead)
        old = make_localizer(BinauralConfig(method="bob", integration_s=1.0, **plain)).process(lr[0], lr[1])
        assert abs(old.peaks[-1][0][0] - 30.0) > 5.0, (delay_ms, old.peaks[-1])


@pytest.mark.parametrize("method", ["bob", "sig"])
@pytest.mark.parametrize("azimuths", [(-35.0, 20.0), (10.0, 50.0)])
def test_two_anechoic_talkers_both_found_within_5_deg(method, azimuths):
    """Issue 23's two-talker floor in the anechoic case: two voices (120 and 210 Hz, syllables out of phase, the
    second 3 dB quieter) at once; over a 1 s window the two strongest peaks are within 5 deg of the two talkers."""
    from agents.robot.head.binaural import BinauralConfig
    from agents.robot.head.localize import make_localizer
    a = voiced(2.0, 120.0, seed=11)
    b = voiced(2.0, 210.0, seed=12, syllable_hz=2.3, phase=1.3) * 10 ** (-3 / 20)
    lr = render(a, azimuths[0]) + render(b, azimuths[1])
    loc = make_localizer(BinauralConfig(method=method, integration_s=1.0))
    for i in range(0, lr.shape[1], 1600):                   # 0.1 s blocks, as the head's agent feeds it
        out = loc.process(lr[0, i:i + 1600], lr[1, i:i + 1600])
    top = [p[0] for p in out.peaks[-1][:2]]
    assert len(top) == 2, out.peaks[-1]
    for az in azimuths:
        assert min(abs(t - az) for t in top) <= 5.0, (az, out.peaks[-1])
